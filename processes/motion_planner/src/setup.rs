//! Building a [`Planner`] from a parsed [`PlannerConfig`]: the robot config it names
//! (URDF, SRDF, TCP, home) is loaded through `robot_model`, and scene files through
//! `camera_ingest`. The planner's own config file is parsed by the caller
//! (`transport::config::load_toml`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use robot_model::{CollisionOptions, RobotConfig, load_robot_config};

use crate::checker::ArmModel;
use crate::config::PlannerConfig;
use crate::environment::{BuildStats, Environment};
use crate::error::PlanError;
use crate::planner::Planner;

/// A planner and what it was built from.
#[derive(Debug)]
pub struct Setup {
    /// The planner.
    pub planner: Planner,
    /// The robot config.
    pub robot_config: RobotConfig,
    /// Its path.
    pub robot_config_path: PathBuf,
    /// The home configuration as trajectory joints.
    pub home: Vec<f64>,
}

/// Builds the planner of `config`; relative paths in it are relative to `config_dir`.
pub fn build_planner(config: &PlannerConfig, config_dir: &Path) -> Result<Setup, PlanError> {
    let robot_config_path = config_dir.join(&config.robot);
    let (robot, robot_config) =
        load_robot_config(&robot_config_path, &[]).map_err(|e| PlanError::Setup(e.to_string()))?;
    let model = robot_config
        .collision_model(&robot, &robot_config_path, &CollisionOptions::default())
        .map_err(|e| PlanError::Setup(e.to_string()))?;
    let home_full = robot_config
        .home_configuration(&robot)
        .map_err(|e| PlanError::Setup(e.to_string()))?;
    let arm = ArmModel::new(robot, &config.trajectory_joints)?;
    let home = arm.from_full(&home_full);
    let tip = robot_config.tcp.parent_link.clone();
    let tcp = robot_config.flange_from_tcp();
    let planner = Planner::new(arm, model, &tip, &tcp, config.clone())?;
    Ok(Setup {
        planner,
        robot_config,
        robot_config_path,
        home,
    })
}

/// The environment of a scene file: its geometry on the grid of `config.environment`, and
/// the configured floor.
pub fn scene_environment(
    config: &PlannerConfig,
    scene_path: &Path,
) -> Result<(Arc<Environment>, BuildStats), PlanError> {
    let scene = camera_ingest::Scene::load(scene_path)
        .map_err(|e| PlanError::Setup(format!("scene: {e}")))?;
    let (grid, stats) = crate::scene::scene_grid(&scene, &config.environment);
    Ok((
        Arc::new(Environment {
            grid: Some(grid),
            floor_z_m: config.environment.floor_z_m,
        }),
        stats,
    ))
}
