//! Surface points with normals from the TSDF zero crossings (for grasp detection).
//!
//! A point is made on every voxel edge (between voxel centres along x, y or z) whose two
//! voxels are observed (weight at least `surface_min_weight`), have opposite TSDF signs and
//! differ by at most `max_crossing_jump_m` (larger jumps are the fronts of truncated occluded
//! regions, not surfaces): at the linear zero crossing, with the normal interpolated from the
//! two voxels' TSDF gradients (pointing out of the surface, into free space) and the label of
//! the voxel nearer to the surface (the other one's if that is unlabelled). Points are about
//! one voxel apart on the surface.

use shared_types::BLOCK_EDGE_VOXELS;

use crate::grid::{P, Padded, pidx};
use crate::math::{Aabb, Vec3};
use crate::tsdf::TsdfMap;

const EDGE: usize = BLOCK_EDGE_VOXELS;

/// One surface point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Position, world frame, metres.
    pub position: Vec3,
    /// Unit outward normal, world frame.
    pub normal: Vec3,
    /// Map label (0: unlabelled).
    pub label: u32,
    /// Confidence of the label.
    pub confidence: f32,
}

/// What a point query asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointQuery {
    /// The segment (map label); 0 = every surface point of the map.
    pub segment: u32,
    /// Also return the points of other labels within this distance of the segment's bounding
    /// box, metres (collision checks); `None`: none.
    pub scene_radius_m: Option<f32>,
    /// Only points in this box (e.g. the area of interest); `None`: everywhere.
    pub within: Option<Aabb>,
}

/// The bounding box of the surface voxels of `label` from the block summaries (`None` when
/// the label has none).
pub fn segment_box(map: &TsdfMap, label: u32) -> Option<Aabb> {
    let mut b = Aabb::EMPTY;
    let vs = map.params().voxel_size_m;
    for slot in 0..map.slot_count() {
        let s = map.summary(slot);
        for st in &s.stats[..s.len as usize] {
            if st.label == label {
                b.grow(st.min.map(|v| v as f32 * vs));
                b.grow(st.max.map(|v| (v + 1) as f32 * vs));
            }
        }
    }
    (!b.is_empty()).then(|| b.expanded(vs))
}

/// Every zero crossing of the blocks whose box intersects `region` (all blocks for `None`),
/// passed to `emit` with the padded block it came from.
pub fn for_each_crossing(
    map: &TsdfMap,
    region: Option<&Aabb>,
    scratch: &mut Padded,
    mut emit: impl FnMut(Point),
) {
    let params = *map.params();
    let vs = params.voxel_size_m;
    let min_w = params.surface_min_weight;
    let jump = params.max_crossing_jump_m;
    for slot in 0..map.slot_count() {
        let c = map.block(slot).block_index;
        if let Some(r) = region
            && !map.block_aabb(c).expanded(vs).intersects(r)
        {
            continue;
        }
        // Crossings owned by this block have their lower voxel inside it; the upper one may
        // be in a positive neighbour, so a block without negatives still counts if one of
        // them has.
        let any_negative = map.summary(slot).has_negative
            || [[1, 0, 0], [0, 1, 0], [0, 0, 1]].iter().any(|d| {
                map.slot_of([c[0] + d[0], c[1] + d[1], c[2] + d[2]])
                    .is_some_and(|s| map.summary(s as usize).has_negative)
            });
        if !any_negative {
            continue;
        }
        scratch.gather(map, c);
        let origin = map.voxel_center(c, 0, 0, 0);
        for z in 1..=EDGE {
            for y in 1..=EDGE {
                for x in 1..=EDGE {
                    let i = pidx(x, y, z);
                    let w0 = scratch.weight[i];
                    if w0 < min_w {
                        continue;
                    }
                    let t0 = scratch.tsdf[i];
                    for (axis, stride) in [1usize, P, P * P].into_iter().enumerate() {
                        let j = i + stride;
                        if scratch.weight[j] < min_w {
                            continue;
                        }
                        let t1 = scratch.tsdf[j];
                        if (t0 < 0.0) == (t1 < 0.0) || (t0 - t1).abs() > jump {
                            continue;
                        }
                        let f = t0 / (t0 - t1);
                        let mut p = [
                            origin[0] + (x - 1) as f32 * vs,
                            origin[1] + (y - 1) as f32 * vs,
                            origin[2] + (z - 1) as f32 * vs,
                        ];
                        p[axis] += f * vs;
                        if let Some(r) = region
                            && !r.contains(p)
                        {
                            continue;
                        }
                        let normal = scratch.crossing_normal([x, y, z], axis, f, min_w, vs);
                        let (near, far) = if t0.abs() <= t1.abs() { (i, j) } else { (j, i) };
                        let pick = if scratch.label[near] != 0 { near } else { far };
                        emit(Point {
                            position: p,
                            normal,
                            label: scratch.label[pick],
                            confidence: scratch.confidence[pick],
                        });
                    }
                }
            }
        }
    }
}

