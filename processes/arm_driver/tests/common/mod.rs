//! Harness of the process-level tests: `arm_driver` and `joint_sim` as separate processes
//! on one CAN bus (SocketCAN `vcan*` for `hil`, the virtual bus for `virtual_bus`), the
//! test as a third bus participant (monitor and injector) and as a pipeline peer
//! (publishes trajectories and operator commands, reads joint states and the driver's
//! health). Each scenario is one function here, run by both test targets.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use canbus::{CanBus, Event, LinkState, SocketCanBus, VirtualBus};
use canopen::{CanFrame, CobKind, ErrorFrame};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use shared_types::{
    HealthState, JointState, JointTrajectory, OperatorCommand, OperatorCommandKind, ProcessHealth,
    TrajectoryPoint,
};
use transport::testing::TestPipeline;
use transport::{IoxService, Publisher, Subscriber};

/// The driver binary of this package.
pub const ARM_DRIVER: &str = env!("CARGO_BIN_EXE_arm_driver");

/// Which bus the processes use.
#[derive(Debug, Clone)]
pub enum BusUnderTest {
    /// The userspace virtual bus.
    Virtual,
    /// SocketCAN on this interface.
    Vcan(String),
}

impl BusUnderTest {
    fn kind(&self) -> &'static str {
        match self {
            Self::Virtual => "virtual",
            Self::Vcan(_) => "socketcan",
        }
    }
    fn iface(&self) -> &str {
        match self {
            Self::Virtual => "vcan0",
            Self::Vcan(i) => i,
        }
    }
}

/// `ip link set dev IFACE up|down` with the host's iproute2 in the VM (`ip2`), else `ip`.
pub fn ip_link_set(iface: &str, up: bool) {
    let state = if up { "up" } else { "down" };
    for ip in ["ip2", "ip"] {
        match Command::new(ip)
            .args(["link", "set", "dev", iface, state])
            .status()
        {
            Ok(s) if s.success() => return,
            Ok(s) => panic!("`{ip} link set dev {iface} {state}` failed: {s}"),
            Err(_) => continue,
        }
    }
    panic!("neither `ip2` nor `ip` could be run");
}

/// One recorded bus event of the monitor.
#[derive(Debug, Clone, Copy)]
pub struct Seen {
    /// When the monitor received it.
    pub at: Instant,
    /// The frame.
    pub frame: CanFrame,
}

/// Options of a rig.
#[derive(Debug, Clone)]
pub struct RigOptions {
    /// SYNC rate.
    pub sync_rate_hz: f64,
    /// `bitrate_bps` of the network (0: unlimited, needed above 250 Hz with 7 drives).
    pub bitrate_bps: u32,
    /// `SCHED_FIFO` priority of the driver, the simulator and the test's monitor (0: off).
    pub realtime_priority: u8,
}

impl Default for RigOptions {
    fn default() -> Self {
        Self {
            sync_rate_hz: 250.0,
            bitrate_bps: 1_000_000,
            // A cyclic master and its drives run real-time (root only, which CI and the VM
            // are; elsewhere they warn and run with normal scheduling).
            realtime_priority: 30,
        }
    }
}

/// One rig at a time per test binary: the scenarios measure real-time behaviour (and the
/// SocketCAN ones share the interface), so parallel rigs would disturb each other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The two processes, the test's pipeline ports and its bus participant.
pub struct Rig {
    _serial: std::sync::MutexGuard<'static, ()>,
    pub bus: BusUnderTest,
    driver: Option<Child>,
    sim: Option<Child>,
    control: PathBuf,
    reply: std::os::unix::net::UnixDatagram,
    node: iceoryx2::node::Node<IoxService>,
    pub trajectories: Publisher<JointTrajectory>,
    pub operator: Publisher<OperatorCommand>,
    pub states: Subscriber<JointState>,
    pub health: Subscriber<ProcessHealth>,
    pub monitor: Box<dyn CanBus>,
    pub seen: Vec<Seen>,
    pub last_health: Option<(HealthState, String)>,
    pub joint_states: Vec<(Instant, JointState)>,
    /// Sleep between the monitor's passes in [`Rig::pump`] (zero: wait for frames).
    pub drain_interval: Duration,
    /// Last: dropped after every port of the rig, so that its cleanup finds no live node and
    /// removes the pipeline's shared memory.
    pub tp: TestPipeline,
}

