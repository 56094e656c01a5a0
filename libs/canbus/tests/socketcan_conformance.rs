//! The conformance suite on SocketCAN (`vcan0`, or `$CANBUS_TEST_IFACE`).
//!
//! Not part of `cargo test --workspace` (this target has `test = false`): it needs a vcan
//! interface and root for `ip link set`. `.ci/hil` runs it natively where `vcan0` exists and
//! otherwise inside the VM of `run-in-vcan-vm.sh`. A missing interface fails the run.
//! The checks share one interface: run with `RUST_TEST_THREADS=1`.

mod common;

use std::time::Duration;

use canbus::SocketCanBus;
use canopen::ErrorFrame;

struct Vcan {
    iface: String,
}

fn iface() -> String {
    std::env::var("CANBUS_TEST_IFACE").unwrap_or_else(|_| "vcan0".into())
}

/// `ip link set dev IFACE up|down`, with the host's iproute2 inside the VM (`ip2`,
/// `VCANVM_IPROUTE2=1`), else `ip`.
pub fn ip_link_set(iface: &str, up: bool) {
    let state = if up { "up" } else { "down" };
    for ip in ["ip2", "ip"] {
        match std::process::Command::new(ip)
            .args(["link", "set", "dev", iface, state])
            .status()
        {
            Ok(s) if s.success() => return,
            Ok(s) => panic!("`{ip} link set dev {iface} {state}` failed: {s}"),
            Err(_) => continue,
        }
    }
    panic!("neither `ip2` nor `ip` could be run");
}

impl Vcan {
    fn new() -> Self {
        let iface = iface();
        assert!(
            std::path::Path::new(&format!("/sys/class/net/{iface}")).exists(),
            "CAN interface {iface} does not exist: create it (`ip link add dev {iface} type vcan && \
             ip link set up {iface}`) or run through .ci/hil (which uses the vcan VM)"
        );
        ip_link_set(&iface, true);
        Self { iface }
    }
}

impl Drop for Vcan {
    fn drop(&mut self) {
        ip_link_set(&self.iface, true);
    }
}

impl common::Harness for Vcan {
    type Bus = SocketCanBus;
    fn open(&self) -> SocketCanBus {
        SocketCanBus::open(&self.iface, Duration::from_millis(10)).unwrap()
    }
    fn set_link(&self, up: bool) {
        ip_link_set(&self.iface, up);
    }
    fn inject_error(&self, bus: &mut SocketCanBus, e: &ErrorFrame) {
        bus.inject_error_frame(e).unwrap();
    }
    fn frames_per_lost(&self, _flushed: usize) -> usize {
        1
    }
}

#[test]
fn frames_reach_others_not_self() {
    common::frames_reach_others_not_self(&Vcan::new());
}

#[test]
fn recv_times_out() {
    common::recv_times_out(&Vcan::new());
}

#[test]
fn error_frames_are_reported() {
    common::error_frames_are_reported(&Vcan::new());
}

#[test]
fn link_down_and_up() {
    common::link_down_and_up(&Vcan::new());
}

#[test]
fn burst_arrives_complete() {
    common::burst_arrives_complete(&Vcan::new());
}

#[test]
fn an_overrun_is_counted() {
    common::an_overrun_is_counted(&Vcan::new());
}
