//! The pipeline process: wires [`grasp_detection::selection`] to iceoryx2.
//!
//! Subscribes `operator_commands` (acts on `SelectSegment`; `Reset` forgets the selection and
//! the views), `joint_states` (the IK seed) and `depth` (only the camera poses and intrinsics:
//! the views the map is built from, for the free-space check; fusion integrates every depth
//! frame), asks fusion's points service for the segment and the scene around it, publishes
//! `GraspCandidates` on `grasp_candidates` (also when nothing is valid or the segment cannot
//! be used: `candidate_count = 0` with the rejection counts, so the operator sees why). The
//! work of a selection runs on a worker thread; the event loop keeps the heartbeat.

use std::time::Duration;

use anyhow::Context;
use grasp_detection::candidates::DetectError;
use grasp_detection::config::GraspConfig;
use grasp_detection::dump::SelectionDump;
use grasp_detection::free_space::{ViewCamera, ViewSet};
use grasp_detection::quality::GeometricScorer;
use grasp_detection::selection::{
    SelectionContext, SelectionResult, fill_message, grasps_for_segment,
};
use grasp_detection::validate::GraspValidator;
use nalgebra::Point3;
use robot_model::Robot;
use shared_types::map_service::{POINTS_WITH_SCENE, PointsRequest, STATUS_OK, SurfacePoint};
use shared_types::{
    DepthFrame, FrameId, GraspCandidates, HealthState, JointState, OperatorCommand,
    OperatorCommandKind,
};
use transport::service::MapClient;
use transport::{Flow, Runtime};

/// Topic keys.
const COMMANDS: &str = "operator_commands";
const JOINT_STATES: &str = "joint_states";
const CANDIDATES: &str = "grasp_candidates";
const DEPTH: &str = "depth";

/// The camera of a depth frame (`None`: its pose or intrinsics are not usable).
fn view_of(f: &DepthFrame) -> Option<ViewCamera> {
    let k = &f.intrinsics;
    let intrinsics = [k.fx, k.fy, k.cx, k.cy];
    if !intrinsics.iter().all(|v| v.is_finite()) || f.width == 0 || f.height == 0 {
        return None;
    }
    Some(ViewCamera {
        world_from_camera: camera_ingest::pose_from_message(&f.world_from_camera)?,
        intrinsics,
        size: [f.width, f.height],
    })
}

/// Joint positions by the robot's joint names from a `JointState` (mimic joints follow their
/// leader).
fn update_seed(robot: &Robot, js: &JointState, seed: &mut [f64]) {
    let n = (js.joint_count as usize).min(shared_types::MAX_JOINTS);
    let named = js.names[..n].iter().map(|m| m.as_str()).zip(js.position);
    let _ = robot.set_named_positions(named, seed);
}

/// A selection for the worker thread: the map's answer and the IK seed at the time.
struct Job {
    segment_id: u32,
    /// The first `n_seg` points are the segment's, the rest the scene around it.
    n_seg: usize,
    points: Vec<SurfacePoint>,
    seed: Vec<f64>,
    /// The views the map was built from (world frame).
    views: Vec<ViewCamera>,
}

/// The worker's answer to a [`Job`].
struct Done {
    segment_id: u32,
    n_seg: usize,
    scene_points: usize,
    result: Result<SelectionResult, DetectError>,
}

/// Everything a selection needs besides its map points, set up once from the config: the
/// robot (leaked: the validator borrows it for the life of the process), its validator, the
/// scores and the plan check. `run` and the offline `select` both use it.
pub struct Selector {
    config: GraspConfig,
    validator: GraspValidator<'static>,
    scorer: GeometricScorer,
    scoring: grasp_detection::classifier::Scoring,
    plan_check: Option<grasp_detection::plan_check::PlanCheck>,
    /// The robot config's home configuration (the IK seed until joint states arrive).
    pub home: Vec<f64>,
    /// The robot's base link, the frame of the published grasps.
    pub base_frame: FrameId,
    /// The robot.
    pub robot: &'static Robot,
}

