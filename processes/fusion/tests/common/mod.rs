//! Analytic test scenes: exact depth images of planes, boxes and spheres, and the distance of
//! a point to their surfaces.
#![allow(dead_code)]

use fusion::math::{Pinhole, Rigid, Vec3, cross, dot, normalized, sub};

/// A primitive of an analytic scene.
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    /// The plane `z = height` (seen from above), limited to `|x|, |y| <= half`.
    Floor { height: f32, half: f32 },
    /// An axis-aligned box.
    Box { min: Vec3, max: Vec3 },
    /// A sphere.
    Sphere { center: Vec3, radius: f32 },
}

impl Shape {
    /// Ray parameter of the first hit of `o + t d` (`d` unit), if any.
    fn hit(&self, o: Vec3, d: Vec3) -> Option<f32> {
        match *self {
            Shape::Floor { height, half } => {
                if d[2].abs() < 1e-9 {
                    return None;
                }
                let t = (height - o[2]) / d[2];
                let p = [o[0] + t * d[0], o[1] + t * d[1]];
                (t > 0.0 && p[0].abs() <= half && p[1].abs() <= half).then_some(t)
            }
            Shape::Box { min, max } => {
                let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
                for k in 0..3 {
                    if d[k].abs() < 1e-12 {
                        if o[k] < min[k] || o[k] > max[k] {
                            return None;
                        }
                        continue;
                    }
                    let (a, b) = ((min[k] - o[k]) / d[k], (max[k] - o[k]) / d[k]);
                    t0 = t0.max(a.min(b));
                    t1 = t1.min(a.max(b));
                }
                (t0 <= t1 && t0 > 0.0).then_some(t0)
            }
            Shape::Sphere { center, radius } => {
                let oc = sub(o, center);
                let b = dot(oc, d);
                let c = dot(oc, oc) - radius * radius;
                let disc = b * b - c;
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                (t > 0.0).then_some(t)
            }
        }
    }

    /// Unsigned distance from `p` to the surface.
    pub fn distance(&self, p: Vec3) -> f32 {
        match *self {
            Shape::Floor { height, .. } => (p[2] - height).abs(),
            Shape::Box { min, max } => {
                let c = [
                    (min[0] + max[0]) / 2.0,
                    (min[1] + max[1]) / 2.0,
                    (min[2] + max[2]) / 2.0,
                ];
                let h = [
                    (max[0] - min[0]) / 2.0,
                    (max[1] - min[1]) / 2.0,
                    (max[2] - min[2]) / 2.0,
                ];
                let q: Vec3 = std::array::from_fn(|k| (p[k] - c[k]).abs() - h[k]);
                let outside = q.map(|v| v.max(0.0));
                let inside = q[0].max(q[1]).max(q[2]).min(0.0);
                (dot(outside, outside).sqrt() + inside).abs()
            }
            Shape::Sphere { center, radius } => (fusion::math::norm(sub(p, center)) - radius).abs(),
        }
    }
}

/// The depth (along the optical axis, metres, 0 = nothing) and the index + 1 of the shape
/// seen at each pixel of a `w x h` camera with intrinsics `k` at `world_from_camera`.
pub fn render(
    shapes: &[Shape],
    k: &Pinhole,
    w: usize,
    h: usize,
    world_from_camera: &Rigid,
) -> (Vec<f32>, Vec<u16>) {
    let mut depth = vec![0.0f32; w * h];
    let mut ids = vec![0u16; w * h];
    let o = world_from_camera.translation;
    for v in 0..h {
        for u in 0..w {
            let ray_c = [(u as f32 - k.cx) / k.fx, (v as f32 - k.cy) / k.fy, 1.0];
            let d = normalized(world_from_camera.rotate(ray_c)).expect("ray");
            let z_per_t = 1.0 / fusion::math::norm(ray_c);
            let mut best = f32::INFINITY;
            for (i, s) in shapes.iter().enumerate() {
                if let Some(t) = s.hit(o, d)
                    && t < best
                {
                    best = t;
                    ids[v * w + u] = i as u16 + 1;
                }
            }
            if best.is_finite() {
                depth[v * w + u] = best * z_per_t;
            }
        }
    }
    (depth, ids)
}

/// `world_from_camera` of a camera at `eye` looking at `target` (image up close to +z).
pub fn look_at(eye: Vec3, target: Vec3) -> Rigid {
    let z = normalized(sub(target, eye)).expect("eye != target");
    let up = if z[2].abs() > 0.99 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    let x = normalized(cross(z, up)).expect("not parallel");
    let y = cross(z, x);
    Rigid {
        rotation: [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]],
        translation: eye,
    }
}

/// Cameras on a ring of `n` around `target` at `distance`, at `elevation_deg`.
pub fn ring(target: Vec3, distance: f32, elevation_deg: f32, n: usize) -> Vec<Rigid> {
    let el = elevation_deg.to_radians();
    (0..n)
        .map(|i| {
            let az = i as f32 / n as f32 * std::f32::consts::TAU + 0.3;
            let eye = [
                target[0] + distance * el.cos() * az.cos(),
                target[1] + distance * el.cos() * az.sin(),
                target[2] + distance * el.sin(),
            ];
            look_at(eye, target)
        })
        .collect()
}

/// Depth in units of `scale` metres (rounded), 0 where nothing was hit.
pub fn quantize(depth: &[f32], scale: f32) -> Vec<u16> {
    depth
        .iter()
        .map(|&d| {
            if d > 0.0 {
                (d / scale).round().min(65534.0) as u16
            } else {
                0
            }
        })
        .collect()
}
