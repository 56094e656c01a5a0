//! Time parameterisation of a piecewise-linear joint path within per-joint velocity and
//! acceleration limits, and the exact check of what the arm driver will execute.
//!
//! # Method (a TOPP-style forward/backward pass on the path parameter)
//!
//! The path is parameterised by its Euclidean arc length `s` in joint space; on segment `i`
//! the joints move as `q = q_i + u_i s` (unit direction `u_i`), so the joint limits become
//! limits on the path speed and acceleration: `ṡ <= V_i = min_j v_j / |u_ij|`, `|s̈| <= A_i =
//! min_j a_j / |u_ij|`. At a waypoint the direction changes by `Δu`; it is passed without
//! stopping at speed at most `0.5 sqrt(a_j L / |Δu_j|)` (`L` the shorter neighbouring
//! segment: the centripetal acceleration of turning by `Δu` over that length), and stops
//! where the caller asks (phase boundaries) and at the ends. A forward pass
//! (`ṡ_{k+1} <= sqrt(ṡ_k² + 2 A_k L_k)`) and a backward pass give the waypoint speeds; each
//! segment then gets the fastest trapezoidal (or triangular) speed profile between them. This
//! is time-optimal per segment under box constraints (bang-coast-bang).
//!
//! # Samples and the driver's interpolation
//!
//! Points are emitted at every waypoint and every profile switch (end of acceleration, end of
//! cruise), plus regular samples every `sample_period_s` (longer if the message's 2048 points
//! would not suffice), each with the exact position on the path, velocity and acceleration.
//! The arm driver interpolates cubic Hermite on positions and velocities. Between two samples
//! of one profile phase the motion is a quadratic, which the cubic reproduces exactly; only
//! at waypoints passed at speed (velocity = mean of the two directions) does the cubic cut
//! the corner slightly.
//!
//! [`check_hermite`] then evaluates the Hermite cubics analytically (velocity extrema, the
//! acceleration at both ends of every interval, position extrema) — a bound for every SYNC
//! rate, since the driver's finite differences are averages of those. If any velocity or
//! acceleration exceeds its limit, the whole trajectory is stretched uniformly in time by
//! `max(worst_v_ratio, sqrt(worst_a_ratio))`, which scales the cubics exactly.

use crate::error::PlanError;

/// Per-joint limits.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    /// Position lower limits.
    pub lower: Vec<f64>,
    /// Position upper limits.
    pub upper: Vec<f64>,
    /// Velocity limits (already scaled).
    pub max_velocity: Vec<f64>,
    /// Acceleration limits (already scaled).
    pub max_acceleration: Vec<f64>,
}

/// One trajectory point.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TimedPoint {
    /// Time after the start, s.
    pub t: f64,
    /// Positions.
    pub q: Vec<f64>,
    /// Velocities.
    pub v: Vec<f64>,
    /// Accelerations.
    pub a: Vec<f64>,
}

/// A limit exceeded by the Hermite interpolation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HermiteReport {
    /// Largest `|v| / max_velocity` over all joints and times.
    pub velocity_ratio: f64,
    /// Largest `|a| / max_acceleration`.
    pub acceleration_ratio: f64,
    /// Largest excursion beyond a position limit (0: none), rad or m.
    pub position_excess: f64,
}

struct Segment {
    start: usize,
    len: f64,
    dir: Vec<f64>,
    vmax: f64,
    amax: f64,
}

/// Profile of one segment: entry speed, peak speed, exit speed, accelerations, and times.
#[derive(Debug, Clone, Copy)]
struct Profile {
    v0: f64,
    vp: f64,
    a: f64,
    t_acc: f64,
    t_cruise: f64,
    t_dec: f64,
}

impl Profile {
    fn new(v0: f64, v1: f64, vmax: f64, a: f64, len: f64) -> Profile {
        let vp = vmax
            .min((a * len + 0.5 * (v0 * v0 + v1 * v1)).sqrt())
            .max(v0.max(v1));
        let d_acc = (vp * vp - v0 * v0) / (2.0 * a);
        let d_dec = (vp * vp - v1 * v1) / (2.0 * a);
        let d_cruise = (len - d_acc - d_dec).max(0.0);
        Profile {
            v0,
            vp,
            a,
            t_acc: (vp - v0) / a,
            t_cruise: if vp > 0.0 { d_cruise / vp } else { 0.0 },
            t_dec: (vp - v1) / a,
        }
    }

    fn duration(&self) -> f64 {
        self.t_acc + self.t_cruise + self.t_dec
    }

