//! Exact separation distances between triangles and between a triangle and a box, in f64,
//! plugged into parry's BVH traversal through a query dispatcher.
//!
//! parry3d 0.31 computes these with GJK, which stops at a relative gap of
//! `sqrt(10 f32::EPSILON)` on squared distances: on the UR5 and Panda meshes its distances
//! ran up to 0.5 mm (0.5 %) above coal's. Two disjoint convex polytopes are closest at a
//! vertex–face or an edge–edge pair, so the exact distance is the minimum over those feature
//! pairs (and 0 when an edge of one crosses the other). Everything else is delegated to
//! parry's [`DefaultQueryDispatcher`].

use nalgebra::{Isometry3, Point3};
use parry3d::math::{Pose, Real, Vector};
use parry3d::query::details::ShapeCastOptions;
use parry3d::query::{
    ClosestPoints, Contact, DefaultQueryDispatcher, NonlinearRigidMotion, QueryDispatcher,
    ShapeCastHit, ShapeDistance, ShapeIntersection, Unsupported,
};
use parry3d::shape::{Cuboid, Shape, TriMesh, Triangle};

use crate::parry_bridge::pose_from_parry;

/// parry's default dispatcher with exact triangle–triangle and triangle–box distances.
#[derive(Debug, Clone, Copy)]
pub struct ExactDispatcher;

/// Plain f64 3-vectors: these functions run millions of times per mesh query, also in debug
/// builds, where nalgebra's generic layers cost an order of magnitude.
type P = [f64; 3];

