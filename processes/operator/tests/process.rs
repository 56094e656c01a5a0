//! The operator binary in a `TestPipeline`: driven through its HTTP API, its WebSocket and
//! its command line, with this test playing fusion (segments), grasp detection (candidates),
//! the motion planner (a `motion_planner/plan` server that "executes" every plan at once) and
//! the arm (joint states at the planned goal). Checks the published `OperatorCommand`s, the
//! `ProcedureState`s and the refusals.

use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use operator::client;
use shared_types::plan_service::{
    GOAL_GRASP, GOAL_JOINTS, PLAN_SERVICE, PlanRequest, PlanResponseHeader, STATUS_OK,
};
use shared_types::{
    GraspCandidates, JointState, MAX_JOINTS, Name, OperatorCommand, OperatorCommandKind, Pose,
    SegmentTable, TrajectoryPoint,
};
use shared_types::{ProcedurePhase as Phase, ProcedureState};
use transport::service::{ServicePort, service_name};
use transport::testing::TestPipeline;
use transport::{Publisher, Runtime, Subscriber};

const TOPICS: &str = r#"
[topics.depth]
type = "rescue_grasp/DepthFrame/v1"
subscriber_buffer = 4

[topics.segments]
type = "rescue_grasp/SegmentTable/v1"
history = 1

[topics.grasp_candidates]
type = "rescue_grasp/GraspCandidates/v1"
history = 1

[topics.joint_states]
type = "rescue_grasp/JointState/v1"
subscriber_buffer = 64

[topics.operator_commands]
type = "rescue_grasp/OperatorCommand/v1"
subscriber_buffer = 16
overflow = "block"

[topics.procedure_state]
type = "rescue_grasp/ProcedureState/v1"
history = 1
subscriber_buffer = 16
"#;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Writes the operator config and a stand-in UI folder into the test pipeline's folder.
fn write_config(tp: &TestPipeline, port: u16, token: &str) -> PathBuf {
    let ui = tp.path("ui");
    std::fs::create_dir_all(&ui).unwrap();
    std::fs::write(
        ui.join("index.html"),
        "<!doctype html><title>test ui</title>",
    )
    .unwrap();
    let robot = repo().join("config/robots/rescue_arm.toml");
    let path = tp.path("operator.toml");
    std::fs::write(
        &path,
        format!(
            r#"
[server]
port = {port}
access_token = "{token}"
ui_dir = "{}"
state_hz = 50.0
[robot]
config = "{}"
[exploration]
views = 3
min_views = 3
distance_m = 0.4
cap_half_angle_deg = 40.0
settle_ms = 10
[execution]
motion_margin_ms = 3000
"#,
            ui.display(),
            robot.display()
        ),
    )
    .unwrap();
    path
}

struct Operator {
    child: Child,
    config: PathBuf,
    pipeline: PathBuf,
    addr: SocketAddr,
}

impl Operator {
    fn start(tp: &TestPipeline, token: &str) -> Self {
        let port = free_port();
        let config = write_config(tp, port, token);
        let child = Command::new(env!("CARGO_BIN_EXE_operator"))
            .args(["--config", config.to_str().unwrap(), "run"])
            .env("RG_PIPELINE_CONFIG", &tp.config_path)
            .env("RG_PROCESS_NAME", "operator")
            .env_remove("RG_OPERATOR_TOKEN")
            .spawn()
            .unwrap();
        Self {
            child,
            config,
            pipeline: tp.config_path.clone(),
            addr: SocketAddr::from(([127, 0, 0, 1], port)),
        }
    }

    /// Runs `operator <args>` against this process.
    fn cli(&self, args: &[&str]) -> Output {
        Command::new(env!("CARGO_BIN_EXE_operator"))
            .args(["--config", self.config.to_str().unwrap()])
            .args(args)
            .env("RG_PIPELINE_CONFIG", &self.pipeline)
            .env_remove("RG_OPERATOR_TOKEN")
            .output()
            .unwrap()
    }

    fn http(
        &self,
        method: &str,
        path: &str,
        body: Option<&str>,
        token: Option<&str>,
    ) -> (u16, String) {
        let a = client::request(
            self.addr,
            method,
            path,
            body.map(str::as_bytes),
            token,
            Duration::from_secs(10),
        )
        .unwrap();
        (a.status, String::from_utf8_lossy(&a.body).into_owned())
    }

