//! The environment the robot must not touch: a distance grid (lower bounds of the distance
//! to the nearest obstacle at regular nodes) plus an optional floor half-space.
//!
//! # What a node holds
//!
//! Node `n` stores `d(n) <= dist(n, obstacles)` (capped at `max_distance_m`, negative
//! inside). Because the distance to a set is 1-Lipschitz, any point `p` then has
//! `dist(p, obstacles) >= d(n) - |p - n|` for every node `n`; [`DistanceGrid::lower_bound`]
//! takes the best of the eight nodes around `p`. So a sphere of radius `r` whose centre has a
//! lower bound above `r` is certainly free: the check is conservative, never optimistic.
//!
//! # Builders
//!
//! - [`GridBuilder::add_shape`]: exact signed distances of analytic solids ([`SolidShape`]:
//!   box, sphere, cylinder or pipe, truncated cone, torus, capsule chain, height field,
//!   rectangle), evaluated at the nodes within `max_distance_m` of the shape's bounding box;
//! - [`GridBuilder::add_points`]: obstacle points (map voxels, mesh samples), each with an
//!   inflation radius (half the voxel diagonal for a voxel); the points seed their nearest
//!   node and an exact Euclidean distance transform (Felzenszwalb–Huttenlocher, separable
//!   lower envelope of parabolas) gives the distance to the nearest seed, from which the
//!   seed rounding (half a node diagonal) and the inflation are subtracted. A grid of points
//!   only also keeps the points, bucketed by node: where the node bound falls short of what
//!   a query needs (near an obstacle, where it is up to half a node diagonal, 17 mm at 2 cm
//!   nodes, too low), the distance to the points within reach is computed exactly, so that
//!   a clearance of a few millimetres means a few millimetres, not two centimetres.
//!
//! Obstacles outside the grid's box are ignored (counted in [`BuildStats`]).

use nalgebra::{Isometry3, Point3, Vector2, Vector3};

/// An analytic solid in its own frame (see [`GridBuilder::add_shape`]).
#[derive(Debug, Clone, PartialEq)]
pub enum SolidShape {
    /// Box with half extents along local x, y, z, centred.
    Box {
        /// Half edge lengths, m.
        half_extents_m: [f64; 3],
    },
    /// Sphere around the origin.
    Sphere {
        /// Radius, m.
        radius_m: f64,
    },
    /// Cylinder along local z, centred; a pipe (annulus) when `inner_radius_m > 0`.
    Cylinder {
        /// Outer radius, m.
        radius_m: f64,
        /// Inner radius, m (0: solid).
        inner_radius_m: f64,
        /// Length, m.
        length_m: f64,
    },
    /// Truncated cone: base disc `radius_m` at z = 0, top disc `top_radius_m` at z = length.
    Cone {
        /// Base radius, m.
        radius_m: f64,
        /// Top radius, m.
        top_radius_m: f64,
        /// Height, m.
        length_m: f64,
    },
    /// Torus around local z.
    Torus {
        /// Radius of the tube's centre circle, m.
        major_radius_m: f64,
        /// Tube radius, m.
        minor_radius_m: f64,
    },
    /// Capsules through the points.
    CapsuleChain {
        /// Radius, m.
        radius_m: f64,
        /// At least two points, local frame, m.
        points_m: Vec<[f64; 3]>,
    },
    /// The solid below a height field `z = h(x, y)` over a centred rectangle (bottomless),
    /// `h` a sum of Gaussian bumps.
    Heightfield {
        /// Edge lengths along x and y, m.
        extent_m: [f64; 2],
        /// Bumps `(x, y, height, sigma)`, m.
        bumps: Vec<[f64; 4]>,
    },
    /// A thin rectangle in the local xy plane, centred.
    Rectangle {
        /// Edge lengths, m.
        extent_m: [f64; 2],
    },
}

