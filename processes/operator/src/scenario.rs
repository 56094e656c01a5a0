//! `operator scenario`: the whole pipeline under the supervisor on one simulated scene, the
//! operator's two interactions scripted, the grasp judged against the scene's ground truth.
//!
//! 1. A private copy of `config/` in a temporary folder, with the scene put into
//!    camera ingest's config, a pipeline name, service prefix and iceoryx2 prefix of its own
//!    (no collision with another pipeline on the machine) and a free port for the operator.
//! 2. `supervisor run` on that copy (the binaries beside this one; the supervisor builds
//!    missing ones with the same profile), recording to MCAP under `recordings/`.
//! 3. Interaction 1: the area of interest at the target object's true centre; exploration
//!    runs until the procedure is `segmented`.
//! 4. The scripted click: the map segment with most surface points on the target object
//!    (fusion's points service; a segment counts when at least half its points are within
//!    1 cm of the object's true surface).
//! 5. Interaction 2: select it, wait for the ranked grasps, execute the best (the operator
//!    falls back to the next when planning fails); the arm's joint states are recorded.
//! 6. The verdict of [`operator::truth::GraspJudge`] on the recorded joint states.
//!
//! Stage times (`stage_ms`): `explore` from the area command to `segmented`; `segment` the
//! scripted click (finding the target's segment in the map); `detect` from the selection to
//! ranked candidates; `plan` from the execute command to the arm's first motion (planning,
//! fallbacks included); `execute` from the first motion to `done`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use camera_ingest::Scene;
use nalgebra::Point3;
use operator::api::{CommandReply, CommandRequest};
use operator::client;
use operator::truth::{GraspJudge, JudgeParams, Verdict};
use shared_types::JointState;
use shared_types::map_service::{PointsRequest, SurfacePoint};
use transport::service::MapClient;

/// What one scenario run found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Outcome {
    /// The procedure reached `done` and the judge found the grasp holding the target.
    pub success: bool,
    /// Scene file.
    pub scene: String,
    /// Target object (instance name).
    pub target: String,
    /// View poses reached during exploration.
    pub views: u32,
    /// The map segment the scripted click chose.
    pub segment: Option<u32>,
    /// Share of that segment's map normals pointing out of the true object.
    pub normals_outward: Option<f64>,
    /// Stage durations, ms.
    pub stage_ms: StageMs,
    /// The procedure's last phase and detail.
    pub phase: String,
    /// See `phase`.
    pub detail: String,
    /// The ground-truth judgement (absent when nothing was executed).
    pub verdict: Option<Verdict>,
    /// Drive stops latched while the pipeline started, cleared with `reset` before the
    /// mission (see `wait_healthy`).
    pub arm_resets: u32,
    /// How far the measured TCP ended, with the fingers closed, from where the executed
    /// candidate put it, mm (tracking and planning error; absent when nothing was executed).
    pub tcp_error_mm: Option<f64>,
    /// The MCAP recording of the run (folder).
    pub recordings: String,
    /// The run's pipeline name (its recordings are `<recordings>/<pipeline>_*.mcap`).
    pub pipeline: String,
    /// What Foxglove will show of the run's recording (checked after the pipeline stopped).
    pub recording: Option<RecordingCheck>,
}

/// The Foxglove channels of a run's recording, counted by `recorder info --json` once the
/// recorder has closed its files: the map (point clouds), the segments and the grasps
/// (scene updates), the executed grasp.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordingCheck {
    /// The run's MCAP files.
    pub files: Vec<String>,
    /// `foxglove.PointCloud` messages of the map.
    pub map_clouds: u64,
    /// `foxglove.SceneUpdate` messages of the segment table.
    pub segment_scenes: u64,
    /// `foxglove.SceneUpdate` messages of the ranked grasps.
    pub grasp_scenes: u64,
    /// `foxglove.SceneUpdate` messages of the executed grasp.
    pub chosen_grasps: u64,
    /// The map, the segments and (when a grasp was executed) the chosen grasp are there.
    pub foxglove_ok: bool,
    /// Why the check could not be made, if it could not.
    pub error: Option<String>,
}

/// See [`Outcome::stage_ms`].
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageMs {
    pub explore: Option<f64>,
    pub segment: Option<f64>,
    pub detect: Option<f64>,
    pub plan: Option<f64>,
    pub execute: Option<f64>,
}

/// How a scenario runs.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The repository's `config/` folder (copied).
    pub config_dir: PathBuf,
    /// Where the recorder writes.
    pub recordings: PathBuf,
    /// Radius of the area of interest, m.
    pub aoi_radius_m: f64,
    /// Longest wait for each stage, s.
    pub stage_timeout_s: u64,
    /// Keep the temporary folder (configs, pipeline log, grasp detection's selection dumps
    /// in `selections/`) afterwards.
    pub keep: bool,
    /// Time between the pipeline coming up and interaction 1, s: the map integrates the
    /// home view meanwhile, as while an operator looks at the scene before marking the area.
    pub warmup_s: f64,
}

