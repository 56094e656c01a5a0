//! Tessellation of scene primitives into triangle meshes.
//!
//! Curved surfaces are approximated by inscribed polygons whose chords deviate from the true
//! surface by at most the scene's tolerance (0.5 mm by default). Triangles are wound
//! counter-clockwise seen from outside the material (outward normal `(b - a) × (c - a)`), so
//! that closed solids can be back-face culled; planes and height fields are one-sided
//! (visible from their local +z), meshes from files two-sided.
//!
//! Cylinders, pipes, cones, spheres and tori are surfaces of revolution: a profile polygon in
//! the (r, z) half-plane, traversed counter-clockwise around the material's cross-section,
//! is swept around the local z axis.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

use crate::scene::{Bumps, Shape};

/// A triangle mesh in some frame, split into chunks for view-frustum culling.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertices, metres.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles as vertex indices, counter-clockwise from the visible side.
    pub triangles: Vec<[u32; 3]>,
    /// Ends of the chunks in `triangles` (exclusive), ascending; the last is
    /// `triangles.len()`. A chunk is culled as a whole.
    pub chunk_ends: Vec<u32>,
    /// Whether the back side is visible too (open or inconsistently wound surfaces).
    pub two_sided: bool,
}

impl TriMesh {
    fn push_vertex(&mut self, p: Point3<f64>) -> u32 {
        self.vertices.push(p);
        (self.vertices.len() - 1) as u32
    }

    fn push_triangle(&mut self, a: u32, b: u32, c: u32) {
        let (pa, pb, pc) = (
            self.vertices[a as usize],
            self.vertices[b as usize],
            self.vertices[c as usize],
        );
        // Skip the degenerate triangles that sweeps produce on the axis.
        if pa == pb || pb == pc || pa == pc {
            return;
        }
        self.triangles.push([a, b, c]);
    }

    fn push_quad(&mut self, a: u32, b: u32, c: u32, d: u32) {
        self.push_triangle(a, b, c);
        self.push_triangle(a, c, d);
    }

    fn end_chunk(&mut self) {
        let n = self.triangles.len() as u32;
        if self.chunk_ends.last() != Some(&n) {
            self.chunk_ends.push(n);
        }
    }

    /// Appends `other` transformed by `pose`, as its own chunks.
    fn append(&mut self, other: &TriMesh, pose: &Isometry3<f64>) {
        self.end_chunk();
        let base = self.vertices.len() as u32;
        let tri_base = self.triangles.len() as u32;
        self.vertices
            .extend(other.vertices.iter().map(|p| pose * p));
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
        self.chunk_ends
            .extend(other.chunk_ends.iter().map(|e| e + tri_base));
        self.end_chunk();
    }

    /// The same mesh with every vertex mapped by `pose`.
    pub fn transformed(mut self, pose: &Isometry3<f64>) -> Self {
        for v in &mut self.vertices {
            *v = pose * *v;
        }
        self
    }
}

/// Segments of a full circle of radius `radius` so that chords stay within `tol` of it.
pub fn circle_segments(radius: f64, tol: f64) -> usize {
    if radius <= tol {
        return 6;
    }
    let half_angle = (1.0 - tol / radius).acos();
    ((std::f64::consts::PI / half_angle).ceil() as usize).clamp(6, 512)
}

