//! Convex hull of a 3-D point set in f64 (incremental algorithm), used for mesh collision
//! shapes.
//!
//! parry3d 0.31's quickhull (f32) drops extreme vertices of real robot meshes: on the UR5
//! collision STLs up to 1 cm of the mesh lay outside its hull, which made the "conservative"
//! hull distance larger than the mesh distance. This hull keeps every input point within
//! `2e-6 × extent` (merging of near-duplicates and a joggle into general position) of the hull (checked in the tests), then hands vertices and triangles to
//! parry as a convex mesh.

use std::collections::HashMap;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A convex hull as a closed triangle mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvexHull {
    /// Hull vertices (input points moved by at most the joggle).
    pub vertices: Vec<[f64; 3]>,
    /// Outward-facing triangles (counter-clockwise seen from outside).
    pub triangles: Vec<[u32; 3]>,
}

/// The convex hull of `input`; `None` when the points do not span a volume (thinner than
/// `MERGE_RELATIVE` of their extent in some direction).
pub fn convex_hull(input: &[[f64; 3]]) -> Option<ConvexHull> {
    if input.len() < 4 {
        return None;
    }
    let (mut lo, mut hi) = (Vector3::from(input[0]), Vector3::from(input[0]));
    for p in input {
        lo = lo.inf(&Vector3::from(*p));
        hi = hi.sup(&Vector3::from(*p));
    }
    let extent = (hi - lo).norm();
    if !(extent.is_finite() && extent > 0.0) {
        return None;
    }
    // Points closer than `MERGE_RELATIVE * extent` are merged (so that no two hull vertices
    // round to the same f32); the rest are joggled by at most `JOGGLE_RELATIVE * extent` into
    // general position (qhull's `QJ`), which removes exactly coplanar and collinear sets, the
    // cause of broken topology in incremental hulls, at a cost far below f32 resolution.
    let points = dedup(input, MERGE_RELATIVE * extent);
    if points.len() < 4 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0x4a06_61e5);
    let joggle = JOGGLE_RELATIVE * extent;
    let points: Vec<[f64; 3]> = points
        .iter()
        .map(|p| {
            let mut q = *p;
            for c in &mut q {
                *c += rng.random_range(-joggle..=joggle);
            }
            q
        })
        .collect();
    let pts: Vec<Vector3<f64>> = points.iter().map(|p| Vector3::from(*p)).collect();
    // Visibility threshold: above f64 rounding, far below the joggle.
    let eps = 1e-13 * extent;

    // Initial tetrahedron: two farthest-apart extreme points, the point farthest from their
    // line, the point farthest from their plane.
    let mut i0 = 0;
    let mut i1 = 0;
    for axis in 0..3 {
        let (mut a, mut b) = (0, 0);
        for (k, p) in pts.iter().enumerate() {
            if p[axis] < pts[a][axis] {
                a = k;
            }
            if p[axis] > pts[b][axis] {
                b = k;
            }
        }
        if (pts[b] - pts[a]).norm() > (pts[i1] - pts[i0]).norm() {
            (i0, i1) = (a, b);
        }
    }
    let dir = (pts[i1] - pts[i0]).normalize();
    let i2 = (0..pts.len()).max_by(|&a, &b| {
        let da = (pts[a] - pts[i0]).cross(&dir).norm();
        let db = (pts[b] - pts[i0]).cross(&dir).norm();
        da.total_cmp(&db)
    })?;
    if (pts[i2] - pts[i0]).cross(&dir).norm() <= MERGE_RELATIVE * extent {
        return None;
    }
    let n = (pts[i1] - pts[i0]).cross(&(pts[i2] - pts[i0])).normalize();
    let i3 = (0..pts.len()).max_by(|&a, &b| {
        (pts[a] - pts[i0])
            .dot(&n)
            .abs()
            .total_cmp(&(pts[b] - pts[i0]).dot(&n).abs())
    })?;
    if (pts[i3] - pts[i0]).dot(&n).abs() <= MERGE_RELATIVE * extent {
        return None;
    }

    let mut hull = Hull {
        pts: &pts,
        faces: Vec::new(),
        edges: HashMap::new(),
    };
    // Orient the base triangle away from the fourth point.
    let (a, b, c) = if (pts[i3] - pts[i0]).dot(&n) > 0.0 {
        (i0, i2, i1)
    } else {
        (i0, i1, i2)
    };
    hull.add_face([a, b, c]);
    hull.add_face([a, i3, b]);
    hull.add_face([b, i3, c]);
    hull.add_face([c, i3, a]);

    let mut visible: Vec<usize> = Vec::new();
    let mut horizon: Vec<(usize, usize)> = Vec::new();
    for (p, point) in pts.iter().enumerate() {
        if p == i0 || p == i1 || p == i2 || p == i3 {
            continue;
        }
        visible.clear();
        for (f, face) in hull.faces.iter().enumerate() {
            if face.alive && face.normal.dot(&(point - pts[face.v[0]])) > eps {
                visible.push(f);
            }
        }
        if visible.is_empty() {
            continue;
        }
        // Horizon: directed edges of visible faces whose twin face is not visible.
        horizon.clear();
        for &f in &visible {
            hull.faces[f].alive = false;
        }
        for &f in &visible {
            let v = hull.faces[f].v;
            for k in 0..3 {
                let (a, b) = (v[k], v[(k + 1) % 3]);
                let twin_visible = hull
                    .edges
                    .get(&(b, a))
                    .is_none_or(|&t| !hull.faces[t].alive);
                if !twin_visible {
                    horizon.push((a, b));
                }
            }
        }
        for &f in &visible {
            let v = hull.faces[f].v;
            for k in 0..3 {
                hull.edges.remove(&(v[k], v[(k + 1) % 3]));
            }
        }
        for &(a, b) in &horizon {
            hull.add_face([a, b, p]);
        }
    }

    // Compact: keep used vertices only.
    let mut remap: HashMap<usize, u32> = HashMap::new();
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    for face in hull.faces.iter().filter(|f| f.alive) {
        let mut t = [0u32; 3];
        for (k, &v) in face.v.iter().enumerate() {
            t[k] = *remap.entry(v).or_insert_with(|| {
                vertices.push(points[v]);
                (vertices.len() - 1) as u32
            });
        }
        triangles.push(t);
    }
    Some(ConvexHull {
        vertices,
        triangles,
    })
}

