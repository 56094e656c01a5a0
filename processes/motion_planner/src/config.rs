//! `config/motion_planner.toml`: the typed configuration of the motion planner.
//!
//! Plain serde structs with defaults (every key may be left out) and `deny_unknown_fields`.
//! The binary parses the file with `transport::config::load_toml` (errors name the file, the
//! dotted key and the line), then calls [`PlannerConfig::validate`], whose errors name the
//! key and what was expected.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Deserialize;

/// A value outside its domain: the dotted key and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("key `{key}`: {message}")]
pub struct ConfigValueError {
    /// Dotted key, e.g. `rrt.max_step_rad`.
    pub key: String,
    /// What was expected and what was found.
    pub message: String,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// The robot config (`config/robots/<robot>.toml`), relative to this file's folder.
    pub robot: PathBuf,
    /// Joints of the trajectories, in the order of the arm driver's axes (the robot model's
    /// arm joints, then the gripper joint). The arm joints are the planning space.
    pub trajectory_joints: Vec<String>,
    /// The gripper joint (one finger's opening, m; must be the last of `trajectory_joints`).
    /// Its mimic followers are set from it for collision checks.
    pub gripper_joint: String,
    /// Collision checking.
    pub collision: CollisionSection,
    /// The environment (distance grid) built from the map or a scene.
    pub environment: EnvironmentSection,
    /// RRT-Connect.
    pub rrt: RrtSection,
    /// Shortcut smoothing.
    pub smoothing: SmoothingSection,
    /// Straight-line Cartesian segments.
    pub cartesian: CartesianSection,
    /// Velocity and acceleration limits of the time parameterisation.
    pub limits: LimitsSection,
    /// The grasp sequence.
    pub grasp: GraspSection,
    /// IK for pose goals.
    pub ik: IkSection,
    /// The process (topics and service).
    pub process: ProcessSection,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            robot: PathBuf::from("robots/rescue_arm.toml"),
            trajectory_joints: [
                "shoulder_yaw_joint",
                "shoulder_pitch_joint",
                "elbow_joint",
                "wrist_roll_joint",
                "wrist_pitch_joint",
                "flange_roll_joint",
                "finger_left_joint",
            ]
            .map(String::from)
            .to_vec(),
            gripper_joint: "finger_left_joint".into(),
            collision: CollisionSection::default(),
            environment: EnvironmentSection::default(),
            rrt: RrtSection::default(),
            smoothing: SmoothingSection::default(),
            cartesian: CartesianSection::default(),
            limits: LimitsSection::default(),
            grasp: GraspSection::default(),
            ik: IkSection::default(),
            process: ProcessSection::default(),
        }
    }
}

/// `[collision]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollisionSection {
    /// Clearance every robot sphere must keep from the environment at every checked
    /// configuration, m.
    pub padding_m: f64,
    /// Per-link overrides of `padding_m`, m (e.g. the fingers, which work close to objects).
    pub link_padding_m: BTreeMap<String, f64>,
    /// Largest displacement of any point of the robot between two checked configurations of
    /// an edge, m (a bound from the joint steps and the lever arms). At most `2 * padding_m`
    /// makes the environment check continuous: between samples the robot keeps
    /// `padding_m - edge_step_m / 2 >= 0`.
    pub edge_step_m: f64,
    /// Clearance of every robot sphere during the grasp's straight segments (approach,
    /// close, lift, retreat), where the hand works next to the object by design and the arm
    /// moves slowly along a short line: the smaller of this and the link's padding, m. The
    /// edges of those segments are sampled at most `2 *` this apart, so the check stays
    /// continuous. The map's distance bound already errs on the near side (up to half a
    /// grid cell's diagonal).
    pub approach_padding_m: f64,
    /// Links never checked against the environment (the base, fixed on the deck).
    pub environment_exempt_links: Vec<String>,
    /// Spacing of the covering spheres relative to the radius of a cylinder or capsule, and
    /// edge of the sub-boxes of a box relative to its smallest edge (smaller: tighter spheres,
    /// more of them).
    pub sphere_spacing: f64,
}

impl Default for CollisionSection {
    fn default() -> Self {
        Self {
            padding_m: 0.01,
            link_padding_m: BTreeMap::new(),
            edge_step_m: 0.02,
            approach_padding_m: 0.002,
            environment_exempt_links: vec!["base_link".into()],
            sphere_spacing: 0.5,
        }
    }
}

