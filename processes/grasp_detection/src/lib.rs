//! Grasp detection of rescue-grasp (paper sections III-D and III-E).
//!
//! - [`pcd`]: PCD reader (ASCII, binary, binary_compressed);
//! - [`cloud`]: downsampling, neighbour grid, normals, local frames;
//! - [`candidates`]: GPD-style antipodal candidates with collision rejection;
//! - [`free_space`]: the space the views saw empty, and hands kept inside it;
//! - [`quality`]: `Q_GPD` behind the [`quality::GraspScorer`] interface;
//! - [`hand`]: hand geometry and parameters; [`config`]: the typed config file;
//! - [`support`]: planar supports in the map and the object flank they took;
//! - [`plan_check`]: the motion planner's verdict on the best valid grasps;
//! - [`selection`]: from a selected segment's map points to ranked valid grasps (what the
//!   pipeline process does on a selection);
//! - [`grasp_image`], [`classifier`]: GPD-style grasp images and the learned grasp-quality CNN
//!   (hand-written inference), with the switch between it and the geometric score;
//! - [`dump`]: selection dumps (a selection's map points and IK seed) for offline replay;
//! - [`grasp_set`]: labelled grasp sets (the committed held-out test objects).
//!
//! The library never touches iceoryx2; `main.rs` wires it to the pipeline.
#![warn(missing_docs)]

pub mod candidates;
pub mod classifier;
pub mod cloud;
pub mod config;
pub mod contact;
pub mod dump;
pub mod free_space;
pub mod grasp_image;
pub mod grasp_set;
pub mod hand;
pub mod pcd;
pub mod plan_check;
pub mod quality;
pub mod ranking;
pub mod selection;
pub mod support;
pub mod synthetic;
pub mod validate;