#[inline(always)]
fn sub(a: &P, b: &P) -> P {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
fn add_scaled(a: &P, d: &P, s: f64) -> P {
    [a[0] + d[0] * s, a[1] + d[1] * s, a[2] + d[2] * s]
}
#[inline(always)]
fn dot(a: &P, b: &P) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
fn cross(a: &P, b: &P) -> P {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline(always)]
fn norm_sq(a: &P) -> f64 {
    dot(a, a)
}

fn p(v: Vector) -> P {
    [v.x as f64, v.y as f64, v.z as f64]
}

fn transform(m: &Isometry3<f64>, q: &P) -> P {
    (m * Point3::new(q[0], q[1], q[2])).coords.into()
}

/// Closest points of segments `p1 q1` and `p2 q2` (Ericson, Real-Time Collision Detection 5.1.9):
/// squared distance.
fn segment_segment_sq(p1: &P, q1: &P, p2: &P, q2: &P) -> f64 {
    let d1 = sub(q1, p1);
    let d2 = sub(q2, p2);
    let r = sub(p1, p2);
    let a = norm_sq(&d1);
    let e = norm_sq(&d2);
    let f = dot(&d2, &r);
    if a <= f64::EPSILON && e <= f64::EPSILON {
        return norm_sq(&r);
    }
    let (s, t);
    if a <= f64::EPSILON {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = dot(&d1, &r);
        if e <= f64::EPSILON {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = dot(&d1, &d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > 0.0 {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    norm_sq(&sub(&add_scaled(p1, &d1, s), &add_scaled(p2, &d2, t)))
}

/// Closest point of triangle `abc` to `q` (Ericson 5.1.5).
fn closest_on_triangle(q: &P, a: &P, b: &P, c: &P) -> P {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(q, a);
    let d1 = dot(&ab, &ap);
    let d2 = dot(&ac, &ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = sub(q, b);
    let d3 = dot(&ab, &bp);
    let d4 = dot(&ac, &bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return add_scaled(a, &ab, d1 / (d1 - d3));
    }
    let cp = sub(q, c);
    let d5 = dot(&ab, &cp);
    let d6 = dot(&ac, &cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return add_scaled(a, &ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return add_scaled(b, &sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    add_scaled(&add_scaled(a, &ab, vb * denom), &ac, vc * denom)
}

fn point_triangle_sq(q: &P, t: &[P; 3]) -> f64 {
    norm_sq(&sub(&closest_on_triangle(q, &t[0], &t[1], &t[2]), q))
}

/// Whether segment `s0 s1` crosses triangle `abc` (non-parallel case; parallel segments are
/// covered by the edge–edge and vertex–face distances).
fn segment_crosses_triangle(s0: &P, s1: &P, a: &P, b: &P, c: &P) -> bool {
    let n = cross(&sub(b, a), &sub(c, a));
    let d0 = dot(&n, &sub(s0, a));
    let d1 = dot(&n, &sub(s1, a));
    if d0 * d1 > 0.0 || d0 == d1 {
        return false;
    }
    let x = add_scaled(s0, &sub(s1, s0), d0 / (d0 - d1));
    let inside = |u: &P, v: &P| dot(&n, &cross(&sub(v, u), &sub(&x, u))) >= 0.0;
    inside(a, b) && inside(b, c) && inside(c, a)
}

fn triangle_triangle(t1: [P; 3], t2: [P; 3]) -> f64 {
    let edges = |t: &[P; 3]| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])];
    for (s0, s1) in edges(&t1) {
        if segment_crosses_triangle(&s0, &s1, &t2[0], &t2[1], &t2[2]) {
            return 0.0;
        }
    }
    for (s0, s1) in edges(&t2) {
        if segment_crosses_triangle(&s0, &s1, &t1[0], &t1[1], &t1[2]) {
            return 0.0;
        }
    }
    let mut best = f64::INFINITY;
    for q in &t1 {
        best = best.min(point_triangle_sq(q, &t2));
    }
    for q in &t2 {
        best = best.min(point_triangle_sq(q, &t1));
    }
    for (a0, a1) in edges(&t1) {
        for (b0, b1) in edges(&t2) {
            best = best.min(segment_segment_sq(&a0, &a1, &b0, &b1));
        }
    }
    best.sqrt()
}

/// Whether segment `s0 s1` meets the box `|x| <= h` (slab clipping).
fn segment_hits_box(s0: &P, s1: &P, h: &P) -> bool {
    let d = sub(s1, s0);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        if d[k].abs() < 1e-300 {
            if s0[k].abs() > h[k] {
                return false;
            }
        } else {
            let (mut ta, mut tb) = ((-h[k] - s0[k]) / d[k], (h[k] - s0[k]) / d[k]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

/// Distance between triangle `t` (box frame) and the box `|x| <= h`.
fn triangle_box(t: [P; 3], h: &P) -> f64 {
    let corner = |i: usize| {
        [
            if i & 1 == 0 { -h[0] } else { h[0] },
            if i & 2 == 0 { -h[1] } else { h[1] },
            if i & 4 == 0 { -h[2] } else { h[2] },
        ]
    };
    let corners: [P; 8] = std::array::from_fn(corner);
    // The 12 edges: corner pairs differing in one bit.
    const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (2, 3),
        (4, 5),
        (6, 7),
        (0, 2),
        (1, 3),
        (4, 6),
        (5, 7),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];
    let tri_edges = [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])];
    for (s0, s1) in &tri_edges {
        if segment_hits_box(s0, s1, h) {
            return 0.0;
        }
    }
    for &(i, j) in &EDGES {
        if segment_crosses_triangle(&corners[i], &corners[j], &t[0], &t[1], &t[2]) {
            return 0.0;
        }
    }
    let mut best = f64::INFINITY;
    for q in &t {
        let clamped = [
            q[0].clamp(-h[0], h[0]),
            q[1].clamp(-h[1], h[1]),
            q[2].clamp(-h[2], h[2]),
        ];
        best = best.min(norm_sq(&sub(q, &clamped)));
    }
    for q in &corners {
        best = best.min(point_triangle_sq(q, &t));
    }
    for (a0, a1) in &tri_edges {
        for &(i, j) in &EDGES {
            best = best.min(segment_segment_sq(a0, a1, &corners[i], &corners[j]));
        }
    }
    best.sqrt()
}

/// A triangle in a common frame with its bounding box.
struct Tri {
    v: [P; 3],
    lo: P,
    hi: P,
}

impl Tri {
    fn new(v: [P; 3]) -> Tri {
        let lo = std::array::from_fn(|k| v[0][k].min(v[1][k]).min(v[2][k]));
        let hi = std::array::from_fn(|k| v[0][k].max(v[1][k]).max(v[2][k]));
        Tri { v, lo, hi }
    }

    fn centroid(&self, k: usize) -> f64 {
        self.v[0][k] + self.v[1][k] + self.v[2][k]
    }
}

/// Distance between the boxes `[lo1, hi1]` and `[lo2, hi2]` (0 when they overlap).
fn box_box(lo1: &P, hi1: &P, lo2: &P, hi2: &P) -> f64 {
    let d: P = std::array::from_fn(|k| (lo1[k] - hi2[k]).max(0.0).max(lo2[k] - hi1[k]));
    norm_sq(&d).sqrt()
}

/// An AABB tree over triangles, built in the common frame of the query (the second mesh's
/// vertices are transformed first), so that box–box distances are valid lower bounds.
struct BoxTree {
    tris: Vec<Tri>,
    nodes: Vec<Node>,
}

struct Node {
    lo: P,
    hi: P,
    /// Leaf: triangle range; inner: child node indices.
    range_or_children: (usize, usize),
    leaf: bool,
}

impl Node {
    fn size(&self) -> f64 {
        norm_sq(&sub(&self.hi, &self.lo))
    }
}

const LEAF_SIZE: usize = 4;

impl BoxTree {
    fn new(mut tris: Vec<Tri>) -> BoxTree {
        let mut nodes = Vec::with_capacity(2 * tris.len() / LEAF_SIZE + 1);
        let n = tris.len();
        Self::build(&mut tris, 0, n, &mut nodes);
        BoxTree { tris, nodes }
    }

    fn build(tris: &mut [Tri], start: usize, end: usize, nodes: &mut Vec<Node>) -> usize {
        let slice = &mut tris[start..end];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for t in slice.iter() {
            for k in 0..3 {
                lo[k] = lo[k].min(t.lo[k]);
                hi[k] = hi[k].max(t.hi[k]);
            }
        }
        let id = nodes.len();
        nodes.push(Node {
            lo,
            hi,
            range_or_children: (start, end),
            leaf: true,
        });
        if end - start > LEAF_SIZE {
            let axis = (0..3)
                .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
                .unwrap_or(0);
            let mid = (end - start) / 2;
            slice.select_nth_unstable_by(mid, |x, y| x.centroid(axis).total_cmp(&y.centroid(axis)));
            let left = Self::build(tris, start, start + mid, nodes);
            let right = Self::build(tris, start + mid, end, nodes);
            nodes[id].range_or_children = (left, right);
            nodes[id].leaf = false;
        }
        id
    }
}

/// A node pair ordered by its lower bound (smallest first in the max-heap).
struct Candidate(f64, usize, usize);

impl PartialEq for Candidate {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}
impl Eq for Candidate {}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Candidate {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.0.total_cmp(&self.0)
    }
}

/// Exact distance between two triangle meshes (`m12` places mesh 2 in mesh 1's frame).
///
/// parry's composite–composite traversal restarts the second mesh's BVH for every leaf of the
/// first without the global bound, which costs about n×m triangle pairs on robot links. Here
/// a best-first traversal of node pairs of two AABB trees stops as soon as the smallest
/// lower bound reaches the best distance found.
fn trimesh_trimesh(m12: &Isometry3<f64>, m1: &TriMesh, m2: &TriMesh, upper_bound: f64) -> f64 {
    let load = |m: &TriMesh, pose: Option<&Isometry3<f64>>| -> Vec<Tri> {
        let verts: Vec<P> = m
            .vertices()
            .iter()
            .map(|v| match pose {
                Some(pose) => transform(pose, &p(*v)),
                None => p(*v),
            })
            .collect();
        m.indices()
            .iter()
            .map(|t| Tri::new(t.map(|i| verts[i as usize])))
            .collect()
    };
    let a = BoxTree::new(load(m1, None));
    let b = BoxTree::new(load(m2, Some(m12)));
    if a.tris.is_empty() || b.tris.is_empty() {
        return f64::INFINITY;
    }
    let bound = |x: &Node, y: &Node| box_box(&x.lo, &x.hi, &y.lo, &y.hi);
    let mut heap = std::collections::BinaryHeap::new();
    heap.push(Candidate(bound(&a.nodes[0], &b.nodes[0]), 0, 0));
    // Pairs that cannot beat a known upper bound are never visited; `best` stays at the bound
    // only if the bound was not an upper bound after all, which the caller checks.
    let mut best = upper_bound;
    while let Some(Candidate(lb, na, nb)) = heap.pop() {
        if lb >= best {
            break;
        }
        let (x, y) = (&a.nodes[na], &b.nodes[nb]);
        match (x.leaf, y.leaf) {
            (true, true) => {
                for ta in &a.tris[x.range_or_children.0..x.range_or_children.1] {
                    for tb in &b.tris[y.range_or_children.0..y.range_or_children.1] {
                        if box_box(&ta.lo, &ta.hi, &tb.lo, &tb.hi) < best {
                            best = best.min(triangle_triangle(ta.v, tb.v));
                        }
                    }
                }
                if best == 0.0 {
                    return 0.0;
                }
            }
            // Split the larger (or the only inner) node.
            (false, true) | (false, false) if y.leaf || x.size() >= y.size() => {
                for child in [x.range_or_children.0, x.range_or_children.1] {
                    let lb = bound(&a.nodes[child], y);
                    if lb < best {
                        heap.push(Candidate(lb, child, nb));
                    }
                }
            }
            _ => {
                for child in [y.range_or_children.0, y.range_or_children.1] {
                    let lb = bound(x, &b.nodes[child]);
                    if lb < best {
                        heap.push(Candidate(lb, na, child));
                    }
                }
            }
        }
    }
    best
}

/// Exact distance between two triangle meshes given an upper bound on it (for instance a GJK
/// distance between solids they bound), which prunes the traversal to the pairs that can
/// still be closer. Falls back to the unbounded search if the bound was too low.
pub(crate) fn trimesh_distance_with_bound(
    pos12: &Pose,
    m1: &TriMesh,
    m2: &TriMesh,
    upper_bound: f64,
) -> f64 {
    let m12 = pose_from_parry(pos12);
    let d = trimesh_trimesh(&m12, m1, m2, upper_bound);
    if d < upper_bound {
        d
    } else {
        trimesh_trimesh(&m12, m1, m2, f64::INFINITY)
    }
}

fn tri(t: &Triangle) -> [P; 3] {
    [p(t.a), p(t.b), p(t.c)]
}

fn distance_value(d: f64) -> ShapeDistance {
    ShapeDistance {
        distance: d as Real,
        subshape1: 0,
        subshape2: 0,
    }
}

impl QueryDispatcher for ExactDispatcher {
    fn intersection_test(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
    ) -> Result<ShapeIntersection, Unsupported> {
        DefaultQueryDispatcher.intersection_test(pos12, g1, g2)
    }

    fn distance(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
    ) -> Result<ShapeDistance, Unsupported> {
        let m12 = pose_from_parry(pos12);
        if let (Some(m1), Some(m2)) = (g1.as_trimesh(), g2.as_trimesh()) {
            return Ok(distance_value(trimesh_trimesh(&m12, m1, m2, f64::INFINITY)));
        }
        if let (Some(t1), Some(t2)) = (g1.as_triangle(), g2.as_triangle()) {
            let t2 = tri(t2).map(|q| transform(&m12, &q));
            return Ok(distance_value(triangle_triangle(tri(t1), t2)));
        }
        if let (Some(t1), Some(c2)) = (g1.as_triangle(), g2.as_cuboid()) {
            let m21 = m12.inverse();
            return Ok(distance_value(triangle_box(
                tri(t1).map(|q| transform(&m21, &q)),
                &half(c2),
            )));
        }
        if let (Some(c1), Some(t2)) = (g1.as_cuboid(), g2.as_triangle()) {
            return Ok(distance_value(triangle_box(
                tri(t2).map(|q| transform(&m12, &q)),
                &half(c1),
            )));
        }
        if let Some(c1) = g1.as_composite_shape() {
            return Ok(parry3d::query::details::distance_composite_shape_shape(
                self, pos12, c1, g2,
            ));
        }
        if let Some(c2) = g2.as_composite_shape() {
            return Ok(parry3d::query::details::distance_shape_composite_shape(
                self, pos12, g1, c2,
            ));
        }
        DefaultQueryDispatcher.distance(pos12, g1, g2)
    }

    fn contact(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        prediction: Real,
    ) -> Result<Option<Contact>, Unsupported> {
        DefaultQueryDispatcher.contact(pos12, g1, g2, prediction)
    }

    fn closest_points(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        max_dist: Real,
    ) -> Result<ClosestPoints, Unsupported> {
        DefaultQueryDispatcher.closest_points(pos12, g1, g2, max_dist)
    }

    fn cast_shapes(
        &self,
        pos12: &Pose,
        local_vel12: Vector,
        g1: &dyn Shape,
        g2: &dyn Shape,
        options: ShapeCastOptions,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        DefaultQueryDispatcher.cast_shapes(pos12, local_vel12, g1, g2, options)
    }

    fn cast_shapes_nonlinear(
        &self,
        motion1: &NonlinearRigidMotion,
        g1: &dyn Shape,
        motion2: &NonlinearRigidMotion,
        g2: &dyn Shape,
        start_time: Real,
        end_time: Real,
        stop_at_penetration: bool,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        DefaultQueryDispatcher.cast_shapes_nonlinear(
            motion1,
            g1,
            motion2,
            g2,
            start_time,
            end_time,
            stop_at_penetration,
        )
    }
}

fn half(c: &Cuboid) -> P {
    p(c.half_extents)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};

    #[allow(non_snake_case)]
    fn Pn(x: f64, y: f64, z: f64) -> P {
        [x, y, z]
    }

    fn random_triangle(rng: &mut impl Rng, center: Vector3<f64>, size: f64) -> [P; 3] {
        std::array::from_fn(|_| {
            let v = center
                + Vector3::new(
                    rng.random_range(-size..size),
                    rng.random_range(-size..size),
                    rng.random_range(-size..size),
                );
            [v.x, v.y, v.z]
        })
    }

    /// Brute force: densely sampled points of both triangles (an upper bound within the
    /// sampling step).
    fn sampled(t1: &[P; 3], t2: &[P; 3], n: usize) -> f64 {
        let pts = |t: &[P; 3]| {
            let mut v = Vec::new();
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (u, w) = (i as f64 / n as f64, j as f64 / n as f64);
                    v.push(add_scaled(
                        &add_scaled(&t[0], &sub(&t[1], &t[0]), u),
                        &sub(&t[2], &t[0]),
                        w,
                    ));
                }
            }
            v
        };
        let (a, b) = (pts(t1), pts(t2));
        a.iter()
            .flat_map(|x| b.iter().map(move |y| norm_sq(&sub(x, y)).sqrt()))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn triangle_triangle_matches_sampling_and_detects_crossing() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..40 {
            let t1 = random_triangle(&mut rng, Vector3::zeros(), 1.0);
            let offset = Vector3::new(rng.random_range(0.0..3.0), 0.0, 0.0);
            let t2 = random_triangle(&mut rng, offset, 1.0);
            let exact = triangle_triangle(t1, t2);
            let brute = sampled(&t1, &t2, 30);
            // Sampling overestimates by at most ~the step (2 * 2 / 30) and never underestimates.
            assert!(exact <= brute + 1e-12, "{exact} > {brute}");
            assert!(brute - exact < 0.15, "{exact} vs {brute}");
        }
        // Two crossing triangles.
        let a = [Pn(-1.0, 0.0, -1.0), Pn(1.0, 0.0, -1.0), Pn(0.0, 0.0, 1.0)];
        let b = [Pn(0.0, -1.0, 0.0), Pn(0.0, 1.0, 0.0), Pn(0.1, 0.0, 2.0)];
        assert_eq!(triangle_triangle(a, b), 0.0);
        // Parallel triangles 0.3 apart.
        let c = a.map(|q| [q[0], q[1] + 0.3, q[2]]);
        assert!((triangle_triangle(a, c) - 0.3).abs() < 1e-15);
    }

    #[test]
    fn triangle_box_by_hand() {
        let h = [0.5, 0.5, 0.5];
        // Triangle above the top face.
        let t = [Pn(-0.2, -0.2, 0.8), Pn(0.2, -0.2, 0.8), Pn(0.0, 0.3, 0.9)];
        assert!((triangle_box(t, &h) - 0.3).abs() < 1e-15);
        // Edge-edge: a triangle edge parallel to y passing near the box edge at x = z = 0.5.
        let t = [Pn(0.7, -1.0, 0.7), Pn(0.7, 1.0, 0.7), Pn(2.0, 0.0, 2.0)];
        assert!((triangle_box(t, &h) - (0.08f64).sqrt()).abs() < 1e-15);
        // Big triangle slicing through the box without any vertex inside.
        let t = [Pn(-5.0, -5.0, 0.0), Pn(5.0, -5.0, 0.0), Pn(0.0, 5.0, 0.0)];
        assert_eq!(triangle_box(t, &h), 0.0);
        // A long edge piercing two faces.
        let t = [Pn(-3.0, 0.1, 0.0), Pn(3.0, 0.1, 0.0), Pn(0.0, 0.1, 7.0)];
        assert_eq!(triangle_box(t, &h), 0.0);
    }

    #[test]
    fn pruned_mesh_distance_equals_all_pairs() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let soup = |rng: &mut rand_chacha::ChaCha8Rng, n: usize| {
            let mut vertices = Vec::new();
            let mut indices = Vec::new();
            for i in 0..n {
                for v in random_triangle(rng, Vector3::zeros(), 0.3) {
                    vertices.push(Vector::new(v[0] as f32, v[1] as f32, v[2] as f32));
                }
                let k = 3 * i as u32;
                indices.push([k, k + 1, k + 2]);
            }
            TriMesh::new(vertices, indices).unwrap()
        };
        for _ in 0..10 {
            let (m1, m2) = (soup(&mut rng, 40), soup(&mut rng, 30));
            let m12 = Isometry3::new(
                Vector3::new(rng.random_range(0.5..1.5), rng.random_range(-0.3..0.3), 0.0),
                Vector3::new(0.0, 0.0, rng.random_range(-1.0..1.0)),
            );
            let fast = trimesh_trimesh(&m12, &m1, &m2, f64::INFINITY);
            assert_eq!(trimesh_trimesh(&m12, &m1, &m2, fast * 1.01 + 1e-9), fast);
            let mut brute = f64::INFINITY;
            for t1 in m1.indices() {
                for t2 in m2.indices() {
                    let a = t1.map(|i| p(m1.vertices()[i as usize]));
                    let b = t2.map(|i| transform(&m12, &p(m2.vertices()[i as usize])));
                    brute = brute.min(triangle_triangle(a, b));
                }
            }
            assert_eq!(fast, brute);
        }
    }

    #[test]
    fn dispatcher_agrees_with_parry_on_simple_shapes() {
        use parry3d::shape::{Cuboid, Triangle};
        let tri = Triangle::new(
            Vector::new(0.0, 0.0, 1.0),
            Vector::new(1.0, 0.0, 1.0),
            Vector::new(0.0, 1.0, 1.2),
        );
        let cub = Cuboid::new(Vector::new(0.5, 0.5, 0.5));
        let pos12 = Pose::IDENTITY;
        let exact = ExactDispatcher
            .distance(&pos12, &tri, &cub)
            .unwrap()
            .distance;
        let parry = DefaultQueryDispatcher
            .distance(&pos12, &tri, &cub)
            .unwrap()
            .distance;
        assert!(
            (exact - 0.5).abs() < 1e-6 && (parry - exact).abs() < 1e-3,
            "{exact} {parry}"
        );
        let flipped = ExactDispatcher
            .distance(&pos12, &cub, &tri)
            .unwrap()
            .distance;
        assert!((flipped - exact).abs() < 1e-7);
    }
}
