//! The motion planner's verdict on the best valid grasps, before they are offered.
//!
//! The validator ([`crate::validate`]) checks the grasp and pre-grasp configurations against
//! the map's surface points with clearances of its own; the motion planner then plans the
//! whole sequence (transit to the pre-grasp, the straight approach, close, lift, retreat)
//! against its distance grid, which is more conservative (obstacles snapped to 2 cm nodes
//! and dilated by half a cell diagonal). A grasp the validator passes can still be refused
//! by the planner: in simulation most refusals were the wrist camera a few millimetres from
//! the map near the end of the approach. So the best valid grasps are planned here, with the
//! planner's own library and config on a grid built from the selection's map points the way
//! the planner builds it from the map's occupied voxels, as the validator's last check of
//! each grasp that passed; the refused ones are dropped and validation goes on with the next
//! candidates, so the operator sees only grasps the planner will accept (up to the map
//! around the selection: the planner's map is the whole map).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use motion_planner::environment::GridBuilder;
use motion_planner::{Environment, GraspGoal, Planner, PlannerConfig};
use nalgebra::Point3;
use serde::Deserialize;

use crate::validate::{ValidGrasp, Verdict};

/// `[plan_check]` of `config/grasp_detection.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanCheckParams {
    /// The motion planner's config (relative paths in it are relative to its folder); empty:
    /// no plan check.
    pub planner_config: PathBuf,
    /// Plan at most this many grasps per selection (in the validator's order); validation
    /// ends there.
    pub max_checked: usize,
    /// Validation ends when planning took this long in all, ms.
    pub budget_ms: u64,
    /// The map's surface points are inflated by this much for the planner's grid, m: the
    /// planner's map voxels are occupied up to half a voxel in front of the surface and
    /// inflated by their half diagonal (5 mm voxels: 2.5 + 4.3 mm).
    pub surface_inflation_m: f64,
}

impl Default for PlanCheckParams {
    fn default() -> Self {
        Self {
            planner_config: PathBuf::from("config/motion_planner.toml"),
            max_checked: 200,
            budget_ms: 1500,
            surface_inflation_m: 0.007,
        }
    }
}

/// A plan check that cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum PlanCheckError {
    /// The planner's config file.
    #[error("plan_check.planner_config {path}: {why}")]
    Config {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The planner.
    #[error("plan_check: setting up the motion planner: {0}")]
    Planner(#[from] motion_planner::PlanError),
}

/// What [`PlanCheck::check`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct PlanCheckStats {
    /// Grasps planned.
    pub planned: usize,
    /// Of those, refused by the planner.
    pub refused: usize,
    /// The refusals' reasons (the planner's message up to its first `:`), with counts.
    pub reasons: std::collections::BTreeMap<String, u32>,
    /// Time spent, ms.
    pub time_ms: u64,
}

/// The motion planner, set up once per process.
#[allow(missing_debug_implementations)]
pub struct PlanCheck {
    planner: Planner,
    params: PlanCheckParams,
    floor_z_m: Option<f64>,
    env_section: motion_planner::config::EnvironmentSection,
    start: Vec<f64>,
    stats: PlanCheckStats,
    started: Instant,
}

impl PlanCheck {
    /// The planner of `params.planner_config`; `None` when the key is empty.
    pub fn new(params: &PlanCheckParams) -> Result<Option<Self>, PlanCheckError> {
        if params.planner_config.as_os_str().is_empty() {
            return Ok(None);
        }
        let path = &params.planner_config;
        let err = |why: String| PlanCheckError::Config {
            path: path.clone(),
            why,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let config: PlannerConfig =
            transport::config::parse_toml(&text, path).map_err(|e| err(e.to_string()))?;
        config.validate().map_err(|e| err(e.to_string()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let setup = motion_planner::setup::build_planner(&config, dir)?;
        Ok(Some(Self {
            planner: setup.planner,
            params: params.clone(),
            floor_z_m: config.environment.floor_z_m,
            env_section: config.environment.clone(),
            start: Vec::new(),
            stats: PlanCheckStats::default(),
            started: Instant::now(),
        }))
    }

    /// Builds the planner's environment from `map` (surface points, robot base frame) and
    /// sets the start from `seed` (full robot joint vector) for the [`PlanCheck::verdict`]s
    /// of one selection.
    pub fn prepare(&mut self, map: &[Point3<f64>], seed: &[f64]) {
        let e = &self.env_section;
        let mut b = GridBuilder::new(e.min_m, e.max_m, e.resolution_m, e.max_distance_m);
        b.add_points(map.iter().copied(), self.params.surface_inflation_m);
        let (grid, _) = b.build();
        self.planner.set_environment(Arc::new(Environment {
            grid: Some(grid),
            floor_z_m: self.floor_z_m,
        }));
        self.start = self.planner.arm().from_full(seed);
        self.stats = PlanCheckStats::default();
        self.started = Instant::now();
    }

    /// Plans `g` from the prepared start: accepted when the planner plans the whole grasp
    /// sequence; once `max_checked` grasps were planned or the budget is spent, `Stop`.
    pub fn verdict(&mut self, g: &ValidGrasp) -> Verdict {
        if self.stats.planned >= self.params.max_checked
            || self.started.elapsed() > Duration::from_millis(self.params.budget_ms)
        {
            return Verdict::Stop;
        }
        self.stats.planned += 1;
        let goal = GraspGoal {
            base_from_grasp: g.base_from_grasp,
            approach: g.candidate.approach,
            width_m: g.candidate.width,
        };
        let verdict = match self.planner.plan_grasp(&self.start, &goal) {
            Ok(_) => Verdict::Accept,
            Err(e) => {
                self.stats.refused += 1;
                let why = e.to_string();
                // The reason without its numbers ("... failed at 0.80 of its length: link
                // `camera_link` within ..." -> "... failed: link `camera_link`").
                let head = why.split(" at ").next().unwrap_or(&why);
                let link = why
                    .split('`')
                    .nth(1)
                    .map(|l| format!(": link `{l}`"))
                    .unwrap_or_default();
                let key = format!("{}{link}", head.split(':').next().unwrap_or(head).trim());
                *self.stats.reasons.entry(key).or_insert(0) += 1;
                Verdict::Refuse
            }
        };
        self.stats.time_ms = self.started.elapsed().as_millis() as u64;
        verdict
    }

    /// What the verdicts since the last [`PlanCheck::prepare`] were.
    pub fn stats(&self) -> PlanCheckStats {
        self.stats.clone()
    }
}
