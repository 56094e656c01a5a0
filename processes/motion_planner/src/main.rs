//! `motion_planner`: the planning process of rescue-grasp, and an offline `plan` command.
//!
//! Thin wiring of the library: the config file, the map (`map_blocks`) and joint states in,
//! the `<prefix>/motion_planner/plan` request-response service, trajectories out on
//! `trajectory` when a request asks to execute.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use motion_planner::environment::Environment;
use motion_planner::map::MapOccupancy;
use motion_planner::setup::{build_planner, scene_environment};
use motion_planner::{GraspGoal, Plan, PlanError, Planner, PlannerConfig};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use shared_types::plan_service::{
    self as protocol, FLAG_EXECUTE, FLAG_START_FROM_REQUEST, MAX_PHASES, PLAN_SERVICE, PhaseInfo,
    PlanRequest, PlanResponseHeader,
};
use shared_types::{
    JointState, JointTrajectory, MAX_JOINTS, OperatorCommand, OperatorCommandKind, Text,
    TrajectoryPoint, VoxelBlockBatch,
};
use transport::service::{ServicePort, service_name};
use transport::{Flow, Input, Runtime};

const LONG_ABOUT: &str = "Motion planner of rescue-grasp: collision-free joint trajectories \
(RRT-Connect with shortcut smoothing), straight-line Cartesian approach and retreat, \
time-parameterised within the drives' velocity and acceleration limits, and the grasp \
sequence (open, transit to the pre-grasp, approach, close, lift, retreat).

Without a subcommand (or with `run`) it is the pipeline process, as the supervisor starts it: \
it joins the pipeline named by RG_PIPELINE_CONFIG (default config/pipeline.toml) as \
RG_PROCESS_NAME (default motion_planner), keeps an occupancy map from fusion's TSDF blocks \
(topic `map_blocks`; or a scene file's true geometry with [process] scene), takes the start \
state from `joint_states`, answers PlanRequest on the request-response service \
`<prefix>/motion_planner/plan` (joint goal, TCP pose goal, or grasp pose + approach + width; \
the response's payload is the trajectory) and publishes the JointTrajectory on `trajectory` \
when the request sets FLAG_EXECUTE. An OperatorCommand Reset on `operator_commands` clears the \
map.

`plan` plans offline on the robot and a scene of the config and prints the plan as JSON.";

/// Motion planner of rescue-grasp.
#[derive(Parser, Debug)]
#[command(version, about, long_about = LONG_ABOUT)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Planner config [default: motion_planner.toml next to the pipeline file, else
    /// config/motion_planner.toml; built-in defaults if neither exists].
    #[arg(long, global = true)]
    config: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run as the pipeline process (the default).
    Run,
    /// Plan offline on the config's robot in a scene file and print the plan as one JSON
    /// line: {"status","error","joint_names","duration_s","phases":[{name,start_s,end_s}],
    /// "stats":{...},"waypoints":[[...]],"points":[{t,q,v,a}] (with --points)}.
    ///
    /// Joint vectors are the trajectory joints of the config (arm joints in rad, then the
    /// gripper joint in m of one finger's travel); poses are the TCP in the robot base frame,
    /// `x,y,z,qx,qy,qz,qw` (m, unit quaternion). Exit code 0 when planned, 2 when not.
    ///
    /// Example: `motion_planner plan --goal-joints 0.8,0.4,1.2,0,0.9,0`
    Plan {
        /// Scene file (its true geometry is the environment); `none` for no obstacles
        /// except the floor.
        #[arg(long, default_value = "config/scenes/clutter.toml")]
        scene: String,
        /// Start, all trajectory joints, comma-separated [default: the robot's home].
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        start: Option<Vec<f64>>,
        /// Joint goal: the arm joints, comma-separated (rad).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, conflicts_with_all = ["goal_pose", "grasp"])]
        goal_joints: Option<Vec<f64>>,
        /// TCP pose goal `x,y,z,qx,qy,qz,qw`.
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            conflicts_with = "grasp"
        )]
        goal_pose: Option<Vec<f64>>,
        /// Grasp sequence at this TCP pose `x,y,z,qx,qy,qz,qw` (z = approach, y = closing).
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            requires = "width"
        )]
        grasp: Option<Vec<f64>>,
        /// Grasp approach direction `ax,ay,az` [default: the grasp pose's z axis].
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        approach: Option<Vec<f64>>,
        /// Grasp width (object size between the fingers), m.
        #[arg(long)]
        width: Option<f64>,
        /// Also print every trajectory point.
        #[arg(long)]
        points: bool,
    },
}

