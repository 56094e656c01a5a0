//! Z-buffer rasteriser: exact per-pixel depth of tessellated scene geometry.
//!
//! Design (see the crate README for numbers):
//!
//! - The scene is tessellated once ([`RenderScene::new`]) into world-frame triangles, grouped
//!   in chunks with bounding spheres. Per frame, chunks outside the view frustum are culled,
//!   the rest are transformed into the optical frame, back faces of closed solids are
//!   dropped, triangles are clipped against the near plane (and a guard band far outside the
//!   image, which keeps the fixed-point coordinates small), then rasterised.
//! - Coverage uses edge functions in 24.8 fixed point with the top-left fill rule, so
//!   triangles sharing an edge cover each pixel centre exactly once (no cracks, no double
//!   hits).
//! - Depth is not interpolated from vertices but taken from the triangle's plane: for a
//!   plane `n·p = d` in the optical frame, the inverse depth `1/z` at pixel `(u, v)` is the
//!   affine function `(n_x (u − cx)/fx + n_y (v − cy)/fy + n_z) / d`, which is exact for the
//!   tessellated surface at every pixel centre. The z-buffer holds this inverse depth
//!   (`f32`, 0 = nothing), which is also what stereo measures (disparity = fx · b / z).
//! - The buffer of primitive indices (`index + 1`, 0 = nothing) gives labels and surface
//!   classes per pixel.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::camera::CameraModel;
use crate::scene::{Scene, Surface};
use crate::tessellate::tessellate;

/// Largest number of primitives a scene may have for rendering (pixel buffer is `u16`).
pub const MAX_PRIMITIVES: usize = u16::MAX as usize - 1;

/// A culling unit: a run of triangles and the vertices they use, with a bounding sphere.
#[derive(Debug, Clone, Copy)]
struct Chunk {
    vertex_start: u32,
    vertex_end: u32,
    triangle_start: u32,
    triangle_end: u32,
    center: Point3<f64>,
    radius: f64,
    /// Index of the primitive + 1.
    primitive: u16,
    two_sided: bool,
}

/// A scene tessellated into world-frame triangles, ready to render from any pose.
#[derive(Debug, Clone)]
pub struct RenderScene {
    vertices: Vec<Point3<f64>>,
    triangles: Vec<[u32; 3]>,
    chunks: Vec<Chunk>,
    /// Instance label per primitive index + 1 (entry 0 is 0, "nothing").
    labels: Vec<u16>,
    /// Surface class per primitive index + 1 (entry 0 unused).
    surfaces: Vec<Surface>,
}

impl RenderScene {
    /// Tessellates every primitive of `scene` (at its `tessellation_tolerance_m`).
    ///
    /// # Panics
    /// When the scene has more than [`MAX_PRIMITIVES`] primitives.
    pub fn new(scene: &Scene) -> Self {
        assert!(
            scene.primitives.len() <= MAX_PRIMITIVES,
            "too many primitives"
        );
        let mut out = RenderScene {
            vertices: Vec::new(),
            triangles: Vec::new(),
            chunks: Vec::new(),
            labels: vec![0],
            surfaces: vec![Surface::Matte],
        };
        for (i, prim) in scene.primitives.iter().enumerate() {
            let mesh = tessellate(&prim.shape, scene.tessellation_tolerance_m)
                .transformed(&prim.world_from_object);
            out.labels.push(prim.label);
            out.surfaces.push(prim.surface);
            let v_base = out.vertices.len() as u32;
            let t_base = out.triangles.len() as u32;
            out.vertices.extend_from_slice(&mesh.vertices);
            out.triangles
                .extend(mesh.triangles.iter().map(|t| t.map(|k| k + v_base)));
            let mut start = 0u32;
            for &end in &mesh.chunk_ends {
                if end == start {
                    continue;
                }
                let tris = &mesh.triangles[start as usize..end as usize];
                let (lo, hi) = tris
                    .iter()
                    .flatten()
                    .fold((u32::MAX, 0u32), |(lo, hi), &k| (lo.min(k), hi.max(k)));
                let pts = &mesh.vertices[lo as usize..=hi as usize];
                let (center, radius) = bounding_sphere(pts);
                out.chunks.push(Chunk {
                    vertex_start: v_base + lo,
                    vertex_end: v_base + hi + 1,
                    triangle_start: t_base + start,
                    triangle_end: t_base + end,
                    center,
                    radius,
                    primitive: (i + 1) as u16,
                    two_sided: mesh.two_sided,
                });
                start = end;
            }
        }
        out
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Number of culling chunks.
    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }

