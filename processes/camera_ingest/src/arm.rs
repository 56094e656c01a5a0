//! Where the wrist camera is: forward kinematics of the arm times the hand-eye transform.
//!
//! `world_from_camera = world_from_base · base_from_flange(q) · flange_from_camera`, with
//! `base_from_flange` from [`robot_model::Robot::link_pose`] of the hand-eye's parent link
//! and `flange_from_camera` from the robot config (`config/robots/<robot>.toml`).

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use robot_model::Robot;
use shared_types::JointState;

/// The arm model could not be loaded or evaluated.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    /// The robot config or its URDF could not be loaded.
    #[error(transparent)]
    Config(#[from] robot_model::ConfigError),
    /// Forward kinematics failed (unknown link, wrong joint count).
    #[error(transparent)]
    Robot(#[from] robot_model::RobotError),
    /// A joint vector of the wrong length.
    #[error("{what}: {got} joint values for a robot with {dof} joints ({names})")]
    JointCount {
        /// Where the vector came from.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The robot's degrees of freedom.
        dof: usize,
        /// The robot's joint names, comma-separated.
        names: String,
    },
}

/// The arm carrying the camera, at its latest joint positions.
#[derive(Debug, Clone)]
pub struct ArmCamera {
    robot: Robot,
    parent_link: String,
    flange_from_camera: Isometry3<f64>,
    world_from_base: Isometry3<f64>,
    q: Vec<f64>,
    /// For each robot joint, its index in the last `JointState`'s names (cached per name set).
    /// (`None`: a mimic joint the state leaves out, set from its leader).
    name_map: Option<(Vec<String>, Vec<Option<usize>>)>,
}

impl ArmCamera {
    /// Loads the robot config (URDF and hand-eye transform) at `robot_config`.
    ///
    /// `initial_q` are the joint positions until the first joint state arrives; `None`: the
    /// config's home configuration.
    pub fn load(
        robot_config: &Path,
        package_paths: &[(String, PathBuf)],
        world_from_base: Isometry3<f64>,
        initial_q: Option<&[f64]>,
    ) -> Result<Self, ArmError> {
        let (robot, config) = robot_model::load_robot_config(robot_config, package_paths)?;
        let q = match initial_q {
            Some(q) => q.to_vec(),
            None => config.home_configuration(&robot)?,
        };
        Self::new(
            robot,
            &config.hand_eye.parent_link,
            config.flange_from_camera(),
            world_from_base,
            q,
        )
    }

    /// An arm camera from its parts; `q` in the robot's joint order.
    pub fn new(
        robot: Robot,
        parent_link: &str,
        flange_from_camera: Isometry3<f64>,
        world_from_base: Isometry3<f64>,
        q: Vec<f64>,
    ) -> Result<Self, ArmError> {
        let arm = Self {
            robot,
            parent_link: parent_link.to_string(),
            flange_from_camera,
            world_from_base,
            q,
            name_map: None,
        };
        arm.check_len("initial joint positions", arm.q.len())?;
        // Fail now, not at the first frame, if the link is unknown.
        arm.world_from_camera()?;
        Ok(arm)
    }

    fn check_len(&self, what: &'static str, got: usize) -> Result<(), ArmError> {
        if got != self.robot.dof() {
            return Err(ArmError::JointCount {
                what,
                got,
                dof: self.robot.dof(),
                names: self.robot.joint_names().join(", "),
            });
        }
        Ok(())
    }

    /// The robot model.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// The current joint positions (robot order).
    pub fn joint_positions(&self) -> &[f64] {
        &self.q
    }

    /// Takes the positions of `js`: by name when it names every robot joint that is not a
    /// mimic joint (mimic joints, such as a gripper's second finger, then follow their leader),
    /// otherwise in order when it has at least as many joints as the robot.
    pub fn set_joint_state(&mut self, js: &JointState) -> Result<(), ArmError> {
        let n = (js.joint_count as usize).min(shared_types::MAX_JOINTS);
        let names: Vec<String> = js.names[..n]
            .iter()
            .map(|s| s.as_str().to_string())
            .collect();
        let cached = matches!(&self.name_map, Some((k, _)) if *k == names);
        if !cached {
            let robot_names = self.robot.joint_names();
            let mimics: Vec<usize> = self
                .robot
                .mimic_joints()
                .iter()
                .map(|(qi, _, _)| *qi)
                .collect();
            let by_name: Option<Vec<Option<usize>>> = robot_names
                .iter()
                .enumerate()
                .map(|(qi, r)| match names.iter().position(|m| m == r) {
                    Some(k) => Some(Some(k)),
                    None if mimics.contains(&qi) => Some(None),
                    None => None,
                })
                .collect();
            let map = match by_name {
                Some(m) => m,
                None if n >= robot_names.len() => (0..robot_names.len()).map(Some).collect(),
                None => {
                    return Err(ArmError::JointCount {
                        what: "joint state",
                        got: n,
                        dof: self.robot.dof(),
                        names: robot_names.join(", "),
                    });
                }
            };
            self.name_map = Some((names, map));
        }
        let (_, map) = self.name_map.as_ref().expect("set above");
        for (q, k) in self.q.iter_mut().zip(map) {
            if let Some(k) = k {
                *q = js.position[*k];
            }
        }
        for (qi, mimic, leader) in self.robot.mimic_joints() {
            if map[qi].is_none() {
                self.q[qi] = mimic.multiplier * self.q[leader] + mimic.offset;
            }
        }
        Ok(())
    }

    /// Sets the joint positions directly (robot order).
    pub fn set_joint_positions(&mut self, q: &[f64]) -> Result<(), ArmError> {
        self.check_len("joint positions", q.len())?;
        self.q.copy_from_slice(q);
        Ok(())
    }

    /// `world_from_camera` of the optical frame at the current joint positions.
    pub fn world_from_camera(&self) -> Result<Isometry3<f64>, ArmError> {
        let base_from_flange = self.robot.link_pose(&self.q, &self.parent_link)?;
        Ok(self.world_from_base * base_from_flange * self.flange_from_camera)
    }
}
