use crate::{Header, UnknownEnumValue, impl_message};
use iceoryx2::prelude::ZeroCopySend;

/// What an [`OperatorCommand`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum OperatorCommandKind {
    /// Set the area of interest (`aoi_center_m`, `aoi_radius_m`) and start exploring it.
    SetAreaOfInterest = 1,
    /// Select map segment `segment_id` as the object to grasp.
    SelectSegment = 2,
    /// Execute the best valid grasp of the selected segment.
    Execute = 3,
    /// Abort whatever runs now; the arm stops.
    Abort = 4,
    /// Forget the map and the selection, back to idle.
    Reset = 5,
}

impl TryFrom<u32> for OperatorCommandKind {
    type Error = UnknownEnumValue;
    fn try_from(value: u32) -> Result<Self, Self::Error> {
        Ok(match value {
            1 => Self::SetAreaOfInterest,
            2 => Self::SelectSegment,
            3 => Self::Execute,
            4 => Self::Abort,
            5 => Self::Reset,
            _ => {
                return Err(UnknownEnumValue {
                    field: "OperatorCommand.kind",
                    value,
                });
            }
        })
    }
}

/// A command of the operator, published by the operator process on `operator_commands`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/OperatorCommand/v1")]
pub struct OperatorCommand {
    /// Common header; `frame_id` is the frame of `aoi_center_m` (the world frame).
    pub header: Header,
    /// Identifier chosen by the sender, echoed in the procedure's state.
    pub command_id: u64,
    /// An [`OperatorCommandKind`] as `u32`; see [`OperatorCommand::kind`].
    pub kind: u32,
    /// Segment to select (with `SelectSegment`).
    pub segment_id: u32,
    /// Centre of the area of interest, metres, in `header.frame_id` (with `SetAreaOfInterest`).
    pub aoi_center_m: [f64; 3],
    /// Radius of the area of interest, metres (with `SetAreaOfInterest`).
    pub aoi_radius_m: f64,
}

impl_message!(OperatorCommand, "rescue_grasp/OperatorCommand/v1");

impl OperatorCommand {
    /// The decoded command kind.
    pub fn kind(&self) -> Result<OperatorCommandKind, UnknownEnumValue> {
        OperatorCommandKind::try_from(self.kind)
    }
}
