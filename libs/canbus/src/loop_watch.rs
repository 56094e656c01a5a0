//! Where a cyclic loop loses time. A real-time loop (the arm driver's, the simulated drives')
//! that misses its cycles on a busy machine either works too long in one of its steps (a
//! system call that blocks, a lock) or is not scheduled when its wait ends. [`LoopWatch`]
//! splits each pass into named sections and tells the two apart: a pass whose sections took
//! longer than the limit names the slowest one; a wait that returned later than its deadline
//! by more than the limit says the loop was not run.
//!
//! Reports are rate-limited (the first [`LoopWatch::FIRST_REPORTS`], then every
//! [`LoopWatch::EVERY`]th), so a loop that stalls often does not flood its log from the
//! real-time thread.

use std::time::{Duration, Instant};

/// Sections of one pass at most; more are folded into the last.
const MAX_SECTIONS: usize = 8;

/// Times the sections of a loop's passes; see the module documentation.
#[derive(Debug, Clone)]
pub struct LoopWatch {
    limit: Duration,
    last_mark: Instant,
    sections: [(&'static str, Duration); MAX_SECTIONS],
    used: usize,
    stalls: u64,
}

impl LoopWatch {
    /// Reports before rate limiting.
    pub const FIRST_REPORTS: u64 = 10;
    /// Then every this many stalls.
    pub const EVERY: u64 = 100;

    /// A watch reporting passes and late wake-ups over `limit`.
    pub fn new(limit: Duration, now: Instant) -> Self {
        Self {
            limit,
            last_mark: now,
            sections: [("", Duration::ZERO); MAX_SECTIONS],
            used: 0,
            stalls: 0,
        }
    }

    /// Stalls seen so far (reported or not).
    pub fn stalls(&self) -> u64 {
        self.stalls
    }

    /// A pass starts at `now`.
    pub fn begin(&mut self, now: Instant) {
        self.last_mark = now;
        self.used = 0;
    }

    /// The section `name` ended at `now` (it began at the previous mark or `begin`).
    pub fn mark(&mut self, name: &'static str, now: Instant) {
        let d = now.saturating_duration_since(self.last_mark);
        self.last_mark = now;
        let i = self.used.min(MAX_SECTIONS - 1);
        if i == self.used {
            self.sections[i] = (name, d);
            self.used += 1;
        } else {
            self.sections[i].1 += d;
        }
    }

    /// The pass's sections ended: a report when they took longer than the limit together
    /// (and this stall is one to report).
    pub fn end(&mut self) -> Option<String> {
        let total: Duration = self.sections[..self.used].iter().map(|s| s.1).sum();
        if total <= self.limit {
            return None;
        }
        let (name, slowest) = self.sections[..self.used]
            .iter()
            .copied()
            .max_by_key(|s| s.1)?;
        self.report().then(|| {
            format!(
                "loop stalled: a pass took {:.1} ms, {:.1} ms of it in `{name}` (stall {})",
                total.as_secs_f64() * 1e3,
                slowest.as_secs_f64() * 1e3,
                self.stalls
            )
        })
    }

    /// A wait meant to end by `deadline` returned at `now` without an event: a report when
    /// it was late by more than the limit (the process was not run).
    pub fn woke(&mut self, deadline: Instant, now: Instant) -> Option<String> {
        self.last_mark = now;
        let late = now.saturating_duration_since(deadline);
        if late <= self.limit {
            return None;
        }
        self.report().then(|| {
            format!(
                "loop stalled: woke {:.1} ms after its deadline (not scheduled; stall {})",
                late.as_secs_f64() * 1e3,
                self.stalls
            )
        })
    }

    fn report(&mut self) -> bool {
        self.stalls += 1;
        self.stalls <= Self::FIRST_REPORTS || self.stalls.is_multiple_of(Self::EVERY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_slow_section_is_named_and_a_fast_pass_is_not_reported() {
        let t = Instant::now();
        let mut w = LoopWatch::new(20 * MS, t);
        w.begin(t);
        w.mark("poll", t + 2 * MS);
        w.mark("send", t + 5 * MS);
        assert_eq!(w.end(), None);
        w.begin(t + 10 * MS);
        w.mark("poll", t + 11 * MS);
        w.mark("heartbeat", t + 41 * MS);
        w.mark("send", t + 42 * MS);
        let r = w.end().expect("a 32 ms pass");
        assert!(
            r.contains("32.0 ms") && r.contains("30.0 ms of it in `heartbeat`"),
            "{r}"
        );
        assert_eq!(w.stalls(), 1);
    }

    #[test]
    fn a_late_wake_up_is_told_from_work_and_reports_are_rate_limited() {
        let t = Instant::now();
        let mut w = LoopWatch::new(20 * MS, t);
        assert_eq!(w.woke(t, t + 5 * MS), None);
        let r = w.woke(t, t + 90 * MS).expect("90 ms late");
        assert!(
            r.contains("woke 90.0 ms") && r.contains("not scheduled"),
            "{r}"
        );
        let reported = (0..300)
            .filter(|_| w.woke(t, t + 90 * MS).is_some())
            .count() as u64;
        // 9 more of the first 10, then the 100th, 200th and 300th stall.
        assert_eq!(reported, 9 + 3);
        assert_eq!(w.stalls(), 301);
    }

    #[test]
    fn sections_beyond_the_table_fold_into_the_last() {
        let t = Instant::now();
        let mut w = LoopWatch::new(MS, t);
        w.begin(t);
        for k in 1..=12u32 {
            w.mark("s", t + k * MS);
        }
        let r = w.end().unwrap();
        // 7 sections of 1 ms, the last holding 5.
        assert!(r.contains("12.0 ms") && r.contains("5.0 ms of it"), "{r}");
    }
}
