//! Camera ingest of rescue-grasp: depth frames for the pipeline without hardware.
//!
//! The library is plain algorithms on plain data (it knows nothing of iceoryx2 or the
//! transport layer); `main.rs` wires it to the pipeline:
//!
//! - [`scene`]: scene files (`config/scenes/*.toml`): boxes, pipes, spheres, cones, tori,
//!   capsule chains, height fields, meshes, each with a pose, an instance and a surface class;
//! - [`tessellate`] and [`render`]: a z-buffer rasteriser with exact per-pixel depth and
//!   ground-truth instance labels;
//! - [`noise`]: the D435-class noise model (stereo shadows, edge jitter and invalid bands,
//!   dropouts by surface class, axial noise growing with depth², range, 1 mm quantisation);
//! - [`SimCamera`]: the two together, writing into caller-provided buffers (the process
//!   renders straight into loaned shared memory);
//! - [`files`] and [`png_io`]: folders of 16-bit depth PNGs (OSD, 7-Scenes) with intrinsics
//!   and poses, reusable by other processes;
//! - [`arm`]: the camera pose from the arm's joint state (forward kinematics times the
//!   hand-eye transform);
//! - [`config`]: the typed `config/camera_ingest.toml`.
//!
//! Frames: poses are `world_from_camera` of the optical frame (x right, y down, z forward);
//! pixel `(u, v)` has its centre at image coordinates `(u, v)`.
#![warn(missing_docs)]

pub mod arm;
pub mod camera;
pub mod config;
pub mod files;
pub mod mesh_io;
pub mod noise;
pub mod png_io;
pub mod render;
pub mod scene;
mod sensor;
pub mod tessellate;
mod toml_input;

pub use arm::{ArmCamera, ArmError};
pub use camera::{CameraModel, look_at, pose_from_message, pose_to_message};
pub use config::IngestConfig;
pub use files::{DepthFolder, FilesError, FolderSpec, FrameInfo};
pub use noise::{NoiseConfig, SensorConfig};
pub use render::{Rasterizer, RenderScene};
pub use scene::{Scene, SceneError, Surface};
pub use sensor::{CaptureStats, SimCamera, SimCameraError, mask_labels_by_depth};

/// The 1-based line where `key` (a dotted path such as `sim.scene` or `objects[3].size_m`)
/// is written in the TOML `text`, or of its deepest existing parent; for semantic errors
/// found after parsing.
pub fn toml_key_line(text: &str, key: &str) -> Option<usize> {
    toml_input::line_of(text, key)
}