impl SolidShape {
    /// Signed distance (or a lower bound of it: height fields) from local point `p`, m.
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        match self {
            SolidShape::Box { half_extents_m: h } => {
                let q = Vector3::new(p.x.abs() - h[0], p.y.abs() - h[1], p.z.abs() - h[2]);
                let outside = q.map(|v| v.max(0.0)).norm();
                outside + q.x.max(q.y).max(q.z).min(0.0)
            }
            SolidShape::Sphere { radius_m } => p.coords.norm() - radius_m,
            SolidShape::Cylinder {
                radius_m,
                inner_radius_m,
                length_m,
            } => {
                let r = p.x.hypot(p.y);
                let c = 0.5 * (radius_m + inner_radius_m);
                let hr = 0.5 * (radius_m - inner_radius_m);
                box2(Vector2::new(r - c, p.z), Vector2::new(hr, 0.5 * length_m))
            }
            SolidShape::Cone {
                radius_m,
                top_radius_m,
                length_m,
            } => {
                let q = Vector2::new(p.x.hypot(p.y), p.z);
                let poly = [
                    Vector2::new(0.0, 0.0),
                    Vector2::new(*radius_m, 0.0),
                    Vector2::new(*top_radius_m, *length_m),
                    Vector2::new(0.0, *length_m),
                ];
                convex_polygon2(&poly, q)
            }
            SolidShape::Torus {
                major_radius_m,
                minor_radius_m,
            } => (p.x.hypot(p.y) - major_radius_m).hypot(p.z) - minor_radius_m,
            SolidShape::CapsuleChain { radius_m, points_m } => {
                let mut best = f64::INFINITY;
                for w in points_m.windows(2) {
                    let (a, b) = (Point3::from(w[0]), Point3::from(w[1]));
                    best = best.min(crate::cartesian::distance_to_segment(p, &a, &b));
                }
                best - radius_m
            }
            SolidShape::Heightfield { extent_m, bumps } => {
                let (hx, hy) = (0.5 * extent_m[0], 0.5 * extent_m[1]);
                let dx = (p.x.abs() - hx).max(0.0);
                let dy = (p.y.abs() - hy).max(0.0);
                let max_h: f64 = bumps.iter().map(|b| b[2].max(0.0)).sum();
                if dx > 0.0 || dy > 0.0 {
                    // Beside the field: at least the lateral gap (and the height above the
                    // highest possible surface point).
                    return dx.hypot(dy).hypot((p.z - max_h).max(0.0));
                }
                let h = heightfield_height(bumps, p.x, p.y);
                // |grad h| <= sum |h_i| / sigma_i * e^(-1/2): the vertical gap over
                // sqrt(1 + g^2) is a lower bound of the distance to the surface.
                let g: f64 = bumps
                    .iter()
                    .map(|b| b[2].abs() / b[3] * (-0.5f64).exp())
                    .sum();
                (p.z - h) / (1.0 + g * g).sqrt()
            }
            SolidShape::Rectangle { extent_m } => {
                let dx = (p.x.abs() - 0.5 * extent_m[0]).max(0.0);
                let dy = (p.y.abs() - 0.5 * extent_m[1]).max(0.0);
                Vector3::new(dx, dy, p.z).norm()
            }
        }
    }

    /// Local axis-aligned bounding box `(min, max)`, m.
    pub fn local_bounds(&self) -> ([f64; 3], [f64; 3]) {
        match self {
            SolidShape::Box { half_extents_m: h } => ([-h[0], -h[1], -h[2]], *h),
            SolidShape::Sphere { radius_m: r } => ([-r, -r, -r], [*r, *r, *r]),
            SolidShape::Cylinder {
                radius_m: r,
                length_m: l,
                ..
            } => ([-r, -r, -0.5 * l], [*r, *r, 0.5 * l]),
            SolidShape::Cone {
                radius_m,
                top_radius_m,
                length_m,
            } => {
                let r = radius_m.max(*top_radius_m);
                ([-r, -r, 0.0], [r, r, *length_m])
            }
            SolidShape::Torus {
                major_radius_m,
                minor_radius_m,
            } => {
                let r = major_radius_m + minor_radius_m;
                ([-r, -r, -minor_radius_m], [r, r, *minor_radius_m])
            }
            SolidShape::CapsuleChain { radius_m, points_m } => {
                let mut lo = [f64::INFINITY; 3];
                let mut hi = [f64::NEG_INFINITY; 3];
                for p in points_m {
                    for i in 0..3 {
                        lo[i] = lo[i].min(p[i] - radius_m);
                        hi[i] = hi[i].max(p[i] + radius_m);
                    }
                }
                (lo, hi)
            }
            SolidShape::Heightfield { extent_m, bumps } => {
                let max_h: f64 = bumps.iter().map(|b| b[2].max(0.0)).sum();
                let min_h: f64 = bumps.iter().map(|b| b[2].min(0.0)).sum();
                (
                    [-0.5 * extent_m[0], -0.5 * extent_m[1], min_h - 1.0],
                    [0.5 * extent_m[0], 0.5 * extent_m[1], max_h],
                )
            }
            SolidShape::Rectangle { extent_m } => (
                [-0.5 * extent_m[0], -0.5 * extent_m[1], 0.0],
                [0.5 * extent_m[0], 0.5 * extent_m[1], 0.0],
            ),
        }
    }
}

