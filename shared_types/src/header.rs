use crate::FrameId;
use iceoryx2::prelude::ZeroCopySend;

/// The header every pipeline message starts with.
#[repr(C)]
#[derive(
    Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend,
)]
#[type_name("rescue_grasp/Header/v1")]
pub struct Header {
    /// Per-publisher sequence number: 0 for the first sample a publisher port sends, +1 for
    /// each following one. A restarted process starts again at 0; a subscriber that sees a
    /// jump within one publisher's stream has lost samples.
    pub sequence: u64,
    /// Capture time in nanoseconds since the UNIX epoch, `CLOCK_REALTIME` of the robot
    /// computer (kept in step with PTP/NTP). For a sensor message this is when the data was
    /// captured, not when it was sent; derived messages carry the stamp of their input.
    pub stamp_ns: u64,
    /// Frame the message's geometric content is expressed in (may be empty when it has none).
    pub frame_id: FrameId,
}

/// The current `CLOCK_REALTIME` in nanoseconds since the UNIX epoch, as used in
/// [`Header::stamp_ns`].
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