    /// Instance label of primitive buffer value `p` (index + 1; 0 gives 0).
    pub fn label_of(&self, p: u16) -> u16 {
        self.labels.get(p as usize).copied().unwrap_or(0)
    }

    /// Surface classes indexed by primitive buffer value (index + 1).
    pub fn surfaces(&self) -> &[Surface] {
        &self.surfaces
    }

    /// Instance labels indexed by primitive buffer value (index + 1).
    pub fn labels(&self) -> &[u16] {
        &self.labels
    }
}

/// A simple bounding sphere: centre of the axis-aligned box, radius to the farthest point.
fn bounding_sphere(points: &[Point3<f64>]) -> (Point3<f64>, f64) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for p in points {
        lo = lo.inf(&p.coords);
        hi = hi.sup(&p.coords);
    }
    let c = Point3::from((lo + hi) / 2.0);
    let r = points.iter().map(|p| (p - c).norm()).fold(0.0f64, f64::max);
    (c, r)
}

/// The per-pixel result of rendering: inverse depth and primitive index.
#[derive(Debug, Clone)]
pub struct GeometryBuffers {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// `1 / z` (z in metres along the optical axis) per pixel, row-major; 0 = nothing hit.
    pub inv_depth: Vec<f32>,
    /// Index + 1 of the primitive seen per pixel; 0 = nothing hit.
    pub primitive: Vec<u16>,
}

impl GeometryBuffers {
    fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            inv_depth: vec![0.0; width * height],
            primitive: vec![0; width * height],
        }
    }

    /// Depth in metres at pixel index `i`, `None` where nothing was hit.
    pub fn depth_m(&self, i: usize) -> Option<f64> {
        let w = self.inv_depth[i];
        (w > 0.0).then(|| 1.0 / f64::from(w))
    }
}

/// Statistics of one rendered frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderStats {
    /// Chunks that passed frustum culling.
    pub chunks_drawn: usize,
    /// Triangles that reached the rasteriser (after back-face culling and clipping).
    pub triangles_rasterised: usize,
}

/// Fixed-point subpixel bits of the rasteriser.
const SUB_BITS: u32 = 8;
const SUB: i64 = 1 << SUB_BITS;
/// Guard band: triangles are clipped to this many pixels around the image.
const GUARD_PX: f64 = 16384.0;

/// Renders a [`RenderScene`] with one camera model into reusable buffers.
#[derive(Debug, Clone)]
pub struct Rasterizer {
    camera: CameraModel,
    near_m: f64,
    far_m: f64,
    buffers: GeometryBuffers,
    camera_vertices: Vec<Point3<f64>>,
}

impl Rasterizer {
    /// Near plane of the rasteriser, metres (geometry closer than this is not drawn).
    pub const DEFAULT_NEAR_M: f64 = 0.02;
    /// Far plane, metres.
    pub const DEFAULT_FAR_M: f64 = 50.0;

