//! The one place where nalgebra f64 values become parry3d's glam f32 values and back.
//!
//! Kinematics, IK and every public pose of this crate are nalgebra `f64`; parry3d 0.31 works
//! in glam `f32` (`parry3d::math::{Pose, Vector}`). Relative poses are composed in f64
//! *before* crossing this boundary (see [`crate::collision`]), so the f32 rounding applies to
//! small, object-local numbers only (about 1e-7 m at arm scale). Isometries go through
//! glamx's `nalgebra` feature (`Pose3: From<Isometry3<f32>>`), vectors through nalgebra's
//! `convert-glam033` conversions that glamx enables.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::math::{Pose, Vector};

/// A nalgebra f64 isometry as a parry pose (rounded to f32).
#[inline]
pub fn pose_to_parry(iso: &Isometry3<f64>) -> Pose {
    Pose::from(iso.cast::<f32>())
}

/// A parry pose as a nalgebra f64 isometry.
#[inline]
pub fn pose_from_parry(pose: &Pose) -> Isometry3<f64> {
    Isometry3::<f32>::from(*pose).cast::<f64>()
}

/// A nalgebra f64 vector as a parry vector (rounded to f32).
#[inline]
pub fn vector_to_parry(v: &Vector3<f64>) -> Vector {
    Vector::from(v.cast::<f32>())
}

/// A nalgebra f64 point as a parry vector (parry 0.31 has no separate point type).
#[inline]
pub fn point_to_parry(p: &Point3<f64>) -> Vector {
    vector_to_parry(&p.coords)
}

/// A parry vector as a nalgebra f64 vector.
#[inline]
pub fn vector_from_parry(v: Vector) -> Vector3<f64> {
    Vector3::<f32>::from(v).cast::<f64>()
}

/// A length in m, f64 to parry's f32.
#[inline]
pub fn real_to_parry(x: f64) -> f32 {
    x as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn pose_round_trip_within_f32_precision() {
        let iso = Isometry3::from_parts(
            Translation3::new(0.3, -1.2, 0.75),
            UnitQuaternion::from_euler_angles(0.3, -0.4, 2.0),
        );
        let back = pose_from_parry(&pose_to_parry(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-6);
        // Same action on a point both sides of the boundary.
        let p = Point3::new(0.1, 0.2, -0.3);
        let mapped = pose_to_parry(&iso) * point_to_parry(&p);
        assert!((vector_from_parry(mapped) - (iso * p).coords).norm() < 1e-6);
    }
}