/// The supervisor of a scenario; stopped (SIGTERM, then SIGKILL) when dropped.
pub(crate) struct Pipeline {
    child: Child,
    dir: PathBuf,
    keep: bool,
    /// Files the instance leaves on purpose (fusion's crash-surviving map pool in
    /// /dev/shm), removed once the pipeline has stopped.
    residue: Vec<PathBuf>,
}

impl Pipeline {
    /// The supervisor's pid.
    pub(crate) fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// The supervisor's exit status once it has ended (it stops the pipeline when a
    /// critical process fails for good).
    pub(crate) fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        // An ended supervisor was reaped: its pid may belong to another process by now.
        if self.exited().is_none() {
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            match self.child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                _ => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    break;
                }
            }
        }
        for f in &self.residue {
            let _ = std::fs::remove_file(f);
        }
        if self.keep {
            eprintln!("configs and pipeline log kept in {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn copy_dir(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let dst = to.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_dir(&e.path(), &dst)?;
        } else {
            std::fs::copy(e.path(), dst)?;
        }
    }
    Ok(())
}

/// Rewrites the TOML file `path` with `edit` applied to its table.
pub(crate) fn patch_toml(path: &Path, edit: impl FnOnce(&mut toml::Table)) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut t: toml::Table = text
        .parse()
        .with_context(|| format!("parsing {}", path.display()))?;
    edit(&mut t);
    std::fs::write(path, toml::to_string(&t)?)
        .with_context(|| format!("writing {}", path.display()))
}

pub(crate) fn section<'a>(t: &'a mut toml::Table, key: &str) -> &'a mut toml::Table {
    t.entry(key.to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .expect("a table")
}

pub(crate) fn interrupted() -> anyhow::Result<()> {
    if transport::shutdown_requested() {
        bail!("interrupted (SIGINT/SIGTERM): stopping the pipeline");
    }
    Ok(())
}

fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// The supervisor binary beside this one, built with the same profile when missing.
fn supervisor_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating this binary")?;
    let dir = exe.parent().context("this binary's folder")?;
    let sup = dir.join("supervisor");
    if sup.is_file() {
        return Ok(sup);
    }
    let profile = match dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") => "dev".to_string(),
        Some(p) => p.to_string(),
        None => bail!("cannot tell the build profile of {}", exe.display()),
    };
    eprintln!("scenario: building the supervisor: cargo build --profile {profile} -p supervisor");
    let ok = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["build", "--profile", &profile, "-p", "supervisor"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .status()
        .context("running cargo")?;
    if !ok.success() || !sup.is_file() {
        bail!(
            "building the supervisor failed; build it with `cargo build --profile {profile} -p supervisor`"
        );
    }
    Ok(sup)
}

pub(crate) fn status(addr: std::net::SocketAddr) -> anyhow::Result<serde_json::Value> {
    let a = client::request(
        addr,
        "GET",
        "/api/status",
        None,
        None,
        Duration::from_secs(5),
    )?;
    if a.status != 200 {
        bail!("status answered {}", a.status);
    }
    Ok(serde_json::from_slice(&a.body)?)
}

pub(crate) fn command(
    addr: std::net::SocketAddr,
    req: &CommandRequest,
) -> anyhow::Result<CommandReply> {
    let reply = client::command(addr, req, None, Duration::from_secs(10))?;
    if !reply.accepted {
        bail!("the operator refused: {}", reply.message);
    }
    Ok(reply)
}

pub(crate) fn phase_of(v: &serde_json::Value) -> (String, String) {
    let p = &v["procedure"];
    (
        p["phase"].as_str().unwrap_or("?").to_string(),
        p["detail"].as_str().unwrap_or("").to_string(),
    )
}

/// The target's centre: the mean of its primitives' positions (world frame; a capsule
/// chain's position is the mean of its points).
pub(crate) fn target_centre(scene: &Scene, label: u16) -> [f64; 3] {
    let ps: Vec<_> = scene
        .primitives
        .iter()
        .filter(|p| p.label == label)
        .map(|p| match &p.shape {
            camera_ingest::scene::Shape::CapsuleChain { points_m, .. } if !points_m.is_empty() => {
                let m = points_m
                    .iter()
                    .map(|q| nalgebra::Vector3::new(q[0], q[1], q[2]))
                    .sum::<nalgebra::Vector3<f64>>()
                    / points_m.len() as f64;
                p.world_from_object * nalgebra::Point3::from(m)
            }
            _ => nalgebra::Point3::from(p.world_from_object.translation.vector),
        }
        .coords)
        .collect();
    let c = ps.iter().sum::<nalgebra::Vector3<f64>>() / ps.len().max(1) as f64;
    [c.x, c.y, c.z]
}

/// What [`start_instance`] sets up.
pub(crate) struct InstanceOptions<'a> {
    /// `scenario` or `soak`: names the temporary folder, the pipeline and log lines.
    pub kind: &'a str,
    /// The repository's `config/` folder (copied).
    pub config_dir: &'a Path,
    /// The scene camera ingest renders.
    pub scene: &'a Path,
    /// Where the recorder writes.
    pub recordings: &'a Path,
    /// Keep the temporary folder afterwards.
    pub keep: bool,
    /// Further edits of the copied config folder before the pipeline starts.
    pub patch: &'a dyn Fn(&Path) -> anyhow::Result<()>,
}