/// Tessellates `shape` in its own frame with chord error at most `tol` metres.
pub fn tessellate(shape: &Shape, tol: f64) -> TriMesh {
    let mut mesh = match shape {
        Shape::Plane { extent_m } => plane(*extent_m),
        Shape::Box { size_m } => cuboid(*size_m),
        Shape::Cylinder {
            radius_m,
            inner_radius_m,
            length_m,
        } => {
            let (r, ri, h) = (*radius_m, *inner_radius_m, length_m / 2.0);
            let profile = if ri > 0.0 {
                vec![[ri, -h], [r, -h], [r, h], [ri, h], [ri, -h]]
            } else {
                vec![[0.0, -h], [r, -h], [r, h], [0.0, h]]
            };
            revolve(&profile, circle_segments(r, tol))
        }
        Shape::Sphere { radius_m } => sphere(*radius_m, tol),
        Shape::Cone {
            radius_m,
            top_radius_m,
            length_m,
        } => revolve(
            &[
                [0.0, 0.0],
                [*radius_m, 0.0],
                [*top_radius_m, *length_m],
                [0.0, *length_m],
            ],
            circle_segments(*radius_m, tol),
        ),
        Shape::Torus {
            major_radius_m,
            minor_radius_m,
        } => {
            // Doubly curved: a cell's centre lies about twice as far inside as its edges'
            // midpoints, so the chords get half the tolerance.
            let n_minor = circle_segments(*minor_radius_m, tol / 2.0);
            let profile: Vec<[f64; 2]> = (0..=n_minor)
                .map(|k| {
                    let a = std::f64::consts::TAU * (k % n_minor) as f64 / n_minor as f64;
                    [
                        major_radius_m + minor_radius_m * a.cos(),
                        minor_radius_m * a.sin(),
                    ]
                })
                .collect();
            revolve(
                &profile,
                circle_segments(major_radius_m + minor_radius_m, tol / 2.0),
            )
        }
        Shape::CapsuleChain { radius_m, points_m } => capsule_chain(*radius_m, points_m, tol),
        Shape::Heightfield {
            extent_m,
            resolution_m,
            bumps,
        } => heightfield(*extent_m, *resolution_m, bumps.as_ref(), tol),
        Shape::Mesh {
            vertices,
            triangles,
            ..
        } => TriMesh {
            vertices: vertices.clone(),
            triangles: triangles.clone(),
            chunk_ends: Vec::new(),
            two_sided: true,
        },
    };
    mesh.end_chunk();
    mesh
}

fn plane([x, y]: [f64; 2]) -> TriMesh {
    let (hx, hy) = (x / 2.0, y / 2.0);
    let mut m = TriMesh::default();
    let a = m.push_vertex(Point3::new(-hx, -hy, 0.0));
    let b = m.push_vertex(Point3::new(hx, -hy, 0.0));
    let c = m.push_vertex(Point3::new(hx, hy, 0.0));
    let d = m.push_vertex(Point3::new(-hx, hy, 0.0));
    m.push_quad(a, b, c, d);
    m
}

fn cuboid(size: [f64; 3]) -> TriMesh {
    let h = Vector3::from(size) / 2.0;
    let mut m = TriMesh::default();
    // Corner i has coordinate +h along axis k when bit k of i is set.
    for i in 0..8u32 {
        let s = |bit: u32| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
        m.push_vertex(Point3::new(s(0) * h.x, s(1) * h.y, s(2) * h.z));
    }
    for [a, b, c, d] in [
        [0, 4, 6, 2], // -x
        [1, 3, 7, 5], // +x
        [0, 1, 5, 4], // -y
        [2, 6, 7, 3], // +y
        [0, 2, 3, 1], // -z
        [4, 5, 7, 6], // +z
    ] {
        m.push_quad(a, b, c, d);
    }
    m
}

/// Sweeps the (r, z) profile polyline around z in `n` steps.
fn revolve(profile: &[[f64; 2]], n: usize) -> TriMesh {
    let mut m = TriMesh::default();
    let (sin, cos): (Vec<f64>, Vec<f64>) = (0..n)
        .map(|k| (std::f64::consts::TAU * k as f64 / n as f64).sin_cos())
        .unzip();
    let rings: Vec<u32> = profile
        .iter()
        .map(|&[r, z]| {
            let first = m.vertices.len() as u32;
            for k in 0..n {
                m.push_vertex(Point3::new(r * cos[k], r * sin[k], z));
            }
            first
        })
        .collect();
    for seg in rings.windows(2) {
        let (p, q) = (seg[0], seg[1]);
        for k in 0..n as u32 {
            let k1 = (k + 1) % n as u32;
            m.push_quad(p + k, p + k1, q + k1, q + k);
        }
    }
    m
}

fn sphere(r: f64, tol: f64) -> TriMesh {
    // Doubly curved: half the tolerance for the chords (see the torus).
    let n = circle_segments(r, tol / 2.0);
    let n_lat = n.div_ceil(2).max(3);
    let profile: Vec<[f64; 2]> = (0..=n_lat)
        .map(|j| {
            let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * j as f64 / n_lat as f64;
            let (s, c) = a.sin_cos();
            // Exact zero radius at the poles keeps the degenerate triangles detectable.
            let rr = if j == 0 || j == n_lat { 0.0 } else { r * c };
            [rr, r * s]
        })
        .collect();
    revolve(&profile, n)
}