    /// `(s, ṡ, s̈)` at time `t` into the segment.
    fn at(&self, t: f64) -> (f64, f64, f64) {
        let t = t.clamp(0.0, self.duration());
        if t <= self.t_acc {
            return (
                self.v0 * t + 0.5 * self.a * t * t,
                self.v0 + self.a * t,
                self.a,
            );
        }
        let s_acc = self.v0 * self.t_acc + 0.5 * self.a * self.t_acc * self.t_acc;
        let t2 = t - self.t_acc;
        if t2 <= self.t_cruise {
            return (s_acc + self.vp * t2, self.vp, 0.0);
        }
        let t3 = t2 - self.t_cruise;
        (
            s_acc + self.vp * self.t_cruise + self.vp * t3 - 0.5 * self.a * t3 * t3,
            self.vp - self.a * t3,
            -self.a,
        )
    }
}

/// A time-parameterised path.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Timed {
    /// The trajectory points.
    pub points: Vec<TimedPoint>,
    /// When the trajectory passes each input waypoint, s.
    pub waypoint_times: Vec<f64>,
    /// The uniform stretch applied after the check (1: none).
    pub stretch: f64,
}

/// Time-parameterises the path through `waypoints` (see the module docs); the motion
/// stops at waypoint `k` when `stops[k]` (and always at both ends). At most `max_points`
/// points are emitted.
pub fn parameterize(
    waypoints: &[Vec<f64>],
    stops: &[bool],
    limits: &JointLimits,
    sample_period_s: f64,
    max_points: usize,
) -> Result<Timed, PlanError> {
    let Some(first) = waypoints.first() else {
        return Err(PlanError::Timing("no waypoints".into()));
    };
    let n = first.len();
    if stops.len() != waypoints.len() {
        return Err(PlanError::Timing(format!(
            "{} stop flags for {} waypoints",
            stops.len(),
            waypoints.len()
        )));
    }
    // Merge coincident waypoints (their stop flags too).
    let mut pts: Vec<&[f64]> = vec![first];
    let mut stop: Vec<bool> = vec![true];
    let mut merged_index = vec![0usize];
    for (w, &s) in waypoints.iter().zip(stops).skip(1) {
        if w.len() != n {
            return Err(PlanError::Timing("waypoints of different lengths".into()));
        }
        let last = *pts.last().expect("non-empty");
        if crate::rrt::distance(last, w) < 1e-12 {
            *stop.last_mut().expect("non-empty") |= s;
        } else {
            pts.push(w);
            stop.push(s);
        }
        merged_index.push(pts.len() - 1);
    }
    *stop.last_mut().expect("non-empty") = true;
    let zeros = vec![0.0; n];
    if pts.len() == 1 {
        return Ok(Timed {
            points: vec![TimedPoint {
                t: 0.0,
                q: pts[0].to_vec(),
                v: zeros.clone(),
                a: zeros,
            }],
            waypoint_times: vec![0.0; waypoints.len()],
            stretch: 1.0,
        });
    }
    let mut segs = Vec::with_capacity(pts.len() - 1);
    for i in 0..pts.len() - 1 {
        let d: Vec<f64> = pts[i + 1].iter().zip(pts[i]).map(|(b, a)| b - a).collect();
        let len = d.iter().map(|x| x * x).sum::<f64>().sqrt();
        let dir: Vec<f64> = d.iter().map(|x| x / len).collect();
        let mut vmax = f64::INFINITY;
        let mut amax = f64::INFINITY;
        for (j, u) in dir.iter().enumerate() {
            if u.abs() > 1e-12 {
                vmax = vmax.min(limits.max_velocity[j] / u.abs());
                amax = amax.min(limits.max_acceleration[j] / u.abs());
            }
        }
        segs.push(Segment {
            start: i,
            len,
            dir,
            vmax,
            amax,
        });
    }
    // Waypoint speed limits.
    let m = pts.len();
    let mut speed = vec![0.0f64; m];
    for k in 1..m - 1 {
        if stop[k] {
            continue;
        }
        let (a, b) = (&segs[k - 1], &segs[k]);
        let l = a.len.min(b.len);
        let mut v = a.vmax.min(b.vmax);
        for j in 0..n {
            let du = (b.dir[j] - a.dir[j]).abs();
            if du > 1e-12 {
                v = v.min(0.5 * (limits.max_acceleration[j] * l / du).sqrt());
            }
        }
        speed[k] = v;
    }
    for k in 0..m - 1 {
        let s = &segs[k];
        speed[k + 1] = speed[k + 1].min((speed[k] * speed[k] + 2.0 * s.amax * s.len).sqrt());
    }
    for k in (0..m - 1).rev() {
        let s = &segs[k];
        speed[k] = speed[k].min((speed[k + 1] * speed[k + 1] + 2.0 * s.amax * s.len).sqrt());
    }
    let profiles: Vec<Profile> = segs
        .iter()
        .enumerate()
        .map(|(k, s)| Profile::new(speed[k], speed[k + 1], s.vmax, s.amax, s.len))
        .collect();
    // Sample times: waypoints and profile switches, then regular samples in between.
    let mut starts = Vec::with_capacity(m);
    let mut t = 0.0;
    for p in &profiles {
        starts.push(t);
        t += p.duration();
    }
    let total = t;
    let mut fixed: Vec<f64> = Vec::new();
    for (k, (p, &t0)) in profiles.iter().zip(&starts).enumerate() {
        fixed.push(t0);
        // Next to a waypoint passed at speed, the velocity direction changes there; a
        // profile switch closer than half a period would make the Hermite interval across
        // that change very short (a large acceleration), so it is left out (the cubic then
        // spans the switch, which costs at most a few percent of the acceleration limit).
        let margin_start = if speed[k] > 0.0 {
            0.5 * sample_period_s
        } else {
            1e-9
        };
        let margin_end = if speed[k + 1] > 0.0 {
            0.5 * sample_period_s
        } else {
            1e-9
        };
        for dt in [p.t_acc, p.t_acc + p.t_cruise] {
            if dt > margin_start && dt < p.duration() - margin_end {
                fixed.push(t0 + dt);
            }
        }
    }
    fixed.push(total);
    if fixed.len() + 1 > max_points {
        return Err(PlanError::Timing(format!(
            "{} waypoints and profile switches exceed the {max_points} points of a trajectory",
            fixed.len()
        )));
    }
    let spare = (max_points - fixed.len()).max(1);
    let period = sample_period_s.max(total / spare as f64);
    let mut times = Vec::with_capacity(fixed.len() + spare);
    for w in fixed.windows(2) {
        times.push(w[0]);
        let gap = w[1] - w[0];
        let k = (gap / period).floor() as usize;
        for i in 1..k {
            times.push(w[0] + gap * i as f64 / k as f64);
        }
    }
    times.push(total);
    // Strictly increasing at nanosecond resolution.
    times.dedup_by(|b, a| *b - *a < 1e-6);
    if times.len() > max_points {
        return Err(PlanError::Timing(format!(
            "{} samples exceed the {max_points} points of a trajectory",
            times.len()
        )));
    }
    let mut out = Vec::with_capacity(times.len());
    for &t in &times {
        let k = starts
            .partition_point(|&s| s <= t)
            .saturating_sub(1)
            .min(segs.len() - 1);
        let seg = &segs[k];
        let (s, sd, sdd) = profiles[k].at(t - starts[k]);
        let base = pts[seg.start];
        let q: Vec<f64> = base.iter().zip(&seg.dir).map(|(b, u)| b + u * s).collect();
        let at_junction = k > 0 && (t - starts[k]).abs() < 1e-9;
        let (v, a): (Vec<f64>, Vec<f64>) = if at_junction {
            let prev = &segs[k - 1].dir;
            (
                seg.dir
                    .iter()
                    .zip(prev)
                    .map(|(u, p)| 0.5 * (u + p) * sd)
                    .collect(),
                seg.dir.iter().map(|u| u * sdd).collect(),
            )
        } else {
            (
                seg.dir.iter().map(|u| u * sd).collect(),
                seg.dir.iter().map(|u| u * sdd).collect(),
            )
        };
        out.push(TimedPoint { t, q, v, a });
    }
    // Exact ends, at rest.
    let last = out.len() - 1;
    out[0].v = zeros.clone();
    out[0].a = zeros.clone();
    out[last].q = pts[m - 1].to_vec();
    out[last].v = zeros.clone();
    out[last].a = zeros;
    let report = check_hermite(&out, limits);
    if report.position_excess > 1e-6 {
        return Err(PlanError::Timing(format!(
            "the interpolated trajectory leaves the joint limits by {:.2e}",
            report.position_excess
        )));
    }
    let needed = report.velocity_ratio.max(report.acceleration_ratio.sqrt());
    let mut stretch = 1.0;
    if needed > 1.0 + 1e-9 {
        stretch = needed * (1.0 + 1e-6);
        for p in &mut out {
            p.t *= stretch;
            p.v.iter_mut().for_each(|v| *v /= stretch);
            p.a.iter_mut().for_each(|a| *a /= stretch * stretch);
        }
    }
    let waypoint_times = merged_index
        .iter()
        .map(|&k| if k < starts.len() { starts[k] } else { total } * stretch)
        .collect();
    Ok(Timed {
        points: out,
        waypoint_times,
        stretch,
    })
}

