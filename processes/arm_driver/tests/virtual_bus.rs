//! The scenarios of the HIL tests (`tests/hil.rs`) on the userspace virtual bus:
//! `arm_driver` and `joint_sim` as separate processes exchanging the same CAN frames over
//! iceoryx2, no CAN hardware or kernel support needed. Needs the `joint_sim` binary
//! (`cargo test --workspace` builds it; alone: `cargo build -p joint_sim` first).

mod common;

use common::BusUnderTest;

#[test]
fn trajectory_tracking() {
    common::trajectory_tracking(BusUnderTest::Virtual);
}

#[test]
fn heartbeat_loss_quick_stop() {
    common::heartbeat_loss_quick_stop(BusUnderTest::Virtual);
}

#[test]
fn emcy_fault() {
    common::emcy_fault(BusUnderTest::Virtual);
}

#[test]
fn foreign_frames_ignored() {
    common::foreign_frames_ignored(BusUnderTest::Virtual);
}

#[test]
fn interface_down_up() {
    common::interface_down_up(BusUnderTest::Virtual);
}

/// On the virtual bus the test runs as a debug build on whatever else the machine is doing
/// (CI compiles on the other core), so a few late cycles are tolerated here (5 %); every SYNC
/// must still be answered by every drive. The HIL variant on SocketCAN allows none.
#[test]
fn sync_1khz_bus_load() {
    common::sync_1khz_bus_load(BusUnderTest::Virtual, 0.05);
}

#[test]
fn error_frame_quick_stop() {
    common::error_frame_quick_stop(BusUnderTest::Virtual);
}
