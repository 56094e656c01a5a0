use crate::{CameraIntrinsics, Header, Pose, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Largest image width a [`DepthFrame`] or [`LabelFrame`](crate::LabelFrame) carries, pixels.
pub const MAX_DEPTH_WIDTH: usize = 1280;
/// Largest image height a [`DepthFrame`] or [`LabelFrame`](crate::LabelFrame) carries, pixels.
pub const MAX_DEPTH_HEIGHT: usize = 720;
/// Pixel capacity of an image message.
pub const MAX_DEPTH_PIXELS: usize = MAX_DEPTH_WIDTH * MAX_DEPTH_HEIGHT;

/// One depth image of the wrist camera with the pose it was taken from.
///
/// Published by camera ingest on the `depth` topic at the camera rate (30 Hz by default).
/// `header.frame_id` names the camera's optical frame (x right, y down, z forward);
/// `header.stamp_ns` is the exposure time.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/DepthFrame/v1")]
pub struct DepthFrame {
    /// Common header; `frame_id` is the camera optical frame.
    pub header: Header,
    /// Pose of the camera optical frame in the world frame at `header.stamp_ns`.
    pub world_from_camera: Pose,
    /// Intrinsics of this image (its own resolution).
    pub intrinsics: CameraIntrinsics,
    /// Image width in pixels, `1..=MAX_DEPTH_WIDTH`.
    pub width: u32,
    /// Image height in pixels, `1..=MAX_DEPTH_HEIGHT`.
    pub height: u32,
    /// Metres per depth unit: depth in metres = `pixels[i] as f32 * depth_scale_m`
    /// (0.001 for millimetre depth, as the D435 delivers by default).
    pub depth_scale_m: f32,
    /// Reserved, zero; keeps `pixels` 8-byte aligned without implicit padding.
    pub reserved: u32,
    /// Depth along the optical axis in units of `depth_scale_m`, row-major, row stride =
    /// `width`; only the first `width * height` entries are meaningful. 0 = no measurement.
    pub pixels: [u16; MAX_DEPTH_PIXELS],
}

impl_message!(DepthFrame, "rescue_grasp/DepthFrame/v1", trailing: pixels, |s| s.pixel_count());

impl DepthFrame {
    /// Number of meaningful pixels, `width * height`, clamped to the capacity.
    pub fn pixel_count(&self) -> usize {
        (self.width as usize * self.height as usize).min(MAX_DEPTH_PIXELS)
    }

    /// The meaningful pixels, `width * height` of them.
    pub fn depth(&self) -> &[u16] {
        &self.pixels[..self.pixel_count()]
    }

    /// The meaningful pixels, mutable.
    pub fn depth_mut(&mut self) -> &mut [u16] {
        let n = self.pixel_count();
        &mut self.pixels[..n]
    }

    /// Checks that the image size fits the capacity and the depth scale is usable.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.width as usize > MAX_DEPTH_WIDTH {
            return Err(format!(
                "width {} outside 1..={MAX_DEPTH_WIDTH}",
                self.width
            ));
        }
        if self.height == 0 || self.height as usize > MAX_DEPTH_HEIGHT {
            return Err(format!(
                "height {} outside 1..={MAX_DEPTH_HEIGHT}",
                self.height
            ));
        }
        if !(self.depth_scale_m.is_finite() && self.depth_scale_m > 0.0) {
            return Err(format!(
                "depth_scale_m {} is not positive",
                self.depth_scale_m
            ));
        }
        Ok(())
    }
}

impl core::fmt::Debug for DepthFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("DepthFrame")
            .field("header", &self.header)
            .field("world_from_camera", &self.world_from_camera)
            .field("intrinsics", &self.intrinsics)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("depth_scale_m", &self.depth_scale_m)
            .finish_non_exhaustive()
    }
}
