//! Trajectories: structure checks, interpolation at the SYNC rate, and the limit check that
//! runs before anything is sent.
//!
//! Interpolation between points is cubic Hermite on the points' positions and velocities
//! when the trajectory gives any velocity, else linear. Before its first point a trajectory
//! holds the first point, after its last it holds the last.
//!
//! The limit check samples the trajectory exactly as the driver will send it (every SYNC
//! period from the start) and requires every sample within the position limits, every step
//! within `max_velocity × period`, every second difference within `max_acceleration ×
//! margin × period²`, and the first sample within `max_start_deviation` of the present
//! setpoint.

use canopen::config::Axis;
use shared_types::{JointTrajectory, MAX_JOINTS};

use crate::config::LimitsSection;

/// Why a trajectory is not executed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    /// The message itself is inconsistent.
    #[error("trajectory {id}: {message}")]
    Structure {
        /// Trajectory id.
        id: u64,
        /// What is wrong.
        message: String,
    },
    /// A sample violates a limit.
    #[error(
        "trajectory {id}: joint {joint} at t = {t_s:.4} s: {what} {value:.6} exceeds the limit {limit:.6}"
    )]
    Limit {
        /// Trajectory id.
        id: u64,
        /// Joint name.
        joint: String,
        /// Time of the sample after the start, s.
        t_s: f64,
        /// `position`, `velocity` or `acceleration`.
        what: &'static str,
        /// The value.
        value: f64,
        /// The limit.
        limit: f64,
    },
    /// The driver cannot execute trajectories now.
    #[error("trajectory {id}: not executed: {reason}")]
    NotReady {
        /// Trajectory id.
        id: u64,
        /// Why (quick stop, bring-up, ...).
        reason: String,
    },
}

/// A trajectory ready to be sampled.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The planner's id.
    pub id: u64,
    /// Joints it commands (the first `joints` axes; the others hold).
    pub joints: usize,
    times_s: Vec<f64>,
    positions: Vec<[f64; MAX_JOINTS]>,
    velocities: Vec<[f64; MAX_JOINTS]>,
    hermite: bool,
    /// Time stretch factor (≥ 1): the trajectory runs `time_scale` times slower than planned.
    time_scale: f64,
}

