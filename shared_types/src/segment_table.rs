use crate::{Header, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Segments one [`SegmentTable`] lists.
pub const MAX_SEGMENTS: usize = 1024;

/// One segment of the map.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/SegmentInfo/v1")]
pub struct SegmentInfo {
    /// Map segment label (as in [`Voxel::label`](crate::Voxel::label)), never 0.
    pub id: u32,
    /// Number of surface voxels carrying the label.
    pub voxel_count: u32,
    /// Axis-aligned bounding box minimum corner, world frame, metres.
    pub bbox_min_m: [f32; 3],
    /// Axis-aligned bounding box maximum corner, world frame, metres.
    pub bbox_max_m: [f32; 3],
    /// Centroid of the segment's voxels, world frame, metres.
    pub centroid_m: [f32; 3],
    /// Mean label confidence of the segment's voxels.
    pub mean_confidence: f32,
}

/// The segments of the map, published by fusion on `segments` after each integrated frame.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/SegmentTable/v1")]
pub struct SegmentTable {
    /// Common header; `frame_id` is the world frame.
    pub header: Header,
    /// Number of valid entries in `segments`.
    pub segment_count: u32,
    /// Number of segments the map holds; above `segment_count` when the table was cut to
    /// capacity (the largest segments are kept).
    pub total_segments: u32,
    /// Segments ordered by id, the first `segment_count` valid.
    pub segments: [SegmentInfo; MAX_SEGMENTS],
}

impl_message!(SegmentTable, "rescue_grasp/SegmentTable/v1", trailing: segments, |s| s.segment_count as usize);

impl SegmentTable {
    /// The valid entries.
    pub fn entries(&self) -> &[SegmentInfo] {
        &self.segments[..(self.segment_count as usize).min(MAX_SEGMENTS)]
    }
}

impl core::fmt::Debug for SegmentTable {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SegmentTable")
            .field("header", &self.header)
            .field("segment_count", &self.segment_count)
            .field("total_segments", &self.total_segments)
            .finish_non_exhaustive()
    }
}
