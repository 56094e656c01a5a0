//! `joint_sim`: simulated arm drives and gripper on a CAN bus, as a pipeline process.
//!
//! Thin wiring of the `joint_sim` library: config files, the bus, the control socket, the
//! pipeline heartbeat.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use canbus::{BusKind, CanBus, Event};
use canopen::config::NetworkConfig;
use clap::Parser;
use joint_sim::config::SimConfig;
use joint_sim::control::FaultCommand;
use joint_sim::sim::Simulator;
use shared_types::HealthState;
use transport::Runtime;

const ABOUT: &str = "Simulated CiA 402 arm drives and gripper on a CAN bus (SocketCAN or the \
virtual bus), with fault injection.";

const LONG_ABOUT: &str = "Simulated CiA 402 arm drives and gripper on a CAN bus (SocketCAN or \
the virtual bus), with fault injection.

It joins the pipeline named by RG_PIPELINE_CONFIG (default config/pipeline.toml) as \
RG_PROCESS_NAME (default joint_sim), simulates every drive of the network file \
(config/canopen.toml) on the bus of its config ([can] bus = \"virtual\" | \"socketcan\", \
interface) and heartbeats to the supervisor.

Faults are injected from [[fault]] entries of the config, from --fault AT_MS:COMMAND, or at \
run time by sending a command as one datagram to the control socket (--control PATH), which \
answers with one datagram, e.g. with socat:

  echo 'drop-heartbeat 3' | socat - UNIX-SENDTO:/tmp/joint_sim.sock,bind=/tmp/me.sock

Commands: drop-heartbeat N, resume-heartbeat N, fault N [HEXCODE], block N, unblock N, \
slow N MS, silence N, unsilence N, reset N, clear, status (N: node id or `all`).";

#[derive(Parser, Debug)]
#[command(version, about = ABOUT, long_about = LONG_ABOUT)]
struct Args {
    /// The simulator config (TOML). Default: joint_sim.toml next to the pipeline file named
    /// by RG_PIPELINE_CONFIG, else config/joint_sim.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override of `[can] interface`.
    #[arg(long)]
    interface: Option<String>,
    /// Override of `[can] bus`: virtual or socketcan.
    #[arg(long, value_parser = <BusKind as std::str::FromStr>::from_str)]
    bus: Option<BusKind>,
    /// Unix datagram socket for runtime fault injection (overrides `control_socket`).
    #[arg(long)]
    control: Option<PathBuf>,
    /// A fault at a time after start, AT_MS:COMMAND, e.g. `2000:drop-heartbeat 3`
    /// (repeatable).
    #[arg(long = "fault", value_parser = FaultCommand::parse_scheduled)]
    faults: Vec<(u64, FaultCommand)>,
}

/// A pass of the loop, or a late wake-up, longer than this is logged with where the time
/// went (the arm driver's heartbeat watch is 100 ms; this finds the stalls that trip it).
const STALL_REPORT: Duration = Duration::from_millis(20);

/// How often the control socket is read (and the longest wait of the loop).
const CONTROL_POLL: Duration = Duration::from_millis(5);

/// The control socket: commands in, replies out, never blocking the loop.
struct Control {
    socket: UnixDatagram,
    path: PathBuf,
}

impl Control {
    fn bind(path: &Path) -> anyhow::Result<Self> {
        let _ = std::fs::remove_file(path);
        let socket = UnixDatagram::bind(path)
            .with_context(|| format!("binding the control socket {}", path.display()))?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            path: path.to_path_buf(),
        })
    }

    fn poll(&self, sim: &mut Simulator, now: Instant) {
        let mut buf = [0u8; 512];
        while let Ok((n, from)) = self.socket.recv_from(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]);
            let reply = match FaultCommand::parse(text.trim()) {
                Ok(cmd) => {
                    // Injections are warnings; the read-only status query is not.
                    if cmd == FaultCommand::Status {
                        tracing::debug!("control: status");
                    } else {
                        tracing::warn!("control: {}", text.trim());
                    }
                    sim.apply(cmd, now)
                }
                Err(e) => format!("error: {e}"),
            };
            if let Some(p) = from.as_pathname() {
                let _ = self.socket.send_to(reply.as_bytes(), p);
            }
        }
    }
}

impl Drop for Control {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn main() -> anyhow::Result<()> {
    transport::init_logging();
    let args = Args::parse();
    let config_path = args
        .config
        .clone()
        .unwrap_or_else(|| transport::config::default_process_config("joint_sim.toml"));
    let mut config: SimConfig = transport::config::load_toml(&config_path)?;
    if let Some(i) = &args.interface {
        config.can.interface.clone_from(i);
    }
    if let Some(b) = args.bus {
        config.can.bus = b;
    }
    let mut schedule = config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    schedule.extend(args.faults.iter().copied());
    let base = config_path.parent().unwrap_or(Path::new("."));
    let network_path = base.join(&config.network);
    let network = transport::config::load_toml::<NetworkConfig>(&network_path)?
        .validate(shared_types::MAX_JOINTS)
        .map_err(|e| anyhow::anyhow!("{}: {e}", network_path.display()))?;

