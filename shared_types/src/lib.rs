//! Message types of the rescue-grasp pipeline.
//!
//! Every type here is a shared-memory contract between processes (and other languages):
//!
//! - `#[repr(C)]`, [`bytemuck::Pod`] (no padding, every bit pattern valid, no pointers, no heap)
//!   and iceoryx2 [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend);
//! - an explicit, versioned type name (`rescue_grasp/<Type>/v<N>`), exposed as
//!   [`Message::TYPE_NAME`] and used by iceoryx2 to refuse a peer with another layout;
//! - fixed capacity: variable-length content is a count plus a fixed array;
//! - every scalar's unit is in its name or doc comment, every pose names its frames
//!   (`world_from_camera` maps camera coordinates into the world frame, read right to left).
//!
//! Enumerations travel as `u32` with a typed accessor, so that a peer sending an unknown value
//! yields an error instead of undefined behaviour.
//!
//! Changing a field's type, order or meaning requires bumping the type's version; the layout
//! tests in `tests/layout.rs` pin sizes and offsets so that this cannot happen by accident.
#![warn(missing_docs)]

mod can_frames;
mod depth_frame;
mod fixed_string;
mod geometry;
mod grasp_candidates;
mod header;
mod joint_state;
mod joint_trajectory;
mod label_frame;
pub mod layout;
pub mod map_service;
mod operator_command;
pub mod plan_service;
mod probe;
mod procedure_state;
mod process_health;
mod registry;
mod segment_table;
mod voxel_block_batch;

pub use can_frames::{CanFrameLog, LoggedCanFrame, MAX_LOGGED_FRAMES, can_flags};
pub use depth_frame::{DepthFrame, MAX_DEPTH_HEIGHT, MAX_DEPTH_PIXELS, MAX_DEPTH_WIDTH};
pub use fixed_string::{FixedStringError, FrameId, Name, Text};
pub use geometry::{CameraIntrinsics, Pose};
pub use grasp_candidates::{GraspCandidate, GraspCandidates, MAX_GRASP_CANDIDATES};
pub use header::{Header, now_ns};
pub use joint_state::{JointState, MAX_JOINTS};
pub use joint_trajectory::{JointTrajectory, MAX_TRAJECTORY_POINTS, TrajectoryPoint};
pub use label_frame::LabelFrame;
pub use operator_command::{OperatorCommand, OperatorCommandKind};
pub use probe::ProbeSample;
pub use procedure_state::{ProcedurePhase, ProcedureState};
pub use process_health::{HealthState, ProcessHealth};
pub use registry::{MESSAGE_TYPE_NAMES, MessageVisitor, visit_message_type};
pub use segment_table::{MAX_SEGMENTS, SegmentInfo, SegmentTable};
pub use voxel_block_batch::{
    BLOCK_EDGE_VOXELS, MAX_BLOCKS_PER_BATCH, VOXELS_PER_BLOCK, Voxel, VoxelBlock, VoxelBlockBatch,
};

/// A value of an enumeration field that this version does not know.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownEnumValue {
    /// Name of the field, e.g. `OperatorCommand.kind`.
    pub field: &'static str,
    /// The raw value received.
    pub value: u32,
}

impl core::fmt::Display for UnknownEnumValue {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "unknown value {} in field {}", self.value, self.field)
    }
}

impl std::error::Error for UnknownEnumValue {}

/// A pipeline message: a zero-copy payload with a common [`Header`].
///
/// # Safety contract (upheld by the derive set on every implementor)
/// Implementors are `#[repr(C)]` and [`bytemuck::Pod`], so a sample loaned from shared memory
/// may be used without initialisation: whatever bytes it holds form a valid value.
pub trait Message:
    iceoryx2::prelude::ZeroCopySend + bytemuck::Pod + core::fmt::Debug + Send + Sync + 'static
{
    /// The versioned type name, identical to the iceoryx2 `type_name` of the type.
    const TYPE_NAME: &'static str;

    /// The common header.
    fn header(&self) -> &Header;

    /// The common header, mutable.
    fn header_mut(&mut self) -> &mut Header;

    /// Bytes of the value that carry information: the whole struct, or for a type ending in
    /// a fixed-capacity array of which only a prefix is valid, the bytes up to the end of that
    /// prefix. Recordings store this many bytes; the rest of the struct reads as zero.
    fn wire_len(&self) -> usize {
        core::mem::size_of::<Self>()
    }

    /// The meaningful bytes, `wire_len()` of them.
    fn wire_bytes(&self) -> &[u8] {
        &bytemuck::bytes_of(self)[..self.wire_len().min(core::mem::size_of::<Self>())]
    }
}

/// Implements [`Message`] for a type with a `header: Header` field and the given type name.
///
/// `impl_message!(Type, "name", trailing: field, count)` declares that only the first
/// `count(self)` elements of the last field `field` are meaningful (see [`Message::wire_len`]).
macro_rules! impl_message {
    ($ty:ty, $name:literal) => {
        impl $crate::Message for $ty {
            const TYPE_NAME: &'static str = $name;
            fn header(&self) -> &$crate::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut $crate::Header {
                &mut self.header
            }
        }
    };
    ($ty:ty, $name:literal, trailing: $field:ident, $count:expr) => {
        impl $crate::Message for $ty {
            const TYPE_NAME: &'static str = $name;
            fn header(&self) -> &$crate::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut $crate::Header {
                &mut self.header
            }
            fn wire_len(&self) -> usize {
                let count: fn(&$ty) -> usize = $count;
                let element = core::mem::size_of_val(&self.$field[0]);
                let capacity = self.$field.len();
                core::mem::offset_of!($ty, $field) + element * count(self).min(capacity)
            }
        }
    };
}
pub(crate) use impl_message;