/// The points a query asks for, appended to `out`: first the segment's, then (with a scene
/// radius) the surrounding scene's. Returns `(segment points, scene points)`.
pub fn query_points(
    map: &TsdfMap,
    q: &PointQuery,
    scratch: &mut Padded,
    out: &mut Vec<Point>,
) -> (usize, usize) {
    let start = out.len();
    if q.segment == 0 {
        for_each_crossing(map, q.within.as_ref(), scratch, |p| out.push(p));
        return (out.len() - start, 0);
    }
    let Some(bbox) = segment_box(map, q.segment) else {
        return (0, 0);
    };
    let radius = q.scene_radius_m.unwrap_or(0.0).max(0.0);
    let mut region = bbox.expanded(radius + map.params().voxel_size_m);
    if let Some(w) = q.within {
        region = Aabb {
            min: std::array::from_fn(|k| region.min[k].max(w.min[k])),
            max: std::array::from_fn(|k| region.max[k].min(w.max[k])),
        };
    }
    let mut scene = Vec::new();
    let r2 = radius * radius;
    for_each_crossing(map, Some(&region), scratch, |p| {
        if p.label == q.segment {
            out.push(p);
        } else if q.scene_radius_m.is_some() && bbox.distance_sq(p.position) <= r2 {
            scene.push(p);
        }
    });
    let n_segment = out.len() - start;
    let n_scene = scene.len();
    out.extend(scene);
    (n_segment, n_scene)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{Pinhole, Rigid, norm, sub};
    use crate::tsdf::tests::{view, wall};
    use crate::tsdf::{LabelView, MapParams};

    #[test]
    fn wall_points_lie_on_the_wall_with_normals_towards_the_camera() {
        let mut map = TsdfMap::in_memory(MapParams::default(), 4096).unwrap();
        let (depth, k) = wall(0.5);
        let labels = vec![3u16; 160 * 120];
        let lv = LabelView {
            labels: &labels,
            width: 160,
            height: 120,
            intrinsics: k,
        };
        for i in 0..3 {
            map.integrate(&view(&depth, k, Rigid::IDENTITY, i), Some(&lv))
                .unwrap();
        }
        let mut scratch = Padded::default();
        let mut pts = Vec::new();
        let (n, scene) = query_points(
            &map,
            &PointQuery {
                segment: 0,
                scene_radius_m: None,
                within: None,
            },
            &mut scratch,
            &mut pts,
        );
        assert_eq!(scene, 0);
        assert!(n > 500, "{n}");
        // Away from the image border the points are exactly on the wall, normal -z.
        let interior: Vec<_> = pts
            .iter()
            .filter(|p| p.position[0].abs() < 0.1 && p.position[1].abs() < 0.08)
            .collect();
        assert!(!interior.is_empty());
        for p in &interior {
            assert!((p.position[2] - 0.5).abs() < 1e-3, "{p:?}");
            assert!(norm(sub(p.normal, [0.0, 0.0, -1.0])) < 0.05, "{p:?}");
        }
        // Segment query: the wall is one segment (label 1, the first one handed out).
        let mut seg = Vec::new();
        let (ns, _) = query_points(
            &map,
            &PointQuery {
                segment: 1,
                scene_radius_m: Some(0.05),
                within: None,
            },
            &mut scratch,
            &mut seg,
        );
        assert!(ns > 0 && ns <= n);
        let _ = Pinhole::from_message;
    }
}