    fn wait_ready(&self, token: Option<&str>) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Ok(a) = client::request(
                self.addr,
                "GET",
                "/api/status",
                None,
                token,
                Duration::from_secs(2),
            ) && a.status == 200
                && a.body.starts_with(b"{")
            {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "the operator process did not come up"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn stop(mut self) {
        // SAFETY: signalling our own child by its pid.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let status = self.child.wait().unwrap();
        assert!(status.success(), "operator exited with {status}");
    }
}

impl Drop for Operator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The test's side of the pipeline.
struct World {
    rt: Runtime,
    commands: Subscriber<OperatorCommand>,
    states: Subscriber<ProcedureState>,
    segments: Publisher<SegmentTable>,
    candidates: Publisher<GraspCandidates>,
    joints: Publisher<JointState>,
    planner: ServicePort<PlanRequest, TrajectoryPoint, PlanResponseHeader>,
    robot: robot_model::Robot,
    arm: Vec<usize>,
    q: Vec<f64>,
    seen: Vec<OperatorCommand>,
    phase: Option<Phase>,
    plans: Vec<PlanRequest>,
}

impl World {
    fn new(tp: &TestPipeline) -> Self {
        let rt = Runtime::new(tp.load(), "test_world").unwrap();
        let cfg = rt.config().config.clone();
        let (robot, rcfg) =
            robot_model::load_robot_config(&repo().join("config/robots/rescue_arm.toml"), &[])
                .unwrap();
        let arm = robot
            .chain(&rcfg.hand_eye.parent_link, None)
            .unwrap()
            .q_indices()
            .collect();
        let q = rcfg.home_configuration(&robot).unwrap();
        Self {
            commands: rt.subscriber("operator_commands").unwrap(),
            states: rt.subscriber("procedure_state").unwrap(),
            segments: rt.publisher("segments").unwrap(),
            candidates: rt.publisher("grasp_candidates").unwrap(),
            joints: rt.publisher("joint_states").unwrap(),
            planner: ServicePort::create(rt.node(), service_name(&cfg, PLAN_SERVICE), 4).unwrap(),
            rt,
            robot,
            arm,
            q,
            seen: Vec::new(),
            phase: None,
            plans: Vec::new(),
        }
    }

    /// One round: answer plans (the arm jumps to the goal), publish the joint state, read
    /// commands and states.
    fn pump(&mut self) {
        let (arm, q) = (&self.arm, &mut self.q);
        let plans = &mut self.plans;
        let mut items = Vec::new();
        self.planner
            .serve(&mut items, |req, items| {
                plans.push(*req);
                if req.goal_kind == GOAL_JOINTS {
                    for (k, &qi) in arm.iter().enumerate() {
                        q[qi] = req.goal_positions[k];
                    }
                }
                let mut p = TrajectoryPoint {
                    time_from_start_ns: 10_000_000,
                    ..Default::default()
                };
                for (k, &qi) in arm.iter().enumerate() {
                    p.position[k] = q[qi];
                }
                items.push(p);
                PlanResponseHeader {
                    request_id: req.request_id,
                    trajectory_id: req.request_id,
                    status: STATUS_OK,
                    joint_count: arm.len() as u32,
                    point_count: 1,
                    duration_s: 0.01,
                    ..Default::default()
                }
            })
            .unwrap();
        let names = self.robot.joint_names();
        let q = &self.q;
        self.joints
            .publish_with(|js| {
                js.joint_count = names.len().min(MAX_JOINTS) as u32;
                for (i, n) in names.iter().take(MAX_JOINTS).enumerate() {
                    js.names[i] = Name::new(n).unwrap();
                    js.position[i] = q[i];
                }
            })
            .unwrap();
        while let Some(s) = self.commands.receive().unwrap() {
            self.seen.push(*s.payload());
        }
        while let Some(s) = self.states.receive().unwrap() {
            self.phase = Some(s.payload().phase().unwrap());
        }
        let _ = self.rt.heartbeat();
        std::thread::sleep(Duration::from_millis(5));
    }

    fn wait_phase(&mut self, phase: Phase, secs: u64) {
        let deadline = Instant::now() + Duration::from_secs(secs);
        while self.phase != Some(phase) {
            assert!(
                Instant::now() < deadline,
                "timed out waiting for {phase}, at {:?}",
                self.phase
            );
            self.pump();
        }
    }

