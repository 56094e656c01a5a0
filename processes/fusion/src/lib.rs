//! TSDF fusion with an incrementally segmented scene model, as in Schnaubelt, Kohlbrecher and
//! von Stryk, "Autonomous Assistance for Versatile Grasping with Rescue Robots", section
//! III-B (after Tateno et al. 2016, "Real-time and scalable incremental segmentation on dense
//! SLAM").
//!
//! In: depth frames with their camera poses, label images of the same frames (segmentation),
//! the operator's area of interest. Out: the changed TSDF blocks of every frame, the segment
//! table, and on request the surface points of a segment or a mesh.
//!
//! - [`tsdf`]: the map (hashed 8x8x8 blocks in a [`pool`], projective integration along the
//!   truncation band, label update); [`labels`]: matching, propagation, merges and the
//!   confidence rule; [`engine`]: pairing of depth and label frames;
//! - [`surface`]: zero-crossing points with normals; [`mesh`]: marching cubes across block
//!   borders; [`ply`]: binary PLY;
//! - [`pool`]: the crash-safe block storage (a sparse file in `/dev/shm` with an undo journal
//!   per transaction);
//! - [`frames`]: 7-Scenes / tsdf-fusion depth folders; [`eval`]: the simulated evaluation;
//! - [`config`]: the typed `config/fusion.toml`;
//! - [`service`]: the server ports of the map services (payloads in
//!   `shared_types::map_service`; the only module that knows iceoryx2).
//!
//! ```
//! use fusion::math::{Pinhole, Rigid};
//! use fusion::tsdf::{DepthView, MapParams, TsdfMap};
//!
//! let mut map = TsdfMap::in_memory(MapParams::default(), 1024).unwrap();
//! // A wall 0.5 m in front of a 64x48 camera.
//! let depth = vec![500u16; 64 * 48];
//! let view = DepthView {
//!     depth: &depth,
//!     width: 64,
//!     height: 48,
//!     depth_scale_m: 0.001,
//!     intrinsics: Pinhole { fx: 60.0, fy: 60.0, cx: 31.5, cy: 23.5 },
//!     world_from_camera: Rigid::IDENTITY,
//!     sequence: 0,
//!     stamp_ns: 0,
//! };
//! let stats = map.integrate(&view, None).unwrap();
//! assert!(stats.new_blocks > 0);
//! assert_eq!(map.frames_integrated(), 1);
//! ```
#![warn(missing_docs)]
// Fixed-size arrays (xyz axes, the 8 voxels of a row, the lanes of a pixel group) are
// indexed in parallel by the same loop variable; iterators would obscure that.
#![allow(clippy::needless_range_loop)]

pub mod config;
pub mod engine;
pub mod eval;
pub mod frames;
pub mod grid;
pub mod hash;
pub mod labels;
pub mod math;
pub mod mesh;
pub mod ply;
pub mod pool;
pub mod service;
pub mod surface;
pub mod tsdf;
