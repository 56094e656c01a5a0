//! The rescue-grasp supervisor: starts the processes of a pipeline file, watches them, and
//! restarts a failed one without disturbing the others.
//!
//! - Exits are noticed at once ([`reaper`]: a blocking `waitid` thread, no polling).
//! - Hangs are noticed by a missed heartbeat deadline (each process publishes
//!   `health/<name>` from its main loop) and handled by SIGTERM, a grace period, SIGKILL,
//!   then a restart.
//! - Before a restart the dead process's iceoryx2 resources are removed
//!   ([`transport::cleanup::remove_dead_nodes`]); other processes' ports are untouched.
//! - Restart policy per process ([`restart`]): never / on-failure / always, exponential
//!   back-off, a restart budget per window; a process that exhausts it is marked failed and
//!   the rest keep running, unless it is critical: then the pipeline is stopped safely.
//! - `status` and `stop` are served on a Unix socket ([`control`]).
#![warn(missing_docs)]

pub mod control;
pub mod launch;
pub mod notify;
pub mod reaper;
pub mod restart;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{RecvTimeoutError, Sender, channel};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use nix::sys::signal::{Signal, kill};
use nix::sys::wait::{WaitStatus, waitpid};
use nix::unistd::Pid;
use shared_types::{HealthState, ProcessHealth};
use transport::config::health_topic_config;
use transport::{IoxService, LoadedConfig, ProcessSpec, Subscriber};

use control::{Incoming, ProcessStatus, Request, Response};
use restart::{Decision, Outcome, RestartTracker};

/// Why the supervisor could not run or had to stop the pipeline.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// The pipeline config is unusable.
    #[error(transparent)]
    Config(#[from] transport::ConfigError),
    /// iceoryx2 could not be set up.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
    /// The control socket could not be served.
    #[error(transparent)]
    Control(#[from] control::ControlError),
    /// A critical process failed for good; the pipeline was stopped safely.
    #[error("critical process `{name}` failed ({reason}); the pipeline was stopped safely")]
    CriticalFailure {
        /// The process.
        name: String,
        /// Why it failed.
        reason: String,
    },
    /// Signal handlers could not be installed.
    #[error("cannot install signal handlers: {0}")]
    Signals(std::io::Error),
}

/// Options of `supervisor run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The pipeline file.
    pub config_path: PathBuf,
    /// Folder handed to the recorder (`RG_RECORDINGS_DIR`).
    pub recordings: PathBuf,
}

enum Event {
    Exited(reaper::ChildExited),
    Control(Incoming),
    Signal(i32),
}

/// Lifecycle of one managed process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    /// Not started yet: waiting for the processes in `after`.
    Waiting,
    /// Spawned, no heartbeat yet.
    Starting,
    /// Heartbeating.
    Running,
    /// Exited; restart scheduled.
    BackingOff,
    /// SIGTERM sent, waiting for the exit (SIGKILL after the grace period).
    Stopping,
    /// Gave up on it.
    Failed,
    /// Not running and not to be restarted.
    Stopped,
}

impl State {
    fn label(self) -> &'static str {
        match self {
            State::Waiting | State::Starting => "starting",
            State::Running => "running",
            State::BackingOff => "backing-off",
            State::Stopping => "stopping",
            State::Failed => "failed",
            State::Stopped => "stopped",
        }
    }
}

struct Managed {
    spec: ProcessSpec,
    binary: Result<PathBuf, String>,
    state: State,
    pid: Option<Pid>,
    spawned_at: Option<Instant>,
    last_heartbeat: Option<Instant>,
    running_since: Option<Instant>,
    health: Option<HealthState>,
    health_detail: String,
    detail: String,
    tracker: RestartTracker,
    last_exit: Option<String>,
    start_count: u32,
    kill_at: Option<Instant>,
    terminated_for_fault: bool,
    start_at: Option<Instant>,
    health_sub: Subscriber<ProcessHealth>,
    heartbeat_deadline: Duration,
    startup_timeout: Duration,
}

struct Supervisor {
    config: LoadedConfig,
    recordings: PathBuf,
    procs: Vec<Managed>,
    reaper: reaper::ReaperHandle,
    shutting_down: bool,
    critical_failure: Option<(String, String)>,
    grace: Duration,
    workdir: PathBuf,
}

