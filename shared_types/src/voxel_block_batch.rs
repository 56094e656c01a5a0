use crate::{Header, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Voxels along each edge of a block.
pub const BLOCK_EDGE_VOXELS: usize = 8;
/// Voxels in a block (8 x 8 x 8).
pub const VOXELS_PER_BLOCK: usize = BLOCK_EDGE_VOXELS * BLOCK_EDGE_VOXELS * BLOCK_EDGE_VOXELS;
/// Blocks one [`VoxelBlockBatch`] carries; a frame that changes more is sent as several batches.
pub const MAX_BLOCKS_PER_BATCH: usize = 128;

/// One TSDF voxel with its segment label.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/Voxel/v1")]
pub struct Voxel {
    /// Truncated signed distance to the surface in metres, in `[-truncation_m, truncation_m]`;
    /// positive in front of the surface (free space), negative behind it.
    pub tsdf_m: f32,
    /// Integration weight (sum of per-frame weights, capped at the map's maximum); 0 = unobserved.
    pub weight: f32,
    /// Map segment label; 0 = none.
    pub label: u32,
    /// Confidence of `label` (number of frames that confirmed it, see fusion's update rule).
    pub confidence: f32,
}

/// An 8x8x8 block of voxels.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/VoxelBlock/v1")]
pub struct VoxelBlock {
    /// Integer block coordinates: the block covers world points from
    /// `block_index * 8 * voxel_size_m` (inclusive) to `(block_index + 1) * 8 * voxel_size_m`.
    pub block_index: [i32; 3],
    /// Reserved, zero.
    pub reserved: u32,
    /// Voxels, x fastest, then y, then z: index `x + 8 * (y + 8 * z)`. Voxel centres are at
    /// `(block_index * 8 + (x, y, z) + 0.5) * voxel_size_m` in the world frame.
    pub voxels: [Voxel; VOXELS_PER_BLOCK],
}

/// The TSDF blocks that one integrated frame changed.
///
/// Published by fusion on the `map_blocks` topic, one or more batches per integrated frame.
/// `header.frame_id` is the world frame.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/VoxelBlockBatch/v1")]
pub struct VoxelBlockBatch {
    /// Common header; `stamp_ns` is the integrated depth frame's.
    pub header: Header,
    /// `header.sequence` of the integrated depth frame.
    pub depth_sequence: u64,
    /// Voxel edge length, metres.
    pub voxel_size_m: f32,
    /// TSDF truncation distance, metres.
    pub truncation_m: f32,
    /// Index of this batch among those of the same frame, `0..batch_count`.
    pub batch_index: u32,
    /// Number of batches the frame's changes were split into.
    pub batch_count: u32,
    /// Number of valid entries in `blocks`.
    pub block_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// The changed blocks, the first `block_count` valid.
    pub blocks: [VoxelBlock; MAX_BLOCKS_PER_BATCH],
}

impl_message!(VoxelBlockBatch, "rescue_grasp/VoxelBlockBatch/v1", trailing: blocks, |s| s.block_count as usize);

impl VoxelBlockBatch {
    /// The valid blocks.
    pub fn valid_blocks(&self) -> &[VoxelBlock] {
        &self.blocks[..(self.block_count as usize).min(MAX_BLOCKS_PER_BATCH)]
    }
}

impl core::fmt::Debug for VoxelBlockBatch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("VoxelBlockBatch")
            .field("header", &self.header)
            .field("depth_sequence", &self.depth_sequence)
            .field("voxel_size_m", &self.voxel_size_m)
            .field("batch_index", &self.batch_index)
            .field("batch_count", &self.batch_count)
            .field("block_count", &self.block_count)
            .finish_non_exhaustive()
    }
}

impl core::fmt::Debug for VoxelBlock {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("VoxelBlock")
            .field("block_index", &self.block_index)
            .finish_non_exhaustive()
    }
}