impl Selector {
    /// Loads the robot, the grasp-quality model and the motion planner of `config`.
    pub fn new(config: &GraspConfig) -> anyhow::Result<Self> {
        config
            .free_space
            .validate()
            .map_err(anyhow::Error::msg)
            .context("the grasp detection config")?;
        let path = &config.robot.config;
        let (robot, robot_config) = robot_model::load_robot_config(path, &[])
            .with_context(|| format!("loading the robot config {}", path.display()))?;
        let robot: &'static Robot = Box::leak(Box::new(robot));
        let validator = GraspValidator::for_robot_config(
            robot,
            &robot_config,
            path,
            config.hand,
            config.validation.clone(),
            config.ranking,
        )
        .context("setting up the grasp validator")?;
        let home = robot_config
            .home_configuration(robot)
            .context("the robot config's home configuration")?;
        let base_frame = robot
            .links()
            .first()
            .map(|l| FrameId::truncating(&l.name))
            .unwrap_or_else(|| FrameId::truncating(&robot_config.tcp.parent_link));
        let scoring = grasp_detection::classifier::Scoring::from_config(&config.scoring)
            .context("loading the grasp-quality model")?;
        let plan_check = grasp_detection::plan_check::PlanCheck::new(&config.plan_check)
            .context("setting up the plan check")?;
        Ok(Self {
            config: config.clone(),
            validator,
            scorer: GeometricScorer {
                friction_cone_deg: config.detect.friction_cone_deg,
                min_viable: config.detect.min_viable,
            },
            scoring,
            plan_check,
            home,
            base_frame,
            robot,
        })
    }

    /// The name of the grasp quality in use.
    pub fn scoring_name(&self) -> &'static str {
        self.scoring.name()
    }

    /// Detects, validates and ranks grasps on `segment` among `scene` (world-frame map
    /// points) seen from `views` (world frame; empty: unknown) with the IK seed `seed`.
    pub fn select(
        &mut self,
        segment: &[SurfacePoint],
        scene: &[SurfacePoint],
        views: &[ViewCamera],
        seed: &[f64],
    ) -> Result<SelectionResult, DetectError> {
        let c = &self.config;
        let world_from_base = c.robot.world_from_base.isometry();
        grasps_for_segment(
            segment,
            scene,
            SelectionContext {
                world_from_base,
                hand: &c.hand,
                detect: &c.detect,
                support: &c.support,
                scorer: &self.scorer,
                scoring: &self.scoring,
                max_rescored: c.process.max_rescored,
                validator: &mut self.validator,
                plan_check: self.plan_check.as_mut(),
                seed,
                fallback_viewpoint_world: world_from_base * Point3::new(0.0, 0.0, 1.0),
                free_space: &c.free_space,
                views,
            },
        )
    }
}

