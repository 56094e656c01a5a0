//! Small `f32` geometry for the hot loops: 3-vectors, a rigid transform, pinhole intrinsics.
//!
//! The message types carry `f64` poses (quaternion + translation); they are converted once
//! per frame into [`Rigid`] (rotation matrix + translation, `f32`), which is what the
//! integration loops use. nalgebra is used only at this boundary.

use shared_types::{CameraIntrinsics, Pose};

/// A 3-vector, metres unless said otherwise.
pub type Vec3 = [f32; 3];

/// `a + b`.
#[inline]
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b`.
#[inline]
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `a * s`.
#[inline]
pub fn scale(a: Vec3, s: f32) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Dot product.
#[inline]
pub fn dot(a: Vec3, b: Vec3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Cross product.
#[inline]
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Euclidean length.
#[inline]
pub fn norm(a: Vec3) -> f32 {
    dot(a, a).sqrt()
}

/// `a / |a|`, or `None` for a (near) zero vector.
#[inline]
pub fn normalized(a: Vec3) -> Option<Vec3> {
    let n = norm(a);
    (n > 1e-12 && n.is_finite()).then(|| scale(a, 1.0 / n))
}

/// A rigid transform `a_from_b`: `p_a = rotation * p_b + translation`.
///
/// `rotation` is row-major: `rotation[i]` is row `i`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation matrix, row-major.
    pub rotation: [[f32; 3]; 3],
    /// Translation, metres, in frame `a`.
    pub translation: Vec3,
}

impl Rigid {
    /// The identity.
    pub const IDENTITY: Rigid = Rigid {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// The transform of a message pose; `None` when it is not finite or the quaternion has
    /// (near) zero length. The quaternion is normalised.
    pub fn from_pose(p: &Pose) -> Option<Rigid> {
        let [x, y, z, w] = p.rotation_xyzw;
        let n = (x * x + y * y + z * z + w * w).sqrt();
        if !(n.is_finite() && n > 1e-9 && p.translation_m.iter().all(|v| v.is_finite())) {
            return None;
        }
        let (x, y, z, w) = (x / n, y / n, z / n, w / n);
        let r = [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ];
        Some(Rigid {
            rotation: r.map(|row| row.map(|v| v as f32)),
            translation: p.translation_m.map(|v| v as f32),
        })
    }

    /// The transform of an nalgebra isometry.
    pub fn from_isometry(iso: &nalgebra::Isometry3<f64>) -> Rigid {
        let m = iso.rotation.to_rotation_matrix();
        let m = m.matrix();
        Rigid {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32)),
            translation: [
                iso.translation.vector.x as f32,
                iso.translation.vector.y as f32,
                iso.translation.vector.z as f32,
            ],
        }
    }

    /// The message form (quaternion `[x, y, z, w]`).
    pub fn to_pose(&self) -> Pose {
        let m = nalgebra::Matrix3::from_fn(|i, j| f64::from(self.rotation[i][j]));
        let rot = nalgebra::Rotation3::from_matrix(&m);
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
        Pose {
            translation_m: self.translation.map(f64::from),
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    /// `rotation * v` (a direction: rotated, not translated).
    #[inline]
    pub fn rotate(&self, v: Vec3) -> Vec3 {
        let r = &self.rotation;
        [dot(r[0], v), dot(r[1], v), dot(r[2], v)]
    }

    /// `self * p` (a point).
    #[inline]
    pub fn apply(&self, p: Vec3) -> Vec3 {
        add(self.rotate(p), self.translation)
    }

    /// The inverse transform `b_from_a`.
    pub fn inverse(&self) -> Rigid {
        let r = &self.rotation;
        let rt = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        let t = self.translation;
        let inv_t = [-dot(rt[0], t), -dot(rt[1], t), -dot(rt[2], t)];
        Rigid {
            rotation: rt,
            translation: inv_t,
        }
    }

    /// Column `j` of the rotation (the image of axis `j`).
    #[inline]
    pub fn column(&self, j: usize) -> Vec3 {
        [
            self.rotation[0][j],
            self.rotation[1][j],
            self.rotation[2][j],
        ]
    }
}

/// Pinhole intrinsics in pixels for one image resolution; pixel `(u, v)` with depth `z` is the
/// optical-frame point `((u - cx) z / fx, (v - cy) z / fy, z)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point column, pixels.
    pub cx: f32,
    /// Principal point row, pixels.
    pub cy: f32,
}

impl Pinhole {
    /// From the message form.
    pub fn from_message(k: &CameraIntrinsics) -> Pinhole {
        Pinhole {
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
        }
    }

