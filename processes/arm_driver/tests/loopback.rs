//! The driver against the simulated drives in one process, frames passed directly and time
//! simulated (deterministic and fast): the protocol and safety logic without any bus.

use std::time::{Duration, Instant};

use arm_driver::config::{BringUpSection, LimitsSection, Violation};
use arm_driver::driver::{Driver, DriverSettings, JointSample};
use arm_driver::trajectory::TrajectoryError;
use canopen::cia402::State;
use canopen::config::{Network, NetworkConfig};
use canopen::{CanFrame, CobKind, ErrorFrame};
use joint_sim::config::SimSection;
use joint_sim::control::{FaultCommand, Target};
use joint_sim::sim::Simulator;
use shared_types::{HealthState, JointTrajectory, OperatorCommandKind, TrajectoryPoint};

fn network() -> Network {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/canopen.toml");
    let text = std::fs::read_to_string(path).unwrap();
    let c: NetworkConfig = toml::from_str(&text).unwrap();
    c.validate(8).unwrap()
}

struct Rig {
    driver: Driver,
    sim: Simulator,
    t: Instant,
    /// Every frame the driver sent, with its time.
    sent: Vec<(Instant, CanFrame)>,
    /// Every frame the drives sent, with its time.
    received: Vec<(Instant, CanFrame)>,
    samples: Vec<(Instant, JointSample)>,
    /// Nothing passes while the link is down.
    link_down: bool,
}

impl Rig {
    fn new(rate_hz: f64, limits: LimitsSection) -> Self {
        Self::with_network(rate_hz, limits, network())
    }

    fn with_network(rate_hz: f64, limits: LimitsSection, mut net: Network) -> Self {
        if rate_hz > 250.0 {
            // 7 drives at 1 kHz exceed a 1 Mbit/s bus (the driver refuses that); the
            // simulated bus has no bit rate.
            net.settings.bitrate_bps = 0;
        }
        let t = Instant::now();
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let driver = Driver::new(
            &net,
            DriverSettings {
                sync_period: period,
                limits,
                bring_up: BringUpSection::default(),
                shutdown_timeout: Duration::from_millis(500),
            },
            t,
        )
        .unwrap();
        let sim = Simulator::new(&net, &SimSection::default(), Vec::new(), t);
        Self {
            driver,
            sim,
            t,
            sent: Vec::new(),
            received: Vec::new(),
            samples: Vec::new(),
            link_down: false,
        }
    }

    /// Runs `d` of simulated time in 100 µs steps.
    fn run(&mut self, d: Duration) {
        let end = self.t + d;
        let mut out = Vec::new();
        while self.t < end {
            self.t += Duration::from_micros(100);
            let now = self.t;
            self.driver.poll(now, &mut out);
            for f in out.drain(..) {
                if !self.link_down {
                    self.sent.push((now, f));
                    self.sim.on_frame(&f, now);
                }
            }
            self.sim.poll(now, &mut out);
            for f in out.drain(..) {
                if !self.link_down {
                    self.received.push((now, f));
                    self.driver.on_frame(&f, now, 0);
                }
            }
            if let Some(s) = self.driver.take_sample() {
                self.samples.push((now, s));
            }
            self.driver.take_events();
        }
    }

    fn run_until(&mut self, limit: Duration, what: &str, mut f: impl FnMut(&Self) -> bool) {
        let end = self.t + limit;
        while self.t < end {
            self.run(Duration::from_millis(1));
            if f(self) {
                return;
            }
        }
        panic!(
            "{what} not reached within {limit:?}; health {:?}",
            self.driver.health(self.t)
        );
    }

    fn bring_up(&mut self) {
        self.run_until(Duration::from_secs(3), "running", |r| r.driver.is_running());
        assert_eq!(self.driver.health(self.t).0, HealthState::Running);
    }

    fn positions(&self) -> Vec<f64> {
        self.sim.drives().iter().map(|d| d.position()).collect()
    }

