//! Conversions between the protocol's frames and [`shared_types::LoggedCanFrame`], the
//! record of the virtual bus and of the `can_frames` recording channel.

pub use shared_types::{
    CanFrameLog, LoggedCanFrame as LoggedFrame, MAX_LOGGED_FRAMES, can_flags as flags,
};

/// Building log records from protocol frames.
pub trait LoggedFrameExt {
    /// A data frame record.
    fn from_frame(frame: &canopen::CanFrame, stamp_ns: u64, flags: u8) -> Self;
    /// An error frame record.
    fn from_error(error: &canopen::ErrorFrame, stamp_ns: u64, flags: u8) -> Self;
}

impl LoggedFrameExt for LoggedFrame {
    fn from_frame(frame: &canopen::CanFrame, stamp_ns: u64, flags: u8) -> Self {
        Self {
            stamp_ns,
            can_id: frame.id,
            len: frame.len.min(8),
            flags,
            reserved: [0; 2],
            data: frame.data,
        }
    }

    fn from_error(error: &canopen::ErrorFrame, stamp_ns: u64, flags: u8) -> Self {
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
    use shared_types::Message;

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
