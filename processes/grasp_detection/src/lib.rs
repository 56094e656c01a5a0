//! Grasp detection of rescue-grasp (paper sections III-D and III-E).
//!
//! - [`pcd`]: PCD reader (ASCII, binary, binary_compressed);
//! - [`cloud`]: downsampling, neighbour grid, normals, local frames;
//! - [`candidates`]: GPD-style antipodal candidates with collision rejection;
//! - [`quality`]: `Q_GPD` behind the [`quality::GraspScorer`] interface;
//! - [`hand`]: hand geometry and parameters; [`config`]: the typed config file;
//! - [`selection`]: from a selected segment's map points to ranked valid grasps (what the
//!   pipeline process does on a selection);
//!
//! The library never touches iceoryx2; `main.rs` wires it to the pipeline.
#![warn(missing_docs)]

pub mod candidates;
pub mod cloud;
pub mod config;
pub mod hand;
pub mod pcd;
pub mod quality;
pub mod ranking;
pub mod selection;
pub mod synthetic;
pub mod validate;
