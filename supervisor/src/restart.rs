//! Restart decisions: policy, exponential back-off, restart budget per window.
//!
//! Pure logic on plain data (times are passed in), unit-tested without processes.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use transport::config::{RestartPolicy, RestartSpec};

/// How a process's run ended, as far as restarting is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Exit code 0, not asked to stop by the supervisor for a fault.
    Clean,
    /// Non-zero exit, killed by a signal, or terminated by the supervisor for a hang.
    Failure,
}

/// What to do after an exit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after the delay.
    Restart {
        /// Back-off delay before the start.
        after: Duration,
    },
    /// Leave it stopped (clean exit under `on-failure`, any exit under `never` when clean).
    Stop,
    /// Give up: mark it failed.
    Fail {
        /// Why, for status and logs.
        reason: String,
    },
}

/// Restart bookkeeping of one process.
#[derive(Debug, Clone)]
pub struct RestartTracker {
    spec: RestartSpec,
    restarts: VecDeque<Instant>,
    consecutive_failures: u32,
    total_restarts: u32,
}

impl RestartTracker {
    /// A tracker for `spec`.
    pub fn new(spec: RestartSpec) -> Self {
        Self {
            spec,
            restarts: VecDeque::new(),
            consecutive_failures: 0,
            total_restarts: 0,
        }
    }

    /// Restarts so far.
    pub fn total_restarts(&self) -> u32 {
        self.total_restarts
    }

    /// The back-off delay for the `n`-th consecutive failure (n >= 1):
    /// `initial * 2^(n-1)`, capped at `max`.
    pub fn backoff(&self, n: u32) -> Duration {
        let factor = 1u64.checked_shl(n.saturating_sub(1)).unwrap_or(u64::MAX);
        let ms = self
            .spec
            .initial_backoff_ms
            .saturating_mul(factor)
            .min(self.spec.max_backoff_ms);
        Duration::from_millis(ms)
    }

    /// Decides what follows an exit at `now`. `healthy_for` is how long the process had been
    /// running healthily (heartbeating) before it ended.
    pub fn on_exit(&mut self, now: Instant, outcome: Outcome, healthy_for: Duration) -> Decision {
        let restart_wanted = match (self.spec.policy, outcome) {
            (RestartPolicy::Never, Outcome::Clean) => return Decision::Stop,
            (RestartPolicy::Never, Outcome::Failure) => {
                return Decision::Fail {
                    reason: "exited with a failure and the restart policy is never".into(),
                };
            }
            (RestartPolicy::OnFailure, Outcome::Clean) => false,
            (RestartPolicy::OnFailure, Outcome::Failure) | (RestartPolicy::Always, _) => true,
        };
        if !restart_wanted {
            return Decision::Stop;
        }
        if healthy_for >= Duration::from_millis(self.spec.stable_after_ms) {
            self.consecutive_failures = 0;
        }
        let window = Duration::from_secs(self.spec.window_s);
        while let Some(&t) = self.restarts.front() {
            if now.duration_since(t) > window {
                self.restarts.pop_front();
            } else {
                break;
            }
        }
        if self.restarts.len() as u32 >= self.spec.max_restarts {
            return Decision::Fail {
                reason: format!(
                    "{} restarts within {} s exhausted the restart budget",
                    self.restarts.len(),
                    self.spec.window_s
                ),
            };
        }
        self.consecutive_failures += 1;
        self.restarts.push_back(now);
        self.total_restarts += 1;
        Decision::Restart {
            after: self.backoff(self.consecutive_failures),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(policy: RestartPolicy) -> RestartSpec {
        RestartSpec {
            policy,
            initial_backoff_ms: 10,
            max_backoff_ms: 50,
            max_restarts: 3,
            window_s: 10,
            stable_after_ms: 1000,
        }
    }

    fn delay(d: Decision) -> u64 {
        match d {
            Decision::Restart { after } => after.as_millis() as u64,
            other => panic!("expected a restart, got {other:?}"),
        }
    }

    #[test]
    fn backoff_doubles_and_caps_then_budget_runs_out() {
        let mut t = RestartTracker::new(spec(RestartPolicy::OnFailure));
        let t0 = Instant::now();
        let short = Duration::from_millis(5);
        assert_eq!(delay(t.on_exit(t0, Outcome::Failure, short)), 10);
        assert_eq!(delay(t.on_exit(t0, Outcome::Failure, short)), 20);
        assert_eq!(delay(t.on_exit(t0, Outcome::Failure, short)), 40);
        assert!(matches!(
            t.on_exit(t0, Outcome::Failure, short),
            Decision::Fail { .. }
        ));
        assert_eq!(t.total_restarts(), 3);
        assert_eq!(t.backoff(4), Duration::from_millis(50), "capped at max");
        assert_eq!(t.backoff(200), Duration::from_millis(50), "no overflow");
    }

    #[test]
    fn window_slides_and_stable_run_resets_backoff() {
        let mut t = RestartTracker::new(spec(RestartPolicy::Always));
        let t0 = Instant::now();
        let short = Duration::from_millis(5);
        assert_eq!(delay(t.on_exit(t0, Outcome::Failure, short)), 10);
        assert_eq!(delay(t.on_exit(t0, Outcome::Failure, short)), 20);
        // A healthy run resets the back-off but the window still counts the restarts.
        let stable = Duration::from_secs(2);
        assert_eq!(delay(t.on_exit(t0, Outcome::Clean, stable)), 10);
        assert!(matches!(
            t.on_exit(t0, Outcome::Failure, short),
            Decision::Fail { .. }
        ));
        // Eleven seconds later the old restarts left the window.
        let later = t0 + Duration::from_secs(11);
        assert_eq!(delay(t.on_exit(later, Outcome::Failure, stable)), 10);
    }

    #[test]
    fn policies() {
        let now = Instant::now();
        let d = Duration::ZERO;
        let mut never = RestartTracker::new(spec(RestartPolicy::Never));
        assert_eq!(never.on_exit(now, Outcome::Clean, d), Decision::Stop);
        assert!(matches!(
            never.on_exit(now, Outcome::Failure, d),
            Decision::Fail { .. }
        ));
        let mut on_failure = RestartTracker::new(spec(RestartPolicy::OnFailure));
        assert_eq!(on_failure.on_exit(now, Outcome::Clean, d), Decision::Stop);
        let mut always = RestartTracker::new(spec(RestartPolicy::Always));
        assert_eq!(delay(always.on_exit(now, Outcome::Clean, d)), 10);
    }
}
