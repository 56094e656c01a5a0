use crate::{CameraIntrinsics, Header, MAX_DEPTH_PIXELS, Pose, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// A per-pixel segment label image belonging to one [`DepthFrame`](crate::DepthFrame).
///
/// Published by segmentation on the `labels` topic (and by the simulated camera on
/// `labels_truth` with ground-truth instance ids). Its resolution may be below the depth
/// frame's (segmentation subsamples by 2); `intrinsics` are those of the label image.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/LabelFrame/v1")]
pub struct LabelFrame {
    /// Common header; `stamp_ns` and `frame_id` are copied from the depth frame.
    pub header: Header,
    /// `header.sequence` of the depth frame these labels were computed from.
    pub depth_sequence: u64,
    /// Pose of the camera optical frame in the world frame (copied from the depth frame).
    pub world_from_camera: Pose,
    /// Intrinsics of the label image (the depth frame's scaled by `1 / subsample`).
    pub intrinsics: CameraIntrinsics,
    /// Label image width in pixels.
    pub width: u32,
    /// Label image height in pixels.
    pub height: u32,
    /// Depth pixels per label pixel along each axis (1 = full resolution, 2 = half).
    pub subsample: u32,
    /// Number of distinct non-zero labels in the image; labels are `1..=segment_count`.
    pub segment_count: u32,
    /// Labels, row-major, row stride = `width`; 0 = no segment (edge, invalid depth).
    pub labels: [u16; MAX_DEPTH_PIXELS],
}

impl_message!(LabelFrame, "rescue_grasp/LabelFrame/v1", trailing: labels, |s| s.width as usize * s.height as usize);

impl LabelFrame {
    /// The meaningful labels, `width * height` of them.
    pub fn label_image(&self) -> &[u16] {
        let n = (self.width as usize * self.height as usize).min(MAX_DEPTH_PIXELS);
        &self.labels[..n]
    }
}

impl core::fmt::Debug for LabelFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LabelFrame")
            .field("header", &self.header)
            .field("depth_sequence", &self.depth_sequence)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("subsample", &self.subsample)
            .field("segment_count", &self.segment_count)
            .finish_non_exhaustive()
    }
}