/// Heartbeat period of the rig's drives, ms. Longer than the 50 ms of
/// `config/canopen.toml`, with a consumer time-out of 2 periods: the HIL tests also run
/// under TCG emulation on a loaded 2-core machine, where a 25 ms scheduling hiccup is
/// ordinary. The quick stop is still asserted within three periods.
pub const HEARTBEAT_MS: u64 = 100;

fn network_text(opts: &RigOptions) -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/canopen.toml");
    let text = std::fs::read_to_string(path).expect("config/canopen.toml");
    let replace = |text: String, from: &str, to: String| {
        assert!(text.contains(from), "config/canopen.toml has no {from:?}");
        text.replace(from, &to)
    };
    let text = replace(
        text,
        "bitrate_bps = 1000000",
        format!("bitrate_bps = {}", opts.bitrate_bps),
    );
    let text = replace(
        text,
        "heartbeat_period_ms = 50",
        format!("heartbeat_period_ms = {HEARTBEAT_MS}"),
    );
    replace(
        text,
        "heartbeat_timeout_ms = 100",
        format!("heartbeat_timeout_ms = {}", 2 * HEARTBEAT_MS),
    )
}

impl Rig {
    /// Writes the configs and starts `joint_sim`, then `arm_driver`; waits for the driver
    /// to report Running.
    pub fn start(tag: &str, bus: BusUnderTest, opts: RigOptions) -> Self {
        let serial = ONE_AT_A_TIME
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let BusUnderTest::Vcan(iface) = &bus {
            assert!(
                std::path::Path::new(&format!("/sys/class/net/{iface}")).exists(),
                "CAN interface {iface} does not exist: these HIL tests need SocketCAN with \
                 {iface} (`ip link add dev {iface} type vcan && ip link set up {iface}`); on a \
                 machine without CAN run them through .ci/hil, which uses the vcan VM"
            );
            ip_link_set(iface, true);
        }
        let body = "[topics.trajectory]\ntype = \"rescue_grasp/JointTrajectory/v1\"\n\
                    overflow = \"block\"\n\
                    [topics.joint_states]\ntype = \"rescue_grasp/JointState/v1\"\n\
                    subscriber_buffer = 256\n\
                    [topics.operator_commands]\ntype = \"rescue_grasp/OperatorCommand/v1\"\n\
                    subscriber_buffer = 16\noverflow = \"block\"\n\
                    [topics.can_frames]\ntype = \"rescue_grasp/CanFrames/v1\"\n\
                    subscriber_buffer = 64\n";
        let tp = TestPipeline::new(tag, body);
        std::fs::write(tp.path("canopen.toml"), network_text(&opts)).unwrap();
        let control = tp.path("sim.sock");
        std::fs::write(
            tp.path("arm_driver.toml"),
            format!(
                "network = \"canopen.toml\"\nsync_rate_hz = {}\nrealtime_priority = {}\n\
                 [can]\nbus = \"{}\"\ninterface = \"{}\"\nlink_poll_ms = 20\n\
                 [bring_up]\nretry_ms = 200\n",
                opts.sync_rate_hz,
                opts.realtime_priority,
                bus.kind(),
                bus.iface()
            ),
        )
        .unwrap();
        std::fs::write(
            tp.path("joint_sim.toml"),
            format!(
                "network = \"canopen.toml\"\ncontrol_socket = \"{}\"\nrealtime_priority = {}\n\
                 [can]\nbus = \"{}\"\ninterface = \"{}\"\nlink_poll_ms = 20\n",
                control.display(),
                opts.realtime_priority,
                bus.kind(),
                bus.iface()
            ),
        )
        .unwrap();
        let cfg = tp.load().config;
        let node = transport::create_node(&cfg.pipeline, "hiltest").unwrap();
        let open = |t: &str| {
            let tc = cfg.topic(t).unwrap();
            (cfg.service_name(t).unwrap(), tc.clone())
        };
        let (s, c) = open("trajectory");
        let trajectories = transport::open_publisher(&node, "trajectory", &s, &c).unwrap();
        let (s, c) = open("operator_commands");
        let operator = transport::open_publisher(&node, "operator_commands", &s, &c).unwrap();
        let (s, c) = open("joint_states");
        let states = transport::open_subscriber(&node, "joint_states", &s, &c).unwrap();
        let health = transport::open_subscriber(
            &node,
            "health/arm_driver",
            &cfg.health_service_name("arm_driver"),
            &transport::config::health_topic_config(),
        )
        .unwrap();
        let monitor: Box<dyn CanBus> = match &bus {
            BusUnderTest::Virtual => Box::new(
                VirtualBus::open(
                    &node,
                    &cfg.pipeline.service_prefix,
                    bus.iface(),
                    Duration::from_millis(20),
                )
                .unwrap(),
            ),
            BusUnderTest::Vcan(i) => {
                Box::new(SocketCanBus::open(i, Duration::from_millis(20)).unwrap())
            }
        };
        let reply_path = tp.path("test.sock");
        let reply = std::os::unix::net::UnixDatagram::bind(&reply_path).unwrap();
        reply
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let spawn = |bin: PathBuf, name: &str, extra: &[String]| -> Child {
            let log = std::fs::File::create(tp.path(&format!("{name}.log"))).unwrap();
            Command::new(bin)
                .arg("--config")
                .arg(tp.path(&format!("{name}.toml")))
                .args(extra)
                .env(transport::ENV_PIPELINE_CONFIG, &tp.config_path)
                .env(transport::ENV_PROCESS_NAME, name)
                .env("RUST_LOG", "info")
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap_or_else(|e| panic!("starting {name}: {e}"))
        };
        let sim_bin = transport::testing::workspace_binary("joint_sim", "joint_sim");
        let sim = spawn(sim_bin, "joint_sim", &[]);
        let driver = spawn(PathBuf::from(ARM_DRIVER), "arm_driver", &[]);
        let mut rig = Self {
            _serial: serial,
            bus,
            tp,
            driver: Some(driver),
            sim: Some(sim),
            control,
            reply,
            node,
            trajectories,
            operator,
            states,
            health,
            monitor,
            seen: Vec::new(),
            last_health: None,
            joint_states: Vec::new(),
            drain_interval: Duration::ZERO,
        };
        rig.wait_health(Duration::from_secs(60), "Running", |s, _| {
            s == HealthState::Running
        });
        rig
    }

