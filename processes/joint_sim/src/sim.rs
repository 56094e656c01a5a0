//! The simulator: every drive of the network on one bus, the delay queue of slowed-down
//! answers, scheduled and runtime fault injection.

use std::time::{Duration, Instant};

use canopen::CanFrame;
use canopen::config::Network;

use crate::config::SimSection;
use crate::control::{FaultCommand, Target};
use crate::drive::{Outbox, SimDrive};

/// All simulated drives.
#[derive(Debug)]
pub struct Simulator {
    drives: Vec<SimDrive>,
    started: Instant,
    schedule: Vec<(u64, FaultCommand)>,
    queue: Outbox,
    foreign: u64,
}

impl Simulator {
    /// Every axis of `network` as a drive powered up at `now`; `schedule` holds faults to
    /// inject at given ms after `now`.
    pub fn new(
        network: &Network,
        params: &SimSection,
        schedule: Vec<(u64, FaultCommand)>,
        now: Instant,
    ) -> Self {
        let mut schedule = schedule;
        schedule.sort_by_key(|s| s.0);
        Self {
            drives: network
                .axes
                .iter()
                .map(|a| SimDrive::new(a.clone(), params.clone(), now))
                .collect(),
            started: now,
            schedule,
            queue: Vec::new(),
            foreign: 0,
        }
    }

    /// The drives.
    pub fn drives(&self) -> &[SimDrive] {
        &self.drives
    }

    /// Frames no simulated drive used (other masters' traffic, foreign ids).
    pub fn foreign_frames(&self) -> u64 {
        self.foreign
    }

    /// Feeds a frame from the bus to every drive.
    pub fn on_frame(&mut self, f: &CanFrame, now: Instant) {
        let before = self.queue.len();
        for d in &mut self.drives {
            d.on_frame(f, now, &mut self.queue);
        }
        if self.queue.len() == before && canopen::CobKind::of_frame(f).is_none() {
            self.foreign += 1;
        }
    }

    /// Runs the timers and the schedule; appends the frames due at `now` to `out`.
    pub fn poll(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        let elapsed = now.duration_since(self.started).as_millis() as u64;
        while let Some(&(at, cmd)) = self.schedule.first() {
            if at > elapsed {
                break;
            }
            self.schedule.remove(0);
            tracing::warn!("scheduled fault at {at} ms: {cmd:?}");
            self.apply(cmd, now);
        }
        for d in &mut self.drives {
            d.poll(now, &mut self.queue);
        }
        // Due frames leave in the order they were made.
        let mut i = 0;
        while i < self.queue.len() {
            if self.queue[i].0 <= now {
                out.push(self.queue.remove(i).1);
            } else {
                i += 1;
            }
        }
    }

    /// The next time [`Simulator::poll`] has something to do.
    pub fn next_deadline(&self) -> Option<Instant> {
        let sched = self
            .schedule
            .first()
            .map(|s| self.started + Duration::from_millis(s.0));
        self.drives
            .iter()
            .filter_map(SimDrive::next_deadline)
            .chain(self.queue.iter().map(|q| q.0))
            .chain(sched)
            .min()
    }

    /// Applies a fault injection command; returns the reply for the control socket.
    pub fn apply(&mut self, cmd: FaultCommand, now: Instant) -> String {
        let mut hit = 0;
        let mut each = |t: Target, f: &mut dyn FnMut(&mut SimDrive, &mut Outbox)| {
            for d in &mut self.drives {
                if t.matches(d.node()) {
                    hit += 1;
                    f(d, &mut self.queue);
                }
            }
        };
        match cmd {
            FaultCommand::Heartbeat(t, on) => each(t, &mut |d, _| d.set_heartbeat_dropped(!on)),
            FaultCommand::Fault(t, code) => each(t, &mut |d, q| {
                let reg = canopen::emcy::register::MANUFACTURER;
                d.raise_fault(code, reg, now, q)
            }),
            FaultCommand::Block(t, on) => each(t, &mut |d, _| d.set_blocked(on)),
            FaultCommand::Slow(t, ms) => {
                each(t, &mut |d, _| d.set_slow(Duration::from_millis(ms.into())))
            }
            FaultCommand::Silence(t, on) => each(t, &mut |d, _| d.set_silent(on)),
            FaultCommand::Reset(t) => each(t, &mut |d, _| d.power_cycle(now)),
            FaultCommand::Clear => each(Target::All, &mut |d, _| {
                d.set_heartbeat_dropped(false);
                d.set_blocked(false);
                d.set_slow(Duration::ZERO);
                d.set_silent(false);
            }),
            FaultCommand::Status => {
                return self
                    .drives
                    .iter()
                    .map(SimDrive::describe)
                    .collect::<Vec<_>>()
                    .join("\n");
            }
        }
        if hit == 0 {
            format!("error: no simulated node matches {cmd:?}")
        } else {
            format!("ok {cmd:?} on {hit} node(s)")
        }
    }
}
