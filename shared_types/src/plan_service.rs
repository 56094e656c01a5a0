//! Payloads of the motion planner's request-response service.
//!
//! One iceoryx2 request-response service below the pipeline's service prefix,
//! [`PLAN_SERVICE`] (`<prefix>/motion_planner/plan`), served like fusion's map services
//! (`transport::service`):
//!
//! | request | response payload | response user header |
//! | --- | --- | --- |
//! | [`PlanRequest`] | `[TrajectoryPoint]` (dynamic slice: the planned trajectory) | [`PlanResponseHeader`] |
//!
//! With [`FLAG_EXECUTE`] a successful plan is also published as a `JointTrajectory` on the
//! `trajectory` topic, whose `trajectory_id` the header returns. Every type is `#[repr(C)]`,
//! `Pod`, `ZeroCopySend` with a versioned type name. Frames: the robot base frame
//! (`base_link`); units: m, rad, s (the gripper joint: m of one finger's travel).

use crate::{MAX_JOINTS, Pose, Text};
use iceoryx2::prelude::ZeroCopySend;

/// Service name, below the pipeline's service prefix.
pub const PLAN_SERVICE: &str = "motion_planner/plan";

/// `PlanRequest::goal_kind`: reach `goal_positions` (arm joints).
pub const GOAL_JOINTS: u32 = 0;
/// `PlanRequest::goal_kind`: bring the TCP to `base_from_tcp`.
pub const GOAL_POSE: u32 = 1;
/// `PlanRequest::goal_kind`: the grasp sequence at `base_from_tcp` with `approach` and
/// `width_m` (open, transit, approach, close, lift, retreat).
pub const GOAL_GRASP: u32 = 2;

/// `PlanRequest::flags`: publish the trajectory on `trajectory` after planning.
pub const FLAG_EXECUTE: u32 = 1;
/// `PlanRequest::flags`: start at `start_positions` instead of the latest joint state.
pub const FLAG_START_FROM_REQUEST: u32 = 2;

/// A planning request.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/PlanRequest/v1")]
pub struct PlanRequest {
    /// Chosen by the client, echoed in the response.
    pub request_id: u64,
    /// `GOAL_*`.
    pub goal_kind: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// With `FLAG_START_FROM_REQUEST`: the number of trajectory joints (`start_positions`
    /// holds all of them; a joint goal is then the first `joint_count - 1` entries of
    /// `goal_positions`). Without it, for `GOAL_JOINTS`: the number of arm joints in
    /// `goal_positions`.
    pub joint_count: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Start, trajectory joint order (arm joints rad, then the gripper m), with
    /// `FLAG_START_FROM_REQUEST`.
    pub start_positions: [f64; MAX_JOINTS],
    /// `GOAL_JOINTS`: the arm joints' goal, rad, trajectory joint order.
    pub goal_positions: [f64; MAX_JOINTS],
    /// `GOAL_POSE`: the TCP goal; `GOAL_GRASP`: the TCP at the grasp (z = approach, y =
    /// closing direction). Robot base frame, m.
    pub base_from_tcp: Pose,
    /// `GOAL_GRASP`: unit approach direction, base frame (zero: the pose's z axis).
    pub approach: [f64; 3],
    /// `GOAL_GRASP`: finger opening the object needs, m.
    pub width_m: f64,
}

/// `PlanResponseHeader::status`: planned (and published, with `FLAG_EXECUTE`).
pub const STATUS_OK: u32 = 0;
/// The request is malformed (unknown goal kind, joint count, values).
pub const STATUS_INVALID_REQUEST: u32 = 1;
/// No joint state yet, or too old.
pub const STATUS_NO_START: u32 = 2;
/// The start configuration collides or is outside the limits.
pub const STATUS_START_INVALID: u32 = 3;
/// The goal collides, is outside the limits, or has no valid IK solution.
pub const STATUS_GOAL_INVALID: u32 = 4;
/// No path found within the budget (or a Cartesian segment failed).
pub const STATUS_NO_PATH: u32 = 5;
/// Planned, but the trajectory could not be published or answered.
pub const STATUS_FAILED: u32 = 6;

/// Phases a response lists at most.
pub const MAX_PHASES: usize = 8;

/// `PhaseInfo::kind`.
pub const PHASE_TRANSIT: u32 = 0;
/// The gripper opens.
pub const PHASE_OPEN: u32 = 1;
/// Straight line from the pre-grasp to the grasp.
pub const PHASE_APPROACH: u32 = 2;
/// The gripper closes.
pub const PHASE_CLOSE: u32 = 3;
/// Straight line up.
pub const PHASE_LIFT: u32 = 4;
/// Straight line back along the approach.
pub const PHASE_RETREAT: u32 = 5;

/// The `PHASE_*` code of a phase name.
pub fn phase_kind(name: &str) -> u32 {
    match name {
        "open" => PHASE_OPEN,
        "approach" => PHASE_APPROACH,
        "close" => PHASE_CLOSE,
        "lift" => PHASE_LIFT,
        "retreat" => PHASE_RETREAT,
        _ => PHASE_TRANSIT,
    }
}

/// One phase of the answered trajectory.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/PlanPhase/v1")]
pub struct PhaseInfo {
    /// `PHASE_*`.
    pub kind: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Start, s after the trajectory's start.
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
}

/// The response's user header.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/PlanResponseHeader/v1")]
pub struct PlanResponseHeader {
    /// The request's id.
    pub request_id: u64,
    /// `trajectory_id` of the published `JointTrajectory` (0: not published).
    pub trajectory_id: u64,
    /// `STATUS_*`.
    pub status: u32,
    /// Joints per point (the trajectory joints).
    pub joint_count: u32,
    /// Points in the payload.
    pub point_count: u32,
    /// Valid entries of `phases`.
    pub phase_count: u32,
    /// Planning wall time, ms.
    pub planning_ms: f64,
    /// Trajectory duration, s.
    pub duration_s: f64,
    /// The phases in order.
    pub phases: [PhaseInfo; MAX_PHASES],
    /// Why it failed (empty on success).
    pub message: Text,
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    /// The layouts are a shared-memory contract: a change must bump the type's version.
    #[test]
    fn layouts_are_pinned() {
        assert_eq!(size_of::<PlanRequest>(), 240);
        assert_eq!(align_of::<PlanRequest>(), 8);
        assert_eq!(offset_of!(PlanRequest, goal_kind), 8);
        assert_eq!(offset_of!(PlanRequest, start_positions), 24);
        assert_eq!(offset_of!(PlanRequest, goal_positions), 88);
        assert_eq!(offset_of!(PlanRequest, base_from_tcp), 152);
        assert_eq!(offset_of!(PlanRequest, approach), 208);
        assert_eq!(offset_of!(PlanRequest, width_m), 232);
        assert_eq!(size_of::<PhaseInfo>(), 24);
        assert_eq!(size_of::<PlanResponseHeader>(), 368);
        assert_eq!(offset_of!(PlanResponseHeader, status), 16);
        assert_eq!(offset_of!(PlanResponseHeader, planning_ms), 32);
        assert_eq!(offset_of!(PlanResponseHeader, phases), 48);
        assert_eq!(offset_of!(PlanResponseHeader, message), 240);
        assert_eq!(phase_kind("approach"), PHASE_APPROACH);
        assert_eq!(phase_kind("transit"), PHASE_TRANSIT);
    }
}
