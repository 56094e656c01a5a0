//! The driver: bring-up of every drive, the SYNC cycle (setpoints out, joint states in),
//! and the safety reactions. Plain data in, frames out: no I/O, no clock of its own.
//!
//! Bring-up of a node: NMT pre-operational, the SDO downloads of
//! [`canopen::profile::bring_up_writes`] (heartbeat, mode 8 = CSP, quick stop option,
//! limits, following error, interpolation period, every PDO of the plan), an SDO upload
//! of 0x6061 that must read 8, NMT start, then the CiA 402 sequence by the controlword in
//! the cyclic RPDO (shutdown, switch on, enable operation) with the target position held
//! at the actual position. An SDO abort or time-out restarts the node's bring-up after
//! `retry_ms`.
//!
//! Each SYNC cycle the driver sends, for every started node, its RPDO(s) and then SYNC;
//! drives apply the RPDO at that SYNC and answer with their TPDOs.
//!
//! Motion is allowed only when every node is Operation Enabled, the link is up and nothing
//! is latched. Otherwise every started node gets the quick stop controlword with its
//! actual position as target. Latched stops (until an operator `Reset`, or the boot-up of
//! the node they concern): lost heartbeat, EMCY, error frames (bus-off included), a drive
//! leaving Operation Enabled on its own, operator `Abort`. Not latched: interface down
//! (the bring-up re-runs when it is back) and a drive's boot-up (its bring-up re-runs).

use std::time::{Duration, Instant};

use canopen::cia402::{self, State};
use canopen::config::{Axis, Network};
use canopen::emcy::Emcy;
use canopen::nmt::{self, HeartbeatConsumer, HeartbeatEvent, NmtCommand, NmtState};
use canopen::od::{Address, Value};
use canopen::profile::{self, PdoPlan};
use canopen::sdo::{SdoClient, SdoOutcome};
use canopen::sync::SyncProducer;
use canopen::{CanFrame, CobKind, ErrorFrame, busload};
use shared_types::{HealthState, JointTrajectory, MAX_JOINTS, OperatorCommandKind};

use crate::config::{BringUpSection, LimitsSection, Violation};
use crate::trajectory::{Trajectory, TrajectoryError};

/// A driver that cannot be built from its config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// Too many axes for a `JointState`.
    #[error("{0} drives configured, a JointState carries at most {MAX_JOINTS}")]
    TooManyAxes(usize),
    /// The cyclic frames do not fit the bus.
    #[error(
        "the cyclic frames need {load:.0} % of the {bitrate_bps} bit/s bus at {rate_hz} Hz \
         (worst case, {bits} bit per cycle): lower sync_rate_hz, send TPDO2 less often or \
         use a faster bus"
    )]
    BusOverload {
        /// Fraction of the bus, percent.
        load: f64,
        /// Bits per cycle.
        bits: u32,
        /// Bit rate.
        bitrate_bps: u32,
        /// SYNC rate.
        rate_hz: f64,
    },
}

/// Settings of the driver besides the network.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverSettings {
    /// SYNC period.
    pub sync_period: Duration,
    /// Trajectory limits.
    pub limits: LimitsSection,
    /// Bring-up timing.
    pub bring_up: BringUpSection,
    /// Time the drives get to stop after a shutdown request.
    pub shutdown_timeout: Duration,
}

/// What the driver made of a received frame (for the raw CAN log and the counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameUse {
    /// Used by the protocol.
    Used,
    /// Not for the driver: unknown id, another node, another master's traffic.
    Ignored,
    /// For the driver but malformed (wrong length, bad content).
    Malformed,
}

/// Counters of the driver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverStats {
    /// SYNC frames sent.
    pub syncs: u64,
    /// Cycles in which a started node's cyclic TPDOs did not all arrive before the next
    /// SYNC, plus SYNC slots the loop came too late for.
    pub missed_cycles: u64,
    /// Frames ignored (unknown ids, foreign traffic).
    pub ignored_frames: u64,
    /// Malformed frames for the driver's nodes.
    pub malformed_frames: u64,
    /// Trajectories accepted.
    pub trajectories: u64,
    /// Trajectories refused.
    pub rejected: u64,
    /// Quick stops started.
    pub quick_stops: u64,
    /// Setpoint steps the rate limiter shortened.
    pub limited_steps: u64,
    /// Bring-ups of a node started (the first ones included).
    pub bring_ups: u64,
}

/// One joint state sample, assembled from one cycle's TPDOs.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSample {
    /// When the last TPDO of the cycle arrived, ns since the UNIX epoch.
    pub stamp_ns: u64,
    /// Positions, rad or m.
    pub position: Vec<f64>,
    /// Velocities, rad/s or m/s.
    pub velocity: Vec<f64>,
    /// Efforts, N·m or N.
    pub effort: Vec<f64>,
    /// Bit i: axis i is not Operation Enabled (or has not reported yet).
    pub fault_mask: u32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Waiting to (re)start the bring-up at the given time.
    Waiting(Instant),
    /// SDO download `step` of the bring-up pending.
    Configuring(usize),
    /// SDO upload of the mode display pending.
    Verifying,
    /// NMT started; PDOs run.
    Started,
}

#[derive(Debug)]
struct Node {
    axis: Axis,
    sdo: SdoClient,
    phase: Phase,
    writes: Vec<(Address, Value)>,
    bring_up_since: Instant,
    state: Option<State>,
    position: Option<f64>,
    velocity: Option<f64>,
    effort: f64,
    rx_this_cycle: usize,
    last_cw: u16,
    setpoint: f64,
    fault_reset: bool,
    last_error: String,
    /// The node's heartbeat reported Operational since it was started.
    seen_operational: bool,
}

