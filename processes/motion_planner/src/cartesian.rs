//! Straight-line Cartesian segments: the tool centre point moves along a line (position
//! interpolated linearly, orientation by slerp) by IK stepping.
//!
//! The line is cut into steps of at most `step_m` / `step_rad`. Each step's pose is solved
//! from the previous step's configuration without restarts (so the arm stays on its branch);
//! a step is refused when IK does not converge (to half of `tolerance_m` and 5 mrad) or
//! a joint moves more than `max_joint_step_rad` (a jump through a singularity or a branch
//! switch) and is then halved, down to 1/64 of the nominal step. The TCP at the joint-space midpoint of each step
//! must lie within `tolerance_m` of the line (else the step is halved too): the joint path
//! the trajectory interpolates stays on the line. Every step is collision-checked as an edge.

use nalgebra::{Isometry3, Point3, Translation3};
use robot_model::IkSolver;

use crate::checker::CollisionChecker;
use crate::config::CartesianSection;
use crate::error::PlanError;

/// `root_from_tcp` of trajectory-joint vector `cmd`.
pub fn tcp_pose(checker: &CollisionChecker, ik: &IkSolver, cmd: &[f64]) -> Isometry3<f64> {
    let mut full = Vec::new();
    checker.arm().full_q(cmd, &mut full);
    ik.chain().tip_pose(&full)
}

/// Distance of `p` from the segment `a -> b`.
pub fn distance_to_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let e = b - a;
    let l2 = e.norm_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(&e) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + e * t)).norm()
}

fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, t: f64) -> Isometry3<f64> {
    let p = a.translation.vector.lerp(&b.translation.vector, t);
    let r = a
        .rotation
        .try_slerp(&b.rotation, t, 1e-12)
        .unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(p), r)
}

/// The configurations (after `start`, ending at `target`) of a straight TCP line from
/// `start`'s pose to `target`; `ik` must be a solver of the TCP with 0 restarts. `name`
/// names the segment in errors.
pub fn straight_line(
    checker: &mut CollisionChecker,
    ik: &mut IkSolver,
    start: &[f64],
    target: &Isometry3<f64>,
    cfg: &CartesianSection,
    name: &str,
) -> Result<Vec<Vec<f64>>, PlanError> {
    let arm = checker.arm().clone();
    let from = tcp_pose(checker, ik, start);
    let dp = (target.translation.vector - from.translation.vector).norm();
    let da = from.rotation.angle_to(&target.rotation);
    let n = ((dp / cfg.step_m).max(da / cfg.step_rad).ceil() as usize).max(1);
    let min_dt = 1.0 / (n as f64 * 64.0);
    let (a, b) = (
        Point3::from(from.translation.vector),
        Point3::from(target.translation.vector),
    );
    let fail = |fraction: f64, reason: String| PlanError::Cartesian {
        segment: name.to_string(),
        fraction,
        reason,
    };
    let mut targets: Vec<f64> = (1..=n).rev().map(|k| k as f64 / n as f64).collect();
    let mut out = Vec::new();
    let mut prev = start.to_vec();
    let mut t_prev = 0.0;
    let mut full_seed = Vec::new();
    let mut full = vec![0.0; arm.robot.dof()];
    while let Some(t) = targets.pop() {
        let pose = interpolate(&from, target, t);
        arm.full_q(&prev, &mut full_seed);
        let stats = ik
            .solve_into(&pose, &full_seed, &mut full)
            .map_err(|e| PlanError::Robot(e.to_string()))?;
        let mut q = arm.from_full(&full);
        // The gripper is not on the chain: keep it.
        q[arm.dof() - 1] = prev[arm.dof() - 1];
        let jump = q
            .iter()
            .zip(&prev)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        let mid: Vec<f64> = q.iter().zip(&prev).map(|(x, y)| 0.5 * (x + y)).collect();
        let mid_pose = tcp_pose(checker, ik, &mid);
        let deviation = distance_to_segment(&Point3::from(mid_pose.translation.vector), &a, &b);
        // The solver's own tolerance is far below what the line needs: a step that stopped
        // a few micrometres short is on the line too.
        let close_enough =
            stats.position_error_m <= 0.5 * cfg.tolerance_m && stats.orientation_error_rad <= 5e-3;
        let problem = if !(stats.converged || close_enough) {
            Some(format!(
                "IK did not converge ({:.2e} m, {:.2e} rad)",
                stats.position_error_m, stats.orientation_error_rad
            ))
        } else if jump > cfg.max_joint_step_rad {
            Some(format!("a joint jumps by {jump:.3} rad"))
        } else if deviation > cfg.tolerance_m {
            Some(format!("the TCP leaves the line by {deviation:.4} m"))
        } else {
            None
        };
        if let Some(reason) = problem {
            if t - t_prev > min_dt {
                targets.push(t);
                targets.push(0.5 * (t + t_prev));
                continue;
            }
            return Err(fail(t_prev, reason));
        }
        if !checker.motion_valid(&prev, &q) {
            let why = checker
                .check_state(&q)?
                .unwrap_or_else(|| "an intermediate configuration collides".into());
            return Err(fail(t_prev, why));
        }
        out.push(q.clone());
        prev = q;
        t_prev = t;
    }
    Ok(out)
}