/// `[environment]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvironmentSection {
    /// Lower corner of the distance grid in the robot base frame, m.
    pub min_m: [f64; 3],
    /// Upper corner of the distance grid in the robot base frame, m.
    pub max_m: [f64; 3],
    /// Node spacing of the distance grid, m.
    pub resolution_m: f64,
    /// Distances are stored up to this value, m (larger than the largest robot sphere plus
    /// its padding plus a grid diagonal; farther is "free").
    pub max_distance_m: f64,
    /// A keep-out half-space: nothing of the robot (except the exempt links) may go below
    /// this height in the base frame, m (the robot's deck / the ground). `None`: no floor.
    pub floor_z_m: Option<f64>,
    /// `world_from_base` of the map: the robot base in the map's world frame,
    /// `{ position_m, rpy_deg }` (the scene's own value is used for scene files).
    pub world_from_base: PoseConfig,
    /// Map voxels count as occupied when observed with at least this weight...
    pub map_min_weight: f32,
    /// ...and their TSDF is at most this many voxel edges (0: on or behind the surface).
    pub map_occupied_tsdf_voxels: f32,
}

impl Default for EnvironmentSection {
    fn default() -> Self {
        Self {
            min_m: [-1.4, -1.4, -0.2],
            max_m: [1.6, 1.4, 1.6],
            resolution_m: 0.02,
            max_distance_m: 0.2,
            floor_z_m: Some(0.0),
            world_from_base: PoseConfig::default(),
            map_min_weight: 1.0,
            map_occupied_tsdf_voxels: 0.5,
        }
    }
}

/// A pose as written in config files: position (m) and roll, pitch, yaw (degrees,
/// `R = Rz(yaw) Ry(pitch) Rx(roll)`), as in the scene files.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseConfig {
    /// Translation, m.
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw, degrees.
    pub rpy_deg: [f64; 3],
}

impl PoseConfig {
    /// As an isometry.
    pub fn isometry(&self) -> nalgebra::Isometry3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(self.position_m[0], self.position_m[1], self.position_m[2]),
            nalgebra::UnitQuaternion::from_euler_angles(r, p, y),
        )
    }
}

/// `[rrt]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RrtSection {
    /// Longest tree edge (Euclidean in the arm's joint space), rad.
    pub max_step_rad: f64,
    /// Give up after this many samples.
    pub max_samples: usize,
    /// Give up after this long, ms.
    pub timeout_ms: u64,
    /// Seed of the sampler (each request reseeds it, so that a request is reproducible).
    pub seed: u64,
    /// Try the straight joint-space edge from start to goal before growing trees.
    pub try_direct: bool,
}

impl Default for RrtSection {
    fn default() -> Self {
        Self {
            max_step_rad: 1.0,
            max_samples: 20_000,
            timeout_ms: 2_000,
            seed: 1,
            try_direct: true,
        }
    }
}

/// `[smoothing]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmoothingSection {
    /// Random partial shortcuts tried after the greedy pass.
    pub shortcut_attempts: usize,
    /// Time budget of the smoothing, ms.
    pub budget_ms: u64,
}

impl Default for SmoothingSection {
    fn default() -> Self {
        Self {
            shortcut_attempts: 30,
            budget_ms: 30,
        }
    }
}

/// `[cartesian]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CartesianSection {
    /// Largest TCP translation between IK steps, m.
    pub step_m: f64,
    /// Largest TCP rotation between IK steps, rad.
    pub step_rad: f64,
    /// Largest joint change between consecutive IK steps, rad (a larger one is a jump
    /// through a singularity or a branch switch: the segment fails).
    pub max_joint_step_rad: f64,
    /// The TCP of the joint-space interpolation between IK steps stays within this distance
    /// of the line, m (steps are halved until it does).
    pub tolerance_m: f64,
}

impl Default for CartesianSection {
    fn default() -> Self {
        Self {
            step_m: 0.01,
            step_rad: 0.05,
            max_joint_step_rad: 0.2,
            tolerance_m: 0.001,
        }
    }
}

/// Limits of one joint for the time parameterisation.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimitConfig {
    /// rad/s (m/s for the gripper).
    pub max_velocity: f64,
    /// rad/s² (m/s² for the gripper).
    pub max_acceleration: f64,
}

/// `[limits]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsSection {
    /// Fraction of each joint's velocity limit the trajectories use, `(0, 1]`.
    pub velocity_scale: f64,
    /// Fraction of each joint's acceleration limit the trajectories use, `(0, 1]`.
    pub acceleration_scale: f64,
    /// Per trajectory joint: the drive limits (the values of `config/canopen.toml`).
    pub joints: BTreeMap<String, JointLimitConfig>,
    /// Output sample period, s (longer when the trajectory would exceed the message's 2048
    /// points).
    pub sample_period_s: f64,
}

