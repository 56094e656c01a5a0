//! One simulated CiA 402 drive: NMT slave, heartbeat producer, SDO server, PDOs at SYNC,
//! the power state machine, CSP position tracking with velocity and acceleration limits,
//! following error and communication loss detection, EMCY, and the injected faults.

use std::time::{Duration, Instant};

use canopen::cia402::{self, QuickStopOption, State, sw};
use canopen::config::Axis;
use canopen::emcy::{self, Emcy};
use canopen::nmt::{HeartbeatProducer, NmtAction, NmtSlave, NmtState};
use canopen::od::{Address, ObjectDictionary, Value};
use canopen::pdo::{self, Direction, PdoConfig};
use canopen::profile;
use canopen::sdo::{AbortCode, SdoHandler, SdoServer};
use canopen::{CanFrame, CobKind};

use crate::config::{Model, SimSection};

/// EMCY code of a missing RPDO stream (CiA 301: RPDO timeout).
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;

/// Frames a drive wants on the bus, each with the time it is due (later than now when the
/// drive is slowed down).
pub type Outbox = Vec<(Instant, CanFrame)>;

/// Counters of a drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveStats {
    /// SYNCs handled while operational.
    pub syncs: u64,
    /// RPDOs applied.
    pub rpdos: u64,
    /// Frames that addressed the drive but were malformed (RPDO length, SDO).
    pub malformed: u64,
    /// EMCYs sent.
    pub emcys: u64,
}

/// A simulated drive.
#[derive(Debug)]
pub struct SimDrive {
    axis: Axis,
    params: SimSection,
    nmt: NmtSlave,
    od: ObjectDictionary,
    power_up: ObjectDictionary,
    power: cia402::Drive,
    sdo: SdoServer,
    heartbeat: HeartbeatProducer,
    boot_due: Option<Instant>,
    rpdos: Vec<PdoConfig>,
    tpdos: Vec<PdoConfig>,
    pending_rpdo: Vec<(usize, [u8; 8], usize)>,
    last_rpdo: Option<Instant>,
    /// Physics, in the axis unit (rad or m).
    pos: f64,
    vel: f64,
    acc: f64,
    target: f64,
    ff_vel: f64,
    last_sync: Option<Instant>,
    last_step: Instant,
    target_limited: bool,
    following_since: Option<Instant>,
    following_error: bool,
    fault_reaction_until: Option<Instant>,
    /// Injections.
    heartbeat_dropped: bool,
    blocked: bool,
    silent: bool,
    slow: Duration,
    stats: DriveStats,
}

/// The SDO view of a drive: the dictionary plus the checks and side effects of writes.
struct Sdo<'a> {
    drive: &'a mut SimDrive,
    now: Instant,
    out: &'a mut Outbox,
}

impl SdoHandler for Sdo<'_> {
    fn sdo_read(&mut self, addr: Address) -> Result<Value, AbortCode> {
        self.drive.refresh_actuals();
        self.drive.od.sdo_read(addr)
    }

    fn sdo_write(&mut self, addr: Address, bytes: &[u8]) -> Result<(), AbortCode> {
        pdo::check_parameter_write(&self.drive.od, addr, bytes)?;
        if addr == cia402::MODES_OF_OPERATION {
            let mode = bytes.first().map_or(0, |b| *b as i8);
            if bytes.len() == 1 && mode != 0 && mode != cia402::MODE_CSP {
                // Only cyclic synchronous position is implemented.
                return Err(AbortCode::InvalidValue);
            }
        }
        let v = self.drive.od.sdo_write(addr, bytes)?;
        let d = &mut *self.drive;
        match addr {
            a if a == cia402::MODES_OF_OPERATION => {
                d.od.set_raw(cia402::MODES_OF_OPERATION_DISPLAY, v.raw())
                    .expect("profile object");
            }
            a if a == profile::HEARTBEAT_TIME => {
                d.heartbeat
                    .set_period(Duration::from_millis(v.raw().into()), self.now);
            }
            a if a == cia402::CONTROLWORD => {
                d.apply_controlword(v.raw() as u16, self.now, self.out)
            }
            _ => {}
        }
        Ok(())
    }
}