/// Runs the pipeline until `stop`, SIGTERM or SIGINT (returns `Ok`), or until a critical
/// process fails for good (returns [`SupervisorError::CriticalFailure`] after stopping the
/// rest). On return nothing of the pipeline is left in shared memory.
pub fn run(opts: RunOptions) -> Result<(), SupervisorError> {
    let config = LoadedConfig::load(&opts.config_path)?;
    let cfg = &config.config;
    tracing::info!(pipeline = %cfg.pipeline.name, config = %config.path.display(), "starting supervisor");

    let search = launch::BinarySearch::new(config.dir(), cfg.supervisor.bin_dir.as_deref());
    let enabled: Vec<&ProcessSpec> = cfg.processes.iter().filter(|p| p.enabled).collect();
    if cfg.supervisor.build_missing {
        let mut missing: Vec<String> = enabled
            .iter()
            .filter(|p| !p.binary.contains('/') && search.resolve(&p.binary).is_err())
            .map(|p| p.package_name().to_string())
            .collect();
        missing.sort();
        missing.dedup();
        // Runs cargo as a child; must happen before the reaper claims all children.
        if let Err(e) = launch::build_missing(&missing) {
            tracing::error!("{e}; the processes whose binary is missing will be marked failed");
        }
    }

    // Stale state of an earlier run that was killed: dead nodes of this pipeline.
    let cleaned = transport::cleanup::remove_dead_nodes(&cfg.pipeline)?;
    if cleaned > 0 {
        tracing::warn!(
            cleaned,
            "removed iceoryx2 resources of dead processes of an earlier run"
        );
    }

    let iox = transport::iox_config(&cfg.pipeline)?;
    let node = NodeBuilder::new()
        .name(&"supervisor".try_into().expect("valid node name"))
        .config(&iox)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<IoxService>()
        .map_err(|e| transport::TransportError::Node {
            message: format!("{e:?}"),
        })?;

    let (tx, rx) = channel::<Event>();
    let _control = control::serve(
        &cfg.pipeline.control_socket_path(),
        tx.clone(),
        Event::Control,
    )?;
    install_signals(tx.clone())?;
    let reaper = reaper::start(tx.clone(), Event::Exited);

    let health_cfg = health_topic_config();
    let mut procs = Vec::new();
    for spec in &cfg.processes {
        let service = cfg.health_service_name(&spec.name);
        let health_sub = transport::open_subscriber::<ProcessHealth>(
            &node,
            &format!("health/{}", spec.name),
            &service,
            &health_cfg,
        )?;
        let (state, detail) = if spec.enabled {
            (State::Waiting, String::new())
        } else {
            (
                State::Stopped,
                "disabled in the pipeline config".to_string(),
            )
        };
        procs.push(Managed {
            binary: search.resolve(&spec.binary),
            state,
            pid: None,
            spawned_at: None,
            last_heartbeat: None,
            running_since: None,
            health: None,
            health_detail: String::new(),
            detail,
            tracker: RestartTracker::new(spec.restart.clone()),
            last_exit: None,
            start_count: 0,
            kill_at: None,
            terminated_for_fault: false,
            start_at: None,
            health_sub,
            heartbeat_deadline: Duration::from_millis(
                spec.heartbeat_deadline_ms
                    .unwrap_or(cfg.supervisor.heartbeat_deadline_ms),
            ),
            startup_timeout: Duration::from_millis(
                spec.startup_timeout_ms
                    .unwrap_or(cfg.supervisor.startup_timeout_ms),
            ),
            spec: spec.clone(),
        });
    }

    let tick = Duration::from_millis(cfg.supervisor.tick_ms);
    let grace = Duration::from_millis(cfg.supervisor.shutdown_grace_ms);
    let mut sup = Supervisor {
        recordings: opts.recordings,
        procs,
        reaper,
        shutting_down: false,
        critical_failure: None,
        grace,
        workdir: std::env::current_dir().unwrap_or_else(|_| PathBuf::from(".")),
        config,
    };
    drop(tx);

    let mut systemd = notify::Notifier::from_env();
    let mut stopping_sent = false;
    loop {
        match rx.recv_timeout(tick) {
            Ok(ev) => sup.handle(ev),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while let Ok(ev) = rx.try_recv() {
            sup.handle(ev);
        }
        sup.poll_heartbeats();
        sup.check_deadlines();
        if let Some(n) = systemd.as_mut() {
            n.tick(Instant::now());
            let enabled = sup.procs.iter().filter(|m| m.spec.enabled);
            if !n.is_ready() && enabled.clone().all(|m| m.state == State::Running) {
                n.ready(&format!("{} processes running", enabled.count()));
            }
            if sup.shutting_down && !stopping_sent {
                n.stopping();
                stopping_sent = true;
            }
        }
        if !sup.shutting_down {
            sup.start_ready();
        } else if sup.procs.iter().all(|m| m.pid.is_none()) {
            break;
        }
    }

    let pipeline = sup.config.config.pipeline.clone();
    let outcome = sup.critical_failure.take();
    drop(sup);
    drop(node);
    match transport::cleanup::remove_domain_if_unused(&pipeline) {
        Ok(true) => {}
        Ok(false) => tracing::warn!("a process of the pipeline is still alive; shared memory kept"),
        Err(e) => tracing::warn!("cleanup: {e}"),
    }
    let left = transport::cleanup::residue(&pipeline);
    if !left.is_empty() {
        tracing::warn!(?left, "iceoryx2 files of the pipeline remain");
    }
    tracing::info!("pipeline stopped");
    match outcome {
        Some((name, reason)) => Err(SupervisorError::CriticalFailure { name, reason }),
        None => Ok(()),
    }
}

fn install_signals(tx: Sender<Event>) -> Result<(), SupervisorError> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let mut signals =
        signal_hook::iterator::Signals::new([SIGINT, SIGTERM]).map_err(SupervisorError::Signals)?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                if tx.send(Event::Signal(sig)).is_err() {
                    return;
                }
            }
        })
        .map_err(SupervisorError::Signals)?;
    Ok(())
}