fn main() -> ExitCode {
    transport::init_logging();
    transport::default_sigpipe();
    match try_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("motion_planner: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn try_main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let (config, config_path) = load_config(cli.config.as_deref())?;
    let config_dir = config_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    match cli.command.unwrap_or(Command::Run) {
        Command::Run => run_process(&config, &config_dir).map(|()| ExitCode::SUCCESS),
        Command::Plan {
            scene,
            start,
            goal_joints,
            goal_pose,
            grasp,
            approach,
            width,
            points,
        } => {
            let goal = match (goal_joints, goal_pose, grasp) {
                (Some(j), None, None) => Goal::Joints(j),
                (None, Some(p), None) => Goal::Pose(pose_arg(&p, "--goal-pose")?),
                (None, None, Some(p)) => {
                    let approach = match approach {
                        Some(a) if a.len() == 3 => Vector3::new(a[0], a[1], a[2]),
                        Some(a) => bail!("--approach: expected 3 values, found {}", a.len()),
                        None => Vector3::zeros(),
                    };
                    Goal::Grasp(GraspGoal {
                        base_from_grasp: pose_arg(&p, "--grasp")?,
                        approach,
                        width_m: width.context("--grasp needs --width")?,
                    })
                }
                _ => bail!("give one of --goal-joints, --goal-pose, --grasp (see --help)"),
            };
            plan_offline(&config, &config_dir, &scene, start, goal, points)
        }
    }
}

fn load_config(explicit: Option<&Path>) -> anyhow::Result<(PlannerConfig, PathBuf)> {
    let (path, explicit) = match explicit {
        Some(p) => (p.to_path_buf(), true),
        None => (
            transport::config::default_process_config("motion_planner.toml"),
            false,
        ),
    };
    let config = match std::fs::read_to_string(&path) {
        Ok(text) => transport::config::parse_toml::<PlannerConfig>(&text, &path)?,
        Err(e) if !explicit && e.kind() == std::io::ErrorKind::NotFound => {
            tracing::warn!("{} not found: built-in defaults", path.display());
            PlannerConfig::default()
        }
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok((config, path))
}

fn pose_arg(v: &[f64], flag: &str) -> anyhow::Result<Isometry3<f64>> {
    if v.len() != 7 {
        bail!(
            "{flag}: expected x,y,z,qx,qy,qz,qw (7 values), found {}",
            v.len()
        );
    }
    pose_from(&[v[0], v[1], v[2]], &[v[3], v[4], v[5], v[6]])
        .with_context(|| format!("{flag}: the quaternion is not a rotation"))
}

fn pose_from(t: &[f64; 3], xyzw: &[f64; 4]) -> anyhow::Result<Isometry3<f64>> {
    let q = Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
    let n = q.norm();
    if !(n.is_finite() && n > 1e-6) || t.iter().any(|v| !v.is_finite()) {
        bail!("pose {t:?} {xyzw:?} is not finite or its quaternion is zero");
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

enum Goal {
    Joints(Vec<f64>),
    Pose(Isometry3<f64>),
    Grasp(GraspGoal),
}

fn plan(planner: &mut Planner, start: &[f64], goal: &Goal) -> Result<Plan, PlanError> {
    match goal {
        Goal::Joints(q) => planner.plan_to_joints(start, q),
        Goal::Pose(p) => planner.plan_to_pose(start, p),
        Goal::Grasp(g) => planner.plan_grasp(start, g),
    }
}

fn plan_offline(
    config: &PlannerConfig,
    config_dir: &Path,
    scene: &str,
    start: Option<Vec<f64>>,
    goal: Goal,
    with_points: bool,
) -> anyhow::Result<ExitCode> {
    let mut setup = build_planner(config, config_dir).context("building the planner")?;
    if scene != "none" {
        let (env, stats) = scene_environment(config, Path::new(scene))
            .with_context(|| format!("scene {scene}"))?;
        tracing::info!(shapes = stats.shapes, "scene loaded");
        setup.planner.set_environment(env);
    } else {
        setup.planner.set_environment(Arc::new(Environment {
            grid: None,
            floor_z_m: config.environment.floor_z_m,
        }));
    }
    let start = start.unwrap_or_else(|| setup.home.clone());
    let result = plan(&mut setup.planner, &start, &goal);
    let out = match &result {
        Ok(p) => serde_json::json!({
            "status": "ok",
            "joint_names": p.joint_names,
            "duration_s": p.duration_s(),
            "phases": p.phases,
            "stats": p.stats,
            "waypoints": p.waypoints,
            "points": if with_points { serde_json::to_value(&p.points)? } else { serde_json::Value::Null },
        }),
        Err(e) => serde_json::json!({"status": "failed", "error": e.to_string()}),
    };
    println!("{out}");
    Ok(if result.is_ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// What the process knows between wake-ups.
struct State {
    planner: Planner,
    config: PlannerConfig,
    map: MapOccupancy,
    map_built_generation: u64,
    last_rebuild: Option<Instant>,
    base_from_world: Isometry3<f64>,
    joint_state: Option<(JointState, Instant)>,
    next_trajectory_id: u64,
    items: Vec<TrajectoryPoint>,
}

impl State {
    fn rebuild_map(&mut self) {
        let t = Instant::now();
        let (grid, stats) = self
            .map
            .grid(&self.base_from_world, &self.config.environment);
        self.planner.set_environment(Arc::new(Environment {
            grid: Some(grid),
            floor_z_m: self.config.environment.floor_z_m,
        }));
        self.map_built_generation = self.map.generation();
        self.last_rebuild = Some(Instant::now());
        tracing::debug!(
            voxels = self.map.voxel_count(),
            outside = stats.points_outside,
            ms = t.elapsed().as_secs_f64() * 1e3,
            "distance grid rebuilt"
        );
    }

    /// The start in trajectory-joint order from the latest joint state (by name).
    fn start_from_state(&self) -> Result<Vec<f64>, String> {
        let Some((js, at)) = &self.joint_state else {
            return Err("no joint state received yet".into());
        };
        let age = at.elapsed();
        if age > Duration::from_millis(self.config.process.max_joint_state_age_ms) {
            return Err(format!(
                "the latest joint state is {} ms old",
                age.as_millis()
            ));
        }
        let n = (js.joint_count as usize).min(MAX_JOINTS);
        let names: Vec<&str> = js.names[..n].iter().map(|s| s.as_str()).collect();
        self.config
            .trajectory_joints
            .iter()
            .enumerate()
            .map(|(i, name)| match names.iter().position(|n| n == name) {
                Some(k) => Ok(js.position[k]),
                None if names.iter().all(|n| n.is_empty()) && i < n => Ok(js.position[i]),
                None => Err(format!("the joint state has no joint `{name}` ({names:?})")),
            })
            .collect()
    }

    fn answer(
        &mut self,
        req: &PlanRequest,
        trajectories: &transport::Publisher<JointTrajectory>,
    ) -> PlanResponseHeader {
        let mut h = PlanResponseHeader {
            request_id: req.request_id,
            ..Default::default()
        };
        let fail = |h: &mut PlanResponseHeader, status: u32, msg: &str| {
            h.status = status;
            h.message = Text::truncating(msg);
            tracing::warn!(request = h.request_id, status, "plan request failed: {msg}");
        };
        if self.map.generation() != self.map_built_generation {
            self.rebuild_map();
        }
        let dof = self.config.trajectory_joints.len();
        let start = if req.flags & FLAG_START_FROM_REQUEST != 0 {
            if req.joint_count as usize != dof {
                fail(
                    &mut h,
                    protocol::STATUS_INVALID_REQUEST,
                    &format!(
                        "start needs {dof} joints, the request has {}",
                        req.joint_count
                    ),
                );
                return h;
            }
            req.start_positions[..dof].to_vec()
        } else {
            match self.start_from_state() {
                Ok(s) => s,
                Err(e) => {
                    fail(&mut h, protocol::STATUS_NO_START, &e);
                    return h;
                }
            }
        };
        let goal = match req.goal_kind {
            protocol::GOAL_JOINTS => {
                let n = req.joint_count as usize;
                if n != dof - 1 && req.flags & FLAG_START_FROM_REQUEST == 0 {
                    fail(
                        &mut h,
                        protocol::STATUS_INVALID_REQUEST,
                        &format!(
                            "a joint goal needs {} arm joints, the request has {n}",
                            dof - 1
                        ),
                    );
                    return h;
                }
                Goal::Joints(req.goal_positions[..dof - 1].to_vec())
            }
            protocol::GOAL_POSE | protocol::GOAL_GRASP => {
                let p = &req.base_from_tcp;
                let pose = match pose_from(&p.translation_m, &p.rotation_xyzw) {
                    Ok(p) => p,
                    Err(e) => {
                        fail(&mut h, protocol::STATUS_INVALID_REQUEST, &e.to_string());
                        return h;
                    }
                };
                if req.goal_kind == protocol::GOAL_POSE {
                    Goal::Pose(pose)
                } else {
                    Goal::Grasp(GraspGoal {
                        base_from_grasp: pose,
                        approach: Vector3::from(req.approach),
                        width_m: req.width_m,
                    })
                }
            }
            other => {
                fail(
                    &mut h,
                    protocol::STATUS_INVALID_REQUEST,
                    &format!("unknown goal kind {other}"),
                );
                return h;
            }
        };
        let plan = match plan(&mut self.planner, &start, &goal) {
            Ok(p) => p,
            Err(e) => {
                let status = match &e {
                    PlanError::InvalidRequest(_) => protocol::STATUS_INVALID_REQUEST,
                    PlanError::StartInvalid(_) => protocol::STATUS_START_INVALID,
                    PlanError::GoalInvalid(_) | PlanError::NoIk { .. } => {
                        protocol::STATUS_GOAL_INVALID
                    }
                    PlanError::NoPath { .. } | PlanError::Cartesian { .. } => {
                        protocol::STATUS_NO_PATH
                    }
                    _ => protocol::STATUS_FAILED,
                };
                fail(&mut h, status, &e.to_string());
                return h;
            }
        };
        h.status = protocol::STATUS_OK;
        h.joint_count = dof as u32;
        h.point_count = plan.points.len() as u32;
        h.planning_ms = plan.stats.planning_ms;
        h.duration_s = plan.duration_s();
        h.phase_count = plan.phases.len().min(MAX_PHASES) as u32;
        for (dst, p) in h.phases.iter_mut().zip(&plan.phases) {
            *dst = PhaseInfo {
                kind: protocol::phase_kind(p.name),
                reserved: 0,
                start_s: p.start_s,
                end_s: p.end_s,
            };
        }
        self.items.clear();
        for p in &plan.points {
            let mut tp = TrajectoryPoint {
                time_from_start_ns: (p.t * 1e9).round() as u64,
                ..Default::default()
            };
            tp.position[..dof].copy_from_slice(&p.q);
            tp.velocity[..dof].copy_from_slice(&p.v);
            tp.acceleration[..dof].copy_from_slice(&p.a);
            self.items.push(tp);
        }
        if req.flags & FLAG_EXECUTE != 0 {
            let id = self.next_trajectory_id;
            let published = (|| -> anyhow::Result<()> {
                let mut loan = trajectories.loan()?;
                motion_planner::message::fill_trajectory(&plan, id, 0, "base_link", &mut loan)?;
                loan.send()?;
                Ok(())
            })();
            match published {
                Ok(_) => {
                    self.next_trajectory_id += 1;
                    h.trajectory_id = id;
                    tracing::info!(
                        id,
                        points = plan.points.len(),
                        duration_s = plan.duration_s(),
                        "trajectory published"
                    );
                }
                Err(e) => {
                    fail(
                        &mut h,
                        protocol::STATUS_FAILED,
                        &format!("publishing: {e:#}"),
                    );
                }
            }
        }
        tracing::info!(
            request = req.request_id,
            ms = plan.stats.planning_ms,
            points = plan.points.len(),
            "planned"
        );
        h
    }
}

fn run_process(config: &PlannerConfig, config_dir: &Path) -> anyhow::Result<()> {
    let setup = build_planner(config, config_dir).context("building the planner")?;
    let rt = Runtime::from_env("motion_planner").context("joining the pipeline")?;
    let pipeline = rt.config().config.clone();
    let p = &config.process;
    let joint_states = rt.subscriber::<JointState>(&p.joint_states_topic)?;
    let map_sub = if p.map_topic.is_empty() || p.scene.is_some() {
        None
    } else {
        Some(rt.subscriber::<VoxelBlockBatch>(&p.map_topic)?)
    };
    let commands = rt.subscriber::<OperatorCommand>("operator_commands").ok();
    let trajectories = rt.publisher::<JointTrajectory>(&p.trajectory_topic)?;
    let server = ServicePort::<PlanRequest, TrajectoryPoint, PlanResponseHeader>::create(
        rt.node(),
        service_name(&pipeline, PLAN_SERVICE),
        shared_types::MAX_TRAJECTORY_POINTS,
    )?;
    let mut state = State {
        planner: setup.planner,
        config: config.clone(),
        map: MapOccupancy::default(),
        map_built_generation: 0,
        last_rebuild: None,
        base_from_world: config.environment.world_from_base.isometry().inverse(),
        joint_state: None,
        // Distinct ids across restarts: the start time in ms, then counting.
        next_trajectory_id: shared_types::now_ns() / 1_000_000,
        items: Vec::with_capacity(shared_types::MAX_TRAJECTORY_POINTS),
    };
    if let Some(scene) = &p.scene {
        let path = config_dir.join(scene);
        let (env, stats) = scene_environment(config, &path)
            .with_context(|| format!("scene {}", path.display()))?;
        tracing::info!(scene = %path.display(), shapes = stats.shapes, "environment from the scene");
        state.planner.set_environment(env);
    } else {
        if map_sub.is_some() {
            // `map_blocks` carries changed blocks only: a planner that (re)starts after the
            // map was built gets the rest from fusion's blocks service (subscribed first, so
            // nothing changed meanwhile is missed).
            let env_cfg = config.environment.clone();
            let t0 = Instant::now();
            let fetched = transport::service::MapClient::new(rt.node(), &pipeline)
                .map_err(anyhow::Error::from)
                .and_then(|c| {
                    c.all_blocks(512, Duration::from_secs(3), |voxel, b| {
                        state.map.apply_block(
                            f64::from(voxel),
                            b,
                            env_cfg.map_min_weight,
                            env_cfg.map_occupied_tsdf_voxels,
                        );
                    })
                    .map_err(anyhow::Error::from)
                });
            match fetched {
                Ok(n) => tracing::info!(
                    blocks = n,
                    ms = t0.elapsed().as_secs_f64() * 1e3,
                    "map blocks fetched from fusion"
                ),
                Err(e) => tracing::warn!(
                    "no map from fusion's blocks service ({e:#}); the map starts from the                      blocks published from now on"
                ),
            }
        }
        state.rebuild_map();
    }
    let mut inputs: Vec<&dyn Input> = vec![&joint_states, &server];
    if let Some(m) = &map_sub {
        inputs.push(m);
    }
    if let Some(c) = &commands {
        inputs.push(c);
    }
    tracing::info!(service = server.name(), "serving");
    let rebuild_period = Duration::from_millis(p.map_rebuild_period_ms);
    let env_cfg = config.environment.clone();
    let mut items = Vec::new();
    let reason = rt.run(&inputs, Some(Duration::from_millis(50)), |rt, _wake| {
        while let Some(s) = joint_states.receive()? {
            state.joint_state = Some((*s.payload(), Instant::now()));
        }
        if let Some(m) = &map_sub {
            while let Some(s) = m.receive()? {
                let b: &VoxelBlockBatch = s.payload();
                for block in b.valid_blocks() {
                    state.map.apply_block(
                        f64::from(b.voxel_size_m),
                        block,
                        env_cfg.map_min_weight,
                        env_cfg.map_occupied_tsdf_voxels,
                    );
                }
            }
        }
        if let Some(c) = &commands {
            while let Some(s) = c.receive()? {
                if matches!(s.payload().kind(), Ok(OperatorCommandKind::Reset)) {
                    state.map.clear();
                    tracing::info!("map cleared (operator reset)");
                }
            }
        }
        if map_sub.is_some()
            && state.map.generation() != state.map_built_generation
            && state
                .last_rebuild
                .is_none_or(|t| t.elapsed() >= rebuild_period)
        {
            state.rebuild_map();
        }
        // The map work above can take a while: the start of a plan must be the arm's
        // latest state, not the one from before it.
        while let Some(s) = joint_states.receive()? {
            state.joint_state = Some((*s.payload(), Instant::now()));
        }
        server.serve(&mut items, |req, out| {
            let h = state.answer(req, &trajectories);
            out.extend_from_slice(&state.items);
            state.items.clear();
            h
        })?;
        rt.set_state(
            shared_types::HealthState::Running,
            &format!(
                "{} map voxels, {}",
                state.map.voxel_count(),
                if state.joint_state.is_some() {
                    "joint states in"
                } else {
                    "no joint state yet"
                }
            ),
        );
        Ok::<_, anyhow::Error>(Flow::Continue)
    })?;
    tracing::info!(?reason, "terminated in order");
    Ok(())
}