#[derive(Debug, Clone, PartialEq)]
struct Latch {
    node: Option<u8>,
    operator: bool,
    reason: String,
}

#[derive(Debug)]
struct Active {
    traj: Trajectory,
    start: Instant,
}

/// What a trajectory is checked against (see [`Driver::trajectory_check`]); the check
/// itself ([`TrajectoryCheck::run`]) needs no driver and may run on another thread.
#[derive(Debug, Clone)]
pub struct TrajectoryCheck {
    axes: Vec<Axis>,
    start: Vec<f64>,
    period: Duration,
    limits: LimitsSection,
    not_ready: Option<String>,
}

/// A trajectory that passed its check, for [`Driver::start_trajectory`].
#[derive(Debug)]
pub struct CheckedTrajectory {
    traj: Trajectory,
    /// Planned start from the check's time on, s (0: at once).
    delay_s: f64,
    /// The setpoints the check started from.
    start: Vec<f64>,
    /// For the log (clamped).
    note: Option<String>,
}

impl TrajectoryCheck {
    /// Structure, limits (or the clamp policy), planned start: every sample as it would be
    /// sent. `now_ns`: `CLOCK_REALTIME`, for the planned start in `header.stamp_ns`.
    pub fn run(
        &self,
        msg: &JointTrajectory,
        now_ns: u64,
    ) -> Result<CheckedTrajectory, TrajectoryError> {
        if let Some(reason) = &self.not_ready {
            return Err(TrajectoryError::NotReady {
                id: msg.trajectory_id,
                reason: reason.clone(),
            });
        }
        let traj = Trajectory::from_message(msg, self.axes.len())?;
        self.run_parsed(traj, msg.header.stamp_ns, now_ns)
    }

    /// [`TrajectoryCheck::run`] of a message already copied by
    /// [`Trajectory::from_message`] (its valid points only: a cyclic loop hands that, not
    /// the whole fixed-capacity message, to the thread that checks); `stamp_ns` is the
    /// message's `header.stamp_ns`.
    pub fn run_parsed(
        &self,
        mut traj: Trajectory,
        stamp_ns: u64,
        now_ns: u64,
    ) -> Result<CheckedTrajectory, TrajectoryError> {
        let id = traj.id;
        if let Some(reason) = &self.not_ready {
            return Err(TrajectoryError::NotReady {
                id,
                reason: reason.clone(),
            });
        }
        let period_s = self.period.as_secs_f64();
        let mut note = None;
        match self.limits.on_violation {
            Violation::Reject => traj.check(&self.axes, &self.start, period_s, &self.limits)?,
            Violation::Clamp => {
                let s = traj.fit_to_limits(&self.axes, &self.start, period_s, &self.limits)?;
                if s > 1.0 {
                    note = Some(format!(
                        "trajectory {id} clamped: positions into the limits, {s:.2} times slower"
                    ));
                }
            }
        }
        let delay_s = if stamp_ns == 0 {
            0.0
        } else {
            (stamp_ns as f64 - now_ns as f64) * 1e-9
        };
        if delay_s > self.limits.max_start_delay_s {
            return Err(TrajectoryError::Structure {
                id,
                message: format!(
                    "planned start {delay_s:.1} s ahead, more than max_start_delay_s ({})",
                    self.limits.max_start_delay_s
                ),
            });
        }
        Ok(CheckedTrajectory {
            traj,
            delay_s,
            start: self.start.clone(),
            note,
        })
    }
}

/// The arm driver.
#[derive(Debug)]
pub struct Driver {
    settings: DriverSettings,
    heartbeat_timeout: Duration,
    heartbeat_period: Duration,
    plan: PdoPlan,
    nodes: Vec<Node>,
    consumer: HeartbeatConsumer,
    sync: SyncProducer,
    link_up: bool,
    latches: Vec<Latch>,
    shutdown_at: Option<Instant>,
    active: Option<Active>,
    ever_running: bool,
    was_running: bool,
    sync_missed_seen: u64,
    missed_logged: u32,
    cyclic_tpdos: usize,
    velocity_mapped: bool,
    effort_mapped: bool,
    sample: Option<JointSample>,
    cycle_reported: bool,
    last_rx_ns: u64,
    foreign_sync_warned: bool,
    stats: DriverStats,
    events: Vec<String>,
    pending_out: Vec<CanFrame>,
    rx_backlog_since: Option<Instant>,
}