/// Evaluates the cubic Hermite interpolation of `points` (as the arm driver does)
/// analytically against `limits`.
pub fn check_hermite(points: &[TimedPoint], limits: &JointLimits) -> HermiteReport {
    let mut r = HermiteReport {
        velocity_ratio: 0.0,
        acceleration_ratio: 0.0,
        position_excess: 0.0,
    };
    for p in points {
        for (j, &q) in p.q.iter().enumerate() {
            r.position_excess = r
                .position_excess
                .max(limits.lower[j] - q)
                .max(q - limits.upper[j]);
        }
    }
    for w in points.windows(2) {
        let h = w[1].t - w[0].t;
        for j in 0..w[0].q.len() {
            let (p0, p1, v0, v1) = (w[0].q[j], w[1].q[j], w[0].v[j], w[1].v[j]);
            let c2 = (3.0 * (p1 - p0) / h - 2.0 * v0 - v1) / h;
            let c3 = (2.0 * (p0 - p1) / h + v0 + v1) / (h * h);
            let acc0 = 2.0 * c2;
            let acc1 = 2.0 * c2 + 6.0 * c3 * h;
            let amax = limits.max_acceleration[j];
            r.acceleration_ratio = r
                .acceleration_ratio
                .max(acc0.abs() / amax)
                .max(acc1.abs() / amax);
            let vel = |t: f64| v0 + 2.0 * c2 * t + 3.0 * c3 * t * t;
            let pos = |t: f64| p0 + v0 * t + c2 * t * t + c3 * t * t * t;
            let vmax = limits.max_velocity[j];
            let mut vm = v0.abs().max(v1.abs());
            if c3.abs() > 0.0 {
                let ts = -c2 / (3.0 * c3);
                if ts > 0.0 && ts < h {
                    vm = vm.max(vel(ts).abs());
                }
            }
            r.velocity_ratio = r.velocity_ratio.max(vm / vmax);
            // Position extrema: roots of the velocity quadratic inside the interval.
            let (qa, qb, qc) = (3.0 * c3, 2.0 * c2, v0);
            let mut roots = Vec::new();
            if qa.abs() > 1e-15 {
                let disc = qb * qb - 4.0 * qa * qc;
                if disc >= 0.0 {
                    let sq = disc.sqrt();
                    roots.push((-qb + sq) / (2.0 * qa));
                    roots.push((-qb - sq) / (2.0 * qa));
                }
            } else if qb.abs() > 1e-15 {
                roots.push(-qc / qb);
            }
            for t in roots {
                if t > 0.0 && t < h {
                    let q = pos(t);
                    r.position_excess = r
                        .position_excess
                        .max(limits.lower[j] - q)
                        .max(q - limits.upper[j]);
                }
            }
        }
    }
    r
}