/// Height of a field of Gaussian bumps `(x, y, height, sigma)` at `(x, y)`.
pub fn heightfield_height(bumps: &[[f64; 4]], x: f64, y: f64) -> f64 {
    bumps
        .iter()
        .map(|b| {
            let d2 = (x - b[0]).powi(2) + (y - b[1]).powi(2);
            b[2] * (-d2 / (2.0 * b[3] * b[3])).exp()
        })
        .sum()
}

fn box2(p: Vector2<f64>, h: Vector2<f64>) -> f64 {
    let q = Vector2::new(p.x.abs() - h.x, p.y.abs() - h.y);
    q.map(|v| v.max(0.0)).norm() + q.x.max(q.y).min(0.0)
}

/// Signed distance to a convex polygon (counter-clockwise vertices).
fn convex_polygon2(poly: &[Vector2<f64>], q: Vector2<f64>) -> f64 {
    let mut best = f64::INFINITY;
    let mut inside = true;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let e = b - a;
        let t = ((q - a).dot(&e) / e.norm_squared()).clamp(0.0, 1.0);
        best = best.min((q - (a + e * t)).norm());
        // Outward normal of a counter-clockwise edge is (e.y, -e.x).
        if (q - a).dot(&Vector2::new(e.y, -e.x)) > 0.0 {
            inside = false;
        }
    }
    if inside { -best } else { best }
}

/// What a build did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BuildStats {
    /// Analytic shapes added.
    pub shapes: usize,
    /// Obstacle points inside the grid.
    pub points: usize,
    /// Obstacle points outside the grid, ignored.
    pub points_outside: usize,
}

/// The distance grid (see the module docs).
#[derive(Debug, Clone)]
pub struct DistanceGrid {
    origin: Vector3<f64>,
    resolution: f64,
    dims: [usize; 3],
    values: Vec<f32>,
    max_distance: f64,
    /// The obstacle points themselves, by node, when the grid holds points only: near an
    /// obstacle, where the node bound is up to half a cell diagonal low, the distance is
    /// computed from them exactly.
    exact: Option<std::sync::Arc<ExactPoints>>,
}

/// Obstacle points bucketed by their nearest grid node (see [`DistanceGrid`]).
#[derive(Debug)]
struct ExactPoints {
    /// `points[offsets[n]..offsets[n + 1]]` snapped to node `n`.
    offsets: Vec<u32>,
    points: Vec<[f32; 3]>,
    /// Each point stands for a ball of this radius, m.
    inflation: f64,
}

