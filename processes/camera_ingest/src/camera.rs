//! Pinhole camera model, poses and their message forms.

use nalgebra::{Isometry3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use shared_types::{CameraIntrinsics, MAX_DEPTH_HEIGHT, MAX_DEPTH_WIDTH, Pose};

/// A pinhole camera: image size and intrinsics in pixels.
///
/// Pixel `(u, v)` (column, row) has its centre at image coordinates `(u, v)`; a point
/// `(x, y, z)` of the optical frame (x right, y down, z forward) projects to
/// `(fx·x/z + cx, fy·y/z + cy)`, as in [`CameraIntrinsics`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraModel {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
}

impl CameraModel {
    /// The default simulated wrist camera: 640 x 480, fx = fy = 615 px (about 55° x 43°
    /// field of view), principal point at the image centre.
    pub const D435_SIM_640X480: CameraModel = CameraModel {
        width: 640,
        height: 480,
        fx: 615.0,
        fy: 615.0,
        cx: 319.5,
        cy: 239.5,
    };

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Checks that the size fits a `DepthFrame` and the intrinsics are usable.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0
            || self.height == 0
            || self.width as usize > MAX_DEPTH_WIDTH
            || self.height as usize > MAX_DEPTH_HEIGHT
        {
            return Err(format!(
                "image size {}x{} outside 1x1..={MAX_DEPTH_WIDTH}x{MAX_DEPTH_HEIGHT}",
                self.width, self.height
            ));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive focal length, found {v}"));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(format!("{name} must be finite, found {v}"));
            }
        }
        Ok(())
    }

    /// The message form of the intrinsics.
    pub fn intrinsics(&self) -> CameraIntrinsics {
        CameraIntrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// The camera with the given size and message intrinsics.
    pub fn from_intrinsics(width: u32, height: u32, k: &CameraIntrinsics) -> Self {
        Self {
            width,
            height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        }
    }

    /// The point of pixel `(u, v)` at depth `z` (metres along the optical axis), optical frame.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Point3<f64> {
        Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// The image coordinates of `p` (optical frame), `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// `world_from_camera` of an optical frame at `eye` looking at `target`, with the image's
/// "up" (−y) as close to `up` as possible.
///
/// Returns `None` when `eye == target` or the viewing direction is parallel to `up`.
pub fn look_at(
    eye: &Point3<f64>,
    target: &Point3<f64>,
    up: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let z = (target - eye).try_normalize(1e-12)?;
    let x = z.cross(up).try_normalize(1e-9)?;
    let y = z.cross(&x);
    let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
    Some(Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// The message form of a transform: translation and quaternion `[x, y, z, w]`.
pub fn pose_to_message(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    Pose {
        translation_m: iso.translation.vector.into(),
        rotation_xyzw: [q.i, q.j, q.k, q.w],
    }
}

/// The transform of a message pose; the quaternion is normalised. `None` if it is not finite
/// or has zero length.
pub fn pose_from_message(p: &Pose) -> Option<Isometry3<f64>> {
    let [x, y, z, w] = p.rotation_xyzw;
    let q = Quaternion::new(w, x, y, z);
    if !q
        .coords
        .iter()
        .chain(p.translation_m.iter())
        .all(|v| v.is_finite())
        || q.norm() < 1e-9
    {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::from(Vector3::from(p.translation_m)),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// A transform from a row-major 4x4 homogeneous matrix (e.g. a 7-Scenes `pose.txt`).
///
/// The rotation part is orthonormalised; returns an error when the matrix is not rigid
/// within 1e-3 or its last row is not `0 0 0 1`.
pub fn isometry_from_matrix(m: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, String> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err("the matrix has non-finite entries".into());
    }
    let last = m[3];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(format!("the last row is {last:?}, expected [0, 0, 0, 1]"));
    }
    let r = nalgebra::Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let orth = (r.transpose() * r - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if orth > 1e-3 || r.determinant() < 0.0 {
        return Err(format!(
            "the rotation part is not a rotation (|RᵀR − I| = {orth:.2e}, det = {:.3})",
            r.determinant()
        ));
    }
    let rot = Rotation3::from_matrix(&r);
    Ok(Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_gives_optical_axes() {
        let eye = Point3::new(0.0, 0.0, 1.0);
        let target = Point3::new(1.0, 0.0, 1.0);
        let t = look_at(&eye, &target, &Vector3::z()).unwrap();
        // Optical z forward along world +x, x right = world −y, y down = world −z.
        let r = t.rotation;
        assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::x() + Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
        assert!(look_at(&eye, &eye, &Vector3::z()).is_none());
        assert!(look_at(&eye, &Point3::new(0.0, 0.0, 0.0), &Vector3::z()).is_none());
    }

    #[test]
    fn pose_round_trips() {
        let t = look_at(
            &Point3::new(0.3, -0.2, 0.7),
            &Point3::new(0.6, 0.1, 0.0),
            &Vector3::z(),
        )
        .unwrap();
        let back = pose_from_message(&pose_to_message(&t)).unwrap();
        assert!((back.to_homogeneous() - t.to_homogeneous()).abs().max() < 1e-12);
        let m = t.to_homogeneous();
        let rows: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        let back = isometry_from_matrix(&rows).unwrap();
        assert!((back.to_homogeneous() - m).abs().max() < 1e-9);
        let mut bad = rows;
        bad[0][0] = 2.0;
        assert!(
            isometry_from_matrix(&bad)
                .unwrap_err()
                .contains("not a rotation")
        );
    }

    #[test]
    fn projection_inverts_unprojection() {
        let c = CameraModel::D435_SIM_640X480;
        let p = c.unproject(100.0, 400.0, 0.8);
        let (u, v) = c.project(&p).unwrap();
        assert!((u - 100.0).abs() < 1e-9 && (v - 400.0).abs() < 1e-9);
        assert!(c.validate().is_ok());
        assert!(CameraModel { width: 2000, ..c }.validate().is_err());
        assert!(CameraModel { fx: 0.0, ..c }.validate().is_err());
    }
}