fn describe_exit(status: WaitStatus) -> (String, Outcome) {
    match status {
        WaitStatus::Exited(_, 0) => ("exit code 0".into(), Outcome::Clean),
        WaitStatus::Exited(_, code) => (format!("exit code {code}"), Outcome::Failure),
        WaitStatus::Signaled(_, sig, core) => (
            format!(
                "signal {}{}",
                sig.as_str(),
                if core { " (core dumped)" } else { "" }
            ),
            Outcome::Failure,
        ),
        other => (format!("{other:?}"), Outcome::Failure),
    }
}

impl Supervisor {
    fn handle(&mut self, ev: Event) {
        match ev {
            Event::Exited(e) => self.on_exit(e.pid),
            Event::Control(Incoming { request, reply }) => {
                let ok = match request {
                    Request::Status => true,
                    Request::Stop => {
                        tracing::info!("stop requested over the control socket");
                        self.begin_shutdown();
                        true
                    }
                };
                let _ = reply.send(Response {
                    ok,
                    pipeline: self.config.config.pipeline.name.clone(),
                    processes: self.status(),
                    message: String::new(),
                });
            }
            Event::Signal(sig) => {
                tracing::info!(signal = sig, "termination signal received");
                self.begin_shutdown();
            }
        }
    }

    fn on_exit(&mut self, pid: Pid) {
        let status = waitpid(pid, None);
        self.reaper.acknowledge();
        let Ok(status) = status else { return };
        let now = Instant::now();
        let Some(i) = self.procs.iter().position(|m| m.pid == Some(pid)) else {
            tracing::debug!(%pid, ?status, "reaped a child that is not a pipeline process");
            return;
        };
        let (text, mut outcome) = describe_exit(status);
        // Remove the dead instance's iceoryx2 ports before anything else (and before a new
        // instance opens the same services); the other processes are not affected.
        if let Err(e) = transport::cleanup::remove_dead_nodes(&self.config.config.pipeline) {
            tracing::warn!("cleanup after {} exited: {e}", self.procs[i].spec.name);
        }
        let shutting_down = self.shutting_down;
        let m = &mut self.procs[i];
        if m.terminated_for_fault {
            outcome = Outcome::Failure;
        }
        let healthy_for = m
            .running_since
            .map(|t| now.duration_since(t))
            .unwrap_or_default();
        m.pid = None;
        m.last_exit = Some(text.clone());
        m.kill_at = None;
        m.spawned_at = None;
        m.running_since = None;
        m.last_heartbeat = None;
        m.health = None;
        if shutting_down {
            m.state = State::Stopped;
            tracing::info!(process = %m.spec.name, %pid, exit = %text, "stopped");
            return;
        }
        let was_fault = m.terminated_for_fault;
        m.terminated_for_fault = false;
        match m.tracker.on_exit(now, outcome, healthy_for) {
            Decision::Restart { after } => {
                tracing::warn!(process = %m.spec.name, %pid, exit = %text, restart_in_ms = after.as_millis() as u64, "process ended; restarting");
                m.state = State::BackingOff;
                m.start_at = Some(now + after);
                if !was_fault {
                    m.detail = format!("ended with {text}");
                }
            }
            Decision::Stop => {
                tracing::info!(process = %m.spec.name, %pid, exit = %text, "process ended");
                m.state = State::Stopped;
                m.detail = format!("ended with {text}");
            }
            Decision::Fail { reason } => {
                tracing::error!(process = %m.spec.name, %pid, exit = %text, %reason, "process failed for good");
                m.state = State::Failed;
                m.detail = format!("{reason}; last {text}");
                if m.spec.critical {
                    let name = m.spec.name.clone();
                    self.critical_failure = Some((name, reason));
                    self.begin_shutdown();
                }
            }
        }
    }