    /// A rasteriser for `camera` (validated by the caller).
    pub fn new(camera: CameraModel) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        Self {
            camera,
            near_m: Self::DEFAULT_NEAR_M,
            far_m: Self::DEFAULT_FAR_M,
            buffers: GeometryBuffers::new(w, h),
            camera_vertices: Vec::new(),
        }
    }

    /// The camera model.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// The buffers of the last [`Rasterizer::render`].
    pub fn buffers(&self) -> &GeometryBuffers {
        &self.buffers
    }

    /// Renders `scene` seen from `world_from_camera` (optical frame); the result is in
    /// [`Rasterizer::buffers`].
    pub fn render(
        &mut self,
        scene: &RenderScene,
        world_from_camera: &Isometry3<f64>,
    ) -> RenderStats {
        let cam = self.camera;
        self.buffers.inv_depth.fill(0.0);
        self.buffers.primitive.fill(0);
        if self.camera_vertices.len() != scene.vertices.len() {
            self.camera_vertices = vec![Point3::origin(); scene.vertices.len()];
        }
        let camera_from_world = world_from_camera.inverse();
        let planes = frustum_planes(&cam);
        let mut stats = RenderStats::default();
        for chunk in &scene.chunks {
            let c = camera_from_world * chunk.center;
            if c.z + chunk.radius < self.near_m || c.z - chunk.radius > self.far_m {
                continue;
            }
            if planes.iter().any(|n| n.dot(&c.coords) < -chunk.radius) {
                continue;
            }
            stats.chunks_drawn += 1;
            let (vs, ve) = (chunk.vertex_start as usize, chunk.vertex_end as usize);
            for (dst, src) in self.camera_vertices[vs..ve]
                .iter_mut()
                .zip(&scene.vertices[vs..ve])
            {
                *dst = camera_from_world * src;
            }
            for t in &scene.triangles[chunk.triangle_start as usize..chunk.triangle_end as usize] {
                let p = t.map(|k| self.camera_vertices[k as usize]);
                stats.triangles_rasterised +=
                    self.draw_triangle(&p, chunk.primitive, chunk.two_sided);
            }
        }
        stats
    }

    /// Clips and rasterises one optical-frame triangle; returns how many screen triangles
    /// were rasterised.
    fn draw_triangle(&mut self, p: &[Point3<f64>; 3], primitive: u16, two_sided: bool) -> usize {
        let near = self.near_m;
        if p.iter().all(|v| v.z < near) || p.iter().all(|v| v.z > self.far_m) {
            return 0;
        }
        let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
        let d = n.dot(&p[0].coords);
        // d = 0: the plane passes through the eye (seen edge-on). d > 0: back face.
        if d == 0.0 || (!two_sided && d > 0.0) {
            return 0;
        }
        let cam = &self.camera;
        // 1/z at pixel (u, v) = a·u + b·v + c.
        let a = n.x / (cam.fx * d);
        let b = n.y / (cam.fy * d);
        let c = (n.z - n.x * cam.cx / cam.fx - n.y * cam.cy / cam.fy) / d;
        let inside_guard = |v: &Point3<f64>| {
            v.z >= near && {
                let (u, w) = (cam.fx * v.x / v.z + cam.cx, cam.fy * v.y / v.z + cam.cy);
                u.abs() < GUARD_PX && w.abs() < GUARD_PX
            }
        };
        let plane = InvDepthPlane { a, b, c };
        if p.iter().all(inside_guard) {
            let inv_z = [1.0 / p[0].z, 1.0 / p[1].z, 1.0 / p[2].z];
            let (lo, hi) = min_max(&inv_z);
            let s = p.map(|v| self.to_screen(&v));
            self.raster(&s, &plane, lo, hi, primitive);
            return 1;
        }
        // Clip against the near plane and the guard band (Sutherland–Hodgman).
        let mut poly: Vec<Point3<f64>> = p.to_vec();
        let g = GUARD_PX * 0.999;
        let clip_planes: [(Vector3<f64>, f64); 5] = [
            (Vector3::z(), -near),
            (Vector3::new(cam.fx, 0.0, cam.cx + g), 0.0), // u >= -g
            (Vector3::new(-cam.fx, 0.0, g - cam.cx), 0.0), // u <= g
            (Vector3::new(0.0, cam.fy, cam.cy + g), 0.0), // v >= -g
            (Vector3::new(0.0, -cam.fy, g - cam.cy), 0.0), // v <= g
        ];
        for (normal, offset) in clip_planes {
            poly = clip_polygon(&poly, &normal, offset);
            if poly.len() < 3 {
                return 0;
            }
        }
        let inv_z: Vec<f64> = poly.iter().map(|v| 1.0 / v.z).collect();
        let (lo, hi) = min_max(&inv_z);
        let s: Vec<[f64; 2]> = poly.iter().map(|v| self.to_screen(v)).collect();
        for k in 1..s.len() - 1 {
            self.raster(&[s[0], s[k], s[k + 1]], &plane, lo, hi, primitive);
        }
        s.len() - 2
    }

    fn to_screen(&self, v: &Point3<f64>) -> [f64; 2] {
        let cam = &self.camera;
        [cam.fx * v.x / v.z + cam.cx, cam.fy * v.y / v.z + cam.cy]
    }

    /// Rasterises a screen triangle (pixel coordinates, centre of pixel (i, j) at (i, j)).
    fn raster(
        &mut self,
        s: &[[f64; 2]; 3],
        plane: &InvDepthPlane,
        inv_z_min: f64,
        inv_z_max: f64,
        primitive: u16,
    ) {
        let (width, height) = (self.buffers.width as i64, self.buffers.height as i64);
        // Round half away from zero by truncation (cheaper than `f64::round` on baseline x86).
        let fx = |v: f64| {
            let t = v * SUB as f64;
            (t + if t >= 0.0 { 0.5 } else { -0.5 }) as i64
        };
        let mut v = [
            [fx(s[0][0]), fx(s[0][1])],
            [fx(s[1][0]), fx(s[1][1])],
            [fx(s[2][0]), fx(s[2][1])],
        ];
        let area =
            (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0]);
        if area == 0 {
            return;
        }
        if area < 0 {
            v.swap(1, 2);
        }
        let xmin = v.iter().map(|p| p[0]).min().unwrap_or(0);
        let xmax = v.iter().map(|p| p[0]).max().unwrap_or(0);
        let ymin = v.iter().map(|p| p[1]).min().unwrap_or(0);
        let ymax = v.iter().map(|p| p[1]).max().unwrap_or(0);
        let i0 = ceil_div(xmin, SUB).max(0);
        let i1 = xmax.div_euclid(SUB).min(width - 1);
        let j0 = ceil_div(ymin, SUB).max(0);
        let j1 = ymax.div_euclid(SUB).min(height - 1);
        if i0 > i1 || j0 > j1 {
            return;
        }
        // Edge k from v[k] to v[k+1]: E(px, py) = dx·(py − ay) − dy·(px − ax) ≥ 0 inside.
        // Per row: E(i) = K − dy·SUB·i, with K = dx·(j·SUB − ay) + dy·ax + bias.
        // Per edge: K at the current row, dK per row, m = dy·SUB, and the edge's crossing
        // i = K / m estimated incrementally in floating point (no division per row; the
        // exact integer tests of `first_inside`/`last_inside` correct the estimate).
        let mut edges = [Edge::default(); 3];
        for (k, e) in edges.iter_mut().enumerate() {
            let (a, b) = (v[k], v[(k + 1) % 3]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let top_left = (dy == 0 && dx > 0) || dy < 0;
            let bias = if top_left { 0 } else { -1 };
            let k0 = dx * (j0 * SUB - a[1]) + dy * a[0] + bias;
            let m = dy * SUB;
            let (x0, dxr) = if m == 0 {
                (0.0, 0.0)
            } else {
                (k0 as f64 / m as f64, (dx * SUB) as f64 / m as f64)
            };
            *e = Edge {
                k: k0,
                dk: dx * SUB,
                m,
                x: x0,
                dx: dxr,
            };
        }
        let lo = inv_z_min as f32;
        let hi = inv_z_max as f32;
        let w = width as usize;
        let depth = &mut self.buffers.inv_depth;
        let prim = &mut self.buffers.primitive;
        for j in j0..=j1 {
            let (mut start, mut end) = (i0, i1);
            for e in &mut edges {
                let (kk, m, est) = (e.k, e.m, e.x);
                e.k += e.dk;
                e.x += e.dx;
                if m == 0 {
                    if kk < 0 {
                        start = 1;
                        end = 0;
                    }
                } else if m < 0 {
                    start = start.max(first_inside(kk, m, est, i0, i1));
                } else {
                    end = end.min(last_inside(kk, m, est, i0, i1));
                }
            }
            if start > end {
                continue;
            }
            let row = j as usize * w;
            let span = row + start as usize..=row + end as usize;
            // 1/z along the span: base + a·k, evaluated without a loop-carried sum so that the
            // loop pipelines (and vectorises); f32 keeps ~1e-7 relative precision.
            let base = (plane.a * start as f64 + plane.b * j as f64 + plane.c) as f32;
            let step = plane.a as f32;
            let mut k = 0.0f32;
            for (d, p) in depth[span.clone()].iter_mut().zip(&mut prim[span]) {
                let z = base + step * k;
                let z = if z > hi { hi } else { z };
                let z = if z < lo { lo } else { z };
                let nearer = z > *d;
                *d = if nearer { z } else { *d };
                *p = if nearer { primitive } else { *p };
                k += 1.0;
            }
        }
    }
}