impl Driver {
    /// A driver for `network` (axes, PDO plan), starting at `now` (first SYNC at once,
    /// every node's bring-up at once).
    pub fn new(
        network: &Network,
        settings: DriverSettings,
        now: Instant,
    ) -> Result<Self, DriverError> {
        let plan = network.plan.clone();
        let n = network.axes.len();
        if n > MAX_JOINTS {
            return Err(DriverError::TooManyAxes(n));
        }
        // Worst-case bits of one cycle: SYNC, every RPDO, the TPDOs (averaged over their
        // transmission types).
        let mut bits = f64::from(busload::frame_bits_worst_case(0));
        for p in &plan.rpdos {
            bits += n as f64 * f64::from(busload::frame_bits_worst_case(p.mapping.len_bytes()))
                / f64::from(p.transmission_type);
        }
        for p in &plan.tpdos {
            bits += n as f64 * f64::from(busload::frame_bits_worst_case(p.mapping.len_bytes()))
                / f64::from(p.transmission_type);
        }
        let bitrate = network.settings.bitrate_bps;
        if let Some(load) = busload::load(bits.ceil() as u32, settings.sync_period, bitrate)
            && load > 1.0
        {
            return Err(DriverError::BusOverload {
                load: load * 100.0,
                bits: bits.ceil() as u32,
                bitrate_bps: bitrate,
                rate_hz: 1.0 / settings.sync_period.as_secs_f64(),
            });
        }
        let s = &network.settings;
        let sdo_timeout = Duration::from_millis(s.sdo_timeout_ms.into());
        let nodes = network
            .axes
            .iter()
            .map(|a| Node {
                writes: profile::bring_up_writes(
                    a,
                    s.heartbeat_period_ms,
                    s.quick_stop_option,
                    settings.sync_period,
                    &plan,
                ),
                sdo: SdoClient::new(a.node, sdo_timeout),
                phase: Phase::Waiting(now),
                bring_up_since: now,
                state: None,
                position: None,
                velocity: None,
                effort: 0.0,
                rx_this_cycle: 0,
                last_cw: 0,
                setpoint: a.initial_position,
                fault_reset: false,
                last_error: String::new(),
                seen_operational: false,
                axis: a.clone(),
            })
            .collect();
        let mapped = |addr: Address| {
            plan.tpdos
                .iter()
                .any(|p| p.mapping.objects().iter().any(|o| o.addr == addr))
        };
        Ok(Self {
            heartbeat_timeout: Duration::from_millis(s.heartbeat_timeout_ms.into()),
            heartbeat_period: Duration::from_millis(s.heartbeat_period_ms.into()),
            cyclic_tpdos: plan
                .tpdos
                .iter()
                .filter(|p| p.transmission_type == 1)
                .count(),
            velocity_mapped: mapped(cia402::VELOCITY_ACTUAL),
            effort_mapped: mapped(cia402::TORQUE_ACTUAL),
            sync: SyncProducer::new(settings.sync_period, now, 0),
            plan,
            nodes,
            consumer: HeartbeatConsumer::new(),
            link_up: true,
            latches: Vec::new(),
            shutdown_at: None,
            active: None,
            ever_running: false,
            was_running: false,
            sync_missed_seen: 0,
            missed_logged: 0,
            sample: None,
            cycle_reported: false,
            last_rx_ns: 0,
            foreign_sync_warned: false,
            stats: DriverStats::default(),
            events: Vec::new(),
            pending_out: Vec::new(),
            rx_backlog_since: None,
            settings,
        })
    }

    /// Counters.
    pub fn stats(&self) -> DriverStats {
        self.stats
    }

    /// Notable events since the last call (for the log).
    pub fn take_events(&mut self) -> Vec<String> {
        std::mem::take(&mut self.events)
    }

    /// The joint state of the last complete cycle, once.
    pub fn take_sample(&mut self) -> Option<JointSample> {
        self.sample.take()
    }

    /// The axes, in joint order.
    pub fn axes(&self) -> impl Iterator<Item = &Axis> {
        self.nodes.iter().map(|n| &n.axis)
    }

    /// Whether motion is allowed (every drive enabled, nothing latched, link up).
    pub fn is_running(&self) -> bool {
        self.stop_reason().is_none()
    }

    /// The id of the trajectory being executed.
    pub fn active_trajectory(&self) -> Option<u64> {
        self.active.as_ref().map(|a| a.traj.id)
    }

    /// When [`Driver::poll`] next has something to do.
    pub fn next_deadline(&self) -> Instant {
        let mut t = self.sync.next_due();
        if !self.link_up {
            // Only the SYNC grid runs while the link is down ([`Driver::poll`]); the
            // bring-ups restarted at the outage wait for the link. Their deadline, in the
            // past, made the loop spin without sleeping for the whole outage (at SCHED_FIFO,
            // a whole CPU: 1.6 million passes a second in a soak run).
            return t;
        }
        for n in &self.nodes {
            if let Some(d) = n.sdo.deadline() {
                t = t.min(d);
            }
            if let Phase::Waiting(w) = n.phase {
                t = t.min(w);
            }
        }
        if let Some(d) = self.consumer.next_deadline() {
            t = t.min(d + Duration::from_micros(1));
        }
        t
    }

    fn event(&mut self, e: String) {
        self.events.push(e);
    }

    fn latch(&mut self, node: Option<u8>, operator: bool, reason: String) {
        if self.latches.iter().any(|l| l.reason == reason) {
            return;
        }
        if self.latches.is_empty() && self.is_running() {
            self.stats.quick_stops += 1;
        }
        self.event(format!("quick stop: {reason}"));
        self.latches.push(Latch {
            node,
            operator,
            reason,
        });
    }

    fn stop_reason(&self) -> Option<String> {
        if self.shutdown_at.is_some() {
            return Some("shutdown".into());
        }
        if !self.link_up {
            return Some("CAN interface down".into());
        }
        if let Some(l) = self.latches.first() {
            return Some(l.reason.clone());
        }
        self.nodes
            .iter()
            .find(|n| n.phase != Phase::Started || n.state != Some(State::OperationEnabled))
            .map(|n| format!("bring-up of node {} ({})", n.axis.node, n.axis.name))
    }