/// A private pipeline instance under its own supervisor; stopped when dropped.
pub(crate) struct Instance {
    /// The copied config folder.
    pub cfg: PathBuf,
    /// The temporary folder (configs, pipeline log).
    pub dir: PathBuf,
    /// The instance's tag: service prefix, iceoryx2 prefix (`<tag>_`), pipeline name suffix.
    pub tag: String,
    /// The operator's HTTP API.
    pub addr: std::net::SocketAddr,
    /// The supervisor's output.
    pub log: PathBuf,
    /// The recordings folder (absolute).
    pub recordings: PathBuf,
    /// The supervisor; stops the pipeline when dropped.
    pub pipeline: Pipeline,
}

/// A private copy of `config/` in a temporary folder, with the scene put into camera
/// ingest's config, a pipeline name, service prefix and iceoryx2 prefix of its own and a
/// free port for the operator; then `supervisor run` on it.
pub(crate) fn start_instance(o: &InstanceOptions<'_>) -> anyhow::Result<Instance> {
    let kind = o.kind;
    let tag = format!(
        "{}{}x{}",
        &kind[..2],
        std::process::id(),
        shared_types::now_ns() % 1_000_000
    );
    let dir = std::env::temp_dir().join(format!("rescue-grasp-{kind}-{tag}"));
    let cfg = dir.join("config");
    copy_dir(o.config_dir, &cfg)
        .with_context(|| format!("copying {} to {}", o.config_dir.display(), cfg.display()))?;
    let scene_abs = std::fs::canonicalize(o.scene)
        .with_context(|| format!("the scene {}", o.scene.display()))?;
    let name = format!("{kind}-{tag}");
    patch_toml(&cfg.join("pipeline.toml"), |t| {
        let p = section(t, "pipeline");
        p.insert("name".into(), toml::Value::String(name.clone()));
        p.insert("service_prefix".into(), toml::Value::String(tag.clone()));
        p.insert("iox_prefix".into(), toml::Value::String(format!("{tag}_")));
    })?;
    patch_toml(&cfg.join("camera_ingest.toml"), |t| {
        section(t, "sim").insert(
            "scene".into(),
            toml::Value::String(scene_abs.display().to_string()),
        );
    })?;
    let port = free_port()?;
    let ui = Path::new(env!("CARGO_MANIFEST_DIR")).join("ui/dist");
    patch_toml(&cfg.join("operator.toml"), |t| {
        let srv = section(t, "server");
        srv.insert("port".into(), toml::Value::Integer(i64::from(port)));
        srv.insert(
            "ui_dir".into(),
            toml::Value::String(ui.display().to_string()),
        );
    })?;
    (o.patch)(&cfg)?;
    std::fs::create_dir_all(o.recordings)?;
    let recordings = std::fs::canonicalize(o.recordings)?;

    // Fusion's map pool of this instance (see fusion's `pool_path`), unless the copied
    // fusion.toml names another one.
    let fusion_pool = std::fs::read_to_string(cfg.join("fusion.toml"))
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| {
            t.get("persistence")
                .and_then(|p| p.get("path"))
                .and_then(|p| p.as_str())
                .map(PathBuf::from)
        })
        .unwrap_or_else(|| PathBuf::from(format!("/dev/shm/rescue-grasp-fusion-{name}.pool")));

    let sup = supervisor_binary()?;
    let log = dir.join("pipeline.log");
    let out = std::fs::File::create(&log)?;
    let child = Command::new(&sup)
        .arg("run")
        .arg("--config")
        .arg(cfg.join("pipeline.toml"))
        .arg("--recordings")
        .arg(&recordings)
        .current_dir(&dir)
        .stdin(Stdio::null())
        .stdout(out.try_clone()?)
        .stderr(out)
        .spawn()
        .with_context(|| format!("starting {}", sup.display()))?;
    let pipeline = Pipeline {
        child,
        dir: dir.clone(),
        keep: o.keep,
        residue: vec![fusion_pool],
    };
    eprintln!(
        "{kind}: pipeline `{name}` starting (log {}), operator UI on http://127.0.0.1:{port}/",
        log.display()
    );
    Ok(Instance {
        cfg,
        dir,
        tag,
        addr: std::net::SocketAddr::from(([127, 0, 0, 1], port)),
        log,
        recordings,
        pipeline,
    })
}

