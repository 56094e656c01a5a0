//! The per-robot configuration file (`config/robots/<robot>.toml`): which URDF, the hand-eye
//! transform (flange to camera optical frame), the tool centre point, the home configuration
//! and the IK settings.
//!
//! Unknown keys are errors; error messages name the file, the dotted key and the line:
//! `config/robots/rescue_arm.toml: key `hand_eye.translation_m`: invalid length 2, expected
//! an array of length 3 (line 4)`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::error::{ConfigError, RobotError};
use crate::ik::IkOptions;
use crate::model::Robot;

/// A pose as written in a scene or config file: position in metres, then roll, pitch, yaw in
/// degrees (`R = Rz(yaw) · Ry(pitch) · Rx(roll)`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseSpec {
    /// Translation, metres.
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw, degrees.
    pub rpy_deg: [f64; 3],
}

impl PoseSpec {
    /// The transform `parent_from_child` this pose describes.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.position_m)),
            UnitQuaternion::from_euler_angles(r, p, y),
        )
    }

    /// The pose spec of an isometry (inverse of [`PoseSpec::isometry`] up to angle wrapping).
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let (r, p, y) = iso.rotation.euler_angles();
        Self {
            position_m: iso.translation.vector.into(),
            rpy_deg: [r, p, y].map(f64::to_degrees),
        }
    }
}

/// Which robot a process works with and where it stands: the `[robot]` section of the
/// process configs (grasp detection, operator, ...).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotPlacement {
    /// Robot config (URDF, SRDF, hand-eye, TCP, IK), relative to the working directory.
    pub config: PathBuf,
    /// The robot base in the map's world frame (must match camera ingest's, i.e. the scene's
    /// `world_from_base` in simulation).
    pub world_from_base: PoseSpec,
}

impl Default for RobotPlacement {
    fn default() -> Self {
        Self {
            config: PathBuf::from("config/robots/rescue_arm.toml"),
            world_from_base: PoseSpec::default(),
        }
    }
}

/// A rigid transform `parent_from_child` as written in the file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameOffset {
    /// The link the offset is fixed to.
    #[serde(default = "default_flange")]
    pub parent_link: String,
    /// Translation of the child frame's origin in the parent link frame (m).
    pub translation_m: [f64; 3],
    /// Rotation as URDF roll, pitch, yaw (rad; `R = Rz(yaw) Ry(pitch) Rx(roll)`).
    #[serde(default)]
    pub rotation_rpy_rad: [f64; 3],
}

impl FrameOffset {
    /// `parent_from_child`.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation_m;
        let [r, p, yaw] = self.rotation_rpy_rad;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }
}

fn default_flange() -> String {
    "tool0".into()
}

fn identity_tcp() -> FrameOffset {
    FrameOffset {
        parent_link: default_flange(),
        translation_m: [0.0; 3],
        rotation_rpy_rad: [0.0; 3],
    }
}

/// The hand-eye calibration: where the camera's optical frame (x right, y down, z forward)
/// sits on the wrist, `flange_from_camera_optical`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeConfig {
    /// Name of the optical frame (for messages and the URDF cross-check).
    #[serde(default = "default_optical")]
    pub camera_frame: String,
    /// The link the camera is fixed to.
    #[serde(default = "default_flange")]
    pub parent_link: String,
    /// Optical-frame origin in the parent link frame (m).
    pub translation_m: [f64; 3],
    /// Rotation as URDF roll, pitch, yaw (rad).
    #[serde(default)]
    pub rotation_rpy_rad: [f64; 3],
}

impl HandEyeConfig {
    /// The transform as a [`FrameOffset`].
    pub fn offset(&self) -> FrameOffset {
        FrameOffset {
            parent_link: self.parent_link.clone(),
            translation_m: self.translation_m,
            rotation_rpy_rad: self.rotation_rpy_rad,
        }
    }
}

fn default_optical() -> String {
    "camera_optical".into()
}

/// IK settings (defaults: [`IkOptions::default`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// See [`IkOptions::position_tolerance_m`].
    pub position_tolerance_m: f64,
    /// See [`IkOptions::orientation_tolerance_rad`].
    pub orientation_tolerance_rad: f64,
    /// See [`IkOptions::max_iterations`].
    pub max_iterations: usize,
    /// See [`IkOptions::max_restarts`].
    pub max_restarts: usize,
    /// See [`IkOptions::seed`].
    pub seed: u64,
}

impl Default for IkConfig {
    fn default() -> Self {
        let o = IkOptions::default();
        IkConfig {
            position_tolerance_m: o.position_tolerance_m,
            orientation_tolerance_rad: o.orientation_tolerance_rad,
            max_iterations: o.max_iterations,
            max_restarts: o.max_restarts,
            seed: o.seed,
        }
    }
}