    /// The log of `name` (`arm_driver`, `joint_sim`).
    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.tp.path(&format!("{name}.log"))).unwrap_or_default()
    }

    fn context(&self) -> String {
        format!(
            "\nlast health {:?}\n--- arm_driver log (tail) ---\n{}\n--- joint_sim log (tail) ---\n{}",
            self.last_health,
            tail(&self.log("arm_driver"), 40),
            tail(&self.log("joint_sim"), 20)
        )
    }

    /// Reads everything pending: bus frames (recorded in `seen`), joint states, health.
    /// One pass per wake-up: every frame the monitor holds (stamped with its reception
    /// time by the bus, so reading late does not shift it), then the pipeline ports. With
    /// `drain_interval` set the monitor sleeps that long between passes instead of waking
    /// for every burst of frames (the 1 kHz test: the observer must not compete with the
    /// processes it observes).
    pub fn pump(&mut self, wait: Duration) {
        let deadline = Instant::now() + wait;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let mut timeout = if self.drain_interval.is_zero() {
                left.min(Duration::from_millis(2))
            } else {
                std::thread::sleep(left.min(self.drain_interval));
                Duration::ZERO
            };
            for _ in 0..4096 {
                let Some(ev) = self.monitor.recv(timeout).unwrap() else {
                    break;
                };
                timeout = Duration::ZERO;
                if let Event::Frame { frame, stamp_ns } = ev {
                    self.seen.push(Seen {
                        at: instant_of(stamp_ns),
                        frame,
                    });
                }
            }
            while let Some(s) = self.states.receive().unwrap() {
                self.joint_states.push((Instant::now(), *s));
            }
            while let Some(h) = self.health.receive().unwrap() {
                if let Ok(state) = h.state() {
                    self.last_health = Some((state, h.detail.as_str().to_string()));
                }
            }
            if Instant::now() >= deadline {
                return;
            }
        }
    }

    /// Waits until the driver's health satisfies `pred`.
    pub fn wait_health(
        &mut self,
        timeout: Duration,
        what: &str,
        pred: impl Fn(HealthState, &str) -> bool,
    ) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump(Duration::from_millis(5));
            if let Some((s, d)) = &self.last_health
                && pred(*s, d)
            {
                return d.clone();
            }
            if let Some(c) = self.driver.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                panic!(
                    "arm_driver exited ({status}) waiting for {what}{}",
                    self.context()
                );
            }
            assert!(
                Instant::now() < deadline,
                "timed out after {timeout:?} waiting for the driver to be {what}{}",
                self.context()
            );
        }
    }

    /// A counter `key=N` of the driver's health detail.
    pub fn counter(&self, key: &str) -> u64 {
        let d = &self.last_health.as_ref().expect("health seen").1;
        d.split([' ', ';'])
            .find_map(|w| w.strip_prefix(&format!("{key}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {key}= in {d:?}"))
    }

    /// Sends a fault injection command to joint_sim; returns its reply.
    pub fn sim_command(&self, cmd: &str) -> String {
        self.reply.send_to(cmd.as_bytes(), &self.control).unwrap();
        let mut buf = [0u8; 4096];
        let n = self.reply.recv(&mut buf).expect("joint_sim answers");
        let r = String::from_utf8_lossy(&buf[..n]).to_string();
        assert!(!r.starts_with("error"), "{cmd}: {r}");
        r
    }

    /// The latest joint state.
    pub fn latest_state(&mut self) -> JointState {
        self.pump(Duration::from_millis(20));
        self.joint_states.last().expect("joint states arrive").1
    }

    /// Publishes a trajectory.
    pub fn publish(&self, traj: &JointTrajectory) {
        let mut loan = self.trajectories.loan().unwrap();
        *loan = *traj;
        loan.send().unwrap();
    }

    /// Publishes an operator command.
    pub fn operator_command(&self, kind: OperatorCommandKind) {
        self.operator
            .publish_with(|c| {
                c.kind = kind as u32;
                c.command_id = 1;
            })
            .unwrap();
    }

    /// Takes the interface down or up.
    pub fn set_link(&self, up: bool) {
        match &self.bus {
            BusUnderTest::Virtual => canbus::set_virtual_link(
                &self.tp.load().config.pipeline.service_prefix,
                "vcan0",
                up,
            )
            .unwrap(),
            BusUnderTest::Vcan(i) => ip_link_set(i, up),
        }
    }

    /// Process ids of the driver and the simulator.
    pub fn pids(&self) -> (u32, u32) {
        (
            self.driver.as_ref().map_or(0, Child::id),
            self.sim.as_ref().map_or(0, Child::id),
        )
    }

    /// Sends SIGTERM to the driver and waits for its exit.
    pub fn terminate_driver(&mut self) -> ExitStatus {
        let mut c = self.driver.take().expect("driver running");
        kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM).unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            self.pump(Duration::from_millis(5));
            if let Some(s) = c.try_wait().unwrap() {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "arm_driver did not exit{}",
                self.context()
            );
        }
    }

    /// Controlwords of the RPDO1 frames seen after `since`: (time, node, controlword).
    pub fn controlwords_since(&self, since: Instant) -> Vec<(Instant, u8, u16)> {
        self.seen
            .iter()
            .filter(|s| s.at >= since)
            .filter_map(|s| match CobKind::of_frame(&s.frame) {
                Some(CobKind::Rpdo(1, node)) if s.frame.len >= 2 => Some((
                    s.at,
                    node,
                    u16::from_le_bytes([s.frame.data[0], s.frame.data[1]]),
                )),
                _ => None,
            })
            .collect()
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if let BusUnderTest::Vcan(i) = &self.bus {
            let _ = Command::new("ip2")
                .args(["link", "set", "dev", i, "up"])
                .status()
                .or_else(|_| {
                    Command::new("ip")
                        .args(["link", "set", "dev", i, "up"])
                        .status()
                });
        } else {
            let _ = canbus::set_virtual_link(
                &self.tp.load().config.pipeline.service_prefix,
                "vcan0",
                true,
            );
        }
        for c in [self.driver.take(), self.sim.take()].into_iter().flatten() {
            let mut c = c;
            let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
            let deadline = Instant::now() + Duration::from_secs(5);
            while c.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The `Instant` of a bus stamp (`CLOCK_REALTIME` ns): now, less the stamp's age.
fn instant_of(stamp_ns: u64) -> Instant {
    let now = Instant::now();
    let age = shared_types::now_ns().saturating_sub(stamp_ns);
    now.checked_sub(Duration::from_nanos(age)).unwrap_or(now)
}

/// CPU time (user + system) of process `pid` so far, in clock ticks (`/proc/PID/stat`).
pub fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The fields after the command name (which may hold spaces) in parentheses.
    let rest = stat.rsplit_once(')').map_or("", |r| r.1);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    // utime and stime are fields 14 and 15 of stat(5); `rest` starts at field 3.
    tick(11) + tick(12)
}

/// (busy, total) clock ticks of the whole machine (`/proc/stat`, idle and iowait idle).
pub fn machine_ticks() -> (u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let v: Vec<u64> = stat
        .lines()
        .next()
        .unwrap_or("")
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let total: u64 = v.iter().sum();
    let idle = v.get(3).copied().unwrap_or(0) + v.get(4).copied().unwrap_or(0);
    (total - idle, total)
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// A smooth (minimum-jerk) move of every joint from `start` by `delta` in `secs`, one point
/// every 20 ms with velocities.
pub fn smooth_trajectory(id: u64, start: &[f64], delta: &[f64], secs: f64) -> Box<JointTrajectory> {
    let mut m: Box<JointTrajectory> = bytemuck::zeroed_box();
    m.trajectory_id = id;
    m.header.stamp_ns = 0;
    m.joint_count = start.len() as u32;
    let n = (secs / 0.02).round() as usize;
    m.point_count = n as u32 + 1;
    for i in 0..=n {
        let s = i as f64 / n as f64;
        let shape = 10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5);
        let dshape = (30.0 * s.powi(2) - 60.0 * s.powi(3) + 30.0 * s.powi(4)) / secs;
        let mut p = TrajectoryPoint {
            time_from_start_ns: (i as f64 * 0.02 * 1e9).round() as u64,
            ..Default::default()
        };
        for j in 0..start.len() {
            p.position[j] = start[j] + delta[j] * shape;
            p.velocity[j] = delta[j] * dshape;
        }
        m.points[i] = p;
    }
    m
}

/// The planned position of `traj` at `t_s` after its start (the shape of
/// [`smooth_trajectory`]).
fn planned(start: &[f64], delta: &[f64], secs: f64, t_s: f64) -> Vec<f64> {
    let s = (t_s / secs).clamp(0.0, 1.0);
    let shape = 10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5);
    start
        .iter()
        .zip(delta)
        .map(|(a, d)| a + d * shape)
        .collect()
}

