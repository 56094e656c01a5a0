use iceoryx2::prelude::ZeroCopySend;
/// A rigid transform `a_from_b`: maps coordinates in frame `b` into frame `a`.
///
/// `p_a = R * p_b + t`. Rotation as a unit quaternion (x, y, z, w). Field names of the
/// containing message say which frames (e.g. `world_from_camera`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/Pose/v1")]
pub struct Pose {
    /// Translation `t` in metres, expressed in frame `a`.
    pub translation_m: [f64; 3],
    /// Rotation as a unit quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation_m: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Pinhole intrinsics of an image, in pixels, for the image's own resolution.
///
/// A pixel `(u, v)` (column, row; origin at the centre of the top-left pixel) with depth `z`
/// (metres along the optical axis) is the point `((u - cx) z / fx, (v - cy) z / fy, z)` in the
/// camera's optical frame (x right, y down, z forward).
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/CameraIntrinsics/v1")]
pub struct CameraIntrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point, column, pixels.
    pub cx: f64,
    /// Principal point, row, pixels.
    pub cy: f64,
}
