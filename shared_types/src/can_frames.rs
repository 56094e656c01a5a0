//! CAN frames with timestamps.

use iceoryx2::prelude::ZeroCopySend;

use crate::{Header, Message};

/// Frames one [`CanFrameLog`] carries.
pub const MAX_LOGGED_FRAMES: usize = 64;

/// Bits of [`LoggedCanFrame::flags`].
pub mod can_flags {
    /// Sent by the participant that logged it (else received).
    pub const TX: u8 = 0x01;
    /// Ignored by the protocol layer (unknown id, malformed, foreign).
    pub const IGNORED: u8 = 0x02;
    /// An error frame (`can_id` has `CAN_ERR_FLAG`, the data is the error detail).
    pub const ERROR: u8 = 0x04;
}

/// One CAN frame with its time.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/LoggedCanFrame/v1")]
pub struct LoggedCanFrame {
    /// When the frame was received or sent, ns since the UNIX epoch (`CLOCK_REALTIME`).
    pub stamp_ns: u64,
    /// Linux `can_id`: 11-bit (or 29-bit with bit 31 `CAN_EFF_FLAG`) identifier, bit 30
    /// `CAN_RTR_FLAG`, bit 29 `CAN_ERR_FLAG` (then the low bits are the error class).
    pub can_id: u32,
    /// Data length, 0..=8.
    pub len: u8,
    /// Bits of [`can_flags`].
    pub flags: u8,
    /// Zero.
    pub reserved: [u8; 2],
    /// Data bytes, the first `len` valid.
    pub data: [u8; 8],
}

/// A batch of CAN frames with timestamps: the payload of the virtual CAN bus and of the
/// arm driver's `can_frames` topic (every frame it sends and receives, for the recording).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("rescue_grasp/CanFrames/v1")]
pub struct CanFrameLog {
    /// Common header; `stamp_ns` is when the batch was published, `frame_id` the CAN
    /// interface name.
    pub header: Header,
    /// Id of the bus participant that published the batch (the virtual bus ignores its
    /// own batches by it).
    pub source_id: u64,
    /// Number of valid frames, `0..=MAX_LOGGED_FRAMES`.
    pub frame_count: u32,
    /// Frames the publisher could not put into batches so far (cumulative).
    pub dropped_frames: u32,
    /// The frames in bus order, the first `frame_count` valid.
    pub frames: [LoggedCanFrame; MAX_LOGGED_FRAMES],
}

impl Message for CanFrameLog {
    const TYPE_NAME: &'static str = "rescue_grasp/CanFrames/v1";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn wire_len(&self) -> usize {
        core::mem::offset_of!(CanFrameLog, frames)
            + core::mem::size_of::<LoggedCanFrame>()
                * (self.frame_count as usize).min(MAX_LOGGED_FRAMES)
    }
}

impl CanFrameLog {
    /// The valid frames.
    pub fn valid_frames(&self) -> &[LoggedCanFrame] {
        &self.frames[..(self.frame_count as usize).min(MAX_LOGGED_FRAMES)]
    }
}
