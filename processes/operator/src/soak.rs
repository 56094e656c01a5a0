//! `operator soak`: the whole pipeline for M minutes on a simulated scene with the operator's
//! procedure repeating, while a fault injector breaks one part after the other; then a
//! report of every fault (injected, detected, recovered, time to recover), of the frames
//! lost on streams the fault did not concern (must be 0), of arm motion during faults of
//! the arm's chain (must be none), and of the pipeline's resource budget.
//!
//! Set-up: a private pipeline instance ([`super::scenario::start_instance`]) whose
//! recordings go to a small tmpfs mounted for the run (root needed; `--faults` without
//! `disk_full` runs without it), with joint_sim's fault-injection socket on and recording
//! files rotated every 20 s or 64 MiB (closed files but the newest are deleted once the tmpfs is a
//! quarter full, as an offload would; their bytes still count in the recording rate).
//!
//! Three activities run side by side:
//! - **Observer** (own thread, `SCHED_FIFO` 1 when permitted): subscribes to `depth`, `labels`, `joint_states` and
//!   `probe` and counts every sequence gap within a publisher's stream with its time. A
//!   gap counts against a fault when the stream is downstream of what the fault broke
//!   and it falls between the injection and 3 s after the recovery; any other gap is a
//!   frame lost on an unaffected stream.
//! - **Procedure** (own thread): area of interest at the target's true centre, wait for
//!   `segmented`, select the map segment nearest the target, wait for grasps, execute,
//!   reset; again. A cycle broken by a fault is counted as interrupted and started over.
//! - **Injector** (main thread), 4-10 s (seeded) after the pipeline is healthy again, the next fault kind in turn, with
//!   the processes in turn for `kill` and `stop`:
//!
//! | kind | injection | detected when | recovered when |
//! | --- | --- | --- | --- |
//! | `kill` | SIGKILL the process | the supervisor shows it exited | running again: new pid, fresh heartbeat, its streams flowing, the arm's faults cleared |
//! | `stop` | SIGSTOP the process | the supervisor declares it hung (heartbeat deadline) | as `kill` |
//! | `heartbeat` | joint_sim: one drive stops its CANopen heartbeat for 1.5 s | a joint's fault bit in `joint_states` | fault bits clear (after `abort` + `reset`, the operator's acknowledgement of a latched stop) |
//! | `drive_fault` | joint_sim: one drive raises an over-current fault (EMCY 2310) | as `heartbeat` | as `heartbeat` |
//! | `can_link` | the CAN interface down for 1.5 s (`ip link` on SocketCAN, the virtual bus's link marker otherwise) | fault bits or no joint states | fault bits clear, joint states flowing |
//! | `disk_full` | a filler file fills the recordings tmpfs | the recorder's health is `faulted` ("disk full") | filler removed, the recorder's health `running` again |
//! | `mcap_corrupt` | the newest closed recording, copied, gets 64 bytes flipped inside a chunk | `recorder replay` of it fails with the chunk's error | `recorder repair` writes a file that `recorder info` reads and `recorder replay --fast` plays |
//!
//! Arm motion: joint_sim (the drives themselves, not the driver's report) is asked for its
//! positions at 20 Hz; during a fault of the arm's chain (arm_driver, the CAN link, a
//! drive; joint_sim's own death is excluded: its drives are gone) every joint must stay
//! within 2 mrad (2 mm) from 0.5 s after the detection (the quick-stop ramp) until the
//! recovery.
//!
//! Budget: every second, `/proc/<pid>` of every process (and the supervisor): CPU time,
//! RSS, PSS; `/dev/shm` files of the instance (allocated blocks); bytes of the recordings.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use camera_ingest::Scene;
use operator::api::CommandRequest;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use shared_types::{DepthFrame, JointState, LabelFrame, Message, ProbeSample};

use crate::scenario::{
    Instance, InstanceOptions, patch_toml, phase_of, section, start_instance, status,
    target_centre, wait_healthy,
};

/// What breaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// SIGKILL of one process.
    Kill,
    /// SIGSTOP of one process.
    Stop,
    /// A drive's CANopen heartbeat stops.
    Heartbeat,
    /// A drive fault (EMCY).
    DriveFault,
    /// The CAN interface down and up.
    CanLink,
    /// The recordings disk full.
    DiskFull,
    /// A corrupted chunk in a recording before its replay.
    McapCorrupt,
}

impl FaultKind {
    /// Every kind, in the injector's order.
    pub const ALL: [FaultKind; 7] = [
        FaultKind::Kill,
        FaultKind::Stop,
        FaultKind::Heartbeat,
        FaultKind::DriveFault,
        FaultKind::CanLink,
        FaultKind::DiskFull,
        FaultKind::McapCorrupt,
    ];

    /// The `--faults` name.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Kill => "kill",
            FaultKind::Stop => "stop",
            FaultKind::Heartbeat => "heartbeat",
            FaultKind::DriveFault => "drive_fault",
            FaultKind::CanLink => "can_link",
            FaultKind::DiskFull => "disk_full",
            FaultKind::McapCorrupt => "mcap_corrupt",
        }
    }

    /// Parses a `--faults` name.
    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
                format!(
                    "unknown fault kind `{s}` (expected one of {})",
                    names.join(", ")
                )
            })
    }
}

/// Options of `operator soak`.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Length of the fault campaign, minutes.
    pub minutes: f64,
    /// Seed of the injection times and choices.
    pub seed: u64,
    /// The repository's `config/` folder (copied).
    pub config_dir: PathBuf,
    /// Scene file.
    pub scene: PathBuf,
    /// Object the procedure grasps.
    pub target: String,
    /// Fault kinds injected.
    pub faults: Vec<FaultKind>,
    /// Size of the recordings tmpfs, MiB.
    pub recordings_mb: u64,
    /// Longest time a fault may take to be detected and to recover, s.
    pub recover_timeout_s: f64,
    /// Keep the temporary folder (configs, pipeline log).
    pub keep: bool,
}

/// The streams the observer counts, and the processes whose faults they depend on.
const STREAMS: [(&str, &[&str]); 4] = [
    ("depth", &["camera_ingest"]),
    ("labels", &["camera_ingest", "segmentation"]),
    ("joint_states", &["arm_driver", "joint_sim"]),
    ("probe", &["probe"]),
];

/// The streams a fault is allowed to interrupt.
fn affected_streams(kind: FaultKind, target: &str) -> Vec<&'static str> {
    match kind {
        FaultKind::Kill | FaultKind::Stop => STREAMS
            .iter()
            .filter(|(_, deps)| deps.contains(&target))
            .map(|(s, _)| *s)
            .collect(),
        FaultKind::Heartbeat | FaultKind::DriveFault | FaultKind::CanLink => {
            vec!["joint_states"]
        }
        FaultKind::DiskFull | FaultKind::McapCorrupt => Vec::new(),
    }
}

/// Whether a fault breaks the arm's chain (driver, bus, drives).
fn in_arm_chain(kind: FaultKind, target: &str) -> bool {
    match kind {
        FaultKind::Kill | FaultKind::Stop => target == "arm_driver",
        FaultKind::Heartbeat | FaultKind::DriveFault | FaultKind::CanLink => true,
        FaultKind::DiskFull | FaultKind::McapCorrupt => false,
    }
}

/// One injected fault.
#[derive(Debug, Clone, Serialize)]
pub struct FaultRecord {
    /// Kind.
    pub kind: FaultKind,
    /// Process, node or file it hit.
    pub target: String,
    /// Injection time, s since the campaign started.
    pub t_s: f64,
    /// From injection to detection, ms.
    pub detect_ms: Option<f64>,
    /// From injection to recovery, ms.
    pub recover_ms: Option<f64>,
    /// Frames lost on streams this fault concerns (expected).
    pub frames_lost_affected: u64,
    /// Largest joint excursion during the fault (arm-chain faults), rad or m.
    pub arm_excursion: Option<f64>,
    /// Other processes the supervisor restarted meanwhile.
    pub collateral_restarts: Vec<String>,
    /// What happened, in words.
    pub note: String,
}

/// Per fault kind.
#[derive(Debug, Clone, Default, Serialize)]
pub struct KindSummary {
    /// Faults injected.
    pub injected: u32,
    /// Detected.
    pub detected: u32,
    /// Recovered.
    pub recovered: u32,
    /// Time to recover, median, ms.
    pub recover_ms_median: Option<f64>,
    /// Time to recover, max, ms.
    pub recover_ms_max: Option<f64>,
    /// Frames lost on unaffected streams while faults of this kind were active.
    pub frames_lost_unaffected: u64,
}

/// One stream's counts.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StreamSummary {
    /// Samples received.
    pub received: u64,
    /// Samples lost within a fault that concerns the stream.
    pub lost_affected: u64,
    /// Samples lost otherwise.
    pub lost_unaffected: u64,
}

