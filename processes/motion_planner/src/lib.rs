//! Motion planner of rescue-grasp: collision-free joint trajectories to a joint goal, a TCP
//! pose or through a grasp sequence, time-parameterised within the drives' limits.
//!
//! The library is plain computation on plain data (no iceoryx2 in the algorithm modules);
//! `main.rs` wires it to the pipeline (map and joint states in, the `motion_planner/plan`
//! service, trajectories out). Modules:
//!
//! - [`environment`]: the distance grid (lower bounds of obstacle distances) from analytic
//!   solids and obstacle points, plus a floor; [`scene`] and [`map`] fill it from scene
//!   files and from fusion's TSDF blocks;
//! - [`checker`]: configuration-space collision checking (self and environment) of states
//!   and edges, on spheres covering the robot model's collision geometry;
//! - [`rrt`]: RRT-Connect and shortcut smoothing, generic over a [`rrt::Space`];
//! - [`cartesian`]: straight-line TCP segments by IK stepping;
//! - [`timing`]: time parameterisation on the piecewise-linear path and the analytic check
//!   of the arm driver's Hermite interpolation;
//! - [`planner`]: joint, pose and grasp-sequence plans; [`message`] fills `JointTrajectory`;
//! - [`config`]: `config/motion_planner.toml`; [`setup`] builds a planner from it;
//! - the request/response types of the planning service are in `shared_types::plan_service`.
//!
//! Frames and units: the robot base frame, metres and radians (the gripper joint in metres
//! of one finger's travel); joint vectors are the trajectory joints (arm, then gripper).
#![warn(missing_docs)]

pub mod cartesian;
pub mod checker;
pub mod config;
pub mod environment;
pub mod error;
pub mod map;
pub mod message;
pub mod planner;
pub mod rrt;
pub mod scene;
pub mod setup;
pub mod timing;

pub use checker::{ArmModel, CollisionChecker};
pub use config::PlannerConfig;
pub use environment::Environment;
pub use error::PlanError;
pub use planner::{GraspGoal, Phase, Plan, Planner};
