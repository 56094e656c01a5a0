//! `operator`: the operator process (browser UI server, procedure, exploration) and its
//! command line.

mod planner;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use operator::api::{
    self, CandidatesJson, CommandReply, CommandRequest, GraspJson, HealthJson, SegmentJson,
    StatusReport, ViewJson,
};
use operator::config::{ENV_ACCESS_TOKEN, OperatorConfig};
use operator::executor::{Exploration, MotionExecutor, MotionGoal, MotionStatus};
use operator::nbv::{AreaGrid, DepthView, RayFan};
use operator::procedure::{Effect, Event, Phase, Procedure};
use operator::server::{self, BackendRequest, MapRequest, Shared};
use operator::views::{ViewArm, plan_views};
use operator::{client, robot_view};
use shared_types::ProcedureState;
use shared_types::map_service::MeshRequest;
use shared_types::{
    DepthFrame, FrameId, GraspCandidates, HealthState, JointState, OperatorCommand,
    OperatorCommandKind, ProcessHealth, SegmentInfo, SegmentTable,
};
use transport::service::MapClient;
use transport::{Flow, Runtime, Subscriber};

mod scenario;
mod soak;

const LONG_ABOUT: &str = "\
The operator process of rescue-grasp and its command line.

`operator run` (the default) is the pipeline process: it owns the grasping procedure (idle, \
exploring, segmented, selected, candidates ready, executing, done, failed), publishes every \
accepted command on `operator_commands` and the procedure's state on `procedure_state`, plans \
the exploration's view poses and moves the camera through them via the motion planner, and \
serves the browser UI and a JSON API over HTTP + WebSocket (config/operator.toml [server]; \
loopback by default, an access token is required on any other address).

The other subcommands talk to a running `operator run` over its HTTP API \
(POST /api/command, GET /api/status), so scripts get the same answers as the UI: exit code 0 \
when the command was accepted, 2 when the procedure refused it (the reason is printed), 1 when \
the process could not be reached.";

#[derive(Parser, Debug)]
#[command(name = "operator", version, about = "Operator process and command line of rescue-grasp", long_about = LONG_ABOUT)]
struct Cli {
    /// Operator config file (default: operator.toml next to $RG_PIPELINE_CONFIG, else
    /// config/operator.toml).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Address of the running operator process for the client subcommands (default: the
    /// config's [server] bind and port).
    #[arg(long, global = true, env = "RG_OPERATOR_ADDR")]
    addr: Option<std::net::SocketAddr>,
    /// Access token (overrides server.access_token).
    #[arg(long, global = true, env = ENV_ACCESS_TOKEN, hide_env_values = true)]
    token: Option<String>,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the operator process in the pipeline (the default).
    Run,
    /// Place the area of interest at X Y Z (world frame, m) and start exploring it.
    #[command(allow_negative_numbers = true)]
    Aoi {
        /// Centre x, m.
        x: f64,
        /// Centre y, m.
        y: f64,
        /// Centre z, m.
        z: f64,
        /// Radius, m (default: [aoi] default_radius_m).
        #[arg(long)]
        radius: Option<f64>,
    },
    /// Select map segment ID as the object to grasp.
    Select {
        /// Segment id (as listed by `operator status`).
        id: u32,
    },
    /// Confirm: execute the best (or the given) ranked grasp of the selected segment.
    Execute {
        /// Candidate rank, 0 = best.
        #[arg(long, default_value_t = 0)]
        rank: u32,
    },
    /// Stop the arm now (never refused).
    Abort,
    /// Forget the map, the area and the selection; back to idle.
    Reset,
    /// Print the procedure's state, segments, candidates and every process's health.
    Status {
        /// Print the full status document as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Headless run of the whole pipeline on a simulated scene: both interactions scripted
    /// (the area at the target's true centre, the map segment lying on the target), the
    /// grasp executed and judged against the scene's ground truth (see `operator::truth`).
    /// Prints a summary and, last, one JSON line
    /// `{"success":..,"views":..,"stage_ms":{"explore":..,"segment":..,"detect":..,"plan":..,"execute":..},..}`.
    /// Exit code 0 when the grasp succeeded, 3 when it did not, 1 on an error.
    Scenario {
        /// Scene file (config/scenes/*.toml format).
        #[arg(long, required_unless_present = "batch")]
        scene: Option<PathBuf>,
        /// The object to grasp (an instance name of the scene).
        #[arg(long, required_unless_present = "batch")]
        target: Option<String>,
        /// Run N random cluttered scenes instead (5 to 10 objects drawn from pipes, boxes,
        /// cylinders, rope-like chains and tape rolls; a random target each); the last line
        /// is `{"success_rate":..,"single_contact_success_rate":..,"results":[..]}`. The scene files are kept.
        #[arg(long, conflicts_with_all = ["scene", "target"])]
        batch: Option<usize>,
        /// Seed of the first random scene (scene i uses seed + i).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print only the JSON line on stdout (progress stays on stderr).
        #[arg(long)]
        json: bool,
        /// The repository's config folder (copied for the run).
        #[arg(long, default_value = "config")]
        config_dir: PathBuf,
        /// Folder of the run's MCAP recording.
        #[arg(long, default_value = "recordings")]
        recordings: PathBuf,
        /// Area-of-interest radius, m.
        #[arg(long, default_value_t = 0.2)]
        radius: f64,
        /// Longest wait for each stage (exploration, detection, execution), s.
        #[arg(long, default_value_t = 180)]
        stage_timeout: u64,
        /// Keep the run's temporary configs, pipeline log and grasp detection's selection
        /// dumps (`selections/`, replayed by `grasp_detection select --input`).
        #[arg(long)]
        keep: bool,
        /// Seconds between the pipeline coming up and interaction 1 (the map integrates the
        /// home view meanwhile).
        #[arg(long, default_value_t = 10.0)]
        warmup: f64,
    },
    /// Soak under faults: the whole pipeline for M minutes on a simulated scene with the
    /// procedure repeating, while a fault injector SIGKILLs and SIGSTOPs each process in
    /// turn, stops a drive's CAN heartbeat, raises a drive fault, takes the CAN interface
    /// down and up, fills the recordings disk (a tmpfs mounted for the run: root needed)
    /// and corrupts a recording before its replay. Reports per fault kind injected,
    /// detected, recovered and the time to recover; frames lost on streams a fault did not
    /// concern (must be 0); arm motion while its chain was faulted (must be none); CPU, RSS,
    /// shared memory and recording rate per process and in total. Last line: the report as
    /// JSON. Exit code 0 when every check held, 3 when one failed, 1 on an error.
    Soak {
        /// Length of the fault campaign, minutes.
        #[arg(long, default_value_t = 3.0)]
        minutes: f64,
        /// Seed of the injection times and of the drives chosen.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file.
        #[arg(long, default_value = "config/scenes/clutter.toml")]
        scene: PathBuf,
        /// Object the repeating procedure grasps.
        #[arg(long, default_value = "pipe")]
        target: String,
        /// Fault kinds, comma-separated, injected in this order in turn.
        #[arg(long, value_delimiter = ',', value_parser = soak::FaultKind::parse,
              default_value = "kill,stop,heartbeat,drive_fault,can_link,disk_full,mcap_corrupt")]
        faults: Vec<soak::FaultKind>,
        /// Size of the recordings tmpfs, MiB.
        #[arg(long, default_value_t = 2048)]
        recordings_mb: u64,
        /// Longest a fault may take to be detected, and to recover, s.
        #[arg(long, default_value_t = 30.0)]
        recover_timeout: f64,
        /// The repository's config folder (copied for the run).
        #[arg(long, default_value = "config")]
        config_dir: PathBuf,
        /// Print only the JSON line on stdout.
        #[arg(long)]
        json: bool,
        /// Keep the run's temporary configs and pipeline log.
        #[arg(long)]
        keep: bool,
    },
    /// Offline exploration benchmark (no pipeline): coverage of the area of interest against
    /// the number of views, for random view poses (the paper's method) and next-best-view
    /// order. See `operator::coverage`.
    #[command(long_about = COVERAGE_ABOUT)]
    Coverage(CoverageArgs),
}

