//! The robot model of rescue-grasp: a URDF loaded into a kinematic tree, with forward
//! kinematics, geometric Jacobians, centre of mass, joint limits, parry3d collision geometry
//! (self-collision and distances to the map) and numeric IK.
//!
//! Used by camera ingest (where is the camera: [`Robot::link_pose`] of `camera_optical`),
//! grasp validation (IK, collision, centre of mass, Jacobian and [`manipulability`]) and the
//! motion planner ([`CollisionModel`], [`IkSolver`]).
//!
//! Frames and units: poses are `root_from_link` (`nalgebra::Isometry3<f64>`, metres), the
//! root being the URDF's root link; joint vectors follow [`Robot::joint_names`] (rad or m);
//! Jacobians are 6×dof, rows linear then angular, in the root frame at the link origin
//! (Pinocchio's `LOCAL_WORLD_ALIGNED`). parry3d's glam f32 types appear only in
//! [`collision`] shapes and behind [`parry_bridge`].
//!
//! ```
//! use std::path::Path;
//! use robot_model::Robot;
//!
//! let urdf = r#"<robot name="pendulum">
//!   <link name="base"/>
//!   <link name="arm"><inertial><mass value="1"/><origin xyz="0 0 0.5"/>
//!     <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
//!   <joint name="hinge" type="revolute"><parent link="base"/><child link="arm"/>
//!     <axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="10" velocity="2"/></joint>
//! </robot>"#;
//! let robot = Robot::from_urdf_str(urdf, Path::new("."), &[])?;
//! assert_eq!(robot.joint_names(), ["hinge"]);
//! let com = robot.center_of_mass(&[std::f64::consts::FRAC_PI_2])?;
//! assert!((com.x - 0.5).abs() < 1e-12); // the arm swung from +z to +x
//! # Ok::<(), robot_model::RobotError>(())
//! ```
#![warn(missing_docs)]

pub mod collision;
pub mod config;
mod error;
mod exact_distance;
pub mod hull;
pub mod ik;
mod kinematics;
pub mod mesh;
mod model;
pub mod parry_bridge;
pub mod srdf;

pub use collision::{
    CollisionGeometry, CollisionModel, CollisionOptions, LinkDistance, LinkPairDistance, MeshMode,
    PairDistance, SelfCollisionReport,
};
pub use config::{RobotConfig, load_robot_config};
pub use error::{CollisionError, ConfigError, IkError, RobotError};
pub use ik::{IkOptions, IkSolution, IkSolver, IkStats, IkTarget};
pub use kinematics::{KinematicChain, manipulability};
pub use model::{
    CollisionSpec, GeometrySpec, Inertial, Joint, JointKind, JointLimits, Link, Mimic, Robot,
};

#[cfg(test)]
mod test_robots;
