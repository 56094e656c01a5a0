//! `arm_driver`: the CANopen arm driver as a pipeline process.
//!
//! Thin wiring of the `arm_driver` library: config files, the bus, the pipeline topics
//! (`trajectory`, `operator_commands` in; `joint_states`, the raw CAN log out), heartbeat
//! and an orderly quick stop on SIGTERM.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use arm_driver::config::DriverConfig;
use arm_driver::driver::{
    CheckedTrajectory, Driver, DriverSettings, FrameUse, JointSample, TrajectoryCheck,
};
use arm_driver::trajectory::{Trajectory, TrajectoryError};
use canbus::{
    BusKind, CanBus, CanFrameLog, Event, LinkState, LoggedFrame, LoggedFrameExt, log_flags,
};
use canopen::config::NetworkConfig;
use clap::Parser;
use shared_types::{
    FrameId, HealthState, JointState, JointTrajectory, MAX_JOINTS, Name, OperatorCommand,
};
use transport::{Input, Publisher, Runtime};

/// A pass of the loop, or a late wake-up, longer than this is logged with where the time
/// went (the heartbeat watch is 100 ms; this finds the stalls that trip it).
const STALL_REPORT: Duration = Duration::from_millis(20);

/// Received frames handled per wake-up at most (7 drives answer each SYNC with one TPDO
/// each; a stalled loop finds tens of them waiting).
const RX_BATCH: usize = 64;

const ABOUT: &str = "CANopen (CiA 402) arm driver: brings the drives up, streams trajectories \
at the SYNC rate, publishes joint states.";

const LONG_ABOUT: &str = "CANopen (CiA 402) arm driver: brings the drives up, streams \
trajectories at the SYNC rate, publishes joint states.

It joins the pipeline named by RG_PIPELINE_CONFIG (default config/pipeline.toml) as \
RG_PROCESS_NAME (default arm_driver). It brings every drive of the network file \
(config/canopen.toml) to Operation Enabled in cyclic synchronous position mode, is the SYNC \
producer, executes JointTrajectory messages from topic `trajectory` (checked against the \
limits first), publishes JointState on `joint_states` from the drives' TPDOs and every CAN \
frame on the raw log topic (`can_log_topic`, default `can_frames`).

It quick-stops the drives on a lost heartbeat, an EMCY, error frames or bus-off, an \
OperatorCommand Abort on `operator_commands`, and SIGTERM (then exits 0). An OperatorCommand \
Reset clears a latched stop. The bus is `[can] bus = \"virtual\" | \"socketcan\"` and \
`interface` in config/arm_driver.toml.";

#[derive(Parser, Debug)]
#[command(version, about = ABOUT, long_about = LONG_ABOUT)]
struct Args {
    /// The driver config (TOML). Default: arm_driver.toml next to the pipeline file named
    /// by RG_PIPELINE_CONFIG, else config/arm_driver.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override of `[can] interface`.
    #[arg(long)]
    interface: Option<String>,
    /// Override of `[can] bus`: virtual or socketcan.
    #[arg(long, value_parser = <BusKind as std::str::FromStr>::from_str)]
    bus: Option<BusKind>,
    /// Override of `sync_rate_hz` (250..=1000).
    #[arg(long)]
    sync_rate_hz: Option<f64>,
}

/// A trajectory for the check thread: the copied message (trajectory, `header.stamp_ns`,
/// point count) or why it could not be copied, the driver's snapshot, `CLOCK_REALTIME`.
type TrajectoryJob = (
    Result<(Trajectory, u64, u32), TrajectoryError>,
    TrajectoryCheck,
    u64,
);

/// Batches every frame the driver sends and receives into `CanFrameLog` samples.
struct FrameLog {
    publisher: Option<Publisher<CanFrameLog>>,
    iface: String,
    frames: Vec<LoggedFrame>,
    oldest: Option<Instant>,
    dropped: u32,
}

impl FrameLog {
    fn push(&mut self, f: LoggedFrame, now: Instant) {
        if self.publisher.is_none() {
            return;
        }
        self.oldest.get_or_insert(now);
        self.frames.push(f);
        if self.frames.len() >= canbus::MAX_LOGGED_FRAMES {
            self.flush();
        }
    }

    fn flush_if_due(&mut self, now: Instant) {
        if self
            .oldest
            .is_some_and(|t| now.duration_since(t) >= Duration::from_millis(10))
        {
            self.flush();
        }
    }

    fn flush(&mut self) {
        self.oldest = None;
        let Some(p) = &self.publisher else { return };
        if self.frames.is_empty() {
            return;
        }
        let n = self.frames.len();
        let r = p.loan().and_then(|mut s| {
            s.header.stamp_ns = shared_types::now_ns();
            s.header.frame_id = FrameId::truncating(&self.iface);
            s.source_id = u64::from(std::process::id());
            s.frame_count = n as u32;
            s.dropped_frames = self.dropped;
            s.frames[..n].copy_from_slice(&self.frames);
            s.send()
        });
        if r.is_err() {
            self.dropped = self.dropped.saturating_add(n as u32);
        }
        self.frames.clear();
    }
}

