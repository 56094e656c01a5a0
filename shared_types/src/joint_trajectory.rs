use crate::{Header, MAX_JOINTS, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Points one [`JointTrajectory`] carries.
pub const MAX_TRAJECTORY_POINTS: usize = 2048;

/// One waypoint of a trajectory.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/TrajectoryPoint/v1")]
pub struct TrajectoryPoint {
    /// Time of this point after the trajectory's start, nanoseconds.
    pub time_from_start_ns: u64,
    /// Positions, rad (revolute) or m (prismatic), joint order as in
    /// [`JointState`](crate::JointState).
    pub position: [f64; MAX_JOINTS],
    /// Velocities, rad/s or m/s.
    pub velocity: [f64; MAX_JOINTS],
    /// Accelerations, rad/s² or m/s².
    pub acceleration: [f64; MAX_JOINTS],
}

/// A time-parameterised joint trajectory, published by the motion planner on `trajectory`
/// for the arm driver to execute.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/JointTrajectory/v1")]
pub struct JointTrajectory {
    /// Common header; `stamp_ns` is the planned start time (0 = start on receipt),
    /// `frame_id` the robot base frame.
    pub header: Header,
    /// Identifier chosen by the planner, echoed in the driver's health while executing.
    pub trajectory_id: u64,
    /// Number of joints per point, `1..=MAX_JOINTS`.
    pub joint_count: u32,
    /// Number of valid points, `0..=MAX_TRAJECTORY_POINTS`; times strictly increasing.
    pub point_count: u32,
    /// The waypoints, the first `point_count` valid.
    pub points: [TrajectoryPoint; MAX_TRAJECTORY_POINTS],
}

impl_message!(JointTrajectory, "rescue_grasp/JointTrajectory/v1", trailing: points, |s| s.point_count as usize);

impl JointTrajectory {
    /// The valid points.
    pub fn valid_points(&self) -> &[TrajectoryPoint] {
        &self.points[..(self.point_count as usize).min(MAX_TRAJECTORY_POINTS)]
    }
}

impl core::fmt::Debug for JointTrajectory {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("JointTrajectory")
            .field("header", &self.header)
            .field("trajectory_id", &self.trajectory_id)
            .field("joint_count", &self.joint_count)
            .field("point_count", &self.point_count)
            .finish_non_exhaustive()
    }
}