impl DistanceGrid {
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Node spacing, m.
    pub fn resolution_m(&self) -> f64 {
        self.resolution
    }

    /// Nodes along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The cap of the stored distances, m.
    pub fn max_distance_m(&self) -> f64 {
        self.max_distance
    }

    /// Position of node `(i, j, k)`.
    pub fn node(&self, i: usize, j: usize, k: usize) -> Vector3<f64> {
        self.origin + Vector3::new(i as f64, j as f64, k as f64) * self.resolution
    }

    /// The stored value of node `(i, j, k)`, m.
    pub fn value(&self, i: usize, j: usize, k: usize) -> f64 {
        f64::from(self.values[self.index(i, j, k)])
    }

    /// A lower bound of the distance from `p` to the nearest obstacle, m (negative: possibly
    /// inside). Points outside the grid use the nearest nodes (still a valid bound for the
    /// obstacles the grid holds).
    #[inline]
    pub fn lower_bound(&self, p: &Vector3<f64>) -> f64 {
        self.lower_bound_above(p, f64::INFINITY)
    }

    /// [`DistanceGrid::lower_bound`], stopping early once the bound reaches `enough`.
    #[inline]
    pub fn lower_bound_above(&self, p: &Vector3<f64>, enough: f64) -> f64 {
        let rel = (p - self.origin) / self.resolution;
        // The nearest node alone first: far from obstacles it settles the question.
        let mut near = [0usize; 3];
        for a in 0..3 {
            near[a] = rel[a].round().clamp(0.0, (self.dims[a] - 1) as f64) as usize;
        }
        let v = f64::from(self.values[self.index(near[0], near[1], near[2])]);
        let first = v - (p - self.node(near[0], near[1], near[2])).norm();
        if first >= enough {
            return first;
        }
        let mut lo = [0usize; 3];
        for a in 0..3 {
            let f = rel[a].floor();
            let max = (self.dims[a] - 1) as f64;
            lo[a] = f.clamp(0.0, (max - 1.0).max(0.0)) as usize;
        }
        let mut best = first;
        for dk in 0..2 {
            let k = (lo[2] + dk).min(self.dims[2] - 1);
            for dj in 0..2 {
                let j = (lo[1] + dj).min(self.dims[1] - 1);
                for di in 0..2 {
                    let i = (lo[0] + di).min(self.dims[0] - 1);
                    let v = f64::from(self.values[self.index(i, j, k)]);
                    if v <= best {
                        continue;
                    }
                    let n = self.node(i, j, k);
                    best = best.max(v - (p - n).norm());
                }
            }
        }
        if best < enough
            && let Some(e) = &self.exact
        {
            return best.max(self.exact_distance(e, p, enough));
        }
        best
    }

    /// The distance from `p` to the nearest obstacle ball of `e`, exact up to `enough`
    /// (capped at the grid's `max_distance`): at least that when nothing is nearer.
    fn exact_distance(&self, e: &ExactPoints, p: &Vector3<f64>, enough: f64) -> f64 {
        let radius = enough.min(self.max_distance) + e.inflation;
        // A point is at most half a cell diagonal from its node.
        let reach = radius + 0.5 * 3f64.sqrt() * self.resolution;
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        for a in 0..3 {
            let rel = (p[a] - self.origin[a]) / self.resolution;
            let r = reach / self.resolution;
            let max = (self.dims[a] - 1) as f64;
            lo[a] = (rel - r).ceil().clamp(0.0, max) as usize;
            hi[a] = (rel + r).floor().clamp(0.0, max) as usize;
            if rel + r < 0.0 || rel - r > max {
                return radius - e.inflation;
            }
        }
        let mut best2 = radius * radius;
        let (px, py, pz) = (p.x, p.y, p.z);
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let row = self.index(0, j, k);
                let (a, b) = (
                    e.offsets[row + lo[0]] as usize,
                    e.offsets[row + hi[0] + 1] as usize,
                );
                for q in &e.points[a..b] {
                    let (dx, dy, dz) = (
                        f64::from(q[0]) - px,
                        f64::from(q[1]) - py,
                        f64::from(q[2]) - pz,
                    );
                    let d2 = dx * dx + dy * dy + dz * dz;
                    if d2 < best2 {
                        best2 = d2;
                    }
                }
            }
        }
        if best2 >= radius * radius {
            // Nothing within the radius: at least `enough` (or the cap) away.
            return radius - e.inflation;
        }
        // Less a micrometre for the points' f32 rounding: still a lower bound.
        best2.sqrt() - e.inflation - 1e-6
    }
}

