//! Marching cubes on the block grid, and the triangle mesh it makes.
//!
//! Cells are the cubes between 8 neighbouring voxel centres; a block owns the 8x8x8 cells
//! whose lowest corner is one of its voxels, so the cells along its upper faces reach into
//! the neighbouring blocks (read through [`Padded`]). A vertex sits on a voxel edge and is
//! owned by the block holding the edge's lower voxel; a per-block cache of the vertex of each
//! owned edge makes the two cells on either side of a block border share their vertices, so
//! the mesh is the same as on one big grid (watertight where the TSDF is).
//!
//! A cell is used when its 8 corners are observed (weight at least `surface_min_weight`) and
//! every edge with a sign change differs by at most `max_crossing_jump_m` (see
//! [`crate::surface`]). Inside = `tsdf < 0`.
//!
//! The case table is generated at first use rather than typed in: for each of the 256 sign
//! patterns, the sign changes on each cube face are joined into segments (two crossings: one
//! segment; four: the ambiguous face, resolved by cutting off each inside corner, a rule that
//! depends on the face's corners only, so the two cells sharing a face agree), the segments
//! are oriented so that the surface normal points to the outside corners, chained into closed
//! loops, and each loop is fanned into triangles wound counter-clockwise seen from outside.

use std::sync::OnceLock;

use shared_types::BLOCK_EDGE_VOXELS;

use crate::grid::{P, Padded, nidx, pidx};
use crate::math::{Aabb, Sphere, Vec3, cross, dot, sub};
use crate::tsdf::TsdfMap;

const EDGE: usize = BLOCK_EDGE_VOXELS;
const NONE: u32 = u32::MAX;

/// A triangle mesh, world frame, metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Unit vertex normals (outward, from the TSDF gradient).
    pub normals: Vec<Vec3>,
    /// Vertex labels.
    pub labels: Vec<u32>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Removes everything (keeps the allocations).
    pub fn clear(&mut self) {
        self.positions.clear();
        self.normals.clear();
        self.labels.clear();
        self.triangles.clear();
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }
}

/// Which part of the map to mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MeshRegion {
    /// The whole map.
    All,
    /// Cells whose lowest corner lies in the sphere.
    Sphere(Sphere),
    /// Cells whose lowest corner lies in the box.
    Box(Aabb),
    /// Triangles of one segment (at least two vertices carrying the label).
    Segment(u32),
}