/// One process's budget.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ProcessBudget {
    /// Mean CPU, cores (CPU seconds over wall seconds, restarts included).
    pub cpu_cores: f64,
    /// Peak resident set, MB (the highest VmHWM of its instances).
    pub rss_peak_mb: f64,
    /// Peak proportional set (shared pages divided among their users), MB.
    pub pss_peak_mb: f64,
}

/// The whole pipeline's budget.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Budget {
    /// Sum of the processes' mean CPU, cores.
    pub cpu_total_cores: f64,
    /// Peak of the sum of the processes' RSS, MB (shared memory counted in every process
    /// that maps it).
    pub rss_total_peak_mb: f64,
    /// Peak of the sum of their PSS, MB (each page counted once).
    pub pss_total_peak_mb: f64,
    /// Peak allocated size of the instance's shared-memory files, MB.
    pub shm_peak_mb: f64,
    /// Recording rate, MB/s.
    pub recording_mb_s: f64,
    /// Per process.
    pub processes: BTreeMap<String, ProcessBudget>,
}

/// Procedure cycles.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Cycles {
    /// Started.
    pub started: u32,
    /// Ended `done`.
    pub done: u32,
    /// Ended `failed` (no valid grasp, planning refused, ...).
    pub failed: u32,
    /// Broken off by a fault (operator unreachable, aborted, reset).
    pub interrupted: u32,
    /// Why cycles ended other than `done`, with counts (digits removed to group them).
    pub reasons: BTreeMap<String, u32>,
}

/// The soak's report (the last line of `operator soak`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Every check held.
    pub pass: bool,
    /// Campaign length, s.
    pub seconds: f64,
    /// Seed.
    pub seed: u64,
    /// Per fault kind.
    pub faults: BTreeMap<FaultKind, KindSummary>,
    /// Frames lost on unaffected streams, all faults (must be 0).
    pub frames_lost_unaffected: u64,
    /// Faults of the arm's chain during which a joint moved.
    pub arm_moved_during_fault: u32,
    /// Drive faults no injection explains (the arm quick-stopped on its own), each
    /// acknowledged like an injected one before the next fault; not a failure by the
    /// soak's criteria, but a finding.
    pub unexpected_drive_faults: Vec<UnexpectedFault>,
    /// Per stream.
    pub streams: BTreeMap<String, StreamSummary>,
    /// Procedure cycles.
    pub cycles: Cycles,
    /// Resources.
    pub budget: Budget,
    /// Every fault.
    pub log: Vec<FaultRecord>,
    /// Why `pass` is false.
    pub failures: Vec<String>,
}

/// A drive fault no injected fault explains.
#[derive(Debug, Clone, Serialize)]
pub struct UnexpectedFault {
    /// When the fault bits rose, s since the campaign started.
    pub t_s: f64,
    /// The bits (bit i: joint i).
    pub fault_mask: u32,
}

/// A sequence gap seen by the observer.
#[derive(Debug, Clone, Copy)]
struct Loss {
    stream: &'static str,
    t: f64,
    n: u64,
}

#[derive(Debug, Default)]
struct Observed {
    losses: Vec<Loss>,
    received: BTreeMap<&'static str, u64>,
    /// Last receive time per stream, s.
    last: BTreeMap<&'static str, f64>,
    fault_mask: u32,
    /// Times the drives' fault bits went from none to some, with the bits.
    drive_faults: Vec<(f64, u32)>,
    /// Every change of the fault bits, and the first joint state after a silence of more
    /// than 0.1 s: (time, bits).
    mask_log: Vec<(f64, u32)>,
    last_mask_sample: Option<f64>,
    cycles: Cycles,
}

struct Clock(Instant);