    /// The message form.
    pub fn to_message(&self) -> CameraIntrinsics {
        CameraIntrinsics {
            fx: f64::from(self.fx),
            fy: f64::from(self.fy),
            cx: f64::from(self.cx),
            cy: f64::from(self.cy),
        }
    }

    /// Whether the focal lengths are positive and everything is finite.
    pub fn is_usable(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite()
    }
}

/// An axis-aligned box, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3,
    /// Maximum corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (grows with [`Aabb::grow`]).
    pub const EMPTY: Aabb = Aabb {
        min: [f32::INFINITY; 3],
        max: [f32::NEG_INFINITY; 3],
    };

    /// Extends the box to hold `p`.
    #[inline]
    pub fn grow(&mut self, p: Vec3) {
        for k in 0..3 {
            self.min[k] = self.min[k].min(p[k]);
            self.max[k] = self.max[k].max(p[k]);
        }
    }

    /// Whether the box holds no point.
    pub fn is_empty(&self) -> bool {
        (0..3).any(|k| self.min[k] > self.max[k])
    }

    /// The box grown by `r` on every side.
    pub fn expanded(&self, r: f32) -> Aabb {
        Aabb {
            min: self.min.map(|v| v - r),
            max: self.max.map(|v| v + r),
        }
    }

    /// Squared distance from `p` to the box (0 inside).
    #[inline]
    pub fn distance_sq(&self, p: Vec3) -> f32 {
        let mut d = 0.0;
        for k in 0..3 {
            let e = (self.min[k] - p[k]).max(0.0).max(p[k] - self.max[k]);
            d += e * e;
        }
        d
    }

    /// Whether two boxes overlap (touching counts).
    pub fn intersects(&self, o: &Aabb) -> bool {
        (0..3).all(|k| self.min[k] <= o.max[k] && o.min[k] <= self.max[k])
    }

    /// Whether `p` is inside (borders included).
    #[inline]
    pub fn contains(&self, p: Vec3) -> bool {
        (0..3).all(|k| self.min[k] <= p[k] && p[k] <= self.max[k])
    }
}

/// A sphere, world frame, metres (the operator's area of interest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Centre.
    pub center: Vec3,
    /// Radius.
    pub radius: f32,
}

impl Sphere {
    /// Whether the sphere and the box overlap.
    pub fn intersects(&self, b: &Aabb) -> bool {
        b.distance_sq(self.center) <= self.radius * self.radius
    }

    /// Whether `p` is inside.
    #[inline]
    pub fn contains(&self, p: Vec3) -> bool {
        let d = sub(p, self.center);
        dot(d, d) <= self.radius * self.radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip_and_inverse() {
        let iso = nalgebra::Isometry3::new(
            nalgebra::Vector3::new(0.3, -0.2, 0.9),
            nalgebra::Vector3::new(0.4, -1.1, 0.25),
        );
        let r = Rigid::from_isometry(&iso);
        let back = Rigid::from_pose(&r.to_pose()).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                assert!((back.rotation[i][j] - r.rotation[i][j]).abs() < 1e-6);
            }
        }
        let p = [0.1, 0.7, -0.3];
        let q = r.inverse().apply(r.apply(p));
        assert!(norm(sub(p, q)) < 1e-6);
        let expected = iso * nalgebra::Point3::new(0.1, 0.7, -0.3);
        let got = r.apply(p);
        assert!((got[0] as f64 - expected.x).abs() < 1e-6);
        assert!((got[2] as f64 - expected.z).abs() < 1e-6);
        assert!(
            Rigid::from_pose(&Pose {
                translation_m: [0.0; 3],
                rotation_xyzw: [0.0; 4]
            })
            .is_none()
        );
    }

    #[test]
    fn box_and_sphere_queries() {
        let b = Aabb {
            min: [0.0; 3],
            max: [1.0; 3],
        };
        assert_eq!(b.distance_sq([0.5, 0.5, 0.5]), 0.0);
        assert!((b.distance_sq([2.0, 0.5, 0.5]) - 1.0).abs() < 1e-6);
        let s = Sphere {
            center: [2.0, 0.5, 0.5],
            radius: 0.99,
        };
        assert!(!s.intersects(&b));
        assert!(Sphere { radius: 1.01, ..s }.intersects(&b));
        let mut e = Aabb::EMPTY;
        assert!(e.is_empty());
        e.grow([1.0, 2.0, 3.0]);
        assert!(!e.is_empty() && e.contains([1.0, 2.0, 3.0]));
    }
}
