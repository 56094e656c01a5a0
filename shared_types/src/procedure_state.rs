//! [`ProcedureState`] is published on the topic `procedure_state` whenever the procedure's
//! state changes and once a second in between, so that a late subscriber (the recorder, a
//! dashboard) learns the state without waiting for a change. Like every pipeline message it is
//! `#[repr(C)]`, `Pod`, iceoryx2 `ZeroCopySend` with a versioned type name and fixed capacity.

use crate::{Header, Text, UnknownEnumValue};
use iceoryx2::prelude::ZeroCopySend;

/// The phases of the grasping procedure (the operator process's state machine,
/// `operator::procedure`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum ProcedurePhase {
    /// No area of interest; waiting for the operator's first click.
    Idle = 1,
    /// The arm moves the camera through the view poses around the area of interest.
    Exploring = 2,
    /// Exploration finished; the map's segments can be selected.
    Segmented = 3,
    /// A segment is selected; grasp detection is working on it.
    Selected = 4,
    /// Ranked grasp candidates for the selected segment are there (possibly none).
    CandidatesReady = 5,
    /// The arm executes the confirmed grasp.
    Executing = 6,
    /// The grasp was executed.
    Done = 7,
    /// Exploration or execution failed or was aborted (see the detail).
    Failed = 8,
}

impl ProcedurePhase {
    /// Every phase, in procedure order.
    pub const ALL: [ProcedurePhase; 8] = [
        ProcedurePhase::Idle,
        ProcedurePhase::Exploring,
        ProcedurePhase::Segmented,
        ProcedurePhase::Selected,
        ProcedurePhase::CandidatesReady,
        ProcedurePhase::Executing,
        ProcedurePhase::Done,
        ProcedurePhase::Failed,
    ];

    /// The snake-case name used in the JSON API and logs.
    pub fn name(self) -> &'static str {
        match self {
            ProcedurePhase::Idle => "idle",
            ProcedurePhase::Exploring => "exploring",
            ProcedurePhase::Segmented => "segmented",
            ProcedurePhase::Selected => "selected",
            ProcedurePhase::CandidatesReady => "candidates_ready",
            ProcedurePhase::Executing => "executing",
            ProcedurePhase::Done => "done",
            ProcedurePhase::Failed => "failed",
        }
    }

    /// Whether the arm moves on the procedure's behalf in this phase.
    pub fn arm_moving(self) -> bool {
        matches!(self, ProcedurePhase::Exploring | ProcedurePhase::Executing)
    }
}

impl core::fmt::Display for ProcedurePhase {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

impl TryFrom<u32> for ProcedurePhase {
    type Error = UnknownEnumValue;
    fn try_from(value: u32) -> Result<Self, Self::Error> {
        ProcedurePhase::ALL
            .into_iter()
            .find(|p| *p as u32 == value)
            .ok_or(UnknownEnumValue {
                field: "ProcedureState.phase",
                value,
            })
    }
}

/// The state of the grasping procedure, published by the operator process on
/// `procedure_state`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/ProcedureState/v1")]
pub struct ProcedureState {
    /// Common header; `stamp_ns` is when the state was published, `frame_id` the world
    /// frame (of `aoi_center_m`).
    pub header: Header,
    /// A [`ProcedurePhase`] as `u32`; see [`ProcedureState::phase`].
    pub phase: u32,
    /// The selected map segment (0: none).
    pub selected_segment: u32,
    /// `command_id` of the last operator command the procedure accepted (0: none yet).
    pub last_command_id: u64,
    /// Centre of the area of interest, metres, world frame (zero when none is set).
    pub aoi_center_m: [f64; 3],
    /// Radius of the area of interest, metres (0: none is set).
    pub aoi_radius_m: f64,
    /// Exploration view poses reached so far.
    pub views_done: u32,
    /// Exploration view poses planned (feasible ones of the configured count).
    pub views_total: u32,
    /// Ranked grasp candidates of the selected segment (with `CandidatesReady`).
    pub candidate_count: u32,
    /// Rank of the candidate being executed or last executed, 0 = best.
    pub executing_rank: u32,
    /// Share of the area's voxels still unknown to the exploration grid, `[0, 1]`.
    pub unknown_fraction: f64,
    /// Human-readable detail: why it failed, what it waits for.
    pub detail: Text,
}

impl crate::Message for ProcedureState {
    const TYPE_NAME: &'static str = "rescue_grasp/ProcedureState/v1";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

impl ProcedureState {
    /// The decoded phase.
    pub fn phase(&self) -> Result<ProcedurePhase, UnknownEnumValue> {
        ProcedurePhase::try_from(self.phase)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_pinned() {
        assert_eq!(core::mem::size_of::<ProcedureState>(), 248);
        assert_eq!(core::mem::align_of::<ProcedureState>(), 8);
        assert_eq!(core::mem::offset_of!(ProcedureState, phase), 48);
        assert_eq!(core::mem::offset_of!(ProcedureState, last_command_id), 56);
        assert_eq!(core::mem::offset_of!(ProcedureState, aoi_center_m), 64);
        assert_eq!(core::mem::offset_of!(ProcedureState, aoi_radius_m), 88);
        assert_eq!(core::mem::offset_of!(ProcedureState, views_done), 96);
        assert_eq!(core::mem::offset_of!(ProcedureState, unknown_fraction), 112);
        assert_eq!(core::mem::offset_of!(ProcedureState, detail), 120);
    }

    #[test]
    fn phase_round_trip_and_unknown() {
        for p in ProcedurePhase::ALL {
            assert_eq!(ProcedurePhase::try_from(p as u32).unwrap(), p);
        }
        let e = ProcedurePhase::try_from(0).unwrap_err();
        assert_eq!(e.field, "ProcedureState.phase");
        assert_eq!(ProcedurePhase::try_from(9).unwrap_err().value, 9);
    }
}
