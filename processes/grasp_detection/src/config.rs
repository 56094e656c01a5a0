//! `config/grasp_detection.toml`: typed, every key optional (defaults below), unknown keys
//! are errors that name the file, the key and its line ([`transport::config::parse_toml`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::hand::{DetectParams, HandGeometry};
use crate::ranking::RankingWeights;
use crate::validate::ValidationParams;

/// The whole config file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// `[hand]`: gripper geometry.
    pub hand: HandGeometry,
    /// `[detect]`: candidate generation.
    pub detect: DetectParams,
    /// `[validation]`: IK, limits and collision checks on the robot.
    pub validation: ValidationParams,
    /// `[support]`: the object's flank that the map labelled as its support.
    pub support: crate::support::SupportParams,
    /// `[plan_check]`: the best valid grasps planned by the motion planner's library.
    pub plan_check: crate::plan_check::PlanCheckParams,
    /// `[ranking]`: weights of the paper's Eq. 8.
    pub ranking: RankingWeights,
    /// `[robot]`: which robot and where it stands.
    pub robot: RobotSection,
    /// `[process]`: the pipeline process.
    pub process: ProcessSection,
    /// `[scoring]`: which grasp quality ranks the candidates (learned CNN or geometric).
    pub scoring: crate::classifier::ScoringConfig,
    /// `[free_space]`: hands kept inside the space the map's views saw free.
    pub free_space: crate::free_space::FreeSpaceParams,
}

/// `[robot]`.
pub type RobotSection = robot_model::config::RobotPlacement;

/// `[process]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessSection {
    /// Scene points within this distance of the segment's bounding box are fetched with it
    /// for the collision checks, m.
    pub scene_radius_m: f32,
    /// How long to wait for fusion's points service, ms.
    pub map_timeout_ms: u64,
    /// Segments with fewer surface points are refused, points.
    pub min_segment_points: usize,
    /// The learned classifier scores at most this many candidates per selection (0: all;
    /// about 0.1 ms each): each sample's best first.
    pub max_rescored: usize,
    /// When set, every selection's input (segment and scene points, IK seed) is written into
    /// this folder as a [`crate::dump::SelectionDump`] for `grasp_detection select --input`.
    pub dump_dir: Option<PathBuf>,
}

impl Default for ProcessSection {
    fn default() -> Self {
        Self {
            scene_radius_m: 0.25,
            map_timeout_ms: 2000,
            min_segment_points: 30,
            max_rescored: 500,
            dump_dir: None,
        }
    }
}

/// A config that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a valid config (names the key and line).
    #[error(transparent)]
    Parse(#[from] transport::ConfigError),
}

impl GraspConfig {
    /// Loads `path`; without one, `config/grasp_detection.toml` if it exists, else defaults.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigFileError> {
        let (path, explicit) = match path {
            Some(p) => (p.to_path_buf(), true),
            None => (PathBuf::from("config/grasp_detection.toml"), false),
        };
        match std::fs::read_to_string(&path) {
            Ok(text) => Ok(transport::config::parse_toml(&text, &path)?),
            Err(e) if !explicit && e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(source) => Err(ConfigFileError::Io { path, source }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_parses_and_unknown_keys_name_file_and_key() {
        let shipped =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/grasp_detection.toml");
        let c = GraspConfig::load(Some(&shipped)).unwrap();
        assert!(c.detect.num_samples > 0);
        let dir = std::env::temp_dir().join(format!("gd-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[process]\nscene_radius = 0.3\n").unwrap();
        let e = GraspConfig::load(Some(&bad)).unwrap_err().to_string();
        assert!(e.contains("bad.toml") && e.contains("scene_radius"), "{e}");
        std::fs::write(&bad, "[robot]\nworld_from_base = { position_m = [0, 0] }\n").unwrap();
        let e = GraspConfig::load(Some(&bad)).unwrap_err().to_string();
        assert!(e.contains("robot.world_from_base"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
