//! Hardware-in-the-loop tests: `arm_driver` and `joint_sim` as separate processes on a
//! SocketCAN interface (`vcan0`, or `$HIL_CAN_IFACE`), the SocketCAN path of the bus.
//!
//! Not part of `cargo test --workspace` (`test = false`): they need a vcan interface and
//! root (`ip link set`). `.ci/hil` runs them natively where `vcan0` exists and otherwise in
//! the VM of `run-in-vcan-vm.sh`. A missing interface fails them. They share the interface:
//! run with `RUST_TEST_THREADS=1`. The `joint_sim` binary must be built
//! (`cargo build -p joint_sim`, which `.ci/hil` does).

mod common;

use common::BusUnderTest;

fn vcan() -> BusUnderTest {
    BusUnderTest::Vcan(std::env::var("HIL_CAN_IFACE").unwrap_or_else(|_| "vcan0".into()))
}

#[test]
fn trajectory_tracking() {
    common::trajectory_tracking(vcan());
}

#[test]
fn heartbeat_loss_quick_stop() {
    common::heartbeat_loss_quick_stop(vcan());
}

#[test]
fn emcy_fault() {
    common::emcy_fault(vcan());
}

#[test]
fn foreign_frames_ignored() {
    common::foreign_frames_ignored(vcan());
}

#[test]
fn interface_down_up() {
    common::interface_down_up(vcan());
}

#[test]
fn sync_1khz_bus_load() {
    common::sync_1khz_bus_load(vcan(), 0.0);
}

#[test]
fn error_frame_quick_stop() {
    common::error_frame_quick_stop(vcan());
}