/// Builds a [`DistanceGrid`] from shapes and points.
#[derive(Debug, Clone)]
pub struct GridBuilder {
    grid: DistanceGrid,
    seeds: Vec<bool>,
    seed_inflation: f64,
    stats: BuildStats,
    /// The points added, with their nodes (for [`DistanceGrid`]'s exact near field).
    points: Vec<(u32, [f32; 3])>,
}

impl GridBuilder {
    /// An empty grid over `[min, max]` (robot base frame) with node spacing `resolution` and
    /// distances capped at `max_distance` (all m).
    pub fn new(min: [f64; 3], max: [f64; 3], resolution: f64, max_distance: f64) -> Self {
        let dims = [0, 1, 2].map(|a| (((max[a] - min[a]) / resolution).ceil() as usize + 1).max(2));
        let n = dims[0] * dims[1] * dims[2];
        GridBuilder {
            grid: DistanceGrid {
                origin: Vector3::from(min),
                resolution,
                dims,
                values: vec![max_distance as f32; n],
                max_distance,
                exact: None,
            },
            seeds: Vec::new(),
            seed_inflation: 0.0,
            stats: BuildStats::default(),
            points: Vec::new(),
        }
    }

    /// Adds a solid at `base_from_shape`.
    pub fn add_shape(&mut self, base_from_shape: &Isometry3<f64>, shape: &SolidShape) {
        self.stats.shapes += 1;
        let g = &mut self.grid;
        let (lo, hi) = shape.local_bounds();
        // World-aligned box of the local box's corners, grown by the cap.
        let mut wlo = [f64::INFINITY; 3];
        let mut whi = [f64::NEG_INFINITY; 3];
        for c in 0..8 {
            let local = Point3::new(
                if c & 1 == 0 { lo[0] } else { hi[0] },
                if c & 2 == 0 { lo[1] } else { hi[1] },
                if c & 4 == 0 { lo[2] } else { hi[2] },
            );
            let w = base_from_shape * local;
            for a in 0..3 {
                wlo[a] = wlo[a].min(w[a]);
                whi[a] = whi[a].max(w[a]);
            }
        }
        let mut range = [(0usize, 0usize); 3];
        for a in 0..3 {
            let from = ((wlo[a] - g.max_distance - g.origin[a]) / g.resolution).floor();
            let to = ((whi[a] + g.max_distance - g.origin[a]) / g.resolution).ceil();
            let max = (g.dims[a] - 1) as f64;
            if to < 0.0 || from > max {
                return;
            }
            range[a] = (from.max(0.0) as usize, to.min(max) as usize);
        }
        let shape_from_base = base_from_shape.inverse();
        for k in range[2].0..=range[2].1 {
            for j in range[1].0..=range[1].1 {
                for i in range[0].0..=range[0].1 {
                    let local = shape_from_base * Point3::from(g.node(i, j, k));
                    let d = shape.signed_distance(&local);
                    let idx = g.index(i, j, k);
                    if (d as f32) < g.values[idx] {
                        // Round towards -inf so that the f32 value stays a lower bound.
                        g.values[idx] = f32_below(d);
                    }
                }
            }
        }
    }