/// One edge of a triangle being rasterised, at the current row.
#[derive(Debug, Clone, Copy, Default)]
struct Edge {
    /// Edge function at pixel column 0 (with the fill-rule bias).
    k: i64,
    /// Change of `k` per row.
    dk: i64,
    /// Decrease of the edge function per column (`dy·SUB`).
    m: i64,
    /// Estimate of the column where the edge function crosses 0 (`k / m`).
    x: f64,
    /// Change of `x` per row.
    dx: f64,
}

/// The smallest `i` in `lo..=hi` with `E(i) = kk − m·i ≥ 0` for `m < 0` (E grows with i),
/// `hi + 1` if none, from an estimate `est ≈ kk / m` corrected with exact integer tests.
#[inline]
fn first_inside(kk: i64, m: i64, est: f64, lo: i64, hi: i64) -> i64 {
    // Truncation is within one of the ceiling; the loops below make it exact.
    let mut s = est.clamp(lo as f64, (hi + 1) as f64) as i64;
    while s <= hi && kk - m * s < 0 {
        s += 1;
    }
    while s > lo && kk - m * (s - 1) >= 0 {
        s -= 1;
    }
    s
}

/// The largest `i` in `lo..=hi` with `E(i) = kk − m·i ≥ 0` for `m > 0` (E falls with i),
/// `lo − 1` if none, from an estimate `est ≈ kk / m`.
#[inline]
fn last_inside(kk: i64, m: i64, est: f64, lo: i64, hi: i64) -> i64 {
    let mut e = est.clamp((lo - 1) as f64, hi as f64) as i64;
    while e >= lo && kk - m * e < 0 {
        e -= 1;
    }
    while e < hi && kk - m * (e + 1) >= 0 {
        e += 1;
    }
    e
}