impl SimDrive {
    /// A drive powered up at `now`; it sends its boot-up message `boot_delay_ms` later.
    pub fn new(axis: Axis, params: SimSection, now: Instant) -> Self {
        let od = profile::power_up_dictionary(&axis);
        let pos = axis.initial_position;
        Self {
            nmt: NmtSlave::new(axis.node),
            sdo: SdoServer::new(axis.node),
            heartbeat: HeartbeatProducer::new(axis.node, Duration::ZERO),
            power_up: od.clone(),
            od,
            power: cia402::Drive::new(),
            boot_due: Some(now + Duration::from_millis(params.boot_delay_ms.into())),
            rpdos: Vec::new(),
            tpdos: Vec::new(),
            pending_rpdo: Vec::new(),
            last_rpdo: None,
            pos,
            vel: 0.0,
            acc: 0.0,
            target: pos,
            ff_vel: 0.0,
            last_sync: None,
            last_step: now,
            target_limited: false,
            following_since: None,
            following_error: false,
            fault_reaction_until: None,
            heartbeat_dropped: false,
            blocked: false,
            silent: false,
            slow: Duration::ZERO,
            stats: DriveStats::default(),
            axis,
            params,
        }
    }

    /// The node id.
    pub fn node(&self) -> u8 {
        self.axis.node
    }

    /// The axis.
    pub fn axis(&self) -> &Axis {
        &self.axis
    }

    /// NMT state (`None` before the boot-up message).
    pub fn nmt_state(&self) -> Option<NmtState> {
        self.boot_due.is_none().then(|| self.nmt.state())
    }

    /// CiA 402 power state.
    pub fn power_state(&self) -> State {
        self.power.state()
    }

    /// Position, axis unit.
    pub fn position(&self) -> f64 {
        self.pos
    }

    /// Velocity, axis unit per second.
    pub fn velocity(&self) -> f64 {
        self.vel
    }

    /// Counters.
    pub fn stats(&self) -> DriveStats {
        self.stats
    }

    /// Stops or resumes the heartbeat (injection).
    pub fn set_heartbeat_dropped(&mut self, dropped: bool) {
        self.heartbeat_dropped = dropped;
    }

    /// Blocks or frees the joint (injection).
    pub fn set_blocked(&mut self, blocked: bool) {
        self.blocked = blocked;
    }