impl Clock {
    fn s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

/// Runs the soak; `Ok` carries the report whether it passed or not.
pub fn run(s: &Settings) -> anyhow::Result<Report> {
    transport::install_signal_handling();
    let scene = Scene::load(&s.scene)
        .with_context(|| format!("loading the scene {}", s.scene.display()))?;
    let label = scene
        .label_of(&s.target)
        .with_context(|| format!("{}: no object `{}`", s.scene.display(), s.target))?;
    let centre = target_centre(&scene, label);

    // The recordings tmpfs.
    let rec_dir = std::env::temp_dir().join(format!(
        "rescue-grasp-soak-recordings-{}",
        std::process::id()
    ));
    std::fs::create_dir_all(&rec_dir)?;
    let mount = if s.faults.contains(&FaultKind::DiskFull) {
        Some(Tmpfs::mount(&rec_dir, s.recordings_mb)?)
    } else {
        None
    };
    let sock_dir = std::env::temp_dir().join(format!("rescue-grasp-soak-{}", std::process::id()));
    std::fs::create_dir_all(&sock_dir)?;
    let sim_sock = sock_dir.join("joint_sim.sock");
    let sim_sock2 = sim_sock.clone();
    let mut inst = start_instance(&InstanceOptions {
        kind: "soak",
        config_dir: &s.config_dir,
        scene: &s.scene,
        recordings: &rec_dir,
        keep: s.keep,
        patch: &move |cfg: &Path| {
            patch_toml(&cfg.join("joint_sim.toml"), |t| {
                t.insert(
                    "control_socket".into(),
                    toml::Value::String(sim_sock2.display().to_string()),
                );
            })?;
            patch_toml(&cfg.join("recorder.toml"), |t| {
                t.insert("rotate_max_duration_s".into(), toml::Value::Integer(20));
                t.insert("rotate_max_bytes".into(), toml::Value::Integer(64 << 20));
            })
        },
    })?;
    wait_healthy(&mut inst, Duration::from_secs(300))?;
    let pipeline_cfg = transport::LoadedConfig::load(&inst.cfg.join("pipeline.toml"))?;
    let control = pipeline_cfg.config.pipeline.control_socket_path();
    let can = CanLink::from_config(&inst.cfg.join("arm_driver.toml"), &inst.tag)?;
    let sim = SimControl::new(&sock_dir.join("soak.sock"), &sim_sock)?;
    let nodes = sim.nodes()?;
    anyhow::ensure!(!nodes.is_empty(), "joint_sim reports no drives");

    let clock = Arc::new(Clock(Instant::now()));
    let observed = Arc::new(Mutex::new(Observed::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let observer = {
        let (cfg, observed, stop, clock) = (
            inst.cfg.join("pipeline.toml"),
            observed.clone(),
            stop.clone(),
            clock.clone(),
        );
        std::thread::spawn(move || observe(&cfg, &observed, &stop, &clock))
    };
    let procedure = {
        let (observed, stop, addr) = (observed.clone(), stop.clone(), inst.addr);
        std::thread::spawn(move || procedure_loop(addr, centre, &observed, &stop))
    };

    let mut inj = Injector {
        inst: &inst,
        control,
        can,
        sim,
        nodes,
        clock: clock.clone(),
        observed: observed.clone(),
        budget: BudgetSampler::new(&inst),
        rng: ChaCha8Rng::seed_from_u64(s.seed),
        timeout: s.recover_timeout_s,
        rec_dir: rec_dir.clone(),
        joints: Vec::new(),
        log: Vec::new(),
        failures: Vec::new(),
        last_sim_poll: 0.0,
        last_budget: f64::NEG_INFINITY,
        rec_capacity: s.recordings_mb << 20,
        offload_paused: false,
    };
    let result = inj.campaign(s);
    stop.store(true, Ordering::Relaxed);
    let _ = procedure.join();
    let observer_result = observer
        .join()
        .map_err(|_| anyhow::anyhow!("the observer thread panicked"))?;
    if let Err(e) = observer_result {
        inj.failures.push(format!("observer: {e:#}"));
    }
    if let Err(e) = result {
        inj.failures.push(format!("campaign broke off: {e:#}"));
    }
    let report = inj.report(s);
    drop(inj);
    drop(inst);
    drop(mount);
    let _ = std::fs::remove_dir_all(&sock_dir);
    let _ = std::fs::remove_dir_all(&rec_dir);
    Ok(report)
}

/// A tmpfs mounted for the run, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, mb: u64) -> anyhow::Result<Self> {
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mb}m"), "tmpfs"])
            .arg(dir)
            .status()
            .context("running mount")?;
        if !ok.success() {
            bail!(
                "cannot mount a {mb} MiB tmpfs on {} for the recordings (root needed for the \
                 disk_full fault; leave it out with --faults)",
                dir.display()
            );
        }
        Ok(Self(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// The CAN interface the driver uses.
enum CanLink {
    Virtual { prefix: String, iface: String },
    SocketCan { iface: String },
}

impl CanLink {
    fn from_config(path: &Path, prefix: &str) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let t: toml::Table = text
            .parse()
            .with_context(|| format!("parsing {}", path.display()))?;
        let can = t.get("can").and_then(|c| c.as_table());
        let get = |k: &str, d: &str| {
            can.and_then(|c| c.get(k))
                .and_then(|v| v.as_str())
                .unwrap_or(d)
                .to_string()
        };
        let iface = get("interface", "vcan0");
        Ok(match get("bus", "virtual").as_str() {
            "socketcan" => CanLink::SocketCan { iface },
            _ => CanLink::Virtual {
                prefix: prefix.to_string(),
                iface,
            },
        })
    }

    fn set(&self, up: bool) -> anyhow::Result<()> {
        match self {
            CanLink::Virtual { prefix, iface } => canbus::set_virtual_link(prefix, iface, up)
                .with_context(|| format!("setting the virtual CAN link {iface}")),
            CanLink::SocketCan { iface } => {
                let ok = Command::new("ip")
                    .args(["link", "set", iface, if up { "up" } else { "down" }])
                    .status()
                    .context("running ip link")?;
                anyhow::ensure!(ok.success(), "ip link set {iface} failed");
                Ok(())
            }
        }
    }

    fn name(&self) -> String {
        match self {
            CanLink::Virtual { iface, .. } => format!("{iface} (virtual bus)"),
            CanLink::SocketCan { iface } => iface.clone(),
        }
    }
}

/// joint_sim's fault-injection socket.
struct SimControl {
    sock: UnixDatagram,
    path: PathBuf,
    peer: PathBuf,
}

impl SimControl {
    fn new(path: &Path, peer: &Path) -> anyhow::Result<Self> {
        let _ = std::fs::remove_file(path);
        let sock =
            UnixDatagram::bind(path).with_context(|| format!("binding {}", path.display()))?;
        sock.set_read_timeout(Some(Duration::from_millis(100)))?;
        Ok(Self {
            sock,
            path: path.to_path_buf(),
            peer: peer.to_path_buf(),
        })
    }

    fn call(&self, cmd: &str) -> anyhow::Result<String> {
        // Replies to earlier calls that timed out are stale.
        self.sock.set_nonblocking(true)?;
        let mut buf = [0u8; 4096];
        while self.sock.recv(&mut buf).is_ok() {}
        self.sock.set_nonblocking(false)?;
        self.sock
            .send_to(cmd.as_bytes(), &self.peer)
            .with_context(|| format!("sending `{cmd}` to joint_sim at {}", self.peer.display()))?;
        let n = self
            .sock
            .recv(&mut buf)
            .with_context(|| format!("no answer from joint_sim to `{cmd}`"))?;
        Ok(String::from_utf8_lossy(&buf[..n]).into_owned())
    }

    /// Node ids and positions from `status` (`node N name: ... pos X vel Y`).
    fn positions(&self) -> anyhow::Result<Vec<(u8, f64)>> {
        let text = self.call("status")?;
        let mut out = Vec::new();
        for line in text.lines() {
            let mut w = line.split_whitespace();
            if w.next() != Some("node") {
                continue;
            }
            let Some(id) = w.next().and_then(|v| v.parse().ok()) else {
                continue;
            };
            let pos = line
                .split(" pos ")
                .nth(1)
                .and_then(|r| r.split_whitespace().next())
                .and_then(|v| v.parse().ok());
            if let Some(p) = pos {
                out.push((id, p));
            }
        }
        Ok(out)
    }

    fn nodes(&self) -> anyhow::Result<Vec<u8>> {
        Ok(self.positions()?.into_iter().map(|(n, _)| n).collect())
    }
}

impl Drop for SimControl {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Opens a subscriber of topic `key` of a pipeline instance (for the harnesses, which are
/// not pipeline processes).
pub(crate) fn subscriber<T: Message>(
    node: &iceoryx2::node::Node<transport::IoxService>,
    cfg: &transport::LoadedConfig,
    key: &str,
) -> anyhow::Result<transport::Subscriber<T>> {
    let topic = cfg
        .config
        .topic(key)
        .with_context(|| format!("the pipeline has no `{key}` topic"))?;
    let service = cfg.config.service_name(key).unwrap_or_default();
    Ok(transport::open_subscriber::<T>(node, key, &service, topic)?)
}

/// Drains `sub`, returns how many samples arrived; `f` sees each.
fn drain<T: Message>(sub: &transport::Subscriber<T>, mut f: impl FnMut(&T)) -> anyhow::Result<u64> {
    let mut n = 0;
    while let Some(s) = sub.receive()? {
        f(s.payload());
        n += 1;
    }
    Ok(n)
}

fn observe(
    cfg_path: &Path,
    observed: &Mutex<Observed>,
    stop: &AtomicBool,
    clock: &Clock,
) -> anyhow::Result<()> {
    // The instrument must not be what loses frames: when permitted, the observer polls with
    // the lowest real-time priority (above every normally scheduled process, below the arm
    // driver and the simulated drives).
    if let Err(e) = canbus::set_realtime_priority(1) {
        tracing::warn!("soak observer: no real-time priority ({e}); its own lag may count as loss");
    }
    let cfg = transport::LoadedConfig::load(cfg_path)?;
    let node = transport::create_node(
        &cfg.config.pipeline,
        &format!("soak-observer-{}", std::process::id()),
    )?;
    let depth = subscriber::<DepthFrame>(&node, &cfg, "depth")?;
    let labels = subscriber::<LabelFrame>(&node, &cfg, "labels")?;
    let joints = subscriber::<JointState>(&node, &cfg, "joint_states")?;
    let probe = subscriber::<ProbeSample>(&node, &cfg, "probe")?;
    let mut seen = [0u64; 4];
    while !stop.load(Ordering::Relaxed) {
        let mut mask = None;
        let got = [
            drain(&depth, |_| {})?,
            drain(&labels, |_| {})?,
            drain(&joints, |j| mask = Some(j.fault_mask))?,
            drain(&probe, |_| {})?,
        ];
        let dropped = [
            depth.dropped(),
            labels.dropped(),
            joints.dropped(),
            probe.dropped(),
        ];
        let t = clock.s();
        let mut o = observed.lock().expect("observer state");
        for (i, (name, _)) in STREAMS.iter().enumerate() {
            if got[i] > 0 {
                *o.received.entry(name).or_insert(0) += got[i];
                o.last.insert(name, t);
            }
            if dropped[i] > seen[i] {
                o.losses.push(Loss {
                    stream: name,
                    t,
                    n: dropped[i] - seen[i],
                });
                seen[i] = dropped[i];
            }
        }
        if let Some(m) = mask {
            if o.fault_mask == 0 && m != 0 {
                o.drive_faults.push((t, m));
            }
            let silent = o.last_mask_sample.is_none_or(|l| t - l > 0.1);
            if m != o.fault_mask || silent {
                o.mask_log.push((t, m));
            }
            o.fault_mask = m;
            o.last_mask_sample = Some(t);
        }
        drop(o);
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// The operator's procedure, repeated until `stop`.
fn procedure_loop(
    addr: std::net::SocketAddr,
    centre: [f64; 3],
    observed: &Mutex<Observed>,
    stop: &AtomicBool,
) {
    let count = |f: &dyn Fn(&mut Cycles)| f(&mut observed.lock().expect("observer state").cycles);
    let reason = |c: &mut Cycles, why: &str| {
        let key: String = why
            .chars()
            .filter(|c| !c.is_ascii_digit())
            .take(120)
            .collect();
        *c.reasons.entry(key).or_insert(0) += 1;
    };
    while !stop.load(Ordering::Relaxed) {
        // A latched drive fault is the injector's to acknowledge: wait for it.
        let t_wait = Instant::now();
        while !arm_ready(addr, observed)
            && t_wait.elapsed() < Duration::from_secs(30)
            && !stop.load(Ordering::Relaxed)
        {
            std::thread::sleep(Duration::from_millis(200));
        }
        count(&|c| c.started += 1);
        match one_cycle(addr, centre, stop) {
            Ok(Ok(())) => count(&|c| c.done += 1),
            Ok(Err(why)) => count(&|c| {
                c.failed += 1;
                reason(c, &why);
            }),
            Err(e) => {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let why = format!("{e:#}");
                count(&|c| {
                    c.interrupted += 1;
                    reason(c, &why);
                });
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    }
}

/// No drive fault bits, and the operator sees the arm driver running.
fn arm_ready(addr: std::net::SocketAddr, observed: &Mutex<Observed>) -> bool {
    if observed.lock().expect("observer state").fault_mask != 0 {
        return false;
    }
    status(addr).is_ok_and(|v| {
        v["health"]
            .as_array()
            .into_iter()
            .flatten()
            .any(|h| h["name"] == "arm_driver" && h["state"] == "running")
    })
}

fn send(addr: std::net::SocketAddr, req: &CommandRequest) -> anyhow::Result<()> {
    let reply = operator::client::command(addr, req, None, Duration::from_secs(5))?;
    anyhow::ensure!(reply.accepted, "refused: {}", reply.message);
    Ok(())
}

/// One procedure from idle to done or failed. `Ok(Ok(()))`: done; `Ok(Err(why))`: failed;
/// `Err`: broken off.
fn one_cycle(
    addr: std::net::SocketAddr,
    centre: [f64; 3],
    stop: &AtomicBool,
) -> anyhow::Result<Result<(), String>> {
    let failed = |v: &serde_json::Value| Ok(Err(format!("failed: {}", phase_of(v).1)));
    let wait = |want: &[&str], secs: u64| -> anyhow::Result<(String, serde_json::Value)> {
        let t0 = Instant::now();
        loop {
            anyhow::ensure!(!stop.load(Ordering::Relaxed), "soak ending");
            let v = status(addr)?;
            let (ph, detail) = phase_of(&v);
            if want.contains(&ph.as_str()) {
                return Ok((ph, v));
            }
            if ph == "failed" || ph == "idle" {
                return Ok((ph, v));
            }
            anyhow::ensure!(
                t0.elapsed() < Duration::from_secs(secs),
                "still `{ph}` ({detail}) after {secs} s"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    let (ph, _) = phase_of(&status(addr)?);
    if ph != "idle" {
        if matches!(ph.as_str(), "exploring" | "executing") {
            let _ = send(addr, &CommandRequest::Abort);
        }
        send(addr, &CommandRequest::Reset)?;
    }
    send(
        addr,
        &CommandRequest::Aoi {
            center: centre,
            radius: Some(0.2),
        },
    )?;
    // The area command is accepted before exploration starts.
    let t_aoi = Instant::now();
    while phase_of(&status(addr)?).0 == "idle" && t_aoi.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let (ph, v) = wait(&["segmented"], 240)?;
    match ph.as_str() {
        "segmented" => {}
        "failed" => return failed(&v),
        other => bail!("exploration ended in `{other}`"),
    }
    let near = v["segments"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|g| g["voxels"].as_u64().unwrap_or(0) >= 50)
        .filter_map(|g| {
            let c: Vec<f64> = g["centroid"]
                .as_array()?
                .iter()
                .filter_map(|x| x.as_f64())
                .collect();
            (c.len() == 3).then(|| {
                let d = ((c[0] - centre[0]).powi(2)
                    + (c[1] - centre[1]).powi(2)
                    + (c[2] - centre[2]).powi(2))
                .sqrt();
                (d, g["id"].as_u64().unwrap_or(0) as u32)
            })
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    let Some((d, id)) = near.filter(|(d, _)| *d < 0.1) else {
        send(addr, &CommandRequest::Reset)?;
        return Ok(Err("no map segment within 10 cm of the target".into()));
    };
    tracing::debug!(
        "soak: selecting segment {id} ({:.0} mm from the target)",
        d * 1e3
    );
    send(addr, &CommandRequest::Select { segment: id })?;
    let (ph, v) = wait(&["candidates_ready"], 60)?;
    match ph.as_str() {
        "candidates_ready" => {}
        "failed" => return failed(&v),
        other => bail!("selection ended in `{other}`"),
    }
    send(addr, &CommandRequest::Execute { rank: 0 })?;
    let (ph, v) = wait(&["done"], 240)?;
    match ph.as_str() {
        "done" => Ok(Ok(())),
        "failed" => failed(&v),
        other => bail!("execution ended in `{other}`"),
    }
}

/// Reads `/proc` for the budget.
struct BudgetSampler {
    supervisor_pid: i32,
    shm_tag: String,
    fusion_pool: String,
    /// Last CPU ticks per pid (to add only the growth).
    ticks: HashMap<i32, u64>,
    cpu_s: BTreeMap<String, f64>,
    rss_peak: BTreeMap<String, f64>,
    pss_peak: BTreeMap<String, f64>,
    rss_total_peak: f64,
    pss_total_peak: f64,
    shm_peak: f64,
    /// Largest size seen per recording file (files are deleted by the offload).
    recorded: HashMap<PathBuf, u64>,
    tick_s: f64,
}

fn proc_kb(status: &str, key: &str) -> Option<f64> {
    status
        .lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

impl BudgetSampler {
    fn new(inst: &Instance) -> Self {
        Self {
            supervisor_pid: inst.pipeline.pid(),
            shm_tag: format!("{}_", inst.tag),
            fusion_pool: format!("soak-{}", inst.tag),
            ticks: HashMap::new(),
            cpu_s: BTreeMap::new(),
            rss_peak: BTreeMap::new(),
            pss_peak: BTreeMap::new(),
            rss_total_peak: 0.0,
            pss_total_peak: 0.0,
            shm_peak: 0.0,
            recorded: HashMap::new(),
            // SAFETY: sysconf has no preconditions.
            tick_s: 1.0 / (unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64),
        }
    }

    fn sample(&mut self, procs: &[(String, Option<i32>)], rec_dir: &Path) {
        let mut rss_sum = 0.0;
        let mut pss_sum = 0.0;
        let all = procs.iter().cloned().chain(std::iter::once((
            "supervisor".to_string(),
            Some(self.supervisor_pid),
        )));
        for (name, pid) in all {
            let Some(pid) = pid else { continue };
            let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
                continue;
            };
            // Fields after the command name (which may hold spaces): state is field 3,
            // utime 14, stime 15.
            let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
                continue;
            };
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks: u64 = f.get(11).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
                + f.get(12).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            let before = self.ticks.insert(pid, ticks).unwrap_or(0);
            *self.cpu_s.entry(name.clone()).or_insert(0.0) +=
                ticks.saturating_sub(before) as f64 * self.tick_s;
            if let Ok(st) = std::fs::read_to_string(format!("/proc/{pid}/status")) {
                let hwm = proc_kb(&st, "VmHWM:").unwrap_or(0.0) / 1024.0;
                let rss = proc_kb(&st, "VmRSS:").unwrap_or(0.0) / 1024.0;
                let e = self.rss_peak.entry(name.clone()).or_insert(0.0);
                *e = e.max(hwm);
                rss_sum += rss;
            }
            if let Ok(sm) = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")) {
                let pss = proc_kb(&sm, "Pss:").unwrap_or(0.0) / 1024.0;
                let e = self.pss_peak.entry(name.clone()).or_insert(0.0);
                *e = e.max(pss);
                pss_sum += pss;
            }
        }
        self.rss_total_peak = self.rss_total_peak.max(rss_sum);
        self.pss_total_peak = self.pss_total_peak.max(pss_sum);
        let mut shm = 0u64;
        if let Ok(rd) = std::fs::read_dir("/dev/shm") {
            use std::os::unix::fs::MetadataExt;
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                if (n.starts_with(&self.shm_tag) || n.contains(&self.fusion_pool))
                    && let Ok(m) = e.metadata()
                {
                    shm += m.blocks() * 512;
                }
            }
        }
        self.shm_peak = self.shm_peak.max(shm as f64 / 1e6);
        for (p, len) in mcap_files(rec_dir) {
            let e = self.recorded.entry(p).or_insert(0);
            *e = (*e).max(len);
        }
    }

    fn budget(&self, seconds: f64) -> Budget {
        let processes: BTreeMap<String, ProcessBudget> = self
            .cpu_s
            .iter()
            .map(|(n, cpu)| {
                (
                    n.clone(),
                    ProcessBudget {
                        cpu_cores: cpu / seconds.max(1e-9),
                        rss_peak_mb: self.rss_peak.get(n).copied().unwrap_or(0.0),
                        pss_peak_mb: self.pss_peak.get(n).copied().unwrap_or(0.0),
                    },
                )
            })
            .collect();
        Budget {
            cpu_total_cores: processes.values().map(|p| p.cpu_cores).sum(),
            rss_total_peak_mb: self.rss_total_peak,
            pss_total_peak_mb: self.pss_total_peak,
            shm_peak_mb: self.shm_peak,
            recording_mb_s: self.recorded.values().sum::<u64>() as f64 / 1e6 / seconds.max(1e-9),
            processes,
        }
    }
}

/// Whether `path` ends with the MCAP magic, which a writer appends when it closes the file.
fn ends_with_mcap_magic(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
    let mut tail = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| {
            f.seek(SeekFrom::End(-8))?;
            f.read_exact(&mut tail)
        })
        .is_ok_and(|()| &tail == MAGIC)
}

/// The `.mcap` files of a folder with their sizes, oldest name first.
fn mcap_files(dir: &Path) -> Vec<(PathBuf, u64)> {
    let mut v: Vec<(PathBuf, u64)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .filter_map(|e| Some((e.path(), e.metadata().ok()?.len())))
        .collect();
    v.sort();
    v
}

/// One row of the supervisor's process table.
#[derive(Debug, Clone)]
struct Proc {
    name: String,
    pid: Option<i32>,
    state: String,
    restarts: u32,
    heartbeat_ms: Option<f64>,
    health: String,
    detail: String,
}

struct Injector<'a> {
    inst: &'a Instance,
    control: PathBuf,
    can: CanLink,
    sim: SimControl,
    nodes: Vec<u8>,
    clock: Arc<Clock>,
    observed: Arc<Mutex<Observed>>,
    budget: BudgetSampler,
    rng: ChaCha8Rng,
    timeout: f64,
    rec_dir: PathBuf,
    /// Drive positions over time (joint_sim), for the arm-motion check.
    joints: Vec<(f64, Vec<(u8, f64)>)>,
    log: Vec<FaultRecord>,
    failures: Vec<String>,
    last_sim_poll: f64,
    last_budget: f64,
    /// Bytes the recordings folder may hold.
    rec_capacity: u64,
    /// No offload (while the disk is being filled).
    offload_paused: bool,
}

impl Injector<'_> {
    fn procs(&self) -> anyhow::Result<Vec<Proc>> {
        let r = supervisor::control::call(&self.control, &supervisor::control::Request::Status)?;
        Ok(r.processes
            .into_iter()
            .map(|p| Proc {
                name: p.name,
                pid: p.pid,
                state: p.state,
                restarts: p.restarts,
                heartbeat_ms: p.heartbeat_age_ms,
                health: p.health.unwrap_or_default(),
                detail: p.detail,
            })
            .collect())
    }

    /// Background work of every wait: drive positions at 20 Hz, the budget and the
    /// recordings offload every second; fails on SIGINT/SIGTERM.
    fn tick(&mut self) -> anyhow::Result<()> {
        crate::scenario::interrupted()?;
        let t = self.clock.s();
        if t - self.last_sim_poll >= 0.05 {
            self.last_sim_poll = t;
            if let Ok(p) = self.sim.positions() {
                self.joints.push((t, p));
            }
        }
        if t - self.last_budget >= 1.0 {
            self.last_budget = t;
            let procs: Vec<(String, Option<i32>)> = self
                .procs()
                .map(|v| v.into_iter().map(|p| (p.name, p.pid)).collect())
                .unwrap_or_default();
            self.budget.sample(&procs, &self.rec_dir);
            self.offload();
        }
        std::thread::sleep(Duration::from_millis(20));
        Ok(())
    }

    /// Deletes closed recordings but the newest once the folder holds more than a
    /// quarter of its capacity (the filler of `disk_full` is not a recording).
    fn offload(&mut self) {
        if self.offload_paused {
            return;
        }
        let files = mcap_files(&self.rec_dir);
        let used: u64 = files.iter().map(|f| f.1).sum();
        if files.len() > 2 && used > self.rec_capacity / 4 {
            for (p, _) in &files[..files.len() - 2] {
                let _ = std::fs::remove_file(p);
            }
        }
    }

    /// Polls `cond` (with [`Self::tick`]) for at most `secs`; the time it held, if it did.
    fn wait_until(
        &mut self,
        secs: f64,
        mut cond: impl FnMut(&mut Self) -> anyhow::Result<bool>,
    ) -> anyhow::Result<Option<f64>> {
        let t0 = self.clock.s();
        loop {
            if cond(self)? {
                return Ok(Some(self.clock.s()));
            }
            if self.clock.s() - t0 > secs {
                return Ok(None);
            }
            self.tick()?;
        }
    }

    /// Whether the whole pipeline is back: every process running with a fresh heartbeat
    /// and not faulted, every observed stream flowing, no drive fault.
    fn healthy(&mut self) -> anyhow::Result<Result<(), String>> {
        let procs = match self.procs() {
            Ok(p) => p,
            Err(e) => return Ok(Err(format!("supervisor: {e}"))),
        };
        for p in &procs {
            if p.state != "running" {
                return Ok(Err(format!("{} is {}", p.name, p.state)));
            }
            if p.heartbeat_ms.is_none_or(|a| a > 1000.0) {
                return Ok(Err(format!("{} has no fresh heartbeat", p.name)));
            }
            if p.health == "faulted" {
                return Ok(Err(format!("{} is faulted: {}", p.name, p.detail)));
            }
        }
        let t = self.clock.s();
        let o = self.observed.lock().expect("observer state");
        if o.fault_mask != 0 {
            return Ok(Err(format!("drive fault bits {:#x}", o.fault_mask)));
        }
        for (s, _) in STREAMS {
            // joint_states come at 250 Hz, the others at 30 Hz.
            let max_gap = if s == "joint_states" { 0.3 } else { 1.0 };
            if o.last.get(s).is_none_or(|l| t - l > max_gap) {
                return Ok(Err(format!("no `{s}` for {max_gap} s")));
            }
        }
        Ok(Ok(()))
    }

    /// Waits (at most `secs`) until `back` and [`Self::recovered`] have held for
    /// [`STABLE_S`] without a break; returns when that stretch began (the recovery time:
    /// a process that comes back and fails again at once has not recovered).
    fn wait_recovered(
        &mut self,
        secs: f64,
        mut back: impl FnMut(&mut Self) -> bool,
    ) -> anyhow::Result<Option<f64>> {
        let mut ack = f64::NEG_INFINITY;
        let mut since: Option<f64> = None;
        let held = self.wait_until(secs + STABLE_S, |me| {
            let ok = back(me) && me.recovered(&mut ack)?;
            let t = me.clock.s();
            since = if ok { Some(since.unwrap_or(t)) } else { None };
            Ok(since.is_some_and(|s0| t - s0 >= STABLE_S))
        })?;
        Ok(held.and(since))
    }

    /// Healthy, or only the arm's latched stop left: then, every 3 s, what the operator
    /// does to acknowledge it (`abort`, `reset`).
    fn recovered(&mut self, last_ack: &mut f64) -> anyhow::Result<bool> {
        match self.healthy()? {
            Ok(()) => Ok(true),
            Err(why) => {
                let t = self.clock.s();
                let arm =
                    why.starts_with("drive fault bits") || why.starts_with("arm_driver is faulted");
                if arm && t - *last_ack > 3.0 {
                    *last_ack = t;
                    let _ = send(self.inst.addr, &CommandRequest::Abort);
                    let _ = send(self.inst.addr, &CommandRequest::Reset);
                }
                Ok(false)
            }
        }
    }

    fn fault_mask(&self) -> u32 {
        self.observed.lock().expect("observer state").fault_mask
    }

    fn joint_states_age(&self) -> f64 {
        let o = self.observed.lock().expect("observer state");
        o.last
            .get("joint_states")
            .map_or(f64::INFINITY, |l| self.clock.s() - l)
    }

    fn health_of(&self, name: &str) -> Option<Proc> {
        self.procs().ok()?.into_iter().find(|p| p.name == name)
    }

    /// The campaign: faults in turn until the time is up, then a last health check.
    fn campaign(&mut self, s: &Settings) -> anyhow::Result<()> {
        let names: Vec<String> = self.procs()?.into_iter().map(|p| p.name).collect();
        let (mut kill_i, mut stop_i) = (0usize, names.len() / 2);
        let end = s.minutes * 60.0;
        let mut kinds = s.faults.iter().copied().cycle();
        eprintln!(
            "soak: {:.1} min of faults ({}), processes: {}",
            s.minutes,
            s.faults
                .iter()
                .map(|k| k.name())
                .collect::<Vec<_>>()
                .join(", "),
            names.join(", ")
        );
        while self.clock.s() < end {
            let gap = self.rng.random_range(4.0..10.0);
            let until = self.clock.s() + gap;
            self.wait_until(gap + 1.0, |me| Ok(me.clock.s() >= until))?;
            if self.clock.s() >= end {
                break;
            }
            let mut ack = f64::NEG_INFINITY;
            if self
                .wait_until(60.0, |me| me.recovered(&mut ack))?
                .is_none()
            {
                let why = self.healthy()?.err().unwrap_or_default();
                self.failures.push(format!(
                    "at {:.0} s the pipeline was not healthy for 60 s before the next fault: {why}",
                    self.clock.s()
                ));
                continue;
            }
            let kind = kinds.next().expect("at least one fault kind");
            let target = match kind {
                FaultKind::Kill => {
                    kill_i += 1;
                    names[(kill_i - 1) % names.len()].clone()
                }
                FaultKind::Stop => {
                    stop_i += 1;
                    names[(stop_i - 1) % names.len()].clone()
                }
                FaultKind::Heartbeat | FaultKind::DriveFault => {
                    let n = self.nodes[self.rng.random_range(0..self.nodes.len())];
                    format!("node {n}")
                }
                FaultKind::CanLink => self.can.name(),
                FaultKind::DiskFull => "recordings tmpfs".into(),
                FaultKind::McapCorrupt => "newest closed recording".into(),
            };
            let rec = self.inject(kind, &target)?;
            eprintln!(
                "soak: {:>6.1} s {:<12} {:<22} detected {:>8} recovered {:>8}  {}",
                rec.t_s,
                kind.name(),
                rec.target,
                rec.detect_ms.map_or("-".into(), |v| format!("{v:.0} ms")),
                rec.recover_ms.map_or("-".into(), |v| format!("{v:.0} ms")),
                rec.note
            );
            self.log.push(rec);
        }
        let mut ack = f64::NEG_INFINITY;
        if self
            .wait_until(60.0, |me| me.recovered(&mut ack))?
            .is_none()
        {
            let why = self.healthy()?.err().unwrap_or_default();
            self.failures
                .push(format!("the pipeline was not healthy at the end: {why}"));
        }
        Ok(())
    }

    fn inject(&mut self, kind: FaultKind, target: &str) -> anyhow::Result<FaultRecord> {
        let before = self.procs()?;
        let t0 = self.clock.s();
        let timeout = self.timeout;
        let mut rec = FaultRecord {
            kind,
            target: target.to_string(),
            t_s: t0,
            detect_ms: None,
            recover_ms: None,
            frames_lost_affected: 0,
            arm_excursion: None,
            collateral_restarts: Vec::new(),
            note: String::new(),
        };
        let ms = |t: Option<f64>| t.map(|t| (t - t0) * 1e3);
        // When the injection itself was over (a restarted process, the heartbeat or the
        // link back): the arm's chain is faulted from the detection until the drives report
        // no fault after that.
        let mut undone: Option<f64> = None;
        match kind {
            FaultKind::Kill | FaultKind::Stop => {
                let p = before
                    .iter()
                    .find(|p| p.name == target)
                    .cloned()
                    .with_context(|| format!("no process `{target}`"))?;
                let pid = p.pid.with_context(|| format!("`{target}` has no pid"))?;
                let sig = if kind == FaultKind::Kill {
                    nix::sys::signal::Signal::SIGKILL
                } else {
                    nix::sys::signal::Signal::SIGSTOP
                };
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), sig)
                    .with_context(|| format!("signalling {target} ({pid})"))?;
                let detected = self.wait_until(timeout, |me| {
                    Ok(me.health_of(target).is_some_and(|q| {
                        q.pid != Some(pid) || q.state != "running" || q.restarts > p.restarts
                    }))
                })?;
                rec.detect_ms = ms(detected);
                if detected.is_some() {
                    let back = |me: &mut Self| {
                        me.health_of(target).is_some_and(|q| {
                            q.pid.is_some() && q.pid != Some(pid) && q.state == "running"
                        })
                    };
                    undone = self.wait_until(timeout, |me| Ok(back(me)))?;
                    let recovered = self.wait_recovered(timeout, back)?;
                    rec.recover_ms = ms(recovered);
                }
                if kind == FaultKind::Stop {
                    // Normally killed by the supervisor; never leave a stopped process.
                    let _ = nix::sys::signal::kill(
                        nix::unistd::Pid::from_raw(pid),
                        nix::sys::signal::Signal::SIGCONT,
                    );
                }
            }
            FaultKind::Heartbeat | FaultKind::DriveFault => {
                let node = target.trim_start_matches("node ");
                let cmd = if kind == FaultKind::Heartbeat {
                    format!("drop-heartbeat {node}")
                } else {
                    format!("fault {node} 2310")
                };
                let reply = self.sim.call(&cmd)?;
                anyhow::ensure!(reply.starts_with("ok"), "joint_sim: `{cmd}`: {reply}");
                let detected = self.wait_until(timeout, |me| Ok(me.fault_mask() != 0))?;
                rec.detect_ms = ms(detected);
                if kind == FaultKind::Heartbeat {
                    let until = t0 + 1.5;
                    self.wait_until(2.0, |me| Ok(me.clock.s() >= until))?;
                    self.sim.call(&format!("resume-heartbeat {node}"))?;
                    undone = Some(self.clock.s());
                }
                if detected.is_some() {
                    let recovered = self.wait_recovered(timeout, |_| true)?;
                    rec.recover_ms = ms(recovered);
                }
            }
            FaultKind::CanLink => {
                self.can.set(false)?;
                let detected = self.wait_until(timeout, |me| {
                    let arm = me.health_of("arm_driver");
                    Ok(me.fault_mask() != 0
                        || me.joint_states_age() > 0.2
                        || arm.is_some_and(|a| a.health != "running"))
                })?;
                rec.detect_ms = ms(detected);
                let until = t0 + 1.5;
                self.wait_until(2.0, |me| Ok(me.clock.s() >= until))?;
                self.can.set(true)?;
                undone = Some(self.clock.s());
                if detected.is_some() {
                    let recovered = self.wait_recovered(timeout, |_| true)?;
                    rec.recover_ms = ms(recovered);
                }
            }
            FaultKind::DiskFull => {
                let filler = self.rec_dir.join("soak-filler.bin");
                // No offload while the disk is to be full (it would free space).
                self.offload_paused = true;
                let written = fill(&filler)?;
                rec.note = format!("{:.0} MB filler", written as f64 / 1e6);
                let detected = self.wait_until(timeout, |me| {
                    Ok(me
                        .health_of("recorder")
                        .is_some_and(|r| r.health == "faulted" && r.detail.contains("disk full")))
                })?;
                rec.detect_ms = ms(detected);
                let removed = std::fs::remove_file(&filler)
                    .with_context(|| format!("removing {}", filler.display()));
                self.offload_paused = false;
                removed?;
                if detected.is_some() {
                    let recovered = self.wait_recovered(timeout, |_| true)?;
                    rec.recover_ms = ms(recovered);
                }
            }
            FaultKind::McapCorrupt => {
                let (detected, recovered, note) = self.corrupt_and_replay(timeout)?;
                rec.detect_ms = ms(detected);
                rec.recover_ms = ms(recovered);
                rec.note = note;
            }
        }
        let after = self.procs().unwrap_or_default();
        rec.collateral_restarts = after
            .iter()
            .filter(|a| a.name != target)
            .filter(|a| {
                before
                    .iter()
                    .find(|b| b.name == a.name)
                    .is_some_and(|b| a.restarts > b.restarts)
            })
            .map(|a| a.name.clone())
            .collect();
        if in_arm_chain(kind, target)
            && let (Some(d), Some(r)) = (rec.detect_ms, rec.recover_ms)
        {
            let detected = t0 + d / 1e3;
            let undone = undone.unwrap_or(detected).max(detected);
            let clear = {
                let o = self.observed.lock().expect("observer state");
                chain_clear(&o.mask_log, undone)
            };
            let (from, to) = (
                detected + 0.5,
                clear.unwrap_or(t0 + r / 1e3).min(t0 + r / 1e3),
            );
            rec.arm_excursion = Some(excursion(&self.joints, from, to));
        }
        Ok(rec)
    }

    /// `mcap_corrupt`: the newest closed recording, copied, with 64 bytes flipped in the
    /// middle of a chunk; its replay must fail cleanly (detected), its repair must read
    /// back and replay (recovered).
    fn corrupt_and_replay(
        &mut self,
        timeout: f64,
    ) -> anyhow::Result<(Option<f64>, Option<f64>, String)> {
        // Recordings rotate every 30 s: wait for a closed one.
        let mut closed = None;
        // The newest file before the one being written that its writer has finished (the
        // trailing magic comes last: a copy taken while the rotation still flushes a file
        // would be unfinished, not damaged; a file of a killed recorder stays unfinished).
        self.wait_until(45.0, |me| {
            let f = mcap_files(&me.rec_dir);
            closed = f
                .iter()
                .rev()
                .skip(1)
                .map(|(p, _)| p)
                .find(|p| ends_with_mcap_magic(p))
                .cloned();
            Ok(closed.is_some())
        })?;
        let Some(src) = closed else {
            return Ok((None, None, "no closed recording within 45 s".into()));
        };
        let work = self.inst.dir.join("mcap-fault");
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work)?;
        let bad = work.join("corrupt.mcap");
        std::fs::copy(&src, &bad).with_context(|| format!("copying {}", src.display()))?;
        let mut bytes = std::fs::read(&bad)?;
        let chunks = chunk_middles(&bytes);
        if chunks.is_empty() {
            return Ok((None, None, format!("{}: no chunk", src.display())));
        }
        let pick = self.rng.random_range(0..chunks.len());
        let at = chunks[pick];
        for b in &mut bytes[at..at + 64] {
            *b ^= 0xA5;
        }
        std::fs::write(&bad, &bytes)?;
        // Replays go to a pipeline of their own (nothing subscribes there).
        let replay_cfg = work.join("pipeline.toml");
        std::fs::copy(self.inst.cfg.join("pipeline.toml"), &replay_cfg)?;
        let tag = format!("{}r", self.inst.tag);
        patch_toml(&replay_cfg, |t| {
            let p = section(t, "pipeline");
            p.insert(
                "name".into(),
                toml::Value::String(format!("soak-replay-{tag}")),
            );
            p.insert("service_prefix".into(), toml::Value::String(tag.clone()));
            p.insert("iox_prefix".into(), toml::Value::String(format!("{tag}_")));
        })?;
        // No supervisor owns that pipeline: its iceoryx2 domain segment goes when the check
        // ends, whichever way (it stayed in /dev/shm after every soak run).
        let _domain = DomainRemoval(
            transport::LoadedConfig::load(&replay_cfg)
                .with_context(|| format!("{}", replay_cfg.display()))?
                .config
                .pipeline,
        );
        let recorder = std::env::current_exe()?
            .parent()
            .context("this binary's folder")?
            .join("recorder");
        let run = |args: &[&std::ffi::OsStr]| -> anyhow::Result<(bool, String)> {
            let out = Command::new(&recorder)
                .args(args)
                .env("RG_PIPELINE_CONFIG", &replay_cfg)
                .env("RUST_LOG", "warn")
                .current_dir(&self.inst.dir)
                .output()
                .with_context(|| format!("running {}", recorder.display()))?;
            let text = String::from_utf8_lossy(&out.stderr).into_owned()
                + &String::from_utf8_lossy(&out.stdout);
            Ok((out.status.success() && !text.contains("panicked"), text))
        };
        let t0 = self.clock.s();
        let (ok, text) = run(&["replay".as_ref(), "--fast".as_ref(), bad.as_os_str()])?;
        let last_line = |t: &str| t.lines().last().unwrap_or("").trim().to_string();
        // Replay skips a damaged chunk and names it.
        let damage = text
            .lines()
            .find(|l| l.contains("damaged"))
            .filter(|_| !text.contains("panicked"));
        let Some(damage) = damage else {
            return Ok((
                None,
                None,
                format!(
                    "replay of the corrupted copy (exit ok: {ok}) reported no damage: {}",
                    last_line(&text)
                ),
            ));
        };
        let detected = Some(self.clock.s());
        let tail = damage.char_indices().rev().nth(140).map_or(0, |(i, _)| i);
        let mut note = format!("replay: ...{}", &damage[tail..]);
        let fixed = work.join("repaired.mcap");
        let steps: [Vec<&std::ffi::OsStr>; 3] = [
            vec![
                "repair".as_ref(),
                bad.as_os_str(),
                "--out".as_ref(),
                fixed.as_os_str(),
            ],
            vec!["info".as_ref(), fixed.as_os_str()],
            vec!["replay".as_ref(), "--fast".as_ref(), fixed.as_os_str()],
        ];
        for step in &steps {
            let (ok, text) = run(step)?;
            let replay = step[0] == "replay";
            if !ok || (replay && text.contains("damaged")) || self.clock.s() - t0 > timeout {
                note += &format!(
                    "; `recorder {}` failed: {}",
                    step[0].to_string_lossy(),
                    last_line(&text)
                );
                return Ok((detected, None, note));
            }
        }
        let _ = std::fs::remove_dir_all(&work);
        note += "; repaired file reads and replays";
        Ok((detected, Some(self.clock.s()), note))
    }

    fn report(&self, s: &Settings) -> Report {
        let seconds = self.clock.s();
        let o = self.observed.lock().expect("observer state");
        let mut log = self.log.clone();
        let mut streams: BTreeMap<String, StreamSummary> = STREAMS
            .iter()
            .map(|(n, _)| {
                (
                    n.to_string(),
                    StreamSummary {
                        received: o.received.get(n).copied().unwrap_or(0),
                        ..Default::default()
                    },
                )
            })
            .collect();
        let mut faults: BTreeMap<FaultKind, KindSummary> = BTreeMap::new();
        let mut failures = self.failures.clone();
        let mut unaffected_total = 0;
        for loss in &o.losses {
            let active: Vec<usize> = log
                .iter()
                .enumerate()
                .filter(|(_, f)| {
                    let end = f.t_s + f.recover_ms.unwrap_or(self.timeout * 2e3) / 1e3 + 3.0;
                    loss.t >= f.t_s - 0.2 && loss.t <= end
                })
                .map(|(i, _)| i)
                .collect();
            let owner = active
                .iter()
                .copied()
                .find(|&i| affected_streams(log[i].kind, &log[i].target).contains(&loss.stream));
            let st = streams.entry(loss.stream.to_string()).or_default();
            match owner {
                Some(i) => {
                    st.lost_affected += loss.n;
                    log[i].frames_lost_affected += loss.n;
                }
                None => {
                    st.lost_unaffected += loss.n;
                    unaffected_total += loss.n;
                    for &i in &active {
                        faults
                            .entry(log[i].kind)
                            .or_default()
                            .frames_lost_unaffected += loss.n;
                    }
                    let during: Vec<String> = active
                        .iter()
                        .map(|&i| format!("{} {}", log[i].kind.name(), log[i].target))
                        .collect();
                    failures.push(format!(
                        "{} `{}` frame(s) lost at {:.1} s ({})",
                        loss.n,
                        loss.stream,
                        loss.t,
                        if during.is_empty() {
                            "no fault active".to_string()
                        } else {
                            format!("during {}", during.join(", "))
                        }
                    ));
                }
            }
        }
        let mut unexpected = Vec::new();
        // Drive faults should come from injected faults (of the arm's chain, or the death of
        // joint_sim, whose restarted drives boot where the driver does not expect them).
        for &(t, mask) in &o.drive_faults {
            let explained = log.iter().any(|f| {
                let end = f.t_s + f.recover_ms.unwrap_or(self.timeout * 2e3) / 1e3 + 3.0;
                let chain = in_arm_chain(f.kind, &f.target) || f.target == "joint_sim";
                chain && t >= f.t_s - 0.2 && t <= end
            });
            if !explained {
                unexpected.push(UnexpectedFault {
                    t_s: t,
                    fault_mask: mask,
                });
            }
        }
        let mut arm_moved = 0;
        for f in &log {
            let k = faults.entry(f.kind).or_default();
            k.injected += 1;
            k.detected += u32::from(f.detect_ms.is_some());
            k.recovered += u32::from(f.recover_ms.is_some());
            let what = format!("{} {} at {:.1} s", f.kind.name(), f.target, f.t_s);
            if f.detect_ms.is_none() {
                failures.push(format!("{what}: not detected ({})", f.note));
            } else if f.recover_ms.is_none() {
                failures.push(format!("{what}: not recovered ({})", f.note));
            }
            if !f.collateral_restarts.is_empty() {
                failures.push(format!(
                    "{what}: other processes restarted: {}",
                    f.collateral_restarts.join(", ")
                ));
            }
            if f.arm_excursion.is_some_and(|e| e > ARM_STILL) {
                arm_moved += 1;
                failures.push(format!(
                    "{what}: a joint moved {:.4} while the arm's chain was faulted",
                    f.arm_excursion.unwrap_or(0.0)
                ));
            }
        }
        for (kind, k) in faults.iter_mut() {
            let mut r: Vec<f64> = log
                .iter()
                .filter(|f| f.kind == *kind)
                .filter_map(|f| f.recover_ms)
                .collect();
            r.sort_by(f64::total_cmp);
            k.recover_ms_median = (!r.is_empty()).then(|| r[r.len() / 2]);
            k.recover_ms_max = r.last().copied();
        }
        for kind in &s.faults {
            if !faults.contains_key(kind) {
                failures.push(format!(
                    "no `{}` fault was injected (soak too short?)",
                    kind.name()
                ));
            }
        }
        Report {
            pass: failures.is_empty(),
            seconds,
            seed: s.seed,
            faults,
            frames_lost_unaffected: unaffected_total,
            arm_moved_during_fault: arm_moved,
            unexpected_drive_faults: unexpected,
            streams,
            cycles: o.cycles.clone(),
            budget: self.budget.budget(seconds),
            log,
            failures,
        }
    }
}

/// How long the pipeline must stay healthy to count as recovered, s.
const STABLE_S: f64 = 2.0;

/// A joint that stays within this (rad or m) did not move.
const ARM_STILL: f64 = 2e-3;

/// The first time at or after `undone` at which the drives reported no fault (the state at
/// `undone` carried forward from the log's last entry before it).
fn chain_clear(mask_log: &[(f64, u32)], undone: f64) -> Option<f64> {
    let at_undone = mask_log.iter().rev().find(|(t, _)| *t <= undone);
    if at_undone.is_some_and(|(_, m)| *m == 0) {
        return Some(undone);
    }
    mask_log
        .iter()
        .find(|(t, m)| *t >= undone && *m == 0)
        .map(|(t, _)| *t)
}

/// Largest range of any drive's position over the samples in `[from, to]`.
fn excursion(samples: &[(f64, Vec<(u8, f64)>)], from: f64, to: f64) -> f64 {
    let mut range: BTreeMap<u8, (f64, f64)> = BTreeMap::new();
    for (t, p) in samples.iter().filter(|(t, _)| *t >= from && *t <= to) {
        let _ = t;
        for &(n, x) in p {
            let e = range.entry(n).or_insert((x, x));
            e.0 = e.0.min(x);
            e.1 = e.1.max(x);
        }
    }
    range.values().map(|(lo, hi)| hi - lo).fold(0.0, f64::max)
}

/// Writes zeros to `path` until the file system is full; the bytes written.
fn fill(path: &Path) -> anyhow::Result<u64> {
    let mut f =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let block = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        match f.write(&block) {
            Ok(0) => break,
            Ok(k) => n += k as u64,
            Err(e) if e.raw_os_error() == Some(libc::ENOSPC) => break,
            Err(e) => return Err(e).with_context(|| format!("filling {}", path.display())),
        }
    }
    let _ = f.sync_all();
    Ok(n)
}

/// Removes the iceoryx2 domain segment of the pipeline when dropped, once none of its nodes
/// is alive (as the supervisor does for the pipelines it runs).
struct DomainRemoval(transport::config::PipelineSection);

impl Drop for DomainRemoval {
    fn drop(&mut self) {
        if let Err(e) = transport::cleanup::remove_domain_if_unused(&self.0) {
            tracing::warn!("soak: the replay pipeline's shared memory is left behind: {e}");
        }
    }
}

/// Offsets of the middle of every chunk record's body of at least 1 KiB, in file order
/// (the walk stops at a record whose length leaves the file).
fn chunk_middles(b: &[u8]) -> Vec<usize> {
    const MAGIC: usize = 8;
    let mut out = Vec::new();
    let mut pos = MAGIC;
    while pos + 9 <= b.len() {
        let op = b[pos];
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let body = pos + 9;
        let Some(end) = usize::try_from(len).ok().and_then(|l| body.checked_add(l)) else {
            break;
        };
        if end > b.len() {
            break;
        }
        if op == 0x06 && len >= 1024 {
            out.push(body + (end - body) / 2);
        }
        pos = end;
    }
    out
}

/// The report as tables (stdout).
pub fn print_report(r: &Report) {
    println!(
        "soak: {:.0} s, seed {}: {}",
        r.seconds,
        r.seed,
        if r.pass { "PASS" } else { "FAIL" }
    );
    println!(
        "{:<13} {:>8} {:>8} {:>9} {:>14} {:>11} {:>17}",
        "fault",
        "injected",
        "detected",
        "recovered",
        "recover median",
        "recover max",
        "lost (unaffected)"
    );
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0} ms"));
    for (k, s) in &r.faults {
        println!(
            "{:<13} {:>8} {:>8} {:>9} {:>14} {:>11} {:>17}",
            k.name(),
            s.injected,
            s.detected,
            s.recovered,
            ms(s.recover_ms_median),
            ms(s.recover_ms_max),
            s.frames_lost_unaffected
        );
    }
    println!(
        "{:<13} {:>10} {:>14} {:>16}",
        "stream", "received", "lost (fault)", "lost (unaffected)"
    );
    for (n, s) in &r.streams {
        println!(
            "{:<13} {:>10} {:>14} {:>16}",
            n, s.received, s.lost_affected, s.lost_unaffected
        );
    }
    let c = &r.cycles;
    println!(
        "procedure cycles: {} started, {} done, {} failed, {} interrupted by faults",
        c.started, c.done, c.failed, c.interrupted
    );
    let mut reasons: Vec<(&String, &u32)> = c.reasons.iter().collect();
    reasons.sort_by(|a, b| b.1.cmp(a.1));
    for (why, n) in reasons.iter().take(6) {
        println!("  {n:>4} x {why}");
    }
    let b = &r.budget;
    println!(
        "{:<16} {:>9} {:>12} {:>12}",
        "process", "CPU cores", "peak RSS MB", "peak PSS MB"
    );
    for (n, p) in &b.processes {
        println!(
            "{:<16} {:>9.3} {:>12.1} {:>12.1}",
            n, p.cpu_cores, p.rss_peak_mb, p.pss_peak_mb
        );
    }
    println!(
        "{:<16} {:>9.3} {:>12.1} {:>12.1}   (peaks of the sums)",
        "total", b.cpu_total_cores, b.rss_total_peak_mb, b.pss_total_peak_mb
    );
    println!(
        "shared memory (peak, allocated): {:.1} MB; recording: {:.2} MB/s",
        b.shm_peak_mb, b.recording_mb_s
    );
    if !r.unexpected_drive_faults.is_empty() {
        let at: Vec<String> = r
            .unexpected_drive_faults
            .iter()
            .map(|u| format!("{:.1} s ({:#x})", u.t_s, u.fault_mask))
            .collect();
        println!(
            "unexpected drive faults (no injection explains them; acknowledged and recovered): {}",
            at.join(", ")
        );
    }
    for f in &r.failures {
        println!("FAILED: {f}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_counts_as_closed_once_it_ends_with_the_magic() {
        let dir = std::env::temp_dir().join(format!("rg-soak-magic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("r.mcap");
        let mut b = b"\x89MCAP0\r\n".to_vec();
        b.extend_from_slice(&[0x06, 0xff, 0xff, 0xff]);
        std::fs::write(&p, &b).unwrap();
        assert!(!ends_with_mcap_magic(&p), "an unfinished chunk at the end");
        b.extend_from_slice(b"\x89MCAP0\r\n");
        std::fs::write(&p, &b).unwrap();
        assert!(ends_with_mcap_magic(&p));
        assert!(!ends_with_mcap_magic(&dir.join("missing.mcap")));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn fault_kinds_parse_by_name_and_reject_others() {
        for k in FaultKind::ALL {
            assert_eq!(FaultKind::parse(k.name()), Ok(k));
        }
        let e = FaultKind::parse("flood").unwrap_err();
        assert!(e.contains("flood") && e.contains("disk_full"), "{e}");
    }

    #[test]
    fn losses_are_attributed_to_the_streams_downstream_of_a_fault() {
        assert_eq!(
            affected_streams(FaultKind::Kill, "camera_ingest"),
            ["depth", "labels"]
        );
        assert_eq!(
            affected_streams(FaultKind::Stop, "segmentation"),
            ["labels"]
        );
        assert!(affected_streams(FaultKind::Kill, "fusion").is_empty());
        assert!(affected_streams(FaultKind::DiskFull, "recordings").is_empty());
        assert_eq!(
            affected_streams(FaultKind::CanLink, "vcan0"),
            ["joint_states"]
        );
        assert!(in_arm_chain(FaultKind::Kill, "arm_driver"));
        assert!(!in_arm_chain(FaultKind::Kill, "joint_sim"));
        assert!(in_arm_chain(FaultKind::DriveFault, "node 2"));
    }

    #[test]
    fn the_chain_clears_when_the_drives_report_no_fault_after_the_injection_is_over() {
        // Faulted at 1, injection over at 2, reset clears it at 3.5, a new fault at 9.
        let log = [(0.0, 0), (1.0, 0x4), (3.5, 0), (9.0, 0x7f)];
        assert_eq!(chain_clear(&log, 2.0), Some(3.5));
        // Already clear when the injection ended (a fault that did not latch).
        let log = [(0.0, 0), (1.0, 0x4), (1.5, 0)];
        assert_eq!(chain_clear(&log, 2.0), Some(2.0));
        // Never cleared.
        assert_eq!(chain_clear(&[(1.0, 0x4)], 2.0), None);
    }

    #[test]
    fn excursion_is_the_largest_range_of_any_drive_in_the_window() {
        let s = vec![
            (0.0, vec![(1, 0.0), (2, 5.0)]),
            (1.0, vec![(1, 0.001), (2, 5.0)]),
            (2.0, vec![(1, 0.0005), (2, 5.01)]),
            (3.0, vec![(1, 9.0), (2, 5.0)]),
        ];
        assert!((excursion(&s, 0.5, 2.5) - 0.01).abs() < 1e-12);
        assert!((excursion(&s, 0.0, 1.5) - 0.001).abs() < 1e-12);
        assert_eq!(excursion(&s, 10.0, 11.0), 0.0);
    }

    #[test]
    fn the_chunk_of_an_mcap_file_is_found_and_bounds_are_checked() {
        let mut b = b"\x89MCAP0\r\n".to_vec();
        // Header record (op 1, 4 bytes), then a chunk (op 6, 2000 bytes).
        b.push(0x01);
        b.extend_from_slice(&4u64.to_le_bytes());
        b.extend_from_slice(&[0; 4]);
        let chunk_body = b.len() + 9;
        b.push(0x06);
        b.extend_from_slice(&2000u64.to_le_bytes());
        b.extend_from_slice(&[0; 2000]);
        let second = b.len() + 9;
        b.push(0x06);
        b.extend_from_slice(&1024u64.to_le_bytes());
        b.extend_from_slice(&[0; 1024]);
        assert_eq!(chunk_middles(&b), vec![chunk_body + 1000, second + 512]);
        // A length beyond the file is not followed.
        let mut t = b[..chunk_body + 100].to_vec();
        assert!(chunk_middles(&t).is_empty());
        t[9..17].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(chunk_middles(&t).is_empty());
    }
}
