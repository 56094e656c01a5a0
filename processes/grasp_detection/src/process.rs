//! The pipeline process: wires [`grasp_detection::selection`] to iceoryx2.
//!
//! Subscribes `operator_commands` (acts on `SelectSegment`; `Reset` forgets the selection) and
//! `joint_states` (the IK seed), asks fusion's points service for the segment and the scene
//! around it, publishes `GraspCandidates` on `grasp_candidates` (also when nothing is valid:
//! `candidate_count = 0` with the rejection counts, so the operator sees why).

use std::time::Duration;

use anyhow::Context;
use grasp_detection::config::GraspConfig;
use grasp_detection::quality::GeometricScorer;
use grasp_detection::selection::{SelectionContext, fill_message, grasps_for_segment};
use grasp_detection::validate::{GraspValidator, ValidatorSetup};
use nalgebra::Point3;
use robot_model::Robot;
use shared_types::map_service::{POINTS_WITH_SCENE, PointsRequest, STATUS_OK, SurfacePoint};
use shared_types::{
    FrameId, GraspCandidates, HealthState, JointState, OperatorCommand, OperatorCommandKind,
};
use transport::service::MapClient;
use transport::{Flow, Runtime};

/// Topic keys.
const COMMANDS: &str = "operator_commands";
const JOINT_STATES: &str = "joint_states";
const CANDIDATES: &str = "grasp_candidates";

/// Joint positions by the robot's joint names from a `JointState` (mimic joints follow their
/// leader).
fn update_seed(robot: &Robot, js: &JointState, seed: &mut [f64]) {
    let n = (js.joint_count as usize).min(shared_types::MAX_JOINTS);
    let named = js.names[..n].iter().map(|m| m.as_str()).zip(js.position);
    let _ = robot.set_named_positions(named, seed);
}

pub fn run(config: &GraspConfig) -> anyhow::Result<()> {
    let path = &config.robot.config;
    let (robot, robot_config) = robot_model::load_robot_config(path, &[])
        .with_context(|| format!("loading the robot config {}", path.display()))?;
    // The validator borrows the robot for the life of the process.
    let robot: &'static Robot = Box::leak(Box::new(robot));
    let srdf = robot_config
        .srdf
        .as_ref()
        .map(|s| path.parent().unwrap_or(std::path::Path::new(".")).join(s));
    let mut validator = GraspValidator::new(
        robot,
        ValidatorSetup {
            tip: &robot_config.tcp.parent_link,
            tip_from_tcp: robot_config.tcp.isometry(),
            srdf: srdf.as_deref(),
            ik: robot_config.ik.options(),
            hand: config.hand,
            params: config.validation.clone(),
            weights: config.ranking,
        },
    )
    .context("setting up the grasp validator")?;
    let scorer = GeometricScorer {
        friction_cone_deg: config.detect.friction_cone_deg,
        min_viable: config.detect.min_viable,
    };
    let scoring = grasp_detection::classifier::Scoring::from_config(&config.scoring)
        .context("loading the grasp-quality model")?;
    tracing::info!(scoring = scoring.name(), "grasp quality");
    let world_from_base = config.robot.world_from_base.isometry();
    let mut seed = robot_config
        .home_configuration(robot)
        .context("the robot config's home configuration")?;

    let rt = Runtime::from_env("grasp_detection").context("joining the pipeline")?;
    let commands = rt.subscriber::<OperatorCommand>(COMMANDS)?;
    let joint_states = rt.subscriber::<JointState>(JOINT_STATES)?;
    let out = rt.publisher::<GraspCandidates>(CANDIDATES)?;
    let client = MapClient::new(rt.node(), &rt.config().config)
        .context("opening fusion's points service")?;
    let timeout = Duration::from_millis(config.process.map_timeout_ms);
    let mut points: Vec<SurfacePoint> = Vec::new();
    let base_frame = FrameId::truncating(&robot_config.tcp.parent_link);
    let base_frame = robot
        .links()
        .first()
        .map(|l| FrameId::truncating(&l.name))
        .unwrap_or(base_frame);

    rt.run(&[&commands, &joint_states], None, |rt, _wake| {
        if let Some(s) = joint_states.receive_latest()? {
            update_seed(robot, s.payload(), &mut seed);
        }
        while let Some(s) = commands.receive()? {
            let cmd: OperatorCommand = *s.payload();
            drop(s);
            match cmd.kind() {
                Ok(OperatorCommandKind::SelectSegment) => {}
                Ok(OperatorCommandKind::Reset) => {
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
            let req = PointsRequest {
                segment_id,
                flags: POINTS_WITH_SCENE,
                scene_radius_m: config.process.scene_radius_m,
                reserved: 0,
            };
            let header = match client.points(req, timeout, &mut points) {
                Ok(h) => h,
                Err(e) => {
                    // Fusion may be restarting: report, publish nothing, keep serving.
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
                out.publish_with(|m| {
                    m.header.stamp_ns = shared_types::now_ns();
                    m.header.frame_id = base_frame;
                    m.segment_id = segment_id;
                })?;
                continue;
            }
            let (segment, scene) = points.split_at(n_seg);
            let viewpoint = world_from_base * Point3::new(0.0, 0.0, 1.0);
            let result = grasps_for_segment(
                segment,
                scene,
                SelectionContext {
                    world_from_base,
                    hand: &config.hand,
                    detect: &config.detect,
                    scorer: &scorer,
                    scoring: &scoring,
                    max_rescored: config.process.max_rescored,
                    validator: &mut validator,
                    seed: &seed,
                    fallback_viewpoint_world: viewpoint,
                },
            );
            let result = match result {
                Ok(r) => r,
                Err(e) => {
                    let why = format!("segment {segment_id}: {e}");
                    tracing::warn!("{why}");
                    rt.set_state(HealthState::Degraded, &why);
                    continue;
                }
            };
            out.publish_with(|m| {
                m.header.stamp_ns = shared_types::now_ns();
                m.header.frame_id = base_frame;
                fill_message(segment_id, &result, m);
            })?;
            let detail = format!(
                "segment {segment_id}: {} points, {} candidates, {} valid ({:.0}+{:.0} ms)",
                n_seg,
                result.candidates.len(),
                result.valid.len(),
                result.detect_ms,
                result.validate_ms
            );
            tracing::info!(
                segment_id,
                points = n_seg,
                scene_points = scene.len(),
                candidates = result.candidates.len(),
                valid = result.valid.len(),
                detect_ms = result.detect_ms,
                validate_ms = result.validate_ms,
                rejections = ?result.rejections,
                "grasps ranked"
            );
            rt.set_state(HealthState::Running, &detail);
        }
        Ok::<Flow, anyhow::Error>(Flow::Continue)
    })?;
    tracing::info!("terminated in order");
    Ok(())
}