    fn spawn(&mut self, i: usize) {
        let now = Instant::now();
        let start_count = self.procs[i].start_count + 1;
        let m = &mut self.procs[i];
        let binary = match &m.binary {
            Ok(b) => b.clone(),
            Err(msg) => {
                tracing::error!(process = %m.spec.name, "{msg}");
                m.state = State::Failed;
                m.detail = msg.clone();
                self.fail_critical(i);
                return;
            }
        };
        let mut env = BTreeMap::new();
        env.insert(
            transport::ENV_PIPELINE_CONFIG.to_string(),
            self.config.path.display().to_string(),
        );
        env.insert(transport::ENV_PROCESS_NAME.to_string(), m.spec.name.clone());
        env.insert(
            transport::ENV_START_COUNT.to_string(),
            start_count.to_string(),
        );
        env.insert(
            transport::ENV_RECORDINGS_DIR.to_string(),
            self.recordings.display().to_string(),
        );
        match launch::spawn(&m.spec, &binary, &env, &self.workdir) {
            Ok(pid) => {
                self.reaper.child_spawned();
                tracing::info!(process = %m.spec.name, %pid, start = start_count, "spawned");
                m.pid = Some(pid);
                m.state = State::Starting;
                m.spawned_at = Some(now);
                m.start_count = start_count;
                m.start_at = None;
            }
            Err(e) => {
                let msg = format!("cannot start {}: {e}", binary.display());
                tracing::error!(process = %m.spec.name, "{msg}");
                m.state = State::Failed;
                m.detail = msg;
                self.fail_critical(i);
            }
        }
    }

    fn fail_critical(&mut self, i: usize) {
        if self.procs[i].spec.critical && self.critical_failure.is_none() {
            self.critical_failure = Some((
                self.procs[i].spec.name.clone(),
                self.procs[i].detail.clone(),
            ));
            self.begin_shutdown();
        }
    }

    fn start_ready(&mut self) {
        let now = Instant::now();
        for i in 0..self.procs.len() {
            let ready = match self.procs[i].state {
                State::Waiting => {
                    let waiting_for: Vec<String> = self.procs[i]
                        .spec
                        .after
                        .iter()
                        .filter(|dep| {
                            self.procs
                                .iter()
                                .find(|p| &p.spec.name == *dep)
                                .map(|p| p.state)
                                != Some(State::Running)
                        })
                        .cloned()
                        .collect();
                    self.procs[i].detail = if waiting_for.is_empty() {
                        String::new()
                    } else {
                        format!("waiting for {}", waiting_for.join(", "))
                    };
                    waiting_for.is_empty()
                }
                State::BackingOff => self.procs[i].start_at.is_some_and(|t| now >= t),
                _ => false,
            };
            if ready {
                self.spawn(i);
            }
        }
    }