pub fn run(config: &GraspConfig) -> anyhow::Result<()> {
    let mut selector = Selector::new(config)?;
    tracing::info!(scoring = selector.scoring_name(), "grasp quality");
    let (robot, base_frame) = (selector.robot, selector.base_frame);
    let mut seed = selector.home.clone();

    // Detection, re-scoring and validation take from tens of ms (release) to seconds (debug
    // builds, big segments): they run on a worker thread, so that the event loop keeps its
    // heartbeat and reads commands meanwhile. A newer selection waiting in the queue
    // supersedes an older one that has not started.
    let (job_tx, job_rx) = std::sync::mpsc::channel::<Job>();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<Done>();
    let dump_dir = config.process.dump_dir.clone();
    std::thread::Builder::new()
        .name("grasp-worker".into())
        .spawn(move || {
            while let Ok(mut job) = job_rx.recv() {
                while let Ok(newer) = job_rx.try_recv() {
                    tracing::info!(
                        superseded = job.segment_id,
                        segment_id = newer.segment_id,
                        "a newer selection replaces a waiting one"
                    );
                    job = newer;
                }
                let (segment, scene) = job.points.split_at(job.n_seg);
                if let Some(dir) = &dump_dir {
                    let dump = SelectionDump::new(job.segment_id, &job.seed, segment, scene)
                        .with_views(&job.views);
                    match dump.write_into(dir) {
                        Ok(path) => tracing::info!(path = %path.display(), "selection dumped"),
                        Err(e) => tracing::warn!(%e, "could not dump the selection"),
                    }
                }
                let result = selector.select(segment, scene, &job.views, &job.seed);
                let done = Done {
                    segment_id: job.segment_id,
                    n_seg: job.n_seg,
                    scene_points: job.points.len() - job.n_seg,
                    result,
                };
                if done_tx.send(done).is_err() {
                    break;
                }
            }
        })
        .context("starting the grasp worker thread")?;

    let rt = Runtime::from_env("grasp_detection").context("joining the pipeline")?;
    let commands = rt.subscriber::<OperatorCommand>(COMMANDS)?;
    let joint_states = rt.subscriber::<JointState>(JOINT_STATES)?;
    let depth = rt.subscriber::<DepthFrame>(DEPTH)?;
    let mut views = ViewSet::default();
    let out = rt.publisher::<GraspCandidates>(CANDIDATES)?;
    let client = MapClient::new(rt.node(), &rt.config().config)
        .context("opening fusion's points service")?;
    let timeout = Duration::from_millis(config.process.map_timeout_ms);
    // The segment the operator selected last: answers for others (superseded) are dropped.
    let mut latest_selection: Option<u32> = None;
    let publish_none = |segment_id: u32| {
        out.publish_with(|m| {
            m.header.stamp_ns = shared_types::now_ns();
            m.header.frame_id = base_frame;
            m.segment_id = segment_id;
        })
    };

    rt.run(
        &[&commands, &joint_states, &depth],
        Some(Duration::from_millis(20)),
        |rt, _wake| {
            if let Some(s) = joint_states.receive_latest()? {
                update_seed(robot, s.payload(), &mut seed);
            }
            while let Some(s) = depth.receive()? {
                match view_of(s.payload()) {
                    Some(v) => {
                        let first_drop = views.dropped() == 0;
                        if views.offer(v, &config.free_space) {
                            tracing::debug!(views = views.views().len(), "new view");
                        } else if first_drop && views.dropped() == 1 {
                            tracing::warn!(
                                max_views = config.free_space.max_views,
                                "more distinct views than free_space.max_views: later ones are not used"
                            );
                        }
                    }
                    None => {
                        tracing::warn!("a depth frame without a usable pose or intrinsics");
                        rt.count_error();
                    }
                }
            }
            while let Some(s) = commands.receive()? {
                let cmd: OperatorCommand = *s.payload();
                drop(s);
                match cmd.kind() {
                    Ok(OperatorCommandKind::SelectSegment) => {}
                    Ok(OperatorCommandKind::Reset) => {
                        latest_selection = None;
                        views.clear();
                        rt.set_state(HealthState::Running, "");
                        continue;
                    }
                    Ok(_) => continue,
                    Err(e) => {
                        tracing::warn!(%e, "ignoring an operator command");
                        rt.count_error();
                        continue;
                    }
                }
                let segment_id = cmd.segment_id;
                latest_selection = Some(segment_id);
                let req = PointsRequest {
                    segment_id,
                    flags: POINTS_WITH_SCENE,
                    scene_radius_m: config.process.scene_radius_m,
                    reserved: 0,
                };
                let mut points: Vec<SurfacePoint> = Vec::new();
                let header = match client.points(req, timeout, &mut points) {
                    Ok(h) => h,
                    Err(e) => {
                        // Fusion may be restarting: report, publish nothing, keep serving
                        // (the operator's wait for candidates times out with a message).
                        tracing::warn!(%e, segment_id, "no points for the selected segment");
                        rt.set_state(HealthState::Degraded, &format!("segment {segment_id}: {e}"));
                        continue;
                    }
                };
                let n_seg = (header.item_count as usize).min(points.len());
                if header.status != STATUS_OK || n_seg < config.process.min_segment_points {
                    let why = format!(
                        "segment {segment_id}: map answered status {} with {n_seg} points",
                        header.status
                    );
                    tracing::warn!("{why}");
                    rt.set_state(HealthState::Degraded, &why);
                    publish_none(segment_id)?;
                    continue;
                }
                job_tx
                    .send(Job {
                        segment_id,
                        n_seg,
                        points,
                        seed: seed.clone(),
                        views: views.views().to_vec(),
                    })
                    .map_err(|_| anyhow::anyhow!("the grasp worker thread ended"))?;
            }
            while let Ok(done) = done_rx.try_recv() {
                let segment_id = done.segment_id;
                if latest_selection != Some(segment_id) {
                    tracing::info!(segment_id, "dropping the answer for a superseded selection");
                    continue;
                }
                let result = match done.result {
                    Ok(r) => r,
                    Err(e) => {
                        let why = format!("segment {segment_id}: {e}");
                        tracing::warn!("{why}");
                        rt.set_state(HealthState::Degraded, &why);
                        publish_none(segment_id)?;
                        continue;
                    }
                };
                out.publish_with(|m| {
                    m.header.stamp_ns = shared_types::now_ns();
                    m.header.frame_id = base_frame;
                    fill_message(segment_id, &result, m);
                })?;
                let detail = format!(
                    "segment {segment_id}: {} points, {} candidates ({} unseen dropped), {} valid ({:.0}+{:.0} ms)",
                    done.n_seg,
                    result.candidates.len(),
                    result.free_space.unseen,
                    result.valid.len(),
                    result.detect_ms,
                    result.validate_ms
                );
                tracing::info!(
                    segment_id,
                    points = done.n_seg,
                    scene_points = done.scene_points,
                    candidates = result.candidates.len(),
                    valid = result.valid.len(),
                    detect_ms = result.detect_ms,
                    validate_ms = result.validate_ms,
                    rejections = ?result.rejections,
                    detection = ?result.detect_stats,
                    flank = ?result.flank,
                    free_space = ?result.free_space,
                    plan_check = ?result.plan_check,
                    "grasps ranked"
                );
                rt.set_state(HealthState::Running, &detail);
            }
            Ok::<Flow, anyhow::Error>(Flow::Continue)
        },
    )?;
    tracing::info!("terminated in order");
    Ok(())
}