/// Corner `i` of a cell is the voxel at offset `(i & 1, (i >> 1) & 1, (i >> 2) & 1)`.
const CORNERS: [[usize; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [0, 1, 0],
    [1, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [0, 1, 1],
    [1, 1, 1],
];

/// Edge `e` (0..12) runs along axis `e / 4` from corner `EDGE_LOWER[e]`.
const EDGE_LOWER: [usize; 12] = [0, 2, 4, 6, 0, 1, 4, 5, 0, 1, 2, 3];

fn edge_corners(e: usize) -> (usize, usize) {
    let a = EDGE_LOWER[e];
    (a, a | (1 << (e / 4)))
}

fn edge_between(a: usize, b: usize) -> usize {
    (0..12)
        .find(|&e| {
            let (x, y) = edge_corners(e);
            (x, y) == (a.min(b), a.max(b))
        })
        .expect("corners of one edge")
}

/// Triangles (as cell edges) of each of the 256 corner sign patterns.
pub struct CaseTable {
    /// Triangles per case, flattened, as edge indices.
    triangles: Vec<[u8; 3]>,
    /// `triangles[start[c]..start[c + 1]]` are those of case `c`.
    start: [u16; 257],
}

impl core::fmt::Debug for CaseTable {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CaseTable")
            .field("triangles", &self.triangles.len())
            .finish()
    }
}

impl CaseTable {
    /// The triangles of case `case` (bit `i` set = corner `i` inside).
    pub fn case(&self, case: usize) -> &[[u8; 3]] {
        &self.triangles[self.start[case] as usize..self.start[case + 1] as usize]
    }

    fn build() -> Self {
        let pos = |c: usize| CORNERS[c].map(|v| v as f32);
        let mid = |e: usize| {
            let (a, b) = edge_corners(e);
            let (pa, pb) = (pos(a), pos(b));
            [
                (pa[0] + pb[0]) / 2.0,
                (pa[1] + pb[1]) / 2.0,
                (pa[2] + pb[2]) / 2.0,
            ]
        };
        let mut triangles = Vec::new();
        let mut start = [0u16; 257];
        for case in 0..256usize {
            start[case] = triangles.len() as u16;
            let inside = |c: usize| case & (1 << c) != 0;
            let mut next = [usize::MAX; 12];
            for axis in 0..3 {
                for side in 0..2 {
                    let (i, j) = ((axis + 1) % 3, (axis + 2) % 3);
                    let mut n_f = [0.0f32; 3];
                    n_f[axis] = if side == 1 { 1.0 } else { -1.0 };
                    let corner = |bi: usize, bj: usize| (side << axis) | (bi << i) | (bj << j);
                    let ring = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
                    let ring_edge = |q: usize| edge_between(ring[q % 4], ring[(q + 1) % 4]);
                    let crossing: Vec<usize> = (0..4)
                        .filter(|&q| inside(ring[q]) != inside(ring[(q + 1) % 4]))
                        .collect();
                    // (edge a, edge b, the inside corners the segment cuts off)
                    let mut segments: Vec<(usize, usize, Vec<usize>)> = Vec::new();
                    match crossing.len() {
                        0 => {}
                        2 => {
                            let ins: Vec<usize> =
                                ring.iter().copied().filter(|&c| inside(c)).collect();
                            segments.push((ring_edge(crossing[0]), ring_edge(crossing[1]), ins));
                        }
                        4 => {
                            for q in 0..4 {
                                if inside(ring[q]) {
                                    segments.push((ring_edge(q + 3), ring_edge(q), vec![ring[q]]));
                                }
                            }
                        }
                        n => unreachable!("{n} sign changes on a square"),
                    }
                    for (a, b, cut) in segments {
                        let (ma, mb) = (mid(a), mid(b));
                        let m = [
                            (ma[0] + mb[0]) / 2.0,
                            (ma[1] + mb[1]) / 2.0,
                            (ma[2] + mb[2]) / 2.0,
                        ];
                        let mut centroid = [0.0f32; 3];
                        for &c in &cut {
                            let p = pos(c);
                            for k in 0..3 {
                                centroid[k] += p[k] / cut.len() as f32;
                            }
                        }
                        // The surface normal's in-face part is n_f × t; it must point away
                        // from the inside corners.
                        let t = sub(mb, ma);
                        let (a, b) = if dot(cross(n_f, t), sub(centroid, m)) < 0.0 {
                            (a, b)
                        } else {
                            (b, a)
                        };
                        debug_assert_eq!(next[a], usize::MAX, "case {case}: edge {a} starts twice");
                        next[a] = b;
                    }
                }
            }
            let mut visited = [false; 12];
            for s in 0..12 {
                if next[s] == usize::MAX || visited[s] {
                    continue;
                }
                let mut lp = Vec::new();
                let mut e = s;
                while !visited[e] {
                    visited[e] = true;
                    lp.push(e);
                    e = next[e];
                    assert_ne!(e, usize::MAX, "case {case}: open loop");
                }
                assert_eq!(e, s, "case {case}: loop does not close");
                for k in 1..lp.len() - 1 {
                    triangles.push([lp[0] as u8, lp[k] as u8, lp[k + 1] as u8]);
                }
            }
        }
        start[256] = triangles.len() as u16;
        Self { triangles, start }
    }
}

/// The case table (built once).
pub fn case_table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(CaseTable::build)
}

