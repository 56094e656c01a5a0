//! Filling the `JointTrajectory` message (`shared_types`) from a [`Plan`]: joint order of
//! the plan (the arm driver's axes: arm joints, then the gripper), positions in rad (m for
//! the gripper), velocities and accelerations, `time_from_start_ns` strictly increasing.

use shared_types::{FrameId, JointTrajectory, MAX_JOINTS, MAX_TRAJECTORY_POINTS};

use crate::error::PlanError;
use crate::planner::Plan;

/// Writes `plan` into `msg` (a loaned sample: every field is set, nothing else is read).
/// `stamp_ns` is the planned start (0: on receipt), `frame_id` the base frame.
pub fn fill_trajectory(
    plan: &Plan,
    trajectory_id: u64,
    stamp_ns: u64,
    frame_id: &str,
    msg: &mut JointTrajectory,
) -> Result<(), PlanError> {
    let n = plan.joint_names.len();
    if n == 0 || n > MAX_JOINTS {
        return Err(PlanError::Timing(format!(
            "{n} joints: expected 1..={MAX_JOINTS}"
        )));
    }
    if plan.points.is_empty() || plan.points.len() > MAX_TRAJECTORY_POINTS {
        return Err(PlanError::Timing(format!(
            "{} points: expected 1..={MAX_TRAJECTORY_POINTS}",
            plan.points.len()
        )));
    }
    msg.header.stamp_ns = stamp_ns;
    msg.header.frame_id = FrameId::truncating(frame_id);
    msg.trajectory_id = trajectory_id;
    msg.joint_count = n as u32;
    msg.point_count = plan.points.len() as u32;
    let mut last_ns = None;
    for (dst, p) in msg.points.iter_mut().zip(&plan.points) {
        let ns = (p.t * 1e9).round() as u64;
        if last_ns.is_some_and(|l| ns <= l) {
            return Err(PlanError::Timing(format!(
                "point times not strictly increasing at {ns} ns"
            )));
        }
        last_ns = Some(ns);
        dst.time_from_start_ns = ns;
        dst.position = [0.0; MAX_JOINTS];
        dst.velocity = [0.0; MAX_JOINTS];
        dst.acceleration = [0.0; MAX_JOINTS];
        dst.position[..n].copy_from_slice(&p.q);
        dst.velocity[..n].copy_from_slice(&p.v);
        dst.acceleration[..n].copy_from_slice(&p.a);
    }
    Ok(())
}