    /// Adds obstacle points (base frame), each standing for a ball of radius `inflation_m`
    /// (e.g. half a voxel's diagonal).
    pub fn add_points(&mut self, points: impl IntoIterator<Item = Point3<f64>>, inflation_m: f64) {
        let g = &self.grid;
        if self.seeds.is_empty() {
            self.seeds = vec![false; g.values.len()];
        }
        self.seed_inflation = self.seed_inflation.max(inflation_m);
        for p in points {
            let rel = (p.coords - g.origin) / g.resolution;
            let mut idx = [0usize; 3];
            let mut inside = true;
            for a in 0..3 {
                let r = rel[a].round();
                if !(r >= 0.0 && r <= (g.dims[a] - 1) as f64) {
                    inside = false;
                    break;
                }
                idx[a] = r as usize;
            }
            if inside {
                let n = g.index(idx[0], idx[1], idx[2]);
                self.seeds[n] = true;
                self.points
                    .push((n as u32, [p.x as f32, p.y as f32, p.z as f32]));
                self.stats.points += 1;
            } else {
                self.stats.points_outside += 1;
            }
        }
    }

    /// The finished grid and what went into it.
    pub fn build(mut self) -> (DistanceGrid, BuildStats) {
        // Points only (no analytic shapes, whose surfaces are not kept): the exact near
        // field. The points are rounded to f32, at most 0.1 um off at robot distances, which
        // the inflation (millimetres) dwarfs.
        if self.stats.shapes == 0 && !self.points.is_empty() {
            let n = self.grid.values.len();
            let mut offsets = vec![0u32; n + 1];
            for &(node, _) in &self.points {
                offsets[node as usize + 1] += 1;
            }
            for i in 0..n {
                offsets[i + 1] += offsets[i];
            }
            let mut fill = offsets.clone();
            let mut points = vec![[0f32; 3]; self.points.len()];
            for &(node, q) in &self.points {
                points[fill[node as usize] as usize] = q;
                fill[node as usize] += 1;
            }
            self.grid.exact = Some(std::sync::Arc::new(ExactPoints {
                offsets,
                points,
                inflation: self.seed_inflation,
            }));
        }
        if self.seeds.iter().any(|&s| s) {
            let g = &mut self.grid;
            let squared = edt3(&self.seeds, g.dims);
            let shrink = 0.5 * 3f64.sqrt() * g.resolution + self.seed_inflation;
            for (v, d2) in g.values.iter_mut().zip(&squared) {
                let d = d2.sqrt() * g.resolution - shrink;
                if (d as f32) < *v {
                    *v = f32_below(d);
                }
            }
        }
        (self.grid, self.stats)
    }
}

/// The largest f32 not above `d`.
fn f32_below(d: f64) -> f32 {
    let f = d as f32;
    if f64::from(f) > d { f.next_down() } else { f }
}

/// Squared Euclidean distance (in node units) from every node to the nearest seed.
fn edt3(seeds: &[bool], dims: [usize; 3]) -> Vec<f64> {
    let [nx, ny, nz] = dims;
    let inf = 1e20;
    let mut f: Vec<f64> = seeds.iter().map(|&s| if s { 0.0 } else { inf }).collect();
    let n = nx.max(ny).max(nz);
    let mut line = vec![0.0; n];
    let mut out = vec![0.0; n];
    let mut v = vec![0usize; n];
    let mut z = vec![0.0; n + 1];
    let idx = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                line[i] = f[idx(i, j, k)];
            }
            edt1(&line[..nx], &mut out[..nx], &mut v, &mut z);
            for i in 0..nx {
                f[idx(i, j, k)] = out[i];
            }
        }
    }
    for k in 0..nz {
        for i in 0..nx {
            for j in 0..ny {
                line[j] = f[idx(i, j, k)];
            }
            edt1(&line[..ny], &mut out[..ny], &mut v, &mut z);
            for j in 0..ny {
                f[idx(i, j, k)] = out[j];
            }
        }
    }
    for j in 0..ny {
        for i in 0..nx {
            for k in 0..nz {
                line[k] = f[idx(i, j, k)];
            }
            edt1(&line[..nz], &mut out[..nz], &mut v, &mut z);
            for k in 0..nz {
                f[idx(i, j, k)] = out[k];
            }
        }
    }
    f
}