impl IkConfig {
    /// As solver options.
    pub fn options(&self) -> IkOptions {
        IkOptions {
            position_tolerance_m: self.position_tolerance_m,
            orientation_tolerance_rad: self.orientation_tolerance_rad,
            max_iterations: self.max_iterations,
            max_restarts: self.max_restarts,
            seed: self.seed,
            ..IkOptions::default()
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// The URDF, relative to the config file's folder.
    pub urdf: PathBuf,
    /// An SRDF whose `<disable_collisions>` replace the adjacent-links default, relative to
    /// the config file's folder.
    #[serde(default)]
    pub srdf: Option<PathBuf>,
    /// The hand-eye transform.
    pub hand_eye: HandEyeConfig,
    /// `flange_from_tcp`, the tool centre point (default: the flange itself).
    #[serde(default = "identity_tcp")]
    pub tcp: FrameOffset,
    /// Home joint values by joint name (rad or m); joints not named are 0 clamped into limits.
    #[serde(default)]
    pub home: BTreeMap<String, f64>,
    /// IK settings.
    #[serde(default)]
    pub ik: IkConfig,
}

impl RobotConfig {
    /// Reads and parses a config file (syntax and types only; see [`RobotConfig::validate`]).
    pub fn load(path: &Path) -> Result<RobotConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses config text; `path` is used in messages.
    pub fn parse(text: &str, path: &Path) -> Result<RobotConfig, ConfigError> {
        let invalid = |key: String, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key,
            message,
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| invalid(String::new(), with_line(text, e.span(), e.message())))?;
        let config: RobotConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner();
            invalid(
                if key == "." { String::new() } else { key },
                with_line(text, inner.span(), inner.message()),
            )
        })?;
        config.check_values(path)?;
        Ok(config)
    }

    fn check_values(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid = |key: &str, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key: key.to_string(),
            message,
        };
        for (section, offset) in [("hand_eye", &self.hand_eye.offset()), ("tcp", &self.tcp)] {
            if let Some(v) = offset.translation_m.iter().find(|v| !v.is_finite()) {
                return Err(invalid(
                    &format!("{section}.translation_m"),
                    format!("expected finite metres, found {v}"),
                ));
            }
            if let Some(v) = offset.rotation_rpy_rad.iter().find(|v| !v.is_finite()) {
                return Err(invalid(
                    &format!("{section}.rotation_rpy_rad"),
                    format!("expected finite radians, found {v}"),
                ));
            }
        }
        if let Some((name, v)) = self.home.iter().find(|(_, v)| !v.is_finite()) {
            return Err(invalid(
                &format!("home.{name}"),
                format!("expected a finite joint value, found {v}"),
            ));
        }
        if let Err(crate::IkError::InvalidOption {
            option,
            value,
            expected,
        }) = self.ik.options().validate()
        {
            return Err(invalid(
                &format!("ik.{option}"),
                format!("{expected}, found {value}"),
            ));
        }
        Ok(())
    }

    /// Checks the config against the robot it describes: links exist, home joints exist and
    /// lie within their limits. `path` is used in messages.
    pub fn validate(&self, robot: &Robot, path: &Path) -> Result<(), ConfigError> {
        let invalid = |key: String, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key,
            message,
        };
        for (key, link) in [
            ("hand_eye.parent_link", &self.hand_eye.parent_link),
            ("tcp.parent_link", &self.tcp.parent_link),
        ] {
            if robot.link_index(link).is_err() {
                return Err(invalid(
                    key.into(),
                    format!(
                        "robot `{}` has no link `{link}`; links: {:?}",
                        robot.name(),
                        robot.link_names()
                    ),
                ));
            }
        }
        for (name, &v) in &self.home {
            let joint = robot
                .joint(name)
                .ok()
                .filter(|j| j.q_index.is_some())
                .ok_or_else(|| {
                    invalid(
                        format!("home.{name}"),
                        format!(
                            "robot `{}` has no movable joint `{name}`; joints: {:?}",
                            robot.name(),
                            robot.joint_names()
                        ),
                    )
                })?;
            if !joint.limits.contains(v) {
                return Err(invalid(
                    format!("home.{name}"),
                    format!(
                        "{v} is outside the joint limits [{}, {}]",
                        joint.limits.lower, joint.limits.upper
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The home configuration as a joint vector of `robot`.
    pub fn home_configuration(&self, robot: &Robot) -> Result<Vec<f64>, RobotError> {
        let mut q = robot.neutral_configuration();
        for (name, &v) in &self.home {
            q[robot.q_index(name)?] = v;
        }
        Ok(q)
    }

    /// The collision model of `robot` (loaded from this config file at `config_path`) with
    /// the SRDF's disabled pairs when the config names one.
    pub fn collision_model(
        &self,
        robot: &Robot,
        config_path: &Path,
        options: &crate::CollisionOptions,
    ) -> Result<crate::CollisionModel, crate::CollisionError> {
        let mut model = crate::CollisionModel::new(robot, options)?;
        if let Some(srdf) = &self.srdf {
            let path = config_path.parent().unwrap_or(Path::new(".")).join(srdf);
            model.set_disabled_pairs_from_srdf(robot, &path)?;
        }
        Ok(model)
    }

    /// `flange_from_camera_optical`.
    pub fn flange_from_camera(&self) -> Isometry3<f64> {
        self.hand_eye.offset().isometry()
    }

    /// `flange_from_tcp`.
    pub fn flange_from_tcp(&self) -> Isometry3<f64> {
        self.tcp.isometry()
    }
}

/// Loads a robot config and its URDF (resolved relative to the config file), and validates
/// the one against the other.
pub fn load_robot_config(
    config_path: &Path,
    package_paths: &[(String, PathBuf)],
) -> Result<(Robot, RobotConfig), ConfigError> {
    let config = RobotConfig::load(config_path)?;
    let urdf = config_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&config.urdf);
    let robot = Robot::from_urdf_file(&urdf, package_paths).map_err(|e| ConfigError::Invalid {
        path: config_path.to_path_buf(),
        key: "urdf".into(),
        message: e.to_string(),
    })?;
    config.validate(&robot, config_path)?;
    Ok((robot, config))
}

fn with_line(text: &str, span: Option<std::ops::Range<usize>>, message: &str) -> String {
    match span {
        Some(span) if span.start <= text.len() => {
            let line = text[..span.start].matches('\n').count() + 1;
            format!("{message} (line {line})")
        }
        _ => message.to_string(),
    }
}