    /// Silences the node (injection).
    pub fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }

    /// Delays every answer (injection).
    pub fn set_slow(&mut self, delay: Duration) {
        self.slow = delay;
    }

    /// One line for `status`.
    pub fn describe(&self) -> String {
        format!(
            "node {} {}: nmt {:?} power {:?} pos {:.5} vel {:.5}{}{}{}{}",
            self.axis.node,
            self.axis.name,
            self.nmt_state(),
            self.power.state(),
            self.pos,
            self.vel,
            if self.heartbeat_dropped {
                " [no heartbeat]"
            } else {
                ""
            },
            if self.blocked { " [blocked]" } else { "" },
            if self.silent { " [silent]" } else { "" },
            if self.slow.is_zero() {
                String::new()
            } else {
                format!(" [slow {:?}]", self.slow)
            },
        )
    }

    fn emit(&mut self, now: Instant, frame: CanFrame, out: &mut Outbox) {
        if !self.silent {
            out.push((now + self.slow, frame));
        }
    }

    fn emcy(&mut self, code: u16, register: u8, now: Instant, out: &mut Outbox) {
        self.od
            .set_raw(profile::ERROR_REGISTER, register.into())
            .expect("profile object");
        self.stats.emcys += 1;
        let state = self.power.statusword(0).to_le_bytes();
        let e = Emcy {
            node: self.axis.node,
            code,
            register,
            manufacturer: [state[0], state[1], 0, 0, 0],
        };
        self.emit(now, e.to_frame(), out);
    }

    /// Raises a drive fault: EMCY, Fault Reaction Active (stop), then Fault.
    pub fn raise_fault(&mut self, code: u16, register: u8, now: Instant, out: &mut Outbox) {
        if matches!(
            self.power.state(),
            State::Fault | State::FaultReactionActive
        ) {
            return;
        }
        self.step(now);
        self.power.fault();
        self.vel = 0.0;
        self.acc = 0.0;
        self.fault_reaction_until =
            Some(now + Duration::from_millis(self.params.fault_reaction_ms.into()));
        tracing::warn!(
            node = self.axis.node,
            code = format!("{code:#06x}"),
            "drive fault"
        );
        self.emcy(code, register | emcy::register::GENERIC, now, out);
    }

    /// Power cycle: the drive reboots with its power-up dictionary (the joint stays where
    /// it is).
    pub fn power_cycle(&mut self, now: Instant) {
        self.step(now);
        self.od = self.power_up.clone();
        self.power = cia402::Drive::new();
        self.nmt = NmtSlave::new(self.axis.node);
        self.heartbeat = HeartbeatProducer::new(self.axis.node, Duration::ZERO);
        self.boot_due = Some(now + Duration::from_millis(self.params.boot_delay_ms.into()));
        self.rpdos.clear();
        self.tpdos.clear();
        self.pending_rpdo.clear();
        self.last_rpdo = None;
        self.last_sync = None;
        self.vel = 0.0;
        self.acc = 0.0;
        self.target = self.pos;
        self.ff_vel = 0.0;
        self.following_since = None;
        self.following_error = false;
        self.fault_reaction_until = None;
    }

    fn reset_communication(&mut self, now: Instant) {
        for (addr, e) in self.power_up.iter() {
            if addr.index < 0x2000 {
                self.od
                    .set_raw(addr, e.value.raw())
                    .expect("same dictionary");
            }
        }
        self.heartbeat = HeartbeatProducer::new(self.axis.node, Duration::ZERO);
        self.rpdos.clear();
        self.tpdos.clear();
        self.pending_rpdo.clear();
        self.boot_due = Some(now + Duration::from_millis(self.params.boot_delay_ms.into()));
    }

    /// Handles a frame from the bus.
    pub fn on_frame(&mut self, f: &CanFrame, now: Instant, out: &mut Outbox) {
        if let Some(action) = self.nmt.on_frame(f) {
            if self.boot_due.is_some() {
                return;
            }
            match action {
                NmtAction::ResetNode => self.power_cycle(now),
                NmtAction::ResetCommunication => self.reset_communication(now),
                NmtAction::None => {
                    if self.nmt.state() == NmtState::Operational {
                        self.load_pdos();
                    }
                }
            }
            return;
        }
        if self.boot_due.is_some() {
            return;
        }
        let state = self.nmt.state();
        match CobKind::of_frame(f) {
            Some(CobKind::Sync)
                if state == NmtState::Operational && canopen::sync::decode(f).is_some() =>
            {
                self.on_sync(now, out);
            }
            Some(CobKind::SdoRx(n)) if n == self.axis.node && state != NmtState::Stopped => {
                let server = self.sdo.clone();
                let mut handler = Sdo {
                    drive: self,
                    now,
                    out,
                };
                let reply = server.on_frame(f, &mut handler);
                if let Some(r) = reply {
                    self.emit(now, r, out);
                }
            }
            _ if state == NmtState::Operational => {
                let Some(id) = f.standard_id() else { return };
                let Some(i) = self.rpdos.iter().position(|p| p.cob_id == id) else {
                    return;
                };
                let len = self.rpdos[i].mapping.len_bytes();
                if f.payload().len() != len {
                    self.stats.malformed += 1;
                    self.emcy(
                        emcy::code::PDO_LENGTH,
                        emcy::register::GENERIC | emcy::register::COMMUNICATION,
                        now,
                        out,
                    );
                    return;
                }
                if (1..=240).contains(&self.rpdos[i].transmission_type) {
                    self.pending_rpdo.retain(|p| p.0 != i);
                    self.pending_rpdo.push((i, f.data, len));
                } else {
                    self.apply_rpdo(i, &f.data[..len], now, out);
                }
            }
            _ => {}
        }
    }

    fn load_pdos(&mut self) {
        self.rpdos = (1..=4)
            .filter_map(|n| pdo::read_config(&self.od, Direction::Receive, n))
            .collect();
        self.tpdos = (1..=4)
            .filter_map(|n| pdo::read_config(&self.od, Direction::Transmit, n))
            .collect();
        self.pending_rpdo.clear();
    }

    fn apply_rpdo(&mut self, i: usize, data: &[u8], now: Instant, out: &mut Outbox) {
        let before = self.od.get_raw(cia402::CONTROLWORD);
        if self.rpdos[i].mapping.unpack(data, &mut self.od).is_err() {
            self.stats.malformed += 1;
            return;
        }
        self.stats.rpdos += 1;
        self.last_rpdo = Some(now);
        let cw = self.od.get_raw(cia402::CONTROLWORD) as u16;
        let maps_cw = self.rpdos[i]
            .mapping
            .objects()
            .iter()
            .any(|o| o.addr == cia402::CONTROLWORD);
        if maps_cw || cw as u32 != before {
            self.apply_controlword(cw, now, out);
        }
    }

    fn quick_stop_option(&self) -> QuickStopOption {
        QuickStopOption::from_code(self.od.get_i64(cia402::QUICK_STOP_OPTION))
    }

    fn apply_controlword(&mut self, cw: u16, now: Instant, out: &mut Outbox) {
        let option = self.quick_stop_option();
        let before = self.power.state();
        if let Some(state) = self.power.on_controlword(cw, option) {
            tracing::debug!(node = self.axis.node, ?before, ?state, "power state");
            if before == State::Fault {
                // Fault reset: errors gone.
                self.following_error = false;
                self.following_since = None;
                self.emcy(emcy::code::NO_ERROR, 0, now, out);
            }
            if state == State::OperationEnabled {
                // Enabling holds the present position until the first setpoint.
                self.following_since = None;
                self.last_rpdo = Some(now);
            }
        }
    }

    fn on_sync(&mut self, now: Instant, out: &mut Outbox) {
        self.step(now);
        self.stats.syncs += 1;
        let period = self.last_sync.map(|t| now.duration_since(t));
        self.last_sync = Some(now);
        let pending = std::mem::take(&mut self.pending_rpdo);
        for (i, data, len) in pending {
            self.apply_rpdo(i, &data[..len], now, out);
        }
        // The new setpoint, clamped to the software limits.
        let min = self
            .axis
            .from_counts(self.od.get_i64(profile::SOFTWARE_LIMIT_MIN));
        let max = self
            .axis
            .from_counts(self.od.get_i64(profile::SOFTWARE_LIMIT_MAX));
        let raw = self
            .axis
            .from_counts(self.od.get_i64(cia402::TARGET_POSITION));
        let target = raw.clamp(min.min(max), max.max(min));
        self.target_limited = target != raw;
        if self.power.state().is_enabled() {
            self.ff_vel = match period {
                Some(p) if !p.is_zero() => (target - self.target) / p.as_secs_f64(),
                _ => 0.0,
            }
            .clamp(-self.axis.max_velocity, self.axis.max_velocity);
            self.target = target;
        } else {
            self.target = self.pos;
            self.ff_vel = 0.0;
        }
        self.refresh_actuals();
        let count = self.stats.syncs;
        for k in 0..self.tpdos.len() {
            let tt = u64::from(self.tpdos[k].transmission_type);
            if (1..=240).contains(&tt) && count.is_multiple_of(tt) {
                let (data, n) = self.tpdos[k]
                    .mapping
                    .pack(&self.od)
                    .expect("mapping checked on write");
                let f = CanFrame::new(self.tpdos[k].cob_id, &data[..n]).expect("11-bit COB-ID");
                self.emit(now, f, out);
            }
        }
    }

    fn statusword_extra(&self) -> u16 {
        let mut s = 0;
        let state = self.power.state();
        if state.is_enabled() {
            s |= sw::FOLLOWING_TARGET;
            if (self.target - self.pos).abs() < self.axis.following_error_window / 4.0
                && self.vel.abs() < self.axis.max_velocity * 0.01
            {
                s |= sw::TARGET_REACHED;
            }
        }
        if self.target_limited {
            s |= sw::INTERNAL_LIMIT;
        }
        if self.following_error {
            s |= sw::FOLLOWING_ERROR;
        }
        if self.blocked {
            s |= sw::WARNING;
        }
        s
    }

    fn refresh_actuals(&mut self) {
        let a = &self.axis;
        let torque = if self.blocked && self.power.state().is_enabled() {
            1000.0 * (self.target - self.pos).signum()
        } else {
            1000.0 * (0.8 * self.acc / a.max_acceleration + 0.2 * self.vel / a.max_velocity)
        };
        let values = [
            (
                cia402::STATUSWORD,
                u32::from(self.power.statusword(self.statusword_extra())),
            ),
            (cia402::POSITION_ACTUAL, a.to_counts(self.pos) as u32),
            (cia402::VELOCITY_ACTUAL, a.to_counts(self.vel) as u32),
            (
                cia402::TORQUE_ACTUAL,
                torque.round().clamp(-1000.0, 1000.0) as i16 as u16 as u32,
            ),
        ];
        for (addr, v) in values {
            self.od.set_raw(addr, v).expect("profile object");
        }
    }

    /// Integrates the joint from the last step to `now`.
    pub fn step(&mut self, now: Instant) {
        let total = now.saturating_duration_since(self.last_step).as_secs_f64();
        self.last_step = now;
        if total <= 0.0 {
            return;
        }
        let h = f64::from(self.params.physics_step_us) * 1e-6;
        let steps = (total / h).ceil().max(1.0);
        let dt = total / steps;
        for _ in 0..steps as u64 {
            self.integrate(dt);
        }
    }

    fn integrate(&mut self, dt: f64) {
        let a = &self.axis;
        let state = self.power.state();
        let acc = match state {
            _ if self.blocked => {
                self.vel = 0.0;
                self.acc = 0.0;
                return;
            }
            State::OperationEnabled => {
                let w = std::f64::consts::TAU * self.params.bandwidth_hz;
                let e = self.target - self.pos;
                match self.params.model {
                    Model::SecondOrder => w * w * e + 2.0 * w * (self.ff_vel - self.vel),
                    Model::FirstOrder => {
                        let v_des = (self.ff_vel + w * e).clamp(-a.max_velocity, a.max_velocity);
                        (v_des - self.vel) / dt
                    }
                }
            }
            State::QuickStopActive => {
                if self.vel.abs() <= a.quick_stop_deceleration * dt {
                    self.vel = 0.0;
                    self.acc = 0.0;
                    return;
                }
                -self.vel.signum() * a.quick_stop_deceleration
            }
            _ => {
                // Power stage off, brake on.
                self.vel = 0.0;
                self.acc = 0.0;
                return;
            }
        };
        let limit = if state == State::QuickStopActive {
            a.quick_stop_deceleration
        } else {
            a.max_acceleration
        };
        self.acc = acc.clamp(-limit, limit);
        self.vel = (self.vel + self.acc * dt).clamp(-a.max_velocity, a.max_velocity);
        self.pos += self.vel * dt;
    }

    /// Timers: boot-up, heartbeat, fault reaction, quick stop end, following error, RPDO
    /// timeout.
    pub fn poll(&mut self, now: Instant, out: &mut Outbox) {
        if let Some(due) = self.boot_due {
            if now < due {
                return;
            }
            self.boot_due = None;
            let f = self.nmt.boot_up();
            self.power.initialised();
            self.emit(now, f, out);
            tracing::info!(node = self.axis.node, "boot-up");
        }
        if let Some(f) = self.heartbeat.poll(now, self.nmt.state())
            && !self.heartbeat_dropped
        {
            self.emit(now, f, out);
        }
        self.step(now);
        if let Some(t) = self.fault_reaction_until
            && now >= t
        {
            self.fault_reaction_until = None;
            self.power.fault_reaction_done();
        }
        if self.power.state() == State::QuickStopActive && self.vel == 0.0 {
            self.power.quick_stop_done(self.quick_stop_option());
        }
        if self.power.state().is_enabled() {
            let err = (self.target - self.pos).abs();
            if err > self.axis.following_error_window {
                let since = *self.following_since.get_or_insert(now);
                let timeout = Duration::from_millis(self.axis.following_error_timeout_ms.into());
                if now.duration_since(since) > timeout {
                    self.following_error = true;
                    self.raise_fault(
                        emcy::code::FOLLOWING_ERROR,
                        emcy::register::PROFILE,
                        now,
                        out,
                    );
                }
            } else {
                self.following_since = None;
            }
            let timeout = Duration::from_millis(self.params.rpdo_timeout_ms.into());
            // Once per time-out, as a drive does: the quick stop it starts keeps the power
            // state enabled (QuickStopActive), and repeating the EMCY on every poll until
            // the master is back made the stale EMCYs of an outage reach the master after
            // it had re-enabled the arm (a fault latched on recovery).
            if !timeout.is_zero()
                && self.power.state() == State::OperationEnabled
                && self
                    .last_rpdo
                    .is_some_and(|t| now.duration_since(t) > timeout)
            {
                tracing::warn!(node = self.axis.node, "no RPDO for {timeout:?}: quick stop");
                self.power
                    .on_controlword(cia402::cw::QUICK_STOP, self.quick_stop_option());
                self.emcy(
                    EMCY_RPDO_TIMEOUT,
                    emcy::register::GENERIC | emcy::register::COMMUNICATION,
                    now,
                    out,
                );
            }
        }
    }

    /// The next time [`SimDrive::poll`] has something to do (besides integrating).
    pub fn next_deadline(&self) -> Option<Instant> {
        [
            self.boot_due,
            self.heartbeat.next_due(),
            self.fault_reaction_until,
        ]
        .into_iter()
        .flatten()
        .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use canopen::config::AxisUnit;
    use canopen::nmt::{self, NmtCommand};
    use canopen::sdo::{SdoClient, SdoOutcome};

    fn axis() -> Axis {
        Axis {
            name: "j1".into(),
            node: 1,
            unit: AxisUnit::Radian,
            counts_per_unit: 1.0e6,
            min_position: -3.0,
            max_position: 3.0,
            max_velocity: 1.5,
            max_acceleration: 8.0,
            rated_effort: 80.0,
            following_error_window: 0.05,
            following_error_timeout_ms: 20,
            quick_stop_deceleration: 8.0,
            initial_position: 0.1,
        }
    }

    /// A drive, a clock and a tiny master to talk to it.
    struct Bench {
        d: SimDrive,
        t: Instant,
        out: Outbox,
    }

    impl Bench {
        fn new() -> Self {
            let t = Instant::now();
            let mut b = Self {
                d: SimDrive::new(axis(), SimSection::default(), t),
                t,
                out: Vec::new(),
            };
            b.advance(Duration::from_millis(60));
            let boot = b.take();
            assert_eq!(
                boot.iter().map(|f| f.to_string()).collect::<Vec<_>>(),
                ["701#00"]
            );
            b
        }
        fn advance(&mut self, d: Duration) {
            let end = self.t + d;
            while self.t < end {
                self.t = (self.t + Duration::from_millis(1)).min(end);
                self.d.poll(self.t, &mut self.out);
            }
        }
        fn take(&mut self) -> Vec<CanFrame> {
            std::mem::take(&mut self.out)
                .into_iter()
                .map(|(_, f)| f)
                .collect()
        }
        fn feed(&mut self, f: CanFrame) -> Vec<CanFrame> {
            self.d.on_frame(&f, self.t, &mut self.out);
            self.take()
        }
        fn sdo_write(&mut self, addr: Address, v: Value) -> SdoOutcome {
            let mut c = SdoClient::new(1, Duration::from_millis(50));
            let req = c.download(addr, v, self.t).unwrap();
            let resp = self.feed(req);
            c.on_frame(&resp[0]).unwrap().0
        }
        fn sync(&mut self) -> Vec<CanFrame> {
            self.feed(CanFrame::new(0x080, &[]).unwrap())
        }
        fn rpdo(&mut self, cw: u16, pos: f64) {
            let counts = self.d.axis.to_counts(pos);
            let mut data = cw.to_le_bytes().to_vec();
            data.extend_from_slice(&counts.to_le_bytes());
            let r = self.feed(CanFrame::new(0x201, &data).unwrap());
            assert!(r.is_empty(), "{r:?}");
        }
        /// Configures like the driver does and enables the drive.
        fn bring_up(&mut self) {
            let plan = profile::PdoSection::default().validate().unwrap();
            for (addr, v) in
                profile::bring_up_writes(&self.d.axis, 20, 6, Duration::from_millis(4), &plan)
            {
                assert_eq!(
                    self.sdo_write(addr, v),
                    SdoOutcome::Downloaded(addr),
                    "{addr}"
                );
            }
            self.feed(nmt::command_frame(NmtCommand::Start, 1));
            let pos = self.d.position();
            for cw in [0x06, 0x07, 0x0F] {
                self.rpdo(cw, pos);
                self.sync();
            }
            assert_eq!(self.d.power_state(), State::OperationEnabled);
        }
    }

    #[test]
    fn bring_up_then_tracks_a_ramp_within_the_limits() {
        let mut b = Bench::new();
        b.bring_up();
        // Accelerate at 4 rad/s² to 1 rad/s, then cruise; 1 s at 250 Hz.
        let start = b.d.position();
        let ramp = |t: f64| {
            if t < 0.25 {
                2.0 * t * t
            } else {
                0.125 + (t - 0.25)
            }
        };
        let mut max_err: f64 = 0.0;
        for k in 1..=250 {
            let target = start + ramp(k as f64 * 0.004);
            b.rpdo(0x0F, target);
            b.advance(Duration::from_millis(4));
            let tpdos: Vec<_> = b
                .sync()
                .into_iter()
                .filter(|f| f.id == 0x181 || f.id == 0x281)
                .collect();
            assert_eq!(tpdos.len(), 2, "TPDO1 and TPDO2 every SYNC");
            max_err = max_err.max((start + ramp((k - 1) as f64 * 0.004) - b.d.position()).abs());
            assert!(b.d.velocity().abs() <= 1.5 + 1e-9);
        }
        assert!(
            max_err < 0.02,
            "tracking error {max_err}: {} target {}",
            b.d.describe(),
            b.d.target
        );
        assert_eq!(b.d.power_state(), State::OperationEnabled);
        // TPDO1 carries statusword and position actual.
        let t: Vec<_> = b.sync().into_iter().filter(|f| f.id == 0x181).collect();
        let sw = u16::from_le_bytes([t[0].data[0], t[0].data[1]]);
        assert_eq!(State::from_statusword(sw), Some(State::OperationEnabled));
        let counts = i32::from_le_bytes(t[0].data[2..6].try_into().unwrap());
        assert!((b.d.axis.from_counts(counts.into()) - b.d.position()).abs() < 1e-5);
    }

    #[test]
    fn a_target_jump_is_rate_limited_and_ends_in_following_error() {
        let mut b = Bench::new();
        b.bring_up();
        let start = b.d.position();
        b.rpdo(0x0F, start + 1.0);
        b.sync();
        let mut emcy = None;
        for _ in 0..100 {
            b.advance(Duration::from_millis(4));
            for f in b.sync() {
                if let Some(e) = Emcy::from_frame(&f) {
                    emcy = Some(e);
                }
            }
            assert!(b.d.velocity().abs() <= 1.5 + 1e-9);
            b.rpdo(0x0F, start + 1.0);
        }
        let e = emcy.or_else(|| b.take().iter().find_map(Emcy::from_frame));
        let e = e.expect("EMCY following error");
        assert_eq!(e.code, emcy::code::FOLLOWING_ERROR);
        assert_eq!(b.d.power_state(), State::Fault);
    }

    #[test]
    fn heartbeat_drop_and_rpdo_timeout() {
        let mut b = Bench::new();
        b.bring_up();
        b.take();
        b.advance(Duration::from_millis(100));
        let hb = b.take().iter().filter(|f| f.id == 0x701).count();
        assert!((4..=6).contains(&hb), "{hb} heartbeats in 100 ms at 20 ms");
        b.d.set_heartbeat_dropped(true);
        b.advance(Duration::from_millis(100));
        // No RPDO for 100 ms: quick stop with EMCY 0x8250, and no heartbeat.
        let frames = b.take();
        assert!(frames.iter().all(|f| f.id != 0x701));
        let e = frames.iter().find_map(Emcy::from_frame).expect("EMCY");
        assert_eq!(e.code, EMCY_RPDO_TIMEOUT);
        assert!(matches!(b.d.power_state(), State::QuickStopActive));
    }

    #[test]
    fn sdo_checks_like_a_drive() {
        let mut b = Bench::new();
        assert_eq!(
            b.sdo_write(cia402::MODES_OF_OPERATION, Value::i8(1)),
            SdoOutcome::Aborted(cia402::MODES_OF_OPERATION, AbortCode::InvalidValue)
        );
        assert_eq!(
            b.sdo_write(cia402::STATUSWORD, Value::u16(0)),
            SdoOutcome::Aborted(cia402::STATUSWORD, AbortCode::ReadOnly)
        );
        let a = Address::new(0x1A00, 1);
        assert_eq!(
            b.sdo_write(a, Value::u32(0x6064_0020)),
            SdoOutcome::Aborted(a, AbortCode::DeviceState),
            "mapping of a valid PDO"
        );
        // A reset node reboots with a boot-up message.
        b.feed(nmt::command_frame(NmtCommand::ResetNode, 0));
        b.advance(Duration::from_millis(60));
        assert!(b.take().iter().any(|f| f.to_string() == "701#00"));
    }
}
