//! `CanFrameLog`: a batch of CAN frames with timestamps, the payload of the virtual bus and
//! of the `can_frames` recording channel.
//!
//! Defined here until it moves into `shared_types` (it follows the same rules: `#[repr(C)]`,
//! `Pod`, `ZeroCopySend`, versioned type name, fixed capacity, header first).

use iceoryx2::prelude::ZeroCopySend;
use shared_types::{Header, Message};

/// Frames one [`CanFrameLog`] carries.
pub const MAX_LOGGED_FRAMES: usize = 64;

/// Bits of [`LoggedFrame::flags`].
pub mod flags {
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
pub struct LoggedFrame {
    /// When the frame was received or sent, ns since the UNIX epoch (`CLOCK_REALTIME`).
    pub stamp_ns: u64,
    /// Linux `can_id`: 11-bit (or 29-bit with bit 31 `CAN_EFF_FLAG`) identifier, bit 30
    /// `CAN_RTR_FLAG`, bit 29 `CAN_ERR_FLAG` (then the low bits are the error class).
    pub can_id: u32,
    /// Data length, 0..=8.
    pub len: u8,
    /// Bits of [`flags`].
    pub flags: u8,
    /// Zero.
    pub reserved: [u8; 2],
    /// Data bytes, the first `len` valid.
    pub data: [u8; 8],
}

/// A batch of CAN frames.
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
    pub frames: [LoggedFrame; MAX_LOGGED_FRAMES],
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
            + core::mem::size_of::<LoggedFrame>()
                * (self.frame_count as usize).min(MAX_LOGGED_FRAMES)
    }
}

impl CanFrameLog {
    /// The valid frames.
    pub fn valid_frames(&self) -> &[LoggedFrame] {
        &self.frames[..(self.frame_count as usize).min(MAX_LOGGED_FRAMES)]
    }
}

impl LoggedFrame {
    /// A data frame record.
    pub fn from_frame(frame: &canopen::CanFrame, stamp_ns: u64, flags: u8) -> Self {
        Self {
            stamp_ns,
            can_id: frame.id,
            len: frame.len.min(8),
            flags,
            reserved: [0; 2],
            data: frame.data,
        }
    }

    /// An error frame record.
    pub fn from_error(error: &canopen::ErrorFrame, stamp_ns: u64, flags: u8) -> Self {
        Self {
            stamp_ns,
            can_id: error.raw_id(),
            len: 8,
            flags: flags | self::flags::ERROR,
            reserved: [0; 2],
            data: error.data,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    /// Pinned layout (append-never; a change bumps the version in the type name).
    #[test]
    fn layout_is_pinned() {
        assert_eq!(size_of::<LoggedFrame>(), 24);
        assert_eq!(align_of::<LoggedFrame>(), 8);
        assert_eq!(offset_of!(LoggedFrame, stamp_ns), 0);
        assert_eq!(offset_of!(LoggedFrame, can_id), 8);
        assert_eq!(offset_of!(LoggedFrame, len), 12);
        assert_eq!(offset_of!(LoggedFrame, flags), 13);
        assert_eq!(offset_of!(LoggedFrame, reserved), 14);
        assert_eq!(offset_of!(LoggedFrame, data), 16);
        assert_eq!(size_of::<CanFrameLog>(), 64 + 64 * 24);
        assert_eq!(align_of::<CanFrameLog>(), 8);
        assert_eq!(offset_of!(CanFrameLog, header), 0);
        assert_eq!(offset_of!(CanFrameLog, source_id), 48);
        assert_eq!(offset_of!(CanFrameLog, frame_count), 56);
        assert_eq!(offset_of!(CanFrameLog, dropped_frames), 60);
        assert_eq!(offset_of!(CanFrameLog, frames), 64);
        // SAFETY: type_name only reads the name the derive stored.
        let name = unsafe { <CanFrameLog as ZeroCopySend>::type_name() };
        assert_eq!(name, CanFrameLog::TYPE_NAME);
    }

    #[test]
    fn wire_len_covers_valid_frames_only() {
        let mut log: CanFrameLog = bytemuck::Zeroable::zeroed();
        assert_eq!(log.wire_len(), 64);
        log.frame_count = 3;
        assert_eq!(log.wire_len(), 64 + 3 * 24);
        log.frame_count = 1000;
        assert_eq!(log.wire_len(), size_of::<CanFrameLog>());
        let f = canopen::CanFrame::new(0x181, &[1, 2]).unwrap();
        let r = LoggedFrame::from_frame(&f, 5, flags::TX);
        assert_eq!(
            (r.can_id, r.len, r.flags, r.data[1]),
            (0x181, 2, flags::TX, 2)
        );
        let e = LoggedFrame::from_error(&canopen::ErrorFrame::new(0x40), 6, 0);
        assert_eq!(e.can_id, 0x2000_0040);
        assert_eq!(e.flags, flags::ERROR);
    }
}
