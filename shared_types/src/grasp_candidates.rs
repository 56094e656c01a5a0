use crate::{Header, MAX_JOINTS, Pose, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// Candidates one [`GraspCandidates`] carries.
pub const MAX_GRASP_CANDIDATES: usize = 64;

/// One validated, scored grasp.
///
/// Hand frame convention (GPD's): `approach` is the direction the hand moves in to grasp,
/// `closing` the direction the fingers close along; both unit vectors in the robot base frame.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/GraspCandidate/v1")]
pub struct GraspCandidate {
    /// Tool centre point at the grasp, robot base frame.
    pub base_from_grasp: Pose,
    /// Tool centre point at the pre-grasp (backed off along `-approach`), robot base frame.
    pub base_from_pregrasp: Pose,
    /// Approach direction, unit vector, robot base frame.
    pub approach: [f64; 3],
    /// Closing direction, unit vector, robot base frame.
    pub closing: [f64; 3],
    /// Finger opening needed, metres.
    pub width_m: f64,
    /// Geometric (or learned) grasp quality, `[0, 1]`.
    pub q_gpd: f64,
    /// Centre-of-mass term `||COM(q)||`, metres (paper Eq. 5).
    pub q_com: f64,
    /// Lorentzian joint-limit penalty (paper Eq. 6), dimensionless.
    pub q_lim: f64,
    /// Manipulability `sqrt(det(J J^T))` (paper Eq. 7).
    pub q_sing: f64,
    /// Ranking score `Q_sing * (Q_GPD - l1 * Q_COM - l2 * Q_lim)` (paper Eq. 8).
    pub q_grasp: f64,
    /// Joint solution at the grasp, rad, joint order of [`JointState`](crate::JointState).
    pub ik_grasp: [f64; MAX_JOINTS],
    /// Joint solution at the pre-grasp, rad.
    pub ik_pregrasp: [f64; MAX_JOINTS],
    /// Rank, 0 = best.
    pub rank: u32,
    /// Number of valid joints in the IK solutions.
    pub joint_count: u32,
}

/// The ranked valid grasps for one selected segment, published by grasp detection on
/// `grasp_candidates`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/GraspCandidates/v1")]
pub struct GraspCandidates {
    /// Common header; `frame_id` is the robot base frame.
    pub header: Header,
    /// Map segment the grasps are for.
    pub segment_id: u32,
    /// Number of valid entries in `candidates`, best first.
    pub candidate_count: u32,
    /// Antipodal candidates found before validation (each is validated in both wrist turns
    /// about its approach, so up to twice as many grasps can be valid).
    pub sampled: u32,
    /// Candidates dropped: no IK solution for grasp or pre-grasp.
    pub rejected_ik: u32,
    /// Candidates dropped: robot in collision with itself or the map.
    pub rejected_collision: u32,
    /// Candidates dropped: outside joint limits.
    pub rejected_limits: u32,
    /// Ranked candidates, the first `candidate_count` valid.
    pub candidates: [GraspCandidate; MAX_GRASP_CANDIDATES],
}

impl_message!(GraspCandidates, "rescue_grasp/GraspCandidates/v1", trailing: candidates, |s| s.candidate_count as usize);

impl GraspCandidates {
    /// The valid candidates, best first.
    pub fn ranked(&self) -> &[GraspCandidate] {
        &self.candidates[..(self.candidate_count as usize).min(MAX_GRASP_CANDIDATES)]
    }
}

impl core::fmt::Debug for GraspCandidates {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("GraspCandidates")
            .field("header", &self.header)
            .field("segment_id", &self.segment_id)
            .field("candidate_count", &self.candidate_count)
            .field("sampled", &self.sampled)
            .finish_non_exhaustive()
    }
}
