//! Payloads of the map's request-response services, answered by the fusion process.
//!
//! Three iceoryx2 request-response services, under the pipeline's service prefix
//! ([`POINTS_SERVICE`], [`MESH_SERVICE`], [`BLOCKS_SERVICE`]):
//!
//! | service | request | response payload | response user header |
//! | --- | --- | --- | --- |
//! | `<prefix>/fusion/points` | [`PointsRequest`] | `[SurfacePoint]` (dynamic slice) | [`MapResponseHeader`] |
//! | `<prefix>/fusion/mesh` | [`MeshRequest`] | `[MeshTriangle]` (dynamic slice) | [`MapResponseHeader`] |
//! | `<prefix>/fusion/blocks` | [`BlocksRequest`] | `[VoxelBlock]` (dynamic slice) | [`MapResponseHeader`] |
//!
//! The blocks service is for late joiners: `map_blocks` carries only the blocks each frame
//! changed, so a subscriber that starts (or restarts) after the map was built pages through
//! every block here (`first_block` 0, then `first_block + item_count` until `block_count`)
//! and applies `map_blocks` meanwhile; a block changed between pages also comes on the topic.
//!
//! Responses are iceoryx2 dynamic slices (one response per request, sized to the answer; the
//! server's shared memory starts at `initial_points`/`initial_triangles` elements and grows
//! in powers of two), because a segment's points or an area's mesh range from hundreds to
//! hundreds of thousands of elements and a fixed capacity would either cut them or make every
//! response megabytes large. The user header carries the status and the map's state.
//! An event service of the same name wakes the server (clients notify after sending).
//!
//! Every type is `#[repr(C)]`, `Pod`, `ZeroCopySend` with a versioned type name.

use iceoryx2::prelude::ZeroCopySend;

/// Service name, below the pipeline's service prefix, of the surface-points service.
pub const POINTS_SERVICE: &str = "fusion/points";
/// Service name, below the pipeline's service prefix, of the mesh service.
pub const MESH_SERVICE: &str = "fusion/mesh";
/// Service name, below the pipeline's service prefix, of the blocks service.
pub const BLOCKS_SERVICE: &str = "fusion/blocks";

/// `PointsRequest::flags`: also return the scene points within `scene_radius_m`.
pub const POINTS_WITH_SCENE: u32 = 1;
/// `PointsRequest::flags` / `MeshRequest::flags`: compute `MapResponseHeader::map_checksum`.
pub const WITH_CHECKSUM: u32 = 2;
/// `PointsRequest::flags`: only points inside the area of interest (if one is set).
pub const POINTS_IN_AOI: u32 = 4;

/// Surface points of one segment (for grasp detection).
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/PointsRequest/v1")]
pub struct PointsRequest {
    /// Map segment (as in `SegmentInfo::id`); 0 = every surface point of the map.
    pub segment_id: u32,
    /// `POINTS_*` and `WITH_CHECKSUM` bits.
    pub flags: u32,
    /// With `POINTS_WITH_SCENE`: scene points within this distance of the segment's bounding
    /// box are appended after the segment's, metres.
    pub scene_radius_m: f32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// A page of the map's blocks (for a process that joins after the map was built).
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/BlocksRequest/v1")]
pub struct BlocksRequest {
    /// Index of the first block of the page in fusion's block order (0 .. `block_count`).
    pub first_block: u32,
    /// Most blocks in the answer (the server may send fewer; `item_count` says how many).
    pub max_blocks: u32,
    /// Reserved, zero.
    pub reserved: [u32; 2],
}

/// A triangle mesh for display.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/MeshRequest/v1")]
pub struct MeshRequest {
    /// Map segment to mesh; 0 = the area of interest (the whole map when none is set).
    pub segment_id: u32,
    /// `WITH_CHECKSUM` bit.
    pub flags: u32,
    /// Reserved, zero.
    pub reserved: [u32; 2],
}

/// One surface point.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/SurfacePoint/v1")]
pub struct SurfacePoint {
    /// Position on the TSDF zero crossing, world frame, metres.
    pub position_m: [f32; 3],
    /// Unit outward normal (TSDF gradient), world frame.
    pub normal: [f32; 3],
    /// Map label of the point (the requested segment, or another for scene points).
    pub label: u32,
    /// Confidence of the label.
    pub confidence: f32,
}

/// One mesh triangle (a triangle soup: shared vertices repeat bit-identically, so a client
/// rebuilds the indexed mesh by their bits; see `fusion::service::index_mesh`).
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/MeshTriangle/v1")]
pub struct MeshTriangle {
    /// Vertex positions, counter-clockwise seen from outside, world frame, metres.
    pub positions_m: [[f32; 3]; 3],
    /// Unit vertex normals.
    pub normals: [[f32; 3]; 3],
    /// Label of the first vertex.
    pub label: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// `MapResponseHeader::status`: the answer is complete.
pub const STATUS_OK: u32 = 0;
/// The segment does not exist (or has no surface voxels); the payload is empty.
pub const STATUS_UNKNOWN_SEGMENT: u32 = 1;
/// The answer was cut at `max_items`.
pub const STATUS_TRUNCATED: u32 = 2;
/// The server could not allocate the response.
pub const STATUS_FAILED: u32 = 3;

/// The user header of every response: status and the state of the map answered from.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/MapResponseHeader/v1")]
pub struct MapResponseHeader {
    /// `STATUS_*`.
    pub status: u32,
    /// The segment asked for.
    pub segment_id: u32,
    /// Points of the segment (points service) or triangles (mesh service) in the payload.
    pub item_count: u32,
    /// Scene points after the segment's (points service) or distinct vertices (mesh service).
    pub extra_count: u32,
    /// Depth frames integrated into the map.
    pub frames_integrated: u64,
    /// Label frames applied.
    pub label_frames: u64,
    /// Commit generation of the map.
    pub map_generation: u64,
    /// Order-independent checksum of all blocks (with `WITH_CHECKSUM`, else 0).
    pub map_checksum: u64,
    /// Blocks in the map.
    pub block_count: u32,
    /// Segments with surface voxels.
    pub segment_count: u32,
    /// Voxel edge, metres.
    pub voxel_size_m: f32,
    /// Truncation distance, metres.
    pub truncation_m: f32,
}