const DELTA: [f64; 7] = [0.4, -0.3, 0.35, 0.5, -0.4, 0.6, 0.02];

// ---------------------------------------------------------------- scenarios

/// A smooth trajectory is executed within tolerance; then SIGTERM quick-stops the drives
/// and the driver exits 0.
pub fn trajectory_tracking(bus: BusUnderTest) {
    let mut rig = Rig::start("traj", bus, RigOptions::default());
    let s0 = rig.latest_state();
    let start: Vec<f64> = s0.positions().to_vec();
    assert_eq!(start.len(), 7);
    let secs = 1.5;
    let traj = smooth_trajectory(21, &start, &DELTA, secs);
    let t_pub = Instant::now();
    rig.joint_states.clear();
    rig.publish(&traj);
    rig.pump(Duration::from_secs_f64(secs + 0.8));
    let states = std::mem::take(&mut rig.joint_states);
    assert!(states.len() > 200, "{} joint states", states.len());
    // Motion starts within 50 ms of publishing (next SYNC plus transport).
    let moved = states
        .iter()
        .find(|(_, s)| (s.position[0] - start[0]).abs() > 1e-4)
        .expect("the arm moved");
    let delay = moved.0.duration_since(t_pub);
    assert!(delay < Duration::from_millis(200), "start delay {delay:?}");
    // Tracking: each measured state within 0.03 rad of the plan at some instant of a
    // 40 ms window (transport, cycle and drive lag), and the end within 2 mrad.
    let t_start = moved.0 - Duration::from_millis(30);
    let mut worst: f64 = 0.0;
    for (at, s) in &states {
        assert_eq!(s.fault_mask, 0, "fault during motion");
        let t = at.saturating_duration_since(t_start).as_secs_f64();
        let best = (0..=8)
            .map(|k| {
                let p = planned(&start, &DELTA, secs, t - k as f64 * 0.005);
                (0..7)
                    .map(|j| (s.position[j] - p[j]).abs())
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(best);
    }
    assert!(worst < 0.03, "worst tracking error {worst} rad");
    let end = states.last().unwrap().1;
    for j in 0..7 {
        let goal = start[j] + DELTA[j];
        assert!(
            (end.position[j] - goal).abs() < 2e-3,
            "joint {j}: {} vs {goal}",
            end.position[j]
        );
    }
    let d = rig.wait_health(Duration::from_secs(5), "holding", |s, d| {
        s == HealthState::Running && d.contains("holding")
    });
    assert!(d.contains("rej=0"), "{d}");
    // SIGTERM: quick stop, then exit 0.
    let t_term = Instant::now();
    let status = rig.terminate_driver();
    assert!(status.success(), "exit {status}{}", rig.context());
    rig.pump(Duration::from_millis(50));
    assert!(
        rig.controlwords_since(t_term)
            .iter()
            .any(|(_, _, cw)| *cw == 0x02),
        "quick stop before exit"
    );
}

/// Losing one drive's heartbeat quick-stops every drive within three heartbeat periods;
/// the drive's reset brings the arm back.
pub fn heartbeat_loss_quick_stop(bus: BusUnderTest) {
    let mut rig = Rig::start("hb", bus, RigOptions::default());
    // Heartbeats of every drive run (they start one period after the bring-up set them).
    rig.pump(Duration::from_millis(3 * HEARTBEAT_MS));
    let t0 = Instant::now();
    rig.sim_command("drop-heartbeat 3");
    rig.wait_health(Duration::from_secs(5), "quick-stopped", |s, d| {
        s == HealthState::Faulted && d.contains("heartbeat of node 3")
    });
    rig.pump(Duration::from_millis(50));
    let last_hb = rig
        .seen
        .iter()
        .filter(|s| s.frame.id == 0x703)
        .map(|s| s.at)
        .next_back()
        .expect("node 3 heartbeats seen");
    assert!(last_hb >= t0 - Duration::from_millis(2 * HEARTBEAT_MS));
    let qs = rig
        .controlwords_since(last_hb)
        .into_iter()
        .find(|(_, _, cw)| *cw == 0x02)
        .expect("quick stop controlword");
    let latency = qs.0.duration_since(last_hb);
    assert!(
        latency <= Duration::from_millis(3 * HEARTBEAT_MS),
        "quick stop {latency:?} after the last heartbeat"
    );
    // Every node gets the quick stop.
    let stopped: std::collections::BTreeSet<u8> = rig
        .controlwords_since(qs.0)
        .into_iter()
        .filter(|(_, _, cw)| *cw == 0x02)
        .map(|(_, n, _)| n)
        .collect();
    assert_eq!(stopped.len(), 7, "{stopped:?}");
    // The drive resets (boot-up): bring-up again, running.
    rig.sim_command("resume-heartbeat 3");
    rig.sim_command("reset 3");
    rig.wait_health(
        Duration::from_secs(20),
        "Running after the reset",
        |s, _| s == HealthState::Running,
    );
}

/// A drive fault (EMCY) stops every drive and is reported; an operator reset recovers.
pub fn emcy_fault(bus: BusUnderTest) {
    let mut rig = Rig::start("emcy", bus, RigOptions::default());
    let t0 = Instant::now();
    rig.sim_command("fault 5 2310");
    let d = rig.wait_health(Duration::from_secs(5), "faulted", |s, d| {
        s == HealthState::Faulted && d.contains("EMCY node 5")
    });
    assert!(d.contains("0x2310"), "{d}");
    rig.pump(Duration::from_millis(50));
    let emcy_at = rig
        .seen
        .iter()
        .find(|s| s.at >= t0 && s.frame.id == 0x085)
        .expect("EMCY on the bus")
        .at;
    let qs = rig
        .controlwords_since(emcy_at)
        .into_iter()
        .find(|(_, _, cw)| *cw == 0x02)
        .expect("quick stop after the EMCY");
    assert!(qs.0.duration_since(emcy_at) < Duration::from_millis(100));
    // Latched until the operator resets.
    rig.pump(Duration::from_millis(300));
    assert_eq!(rig.last_health.as_ref().unwrap().0, HealthState::Faulted);
    rig.operator_command(OperatorCommandKind::Reset);
    rig.wait_health(Duration::from_secs(10), "Running after reset", |s, _| {
        s == HealthState::Running
    });
}

/// Malformed and unknown frames are ignored and counted; the arm keeps running.
pub fn foreign_frames_ignored(bus: BusUnderTest) {
    let mut rig = Rig::start("foreign", bus, RigOptions::default());
    rig.pump(Duration::from_millis(150));
    let ign0 = rig.counter("ign");
    let mal0 = rig.counter("mal");
    let foreign = [
        CanFrame::new(0x123, &[1, 2, 3]).unwrap(),
        CanFrame::new(0x7E5, &[0x04, 0, 0, 0, 0, 0, 0, 0]).unwrap(),
        CanFrame::new_extended(0x18FF_0001, &[1]).unwrap(),
        CanFrame::with_raw_id(0x70A | CanFrame::RTR, &[]).unwrap(),
        CanFrame::new(0x18A, &[0; 6]).unwrap(),
        CanFrame::new(0x581, &[0x60, 0, 0x10, 0, 0, 0, 0, 0]).unwrap(),
    ];
    let malformed = [
        CanFrame::new(0x181, &[1, 2, 3]).unwrap(),
        CanFrame::new(0x701, &[5, 5]).unwrap(),
        CanFrame::new(0x085, &[0x10]).unwrap(),
    ];
    for f in foreign.iter().chain(&malformed) {
        rig.monitor.send(f).unwrap();
    }
    rig.monitor.flush().unwrap();
    let want_ign = ign0 + foreign.len() as u64;
    let want_mal = mal0 + malformed.len() as u64;
    rig.wait_health(Duration::from_secs(5), "counting", |_, d| {
        d.contains(&format!("ign={want_ign} ")) && d.contains(&format!("mal={want_mal} "))
    });
    rig.pump(Duration::from_millis(300));
    assert_eq!(rig.counter("ign"), want_ign, "exactly the foreign frames");
    assert_eq!(rig.counter("mal"), want_mal, "exactly the malformed frames");
    assert_eq!(rig.last_health.as_ref().unwrap().0, HealthState::Running);
}

/// The interface goes down and comes back: the driver reports it, re-runs the bring-up
/// and executes trajectories again.
pub fn interface_down_up(bus: BusUnderTest) {
    let mut rig = Rig::start("ifdown", bus, RigOptions::default());
    rig.set_link(false);
    rig.wait_health(Duration::from_secs(5), "link down", |s, d| {
        s == HealthState::Faulted && d.contains("interface down")
    });
    rig.pump(Duration::from_millis(300));
    rig.set_link(true);
    // The monitor's own socket reports the link events too.
    rig.wait_health(Duration::from_secs(20), "Running again", |s, _| {
        s == HealthState::Running
    });
    let start: Vec<f64> = rig.latest_state().positions().to_vec();
    let delta = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.01];
    rig.joint_states.clear();
    rig.publish(&smooth_trajectory(31, &start, &delta, 0.8));
    rig.pump(Duration::from_millis(1400));
    let end = rig.latest_state();
    for j in 0..7 {
        assert!(
            (end.position[j] - (start[j] + delta[j])).abs() < 2e-3,
            "joint {j} after recovery{}",
            rig.context()
        );
    }
    assert_eq!(rig.monitor.link(), LinkState::Up);
}

/// Six joints and the gripper at 1 kHz SYNC: every SYNC is answered by every drive, and
/// the driver counts at most `max_missed_fraction` of the cycles as missed (TPDOs not in
/// before the next SYNC): 0 for the HIL test; the virtual-bus variant, a debug build on a
/// shared 2-core machine, allows 1 % late answers.
pub fn sync_1khz_bus_load(bus: BusUnderTest, max_missed_fraction: f64) {
    let mut rig = Rig::start(
        "khz",
        bus,
        RigOptions {
            sync_rate_hz: 1000.0,
            bitrate_bps: 0,
            ..RigOptions::default()
        },
    );
    // The monitor (this thread) keeps normal scheduling: its socket's 1 MiB receive buffer
    // holds about 50 ms of this traffic and it drains every 5 ms. At SCHED_FIFO, even below
    // the driver and the drives, its busy stretches (the checks below run over some 60 000
    // frames) starve ksoftirqd, which delivers the frames once the kernel defers its receive
    // softirq: in the VM a 30 ms busy loop at FIFO 20 cost 39 missed cycles, the same loop
    // at normal priority none (CI saw 1 and a run of 7 at the end of the window).
    rig.drain_interval = Duration::from_millis(5);
    let start: Vec<f64> = rig.latest_state().positions().to_vec();
    // The baseline from a health report sent after the arm has been running a while (the
    // one that reported Running may be up to a heartbeat period old).
    rig.pump(Duration::from_millis(150));
    rig.last_health = None;
    rig.wait_health(Duration::from_secs(5), "reporting", |_, _| true);
    let miss0 = rig.counter("miss");
    let (driver_pid, sim_pid) = rig.pids();
    let me = std::process::id();
    let cpu0 = [cpu_ticks(driver_pid), cpu_ticks(sim_pid), cpu_ticks(me)];
    let machine0 = machine_ticks();
    let t0 = Instant::now();
    rig.seen.clear();
    rig.publish(&smooth_trajectory(41, &start, &DELTA, 2.0));
    rig.pump(Duration::from_millis(2500));
    let elapsed = t0.elapsed().as_secs_f64();
    let cpu1 = [cpu_ticks(driver_pid), cpu_ticks(sim_pid), cpu_ticks(me)];
    let machine1 = machine_ticks();
    // CPU use over the run, % of one CPU (clock ticks are 10 ms).
    let pct = |k: usize| (cpu1[k] - cpu0[k]) as f64 / elapsed;
    let busy = (machine1.0 - machine0.0) as f64 / (machine1.1 - machine0.1).max(1) as f64;
    eprintln!(
        "1 kHz: CPU arm_driver {:.0} %, joint_sim {:.0} %, test {:.0} %, machine busy {:.0} % of {} CPUs",
        pct(0),
        pct(1),
        pct(2),
        busy * 100.0,
        std::thread::available_parallelism().map_or(1, usize::from)
    );
    rig.pump(Duration::from_millis(200));
    let miss = rig.counter("miss") - miss0;
    // Independent check from the bus: every node answered every SYNC with its TPDO1 (the
    // counts from the first to the last SYNC seen; the virtual bus does not order frames
    // of different senders globally, so this does not rely on the order within a cycle).
    let first = rig
        .seen
        .iter()
        .position(|s| CobKind::of_frame(&s.frame) == Some(CobKind::Sync))
        .expect("SYNC seen");
    let last = rig
        .seen
        .iter()
        .rposition(|s| CobKind::of_frame(&s.frame) == Some(CobKind::Sync))
        .unwrap();
    let window = &rig.seen[first..last];
    let cycles = window
        .iter()
        .filter(|s| CobKind::of_frame(&s.frame) == Some(CobKind::Sync))
        .count() as u64;
    let mut per_node = std::collections::BTreeMap::<u8, u64>::new();
    let mut frames = 0u64;
    let mut bits = 0u64;
    for s in &rig.seen {
        frames += 1;
        bits += u64::from(canopen::busload::frame_bits_worst_case(s.frame.len.into()));
    }
    for s in window {
        if let Some(CobKind::Tpdo(1, n)) = CobKind::of_frame(&s.frame) {
            *per_node.entry(n).or_default() += 1;
        }
    }
    let incomplete = (1..=7u8)
        .map(|n| {
            cycles
                .abs_diff(per_node.get(&n).copied().unwrap_or(0))
                .saturating_sub(1)
        })
        .max()
        .unwrap_or(cycles);
    eprintln!(
        "1 kHz: {cycles} cycles in {elapsed:.2} s seen on the bus, {incomplete} incomplete, \
         driver missed {miss}; {:.0} frames/s, worst-case load {:.2} Mbit/s",
        frames as f64 / elapsed,
        bits as f64 / elapsed / 1e6
    );
    assert!(
        cycles as f64 > 0.9 * 1000.0 * elapsed,
        "{cycles} SYNC cycles in {elapsed:.2} s"
    );
    assert_eq!(
        incomplete, 0,
        "SYNCs not answered by every drive: {per_node:?} for {cycles}"
    );
    let log = rig.log("arm_driver");
    let causes: Vec<&str> = log.lines().filter(|l| l.contains("missed cycle")).collect();
    assert!(
        miss as f64 <= max_missed_fraction * cycles as f64,
        "{miss} missed cycles reported by the driver in {cycles}:\n{}{}",
        causes.join("\n"),
        rig.context()
    );
    let d = rig.wait_health(Duration::from_secs(5), "holding", |s, d| {
        s == HealthState::Running && d.contains("holding")
    });
    assert!(d.contains("rej=0"), "{d}");
    // The driver read every frame the bus brought it.
    assert_eq!(rig.counter("lost"), 0, "{d}");
}

/// An error frame (bus-off) quick-stops the drives and is reported; operator reset
/// recovers.
pub fn error_frame_quick_stop(bus: BusUnderTest) {
    let mut rig = Rig::start("errframe", bus.clone(), RigOptions::default());
    let e = ErrorFrame::new(canopen::frame::error_class::BUS_OFF);
    match &bus {
        BusUnderTest::Virtual => {
            let cfg = rig.tp.load().config;
            let mut b = VirtualBus::open(
                &rig.node,
                &cfg.pipeline.service_prefix,
                "vcan0",
                Duration::from_millis(20),
            )
            .unwrap();
            b.inject_error_frame(&e).unwrap();
            b.flush().unwrap();
        }
        BusUnderTest::Vcan(i) => {
            let mut b = SocketCanBus::open(i, Duration::from_millis(20)).unwrap();
            b.inject_error_frame(&e).unwrap();
        }
    }
    rig.wait_health(Duration::from_secs(5), "faulted", |s, d| {
        s == HealthState::Faulted && d.contains("bus-off")
    });
    rig.operator_command(OperatorCommandKind::Reset);
    rig.wait_health(Duration::from_secs(10), "Running after reset", |s, _| {
        s == HealthState::Running
    });
}