fn publish_state(
    p: &Publisher<JointState>,
    names: &[String],
    s: &JointSample,
) -> anyhow::Result<()> {
    p.publish_with(|m| {
        m.header.stamp_ns = s.stamp_ns;
        m.header.frame_id = FrameId::truncating("base_link");
        let n = s.position.len().min(MAX_JOINTS);
        m.joint_count = n as u32;
        m.fault_mask = s.fault_mask;
        for (i, name) in names.iter().enumerate().take(n) {
            m.names[i] = Name::truncating(name);
            m.position[i] = s.position[i];
            m.velocity[i] = s.velocity[i];
            m.effort[i] = s.effort[i];
        }
    })?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    transport::init_logging();
    let args = Args::parse();
    let config_path = args
        .config
        .clone()
        .unwrap_or_else(|| transport::config::default_process_config("arm_driver.toml"));
    let mut config: DriverConfig = transport::config::load_toml(&config_path)?;
    if let Some(i) = &args.interface {
        config.can.interface.clone_from(i);
    }
    if let Some(b) = args.bus {
        config.can.bus = b;
    }
    if let Some(r) = args.sync_rate_hz {
        config.sync_rate_hz = r;
    }
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    let base = config_path.parent().unwrap_or(Path::new("."));
    let network_path = base.join(&config.network);
    let network = transport::config::load_toml::<NetworkConfig>(&network_path)?
        .validate(MAX_JOINTS)
        .map_err(|e| anyhow::anyhow!("{}: {e}", network_path.display()))?;
    let settings = DriverSettings {
        sync_period: config.sync_period(),
        limits: config.limits.clone(),
        bring_up: config.bring_up.clone(),
        shutdown_timeout: Duration::from_millis(config.shutdown_timeout_ms.into()),
    };
    let mut driver = Driver::new(&network, settings, Instant::now()).with_context(|| {
        format!(
            "{}: the driver cannot run this network",
            network_path.display()
        )
    })?;
    let names: Vec<String> = driver.axes().map(|a| a.name.clone()).collect();

    // Checking a trajectory samples all of it at the SYNC rate (thousands of samples): a
    // thread with normal scheduling does it (started before the loop turns real-time, so
    // it does not inherit SCHED_FIFO), the loop only starts the checked trajectory.
    let (check_tx, check_rx) = std::sync::mpsc::channel::<TrajectoryJob>();
    let (checked_tx, checked) =
        std::sync::mpsc::channel::<(u32, Result<CheckedTrajectory, TrajectoryError>)>();
    std::thread::Builder::new()
        .name("trajectory-check".into())
        .spawn(move || {
            for (parsed, check, now_ns) in check_rx {
                let (points, r) = match parsed {
                    Ok((traj, stamp_ns, points)) => {
                        (points, check.run_parsed(traj, stamp_ns, now_ns))
                    }
                    Err(e) => (0, Err(e)),
                };
                if checked_tx.send((points, r)).is_err() {
                    break;
                }
            }
        })
        .context("starting the trajectory check thread")?;
    let rt = Runtime::from_env("arm_driver").context("joining the pipeline")?;
    let trajectories = rt.subscriber::<JointTrajectory>("trajectory")?;
    let operator = rt.subscriber::<OperatorCommand>("operator_commands")?;
    let states = rt.publisher::<JointState>("joint_states")?;
    let mut log = FrameLog {
        publisher: if config.can_log_topic.is_empty() {
            None
        } else {
            Some(rt.publisher::<CanFrameLog>(&config.can_log_topic)?)
        },
        iface: config.can.interface.clone(),
        frames: Vec::with_capacity(canbus::MAX_LOGGED_FRAMES),
        oldest: None,
        dropped: 0,
    };
    let prefix = rt.config().config.pipeline.service_prefix.clone();
    let mut bus = canbus::open_bus(&config.can, rt.node(), &prefix)
        .with_context(|| format!("opening CAN interface {}", config.can.interface))?;
    if bus.link() == LinkState::Down {
        driver.on_link(false, Instant::now());
    }
    tracing::info!(
        drives = names.len(),
        interface = %config.can.interface,
        bus = ?config.can.bus,
        sync_rate_hz = config.sync_rate_hz,
        "driving"
    );
    // Everything the loop needs is mapped now: pin it before the first cycle. Locking
    // faults every page in (about 0.1 s in the test VM); it runs before the loop turns
    // real-time, so it does not hold the CPU from other SCHED_FIFO processes (the
    // simulated drives on the same computer) for that long.
    canbus::lock_memory_if(config.lock_memory);
    if let Err(e) = canbus::set_realtime_priority(config.realtime_priority) {
        tracing::warn!(
            "cannot run with SCHED_FIFO priority {}: {e}; the driver runs with normal scheduling",
            config.realtime_priority
        );
    }
    let heartbeat_period = rt.config().config.pipeline.heartbeat_period();
    let mut next_heartbeat = Instant::now();
    let mut losses = canbus::LossLog::default();
    // The pipeline inputs are checked at most once per millisecond, not on every wake-up
    // of the loop (a 1 kHz cycle wakes it several times).
    let mut next_input = Instant::now();
    let mut out = Vec::new();
    let mut watch = canbus::LoopWatch::new(STALL_REPORT, Instant::now());
    loop {
        let now = Instant::now();
        watch.begin(now);
        if transport::shutdown_requested() {
            driver.request_shutdown(now);
        }
        if driver.shutdown_complete(now) {
            break;
        }
        if now >= next_input {
            next_input = now + Duration::from_millis(1);
            while let Some(t) = trajectories.receive()? {
                // Only the valid points are copied (the message has room for thousands).
                let parsed = Trajectory::from_message(&t, names.len())
                    .map(|p| (p, t.header.stamp_ns, t.point_count));
                check_tx
                    .send((parsed, driver.trajectory_check(), shared_types::now_ns()))
                    .context("the trajectory check thread ended")?;
            }
            while let Some(c) = operator.receive()? {
                match c.kind() {
                    Ok(kind) => driver.on_operator(kind, now),
                    Err(e) => tracing::warn!("operator command: {e}"),
                }
            }
            watch.mark("pipeline inputs", Instant::now());
        }
        while let Ok((points, r)) = checked.try_recv() {
            match driver.start_trajectory(r, now) {
                Ok(id) => tracing::info!(id, points, "executing trajectory"),
                Err(e) => {
                    rt.count_error();
                    tracing::warn!("{e}");
                }
            }
        }
        driver.poll(now, &mut out);
        watch.mark("driver", Instant::now());
        if !out.is_empty() {
            // One batch per wake-up (the cycle's RPDOs and SYNC: one system call).
            let stamp_ns = shared_types::now_ns();
            for f in out.drain(..) {
                match bus.send(&f) {
                    Ok(()) => log.push(LoggedFrame::from_frame(&f, stamp_ns, log_flags::TX), now),
                    Err(canbus::BusError::Down(_)) => {}
                    Err(e) => {
                        rt.count_error();
                        tracing::warn!("{e}");
                    }
                }
            }
            match bus.flush() {
                Ok(()) | Err(canbus::BusError::Down(_)) => {}
                Err(e) => {
                    rt.count_error();
                    tracing::warn!("{e}");
                }
            }
            watch.mark("send", Instant::now());
        }
        if let Some(s) = driver.take_sample() {
            publish_state(&states, &names, &s)?;
            watch.mark("joint states", Instant::now());
        }
        for e in driver.take_events() {
            tracing::warn!("{e}");
        }
        if now >= next_heartbeat {
            next_heartbeat = now + heartbeat_period;
            let (state, detail) = driver.health(now);
            let lost = bus.stats().rx_lost;
            losses.update(lost);
            rt.set_state(state, &format!("{detail} lost={lost}"));
            rt.heartbeat().context("heartbeat")?;
            trajectories.drain_wakeups();
            operator.drain_wakeups();
            watch.mark("health", Instant::now());
        }
        log.flush_if_due(now);
        watch.mark("frame log", Instant::now());
        if let Some(stall) = watch.end() {
            tracing::warn!("{stall}");
        }
        let deadline = driver.next_deadline().min(next_heartbeat);
        let mut timeout = deadline.saturating_duration_since(Instant::now());
        // Handle everything that is pending before the next deadline check, in batches of
        // at most RX_BATCH frames; what is left waits for the next wake-up, and meanwhile no
        // heartbeat counts as lost (it may be waiting too).
        let mut pending = true;
        for i in 0..RX_BATCH {
            let Some(ev) = bus.recv(timeout).context("CAN bus")? else {
                pending = false;
                if i == 0
                    && let Some(stall) = watch.woke(deadline, Instant::now())
                {
                    tracing::warn!("{stall}");
                }
                break;
            };
            timeout = Duration::ZERO;
            let now = Instant::now();
            match ev {
                Event::Frame { frame, stamp_ns } => {
                    let used = driver.on_frame(&frame, now, stamp_ns);
                    let flags = if used == FrameUse::Used {
                        0
                    } else {
                        log_flags::IGNORED
                    };
                    log.push(LoggedFrame::from_frame(&frame, stamp_ns, flags), now);
                }
                Event::Error { error, stamp_ns } => {
                    driver.on_error_frame(&error, now);
                    log.push(LoggedFrame::from_error(&error, stamp_ns, 0), now);
                }
                Event::Link(state) => driver.on_link(state == LinkState::Up, now),
            }
        }
        driver.set_rx_backlog(pending, Instant::now());
    }
    log.flush();
    let (_, detail) = driver.health(Instant::now());
    rt.set_state(HealthState::Stopping, &detail);
    let _ = rt.heartbeat();
    if bus.link() == LinkState::Up {
        tracing::info!("drives quick-stopped; terminated in order");
    } else {
        tracing::warn!("terminated with the CAN link down: the drives stop on their RPDO time-out");
    }
    Ok(())
}