struct InvDepthPlane {
    a: f64,
    b: f64,
    c: f64,
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        })
}

fn ceil_div(a: i64, m: i64) -> i64 {
    // Only used once per triangle (bounding box); exact.
    -((-a).div_euclid(m))
}

/// Inward normals (not normalised to unit length, but scaled so that `n·c < −r` still means
/// "sphere outside") of the four side planes of the view frustum, half a pixel outside the
/// image border.
fn frustum_planes(cam: &CameraModel) -> [Vector3<f64>; 4] {
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    [
        Vector3::new(cam.fx, 0.0, cam.cx + 0.5).normalize(),
        Vector3::new(-cam.fx, 0.0, w - 0.5 - cam.cx).normalize(),
        Vector3::new(0.0, cam.fy, cam.cy + 0.5).normalize(),
        Vector3::new(0.0, -cam.fy, h - 0.5 - cam.cy).normalize(),
    ]
}

/// The part of the convex polygon `poly` where `normal·p + offset ≥ 0`.
fn clip_polygon(poly: &[Point3<f64>], normal: &Vector3<f64>, offset: f64) -> Vec<Point3<f64>> {
    let dist = |p: &Point3<f64>| normal.dot(&p.coords) + offset;
    let mut out = Vec::with_capacity(poly.len() + 2);
    for k in 0..poly.len() {
        let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
        let (da, db) = (dist(&a), dist(&b));
        if da >= 0.0 {
            out.push(a);
        }
        if (da >= 0.0) != (db >= 0.0) {
            let t = da / (da - db);
            out.push(a + (b - a) * t);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::look_at;

    fn scene(text: &str) -> Scene {
        Scene::from_toml_str(text, std::path::Path::new("t.toml")).unwrap()
    }

    fn down_camera(height: f64) -> Isometry3<f64> {
        look_at(
            &Point3::new(0.0, 0.0, height),
            &Point3::origin(),
            &Vector3::x(),
        )
        .unwrap()
    }

    #[test]
    fn tiled_plane_has_no_cracks_or_double_hits() {
        // A heightfield without bumps: thousands of small triangles sharing edges, seen at an
        // angle; every pixel must be covered and the exact plane depth must hold everywhere.
        let s = scene(
            "[[objects]]\nname = \"g\"\nshape = \"heightfield\"\nextent_m = [6, 6]\nresolution_m = 0.05\n",
        );
        let rs = RenderScene::new(&s);
        let cam = CameraModel::D435_SIM_640X480;
        let mut r = Rasterizer::new(cam);
        let pose = look_at(
            &Point3::new(-0.4, 0.1, 0.6),
            &Point3::new(0.5, 0.0, 0.0),
            &Vector3::z(),
        )
        .unwrap();
        r.render(&rs, &pose);
        let b = r.buffers();
        let camera_from_world = pose.inverse();
        let normal = camera_from_world * Vector3::z();
        let d = normal.dot(&(camera_from_world * Point3::origin()).coords);
        for j in 0..b.height {
            for i in 0..b.width {
                let k = j * b.width + i;
                assert_eq!(b.primitive[k], 1, "pixel ({i}, {j}) not covered");
                let ray = Vector3::new(
                    (i as f64 - cam.cx) / cam.fx,
                    (j as f64 - cam.cy) / cam.fy,
                    1.0,
                );
                let z = d / normal.dot(&ray);
                let got = b.depth_m(k).unwrap();
                assert!((got - z).abs() < 2e-6 * z, "({i}, {j}): {got} vs {z}");
            }
        }
    }

    #[test]
    fn span_bounds_match_brute_force() {
        let mut rng = 12345u64;
        let mut next = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 20) as i64
        };
        for _ in 0..20_000 {
            let kk = next() % 2_000_000_000 - 1_000_000_000;
            let m = (next() % 4_000_000 + 1) * if next() % 2 == 0 { 1 } else { -1 };
            let (lo, hi) = (next() % 50, 50 + next() % 600);
            let inside = |i: i64| kk - m * i >= 0;
            // Estimates off by a few columns, as the incremental ones may be.
            let est = kk as f64 / m as f64 + (next() % 7 - 3) as f64 * 0.7;
            if m < 0 {
                let want = (lo..=hi).find(|&i| inside(i)).unwrap_or(hi + 1);
                assert_eq!(first_inside(kk, m, est, lo, hi), want, "kk {kk} m {m}");
            } else {
                let want = (lo..=hi).rev().find(|&i| inside(i)).unwrap_or(lo - 1);
                assert_eq!(last_inside(kk, m, est, lo, hi), want, "kk {kk} m {m}");
            }
        }
    }

    #[test]
    fn back_faces_are_culled_but_meshes_are_two_sided() {
        // Plane facing down (rolled 180°): invisible from above.
        let s = scene(
            "[[objects]]\nname = \"p\"\nshape = \"plane\"\nextent_m = [2, 2]\npose = { rpy_deg = [180, 0, 0] }\n",
        );
        let mut r = Rasterizer::new(CameraModel::D435_SIM_640X480);
        r.render(&RenderScene::new(&s), &down_camera(1.0));
        assert!(r.buffers().primitive.iter().all(|&p| p == 0));
    }

    #[test]
    fn culling_skips_chunks_behind_the_camera() {
        let s = scene(
            "[[objects]]\nname = \"a\"\nshape = \"sphere\"\nradius_m = 0.1\npose = { position_m = [0, 0, 2] }\n\
             [[objects]]\nname = \"b\"\nshape = \"sphere\"\nradius_m = 0.1\n",
        );
        let rs = RenderScene::new(&s);
        let mut r = Rasterizer::new(CameraModel::D435_SIM_640X480);
        let stats = r.render(&rs, &down_camera(1.0));
        assert_eq!(stats.chunks_drawn, 1);
        let hit: Vec<u16> = r
            .buffers()
            .primitive
            .iter()
            .copied()
            .filter(|&p| p != 0)
            .collect();
        assert!(!hit.is_empty() && hit.iter().all(|&p| p == 2));
    }
}