    /// Target positions of the RPDOs sent to `axis` after `since`, in joint units.
    fn rpdo_targets(&self, axis: &canopen::config::Axis, since: Instant) -> Vec<f64> {
        self.sent
            .iter()
            .filter(|(t, f)| {
                *t > since && CobKind::of_frame(f) == Some(CobKind::Rpdo(1, axis.node))
            })
            .map(|(_, f)| {
                axis.from_counts(i32::from_le_bytes(f.data[2..6].try_into().unwrap()).into())
            })
            .collect()
    }

    /// Every joint stands at `start + delta`, and no drive reported a fault after `since`.
    fn assert_moved_cleanly(&self, start: &[f64], delta: &[f64], since: Instant) {
        let end = self.positions();
        for j in 0..start.len() {
            assert!(
                (end[j] - (start[j] + delta[j])).abs() < 1e-3,
                "joint {j}: {} vs {}",
                end[j],
                start[j] + delta[j]
            );
        }
        assert!(
            self.samples
                .iter()
                .filter(|(t, _)| *t > since)
                .all(|(_, s)| s.fault_mask == 0),
            "a drive faulted"
        );
    }

    /// RPDO controlwords sent to `node` after `since`.
    fn controlwords(&self, node: u8, since: Instant) -> Vec<(Instant, u16)> {
        self.sent
            .iter()
            .filter(|(t, f)| *t > since && CobKind::of_frame(f) == Some(CobKind::Rpdo(1, node)))
            .map(|(t, f)| (*t, u16::from_le_bytes([f.data[0], f.data[1]])))
            .collect()
    }
}

/// A smooth (minimum-jerk) move of every joint from `start` by `delta` in `secs`, points
/// every 20 ms with velocities.
fn trajectory(id: u64, start: &[f64], delta: &[f64], secs: f64) -> Box<JointTrajectory> {
    let mut m: Box<JointTrajectory> = bytemuck::zeroed_box();
    m.trajectory_id = id;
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

#[test]
fn bring_up_configures_every_drive_and_enables_it() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    for d in r.sim.drives() {
        assert_eq!(
            d.power_state(),
            State::OperationEnabled,
            "node {}",
            d.node()
        );
    }
    // Holding: the drives did not move.
    for (d, p) in r.sim.drives().iter().zip(r.positions()) {
        assert!((p - d.axis().initial_position).abs() < 1e-4);
    }
    let (_, s) = r.samples.last().unwrap();
    assert_eq!(s.fault_mask, 0);
    assert_eq!(s.position.len(), 7);
}

#[test]
fn trajectory_tracking_and_setpoint_steps_within_velocity() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let start = r.positions();
    let delta = [0.8, -0.5, 0.6, 1.0, -0.8, 1.2, 0.03];
    let traj = trajectory(11, &start, &delta, 2.0);
    let since = r.t;
    r.driver.on_trajectory(&traj, r.t, 0).unwrap();
    r.run(Duration::from_millis(2300));
    r.assert_moved_cleanly(&start, &delta, since);
    // No setpoint step beyond max velocity × period.
    let net = network();
    for a in &net.axes {
        let targets = r.rpdo_targets(a, since);
        assert!(targets.len() > 500);
        let max_step = targets
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        assert!(
            max_step <= a.max_velocity * 0.004 + 2.0 / a.counts_per_unit,
            "{}: step {max_step}",
            a.name
        );
    }
    assert_eq!(r.driver.stats().rejected, 0);
    assert_eq!(r.driver.stats().missed_cycles, 0);
}