/// 1-D squared distance transform of a sampled function (Felzenszwalb & Huttenlocher 2012):
/// `out[p] = min_q (p - q)^2 + f[q]`.
fn edt1(f: &[f64], out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let inf = f64::INFINITY;
    let mut k = 0usize;
    // Skip leading "infinite" samples: parabolas of them never win.
    let first = f.iter().position(|&x| x < 1e19);
    let Some(first) = first else {
        out.copy_from_slice(f);
        return;
    };
    v[0] = first;
    z[0] = -inf;
    z[1] = inf;
    for q in first + 1..n {
        if f[q] >= 1e19 {
            continue;
        }
        loop {
            let p = v[k];
            let s =
                ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates everywhere.
                v[0] = q;
                z[0] = -inf;
                z[1] = inf;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = inf;
            break;
        }
    }
    let mut k = 0usize;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let d = q as f64 - p as f64;
        *o = d * d + f[p];
    }
}

/// The environment of a plan: an optional distance grid and an optional floor.
#[derive(Debug, Clone, Default)]
pub struct Environment {
    /// The distance grid (none: no obstacles but the floor).
    pub grid: Option<DistanceGrid>,
    /// Keep-out below this height (base frame), m.
    pub floor_z_m: Option<f64>,
}

impl Environment {
    /// A lower bound of the distance from `p` (base frame) to the environment, m.
    #[inline]
    pub fn lower_bound(&self, p: &Vector3<f64>) -> f64 {
        self.lower_bound_above(p, f64::INFINITY)
    }