impl Default for LimitsSection {
    fn default() -> Self {
        let j = |v, a| JointLimitConfig {
            max_velocity: v,
            max_acceleration: a,
        };
        Self {
            velocity_scale: 0.5,
            acceleration_scale: 0.5,
            joints: [
                ("shoulder_yaw_joint", j(1.5, 6.0)),
                ("shoulder_pitch_joint", j(1.2, 5.0)),
                ("elbow_joint", j(1.5, 6.0)),
                ("wrist_roll_joint", j(2.5, 10.0)),
                ("wrist_pitch_joint", j(2.5, 10.0)),
                ("flange_roll_joint", j(3.0, 12.0)),
                ("finger_left_joint", j(0.1, 0.5)),
            ]
            .into_iter()
            .map(|(n, l)| (n.to_string(), l))
            .collect(),
            sample_period_s: 0.02,
        }
    }
}

/// `[grasp]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspSection {
    /// Pre-grasp stand-off along `-approach`, m (grasp detection's `pregrasp_distance`).
    pub pregrasp_distance_m: f64,
    /// Lift along the base frame's +z after closing, m.
    pub lift_distance_m: f64,
    /// Retreat along `-approach` after the lift, m.
    pub retreat_distance_m: f64,
    /// Finger opening during transit and approach: the grasp width plus this, m (capped at
    /// the gripper's limit).
    pub open_margin_m: f64,
    /// Opening commanded when closing: the grasp width minus this (squeeze), m (at least 0).
    pub close_squeeze_m: f64,
    /// Links exempt from environment checks from the approach on (they touch the object,
    /// which is part of the map; grasp detection validated the hand at the grasp).
    pub contact_links: Vec<String>,
}

impl Default for GraspSection {
    fn default() -> Self {
        Self {
            pregrasp_distance_m: 0.10,
            lift_distance_m: 0.10,
            retreat_distance_m: 0.05,
            open_margin_m: 0.02,
            close_squeeze_m: 0.010,
            contact_links: vec![
                "gripper_base_link".into(),
                "finger_left_link".into(),
                "finger_right_link".into(),
            ],
        }
    }
}

/// `[ik]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkSection {
    /// Collision-free IK solutions collected for a pose goal (the one nearest the start is
    /// used).
    pub solutions: usize,
    /// IK solves tried for a pose goal (each from another seed).
    pub attempts: usize,
}

impl Default for IkSection {
    fn default() -> Self {
        Self {
            solutions: 4,
            attempts: 40,
        }
    }
}

/// `[process]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessSection {
    /// Topic of the map blocks (`VoxelBlockBatch`); empty: plan without a map.
    pub map_topic: String,
    /// Topic of the joint states (start state).
    pub joint_states_topic: String,
    /// Topic the trajectories are published on when a request asks to execute.
    pub trajectory_topic: String,
    /// A scene file used as the environment instead of the map (simulation without fusion),
    /// relative to this file's folder; `None`: the map.
    pub scene: Option<PathBuf>,
    /// The distance grid is rebuilt from changed map blocks at most this often, ms.
    pub map_rebuild_period_ms: u64,
    /// A joint state older than this is not a valid start, ms.
    pub max_joint_state_age_ms: u64,
}

impl Default for ProcessSection {
    fn default() -> Self {
        Self {
            map_topic: "map_blocks".into(),
            joint_states_topic: "joint_states".into(),
            trajectory_topic: "trajectory".into(),
            scene: None,
            map_rebuild_period_ms: 500,
            max_joint_state_age_ms: 500,
        }
    }
}