impl Trajectory {
    /// Checks the structure of `msg` for `axes` axes and copies it.
    pub fn from_message(msg: &JointTrajectory, axes: usize) -> Result<Self, TrajectoryError> {
        let id = msg.trajectory_id;
        let bad = |message: String| TrajectoryError::Structure { id, message };
        let joints = msg.joint_count as usize;
        if joints == 0 || joints > axes {
            return Err(bad(format!(
                "joint_count {joints}: expected 1..={axes} (the driver's axes)"
            )));
        }
        if msg.point_count == 0 || msg.point_count as usize > msg.points.len() {
            return Err(bad(format!(
                "point_count {}: expected 1..={}",
                msg.point_count,
                msg.points.len()
            )));
        }
        let points = msg.valid_points();
        let mut times_s = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            let t = p.time_from_start_ns as f64 * 1e-9;
            if times_s.last().is_some_and(|&prev| t <= prev) {
                return Err(bad(format!("point {i}: times must increase strictly")));
            }
            let finite = p.position[..joints]
                .iter()
                .chain(&p.velocity[..joints])
                .all(|v| v.is_finite());
            if !finite {
                return Err(bad(format!(
                    "point {i}: a position or velocity is not finite"
                )));
            }
            times_s.push(t);
        }
        let hermite = points
            .iter()
            .any(|p| p.velocity[..joints].iter().any(|v| *v != 0.0));
        Ok(Self {
            id,
            joints,
            times_s,
            positions: points.iter().map(|p| p.position).collect(),
            velocities: points.iter().map(|p| p.velocity).collect(),
            hermite,
            time_scale: 1.0,
        })
    }

    /// The time stretch factor applied by [`Trajectory::fit_to_limits`].
    pub fn time_scale(&self) -> f64 {
        self.time_scale
    }

    /// The `clamp` policy: the trajectory is stretched uniformly in time until its samples
    /// respect the velocity and acceleration limits (the path stays the planned one).
    /// Position limits and the start deviation are still checked: a path through a limit or
    /// far from the arm needs replanning, which clamping cannot do safely (the joint would
    /// hit the limit at speed). Returns the time scale.
    pub fn fit_to_limits(
        &mut self,
        axes: &[Axis],
        start: &[f64],
        period_s: f64,
        limits: &LimitsSection,
    ) -> Result<f64, TrajectoryError> {
        // Measure the worst ratios at the planned speed, then stretch: velocities scale
        // with 1/s, accelerations with 1/s².
        let mut worst_v: f64 = 0.0;
        let mut worst_a: f64 = 0.0;
        let steps = (self.duration_s() / period_s).ceil() as usize + 1;
        let mut prev = [[0.0f64; MAX_JOINTS]; 2];
        let mut cur = [0.0f64; MAX_JOINTS];
        for k in 0..=steps {
            self.sample(k as f64 * period_s, &mut cur);
            for (j, a) in axes.iter().enumerate().take(self.joints) {
                if k >= 1 {
                    worst_v = worst_v.max((cur[j] - prev[1][j]).abs() / period_s / a.max_velocity);
                }
                if k >= 2 {
                    let acc = (cur[j] - 2.0 * prev[1][j] + prev[0][j]) / (period_s * period_s);
                    worst_a =
                        worst_a.max(acc.abs() / (a.max_acceleration * limits.acceleration_margin));
                }
            }
            prev[0] = prev[1];
            prev[1] = cur;
        }
        let mut scale = worst_v.max(worst_a.sqrt()).max(1.0);
        for _ in 0..20 {
            self.time_scale = scale;
            match self.check(axes, start, period_s, limits) {
                Ok(()) => return Ok(scale),
                Err(TrajectoryError::Limit {
                    what: "velocity" | "acceleration",
                    ..
                }) => scale *= 1.05,
                Err(e) => return Err(e),
            }
        }
        self.check(axes, start, period_s, limits).map(|()| scale)
    }

    /// Time of the last point after the start (stretched), s.
    pub fn duration_s(&self) -> f64 {
        *self.times_s.last().expect("at least one point") * self.time_scale
    }

    /// Positions at `t_s` after the start for the first `joints` axes.
    pub fn sample(&self, t_s: f64, out: &mut [f64]) {
        let t_s = t_s / self.time_scale;
        let n = self.times_s.len();
        let last = n - 1;
        if t_s <= self.times_s[0] || n == 1 {
            out[..self.joints].copy_from_slice(&self.positions[0][..self.joints]);
            return;
        }
        if t_s >= self.times_s[last] {
            out[..self.joints].copy_from_slice(&self.positions[last][..self.joints]);
            return;
        }
        let k = self.times_s.partition_point(|&t| t <= t_s) - 1;
        let (t0, t1) = (self.times_s[k], self.times_s[k + 1]);
        let h = t1 - t0;
        let s = (t_s - t0) / h;
        for (j, o) in out.iter_mut().enumerate().take(self.joints) {
            let (p0, p1) = (self.positions[k][j], self.positions[k + 1][j]);
            *o = if self.hermite {
                let (v0, v1) = (self.velocities[k][j], self.velocities[k + 1][j]);
                let s2 = s * s;
                let s3 = s2 * s;
                (2.0 * s3 - 3.0 * s2 + 1.0) * p0
                    + (s3 - 2.0 * s2 + s) * h * v0
                    + (-2.0 * s3 + 3.0 * s2) * p1
                    + (s3 - s2) * h * v1
            } else {
                p0 + s * (p1 - p0)
            };
        }
    }

    /// The limit check (see the module docs). `start` holds the present setpoints of every
    /// axis; `period_s` is the SYNC period.
    pub fn check(
        &self,
        axes: &[Axis],
        start: &[f64],
        period_s: f64,
        limits: &LimitsSection,
    ) -> Result<(), TrajectoryError> {
        let steps = (self.duration_s() / period_s).ceil() as usize + 1;
        let mut prev = [[0.0f64; MAX_JOINTS]; 2];
        let mut cur = [0.0f64; MAX_JOINTS];
        for k in 0..=steps {
            let t = k as f64 * period_s;
            self.sample(t, &mut cur);
            for (j, a) in axes.iter().enumerate().take(self.joints) {
                let fail = |what, value: f64, limit: f64| TrajectoryError::Limit {
                    id: self.id,
                    joint: a.name.clone(),
                    t_s: t,
                    what,
                    value,
                    limit,
                };
                let p = cur[j];
                if p < a.min_position || p > a.max_position {
                    let limit = if p < a.min_position {
                        a.min_position
                    } else {
                        a.max_position
                    };
                    return Err(fail("position", p, limit));
                }
                if k == 0 {
                    let d = (p - start[j]).abs();
                    if d > limits.max_start_deviation {
                        return Err(fail(
                            "distance of the first point from the present setpoint",
                            d,
                            limits.max_start_deviation,
                        ));
                    }
                    continue;
                }
                let v = (p - prev[1][j]) / period_s;
                if v.abs() > a.max_velocity * (1.0 + 1e-9) {
                    return Err(fail("velocity", v.abs(), a.max_velocity));
                }
                if k >= 2 {
                    let acc = (p - 2.0 * prev[1][j] + prev[0][j]) / (period_s * period_s);
                    let limit = a.max_acceleration * limits.acceleration_margin;
                    if acc.abs() > limit * (1.0 + 1e-9) {
                        return Err(fail("acceleration", acc.abs(), limit));
                    }
                }
            }
            prev[0] = prev[1];
            prev[1] = cur;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use canopen::config::AxisUnit;
    use shared_types::TrajectoryPoint;

    fn axes(n: usize) -> Vec<Axis> {
        (0..n)
            .map(|i| Axis {
                name: format!("j{i}"),
                node: i as u8 + 1,
                unit: AxisUnit::Radian,
                counts_per_unit: 1e6,
                min_position: -2.0,
                max_position: 2.0,
                max_velocity: 1.0,
                max_acceleration: 4.0,
                rated_effort: 10.0,
                following_error_window: 0.05,
                following_error_timeout_ms: 20,
                quick_stop_deceleration: 4.0,
                initial_position: 0.0,
            })
            .collect()
    }

    /// A message with `points` as (t s, positions, velocities).
    fn msg(points: &[(f64, &[f64], &[f64])]) -> Box<JointTrajectory> {
        let mut m: Box<JointTrajectory> = bytemuck::zeroed_box();
        m.trajectory_id = 7;
        m.joint_count = points[0].1.len() as u32;
        m.point_count = points.len() as u32;
        for (i, (t, p, v)) in points.iter().enumerate() {
            let mut tp = TrajectoryPoint {
                time_from_start_ns: (t * 1e9) as u64,
                ..Default::default()
            };
            tp.position[..p.len()].copy_from_slice(p);
            tp.velocity[..v.len()].copy_from_slice(v);
            m.points[i] = tp;
        }
        m
    }

    /// Minimum-jerk-like smooth move from 0 to `d` in `t` s, as points every 0.1 s.
    fn smooth(d: f64, t: f64) -> Box<JointTrajectory> {
        let n = (t / 0.1).round() as usize;
        let pts: Vec<(f64, Vec<f64>, Vec<f64>)> = (0..=n)
            .map(|i| {
                let s = i as f64 / n as f64;
                let p = d * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5));
                let v = d / t * (30.0 * s.powi(2) - 60.0 * s.powi(3) + 30.0 * s.powi(4));
                (i as f64 * 0.1, vec![p], vec![v])
            })
            .collect();
        let refs: Vec<(f64, &[f64], &[f64])> =
            pts.iter().map(|(t, p, v)| (*t, &p[..], &v[..])).collect();
        msg(&refs)
    }

    #[test]
    fn structure_is_checked() {
        let e = |m: &JointTrajectory| Trajectory::from_message(m, 2).unwrap_err().to_string();
        let mut m = msg(&[(0.0, &[0.0], &[0.0]), (1.0, &[0.1], &[0.0])]);
        m.joint_count = 3;
        assert!(e(&m).contains("joint_count 3"), "{}", e(&m));
        let m = msg(&[(1.0, &[0.0], &[0.0]), (1.0, &[0.1], &[0.0])]);
        assert!(e(&m).contains("increase strictly"));
        let m = msg(&[(0.0, &[f64::NAN], &[0.0])]);
        assert!(e(&m).contains("not finite"));
        let mut m = msg(&[(0.0, &[0.0], &[0.0])]);
        m.point_count = 0;
        assert!(e(&m).contains("point_count 0"));
    }

    #[test]
    fn interpolation_linear_and_hermite() {
        let t = Trajectory::from_message(&msg(&[(0.0, &[0.0], &[0.0]), (1.0, &[1.0], &[0.0])]), 1)
            .unwrap();
        let mut o = [0.0; MAX_JOINTS];
        t.sample(0.25, &mut o);
        assert!((o[0] - 0.25).abs() < 1e-12, "linear without velocities");
        t.sample(-1.0, &mut o);
        assert_eq!(o[0], 0.0);
        t.sample(5.0, &mut o);
        assert_eq!(o[0], 1.0);
        let h = Trajectory::from_message(&msg(&[(0.0, &[0.0], &[1.0]), (1.0, &[1.0], &[1.0])]), 1)
            .unwrap();
        h.sample(0.5, &mut o);
        assert!((o[0] - 0.5).abs() < 1e-12, "constant velocity is exact");
        let s = Trajectory::from_message(&smooth(1.0, 2.0), 1).unwrap();
        s.sample(1.0, &mut o);
        assert!((o[0] - 0.5).abs() < 1e-9, "minimum jerk midpoint");
    }

    #[test]
    fn clamp_policy_stretches_time_within_the_position_limits() {
        let ax = axes(1);
        let l = LimitsSection::default();
        let mut fast = Trajectory::from_message(&smooth(1.0, 1.0), 1).unwrap();
        let s = fast.fit_to_limits(&ax, &[0.0], 0.004, &l).unwrap();
        // Peak velocity 1.875 rad/s against 1 rad/s: at least 1.875 times slower.
        assert!((1.875..2.2).contains(&s), "scale {s}");
        fast.check(&ax, &[0.0], 0.004, &l).unwrap();
        assert!((fast.duration_s() - s).abs() < 1e-9);
        let mut far = Trajectory::from_message(&smooth(2.5, 10.0), 1).unwrap();
        let e = far.fit_to_limits(&ax, &[0.0], 0.004, &l).unwrap_err();
        assert!(
            matches!(
                e,
                TrajectoryError::Limit {
                    what: "position",
                    ..
                }
            ),
            "{e}"
        );
        let mut off = Trajectory::from_message(&smooth(1.0, 3.0), 1).unwrap();
        assert!(
            off.fit_to_limits(&ax, &[0.5], 0.004, &l).is_err(),
            "start deviation"
        );
    }

    #[test]
    fn limits_are_checked_on_the_samples_sent() {
        let ax = axes(1);
        let l = LimitsSection::default();
        let ok = Trajectory::from_message(&smooth(1.0, 2.0), 1).unwrap();
        // Peak velocity 1.875 * 1/2 = 0.94 rad/s, peak acceleration 5.77/4 = 1.44 rad/s².
        ok.check(&ax, &[0.0], 0.004, &l).unwrap();
        let fast = Trajectory::from_message(&smooth(1.0, 1.5), 1).unwrap();
        let e = fast.check(&ax, &[0.0], 0.004, &l).unwrap_err();
        assert!(
            matches!(
                e,
                TrajectoryError::Limit {
                    what: "velocity",
                    ..
                }
            ),
            "{e}"
        );
        let far = Trajectory::from_message(&smooth(2.5, 10.0), 1).unwrap();
        let e = far.check(&ax, &[0.0], 0.004, &l).unwrap_err();
        assert!(
            matches!(
                e,
                TrajectoryError::Limit {
                    what: "position",
                    ..
                }
            ),
            "{e}"
        );
        let e = ok.check(&ax, &[0.2], 0.004, &l).unwrap_err();
        assert!(e.to_string().contains("first point"), "{e}");
        // A velocity step: fine for velocity, not for acceleration.
        let jerk = Trajectory::from_message(
            &msg(&[
                (0.0, &[0.0], &[0.0]),
                (0.5, &[0.0], &[0.0]),
                (1.0, &[0.45], &[0.0]),
            ]),
            1,
        )
        .unwrap();
        let e = jerk.check(&ax, &[0.0], 0.004, &l).unwrap_err();
        assert!(
            matches!(
                e,
                TrajectoryError::Limit {
                    what: "acceleration",
                    ..
                }
            ),
            "{e}"
        );
    }
}