/// Waits until every process reports `running` to the operator (a first build of the
/// process binaries can take minutes: progress is shown as long as the supervisor lives).
/// A drive stop the arm driver latched while the pipeline started (its heartbeat watch on a
/// busy machine) is what an operator clears with `reset`: so does this, twice at most, 5 s
/// apart, and says so. Returns the resets sent.
pub(crate) fn wait_healthy(inst: &mut Instance, stage: Duration) -> anyhow::Result<u32> {
    const MAX_RESETS: u32 = 2;
    let (addr, log) = (inst.addr, inst.log.clone());
    let started = Instant::now();
    let mut next_note = started + Duration::from_secs(15);
    let mut api_up: Option<Instant> = None;
    let (mut resets, mut last_reset) = (0u32, None::<Instant>);
    loop {
        interrupted()?;
        if let Some(st) = inst.pipeline.exited() {
            bail!(
                "the supervisor ended ({st}) before the pipeline came up; see {}",
                log.display()
            );
        }
        if let Ok(v) = status(addr) {
            let up = *api_up.get_or_insert_with(Instant::now);
            let health = v["health"].as_array().cloned().unwrap_or_default();
            if health.len() >= 8 && health.iter().all(|p| p["state"] == "running") {
                break;
            }
            let arm_faulted = health
                .iter()
                .find(|p| p["name"] == "arm_driver" && p["state"] == "faulted");
            if let Some(arm) = arm_faulted
                && resets < MAX_RESETS
                && v["procedure"]["phase"] == "idle"
                && last_reset.is_none_or(|t| t.elapsed() > Duration::from_secs(5))
            {
                resets += 1;
                last_reset = Some(Instant::now());
                eprintln!(
                    "{}: WARNING: the arm driver is faulted at start ({}): reset {resets} of {MAX_RESETS}",
                    inst.tag, arm["detail"]
                );
                command(addr, &CommandRequest::Reset)?;
            }
            if up.elapsed() > stage {
                let bad: Vec<String> = health
                    .iter()
                    .filter(|p| p["state"] != "running")
                    .map(|p| format!("{} {} ({})", p["name"], p["state"], p["detail"]))
                    .collect();
                bail!(
                    "the pipeline is not healthy {} s after start ({resets} arm resets): {}; see {}",
                    stage.as_secs(),
                    bad.join("; "),
                    log.display()
                );
            }
        }
        if Instant::now() > started + Duration::from_secs(1800) {
            bail!(
                "the pipeline did not come up in 30 min; see {}",
                log.display()
            );
        }
        if Instant::now() > next_note {
            next_note = Instant::now() + Duration::from_secs(15);
            eprintln!(
                "{}: waiting for the pipeline ({:.0} s; building binaries on first use)",
                inst.tag,
                started.elapsed().as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    eprintln!(
        "{}: pipeline up in {:.1} s",
        inst.tag,
        started.elapsed().as_secs_f64()
    );
    Ok(resets)
}

/// Runs one scenario (see the module docs).
pub fn run(scene_path: &Path, target: &str, s: &Settings) -> anyhow::Result<Outcome> {
    // The pipeline (and with it the recorder, which then closes its files) has stopped when
    // `run_pipeline` returns.
    let mut outcome = run_pipeline(scene_path, target, s)?;
    let executed = outcome.stage_ms.execute.is_some();
    outcome.recording = Some(check_recording(
        Path::new(&outcome.recordings),
        &outcome.pipeline,
        executed,
    ));
    Ok(outcome)
}

/// [`RecordingCheck`] of the files `<dir>/<pipeline>_*.mcap`.
fn check_recording(dir: &Path, pipeline: &str, executed: bool) -> RecordingCheck {
    let mut c = RecordingCheck::default();
    let recorder = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("recorder")));
    let Some(recorder) = recorder.filter(|r| r.is_file()) else {
        c.error = Some("no recorder binary beside this one".into());
        return c;
    };
    let prefix = format!("{pipeline}_");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().is_some_and(|x| x == "mcap")
                        && p.file_name()
                            .and_then(|n| n.to_str())
                            .is_some_and(|n| n.starts_with(&prefix))
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    for f in &files {
        c.files.push(f.display().to_string());
        let out = Command::new(&recorder)
            .arg("info")
            .arg("--json")
            .arg(f)
            .output();
        let info: serde_json::Value = match out {
            Ok(o) if o.status.success() => {
                serde_json::from_slice(&o.stdout).unwrap_or(serde_json::Value::Null)
            }
            Ok(o) => {
                c.error = Some(format!(
                    "recorder info {}: {}",
                    f.display(),
                    String::from_utf8_lossy(&o.stderr).trim()
                ));
                continue;
            }
            Err(e) => {
                c.error = Some(format!("running {}: {e}", recorder.display()));
                continue;
            }
        };
        let count = |topic: &str| info["per_topic_counts"][topic].as_u64().unwrap_or(0);
        c.map_clouds += count("/map_blocks/points");
        c.segment_scenes += count("/segments/scene");
        c.grasp_scenes += count("/grasp_candidates/scene");
        c.chosen_grasps += count("/grasp_candidates/chosen");
    }
    if files.is_empty() {
        c.error = Some(format!("no {prefix}*.mcap in {}", dir.display()));
    }
    c.foxglove_ok = c.map_clouds > 0
        && c.segment_scenes > 0
        && (!executed || (c.grasp_scenes > 0 && c.chosen_grasps > 0));
    c
}

/// The scenario on a pipeline of its own, stopped when this returns.
fn run_pipeline(scene_path: &Path, target: &str, s: &Settings) -> anyhow::Result<Outcome> {
    // Ctrl-C or SIGTERM ends the waits below; the pipeline is stopped on the way out.
    transport::install_signal_handling();
    let scene = Scene::load(scene_path)
        .with_context(|| format!("loading the scene {}", scene_path.display()))?;
    let names: Vec<&str> = scene
        .instances
        .iter()
        .filter(|i| !i.support)
        .map(|i| i.name.as_str())
        .collect();
    let label = scene.label_of(target).with_context(|| {
        format!(
            "{}: no object `{target}` (objects: {})",
            scene_path.display(),
            names.join(", ")
        )
    })?;
    let robot_cfg_path = s.config_dir.join("robots/rescue_arm.toml");
    let (robot, robot_cfg) = robot_model::load_robot_config(&robot_cfg_path, &[])
        .with_context(|| format!("loading {}", robot_cfg_path.display()))?;
    let judge = GraspJudge::new(&robot, &scene, JudgeParams::default())
        .map_err(|e| anyhow::anyhow!("setting up the grasp judge: {e}"))?;

    // 1.-2. The private configuration and the pipeline.
    let mut inst = start_instance(&InstanceOptions {
        kind: "scenario",
        config_dir: &s.config_dir,
        scene: scene_path,
        recordings: &s.recordings,
        keep: s.keep,
        // A kept run also keeps what grasp detection received for each selection, for
        // `grasp_detection select --input` (see its `dump` module).
        patch: &|cfg: &Path| {
            if !s.keep {
                return Ok(());
            }
            let dumps = cfg.parent().unwrap_or(cfg).join("selections");
            patch_toml(&cfg.join("grasp_detection.toml"), |t| {
                section(t, "process").insert(
                    "dump_dir".into(),
                    toml::Value::String(dumps.display().to_string()),
                );
            })
        },
    })?;
    let (cfg, addr) = (inst.cfg.clone(), inst.addr);
    let recordings = inst.recordings.clone();
    let stage = Duration::from_secs(s.stage_timeout_s);
    let mut outcome = Outcome {
        success: false,
        scene: scene_path.display().to_string(),
        target: target.to_string(),
        views: 0,
        segment: None,
        normals_outward: None,
        stage_ms: StageMs::default(),
        phase: String::new(),
        detail: String::new(),
        verdict: None,
        tcp_error_mm: None,
        arm_resets: 0,
        recordings: recordings.display().to_string(),
        pipeline: format!("scenario-{}", inst.tag),
        recording: None,
    };
    outcome.arm_resets = wait_healthy(&mut inst, stage)?;

    let pipeline_cfg = transport::LoadedConfig::load(&cfg.join("pipeline.toml"))?;
    let node = transport::create_node(
        &pipeline_cfg.config.pipeline,
        &format!("scenario-{}", std::process::id()),
    )?;
    let map = MapClient::new(&node, &pipeline_cfg.config)?;
    let joint_states = crate::soak::subscriber::<JointState>(&node, &pipeline_cfg, "joint_states")?;
    let base_from_world = scene.world_from_base.inverse();

    let wait_phase =
        |want: &[&str], what: &str| -> anyhow::Result<(String, String, serde_json::Value)> {
            let t0 = Instant::now();
            loop {
                let v = status(addr)?;
                let (ph, detail) = phase_of(&v);
                interrupted()?;
                if want.contains(&ph.as_str()) || ph == "failed" {
                    return Ok((ph, detail, v));
                }
                if t0.elapsed() > stage {
                    bail!(
                        "{what}: still `{ph}` ({detail}) after {} s",
                        stage.as_secs()
                    );
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        };
    let finish = |mut o: Outcome, v: &serde_json::Value| {
        let (ph, detail) = phase_of(v);
        o.phase = ph;
        o.detail = detail;
        o.views = v["procedure"]["views_done"].as_u64().unwrap_or(0) as u32;
        o
    };

    let until = Instant::now() + Duration::from_secs_f64(s.warmup_s);
    while Instant::now() < until {
        interrupted()?;
        std::thread::sleep(Duration::from_millis(100));
    }

    // 3. Interaction 1.
    let centre = target_centre(&scene, label);
    let t0 = Instant::now();
    command(
        addr,
        &CommandRequest::Aoi {
            center: centre,
            radius: Some(s.aoi_radius_m),
        },
    )?;
    eprintln!(
        "scenario: area of interest at [{:.3}, {:.3}, {:.3}] r {:.2} m: exploring",
        centre[0], centre[1], centre[2], s.aoi_radius_m
    );
    let (ph, _, v) = wait_phase(&["segmented"], "exploration")?;
    outcome.stage_ms.explore = Some(t0.elapsed().as_secs_f64() * 1e3);
    if ph == "failed" {
        return Ok(finish(outcome, &v));
    }

    // 4. The scripted click.
    let t0 = Instant::now();
    let mut best: Option<(u32, usize, f64)> = None;
    let mut pts: Vec<SurfacePoint> = Vec::new();
    for seg in v["segments"].as_array().into_iter().flatten() {
        let Some(id) = seg["id"].as_u64().map(|i| i as u32) else {
            continue;
        };
        let req = PointsRequest {
            segment_id: id,
            flags: 0,
            scene_radius_m: 0.0,
            reserved: 0,
        };
        if map.points(req, Duration::from_secs(3), &mut pts).is_err() || pts.is_empty() {
            continue;
        }
        let on = pts
            .iter()
            .filter(|p| {
                let [x, y, z] = p.position_m.map(f64::from);
                judge
                    .distance_to(label, &(base_from_world * Point3::new(x, y, z)))
                    .abs()
                    <= 0.01
            })
            .count();
        if 2 * on >= pts.len() && best.is_none_or(|(_, n, _)| on > n) {
            // How many of the map's normals point out of the true object (a check of the
            // map, printed with the choice).
            let agree = pts
                .iter()
                .filter(|p| {
                    let [x, y, z] = p.position_m.map(f64::from);
                    let [nx, ny, nz] = p.normal.map(f64::from);
                    let q = base_from_world * Point3::new(x, y, z);
                    let n = base_from_world.rotation * nalgebra::Vector3::new(nx, ny, nz);
                    judge.normal(label, &q).dot(&n) > 0.0
                })
                .count();
            best = Some((id, on, agree as f64 / pts.len() as f64));
        }
    }
    outcome.stage_ms.segment = Some(t0.elapsed().as_secs_f64() * 1e3);
    let Some((segment, on, agree)) = best else {
        outcome.detail = format!("no map segment lies on `{target}`");
        outcome.phase = "segmented".into();
        return Ok(outcome);
    };
    outcome.segment = Some(segment);
    eprintln!(
        "scenario: `{target}` is segment {segment} ({on} surface points on it, {:.0} % of its \
         map normals point out of the true object)",
        agree * 100.0
    );
    outcome.normals_outward = Some(agree);

    // 5. Interaction 2.
    let t0 = Instant::now();
    command(addr, &CommandRequest::Select { segment })?;
    let (ph, _, v) = wait_phase(&["candidates_ready"], "grasp detection")?;
    outcome.stage_ms.detect = Some(t0.elapsed().as_secs_f64() * 1e3);
    if ph == "failed" || v["procedure"]["candidate_count"].as_u64() == Some(0) {
        return Ok(finish(outcome, &v));
    }
    while joint_states.receive()?.is_some() {}
    let mut samples: Vec<Vec<f64>> = Vec::new();
    let mut q = robot_cfg
        .home_configuration(&robot)
        .context("the robot's home configuration")?;
    let t0 = Instant::now();
    command(addr, &CommandRequest::Execute { rank: 0 })?;
    let mut moved_at: Option<Instant> = None;
    let mut next_poll = Instant::now();
    let v = loop {
        while let Some(js) = joint_states.receive()? {
            let js = js.payload();
            let n = (js.joint_count as usize).min(shared_types::MAX_JOINTS);
            let named = js.names[..n].iter().map(|m| m.as_str()).zip(js.position);
            if robot.set_named_positions(named, &mut q).is_ok() {
                if moved_at.is_none()
                    && samples.first().is_some_and(|f: &Vec<f64>| {
                        f.iter().zip(&q).any(|(a, b)| (a - b).abs() > 1e-3)
                    })
                {
                    moved_at = Some(Instant::now());
                }
                samples.push(q.clone());
            }
        }
        interrupted()?;
        if Instant::now() >= next_poll {
            next_poll = Instant::now() + Duration::from_millis(200);
            let v = status(addr)?;
            let (ph, detail) = phase_of(&v);
            if ph == "done" || ph == "failed" {
                break v;
            }
            if t0.elapsed() > stage {
                bail!(
                    "execution: still `{ph}` ({detail}) after {} s",
                    stage.as_secs()
                );
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let end = Instant::now();
    if let Some(m) = moved_at {
        outcome.stage_ms.plan = Some((m - t0).as_secs_f64() * 1e3);
        outcome.stage_ms.execute = Some((end - m).as_secs_f64() * 1e3);
    }
    let mut outcome = finish(outcome, &v);
    if moved_at.is_some() {
        let verdict = judge.judge(label, &samples);
        outcome.tcp_error_mm = verdict
            .closed_sample
            .and_then(|i| tcp_error_mm(&robot, &robot_cfg, &scene, &samples[i], &v));
        outcome.success = outcome.phase == "done" && verdict.success;
        outcome.verdict = Some(verdict);
    }
    Ok(outcome)
}

/// Distance between the TCP at joint configuration `q` (base frame) and the planned TCP
/// position of the candidate the status `v` says was executed (world frame), mm.
fn tcp_error_mm(
    robot: &robot_model::Robot,
    cfg: &robot_model::RobotConfig,
    scene: &Scene,
    q: &[f64],
    v: &serde_json::Value,
) -> Option<f64> {
    let rank = v["procedure"]["executing_rank"].as_u64()?;
    let grasp = v["candidates"]["grasps"]
        .as_array()?
        .iter()
        .find(|g| g["rank"].as_u64() == Some(rank))?;
    let p: Vec<f64> = grasp["position"]
        .as_array()?
        .iter()
        .filter_map(|x| x.as_f64())
        .collect();
    let planned = Point3::new(*p.first()?, *p.get(1)?, *p.get(2)?);
    let link = robot.link_index(&cfg.tcp.parent_link).ok()?;
    let poses = robot.forward_kinematics(q).ok()?;
    let tcp = scene.world_from_base * poses[link] * cfg.tcp.isometry();
    Some((Point3::from(tcp.translation.vector) - planned).norm() * 1e3)
}

/// The result of `--batch`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Batch {
    /// Share of the scenes whose grasp succeeded (an error counts as a failure).
    pub success_rate: f64,
    /// Share that succeeded with each finger's deepest contact alone inside the friction
    /// cone (the judge's stricter single-contact reading, [`Verdict::single_contact_success`]).
    pub single_contact_success_rate: f64,
    /// Scenes run.
    pub scenes: usize,
    /// Seed of the first scene.
    pub seed: u64,
    /// Folder of the generated scene files.
    pub scene_dir: String,
    /// Per scene: its outcome, or the error that stopped it.
    pub results: Vec<serde_json::Value>,
}

/// Runs `n` random scenes (seeds `seed..seed + n`), one pipeline each.
pub fn run_batch(n: usize, seed: u64, s: &Settings) -> anyhow::Result<Batch> {
    let dir =
        std::env::temp_dir().join(format!("rescue-grasp-batch-{seed}-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut results = Vec::new();
    let (mut ok, mut single) = (0usize, 0usize);
    for i in 0..n {
        let k = seed + i as u64;
        let (text, target) = random_scene(k);
        let path = dir.join(format!("random-{k}.toml"));
        std::fs::write(&path, text)?;
        eprintln!("batch: scene {}/{n} (seed {k}), target `{target}`", i + 1);
        match run(&path, &target, s) {
            Ok(o) => {
                eprintln!(
                    "batch: seed {k}: {} ({}: {})",
                    if o.success { "SUCCESS" } else { "FAILED" },
                    o.phase,
                    o.detail
                );
                ok += usize::from(o.success);
                single += usize::from(
                    o.success && o.verdict.as_ref().is_some_and(|v| v.single_contact_success),
                );
                results.push(serde_json::to_value(&o)?);
            }
            Err(e) => {
                interrupted()?;
                eprintln!("batch: seed {k}: error: {e:#}");
                results.push(serde_json::json!({
                    "success": false, "scene": path.display().to_string(),
                    "target": target, "error": format!("{e:#}"),
                }));
            }
        }
    }
    let rate = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(Batch {
        success_rate: rate(ok),
        single_contact_success_rate: rate(single),
        scenes: n,
        seed,
        scene_dir: dir.display().to_string(),
        results,
    })
}

/// One random cluttered scene for `--batch`: 5 to 10 objects drawn from pipes (lying, hollow),
/// boxes, upright cylinders, rope-like capsule chains and tape rolls (tori) on flat ground,
/// placed without overlap 0.4-0.8 m in front of the robot; the target is one of them,
/// drawn too. Returns the scene file's text and the target's name.
pub fn random_scene(seed: u64) -> (String, String) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = |a: f64, b: f64| rng.random_range(a..b);
    let n = 5 + (uniform(0.0, 6.0) as usize).min(5);
    let mut text = format!(
        "# Random clutter, seed {seed} (operator scenario --batch).\n[scene]\nname = \"random-{seed}\"\n\
         description = \"{n} random objects on flat ground\"\n\n\
         [[objects]]\nname = \"ground\"\nshape = \"plane\"\nsupport = true\nsurface = \"matte\"\n\
         extent_m = [2.0, 2.0]\npose = {{ position_m = [0.6, 0.0, 0.0] }}\n"
    );
    let mut placed: Vec<(f64, f64, f64)> = Vec::new();
    let mut names = Vec::new();
    let mut i = 0;
    while names.len() < n && i < 100 {
        i += 1;
        let kind = (uniform(0.0, 5.0) as usize).min(4);
        // Footprint radius of the object (for placement) and its TOML body.
        let yaw = uniform(0.0, 180.0);
        let (r, name, body) = match kind {
            0 => {
                let radius = uniform(0.02, 0.04);
                let length = uniform(0.15, 0.3);
                (
                    0.5 * length,
                    format!("pipe_{i}"),
                    format!(
                        "shape = \"cylinder\"\nsurface = \"matte\"\nradius_m = {radius:.4}\n\
                         inner_radius_m = {:.4}\nlength_m = {length:.3}\n\
                         pose = {{ position_m = [X, Y, {radius:.4}], rpy_deg = [90.0, 0.0, {yaw:.1}] }}\n",
                        radius * 0.8
                    ),
                )
            }
            1 => {
                let (a, b, c) = (uniform(0.1, 0.2), uniform(0.04, 0.07), uniform(0.04, 0.08));
                (
                    0.5 * (a * a + b * b).sqrt(),
                    format!("box_{i}"),
                    format!(
                        "shape = \"box\"\nsurface = \"matte\"\nsize_m = [{a:.3}, {b:.3}, {c:.3}]\n\
                         pose = {{ position_m = [X, Y, {:.4}], rpy_deg = [0.0, 0.0, {yaw:.1}] }}\n",
                        0.5 * c
                    ),
                )
            }
            2 => {
                let radius = uniform(0.025, 0.04);
                let length = uniform(0.08, 0.16);
                (
                    radius,
                    format!("cylinder_{i}"),
                    format!(
                        "shape = \"cylinder\"\nsurface = \"matte\"\nradius_m = {radius:.4}\nlength_m = {length:.3}\n\
                         pose = {{ position_m = [X, Y, {:.4}] }}\n",
                        0.5 * length
                    ),
                )
            }
            3 => {
                let radius = uniform(0.008, 0.015);
                let len = uniform(0.2, 0.3);
                let a = yaw.to_radians();
                let pts: Vec<String> = (0..6)
                    .map(|k| {
                        let t = k as f64 / 5.0 - 0.5;
                        let wig = 0.02 * (k as f64 * 1.7).sin();
                        format!(
                            "[DX{:.4}, DY{:.4}, {radius:.4}]",
                            t * len * a.cos() - wig * a.sin(),
                            t * len * a.sin() + wig * a.cos()
                        )
                    })
                    .collect();
                (
                    0.5 * len,
                    format!("rope_{i}"),
                    format!(
                        "shape = \"capsule_chain\"\nsurface = \"dark\"\nradius_m = {radius:.4}\npoints_m = [{}]\n",
                        pts.join(", ")
                    ),
                )
            }
            _ => {
                let minor = uniform(0.012, 0.02);
                let major = uniform(0.035, 0.05);
                (
                    major + minor,
                    format!("tape_roll_{i}"),
                    format!(
                        "shape = \"torus\"\nsurface = \"specular\"\nmajor_radius_m = {major:.4}\n\
                         minor_radius_m = {minor:.4}\npose = {{ position_m = [X, Y, {minor:.4}] }}\n"
                    ),
                )
            }
        };
        // Rejection sampling of a free spot.
        let mut spot = None;
        for _ in 0..200 {
            let (x, y) = (uniform(0.4, 0.8), uniform(-0.35, 0.35));
            if placed
                .iter()
                .all(|&(px, py, pr)| ((x - px).powi(2) + (y - py).powi(2)).sqrt() > r + pr + 0.02)
            {
                spot = Some((x, y));
                break;
            }
        }
        let Some((x, y)) = spot else { continue };
        placed.push((x, y, r));
        let body = body
            .replace("X,", &format!("{x:.4},"))
            .replace("Y,", &format!("{y:.4},"));
        // Rope points are relative to the spot.
        let body = replace_offsets(&body, x, y);
        text.push_str(&format!("\n[[objects]]\nname = \"{name}\"\n{body}"));
        names.push(name);
    }
    let target = names[(uniform(0.0, names.len() as f64) as usize).min(names.len() - 1)].clone();
    (text, target)
}

/// `DX<v>` -> `x + v`, `DY<v>` -> `y + v` (the rope's points around its spot).
fn replace_offsets(body: &str, x: f64, y: f64) -> String {
    let mut out = String::with_capacity(body.len());
    let mut rest = body;
    while let Some(i) = rest.find(['D']) {
        let (head, tail) = rest.split_at(i);
        out.push_str(head);
        let base = match tail.as_bytes().get(1) {
            Some(b'X') => Some(x),
            Some(b'Y') => Some(y),
            _ => None,
        };
        match base {
            Some(b) => {
                let num_end = tail[2..].find([',', ']']).map_or(tail.len(), |k| k + 2);
                let v: f64 = tail[2..num_end].trim().parse().unwrap_or(0.0);
                out.push_str(&format!("{:.4}", b + v));
                rest = &tail[num_end..];
            }
            None => {
                out.push('D');
                rest = &tail[1..];
            }
        }
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_scenes_are_valid_reproducible_and_hold_their_target() {
        for seed in 0..40 {
            let (text, target) = random_scene(seed);
            assert_eq!(random_scene(seed), (text.clone(), target.clone()));
            let scene = Scene::from_toml_str(&text, Path::new("random.toml"))
                .unwrap_or_else(|e| panic!("seed {seed}: {e}\n{text}"));
            let objects = scene.instances.iter().filter(|i| !i.support).count();
            assert!(
                (5..=10).contains(&objects),
                "seed {seed}: {objects} objects"
            );
            let label = scene.label_of(&target).expect("target in the scene");
            assert!(!scene.instances[usize::from(label) - 1].support);
            // Every object stands on the ground inside the work area.
            for p in scene.primitives.iter().filter(|p| p.label != 1) {
                let pts: Vec<[f64; 3]> = match &p.shape {
                    camera_ingest::scene::Shape::CapsuleChain { points_m, .. } => points_m.clone(),
                    _ => {
                        let t = p.world_from_object.translation.vector;
                        vec![[t.x, t.y, t.z]]
                    }
                };
                for [x, y, z] in pts {
                    assert!(
                        (0.25..0.95).contains(&x) && y.abs() < 0.5 && (0.0..0.1).contains(&z),
                        "seed {seed}: {} at {x} {y} {z}",
                        p.name
                    );
                }
            }
        }
        assert_ne!(random_scene(1).0, random_scene(2).0);
    }
}