/// Merge distance, relative to the bounding-box diagonal.
pub const MERGE_RELATIVE: f64 = 1e-6;
/// Largest joggle per coordinate, relative to the bounding-box diagonal.
pub const JOGGLE_RELATIVE: f64 = 1e-9;
/// Every input point lies within this distance (relative to the bounding-box diagonal) of
/// the hull: merge plus joggle plus rounding.
pub const TOLERANCE_RELATIVE: f64 = 2e-6;

/// `points` without near-duplicates (closer than `eps` per axis, on a grid of cell `eps`).
fn dedup(points: &[[f64; 3]], eps: f64) -> Vec<[f64; 3]> {
    let mut seen: HashMap<[i64; 3], ()> = HashMap::new();
    let mut out = Vec::new();
    for p in points {
        let key = [
            (p[0] / eps).round() as i64,
            (p[1] / eps).round() as i64,
            (p[2] / eps).round() as i64,
        ];
        if seen.insert(key, ()).is_none() {
            out.push(*p);
        }
    }
    out
}

struct Face {
    v: [usize; 3],
    normal: Vector3<f64>,
    alive: bool,
}

struct Hull<'a> {
    pts: &'a [Vector3<f64>],
    faces: Vec<Face>,
    /// Directed edge -> the face that has it.
    edges: HashMap<(usize, usize), usize>,
}

impl Hull<'_> {
    fn add_face(&mut self, v: [usize; 3]) {
        let (a, b, c) = (self.pts[v[0]], self.pts[v[1]], self.pts[v[2]]);
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        let normal = if norm > 0.0 {
            n / norm
        } else {
            Vector3::zeros()
        };
        let f = self.faces.len();
        self.faces.push(Face {
            v,
            normal,
            alive: true,
        });
        for k in 0..3 {
            self.edges.insert((v[k], v[(k + 1) % 3]), f);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn max_violation(points: &[[f64; 3]], verts: &[[f64; 3]], tris: &[[u32; 3]]) -> f64 {
        let mut worst: f64 = f64::NEG_INFINITY;
        for p in points {
            // Inside a convex hull: on the inner side of every face plane.
            let mut outside: f64 = f64::NEG_INFINITY;
            for t in tris {
                let (a, b, c) = (
                    Vector3::from(verts[t[0] as usize]),
                    Vector3::from(verts[t[1] as usize]),
                    Vector3::from(verts[t[2] as usize]),
                );
                let n = (b - a).cross(&(c - a));
                if n.norm() == 0.0 {
                    continue;
                }
                outside = outside.max(n.normalize().dot(&(Vector3::from(*p) - a)));
            }
            worst = worst.max(outside);
        }
        worst
    }

    #[test]
    fn cube_with_interior_and_duplicate_points() {
        let mut pts = Vec::new();
        for x in [0.0, 1.0] {
            for y in [0.0, 2.0] {
                for z in [0.0, 3.0] {
                    pts.push([x, y, z]);
                    pts.push([x, y, z]);
                }
            }
        }
        pts.push([0.5, 1.0, 1.5]);
        pts.push([0.5, 0.0, 1.5]); // on a face
        let ConvexHull {
            vertices: v,
            triangles: t,
        } = convex_hull(&pts).unwrap();
        assert_eq!(v.len(), 8);
        assert_eq!(t.len(), 12);
        assert!(max_violation(&pts, &v, &t) <= TOLERANCE_RELATIVE * 14f64.sqrt());
        // Volume by the divergence theorem: 6.
        let vol: f64 = t
            .iter()
            .map(|t| {
                let (a, b, c) = (
                    Vector3::from(v[t[0] as usize]),
                    Vector3::from(v[t[1] as usize]),
                    Vector3::from(v[t[2] as usize]),
                );
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum();
        assert!((vol - 6.0).abs() < 1e-6, "{vol}");
    }

    #[test]
    fn random_clouds_are_enclosed() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let pts: Vec<[f64; 3]> = (0..300)
                .map(|_| {
                    let v = Vector3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    );
                    // On and inside a sphere of radius 0.1 m.
                    let r = if rng.random_bool(0.5) { 0.1 } else { 0.05 };
                    (v.normalize() * r).into()
                })
                .collect();
            let ConvexHull {
                vertices: v,
                triangles: t,
            } = convex_hull(&pts).unwrap();
            assert!(max_violation(&pts, &v, &t) <= TOLERANCE_RELATIVE * 0.35);
            // Closed manifold: every directed edge has its twin.
            let edges: std::collections::HashSet<(u32, u32)> = t
                .iter()
                .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
                .collect();
            assert!(edges.iter().all(|&(a, b)| edges.contains(&(b, a))));
        }
    }

    #[test]
    fn flat_input_has_no_hull() {
        let pts = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
        ];
        assert!(convex_hull(&pts).is_none());
    }
}