const COVERAGE_ABOUT: &str = "\
Offline exploration benchmark: coverage of the area of interest against the number of views, \
for random view poses (the paper's method) and next-best-view order. No pipeline, no iceoryx2.

The area (--radius) is centred on the --target object's true centre, as `operator scenario` \
places it. The view poses are planned on the real arm with the config's [exploration] cap, \
IK and collision filter. random: R runs (seeds S, S+1, ...), each drawing directions \
uniformly on the cap until N are feasible, taken as drawn; reported as the median per number \
of views. nbv: the feasible views of a Fibonacci spiral of --candidates directions (2 N by \
default), taken greedily by expected information gain over the area's unknown cells (the \
pipeline's gain; --camera-fov casts its rays over the simulated camera's field of view). Each view's depth image \
is rendered by camera ingest's simulator (camera model and noise from --camera-config) and \
integrated into the area's occupancy grid as the pipeline does.

After k views: known = share of the area's grid cells no longer unknown; surface = share of \
points sampled every 2 mm on the true object surfaces inside the area (supports excluded) \
within 5 mm of a back-projected depth pixel of the views so far. The surface ceiling is what \
all views of the evaluation together cover (undersides and insides no view sees keep it \
below 100 %).

Prints a table (views k | random known % | random surface % | nbv known % | nbv surface %) \
and, as the last line, JSON {\"scene\":..,\"views\":N,\"random\":{\"known\":[..],\"surface\":[..]},\
\"nbv\":{..},..}. Progress goes to stderr.";

/// `operator coverage`.
#[derive(clap::Args, Debug)]
struct CoverageArgs {
    /// Scene file (config/scenes/*.toml format).
    #[arg(long)]
    scene: PathBuf,
    /// The object the area is centred on (an instance name of the scene; default: the first
    /// object that is not a support).
    #[arg(long)]
    target: Option<String>,
    /// Views taken per order, N.
    #[arg(long, default_value_t = 10)]
    views: usize,
    /// Random runs, R (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Seed of the first random run, S.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Spiral directions planned as NBV candidates (default: 2 N, so that about N are
    /// feasible).
    #[arg(long)]
    candidates: Option<usize>,
    /// Take the information gain's field of view from the simulated camera model instead of
    /// [exploration] fov_deg (which is the real D435's, wider than the simulated image).
    #[arg(long)]
    camera_fov: bool,
    /// Area-of-interest radius, m (the scenario's default).
    #[arg(long, default_value_t = 0.2)]
    radius: f64,
    /// Camera ingest config giving the simulated camera model and noise.
    #[arg(long, default_value = "config/camera_ingest.toml")]
    camera_config: PathBuf,
    /// Print only the JSON line on stdout (progress stays on stderr).
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    transport::default_sigpipe();
    transport::init_logging();
    let cli = Cli::parse();
    let path = cli
        .config
        .clone()
        .unwrap_or_else(|| transport::config::default_process_config("operator.toml"));
    let result = (|| -> anyhow::Result<ExitCode> {
        let mut config = OperatorConfig::load(&path)?;
        config
            .apply_env_token(cli.token.clone(), &path)
            .context("applying the access token")?;
        match cli.command.unwrap_or(Cmd::Run) {
            Cmd::Run => run(&config).map(|()| ExitCode::SUCCESS),
            Cmd::Scenario {
                scene,
                target,
                batch,
                seed,
                json,
                config_dir,
                recordings,
                radius,
                stage_timeout,
                keep,
                warmup,
            } => {
                let settings = scenario::Settings {
                    config_dir,
                    recordings,
                    aoi_radius_m: radius,
                    stage_timeout_s: stage_timeout,
                    keep,
                    warmup_s: warmup,
                };
                if let Some(n) = batch {
                    let b = scenario::run_batch(n, seed, &settings)?;
                    println!("{}", serde_json::to_string(&b)?);
                    return Ok(ExitCode::SUCCESS);
                }
                let (Some(scene), Some(target)) = (scene, target) else {
                    anyhow::bail!("--scene and --target are needed (or --batch N)");
                };
                let o = scenario::run(&scene, &target, &settings)?;
                if !json {
                    print_outcome(&o);
                }
                println!("{}", serde_json::to_string(&o)?);
                Ok(if o.success {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(3)
                })
            }
            Cmd::Soak {
                minutes,
                seed,
                scene,
                target,
                faults,
                recordings_mb,
                recover_timeout,
                config_dir,
                json,
                keep,
            } => {
                let settings = soak::Settings {
                    minutes,
                    seed,
                    config_dir,
                    scene,
                    target,
                    faults,
                    recordings_mb,
                    recover_timeout_s: recover_timeout,
                    keep,
                };
                let r = soak::run(&settings)?;
                if !json {
                    soak::print_report(&r);
                }
                println!("{}", serde_json::to_string(&r)?);
                Ok(if r.pass {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(3)
                })
            }
            Cmd::Coverage(args) => coverage_command(&config, &args),
            cmd => client_command(&config, cli.addr, cmd),
        }
    })();
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("operator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `operator coverage`: loads the scene, the camera and the arm, runs
/// [`operator::coverage::compare`], prints the table and the JSON line.
fn coverage_command(config: &OperatorConfig, a: &CoverageArgs) -> anyhow::Result<ExitCode> {
    use operator::coverage;
    anyhow::ensure!(
        a.views >= 1 && a.runs >= 1,
        "--views and --runs must be at least 1"
    );
    anyhow::ensure!(
        a.radius.is_finite() && a.radius > 0.0,
        "--radius must be positive"
    );
    let scene = camera_ingest::Scene::load(&a.scene)?;
    let target = match &a.target {
        Some(t) => t.clone(),
        None => scene
            .instances
            .iter()
            .find(|i| !i.support)
            .map(|i| i.name.clone())
            .context("the scene has no object that is not a support")?,
    };
    let label = scene
        .label_of(&target)
        .with_context(|| format!("no object `{target}` in {}", a.scene.display()))?;
    let aoi = operator::procedure::AreaOfInterest {
        center_m: scenario::target_centre(&scene, label),
        radius_m: a.radius,
    };
    let text = std::fs::read_to_string(&a.camera_config)
        .with_context(|| format!("reading {}", a.camera_config.display()))?;
    let cam: camera_ingest::IngestConfig = transport::config::parse_toml(&text, &a.camera_config)?;
    cam.validate().map_err(|(key, message)| {
        anyhow::anyhow!("{}: `{key}`: {message}", a.camera_config.display())
    })?;
    let mut renderer = coverage::SimRenderer::new(
        &scene,
        cam.camera.model(),
        cam.noise.clone(),
        cam.camera.sensor(),
    )?;

    let (robot, robot_cfg, collision) = load_robot(config)?;
    let arm = ViewArm {
        robot: &robot,
        collision: &collision,
        flange_link: &robot_cfg.hand_eye.parent_link,
        flange_from_camera: robot_cfg.flange_from_camera(),
        world_from_base: config.robot.world_from_base.isometry(),
        ik: robot_cfg.ik.options(),
    };
    let q0 = robot_cfg.home_configuration(&robot)?;

    let mut params = config.exploration.clone();
    if a.camera_fov {
        let m = cam.camera.model();
        params.fov_deg = [
            2.0 * (f64::from(m.width) / 2.0 / m.fx).atan().to_degrees(),
            2.0 * (f64::from(m.height) / 2.0 / m.fy).atan().to_degrees(),
        ];
        eprintln!(
            "coverage: gain field of view from the camera: {:.1} x {:.1} deg",
            params.fov_deg[0], params.fov_deg[1]
        );
    }
    let samples = coverage::object_surface_samples(&scene, &aoi, 0.002, a.seed);
    let setup = coverage::Setup {
        aoi,
        params: &params,
        samples: &samples,
        surface_tolerance_m: 0.005,
    };
    let settings = coverage::Settings {
        scene: scene.name.clone(),
        target,
        views: a.views,
        runs: a.runs,
        seed: a.seed,
        candidates: a.candidates.unwrap_or(2 * a.views),
        max_draws_per_view: 10,
    };
    let started = Instant::now();
    let report = coverage::compare(&setup, &arm, &q0, &settings, &mut renderer, &mut |line| {
        eprintln!(
            "coverage: [{:5.1} s] {line}",
            started.elapsed().as_secs_f64()
        )
    })?;
    if !a.json {
        print!("{}", report.table());
    }
    println!("{}", serde_json::to_string(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn print_outcome(o: &scenario::Outcome) {
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.0} ms", v));
    println!("scene:    {} (target `{}`)", o.scene, o.target);
    println!(
        "result:   {} (procedure {}: {})",
        if o.success { "SUCCESS" } else { "FAILED" },
        o.phase,
        o.detail
    );
    println!("views:    {}, segment {:?}", o.views, o.segment);
    let s = &o.stage_ms;
    println!(
        "stages:   explore {}, segment {}, detect {}, plan {}, execute {}",
        ms(s.explore),
        ms(s.segment),
        ms(s.detect),
        ms(s.plan),
        ms(s.execute)
    );
    if let Some(v) = &o.verdict {
        println!(
            "judge:    opening {:?} m, face distance {:?} m, normal angles {:?} deg (every contact: {:?}), lift {:?} m",
            v.closed_opening_m,
            v.face_distance_m,
            v.normal_angle_deg,
            v.contact_angles_deg,
            v.lift_m
        );
        for f in &v.failures {
            println!("          - {f}");
        }
    }
    if let Some(e) = o.tcp_error_mm {
        println!("tcp:      ended {e:.1} mm from the executed candidate's planned TCP");
    }
    println!("recorded: {}", o.recordings);
    if let Some(r) = &o.recording {
        println!(
            "foxglove: {} ({} map clouds, {} segment scenes, {} grasp scenes, {} chosen grasp) in {}{}",
            if r.foxglove_ok {
                "map, segments and grasp visible"
            } else {
                "INCOMPLETE"
            },
            r.map_clouds,
            r.segment_scenes,
            r.grasp_scenes,
            r.chosen_grasps,
            r.files.join(", "),
            r.error
                .as_ref()
                .map(|e| format!(" ({e})"))
                .unwrap_or_default()
        );
    }
}

// ---- command line client -------------------------------------------------------------------

fn client_command(
    config: &OperatorConfig,
    addr: Option<std::net::SocketAddr>,
    cmd: Cmd,
) -> anyhow::Result<ExitCode> {
    let addr = addr.unwrap_or_else(|| client::connect_addr(config.server.bind, config.server.port));
    let token = Some(config.server.access_token.as_str());
    let timeout = Duration::from_millis(config.server.command_timeout_ms + 3000);
    let request = match cmd {
        Cmd::Status { json } => {
            let a = client::request(addr, "GET", "/api/status", None, token, timeout)?;
            let text = String::from_utf8_lossy(&a.body);
            if a.status != 200 {
                anyhow::bail!("status request answered {}: {text}", a.status);
            }
            if json {
                println!("{text}");
            } else {
                let v: serde_json::Value =
                    serde_json::from_str(&text).context("parsing the status document")?;
                print_status(&v);
            }
            return Ok(ExitCode::SUCCESS);
        }
        Cmd::Aoi { x, y, z, radius } => CommandRequest::Aoi {
            center: [x, y, z],
            radius,
        },
        Cmd::Select { id } => CommandRequest::Select { segment: id },
        Cmd::Execute { rank } => CommandRequest::Execute { rank },
        Cmd::Abort => CommandRequest::Abort,
        Cmd::Reset => CommandRequest::Reset,
        Cmd::Run | Cmd::Scenario { .. } | Cmd::Soak { .. } | Cmd::Coverage(_) => {
            unreachable!("handled by the caller")
        }
    };
    let reply = client::command(addr, &request, token, timeout)?;
    if reply.accepted {
        println!(
            "accepted (command {}): {} — {}",
            reply.command_id, reply.phase, reply.message
        );
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("refused: {}", reply.message);
        Ok(ExitCode::from(2))
    }
}

fn print_status(v: &serde_json::Value) {
    let p = &v["procedure"];
    println!("phase:      {}", p["phase"].as_str().unwrap_or("?"));
    println!("detail:     {}", p["detail"].as_str().unwrap_or(""));
    if let Some(a) = p["aoi"].as_object() {
        println!(
            "area:       centre {} radius {} m",
            a["center_m"], a["radius_m"]
        );
    }
    println!(
        "views:      {} of {} reached, unknown {:.0} %",
        p["views_done"],
        p["views_total"],
        v["unknown_fraction"].as_f64().unwrap_or(1.0) * 100.0
    );
    let segs = v["segments"].as_array().cloned().unwrap_or_default();
    let ids: Vec<String> = segs.iter().map(|s| s["id"].to_string()).collect();
    println!("segments:   {} [{}]", segs.len(), ids.join(", "));
    if !p["selected_segment"].is_null() {
        println!("selected:   {}", p["selected_segment"]);
    }
    if let Some(c) = v["candidates"].as_object() {
        let n = c["grasps"].as_array().map_or(0, Vec::len);
        println!("candidates: {n} for segment {}", c["segment"]);
    }
    println!("processes:");
    for h in v["health"].as_array().cloned().unwrap_or_default() {
        println!(
            "  {:<16} {:<9} {}",
            h["name"].as_str().unwrap_or("?"),
            h["state"].as_str().unwrap_or("?"),
            h["detail"].as_str().unwrap_or("")
        );
    }
}

// ---- the pipeline process --------------------------------------------------------------------

/// The latest heartbeat of one process.
struct Health {
    last: Option<(ProcessHealth, Instant)>,
    sub: Subscriber<ProcessHealth>,
}

fn health_state_name(s: Result<HealthState, shared_types::UnknownEnumValue>) -> &'static str {
    match s {
        Ok(HealthState::Starting) => "starting",
        Ok(HealthState::Running) => "running",
        Ok(HealthState::Degraded) => "degraded",
        Ok(HealthState::Faulted) => "faulted",
        Ok(HealthState::Stopping) => "stopping",
        Err(_) => "unknown",
    }
}

fn quat(r: &UnitQuaternion<f64>) -> [f64; 4] {
    [r.i, r.j, r.k, r.w]
}

fn iso(p: &shared_types::Pose) -> Isometry3<f64> {
    let [x, y, z, w] = p.rotation_xyzw;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(p.translation_m)),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
    )
}

/// Answers mesh requests from the UI on a thread of its own (own iceoryx2 node), so that a
/// slow or absent fusion never blocks the event loop.
/// Starts planning and executing candidate `rank` of `segment_id` from the latest
/// candidates; a candidate that is gone or a planner that cannot be reached fails the
/// execution.
/// Starts the grasp of candidate `rank`; returns its TCP position at the grasp (robot base
/// frame) when it started.
fn start_grasp(
    executor: &mut planner::PlannerExecutor,
    procedure: &mut Procedure,
    candidates: Option<&GraspCandidates>,
    segment_id: u32,
    rank: u32,
) -> Option<nalgebra::Point3<f64>> {
    let c = candidates
        .filter(|c| c.segment_id == segment_id)
        .and_then(|c| c.ranked().get(rank as usize).copied());
    let started = match c {
        Some(c) => executor
            .start(MotionGoal::Grasp(Box::new(c)))
            .map(|()| nalgebra::Point3::from(c.base_from_grasp.translation_m))
            .map_err(|e| e.to_string()),
        None => Err(format!("candidate {rank} is gone")),
    };
    match started {
        Ok(tcp) => Some(tcp),
        Err(e) => {
            procedure.event(Event::ExecutionFailed(e));
            None
        }
    }
}

/// In simulation: the joint states of the running grasp execution and the verdict of the
/// simulator's ground truth on it (`operator::truth`), for the status.
struct SimJudge<'r> {
    judge: operator::truth::GraspJudge<'r>,
    /// Joint positions measured since the grasp started (robot order).
    samples: Vec<Vec<f64>>,
    /// The executed candidate's TCP at the grasp, base frame.
    tcp: Option<nalgebra::Point3<f64>>,
    verdict: Option<operator::api::GraspVerdictJson>,
}

impl SimJudge<'_> {
    /// The samples of at most ten minutes at 250 Hz.
    const MAX_SAMPLES: usize = 150_000;

    fn started(&mut self, tcp: Option<nalgebra::Point3<f64>>) {
        self.samples.clear();
        self.tcp = tcp;
        self.verdict = None;
    }

    fn judge(&mut self) {
        let Some(tcp) = self.tcp else { return };
        let Some(label) = self.judge.object_at(&tcp) else {
            return;
        };
        let v = self.judge.judge(label, &self.samples);
        let object = self.judge.name(label).to_string();
        tracing::info!(success = v.success, %object, failures = ?v.failures, "simulated grasp judged");
        self.verdict = Some(operator::api::GraspVerdictJson {
            success: v.success,
            object,
            failures: v.failures,
        });
    }
}

