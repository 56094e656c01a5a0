//! Grasp detection of rescue-grasp (paper sections III-D and III-E).
//!
//! - [`pcd`]: PCD reader (ASCII, binary, binary_compressed);
//! - [`cloud`]: downsampling, neighbour grid, normals, local frames;
//! - [`candidates`]: GPD-style antipodal candidates with collision rejection;
//! - [`quality`]: `Q_GPD` behind the [`quality::GraspScorer`] interface;
//! - [`hand`]: hand geometry and parameters.
//!
//! The library never touches iceoryx2; `main.rs` wires it to the pipeline.
#![warn(missing_docs)]

pub mod candidates;
pub mod cloud;
pub mod hand;
pub mod pcd;
pub mod quality;
pub mod ranking;
pub mod synthetic;
pub mod validate;