#[test]
fn violating_trajectories_are_rejected_or_clamped() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let start = r.positions();
    // 3 rad in 1 s on joint 0: too fast.
    let mut delta = [0.0; 7];
    delta[0] = 3.0;
    let fast = trajectory(12, &start, &delta, 1.0);
    let e = r.driver.on_trajectory(&fast, r.t, 0).unwrap_err();
    assert!(
        matches!(
            e,
            TrajectoryError::Limit {
                what: "velocity",
                ..
            } | TrajectoryError::Limit {
                what: "acceleration",
                ..
            }
        ),
        "{e}"
    );
    r.run(Duration::from_millis(200));
    assert!((r.positions()[0] - start[0]).abs() < 1e-4, "nothing moved");
    // Clamp mode: accepted, stretched in time to the limits; the drives follow it.
    let mut r = Rig::new(
        250.0,
        LimitsSection {
            on_violation: Violation::Clamp,
            ..Default::default()
        },
    );
    r.bring_up();
    let since = r.t;
    let start = r.positions();
    let mut fast_delta = [0.0; 7];
    fast_delta[0] = 1.2;
    // Peak 1.875 rad/s, above the 1.5 rad/s limit, within the drive's acceleration.
    let t = trajectory(13, &r.positions(), &fast_delta, 1.2);
    r.driver.on_trajectory(&t, r.t, 0).unwrap();
    r.run(Duration::from_millis(2600));
    assert!(r.driver.is_running(), "{:?}", r.driver.health(r.t));
    assert!((r.positions()[0] - (start[0] + 1.2)).abs() < 1e-3);
    assert_eq!(
        r.driver.stats().limited_steps,
        0,
        "the stretched plan needs no limiter"
    );
    let cws = r.controlwords(1, since);
    assert!(cws.iter().all(|(_, cw)| *cw == 0x0F), "stays enabled");
}

#[test]
fn heartbeat_loss_quick_stops_within_three_periods() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let start = r.positions();
    let traj = trajectory(14, &start, &[0.5; 7].map(|v| v * 0.1), 2.0);
    r.driver.on_trajectory(&traj, r.t, 0).unwrap();
    r.run(Duration::from_millis(300));
    r.sim
        .apply(FaultCommand::Heartbeat(Target::Node(3), false), r.t);
    r.run(Duration::from_millis(300));
    let last_hb = r
        .received
        .iter()
        .filter(|(_, f)| f.id == 0x703)
        .map(|(t, _)| *t)
        .next_back()
        .unwrap();
    // First quick stop controlword to any node after the drop.
    let qs = r
        .controlwords(1, last_hb)
        .into_iter()
        .find(|(_, cw)| *cw == 0x02)
        .expect("quick stop sent");
    let latency = qs.0.duration_since(last_hb);
    // Three heartbeat periods of 50 ms.
    assert!(
        latency <= Duration::from_millis(150),
        "quick stop {latency:?} after the last heartbeat"
    );
    let (state, detail) = r.driver.health(r.t);
    assert_eq!(state, HealthState::Faulted);
    assert!(detail.contains("heartbeat of node 3"), "{detail}");
    assert!(r.driver.active_trajectory().is_none());
    // Drives stopped.
    r.run(Duration::from_millis(500));
    for d in r.sim.drives() {
        assert!(d.velocity().abs() < 1e-9, "node {} still moving", d.node());
        assert_ne!(d.power_state(), State::OperationEnabled);
    }
    // The node reboots: its bring-up runs again and the arm is back.
    r.sim
        .apply(FaultCommand::Heartbeat(Target::Node(3), true), r.t);
    r.sim.apply(FaultCommand::Reset(Target::Node(3)), r.t);
    r.run_until(Duration::from_secs(3), "running after the reboot", |r| {
        r.driver.is_running()
    });
}

#[test]
fn emcy_fault_stops_and_is_reported_until_operator_reset() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let t0 = r.t;
    r.sim
        .apply(FaultCommand::Fault(Target::Node(5), 0x2310), r.t);
    r.run(Duration::from_millis(100));
    let (state, detail) = r.driver.health(r.t);
    assert_eq!(state, HealthState::Faulted);
    assert!(detail.contains("EMCY node 5 code 0x2310"), "{detail}");
    assert!(r.controlwords(2, t0).iter().any(|(_, cw)| *cw == 0x02));
    assert_eq!(r.sim.drives()[4].power_state(), State::Fault);
    // Latched: nothing re-enables by itself.
    r.run(Duration::from_millis(500));
    assert!(!r.driver.is_running());
    let rejected = r
        .driver
        .on_trajectory(&trajectory(15, &r.positions(), &[0.0; 7], 1.0), r.t, 0);
    assert!(matches!(rejected, Err(TrajectoryError::NotReady { .. })));
    // Operator reset: fault reset and the enable sequence.
    r.driver.on_operator(OperatorCommandKind::Reset, r.t);
    r.run_until(Duration::from_secs(2), "running after reset", |r| {
        r.driver.is_running()
    });
}