    let rt = Runtime::from_env("joint_sim").context("joining the pipeline")?;
    let prefix = rt.config().config.pipeline.service_prefix.clone();
    let mut bus = canbus::open_bus(&config.can, rt.node(), &prefix)
        .with_context(|| format!("opening CAN interface {}", config.can.interface))?;
    let control = args
        .control
        .as_ref()
        .or(config.control_socket.as_ref())
        .map(|p| Control::bind(p))
        .transpose()?;
    let mut sim = Simulator::new(&network, &config.sim, schedule, Instant::now());
    tracing::info!(
        drives = network.axes.len(),
        interface = %config.can.interface,
        bus = ?config.can.bus,
        "simulating"
    );
    // Locking faults every page in: before turning real-time, so that the driver's loop on
    // the same computer is not held up meanwhile.
    canbus::lock_memory_if(config.lock_memory);
    if let Err(e) = canbus::set_realtime_priority(config.realtime_priority) {
        tracing::warn!(
            "cannot run with SCHED_FIFO priority {}: {e}; the simulator runs with normal scheduling",
            config.realtime_priority
        );
    }
    rt.set_state(HealthState::Running, "");
    let heartbeat_period = rt.config().config.pipeline.heartbeat_period();
    let mut next_heartbeat = Instant::now();
    let mut losses = canbus::LossLog::default();
    // Fault injection commands are read every few ms, not on every wake-up: a 1 kHz cycle
    // wakes the loop at least twice.
    let mut next_control = Instant::now();
    let mut out = Vec::new();
    let mut tx_errors = 0u64;
    let mut watch = canbus::LoopWatch::new(STALL_REPORT, Instant::now());
    while !transport::shutdown_requested() {
        let now = Instant::now();
        watch.begin(now);
        if let Some(c) = &control
            && now >= next_control
        {
            next_control = now + CONTROL_POLL;
            c.poll(&mut sim, now);
            watch.mark("control socket", Instant::now());
        }
        sim.poll(now, &mut out);
        watch.mark("drives", Instant::now());
        if !out.is_empty() {
            // The answers of every drive to one SYNC leave in one batch.
            for f in out.drain(..) {
                if bus.send(&f).is_err() {
                    tx_errors += 1;
                }
            }
            if bus.flush().is_err() {
                tx_errors += 1;
            }
            watch.mark("send", Instant::now());
        }
        if now >= next_heartbeat {
            next_heartbeat = now + heartbeat_period;
            let drives = sim.drives();
            let enabled = drives
                .iter()
                .filter(|d| d.power_state().is_enabled())
                .count();
            let stats = bus.stats();
            losses.update(stats.rx_lost);
            rt.set_state(
                HealthState::Running,
                &format!(
                    "drives={} enabled={enabled} link={:?} rx={} tx={} tx_errors={tx_errors} \
                     foreign={} lost={}",
                    drives.len(),
                    bus.link(),
                    stats.rx_frames,
                    stats.tx_frames,
                    sim.foreign_frames(),
                    stats.rx_lost
                ),
            );
            rt.heartbeat().context("heartbeat")?;
            watch.mark("health", Instant::now());
        }
        if let Some(stall) = watch.end() {
            tracing::warn!("{stall}");
        }
        let mut deadline = sim
            .next_deadline()
            .unwrap_or(now + CONTROL_POLL)
            .min(next_heartbeat)
            .min(now + CONTROL_POLL);
        if control.is_some() {
            deadline = deadline.min(next_control);
        }
        // Everything pending in one go: a SYNC cycle's RPDOs and SYNC are handled before
        // the drives' answers are sent (one batch).
        let mut timeout = deadline.saturating_duration_since(Instant::now());
        for i in 0..64 {
            match bus.recv(timeout) {
                Ok(Some(Event::Frame { frame, .. })) => sim.on_frame(&frame, Instant::now()),
                Ok(Some(Event::Error { error, .. })) => tracing::debug!("{error}"),
                Ok(Some(Event::Link(state))) => tracing::warn!("link {state:?}"),
                Ok(None) => {
                    if i == 0
                        && let Some(stall) = watch.woke(deadline, Instant::now())
                    {
                        tracing::warn!("{stall}");
                    }
                    break;
                }
                Err(e) => bail!("CAN bus: {e}"),
            }
            timeout = Duration::ZERO;
        }
    }
    rt.set_state(HealthState::Stopping, "termination requested");
    let _ = rt.heartbeat();
    tracing::info!("terminated in order");
    Ok(())
}