fn capsule_chain(radius: f64, points: &[[f64; 3]], tol: f64) -> TriMesh {
    let mut out = TriMesh::default();
    let ball = sphere(radius, tol);
    let n = circle_segments(radius, tol);
    for (i, p) in points.iter().enumerate() {
        let p = Point3::from(*p);
        out.append(&ball, &Isometry3::translation(p.x, p.y, p.z));
        let Some(q) = points.get(i + 1).map(|q| Point3::from(*q)) else {
            break;
        };
        let axis = q - p;
        let len = axis.norm();
        if len < 1e-9 {
            continue;
        }
        // An open tube; the spheres close it.
        let tube = revolve(&[[radius, 0.0], [radius, len]], n);
        let rot = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        out.append(&tube, &Isometry3::from_parts(p.coords.into(), rot));
    }
    out
}

/// The height of a heightfield at local (x, y).
pub fn heightfield_height(bumps: &[Bump], x: f64, y: f64) -> f64 {
    bumps
        .iter()
        .map(|b| {
            let d2 = (x - b.x).powi(2) + (y - b.y).powi(2);
            b.height * (-d2 / (2.0 * b.sigma * b.sigma)).exp()
        })
        .sum()
}

/// One Gaussian bump of a heightfield, local frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bump {
    /// Centre x, metres.
    pub x: f64,
    /// Centre y, metres.
    pub y: f64,
    /// Peak height, metres.
    pub height: f64,
    /// Gaussian sigma, metres.
    pub sigma: f64,
}

/// The bumps a heightfield's `bumps` spec places (seeded, reproducible).
pub fn place_bumps(extent: [f64; 2], spec: Option<&Bumps>) -> Vec<Bump> {
    let Some(spec) = spec else { return Vec::new() };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.seed);
    let mut range = |r: [f64; 2]| {
        if r[1] > r[0] {
            rng.random_range(r[0]..=r[1])
        } else {
            r[0]
        }
    };
    (0..spec.count)
        .map(|_| Bump {
            x: range([-extent[0] / 2.0, extent[0] / 2.0]),
            y: range([-extent[1] / 2.0, extent[1] / 2.0]),
            height: range(spec.height_m),
            sigma: range(spec.sigma_m),
        })
        .collect()
}

/// Cells per chunk edge of a heightfield (chunks of 16 x 16 cells are culled as a whole).
const TILE: usize = 16;

