use crate::{Header, Name, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Joints a [`JointState`] or [`JointTrajectory`](crate::JointTrajectory) carries
/// (six arm joints, the gripper, one spare).
pub const MAX_JOINTS: usize = 8;

/// Measured state of the arm's joints, published by the arm driver on `joint_states` at the
/// SYNC rate from the drives' TPDOs.
///
/// Joint order is the robot model's (the URDF's movable joints in tree order), the gripper
/// last; `names` repeats it so that a recording is self-describing. Revolute joints in
/// radians, prismatic joints (gripper finger opening) in metres.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/JointState/v1")]
pub struct JointState {
    /// Common header; `stamp_ns` is when the TPDOs of this SYNC cycle were received,
    /// `frame_id` the robot base frame.
    pub header: Header,
    /// Number of valid joints, `0..=MAX_JOINTS`.
    pub joint_count: u32,
    /// Bit i set: joint i reports a fault (its drive is not in Operation Enabled).
    pub fault_mask: u32,
    /// Joint names, the first `joint_count` valid.
    pub names: [Name; MAX_JOINTS],
    /// Positions, rad (revolute) or m (prismatic).
    pub position: [f64; MAX_JOINTS],
    /// Velocities, rad/s or m/s.
    pub velocity: [f64; MAX_JOINTS],
    /// Efforts, N·m (revolute) or N (prismatic).
    pub effort: [f64; MAX_JOINTS],
}

impl_message!(JointState, "rescue_grasp/JointState/v1");

impl JointState {
    /// The valid positions.
    pub fn positions(&self) -> &[f64] {
        &self.position[..(self.joint_count as usize).min(MAX_JOINTS)]
    }
}