    /// Whether the enable sequence may run: nothing latched, link up, every node started.
    fn may_enable(&self) -> bool {
        self.shutdown_at.is_none()
            && self.link_up
            && self.latches.is_empty()
            && self
                .nodes
                .iter()
                .all(|n| n.phase == Phase::Started && n.state.is_some())
    }

    fn index_of(&self, node: u8) -> Option<usize> {
        self.nodes.iter().position(|n| n.axis.node == node)
    }

    fn restart_bring_up(&mut self, i: usize, at: Instant, now: Instant) {
        let n = &mut self.nodes[i];
        if !matches!(n.phase, Phase::Waiting(_)) {
            n.bring_up_since = now;
        }
        n.phase = Phase::Waiting(at);
        n.sdo.cancel();
        n.state = None;
        n.rx_this_cycle = 0;
        n.seen_operational = false;
    }

    /// The interface went down (`false`) or came back (`true`).
    pub fn on_link(&mut self, up: bool, now: Instant) {
        if up == self.link_up {
            return;
        }
        self.link_up = up;
        self.consumer.reset();
        // Not running from here on. The cycle that would record it does not run while the
        // link is down: a stale `was_running` made the drives' communication EMCYs after
        // the outage (RPDO time-out, 0x8250) latch as faults of a running arm, so the
        // recovery ended Faulted instead of Running.
        self.was_running = false;
        if up {
            self.event("CAN interface is back: bring-up of every drive".into());
            // Drives that faulted because their master was gone get one fault reset each.
            for n in &mut self.nodes {
                n.fault_reset = true;
            }
        } else {
            self.event("CAN interface down: drives stop on their own (RPDO time-out)".into());
            if self.active.take().is_some() {
                self.event("trajectory aborted".into());
            }
            self.stats.quick_stops += 1;
        }
        for i in 0..self.nodes.len() {
            self.restart_bring_up(i, now, now);
            self.nodes[i].position = None;
        }
    }

    /// An error frame arrived.
    pub fn on_error_frame(&mut self, e: &ErrorFrame, _now: Instant) {
        if e.is_recovery() {
            self.event(format!("bus recovered: {e}"));
            return;
        }
        self.latch(None, false, format!("CAN {e}"));
    }

    /// A data frame arrived; returns what the driver made of it.
    pub fn on_frame(&mut self, f: &CanFrame, now: Instant, stamp_ns: u64) -> FrameUse {
        let u = self.classify(f, now, stamp_ns);
        match u {
            FrameUse::Used => {}
            FrameUse::Ignored => self.stats.ignored_frames += 1,
            FrameUse::Malformed => self.stats.malformed_frames += 1,
        }
        u
    }

    fn classify(&mut self, f: &CanFrame, now: Instant, stamp_ns: u64) -> FrameUse {
        let Some(kind) = CobKind::of_frame(f) else {
            return FrameUse::Ignored;
        };
        match kind {
            CobKind::Heartbeat(node) => {
                let Some(i) = self.index_of(node) else {
                    return FrameUse::Ignored;
                };
                if nmt::decode_heartbeat(f).is_err() {
                    return FrameUse::Malformed;
                }
                if !self.consumer.is_watched(node) {
                    self.consumer.watch(node, self.heartbeat_timeout);
                }
                if let Some(ev) = self.consumer.on_frame(f, now) {
                    self.on_heartbeat_event(i, ev, now);
                }
                FrameUse::Used
            }
            CobKind::Emcy(node) => {
                if self.index_of(node).is_none() {
                    return FrameUse::Ignored;
                }
                let Some(e) = Emcy::from_frame(f) else {
                    return FrameUse::Malformed;
                };
                // A drive that lost its master (RPDO time-out, heartbeat) reports it with a
                // communication EMCY (0x81xx, 0x82xx). During a bring-up that is expected
                // (the driver is re-configuring it after an outage); while running it latches
                // like every other EMCY.
                let communication = matches!(e.code >> 8, 0x81 | 0x82);
                if e.is_reset() || (communication && !self.was_running) {
                    self.event(format!("{e}"));
                } else {
                    self.latch(Some(node), false, format!("{e}"));
                }
                FrameUse::Used
            }
            CobKind::Tpdo(_, node) => {
                let Some(i) = self.index_of(node) else {
                    return FrameUse::Ignored;
                };
                let id = f.standard_id().expect("classified");
                let Some(p) = self
                    .plan
                    .tpdos
                    .iter()
                    .find(|p| p.cob_id_base + u16::from(node) == id)
                else {
                    return FrameUse::Ignored;
                };
                if self.nodes[i].phase != Phase::Started {
                    return FrameUse::Ignored;
                }
                let Ok(values) = p.mapping.decode(f.payload()) else {
                    return FrameUse::Malformed;
                };
                let cyclic = p.transmission_type == 1;
                let velocity_mapped = self.velocity_mapped;
                let period = self.settings.sync_period.as_secs_f64();
                let n = &mut self.nodes[i];
                for (addr, v) in values.iter() {
                    match *addr {
                        a if a == cia402::STATUSWORD => {
                            n.state = State::from_statusword(v.raw() as u16);
                        }
                        a if a == cia402::POSITION_ACTUAL => {
                            let p = n.axis.from_counts(v.as_i64());
                            if !velocity_mapped {
                                n.velocity = n.position.map(|old| (p - old) / period);
                            }
                            n.position = Some(p);
                        }
                        a if a == cia402::VELOCITY_ACTUAL => {
                            n.velocity = Some(n.axis.from_counts(v.as_i64()));
                        }
                        a if a == cia402::TORQUE_ACTUAL => {
                            n.effort = v.as_i64() as f64 / 1000.0 * n.axis.rated_effort;
                        }
                        _ => {}
                    }
                }
                if cyclic {
                    n.rx_this_cycle += 1;
                }
                self.last_rx_ns = stamp_ns;
                if !self.cycle_reported && self.cycle_complete() {
                    self.cycle_reported = true;
                    self.sample = Some(self.make_sample());
                }
                FrameUse::Used
            }
            CobKind::SdoTx(node) => {
                let Some(i) = self.index_of(node) else {
                    return FrameUse::Ignored;
                };
                let Some((outcome, reply)) = self.nodes[i].sdo.on_frame(f) else {
                    return FrameUse::Ignored;
                };
                self.pending_out.extend(reply);
                self.on_sdo(i, outcome, now);
                FrameUse::Used
            }
            CobKind::Sync => {
                if !self.foreign_sync_warned {
                    self.foreign_sync_warned = true;
                    self.event("another SYNC producer is on the bus".into());
                }
                FrameUse::Ignored
            }
            CobKind::Nmt | CobKind::Rpdo(..) | CobKind::SdoRx(_) => FrameUse::Ignored,
        }
    }