fn heightfield(extent: [f64; 2], resolution: f64, spec: Option<&Bumps>, tol: f64) -> TriMesh {
    let bumps = place_bumps(extent, spec);
    // A chord across a bump deviates by about h²·κ/8 (κ = |height|/sigma² at the peak);
    // refine the grid where the configured spacing would exceed the tolerance.
    let mut res = resolution;
    for b in &bumps {
        if b.height != 0.0 {
            let needed = (8.0 * tol * b.sigma * b.sigma / b.height.abs()).sqrt();
            res = res.min(needed.max(0.005));
        }
    }
    let nx = (extent[0] / res).ceil().max(1.0) as usize;
    let ny = (extent[1] / res).ceil().max(1.0) as usize;
    let (dx, dy) = (extent[0] / nx as f64, extent[1] / ny as f64);
    let mut m = TriMesh::default();
    for j in 0..=ny {
        for i in 0..=nx {
            let x = -extent[0] / 2.0 + i as f64 * dx;
            let y = -extent[1] / 2.0 + j as f64 * dy;
            m.push_vertex(Point3::new(x, y, heightfield_height(&bumps, x, y)));
        }
    }
    let idx = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    for tj in (0..ny).step_by(TILE) {
        for ti in (0..nx).step_by(TILE) {
            for j in tj..(tj + TILE).min(ny) {
                for i in ti..(ti + TILE).min(nx) {
                    m.push_quad(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
                }
            }
            m.end_chunk();
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal(m: &TriMesh, t: &[u32; 3]) -> Vector3<f64> {
        let [a, b, c] = t.map(|i| m.vertices[i as usize]);
        (b - a).cross(&(c - a))
    }

    /// Every triangle's normal points away from `inside(point)`.
    fn check_outward(m: &TriMesh, inside: impl Fn(&Point3<f64>) -> Point3<f64>) {
        assert!(!m.triangles.is_empty());
        for t in &m.triangles {
            let [a, b, c] = t.map(|i| m.vertices[i as usize]);
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            let out = centroid - inside(&centroid);
            assert!(normal(m, t).dot(&out) > 0.0, "inward triangle {t:?}");
        }
    }

    #[test]
    fn closed_solids_face_outward() {
        let tol = 0.0005;
        check_outward(
            &tessellate(
                &Shape::Box {
                    size_m: [0.1, 0.2, 0.3],
                },
                tol,
            ),
            |_| Point3::origin(),
        );
        check_outward(&tessellate(&Shape::Sphere { radius_m: 0.1 }, tol), |_| {
            Point3::origin()
        });
        check_outward(
            &tessellate(
                &Shape::Cylinder {
                    radius_m: 0.05,
                    inner_radius_m: 0.0,
                    length_m: 0.3,
                },
                tol,
            ),
            |_| Point3::origin(),
        );
        check_outward(
            &tessellate(
                &Shape::Torus {
                    major_radius_m: 0.1,
                    minor_radius_m: 0.03,
                },
                tol,
            ),
            |p| {
                let r = Vector3::new(p.x, p.y, 0.0).normalize() * 0.1;
                Point3::from(r)
            },
        );
        // Pipe: material between the radii; outward means away from the mid-radius.
        check_outward(
            &tessellate(
                &Shape::Cylinder {
                    radius_m: 0.05,
                    inner_radius_m: 0.04,
                    length_m: 0.3,
                },
                tol,
            ),
            |p| {
                let radial = Vector3::new(p.x, p.y, 0.0);
                let r = radial.norm();
                if (r - 0.05).abs() < 1e-3 || (r - 0.04).abs() < 1e-3 && p.z.abs() < 0.149 {
                    Point3::new(radial.x / r * 0.045, radial.y / r * 0.045, p.z)
                } else {
                    Point3::new(p.x, p.y, 0.0)
                }
            },
        );
    }

    #[test]
    fn chord_error_within_tolerance() {
        for (r, tol) in [(0.05, 0.0005), (0.3, 0.0005), (0.012, 0.0005), (1.0, 0.001)] {
            let n = circle_segments(r, tol);
            let err = r * (1.0 - (std::f64::consts::PI / n as f64).cos());
            assert!(err <= tol + 1e-12, "r {r}: {n} segments give {err}");
            assert!(n >= 6);
        }
        // Vertices lie on the sphere; the largest face-centre depth error stays in tolerance.
        let m = tessellate(&Shape::Sphere { radius_m: 0.1 }, 0.0005);
        for v in &m.vertices {
            assert!((v.coords.norm() - 0.1).abs() < 1e-12);
        }
        for t in &m.triangles {
            let [a, b, c] = t.map(|i| m.vertices[i as usize]);
            let centroid = (a.coords + b.coords + c.coords) / 3.0;
            assert!(0.1 - centroid.norm() < 0.0005, "{}", centroid.norm());
        }
    }

    #[test]
    fn heightfield_is_seeded_and_chunked() {
        let spec = Bumps {
            count: 5,
            height_m: [0.01, 0.03],
            sigma_m: [0.05, 0.1],
            seed: 3,
        };
        let a = place_bumps([1.0, 1.0], Some(&spec));
        assert_eq!(a, place_bumps([1.0, 1.0], Some(&spec)));
        assert_ne!(a, place_bumps([1.0, 1.0], Some(&Bumps { seed: 4, ..spec })));
        let flat = tessellate(
            &Shape::Heightfield {
                extent_m: [1.0, 1.0],
                resolution_m: 0.025,
                bumps: None,
            },
            0.0005,
        );
        assert_eq!(flat.triangles.len(), 40 * 40 * 2);
        assert_eq!(flat.chunk_ends.len(), 9);
        assert!(flat.vertices.iter().all(|v| v.z == 0.0));
        // Sharp bumps refine the grid below the configured spacing.
        let m = tessellate(
            &Shape::Heightfield {
                extent_m: [1.0, 1.0],
                resolution_m: 0.025,
                bumps: Some(spec),
            },
            0.0005,
        );
        assert!(m.triangles.len() > flat.triangles.len());
        assert_eq!(*m.chunk_ends.last().unwrap() as usize, m.triangles.len());
        let bumps = place_bumps([1.0, 1.0], Some(&spec));
        for v in &m.vertices {
            assert!((v.z - heightfield_height(&bumps, v.x, v.y)).abs() < 1e-12);
        }
        for t in &m.triangles {
            assert!(normal(&m, t).z > 0.0);
        }
    }
}