impl PlannerConfig {
    /// Checks every value's domain (robot-dependent checks happen when the planner is built).
    pub fn validate(&self) -> Result<(), ConfigValueError> {
        let bad = |key: &str, message: String| {
            Err(ConfigValueError {
                key: key.into(),
                message,
            })
        };
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(key, format!("expected a finite value > 0, found {v}"))
            }
        };
        let non_negative = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                bad(key, format!("expected a finite value >= 0, found {v}"))
            }
        };
        if self.trajectory_joints.is_empty()
            || self.trajectory_joints.len() > shared_types::MAX_JOINTS
        {
            return bad(
                "trajectory_joints",
                format!(
                    "expected 1..={} joint names, found {}",
                    shared_types::MAX_JOINTS,
                    self.trajectory_joints.len()
                ),
            );
        }
        if self.trajectory_joints.last() != Some(&self.gripper_joint) {
            return bad(
                "gripper_joint",
                format!(
                    "expected the last entry of trajectory_joints ({:?}), found `{}`",
                    self.trajectory_joints.last(),
                    self.gripper_joint
                ),
            );
        }
        let c = &self.collision;
        non_negative("collision.padding_m", c.padding_m)?;
        for (link, &p) in &c.link_padding_m {
            non_negative(&format!("collision.link_padding_m.{link}"), p)?;
        }
        positive("collision.edge_step_m", c.edge_step_m)?;
        positive("collision.approach_padding_m", c.approach_padding_m)?;
        if !(c.sphere_spacing.is_finite() && c.sphere_spacing > 0.05 && c.sphere_spacing <= 2.0) {
            return bad(
                "collision.sphere_spacing",
                format!("expected a value in (0.05, 2], found {}", c.sphere_spacing),
            );
        }
        let e = &self.environment;
        positive("environment.resolution_m", e.resolution_m)?;
        positive("environment.max_distance_m", e.max_distance_m)?;
        for i in 0..3 {
            if !(e.min_m[i].is_finite() && e.max_m[i].is_finite() && e.max_m[i] > e.min_m[i]) {
                return bad(
                    "environment.max_m",
                    format!(
                        "expected finite corners with max > min on every axis, found min {:?}, max {:?}",
                        e.min_m, e.max_m
                    ),
                );
            }
        }
        let nodes: f64 = (0..3)
            .map(|i| ((e.max_m[i] - e.min_m[i]) / e.resolution_m).ceil() + 1.0)
            .product();
        if nodes > 64e6 {
            return bad(
                "environment.resolution_m",
                format!("the grid would have {nodes:.0} nodes (at most 64 million)"),
            );
        }
        if let Some(z) = e.floor_z_m
            && !z.is_finite()
        {
            return bad(
                "environment.floor_z_m",
                format!("expected a finite height, found {z}"),
            );
        }
        if !e.map_occupied_tsdf_voxels.is_finite() {
            return bad(
                "environment.map_occupied_tsdf_voxels",
                "expected a finite value".into(),
            );
        }
        positive("rrt.max_step_rad", self.rrt.max_step_rad)?;
        if self.rrt.max_samples == 0 {
            return bad("rrt.max_samples", "expected at least 1".into());
        }
        let k = &self.cartesian;
        positive("cartesian.step_m", k.step_m)?;
        positive("cartesian.step_rad", k.step_rad)?;
        positive("cartesian.max_joint_step_rad", k.max_joint_step_rad)?;
        positive("cartesian.tolerance_m", k.tolerance_m)?;
        let l = &self.limits;
        for (key, v) in [
            ("limits.velocity_scale", l.velocity_scale),
            ("limits.acceleration_scale", l.acceleration_scale),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return bad(key, format!("expected a value in (0, 1], found {v}"));
            }
        }
        positive("limits.sample_period_s", l.sample_period_s)?;
        for name in &self.trajectory_joints {
            let Some(j) = l.joints.get(name) else {
                return bad(
                    &format!("limits.joints.{name}"),
                    "expected { max_velocity, max_acceleration } for every trajectory joint".into(),
                );
            };
            positive(
                &format!("limits.joints.{name}.max_velocity"),
                j.max_velocity,
            )?;
            positive(
                &format!("limits.joints.{name}.max_acceleration"),
                j.max_acceleration,
            )?;
        }
        let g = &self.grasp;
        non_negative("grasp.pregrasp_distance_m", g.pregrasp_distance_m)?;
        non_negative("grasp.lift_distance_m", g.lift_distance_m)?;
        non_negative("grasp.retreat_distance_m", g.retreat_distance_m)?;
        non_negative("grasp.open_margin_m", g.open_margin_m)?;
        non_negative("grasp.close_squeeze_m", g.close_squeeze_m)?;
        if self.ik.solutions == 0 || self.ik.attempts < self.ik.solutions {
            return bad(
                "ik.attempts",
                format!(
                    "expected ik.solutions >= 1 and ik.attempts >= ik.solutions, found {} and {}",
                    self.ik.solutions, self.ik.attempts
                ),
            );
        }
        if self.process.trajectory_topic.is_empty() || self.process.joint_states_topic.is_empty() {
            return bad(
                "process.trajectory_topic",
                "expected non-empty trajectory and joint state topics".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_their_key() {
        PlannerConfig::default().validate().unwrap();
        let mut c = PlannerConfig::default();
        c.rrt.max_step_rad = -1.0;
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "rrt.max_step_rad");
        assert!(e.to_string().contains("expected a finite value > 0"), "{e}");
        let mut c = PlannerConfig::default();
        c.limits.joints.remove("elbow_joint");
        assert_eq!(c.validate().unwrap_err().key, "limits.joints.elbow_joint");
        let c = PlannerConfig {
            gripper_joint: "elbow_joint".into(),
            ..PlannerConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "gripper_joint");
    }
}