    fn on_heartbeat_event(&mut self, i: usize, ev: HeartbeatEvent, now: Instant) {
        let node = self.nodes[i].axis.node;
        let name = self.nodes[i].axis.name.clone();
        match ev {
            HeartbeatEvent::BootUp(_) => {
                self.event(format!("node {node} ({name}) booted: bring-up"));
                // The latches about this node are resolved by its reboot.
                self.latches.retain(|l| l.node != Some(node));
                if self.nodes[i].phase == Phase::Started && self.active.take().is_some() {
                    self.event("trajectory aborted".into());
                }
                self.restart_bring_up(i, now, now);
            }
            HeartbeatEvent::Timeout(_) => {
                self.latch(
                    Some(node),
                    false,
                    format!("heartbeat of node {node} ({name}) lost"),
                );
            }
            HeartbeatEvent::Resumed(_) => {
                self.event(format!("heartbeat of node {node} ({name}) resumed"));
            }
            HeartbeatEvent::StateChanged(_, state) => {
                let n = &mut self.nodes[i];
                if n.phase != Phase::Started {
                    return;
                }
                if state == NmtState::Operational {
                    n.seen_operational = true;
                    return;
                }
                // Only a change away from Operational after it was reported: a heartbeat
                // sent before the node processed our NMT start is not one.
                if n.seen_operational && self.link_up {
                    self.latch(
                        Some(node),
                        false,
                        format!("node {node} ({name}) left Operational: {state:?}"),
                    );
                }
            }
        }
    }

    fn on_sdo(&mut self, i: usize, outcome: SdoOutcome, now: Instant) {
        let retry = now + Duration::from_millis(self.settings.bring_up.retry_ms.into());
        let node = self.nodes[i].axis.node;
        match (self.nodes[i].phase, outcome) {
            (Phase::Configuring(step), SdoOutcome::Downloaded(addr))
                if self.nodes[i].writes.get(step).map(|w| w.0) == Some(addr) =>
            {
                if addr == profile::HEARTBEAT_TIME {
                    // Armed now: a drive whose first heartbeat never comes is lost too.
                    self.consumer.watch_from(
                        node,
                        self.heartbeat_timeout,
                        now,
                        self.heartbeat_period,
                    );
                }
                self.next_sdo(i, step + 1, now);
            }
            (Phase::Verifying, SdoOutcome::Uploaded(addr, raw, _))
                if addr == cia402::MODES_OF_OPERATION_DISPLAY =>
            {
                if raw as u8 as i8 == cia402::MODE_CSP {
                    self.pending_out
                        .push(nmt::command_frame(NmtCommand::Start, node));
                    let n = &mut self.nodes[i];
                    n.phase = Phase::Started;
                    n.state = None;
                    n.position = None;
                    n.rx_this_cycle = 0;
                } else {
                    self.nodes[i].last_error =
                        format!("mode display reads {}, expected 8 (CSP)", raw as u8 as i8);
                    self.restart_bring_up(i, retry, now);
                }
            }
            (_, SdoOutcome::Aborted(addr, code)) => {
                self.nodes[i].last_error = format!("SDO {addr}: {code}");
                self.event(format!(
                    "node {node} ({}): SDO {addr} aborted: {code}; bring-up again in {} ms",
                    self.nodes[i].axis.name, self.settings.bring_up.retry_ms
                ));
                self.restart_bring_up(i, retry, now);
            }
            (_, other) => {
                self.nodes[i].last_error = format!("unexpected SDO answer {other:?}");
                self.restart_bring_up(i, retry, now);
            }
        }
    }

    fn next_sdo(&mut self, i: usize, step: usize, now: Instant) {
        let n = &mut self.nodes[i];
        let req = if let Some(&(addr, v)) = n.writes.get(step) {
            n.phase = Phase::Configuring(step);
            n.sdo.download(addr, v, now)
        } else {
            n.phase = Phase::Verifying;
            n.sdo.upload(cia402::MODES_OF_OPERATION_DISPLAY, now)
        };
        match req {
            Ok(f) => self.pending_out.push(f),
            Err(e) => {
                n.last_error = e.to_string();
                n.sdo.cancel();
                n.phase = Phase::Waiting(now);
            }
        }
    }