    /// [`Environment::lower_bound`], possibly stopping early once the bound reaches
    /// `enough` (the result is then still a valid lower bound, at least `enough`).
    #[inline]
    pub fn lower_bound_above(&self, p: &Vector3<f64>, enough: f64) -> f64 {
        let mut d = f64::INFINITY;
        if let Some(z) = self.floor_z_m {
            d = p.z - z;
            if d < enough {
                return d;
            }
        }
        if let Some(g) = &self.grid {
            d = d.min(g.lower_bound_above(p, enough));
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn analytic_distances_by_hand() {
        let b = SolidShape::Box {
            half_extents_m: [0.1, 0.2, 0.3],
        };
        assert!((b.signed_distance(&Point3::new(0.2, 0.0, 0.0)) - 0.1).abs() < 1e-12);
        assert!((b.signed_distance(&Point3::new(0.0, 0.0, 0.0)) + 0.1).abs() < 1e-12);
        let pipe = SolidShape::Cylinder {
            radius_m: 0.05,
            inner_radius_m: 0.04,
            length_m: 0.5,
        };
        // On the axis inside the pipe: 4 cm to the inner wall.
        assert!((pipe.signed_distance(&Point3::new(0.0, 0.0, 0.0)) - 0.04).abs() < 1e-12);
        let cone = SolidShape::Cone {
            radius_m: 0.1,
            top_radius_m: 0.0,
            length_m: 0.1,
        };
        // Above the apex by 5 cm.
        assert!((cone.signed_distance(&Point3::new(0.0, 0.0, 0.15)) - 0.05).abs() < 1e-12);
        assert!(cone.signed_distance(&Point3::new(0.0, 0.0, 0.01)) < 0.0);
        let torus = SolidShape::Torus {
            major_radius_m: 0.1,
            minor_radius_m: 0.02,
        };
        assert!((torus.signed_distance(&Point3::new(0.0, 0.0, 0.0)) - 0.08).abs() < 1e-12);
    }

    /// Brute force: the grid's lower bound never exceeds the true distance to the points,
    /// and is within a few node spacings of it.
    #[test]
    fn point_grid_is_a_lower_bound_and_tight() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let pts: Vec<Point3<f64>> = (0..40)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.4..0.4),
                    rng.random_range(-0.4..0.4),
                    rng.random_range(-0.4..0.4),
                )
            })
            .collect();
        let mut b = GridBuilder::new([-0.5; 3], [0.5; 3], 0.05, 0.3);
        b.add_points(pts.iter().copied(), 0.0);
        let (g, stats) = b.build();
        assert_eq!(stats.points, 40);
        for _ in 0..2000 {
            let p = Vector3::new(
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
            );
            let truth = pts
                .iter()
                .map(|q| (q.coords - p).norm())
                .fold(f64::INFINITY, f64::min);
            let lb = g.lower_bound(&p);
            assert!(
                lb <= truth + 1e-9,
                "lower bound {lb} above the truth {truth}"
            );
            if truth < 0.25 && p.abs().max() < 0.5 {
                assert!(truth - lb < 0.05 * 3f64.sqrt() * 1.5, "{truth} vs {lb}");
            }
            // Points only: exact within the cap (the nodes' bound alone is up to half a node
            // diagonal, 43 mm here, too low).
            if truth < 0.3 {
                assert!(truth - lb < 1e-5, "exact near field: {truth} vs {lb}");
            }
            // Stopping early keeps a valid bound, and an exact one below `enough`.
            let early = g.lower_bound_above(&p, 0.1);
            assert!(early <= truth + 1e-9);
            if truth < 0.1 {
                assert!(truth - early < 1e-5, "{truth} vs {early}");
            } else if truth > 0.1 + 1e-5 {
                // Far enough is far enough: no false contact at the threshold.
                assert!(early >= 0.1, "{truth} vs {early}");
            }
        }
        // With a shape in the grid, no exact near field (the shape's surface is not kept):
        // the bound stays the nodes'.
        let mut b = GridBuilder::new([-0.5; 3], [0.5; 3], 0.05, 0.3);
        b.add_points(pts.iter().copied(), 0.0);
        b.add_shape(
            &Isometry3::translation(2.0, 2.0, 2.0),
            &SolidShape::Sphere { radius_m: 0.01 },
        );
        let (g, _) = b.build();
        assert!(g.exact.is_none());
    }

    #[test]
    fn shape_grid_is_a_lower_bound() {
        let shape = SolidShape::Cylinder {
            radius_m: 0.05,
            inner_radius_m: 0.0,
            length_m: 0.3,
        };
        let pose = Isometry3::new(Vector3::new(0.1, 0.0, 0.2), Vector3::new(0.3, 0.2, 0.0));
        let mut b = GridBuilder::new([-0.5; 3], [0.5; 3], 0.02, 0.2);
        b.add_shape(&pose, &shape);
        let (g, _) = b.build();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for _ in 0..2000 {
            let p = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
            );
            let truth = shape.signed_distance(&(pose.inverse() * Point3::from(p)));
            let lb = g.lower_bound(&p);
            assert!(lb <= truth.min(0.2) + 1e-6, "{lb} > {truth}");
            if truth < 0.15 {
                assert!(truth - lb < 0.02 * 3f64.sqrt(), "{truth} vs {lb}");
            }
        }
    }

    #[test]
    fn edt1_matches_brute_force() {
        let f = [1e20, 0.0, 1e20, 1e20, 2.0, 1e20, 0.0, 1e20];
        let mut out = [0.0; 8];
        let mut v = [0usize; 8];
        let mut z = [0.0; 9];
        edt1(&f, &mut out, &mut v, &mut z);
        for (p, o) in out.iter().enumerate() {
            let brute = f
                .iter()
                .enumerate()
                .map(|(q, fq)| (p as f64 - q as f64).powi(2) + fq)
                .fold(f64::INFINITY, f64::min);
            assert_eq!(*o, brute, "at {p}");
        }
    }
}