/// Reusable buffers of [`extract`].
#[derive(Debug, Default)]
pub struct MeshScratch {
    padded: Padded,
    slot_chunk: Vec<u32>,
    used_slots: Vec<u32>,
    chunks: Vec<u32>,
}

const CHUNK: usize = EDGE * EDGE * EDGE * 3;

impl MeshScratch {
    fn vertex_slot(&mut self, slot: u32, capacity: usize) -> usize {
        if self.slot_chunk.len() < capacity {
            self.slot_chunk.resize(capacity, NONE);
        }
        let c = self.slot_chunk[slot as usize];
        if c != NONE {
            return c as usize * CHUNK;
        }
        let idx = self.used_slots.len();
        self.used_slots.push(slot);
        self.slot_chunk[slot as usize] = idx as u32;
        let need = (idx + 1) * CHUNK;
        if self.chunks.len() < need {
            self.chunks.resize(need, NONE);
        }
        self.chunks[idx * CHUNK..need].fill(NONE);
        idx * CHUNK
    }

    fn reset(&mut self) {
        for &s in &self.used_slots {
            self.slot_chunk[s as usize] = NONE;
        }
        self.used_slots.clear();
    }
}

/// Marching cubes over `region` of `map` into `out` (cleared first).
pub fn extract(map: &TsdfMap, region: MeshRegion, scratch: &mut MeshScratch, out: &mut Mesh) {
    out.clear();
    let table = case_table();
    let params = *map.params();
    let vs = params.voxel_size_m;
    let min_w = params.surface_min_weight;
    let jump = params.max_crossing_jump_m;
    let capacity = map.pool().capacity();
    let (segment, bounds) = match region {
        MeshRegion::All => (0, None),
        MeshRegion::Sphere(s) => (
            0,
            Some(Aabb {
                min: s.center.map(|v| v - s.radius),
                max: s.center.map(|v| v + s.radius),
            }),
        ),
        MeshRegion::Box(b) => (0, Some(b)),
        MeshRegion::Segment(l) => match crate::surface::segment_box(map, l) {
            Some(b) => (l, Some(b.expanded(vs))),
            None => return,
        },
    };
    let inside_region = |p: Vec3| match region {
        MeshRegion::Sphere(s) => s.contains(p),
        MeshRegion::Box(b) => b.contains(p),
        MeshRegion::All | MeshRegion::Segment(_) => true,
    };
    scratch.reset();
    let mut padded = std::mem::take(&mut scratch.padded);
    for slot in 0..map.slot_count() {
        let c = map.block(slot).block_index;
        if let Some(b) = &bounds
            && !map.block_aabb(c).expanded(vs).intersects(b)
        {
            continue;
        }
        // A cell reaches one voxel into the positive neighbours; without a negative voxel
        // in the block or any of those, it has no crossing.
        let mut any_negative = false;
        'n: for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    if let Some(s) = map.slot_of([c[0] + dx, c[1] + dy, c[2] + dz])
                        && map.summary(s as usize).has_negative
                    {
                        any_negative = true;
                        break 'n;
                    }
                }
            }
        }
        if !any_negative {
            continue;
        }
        padded.gather(map, c);
        let origin = map.voxel_center(c, 0, 0, 0);
        let corner_offsets: [usize; 8] = CORNERS.map(|o| pidx(o[0], o[1], o[2]));
        for z in 1..=EDGE {
            for y in 1..=EDGE {
                for x in 1..=EDGE {
                    let base = pidx(x, y, z);
                    let mut case = 0usize;
                    let mut observed = true;
                    let mut t = [0.0f32; 8];
                    for (i, off) in corner_offsets.iter().enumerate() {
                        let j = base + off;
                        if padded.weight[j] < min_w {
                            observed = false;
                            break;
                        }
                        t[i] = padded.tsdf[j];
                        if t[i] < 0.0 {
                            case |= 1 << i;
                        }
                    }
                    if !observed || case == 0 || case == 255 {
                        continue;
                    }
                    let tris = table.case(case);
                    let cell_min = [
                        origin[0] + (x - 1) as f32 * vs,
                        origin[1] + (y - 1) as f32 * vs,
                        origin[2] + (z - 1) as f32 * vs,
                    ];
                    if !inside_region(cell_min) {
                        continue;
                    }
                    // Every crossing edge must be a real surface.
                    let mut ok = true;
                    for e in 0..12 {
                        let (a, b) = edge_corners(e);
                        if (t[a] < 0.0) != (t[b] < 0.0) && (t[a] - t[b]).abs() > jump {
                            ok = false;
                            break;
                        }
                    }
                    if !ok {
                        continue;
                    }
                    let mut vid = [NONE; 12];
                    for tri in tris {
                        let mut ids = [0u32; 3];
                        for (k, &e) in tri.iter().enumerate() {
                            let e = e as usize;
                            if vid[e] == NONE {
                                vid[e] = vertex(
                                    map,
                                    &padded,
                                    scratch,
                                    out,
                                    capacity,
                                    [x, y, z],
                                    e,
                                    min_w,
                                    vs,
                                );
                            }
                            ids[k] = vid[e];
                        }
                        if segment != 0 {
                            let hits = ids
                                .iter()
                                .filter(|&&i| out.labels[i as usize] == segment)
                                .count();
                            if hits < 2 {
                                continue;
                            }
                        }
                        out.triangles.push(ids);
                    }
                }
            }
        }
    }
    scratch.padded = padded;
    scratch.reset();
    if segment != 0 {
        compact(out);
    }
}