#[test]
fn following_error_emcy_from_a_blocked_joint() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    r.sim.apply(FaultCommand::Block(Target::Node(2), true), r.t);
    let start = r.positions();
    let mut delta = [0.0; 7];
    delta[1] = 0.5;
    r.driver
        .on_trajectory(&trajectory(16, &start, &delta, 1.5), r.t, 0)
        .unwrap();
    r.run(Duration::from_millis(1000));
    let (state, detail) = r.driver.health(r.t);
    assert_eq!(state, HealthState::Faulted);
    assert!(detail.contains("0x8611"), "{detail}");
}

#[test]
fn operator_abort_and_shutdown_quick_stop() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let start = r.positions();
    r.driver
        .on_trajectory(&trajectory(17, &start, &[0.05; 7], 1.0), r.t, 0)
        .unwrap();
    r.run(Duration::from_millis(200));
    r.driver.on_operator(OperatorCommandKind::Abort, r.t);
    r.run(Duration::from_millis(300));
    assert_eq!(r.driver.health(r.t).0, HealthState::Degraded);
    for d in r.sim.drives() {
        assert_eq!(d.power_state(), State::QuickStopActive, "node {}", d.node());
    }
    r.driver.on_operator(OperatorCommandKind::Reset, r.t);
    r.run_until(Duration::from_secs(2), "running after reset", |r| {
        r.driver.is_running()
    });
    r.driver.request_shutdown(r.t);
    assert!(!r.driver.shutdown_complete(r.t));
    r.run_until(Duration::from_millis(200), "shutdown complete", |r| {
        r.driver.shutdown_complete(r.t)
    });
    assert!(
        r.sim
            .drives()
            .iter()
            .all(|d| d.power_state() != State::OperationEnabled)
    );
}

#[test]
fn bus_errors_and_link_down_up() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    r.driver
        .on_error_frame(&ErrorFrame::new(canopen::frame::error_class::BUS_OFF), r.t);
    r.run(Duration::from_millis(50));
    let (state, detail) = r.driver.health(r.t);
    assert_eq!(state, HealthState::Faulted);
    assert!(detail.contains("bus-off"), "{detail}");
    r.driver.on_operator(OperatorCommandKind::Reset, r.t);
    r.run_until(Duration::from_secs(2), "running after reset", |r| {
        r.driver.is_running()
    });
    r.run(Duration::from_millis(50));
    // Link down: frames stop; the drives quick-stop on their RPDO time-out.
    r.driver.on_link(false, r.t);
    r.link_down = true;
    let down = r.t;
    let sent_before = r.sent.len();
    r.run(Duration::from_millis(300));
    assert_eq!(r.sent.len(), sent_before, "nothing sent while down");
    // Meanwhile the loop sleeps until the next SYNC slot, no earlier.
    let next = r.driver.next_deadline();
    assert!(
        next > r.t && next <= r.t + Duration::from_millis(4),
        "next deadline {:?} from now while the link is down",
        next.checked_duration_since(r.t)
    );
    assert!(
        r.sim
            .drives()
            .iter()
            .all(|d| d.power_state() == State::QuickStopActive)
    );
    assert_eq!(r.driver.health(r.t).0, HealthState::Faulted);
    r.driver.on_link(true, r.t);
    r.link_down = false;
    // A drive reports the RPDO time-out of the outage (communication EMCY 0x8250) just
    // after the link is back: logged during the bring-up, not latched as a fault of a
    // running arm (the cycle did not run while down, so the driver must not still count
    // itself running).
    let emcy = CanFrame::new(0x081, &[0x50, 0x82, 0x11, 0, 0, 0, 0, 0]).unwrap();
    r.driver.on_frame(&emcy, r.t, 0);
    r.run_until(
        Duration::from_secs(3),
        "running after the link is back",
        |r| r.driver.is_running(),
    );
    assert!(r.t.duration_since(down) < Duration::from_secs(4));
}