    /// Whether every started node sent all its every-SYNC TPDOs in this cycle.
    fn cycle_complete(&self) -> bool {
        let mut any = false;
        for n in &self.nodes {
            if n.phase == Phase::Started {
                any = true;
                if n.rx_this_cycle < self.cyclic_tpdos {
                    return false;
                }
            }
        }
        any
    }

    fn make_sample(&self) -> JointSample {
        let mut s = JointSample {
            stamp_ns: self.last_rx_ns,
            position: Vec::with_capacity(self.nodes.len()),
            velocity: Vec::with_capacity(self.nodes.len()),
            effort: Vec::with_capacity(self.nodes.len()),
            fault_mask: 0,
        };
        for (i, n) in self.nodes.iter().enumerate() {
            // A late TPDO is a missed cycle (counted), not a drive fault.
            let ok = n.phase == Phase::Started
                && n.state == Some(State::OperationEnabled)
                && n.position.is_some();
            if !ok {
                s.fault_mask |= 1 << i;
            }
            let p = n.position.unwrap_or(f64::NAN);
            s.position.push(p);
            // Velocity actual, or (not mapped) the position difference over one cycle.
            s.velocity.push(n.velocity.unwrap_or(0.0));
            s.effort
                .push(if self.effort_mapped { n.effort } else { 0.0 });
        }
        s
    }

    /// A trajectory arrived (`now_ns`: `CLOCK_REALTIME`, for its planned start). Checked
    /// against the limits before anything is sent; in `reject` mode a violating one is
    /// refused, in `clamp` mode accepted and clamped when sent. The same as
    /// [`Driver::trajectory_check`], [`TrajectoryCheck::run`] and
    /// [`Driver::start_trajectory`] in one go; a cyclic loop runs the check (which samples
    /// the whole trajectory at the SYNC rate) outside its real-time path.
    pub fn on_trajectory(
        &mut self,
        msg: &JointTrajectory,
        now: Instant,
        now_ns: u64,
    ) -> Result<u64, TrajectoryError> {
        let checked = self.trajectory_check().run(msg, now_ns);
        self.start_trajectory(checked, now)
    }

    /// A snapshot of what a trajectory is checked against: axes, present setpoints,
    /// limits, SYNC period, whether the driver can execute trajectories now.
    pub fn trajectory_check(&self) -> TrajectoryCheck {
        // Cheap enough for the cycle: 7 axes and setpoints.
        TrajectoryCheck {
            axes: self.nodes.iter().map(|n| n.axis.clone()).collect(),
            start: self.nodes.iter().map(|n| n.setpoint).collect(),
            period: self.settings.sync_period,
            limits: self.settings.limits.clone(),
            not_ready: self.stop_reason(),
        }
    }

    /// Starts a trajectory that passed [`TrajectoryCheck::run`] (or counts its rejection):
    /// on the first SYNC from now (or its planned start). Refused if the driver stopped
    /// since the check, or if the setpoints moved since and the first point is now too far
    /// from them.
    pub fn start_trajectory(
        &mut self,
        checked: Result<CheckedTrajectory, TrajectoryError>,
        now: Instant,
    ) -> Result<u64, TrajectoryError> {
        let r = checked.and_then(|c| self.accept(c, now));
        match &r {
            Ok(id) => {
                self.stats.trajectories += 1;
                if self.active.is_some() {
                    self.event(format!("trajectory {id} replaces the running one"));
                }
            }
            Err(e) => {
                self.stats.rejected += 1;
                self.event(format!("rejected: {e}"));
            }
        }
        r
    }

    fn accept(&mut self, c: CheckedTrajectory, now: Instant) -> Result<u64, TrajectoryError> {
        let id = c.traj.id;
        if let Some(n) = &c.note {
            self.event(n.clone());
        }
        if let Some(reason) = self.stop_reason() {
            return Err(TrajectoryError::NotReady { id, reason });
        }
        // The check saw the setpoints of its snapshot; a running trajectory may have moved
        // them since: the first point must still be near the present ones.
        let mut first = [0.0f64; MAX_JOINTS];
        c.traj.sample(0.0, &mut first);
        for (j, n) in self.nodes.iter().enumerate().take(c.traj.joints) {
            if (n.setpoint - c.start[j]).abs() > 1e-12 {
                let d = (first[j] - n.setpoint).abs();
                if d > self.settings.limits.max_start_deviation {
                    return Err(TrajectoryError::Limit {
                        id,
                        joint: n.axis.name.clone(),
                        t_s: 0.0,
                        what: "distance of the first point from the present setpoint",
                        value: d,
                        limit: self.settings.limits.max_start_deviation,
                    });
                }
            }
        }
        // Start on the SYNC grid, so that the samples are those the check saw.
        let period = self.settings.sync_period;
        let mut start = self.sync.next_due();
        if c.delay_s > 0.0 {
            let k = (c.delay_s / period.as_secs_f64()).ceil() as u32;
            start += period * k;
        }
        let _ = now;
        self.active = Some(Active {
            traj: c.traj,
            start,
        });
        Ok(id)
    }

    /// An operator command: `Abort` latches a quick stop, `Reset` clears every latch,
    /// allows one fault reset per drive and restarts the bring-up of drives whose
    /// heartbeat was lost.
    pub fn on_operator(&mut self, kind: OperatorCommandKind, now: Instant) {
        match kind {
            OperatorCommandKind::Abort => {
                if self.active.take().is_some() {
                    self.event("trajectory aborted".into());
                }
                self.latch(None, true, "operator abort".into());
            }
            OperatorCommandKind::Reset => {
                self.event("operator reset: clearing stops, fault reset allowed".into());
                self.latches.clear();
                for i in 0..self.nodes.len() {
                    self.nodes[i].fault_reset = true;
                    let node = self.nodes[i].axis.node;
                    if self.consumer.is_timed_out(node) {
                        self.restart_bring_up(i, now, now);
                    }
                }
            }
            _ => {}
        }
    }