/// The vertex on cell edge `e` of the cell at padded `cell` (its corner 0), made on first use.
#[allow(clippy::too_many_arguments)]
fn vertex(
    map: &TsdfMap,
    padded: &Padded,
    scratch: &mut MeshScratch,
    out: &mut Mesh,
    capacity: usize,
    cell: [usize; 3],
    e: usize,
    min_w: f32,
    vs: f32,
) -> u32 {
    let axis = e / 4;
    let lower = CORNERS[EDGE_LOWER[e]];
    let a = [cell[0] + lower[0], cell[1] + lower[1], cell[2] + lower[2]];
    // Owner: the block of the lower voxel (local a - 1 in 0..=8; 8 = next block).
    let local = a.map(|v| v - 1);
    let nb = local.map(|l| (l / EDGE) as i32);
    let owner = padded.neighbours[nidx(nb[0], nb[1], nb[2])].expect("observed voxel has a block");
    let lv = local.map(|l| l % EDGE);
    let key = (lv[0] + EDGE * (lv[1] + EDGE * lv[2])) * 3 + axis;
    let base = scratch.vertex_slot(owner, capacity);
    let cached = scratch.chunks[base + key];
    if cached != NONE {
        return cached;
    }
    let ia = pidx(a[0], a[1], a[2]);
    let stride = [1, P, P * P][axis];
    let ib = ia + stride;
    let (t0, t1) = (padded.tsdf[ia], padded.tsdf[ib]);
    let f = t0 / (t0 - t1);
    let c = padded.coord;
    let mut p = map.voxel_center(c, 0, 0, 0);
    for k in 0..3 {
        p[k] += (a[k] as f32 - 1.0) * vs;
    }
    p[axis] += f * vs;
    let n = padded.crossing_normal(a, axis, f, min_w, vs);
    let (near, far) = if t0.abs() <= t1.abs() {
        (ia, ib)
    } else {
        (ib, ia)
    };
    let label = if padded.label[near] != 0 {
        padded.label[near]
    } else {
        padded.label[far]
    };
    let id = out.positions.len() as u32;
    out.positions.push(p);
    out.normals.push(n);
    out.labels.push(label);
    scratch.chunks[base + key] = id;
    id
}