fn spawn_map_worker(
    pipeline: &transport::PipelineConfig,
    rx: Receiver<MapRequest>,
    timeout: Duration,
    max_triangles: usize,
) -> anyhow::Result<()> {
    let pipeline = pipeline.clone();
    std::thread::Builder::new()
        .name("map-client".into())
        .spawn(move || {
            let client = transport::create_node(&pipeline.pipeline, "operator_map_client")
                .map_err(|e| e.to_string())
                .and_then(|node| {
                    MapClient::new(&node, &pipeline)
                        .map(|c| (node, c))
                        .map_err(|e| e.to_string())
                });
            let mut tris = Vec::new();
            for req in rx {
                let answer = match &client {
                    Ok((_node, c)) => c
                        .mesh(
                            MeshRequest {
                                segment_id: req.segment,
                                flags: 0,
                                reserved: [0; 2],
                            },
                            timeout,
                            &mut tris,
                        )
                        .map(|h| {
                            tris.truncate(max_triangles);
                            api::encode_mesh(&tris, h.status, h.map_generation)
                        })
                        .map_err(|e| e.to_string()),
                    Err(e) => Err(format!("fusion's mesh service could not be opened: {e}")),
                };
                let _ = req.reply.send(answer);
            }
        })?;
    Ok(())
}