    /// SIGTERM: quick stop every drive, then [`Driver::shutdown_complete`].
    pub fn request_shutdown(&mut self, now: Instant) {
        if self.shutdown_at.is_none() {
            self.shutdown_at = Some(now);
            self.active = None;
            self.event("shutdown: quick stop of every drive".into());
        }
    }

    /// Whether every started drive has left Operation Enabled (or the time is up).
    pub fn shutdown_complete(&self, now: Instant) -> bool {
        let Some(at) = self.shutdown_at else {
            return false;
        };
        if now.duration_since(at) >= self.settings.shutdown_timeout || !self.link_up {
            return true;
        }
        // At least one SYNC after the request, so that the quick stop went out.
        now.duration_since(at) > self.settings.sync_period
            && self
                .nodes
                .iter()
                .all(|n| n.phase != Phase::Started || n.state != Some(State::OperationEnabled))
    }

    /// Whether received frames are still waiting to be read (the loop reads a bounded batch
    /// per wake-up; after a stall of the loop the drives' answers queue up). While they wait,
    /// for at most one heartbeat timeout, no heartbeat is declared lost: the one that proves
    /// the drive alive may be among them.
    pub fn set_rx_backlog(&mut self, pending: bool, now: Instant) {
        if pending {
            self.rx_backlog_since.get_or_insert(now);
        } else {
            self.rx_backlog_since = None;
        }
    }

    /// Timers and the SYNC cycle; appends the frames to send to `out`.
    pub fn poll(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        out.append(&mut self.pending_out);
        if !self.link_up {
            // Nothing can be sent; the bring-up restarts when the link is back.
            while self.sync.poll(now).is_some() {}
            return;
        }
        for i in 0..self.nodes.len() {
            if let Some((outcome, abort)) = self.nodes[i].sdo.check_timeout(now) {
                out.push(abort);
                self.on_sdo(i, outcome, now);
            }
            if let Phase::Waiting(at) = self.nodes[i].phase
                && now >= at
            {
                self.stats.bring_ups += 1;
                let node = self.nodes[i].axis.node;
                self.pending_out
                    .push(nmt::command_frame(NmtCommand::EnterPreOperational, node));
                self.next_sdo(i, 0, now);
            }
        }
        // While received frames wait (at most one timeout), a heartbeat may be among them.
        let backlog = self
            .rx_backlog_since
            .is_some_and(|t| now.duration_since(t) < self.heartbeat_timeout);
        let overdue = if backlog {
            Vec::new()
        } else {
            self.consumer.check(now)
        };
        for ev in overdue {
            if let HeartbeatEvent::Timeout(node) = ev
                && let Some(i) = self.index_of(node)
            {
                self.on_heartbeat_event(i, ev, now);
            }
        }
        out.append(&mut self.pending_out);
        let grid = self.sync.next_due();
        if let Some(sync) = self.sync.poll(now) {
            self.cycle(grid, out);
            out.push(sync);
            self.stats.syncs += 1;
        }
    }

