//! SYNC: the producer's periodic frame on COB-ID `0x080` that clocks synchronous PDOs.
//!
//! Without a counter the frame has no data; with a counter (object 0x1019 > 1) it has one
//! byte counting `1..=overflow`.

use std::time::{Duration, Instant};

use crate::{CanFrame, CobKind, cob};

/// Decodes a SYNC frame: `Some(None)` without counter, `Some(Some(c))` with counter `c`,
/// `None` if the frame is not a well-formed SYNC.
pub fn decode(frame: &CanFrame) -> Option<Option<u8>> {
    if CobKind::of_frame(frame) != Some(CobKind::Sync) {
        return None;
    }
    match frame.len {
        0 => Some(None),
        1 => Some(Some(frame.data[0])),
        _ => None,
    }
}

/// The SYNC producer: frames on a fixed grid `start + k * period`, never drifting.
#[derive(Debug, Clone)]
pub struct SyncProducer {
    period: Duration,
    next: Instant,
    counter_overflow: u8,
    counter: u8,
    cycles: u64,
    missed: u64,
}

impl SyncProducer {
    /// A producer with the first SYNC due at `start`. `counter_overflow` 0 or 1 sends SYNC
    /// without counter; `2..=240` adds a counter `1..=counter_overflow`.
    pub fn new(period: Duration, start: Instant, counter_overflow: u8) -> Self {
        Self {
            period,
            next: start,
            counter_overflow,
            counter: 0,
            cycles: 0,
            missed: 0,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// When the next SYNC is due.
    pub fn next_due(&self) -> Instant {
        self.next
    }

    /// SYNC frames sent.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Grid slots skipped because the caller came later than one full period.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// The SYNC frame if one is due at `now`. When the caller is more than a period late,
    /// the skipped slots are counted as missed and the grid continues (no burst).
    pub fn poll(&mut self, now: Instant) -> Option<CanFrame> {
        if now < self.next {
            return None;
        }
        let late = now.duration_since(self.next);
        let skipped = (late.as_nanos() / self.period.as_nanos().max(1)) as u64;
        self.missed += skipped;
        self.next += self.period * (skipped as u32 + 1);
        self.cycles += 1;
        if self.counter_overflow >= 2 {
            self.counter = if self.counter >= self.counter_overflow {
                1
            } else {
                self.counter + 1
            };
            Some(CanFrame::std(cob::SYNC, &[self.counter]))
        } else {
            Some(CanFrame::std(cob::SYNC, &[]))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_without_drift_and_missed_slots_counted() {
        let t0 = Instant::now();
        let us = Duration::from_micros;
        let mut s = SyncProducer::new(us(1000), t0, 0);
        assert_eq!(decode(&s.poll(t0).unwrap()), Some(None));
        assert!(s.poll(t0 + us(999)).is_none());
        // 300 µs late: still on the grid.
        assert!(s.poll(t0 + us(1300)).is_some());
        assert_eq!(s.next_due(), t0 + us(2000));
        // 2.5 periods late: two slots missed, next on the grid.
        assert!(s.poll(t0 + us(4500)).is_some());
        assert_eq!(s.missed(), 2);
        assert_eq!(s.next_due(), t0 + us(5000));
        assert_eq!(s.cycles(), 3);
    }

    #[test]
    fn counter_wraps_at_overflow() {
        let t0 = Instant::now();
        let p = Duration::from_millis(1);
        let mut s = SyncProducer::new(p, t0, 3);
        let counts: Vec<_> = (0..5)
            .map(|k| decode(&s.poll(t0 + p * k).unwrap()).unwrap().unwrap())
            .collect();
        assert_eq!(counts, vec![1, 2, 3, 1, 2]);
        let bad = CanFrame::new(0x080, &[1, 2]).unwrap();
        assert_eq!(decode(&bad), None);
    }
}