/// The robot of `[robot] config`, its config and its collision model.
fn load_robot(
    config: &OperatorConfig,
) -> anyhow::Result<(
    robot_model::Robot,
    robot_model::RobotConfig,
    robot_model::CollisionModel,
)> {
    let robot_path = &config.robot.config;
    let (robot, robot_cfg) = robot_model::load_robot_config(robot_path, &[])
        .with_context(|| format!("loading the robot config {}", robot_path.display()))?;
    let collision = robot_cfg
        .collision_model(&robot, robot_path, &Default::default())
        .context("building the robot's collision model")?;
    Ok((robot, robot_cfg, collision))
}

fn run(config: &OperatorConfig) -> anyhow::Result<()> {
    let (robot, robot_cfg, collision) = load_robot(config)?;
    let world_from_base = config.robot.world_from_base.isometry();
    let flange = robot_cfg.hand_eye.parent_link.clone();
    let arm_joints: Vec<usize> = robot
        .chain(&flange, None)
        .context("the hand-eye parent link's chain")?
        .q_indices()
        .collect();
    let mut q = robot_cfg
        .home_configuration(&robot)
        .context("the robot config's home configuration")?;
    let mut q_measured = false;

    let rt = Runtime::from_env("operator").context("joining the pipeline")?;
    let pipeline = rt.config().config.clone();
    let segments_sub = rt.subscriber::<SegmentTable>("segments")?;
    let candidates_sub = rt.subscriber::<GraspCandidates>("grasp_candidates")?;
    let joints_sub = rt.subscriber::<JointState>("joint_states")?;
    let depth_sub = rt.subscriber::<DepthFrame>("depth")?;
    let commands_pub = rt.publisher::<OperatorCommand>("operator_commands")?;
    let state_pub = rt.publisher::<ProcedureState>("procedure_state")?;
    let health_cfg = transport::config::health_topic_config();
    let mut health: BTreeMap<String, Health> = BTreeMap::new();
    for p in pipeline.processes.iter().filter(|p| p.name != rt.name()) {
        let sub = transport::open_subscriber::<ProcessHealth>(
            rt.node(),
            &format!("health/{}", p.name),
            &pipeline.health_service_name(&p.name),
            &health_cfg,
        )
        .with_context(|| format!("subscribing to the health of {}", p.name))?;
        health.insert(p.name.clone(), Health { last: None, sub });
    }

    let shared = Arc::new(Shared::default());
    let (cmd_tx, cmd_rx) = mpsc::channel::<BackendRequest>();
    let (map_tx, map_rx) = mpsc::channel::<MapRequest>();
    spawn_map_worker(
        &pipeline,
        map_rx,
        Duration::from_millis(config.map.mesh_timeout_ms),
        config.map.max_triangles,
    )?;
    let mut executor = planner::PlannerExecutor::new(
        &pipeline,
        arm_joints,
        Duration::from_millis(config.execution.plan_timeout_ms),
        Duration::from_millis(config.execution.motion_margin_ms),
        config.execution.goal_tolerance_rad,
    )?;
    let mut procedure = Procedure::new(config.aoi.limits());
    let mut segments: Vec<SegmentInfo> = Vec::new();
    let mut candidates: Option<Box<GraspCandidates>> = None;
    // In simulation, executed grasps are judged against the scene camera ingest renders.
    let sim_scene = match operator::truth::simulated_scene(&config.simulation.camera_config) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(%e, "no grasp verdicts: the simulated scene cannot be read");
            None
        }
    };
    let mut sim_judge = sim_scene.as_ref().and_then(|scene| {
        match operator::truth::GraspJudge::new(&robot, scene, Default::default()) {
            Ok(judge) => {
                tracing::info!(scene = %scene.name, "executed grasps are judged against the simulated scene");
                Some(SimJudge {
                    judge,
                    samples: Vec::new(),
                    tcp: None,
                    verdict: None,
                })
            }
            Err(e) => {
                tracing::warn!(%e, "no grasp verdicts");
                None
            }
        }
    });
    let mut grid: Option<AreaGrid> = None;
    let mut exploration: Option<Exploration> = None;
    let mut next_command_id = 1u64;
    let mut depth_info = [0u64; 3];
    let ex = &config.exploration;
    let fan = RayFan {
        fov_rad: [ex.fov_deg[0].to_radians(), ex.fov_deg[1].to_radians()],
        rays: ex.gain_rays,
        max_range_m: ex.max_range_m,
    };
    let world = FrameId::truncating("world");
    let silent_after =
        Duration::from_millis((pipeline.pipeline.heartbeat_period_ms * 10).max(1000));
    let state_period = Duration::from_secs_f64(1.0 / config.server.state_hz);
    let depth_period = Duration::from_secs_f64(1.0 / config.server.depth_hz);
    let (mut next_status, mut next_depth, mut next_state_pub) =
        (Instant::now(), Instant::now(), Instant::now());
    let mut last_published: Option<String> = None;
    let mut selected_at = Instant::now();
    let candidates_timeout = Duration::from_millis(config.execution.candidates_timeout_ms);

    let handle = server::start(&config.server, shared.clone(), cmd_tx, map_tx)?;
    tracing::info!(
        addr = %handle.addr,
        token = !config.server.access_token.is_empty(),
        ui = %config.server.ui_dir.display(),
        "operator UI at http://{}/",
        handle.addr
    );

    let result = rt.run(
        &[&segments_sub, &candidates_sub, &joints_sub, &depth_sub],
        Some(Duration::from_millis(20)),
        |rt, _wake| {
            let now = Instant::now();
            let mut events: Vec<Event> = Vec::new();
            if let Some(s) = joints_sub.receive_latest()? {
                q_measured |= robot_view::update_from_joint_state(&robot, s.payload(), &mut q) > 0;
                if let Some(j) = sim_judge.as_mut()
                    && procedure.phase() == Phase::Executing
                    && j.samples.len() < SimJudge::MAX_SAMPLES
                {
                    j.samples.push(q.clone());
                }
            }
            // A verdict belongs to the grasp just executed: gone with the next command.
            if let Some(j) = sim_judge.as_mut()
                && !matches!(procedure.phase(), Phase::Executing | Phase::Done)
            {
                j.verdict = None;
            }
            if let Some(s) = segments_sub.receive_latest()? {
                segments = s.payload().entries().to_vec();
                events.push(Event::Segments(segments.iter().map(|s| s.id).collect()));
            }
            while let Some(s) = candidates_sub.receive()? {
                let c: GraspCandidates = *s.payload();
                events.push(Event::Candidates {
                    segment_id: c.segment_id,
                    count: c.ranked().len() as u32,
                });
                candidates = Some(Box::new(c));
            }
            if let Some(s) = depth_sub.receive_latest()? {
                let f = s.payload();
                if f.validate().is_ok() {
                    depth_info = [f.width as u64, f.height as u64, f.header.stamp_ns];
                    if procedure.phase() == Phase::Exploring
                        && let Some(g) = grid.as_mut()
                    {
                        let i = f.intrinsics;
                        g.integrate_depth(
                            &DepthView {
                                pixels: f.depth(),
                                width: f.width as usize,
                                height: f.height as usize,
                                scale_m: f.depth_scale_m,
                                intrinsics: [i.fx, i.fy, i.cx, i.cy],
                                world_from_camera: iso(&f.world_from_camera),
                            },
                            ex.depth_stride,
                            ex.max_range_m,
                        );
                    }
                    if now >= next_depth && shared.clients() > 0 {
                        next_depth = now + depth_period;
                        shared.set_depth(api::encode_depth(
                            f.depth(),
                            f.width as usize,
                            f.height as usize,
                            f.depth_scale_m,
                            f.header.stamp_ns,
                            config.server.depth_max_width as usize,
                        ));
                    }
                }
            }
            for h in health.values_mut() {
                if let Some(s) = h.sub.receive_latest()? {
                    h.last = Some((*s.payload(), now));
                }
            }
            for e in events.drain(..) {
                procedure.event(e);
            }

            // Commands from the UI and the command line.
            while let Ok(BackendRequest { request, reply }) = cmd_rx.try_recv() {
                let id = next_command_id;
                next_command_id += 1;
                let cmd = request.to_command(config.aoi.default_radius_m);
                let answer = match procedure.command(id, cmd) {
                    Ok(effects) => {
                        tracing::info!(id, command = cmd.verb(), ?cmd, "command accepted");
                        for effect in effects {
                            match effect {
                                Effect::Publish {
                                    kind,
                                    segment_id,
                                    aoi,
                                } => {
                                    commands_pub.publish_with(|m| {
                                        m.header.stamp_ns = shared_types::now_ns();
                                        m.header.frame_id = world;
                                        m.command_id = id;
                                        m.kind = kind as u32;
                                        m.segment_id = segment_id;
                                        m.aoi_center_m = aoi.map_or([0.0; 3], |a| a.center_m);
                                        m.aoi_radius_m = aoi.map_or(0.0, |a| a.radius_m);
                                    })?;
                                    if kind == OperatorCommandKind::SelectSegment {
                                        selected_at = now;
                                    }
                                    if kind == OperatorCommandKind::Reset {
                                        segments.clear();
                                        candidates = None;
                                        grid = None;
                                    }
                                }
                                Effect::StartExploration(aoi) => {
                                    let g = AreaGrid::new(&aoi, ex.grid_voxel_m);
                                    let arm = ViewArm {
                                        robot: &robot,
                                        collision: &collision,
                                        flange_link: &flange,
                                        flange_from_camera: robot_cfg.flange_from_camera(),
                                        world_from_base,
                                        ik: robot_cfg.ik.options(),
                                    };
                                    let started = Instant::now();
                                    match plan_views(&arm, &aoi, ex, &q) {
                                        Ok(set) if !set.views.is_empty() => {
                                            tracing::info!(
                                                feasible = set.views.len(),
                                                rejected = set.rejected.len(),
                                                order = ex.order.as_str(),
                                                ms = started.elapsed().as_millis() as u64,
                                                "view poses planned"
                                            );
                                            procedure.event(Event::ExplorationPlanned {
                                                total: set.views.len() as u32,
                                            });
                                            exploration = Some(
                                                Exploration::new(
                                                    set.views,
                                                    &g,
                                                    fan,
                                                    ex.min_gain_fraction,
                                                    Duration::from_millis(ex.settle_ms),
                                                )
                                                .with_order(ex.order)
                                                .with_min_views(ex.min_views),
                                            );
                                        }
                                        Ok(set) => {
                                            let why = set
                                                .rejected
                                                .first()
                                                .map_or("no view sampled".into(), |r| r.reason.clone());
                                            procedure.event(Event::ExplorationFailed(format!(
                                                "no feasible view pose ({why})"
                                            )));
                                        }
                                        Err(e) => {
                                            procedure.event(Event::ExplorationFailed(e.to_string()));
                                        }
                                    }
                                    grid = Some(g);
                                }
                                Effect::StopMotion => {
                                    executor.stop();
                                    exploration = None;
                                }
                                Effect::StartExecution { segment_id, rank } => {
                                    let tcp = start_grasp(
                                        &mut executor,
                                        &mut procedure,
                                        candidates.as_deref(),
                                        segment_id,
                                        rank,
                                    );
                                    if let Some(j) = sim_judge.as_mut() {
                                        j.started(tcp);
                                    }
                                }
                            }
                        }
                        CommandReply {
                            accepted: true,
                            command_id: id,
                            phase: procedure.phase(),
                            message: procedure.detail().to_string(),
                        }
                    }
                    Err(refusal) => {
                        tracing::warn!(id, %refusal, "command refused");
                        CommandReply {
                            accepted: false,
                            command_id: id,
                            phase: procedure.phase(),
                            message: refusal.to_string(),
                        }
                    }
                };
                let _ = reply.send(answer);
            }

            // Motion. A faulted arm driver (drive fault, lost heartbeat: it latches a quick
            // stop and refuses trajectories) ends the motion at once, with its reason, instead
            // of after the trajectory's duration and margin.
            let arm_fault = health
                .get(&config.execution.arm_process)
                .and_then(|h| h.last.as_ref())
                .filter(|(m, _)| matches!(m.state(), Ok(HealthState::Faulted)))
                .map(|(m, _)| m.detail.as_str().to_string());
            if let Some(why) = &arm_fault
                && procedure.phase().arm_moving()
            {
                executor.stop();
                exploration = None;
                let why = format!("the arm driver is faulted: {why}");
                if procedure.phase() == Phase::Exploring {
                    procedure.event(Event::ExplorationFailed(why));
                } else {
                    procedure.event(Event::ExecutionFailed(why));
                }
            }
            let arm_q = q_measured.then_some(q.as_slice());
            if procedure.phase() == Phase::Exploring
                && let (Some(e), Some(g)) = (exploration.as_mut(), grid.as_mut())
            {
                for ev in e.step(now, g, &mut executor, arm_q) {
                    procedure.event(ev);
                }
            }
            if procedure.phase() == Phase::Executing {
                match executor.poll(now, arm_q) {
                    MotionStatus::Succeeded => {
                        executor.stop();
                        procedure.event(Event::ExecutionFinished);
                        if let Some(j) = sim_judge.as_mut() {
                            j.judge();
                        }
                    }
                    MotionStatus::Refused(why) => {
                        executor.stop();
                        tracing::warn!(%why, "the planner refused the grasp");
                        if let Some(Effect::StartExecution { segment_id, rank }) =
                            procedure.plan_refused(&why, config.execution.max_plan_attempts)
                        {
                            tracing::info!(segment_id, rank, "falling back to the next candidate");
                            let tcp = start_grasp(
                                &mut executor,
                                &mut procedure,
                                candidates.as_deref(),
                                segment_id,
                                rank,
                            );
                            if let Some(j) = sim_judge.as_mut() {
                                j.started(tcp);
                            }
                        }
                    }
                    MotionStatus::Failed(why) => {
                        executor.stop();
                        procedure.event(Event::ExecutionFailed(why));
                    }
                    _ => {}
                }
            }
            if procedure.phase() == Phase::Selected && now.duration_since(selected_at) > candidates_timeout {
                procedure.event(Event::CandidatesTimedOut(format!(
                    "grasp detection did not answer within {:.0} s (see its health)",
                    candidates_timeout.as_secs_f64()
                )));
            }
            if procedure.phase() != Phase::Exploring {
                exploration = None;
            }

            // Publish the state on change and once a second.
            let unknown = grid.as_ref().map_or(1.0, AreaGrid::unknown_fraction);
            let snapshot = format!("{:?}", procedure.snapshot());
            if last_published.as_deref() != Some(snapshot.as_str()) || now >= next_state_pub {
                next_state_pub = now + Duration::from_secs(1);
                state_pub.publish_with(|m| {
                    procedure.fill_message(m, unknown);
                    m.header.stamp_ns = shared_types::now_ns();
                    m.header.frame_id = world;
                })?;
                if last_published.as_deref() != Some(snapshot.as_str()) {
                    tracing::info!(phase = %procedure.phase(), detail = procedure.detail(), "procedure state");
                }
                last_published = Some(snapshot);
                next_status = now; // the UI sees the change at once
            }

            if now >= next_status {
                next_status = now + state_period;
                let report = StatusReport {
                    procedure: procedure.snapshot(),
                    segments: segments
                        .iter()
                        .map(|s| SegmentJson {
                            id: s.id,
                            voxels: s.voxel_count,
                            bbox_min: s.bbox_min_m,
                            bbox_max: s.bbox_max_m,
                            centroid: s.centroid_m,
                            confidence: s.mean_confidence,
                        })
                        .collect(),
                    candidates: candidates
                        .as_ref()
                        .filter(|c| Some(c.segment_id) == procedure.selected())
                        .map(|c| CandidatesJson {
                            segment: c.segment_id,
                            sampled: c.sampled,
                            rejected: [c.rejected_ik, c.rejected_collision, c.rejected_limits],
                            grasps: c
                                .ranked()
                                .iter()
                                .map(|g| {
                                    let w = world_from_base * iso(&g.base_from_grasp);
                                    let t = w.translation.vector;
                                    let rot = world_from_base.rotation;
                                    GraspJson {
                                        rank: g.rank,
                                        position: [t.x, t.y, t.z],
                                        orientation: quat(&w.rotation),
                                        approach: (rot * Vector3::from(g.approach)).into(),
                                        closing: (rot * Vector3::from(g.closing)).into(),
                                        width: g.width_m,
                                        score: g.q_grasp,
                                    }
                                })
                                .collect(),
                        }),
                    health: health
                        .iter()
                        .map(|(name, h)| match &h.last {
                            Some((m, at)) => {
                                let age = now.duration_since(*at);
                                HealthJson {
                                    name: name.clone(),
                                    state: if age > silent_after {
                                        "silent".into()
                                    } else {
                                        health_state_name(m.state()).into()
                                    },
                                    detail: m.detail.as_str().to_string(),
                                    age_ms: Some(age.as_millis() as u64),
                                    errors: m.error_count,
                                    dropped: m.dropped_samples,
                                }
                            }
                            None => HealthJson {
                                name: name.clone(),
                                state: "unknown".into(),
                                detail: "no heartbeat seen".into(),
                                age_ms: None,
                                errors: 0,
                                dropped: 0,
                            },
                        })
                        .chain(std::iter::once(HealthJson {
                            name: rt.name().to_string(),
                            state: health_state_name(Ok(rt.state())).into(),
                            detail: String::new(),
                            age_ms: Some(0),
                            errors: 0,
                            dropped: 0,
                        }))
                        .collect(),
                    robot: robot_view::link_shapes(&robot, &q, &world_from_base).unwrap_or_default(),
                    views: exploration
                        .as_ref()
                        .map(|e| {
                            e.views()
                                .iter()
                                .enumerate()
                                .map(|(i, v)| ViewJson {
                                    position: v.world_from_camera.translation.vector.into(),
                                    orientation: quat(&v.world_from_camera.rotation),
                                    visited: e.visited()[i],
                                    current: e.current() == Some(i),
                                })
                                .collect()
                        })
                        .unwrap_or_default(),
                    unknown_fraction: unknown,
                    aoi_radius: [
                        config.aoi.default_radius_m,
                        config.aoi.min_radius_m,
                        config.aoi.max_radius_m,
                    ],
                    depth: depth_info,
                    grasp_verdict: sim_judge.as_ref().and_then(|j| j.verdict.clone()),
                };
                match serde_json::to_string(&report) {
                    Ok(json) => shared.set_status(json),
                    Err(e) => tracing::warn!(%e, "status not serialisable"),
                }
            }
            Ok::<Flow, anyhow::Error>(Flow::Continue)
        },
    );
    handle.shutdown();
    result?;
    tracing::info!("terminated in order");
    Ok(())
}