    fn cycle(&mut self, t: Instant, out: &mut Vec<CanFrame>) {
        // Close the cycle that ends now: while running, every started drive must have sent
        // its every-SYNC TPDOs, and the loop must not have skipped SYNC slots.
        let skipped = self.sync.missed() - self.sync_missed_seen;
        self.sync_missed_seen = self.sync.missed();
        if self.was_running {
            self.stats.missed_cycles += skipped;
            let late = self
                .nodes
                .iter()
                .find(|n| n.phase == Phase::Started && n.rx_this_cycle < self.cyclic_tpdos)
                .map(|n| n.axis.node);
            if late.is_some() {
                self.stats.missed_cycles += 1;
            }
            // The first few missed cycles are logged with their cause.
            if (skipped > 0 || late.is_some()) && self.missed_logged < 10 {
                self.missed_logged += 1;
                let what = match late {
                    Some(node) => format!("node {node} answered late"),
                    None => String::new(),
                };
                self.event(format!(
                    "missed cycle at SYNC {}: {skipped} slot(s) skipped {what}",
                    self.stats.syncs
                ));
            }
        }
        if !self.cycle_reported && self.nodes.iter().any(|n| n.rx_this_cycle > 0) {
            self.sample = Some(self.make_sample());
        }
        self.cycle_reported = false;
        // A started drive that leaves Operation Enabled on its own while the arm runs (a
        // fault without EMCY, its own quick stop) is latched, not re-enabled.
        if self.was_running
            && !self.is_running()
            && self.shutdown_at.is_none()
            && self.link_up
            && self.latches.is_empty()
            && let Some(n) = self
                .nodes
                .iter()
                .find(|n| n.phase == Phase::Started && n.state != Some(State::OperationEnabled))
        {
            let (node, reason) = (
                n.axis.node,
                format!(
                    "node {} ({}) left Operation Enabled: {:?}",
                    n.axis.node, n.axis.name, n.state
                ),
            );
            self.latch(Some(node), false, reason);
        }
        let running = self.is_running();
        self.was_running = running;
        if running {
            self.ever_running = true;
        }
        let may_enable = self.may_enable();
        if !running && self.active.take().is_some() {
            self.event("trajectory aborted".into());
        }
        let mut desired = [0.0f64; MAX_JOINTS];
        for (j, n) in self.nodes.iter().enumerate() {
            desired[j] = n.setpoint;
        }
        if running && let Some(a) = &mut self.active {
            let t_s = t.saturating_duration_since(a.start).as_secs_f64();
            a.traj.sample(t_s, &mut desired);
            // The trajectory's clock counts cycles, not wall time: after a stall of the loop
            // (`skipped` SYNC slots) the next setpoint continues from this one instead of
            // racing to catch up, which would leave the drives behind their targets (a
            // following error) and end the move with a jerk. The move ends that much later.
            if skipped > 0 {
                a.start += self.settings.sync_period * skipped.min(u64::from(u32::MAX)) as u32;
            }
            if t >= a.start && t_s >= a.traj.duration_s() {
                let id = a.traj.id;
                self.active = None;
                self.event(format!("trajectory {id} done"));
            }
        }
        let period = self.settings.sync_period.as_secs_f64();
        for (j, n) in self.nodes.iter_mut().enumerate() {
            if n.phase != Phase::Started {
                continue;
            }
            n.rx_this_cycle = 0;
            let Some(actual) = n.position else { continue };
            let (cw, target) = if running {
                let a = &n.axis;
                let step = a.max_velocity * period;
                let mut next = desired[j].clamp(n.setpoint - step, n.setpoint + step);
                next = next.clamp(a.min_position, a.max_position);
                if (next - desired[j]).abs() > 1e-12 {
                    self.stats.limited_steps += 1;
                }
                n.setpoint = next;
                (cia402::cw::ENABLE_OPERATION, next)
            } else {
                n.setpoint = actual.clamp(n.axis.min_position, n.axis.max_position);
                let cw = match n.state {
                    Some(state) if may_enable => {
                        cia402::command_towards_enabled(state, n.last_cw, n.fault_reset)
                    }
                    _ => cia402::cw::QUICK_STOP,
                };
                if n.state == Some(State::SwitchOnDisabled) {
                    // The fault reset (if any) is done.
                    n.fault_reset = false;
                }
                (cw, n.setpoint)
            };
            n.last_cw = cw;
            let counts = n.axis.to_counts(target);
            for p in &self.plan.rpdos {
                // At most 8 objects in 8 bytes: no allocation in the cycle.
                let objects = p.mapping.objects();
                let mut values = [Value::u16(0); 8];
                for (v, o) in values.iter_mut().zip(objects) {
                    *v = match o.addr {
                        a if a == cia402::CONTROLWORD => Value::u16(cw),
                        a if a == cia402::TARGET_POSITION => Value::i32(counts),
                        a if a == cia402::MODES_OF_OPERATION => Value::i8(cia402::MODE_CSP),
                        _ => Value::from_raw(o.ty, 0),
                    };
                }
                let (data, len) = p.mapping.pack_values(&values[..objects.len().min(8)]);
                let id = p.cob_id_base + u16::from(n.axis.node);
                out.push(CanFrame::new(id, &data[..len]).expect("planned COB-ID"));
            }
        }
    }

    /// The health to report: state and a short detail with the counters.
    pub fn health(&self, now: Instant) -> (HealthState, String) {
        let s = self.stats();
        let counters = format!(
            "sync={} miss={} ign={} mal={} traj={} rej={}",
            s.syncs,
            s.missed_cycles,
            s.ignored_frames,
            s.malformed_frames,
            s.trajectories,
            s.rejected
        );
        if self.shutdown_at.is_some() {
            return (
                HealthState::Stopping,
                format!("quick stop: shutdown; {counters}"),
            );
        }
        if !self.link_up {
            return (
                HealthState::Faulted,
                format!("CAN interface down; {counters}"),
            );
        }
        if let Some(l) = self.latches.iter().find(|l| !l.operator) {
            return (
                HealthState::Faulted,
                format!("quick stop: {}; {counters}", l.reason),
            );
        }
        if let Some(l) = self.latches.first() {
            return (
                HealthState::Degraded,
                format!("quick stop: {}; {counters}", l.reason),
            );
        }
        let timeout = Duration::from_millis(self.settings.bring_up.timeout_ms.into());
        if let Some(n) = self
            .nodes
            .iter()
            .find(|n| n.phase != Phase::Started || n.state != Some(State::OperationEnabled))
        {
            let what = match n.phase {
                Phase::Waiting(_) => "waiting".to_string(),
                Phase::Configuring(k) => format!("SDO {}/{}", k + 1, n.writes.len()),
                Phase::Verifying => "checking mode".into(),
                Phase::Started => format!("{:?}", n.state),
            };
            let mut detail = format!("bring-up: node {} {what}", n.axis.node);
            if !n.last_error.is_empty() {
                detail.push_str(&format!(" ({})", n.last_error));
            }
            let late = now.duration_since(n.bring_up_since) > timeout;
            if !late && !self.ever_running {
                detail.push_str(&format!("; {counters}"));
            }
            let state = if late {
                HealthState::Faulted
            } else if self.ever_running {
                HealthState::Degraded
            } else {
                HealthState::Starting
            };
            return (state, detail);
        }
        let what = match &self.active {
            Some(a) => format!("running trajectory {}", a.traj.id),
            None => "running, holding".into(),
        };
        (HealthState::Running, format!("{what}; {counters}"))
    }
}