/// Position of the Hermite interpolation of `points` at time `t` (as the arm driver
/// samples it).
pub fn sample_hermite(points: &[TimedPoint], t: f64, out: &mut [f64]) {
    let last = points.len() - 1;
    if t <= points[0].t || last == 0 {
        out.copy_from_slice(&points[0].q);
        return;
    }
    if t >= points[last].t {
        out.copy_from_slice(&points[last].q);
        return;
    }
    let k = points.partition_point(|p| p.t <= t) - 1;
    let (a, b) = (&points[k], &points[k + 1]);
    let h = b.t - a.t;
    let s = (t - a.t) / h;
    let (s2, s3) = (s * s, s * s * s);
    for (j, o) in out.iter_mut().enumerate() {
        *o = (2.0 * s3 - 3.0 * s2 + 1.0) * a.q[j]
            + (s3 - 2.0 * s2 + s) * h * a.v[j]
            + (-2.0 * s3 + 3.0 * s2) * b.q[j]
            + (s3 - s2) * h * b.v[j];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn limits(n: usize) -> JointLimits {
        JointLimits {
            lower: vec![-10.0; n],
            upper: vec![10.0; n],
            max_velocity: (0..n).map(|j| 1.0 + 0.5 * j as f64).collect(),
            max_acceleration: (0..n).map(|j| 2.0 + j as f64).collect(),
        }
    }

    /// Every SYNC sample of the Hermite interpolation (the driver's check: first and second
    /// differences at 1 kHz) stays within the limits, on random paths.
    #[test]
    fn sampled_trajectories_never_exceed_the_limits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for case in 0..40 {
            let n = 3;
            let lim = limits(n);
            let count = rng.random_range(2..12);
            let mut q = vec![0.0; n];
            let mut wps = vec![q.clone()];
            for _ in 1..count {
                // Mix of large random turns and nearly collinear small steps.
                let small = rng.random_bool(0.5);
                for v in q.iter_mut() {
                    *v += if small {
                        0.02 + rng.random_range(-0.002..0.002)
                    } else {
                        rng.random_range(-1.5..1.5)
                    };
                }
                wps.push(q.clone());
            }
            let stops: Vec<bool> = (0..wps.len()).map(|_| rng.random_bool(0.2)).collect();
            let pts = parameterize(&wps, &stops, &lim, 0.02, 2048).unwrap().points;
            for w in pts.windows(2) {
                assert!(w[1].t > w[0].t + 5e-7, "case {case}: times must increase");
            }
            assert_eq!(pts[0].q, wps[0]);
            assert_eq!(pts.last().unwrap().q, *wps.last().unwrap());
            let h = 1e-3;
            let steps = (pts.last().unwrap().t / h).ceil() as usize + 1;
            let mut prev: Vec<Vec<f64>> = Vec::new();
            let mut cur = vec![0.0; n];
            for k in 0..=steps {
                sample_hermite(&pts, k as f64 * h, &mut cur);
                if let Some(p) = prev.last() {
                    for j in 0..n {
                        let v = (cur[j] - p[j]) / h;
                        assert!(
                            v.abs() <= lim.max_velocity[j] * (1.0 + 1e-6),
                            "case {case}, joint {j}, t {}: velocity {v}",
                            k as f64 * h
                        );
                    }
                }
                if prev.len() == 2 {
                    for j in 0..n {
                        let a = (cur[j] - 2.0 * prev[1][j] + prev[0][j]) / (h * h);
                        assert!(
                            a.abs() <= lim.max_acceleration[j] * (1.0 + 1e-4),
                            "case {case}, joint {j}, t {}: acceleration {a}",
                            k as f64 * h
                        );
                    }
                    prev.remove(0);
                }
                prev.push(cur.clone());
            }
            let r = check_hermite(&pts, &lim);
            assert!(r.velocity_ratio <= 1.0 + 1e-6 && r.acceleration_ratio <= 1.0 + 1e-6);
            // Every point's stated velocity is within the limits too.
            for p in &pts {
                for j in 0..n {
                    assert!(p.v[j].abs() <= lim.max_velocity[j] * (1.0 + 1e-6));
                }
            }
        }
    }

    /// A single long straight move reaches the velocity limit of its slowest joint and takes
    /// the trapezoid's time.
    #[test]
    fn a_straight_move_is_a_trapezoid() {
        let lim = limits(2);
        let pts = parameterize(
            &[vec![0.0, 0.0], vec![4.0, 0.0]],
            &[true, true],
            &lim,
            0.01,
            2048,
        )
        .unwrap()
        .points;
        // v = 1, a = 2: 0.5 s accelerating (0.25 m), 3.5 s cruising, 0.5 s braking.
        let t = pts.last().unwrap().t;
        assert!((t - 4.5).abs() < 1e-6, "{t}");
        let vmax = pts.iter().map(|p| p.v[0]).fold(0.0, f64::max);
        assert!((vmax - 1.0).abs() < 1e-9);
    }

    /// A path through nearly collinear waypoints does not stop at them.
    #[test]
    fn collinear_waypoints_are_passed_at_speed() {
        let lim = limits(2);
        let wps: Vec<Vec<f64>> = (0..=40).map(|k| vec![0.1 * k as f64, 0.0]).collect();
        let stops = vec![false; wps.len()];
        let timed = parameterize(&wps, &stops, &lim, 0.01, 2048).unwrap();
        assert!((timed.points.last().unwrap().t - 4.5).abs() < 1e-3);
        assert!((timed.waypoint_times[40] - timed.points.last().unwrap().t).abs() < 1e-9);
        let mut stopped = vec![false; 41];
        stopped[20] = true;
        let with_stop = parameterize(&wps, &stopped, &lim, 0.01, 2048).unwrap();
        // Two trapezoids of 2 m: 0.5 + 1.5 + 0.5 s each.
        assert!((with_stop.points.last().unwrap().t - 5.0).abs() < 1e-3);
        let t20 = with_stop.waypoint_times[20];
        assert!((t20 - 2.5).abs() < 1e-3, "{t20}");
        let p = with_stop
            .points
            .iter()
            .find(|p| (p.t - t20).abs() < 1e-9)
            .unwrap();
        assert!(
            p.v.iter().all(|v| v.abs() < 1e-12),
            "stopped at the waypoint"
        );
    }
}
