//! The operator process of rescue-grasp: the grasping procedure, exploration of the area of
//! interest, and the browser UI's server.
//!
//! Modules (plain code, no iceoryx2, unit-tested on plain data):
//!
//! - [`procedure`] — the state machine that owns the procedure (idle → exploring → segmented
//!   → selected → candidates ready → executing → done / failed) and refuses commands that do
//!   not fit;
//! - [`views`] — exploration view poses on a spherical cap, IK-feasible and collision-free;
//! - [`nbv`] — the area's occupancy grid and next-best-view selection by information gain;
//! - [`coverage`] — offline coverage against the number of views, random and NBV order, on a
//!   simulated scene (`operator coverage`);
//! - [`executor`] — the [`executor::MotionExecutor`] trait, trajectory tracking and the
//!   exploration sequencer;
//! - [`api`] — JSON commands, replies, the status document, binary depth and mesh encodings;
//! - [`server`] — the HTTP/WebSocket server (token check, static UI files, JSON API);
//! - [`client`] — the command line's HTTP client;
//! - [`robot_view`] — link shapes at the measured joint state, for drawing the robot;
//! - [`config`] — `config/operator.toml`;
//! - `shared_types::ProcedureState` is the message this process publishes.
//!
//! `main.rs` wires them to the pipeline: subscribers, publishers, fusion's mesh service and
//! the motion planner's plan service.
#![warn(missing_docs)]

pub mod api;
pub mod client;
pub mod config;
pub mod coverage;
pub mod executor;
pub mod nbv;
pub mod procedure;
pub mod robot_view;
pub mod server;
pub mod truth;
pub mod views;