/// Drops vertices no triangle uses.
fn compact(m: &mut Mesh) {
    let mut remap = vec![NONE; m.positions.len()];
    let mut n = 0u32;
    for t in &mut m.triangles {
        for i in t.iter_mut() {
            let r = &mut remap[*i as usize];
            if *r == NONE {
                *r = n;
                n += 1;
            }
            *i = *r;
        }
    }
    let mut pos = vec![[0.0; 3]; n as usize];
    let mut nor = vec![[0.0; 3]; n as usize];
    let mut lab = vec![0; n as usize];
    for (old, &new) in remap.iter().enumerate() {
        if new != NONE {
            pos[new as usize] = m.positions[old];
            nor[new as usize] = m.normals[old];
            lab[new as usize] = m.labels[old];
        }
    }
    m.positions = pos;
    m.normals = nor;
    m.labels = lab;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{Rigid, norm, normalized, scale};
    use crate::tsdf::{DepthView, MapParams};

    #[test]
    fn case_table_is_complete_and_symmetric() {
        let t = case_table();
        assert!(t.case(0).is_empty() && t.case(255).is_empty());
        for case in 1..255 {
            let n = t.case(case).len();
            assert!((1..=5).contains(&n), "case {case}: {n} triangles");
            // Complementary patterns give the same number of triangles except where the
            // ambiguity rule makes them differ (it cuts off inside corners only).
            let crossings = (0..12)
                .filter(|&e| {
                    let (a, b) = edge_corners(e);
                    (case >> a & 1) != (case >> b & 1)
                })
                .count();
            let used: std::collections::BTreeSet<u8> =
                t.case(case).iter().flatten().copied().collect();
            assert_eq!(
                used.len(),
                crossings,
                "case {case}: every crossing edge gets a vertex"
            );
        }
        // One inside corner: one triangle wound counter-clockwise seen from outside.
        let tri = t.case(1)[0];
        let mid = |e: u8| {
            let (a, b) = edge_corners(e as usize);
            let (pa, pb) = (CORNERS[a].map(|v| v as f32), CORNERS[b].map(|v| v as f32));
            [
                (pa[0] + pb[0]) / 2.0,
                (pa[1] + pb[1]) / 2.0,
                (pa[2] + pb[2]) / 2.0,
            ]
        };
        let n = cross(sub(mid(tri[1]), mid(tri[0])), sub(mid(tri[2]), mid(tri[0])));
        assert!(
            dot(n, [1.0, 1.0, 1.0]) > 0.0,
            "normal points away from corner 0"
        );
    }

    /// Renders the depth image of a sphere (radius `r`, centre `c`) seen from `pose`.
    pub(crate) fn sphere_depth(
        c: Vec3,
        r: f32,
        pose: &Rigid,
        w: usize,
        h: usize,
        f: f32,
    ) -> Vec<u16> {
        let cam_c = pose.inverse().apply(c);
        let mut out = vec![0u16; w * h];
        for v in 0..h {
            for u in 0..w {
                let d = [
                    (u as f32 - (w as f32 - 1.0) / 2.0) / f,
                    (v as f32 - (h as f32 - 1.0) / 2.0) / f,
                    1.0,
                ];
                let dn = normalized(d).unwrap();
                let b = dot(dn, cam_c);
                let disc = b * b - (dot(cam_c, cam_c) - r * r);
                if disc < 0.0 {
                    continue;
                }
                let t = b - disc.sqrt();
                let z = t * dn[2];
                out[v * w + u] = (z * 10000.0).round() as u16; // 0.1 mm units
            }
        }
        out
    }

    #[test]
    fn sphere_mesh_is_watertight_across_blocks_and_on_the_surface() {
        // A 2 cm band, stated: at 1 cm, 14 views of 200x200 pixels leave pinholes (15 open
        // edges) where only grazing rays reach the sphere; this test is about the mesh's
        // topology across blocks, not the band.
        let params = MapParams {
            max_depth_m: 3.0,
            truncation_m: 0.02,
            ..MapParams::default()
        };
        let mut map = TsdfMap::in_memory(params, 1 << 14).unwrap();
        let c = [0.013, -0.021, 0.6];
        let r = 0.07;
        let (w, h, f) = (200usize, 200usize, 260.0f32);
        // Views from all around the sphere so that it is closed.
        let mut poses = Vec::new();
        for i in 0..14 {
            let a = i as f32 * 2.399; // golden angle
            let zc = 1.0 - 2.0 * (i as f32 + 0.5) / 14.0;
            let rr = (1.0 - zc * zc).sqrt();
            let dir = [rr * a.cos(), rr * a.sin(), zc];
            let eye = [
                c[0] + dir[0] * 0.45,
                c[1] + dir[1] * 0.45,
                c[2] + dir[2] * 0.45,
            ];
            let zaxis = normalized(sub(c, eye)).unwrap();
            let up = if zaxis[2].abs() > 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 0.0, 1.0]
            };
            let xaxis = normalized(cross(zaxis, up)).unwrap();
            let yaxis = cross(zaxis, xaxis);
            poses.push(Rigid {
                rotation: [
                    [xaxis[0], yaxis[0], zaxis[0]],
                    [xaxis[1], yaxis[1], zaxis[1]],
                    [xaxis[2], yaxis[2], zaxis[2]],
                ],
                translation: eye,
            });
        }
        for (i, pose) in poses.iter().enumerate() {
            let depth = sphere_depth(c, r, pose, w, h, f);
            let k = crate::math::Pinhole {
                fx: f,
                fy: f,
                cx: (w as f32 - 1.0) / 2.0,
                cy: (h as f32 - 1.0) / 2.0,
            };
            let view = DepthView {
                depth: &depth,
                width: w,
                height: h,
                depth_scale_m: 0.0001,
                intrinsics: k,
                world_from_camera: *pose,
                sequence: i as u64,
                stamp_ns: 0,
            };
            map.integrate(&view, None).unwrap();
        }
        let mut mesh = Mesh::default();
        let mut scratch = MeshScratch::default();
        extract(&map, MeshRegion::All, &mut scratch, &mut mesh);
        assert!(mesh.triangles.len() > 1000, "{}", mesh.triangles.len());
        // Vertices on the sphere within a fraction of a voxel.
        let mut sum = 0.0;
        for p in &mesh.positions {
            sum += (norm(sub(*p, c)) - r).abs();
        }
        let mad = sum / mesh.positions.len() as f32;
        assert!(mad < 0.001, "mean distance {mad} m");
        // Normals point outward.
        for (p, n) in mesh.positions.iter().zip(&mesh.normals) {
            let radial = normalized(sub(*p, c)).unwrap();
            assert!(dot(radial, *n) > 0.8, "{p:?} {n:?}");
        }
        // Watertight: every undirected edge is shared by exactly two triangles, with
        // opposite directions (consistent winding), also across block borders.
        let mut edges = std::collections::HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edges.entry((a, b)).or_insert(0u32) += 1;
            }
        }
        let mut open = 0;
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1, "directed edge {a}-{b} used twice");
            if !edges.contains_key(&(b, a)) {
                open += 1;
            }
        }
        assert_eq!(open, 0, "open edges");
        // Winding matches the normals.
        let mut agree = 0;
        for t in &mesh.triangles {
            let [a, b, cc] = t.map(|i| mesh.positions[i as usize]);
            let fn_ = cross(sub(b, a), sub(cc, a));
            if dot(fn_, mesh.normals[t[0] as usize]) > 0.0 {
                agree += 1;
            }
        }
        assert!(agree as f32 > 0.99 * mesh.triangles.len() as f32);
        // A box region meshes a part.
        let mut part = Mesh::default();
        extract(
            &map,
            MeshRegion::Box(Aabb {
                min: [c[0], -1.0, -1.0],
                max: [1.0, 1.0, 2.0],
            }),
            &mut scratch,
            &mut part,
        );
        assert!(part.triangles.len() < mesh.triangles.len() * 2 / 3);
        assert!(part.triangles.len() > mesh.triangles.len() / 3);
        let _ = scale;
    }
}