#[test]
fn foreign_and_malformed_frames_are_ignored_and_counted() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let foreign = [
        CanFrame::new(0x123, &[1, 2, 3]).unwrap(),
        CanFrame::new(0x7E5, &[0x04, 0, 0, 0, 0, 0, 0, 0]).unwrap(),
        CanFrame::new_extended(0x18FF_0001, &[1]).unwrap(),
        CanFrame::with_raw_id(0x701 | CanFrame::RTR, &[]).unwrap(),
        CanFrame::new(0x18A, &[0; 6]).unwrap(),
        CanFrame::new(0x581, &[0x60, 0, 0x10, 0, 0, 0, 0, 0]).unwrap(),
    ];
    let malformed = [
        CanFrame::new(0x181, &[1, 2, 3]).unwrap(),
        CanFrame::new(0x701, &[5, 5]).unwrap(),
        CanFrame::new(0x085, &[0x10]).unwrap(),
    ];
    let before = r.driver.stats();
    for f in foreign.iter().chain(&malformed) {
        r.driver.on_frame(f, r.t, 0);
    }
    let after = r.driver.stats();
    assert_eq!(
        after.ignored_frames - before.ignored_frames,
        foreign.len() as u64
    );
    assert_eq!(
        after.malformed_frames - before.malformed_frames,
        malformed.len() as u64
    );
    r.run(Duration::from_millis(200));
    assert!(r.driver.is_running(), "{:?}", r.driver.health(r.t));
}

#[test]
fn six_joints_at_1khz_without_missed_cycles() {
    let mut r = Rig::new(1000.0, LimitsSection::default());
    r.bring_up();
    let start = r.positions();
    r.driver
        .on_trajectory(
            &trajectory(18, &start, &[0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.02], 1.0),
            r.t,
            0,
        )
        .unwrap();
    r.run(Duration::from_millis(1200));
    let s = r.driver.stats();
    assert_eq!(s.missed_cycles, 0);
    assert!(s.syncs > 1100, "{s:?}");
}

/// A heartbeat watch of 75 ms (1.5 periods), shorter than the drives' 100 ms RPDO time-out.
fn rig_with_75_ms_watch() -> Rig {
    let mut net = network();
    net.settings.heartbeat_timeout_ms = 75;
    Rig::with_network(250.0, LimitsSection::default(), net)
}

/// The driver's loop stalls for 90 ms (past the 75 ms heartbeat watch, short of the drives'
/// 100 ms RPDO time-out) while the drives keep sending: their heartbeats wait in the receive
/// queue. A driver told that frames are waiting reads them before it declares a heartbeat
/// lost; one not told quick-stops the arm.
#[test]
fn heartbeats_waiting_in_the_receive_queue_are_not_lost() {
    for told in [true, false] {
        let mut r = rig_with_75_ms_watch();
        r.bring_up();
        // Heartbeats flowing.
        r.run(Duration::from_millis(300));
        let (mut queued, mut out) = (Vec::new(), Vec::new());
        let end = r.t + Duration::from_millis(90);
        while r.t < end {
            r.t += Duration::from_micros(100);
            r.sim.poll(r.t, &mut out);
            queued.append(&mut out);
        }
        assert!(
            queued
                .iter()
                .any(|f| CobKind::of_frame(f) == Some(CobKind::Heartbeat(1))),
            "a heartbeat was sent during the stall"
        );
        // Woken: the timers run first, then the first batch of frames is read.
        r.driver.set_rx_backlog(told, r.t);
        r.driver.poll(r.t, &mut out);
        for f in out.drain(..) {
            r.sim.on_frame(&f, r.t);
        }
        for f in &queued {
            r.driver.on_frame(f, r.t, 0);
        }
        r.driver.set_rx_backlog(false, r.t);
        r.run(Duration::from_millis(20));
        let (state, detail) = r.driver.health(r.t);
        if told {
            assert_eq!(state, HealthState::Running, "{detail}");
        } else {
            assert_eq!(state, HealthState::Faulted, "{detail}");
            assert!(detail.contains("heartbeat of node 1"), "{detail}");
        }
    }
}