    fn poll_heartbeats(&mut self) {
        let now = Instant::now();
        for m in &mut self.procs {
            loop {
                match m.health_sub.receive() {
                    Ok(Some(h)) => {
                        if m.pid.map(|p| p.as_raw() as u32) != Some(h.pid) {
                            continue; // a late heartbeat of an earlier instance
                        }
                        m.last_heartbeat = Some(now);
                        m.health = h.state().ok();
                        m.health_detail = h.detail.as_str().to_string();
                        if m.state == State::Starting {
                            m.state = State::Running;
                            m.running_since = Some(now);
                            m.detail.clear();
                            tracing::info!(process = %m.spec.name, "running");
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        tracing::warn!(process = %m.spec.name, "heartbeat receive failed: {e}");
                        break;
                    }
                }
            }
        }
    }

    fn check_deadlines(&mut self) {
        let now = Instant::now();
        for i in 0..self.procs.len() {
            let m = &self.procs[i];
            let hung = match m.state {
                State::Starting => m
                    .spawned_at
                    .filter(|t| now.duration_since(*t) > m.startup_timeout)
                    .map(|_| {
                        format!(
                            "no heartbeat within the startup timeout of {} ms",
                            m.startup_timeout.as_millis()
                        )
                    }),
                State::Running => m
                    .last_heartbeat
                    .filter(|t| now.duration_since(*t) > m.heartbeat_deadline)
                    .map(|t| {
                        format!(
                            "heartbeat missed for {} ms (deadline {} ms)",
                            now.duration_since(t).as_millis(),
                            m.heartbeat_deadline.as_millis()
                        )
                    }),
                State::Stopping => {
                    if let (Some(kill_at), Some(pid)) = (m.kill_at, m.pid)
                        && now >= kill_at
                    {
                        tracing::warn!(process = %m.spec.name, %pid, "grace period over; SIGKILL");
                        let _ = kill(pid, Signal::SIGKILL);
                        self.procs[i].kill_at = None;
                    }
                    None
                }
                _ => None,
            };
            if let Some(reason) = hung {
                let m = &mut self.procs[i];
                tracing::warn!(process = %m.spec.name, "{reason}; terminating");
                m.detail = reason;
                m.terminated_for_fault = true;
                self.terminate(i);
            }
        }
    }

    /// SIGTERM (and SIGCONT, so that a stopped process can act on it), SIGKILL after the grace.
    fn terminate(&mut self, i: usize) {
        let grace = self.grace;
        let m = &mut self.procs[i];
        if let Some(pid) = m.pid {
            let _ = kill(pid, Signal::SIGTERM);
            let _ = kill(pid, Signal::SIGCONT);
            m.state = State::Stopping;
            m.kill_at = Some(Instant::now() + grace);
        }
    }

    fn begin_shutdown(&mut self) {
        if self.shutting_down {
            return;
        }
        self.shutting_down = true;
        tracing::info!("stopping the pipeline");
        // Consumers first (reverse file order), all within one grace period.
        for i in (0..self.procs.len()).rev() {
            match self.procs[i].state {
                State::Waiting | State::BackingOff => {
                    self.procs[i].state = State::Stopped;
                    self.procs[i].start_at = None;
                }
                State::Starting | State::Running => self.terminate(i),
                State::Stopping | State::Failed | State::Stopped => {}
            }
        }
    }

    fn status(&self) -> Vec<ProcessStatus> {
        let now = Instant::now();
        self.procs
            .iter()
            .map(|m| ProcessStatus {
                name: m.spec.name.clone(),
                pid: m.pid.map(|p| p.as_raw()),
                state: m.state.label().into(),
                restarts: m.tracker.total_restarts(),
                last_exit: m.last_exit.clone(),
                uptime_s: m.spawned_at.map(|t| now.duration_since(t).as_secs_f64()),
                heartbeat_age_ms: m
                    .last_heartbeat
                    .map(|t| now.duration_since(t).as_secs_f64() * 1e3),
                health: m.health.map(|h| format!("{h:?}").to_lowercase()),
                detail: if !m.detail.is_empty() {
                    m.detail.clone()
                } else {
                    m.health_detail.clone()
                },
                critical: m.spec.critical,
            })
            .collect()
    }
}

/// The default pipeline file: `config/pipeline.toml` below the current folder, or, under
/// `cargo run`, below the workspace root.
pub fn default_config_path() -> PathBuf {
    let local = PathBuf::from("config/pipeline.toml");
    if local.exists() {
        return local;
    }
    if let Some(dir) = std::env::var_os("CARGO_MANIFEST_DIR") {
        let p = Path::new(&dir).join("../config/pipeline.toml");
        if p.exists() {
            return p;
        }
    }
    local
}
