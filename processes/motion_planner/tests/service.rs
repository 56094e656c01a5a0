//! The motion_planner process over iceoryx2: plan requests on `<prefix>/motion_planner/plan`,
//! the executed plan on `trajectory`, refusals with their status, and the start taken from
//! `joint_states` when the request does not carry one.

use std::path::{Path, PathBuf};
use std::time::Duration;

use motion_planner::setup::build_planner;
use shared_types::plan_service::{
    FLAG_EXECUTE, FLAG_START_FROM_REQUEST, GOAL_JOINTS, PLAN_SERVICE, PlanRequest,
    PlanResponseHeader, STATUS_GOAL_INVALID, STATUS_NO_PATH, STATUS_NO_START, STATUS_OK,
};
use shared_types::{JointState, JointTrajectory, Name, TrajectoryPoint};
use transport::Runtime;
use transport::service::{ServiceClient, service_name};
use transport::testing::{TestPipeline, wait_for};

const TOPICS: &str = r#"
[topics.joint_states]
type = "rescue_grasp/JointState/v1"
subscriber_buffer = 8
[topics.map_blocks]
type = "rescue_grasp/VoxelBlockBatch/v1"
subscriber_buffer = 16
[topics.trajectory]
type = "rescue_grasp/JointTrajectory/v1"
history = 1
[topics.operator_commands]
type = "rescue_grasp/OperatorCommand/v1"
subscriber_buffer = 16
"#;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn request(start: Option<&[f64]>, goal: &[f64], flags: u32, id: u64) -> PlanRequest {
    let mut r = PlanRequest {
        request_id: id,
        goal_kind: GOAL_JOINTS,
        flags,
        joint_count: goal.len() as u32,
        ..bytemuck::Zeroable::zeroed()
    };
    if let Some(s) = start {
        r.flags |= FLAG_START_FROM_REQUEST;
        r.joint_count = s.len() as u32;
        r.start_positions[..s.len()].copy_from_slice(s);
    }
    r.goal_positions[..goal.len()].copy_from_slice(goal);
    r
}

#[test]
fn plans_over_the_service_publish_executed_trajectories_and_refuse_bad_goals() {
    let pipeline = TestPipeline::new("planproc", TOPICS);
    // The shipped config, planning in the clutter scene's true geometry.
    let shipped = std::fs::read_to_string(root().join("config/motion_planner.toml")).unwrap();
    let mut cfg: toml::Table = toml::from_str(&shipped).unwrap();
    let robot = root().join("config/robots/rescue_arm.toml");
    cfg.insert("robot".into(), robot.display().to_string().into());
    let mut process = cfg
        .remove("process")
        .and_then(|v| v.as_table().cloned())
        .unwrap_or_default();
    let scene = root().join("config/scenes/clutter.toml");
    process.insert("scene".into(), scene.display().to_string().into());
    cfg.insert("process".into(), process.into());
    let cfg_path = pipeline.path("motion_planner.toml");
    std::fs::write(&cfg_path, toml::to_string(&cfg).unwrap()).unwrap();
    let setup = build_planner(
        &transport::config::load_toml(&cfg_path).unwrap(),
        cfg_path.parent().unwrap(),
    )
    .unwrap();
    let home = setup.home.clone();
    let dof = home.len() - 1;

    let _planner = pipeline.spawn(
        "motion_planner",
        Path::new(env!("CARGO_BIN_EXE_motion_planner")),
        &["--config", cfg_path.to_str().unwrap(), "run"],
        &root(),
    );
    let rt = Runtime::new(pipeline.load(), "client").unwrap();
    let trajectories = rt.subscriber::<JointTrajectory>("trajectory").unwrap();
    let joint_states = rt.publisher::<JointState>("joint_states").unwrap();
    let client = ServiceClient::<PlanRequest, TrajectoryPoint, PlanResponseHeader>::create(
        rt.node(),
        service_name(&pipeline.load().config, PLAN_SERVICE),
    )
    .unwrap();
    let timeout = Duration::from_secs(120);
    let mut points = Vec::new();

    // 1. A joint goal from an explicit start, executed.
    let goal = [0.8, 0.4, 1.2, 0.0, 0.9, 0.0];
    assert_eq!(goal.len(), dof);
    let h = client
        .call(
            request(Some(&home), &goal, FLAG_EXECUTE, 1),
            timeout,
            &mut points,
        )
        .unwrap();
    assert_eq!(h.status, STATUS_OK, "{}", h.message.as_str());
    assert_eq!(h.request_id, 1);
    assert_eq!(h.point_count as usize, points.len());
    assert!(points.len() >= 2 && h.duration_s > 0.0);
    let (first, last) = (points[0], points[points.len() - 1]);
    for j in 0..dof {
        assert!(
            (first.position[j] - home[j]).abs() < 1e-9,
            "start joint {j}"
        );
        assert!((last.position[j] - goal[j]).abs() < 1e-6, "goal joint {j}");
    }
    assert!(
        points
            .windows(2)
            .all(|w| w[1].time_from_start_ns > w[0].time_from_start_ns)
    );
    let published = wait_for(Duration::from_secs(30), "the executed trajectory", || {
        trajectories.receive().unwrap().map(|s| *s.payload())
    });
    assert_eq!(published.trajectory_id, h.trajectory_id);
    assert_eq!(published.point_count as usize, points.len());
    assert_eq!(published.joint_count, h.joint_count);

    // 2. A goal inside the ground: refused, nothing published.
    let mut buried = goal;
    buried[1] = 2.2;
    buried[2] = 0.0;
    let h = client
        .call(
            request(Some(&home), &buried, FLAG_EXECUTE, 2),
            timeout,
            &mut points,
        )
        .unwrap();
    assert!(
        h.status == STATUS_GOAL_INVALID || h.status == STATUS_NO_PATH,
        "status {} ({})",
        h.status,
        h.message.as_str()
    );
    assert!(points.is_empty());

    // 3. No start in the request and no joint state yet: refused.
    let h = client
        .call(request(None, &goal, 0, 3), timeout, &mut points)
        .unwrap();
    assert_eq!(h.status, STATUS_NO_START, "{}", h.message.as_str());

    // 4. The start from the arm's joint states (names as the drives report them, without the
    //    mimic finger), planned but not executed.
    let names = [
        "shoulder_yaw_joint",
        "shoulder_pitch_joint",
        "elbow_joint",
        "wrist_roll_joint",
        "wrist_pitch_joint",
        "flange_roll_joint",
        "finger_left_joint",
    ];
    let h = wait_for(
        Duration::from_secs(60),
        "a plan from the joint states",
        || {
            joint_states
                .publish_with(|js| {
                    js.header.stamp_ns = shared_types::now_ns();
                    js.joint_count = names.len() as u32;
                    for (k, n) in names.iter().enumerate() {
                        js.names[k] = Name::new(n).unwrap();
                        js.position[k] = goal.get(k).copied().unwrap_or(home[dof]);
                    }
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(50));
            let h = client
                .call(request(None, &home[..dof], 0, 4), timeout, &mut points)
                .unwrap();
            (h.status != STATUS_NO_START).then_some(h)
        },
    );
    assert_eq!(h.status, STATUS_OK, "{}", h.message.as_str());
    for (j, g) in goal.iter().enumerate() {
        assert!((points[0].position[j] - g).abs() < 1e-6, "start joint {j}");
    }
    assert!(
        trajectories.receive().unwrap().is_none(),
        "a plan without FLAG_EXECUTE was published"
    );
}