/// A backlog that never clears (a babbling node) defers the heartbeat watch by one timeout
/// at most: a drive that went silent is still found.
#[test]
fn a_lasting_backlog_does_not_hide_a_lost_heartbeat() {
    let mut r = rig_with_75_ms_watch();
    r.bring_up();
    r.sim
        .apply(FaultCommand::Heartbeat(Target::Node(3), false), r.t);
    let mut out = Vec::new();
    let since = r.t;
    let mut stopped = None;
    while r.t < since + Duration::from_millis(400) {
        r.t += Duration::from_micros(100);
        let now = r.t;
        r.driver.set_rx_backlog(true, now);
        r.driver.poll(now, &mut out);
        for f in out.drain(..) {
            r.sim.on_frame(&f, now);
        }
        r.sim.poll(now, &mut out);
        for f in out.drain(..) {
            r.driver.on_frame(&f, now, 0);
        }
        if stopped.is_none() && r.driver.health(now).0 == HealthState::Faulted {
            stopped = Some(now - since);
        }
    }
    let stopped = stopped.expect("the lost heartbeat was found");
    // The last heartbeat came at most one period before the drop; 75 ms watch + 75 ms of
    // deferral.
    assert!(
        stopped <= Duration::from_millis(200),
        "found after {stopped:?}"
    );
    assert!(r.driver.health(r.t).1.contains("heartbeat of node 3"));
}

/// The driver's loop stalls for 60 ms in the middle of a move (short of the drives' 100 ms
/// RPDO time-out): 15 SYNC slots are skipped. The trajectory's clock stops with the loop, so
/// the setpoints go on from where they were: no step beyond what the trajectory itself asks
/// (no catch-up at the velocity limit), every drive stays enabled, and the move ends at its
/// goal that much later.
#[test]
fn a_stalled_loop_resumes_the_trajectory_without_catching_up() {
    let mut r = Rig::new(250.0, LimitsSection::default());
    r.bring_up();
    let start = r.positions();
    let delta = [0.8, -0.5, 0.6, 1.0, -0.8, 1.2, 0.03];
    let traj = trajectory(12, &start, &delta, 2.0);
    let since = r.t;
    r.driver.on_trajectory(&traj, r.t, 0).unwrap();
    // Into the fastest part of the minimum-jerk move.
    r.run(Duration::from_millis(900));
    let (mut queued, mut out) = (Vec::new(), Vec::new());
    let stall_end = r.t + Duration::from_millis(60);
    while r.t < stall_end {
        r.t += Duration::from_micros(100);
        r.sim.poll(r.t, &mut out);
        queued.append(&mut out);
    }
    for f in &queued {
        r.driver.on_frame(f, r.t, 0);
    }
    let stall_at = r.t;
    r.run(Duration::from_millis(1300));
    let (state, detail) = r.driver.health(r.t);
    assert_eq!(state, HealthState::Running, "{detail}");
    assert!(
        r.driver.stats().missed_cycles >= 14,
        "the stall skipped SYNC slots: {:?}",
        r.driver.stats()
    );
    assert_eq!(
        r.driver.stats().limited_steps,
        0,
        "no setpoint raced at the velocity limit"
    );
    // Every step of the targets after the stall is one the trajectory takes itself: at most
    // its peak speed (1.875 delta / T for a minimum-jerk move) over one period.
    let net = network();
    for (j, a) in net.axes.iter().enumerate() {
        let targets = r.rpdo_targets(a, stall_at);
        let peak = 1.875 * delta[j].abs() / 2.0;
        let max_step = targets
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        assert!(
            max_step <= peak * 0.004 * 1.05 + 2.0 / a.counts_per_unit,
            "{}: step {max_step} after the stall, trajectory peak {}",
            a.name,
            peak * 0.004
        );
    }
    r.assert_moved_cleanly(&start, &delta, since);
    assert_eq!(r.driver.active_trajectory(), None, "the move ended");
}