    fn wait_command(&mut self, kind: OperatorCommandKind) -> OperatorCommand {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(c) = self.seen.iter().find(|c| c.kind() == Ok(kind)) {
                return *c;
            }
            assert!(Instant::now() < deadline, "no {kind:?} command published");
            self.pump();
        }
    }

    fn publish_segments(&mut self, ids: &[u32]) {
        self.segments
            .publish_with(|t| {
                t.segment_count = ids.len() as u32;
                t.total_segments = ids.len() as u32;
                for (i, &id) in ids.iter().enumerate() {
                    t.segments[i].id = id;
                    t.segments[i].voxel_count = 100 * id;
                    t.segments[i].centroid_m = [0.55, 0.0, 0.05];
                }
            })
            .unwrap();
    }
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}
fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn procedure_over_http_websocket_and_cli() {
    let tp = TestPipeline::new("operator", TOPICS);
    let mut w = World::new(&tp);
    let op = Operator::start(&tp, "");
    op.wait_ready(None);
    w.wait_phase(Phase::Idle, 20);

    // Static UI and routes.
    let (code, body) = op.http("GET", "/", None, None);
    assert_eq!((code, body.contains("test ui")), (200, true));
    assert_eq!(op.http("GET", "/nothing.js", None, None).0, 404);
    assert_eq!(op.http("GET", "/../operator.toml", None, None).0, 404);
    assert_eq!(op.http("GET", "/api/nothing", None, None).0, 404);
    assert_eq!(op.http("DELETE", "/api/command", None, None).0, 405);

    // Malformed commands: 400 with the reason; refusals: 409 with the reason.
    let (code, body) = op.http("POST", "/api/command", Some(r#"{"command":"fly"}"#), None);
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("unknown variant"), "{body}");
    let (code, body) = op.http("POST", "/api/command", Some(""), None);
    assert_eq!(code, 400, "{body}");
    let (code, body) = op.http(
        "POST",
        "/api/command",
        Some(r#"{"command":"select","segment":3}"#),
        None,
    );
    assert_eq!(code, 409, "{body}");
    assert!(
        body.contains("cannot select while idle") && body.contains("no map yet"),
        "{body}"
    );
    let o = op.cli(&["execute"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no segment is selected"),
        "{}",
        stderr(&o)
    );
    let o = op.cli(&["aoi", "0.55", "0", "0.05", "--radius", "0.9"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("outside [0.03, 0.5]"), "{}", stderr(&o));
    assert!(
        w.seen.is_empty(),
        "refused commands were published: {:?}",
        w.seen
    );

    // The WebSocket pushes the status document.
    let stream = std::net::TcpStream::connect(op.addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let (mut ws, _) = tungstenite::client(format!("ws://{}/api/ws", op.addr), stream).unwrap();
    let msg = ws.read().unwrap();
    assert!(msg.to_text().unwrap().contains("\"procedure\""), "{msg:?}");
    drop(ws);

    // Interaction 1: area of interest from the command line; exploration through the
    // (test's) planner.
    w.publish_segments(&[3, 5]);
    let o = op.cli(&["aoi", "0.55", "0", "0.05", "--radius", "0.12"]);
    assert_eq!(o.status.code(), Some(0), "{} {}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("accepted"), "{}", stdout(&o));
    let c = w.wait_command(OperatorCommandKind::SetAreaOfInterest);
    assert_eq!(c.aoi_center_m, [0.55, 0.0, 0.05]);
    assert_eq!(c.aoi_radius_m, 0.12);
    assert_eq!(c.header.frame_id.as_str(), "world");
    assert!(c.command_id > 0);
    // Refused while exploring.
    let o = op.cli(&["reset"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("abort first"), "{}", stderr(&o));
    w.wait_phase(Phase::Segmented, 90);
    let view_plans: Vec<_> = w
        .plans
        .iter()
        .filter(|p| p.goal_kind == GOAL_JOINTS)
        .collect();
    assert!(
        !view_plans.is_empty() && view_plans.len() <= 3,
        "{}",
        view_plans.len()
    );
    assert!(
        view_plans
            .iter()
            .all(|p| p.flags & shared_types::plan_service::FLAG_EXECUTE != 0)
    );

    // Interaction 2: select, candidates, execute.
    let o = op.cli(&["select", "9"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("segment 9 is not in the map (known: 3, 5)"),
        "{}",
        stderr(&o)
    );
    let o = op.cli(&["select", "5"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let c = w.wait_command(OperatorCommandKind::SelectSegment);
    assert_eq!(c.segment_id, 5);
    w.wait_phase(Phase::Selected, 10);
    let o = op.cli(&["execute"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not ready yet"), "{}", stderr(&o));
    w.candidates
        .publish_with(|m| {
            m.segment_id = 5;
            m.candidate_count = 2;
            m.sampled = 40;
            for (i, c) in m.candidates[..2].iter_mut().enumerate() {
                c.rank = i as u32;
                c.base_from_grasp = Pose {
                    translation_m: [0.55, 0.0, 0.06],
                    rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
                };
                c.approach = [0.0, 0.0, -1.0];
                c.closing = [0.0, 1.0, 0.0];
                c.width_m = 0.04;
                c.q_grasp = 0.5 - i as f64 * 0.1;
            }
        })
        .unwrap();
    w.wait_phase(Phase::CandidatesReady, 10);
    let (_, status) = op.http("GET", "/api/status", None, None);
    let v: serde_json::Value = serde_json::from_str(&status).unwrap();
    assert_eq!(v["candidates"]["grasps"].as_array().unwrap().len(), 2);
    assert_eq!(v["segments"].as_array().unwrap().len(), 2);
    assert!(v["robot"].as_array().unwrap().len() >= 10);
    let (code, body) = op.http(
        "POST",
        "/api/command",
        Some(r#"{"command":"execute","rank":5}"#),
        None,
    );
    assert_eq!(code, 409);
    assert!(
        body.contains("no candidate of rank 5 (2 candidates)"),
        "{body}"
    );
    let (code, body) = op.http(
        "POST",
        "/api/command",
        Some(r#"{"command":"execute"}"#),
        None,
    );
    assert_eq!(code, 200, "{body}");
    w.wait_command(OperatorCommandKind::Execute);
    w.wait_phase(Phase::Done, 20);
    let grasp = w
        .plans
        .iter()
        .find(|p| p.goal_kind == GOAL_GRASP)
        .expect("a grasp plan");
    assert_eq!(grasp.base_from_tcp.translation_m, [0.55, 0.0, 0.06]);
    assert_eq!(grasp.width_m, 0.04);

    // Status from the command line.
    let o = op.cli(&["status", "--json"]);
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["procedure"]["phase"], "done");
    let o = op.cli(&["status"]);
    assert!(stdout(&o).contains("phase:      done"), "{}", stdout(&o));
    assert!(
        stdout(&o).contains("segments:   2 [3, 5]"),
        "{}",
        stdout(&o)
    );

    // Abort is never refused and always published; reset goes back to idle.
    let o = op.cli(&["abort"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    w.wait_command(OperatorCommandKind::Abort);
    let o = op.cli(&["reset"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    w.wait_command(OperatorCommandKind::Reset);
    w.wait_phase(Phase::Idle, 10);

    // Every published command has its own increasing id.
    let ids: Vec<u64> = w.seen.iter().map(|c| c.command_id).collect();
    assert!(ids.windows(2).all(|p| p[0] < p[1]), "{ids:?}");
    op.stop();
}

#[test]
fn token_is_required_when_configured() {
    let tp = TestPipeline::new("operatortoken", TOPICS);
    let token = "0123456789abcdef0123";
    let op = Operator::start(&tp, token);
    op.wait_ready(Some(token));
    assert_eq!(op.http("GET", "/api/status", None, None).0, 401);
    assert_eq!(
        op.http("GET", "/api/status", None, Some("wrong-token-wrong-token"))
            .0,
        401
    );
    assert_eq!(op.http("GET", "/api/status", None, Some(token)).0, 200);
    assert_eq!(
        op.http("GET", &format!("/api/status?token={token}"), None, None)
            .0,
        200
    );
    // The command line reads the token from the config (or --token / RG_OPERATOR_TOKEN).
    let o = op.cli(&["status", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = op.cli(&["--token", "wrong-token-wrong-token", "abort"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("401"), "{}", stderr(&o));
    op.stop();
}
