//! The conformance suite on the virtual bus (runs everywhere).

mod common;

use std::time::Duration;

use canbus::{VirtualBus, set_virtual_link};
use canopen::ErrorFrame;
use transport::testing::TestPipeline;

struct Virtual {
    tp: TestPipeline,
    nodes: std::cell::RefCell<Vec<iceoryx2::node::Node<transport::IoxService>>>,
}

impl Virtual {
    fn new(tag: &str) -> Self {
        Self {
            tp: TestPipeline::new(tag, ""),
            nodes: Default::default(),
        }
    }
    fn prefix(&self) -> String {
        self.tp.load().config.pipeline.service_prefix
    }
}

impl Drop for Virtual {
    fn drop(&mut self) {
        let _ = set_virtual_link(&self.prefix(), "vcan0", true);
        // The buses' nodes go first: the domain segment is only removed once no node of the
        // pipeline is alive (left to the fields' drop order, the pipeline went first and the
        // segment stayed in /dev/shm after every run).
        self.nodes.borrow_mut().clear();
        let cfg = self.tp.load().config;
        let _ = transport::cleanup::remove_domain_if_unused(&cfg.pipeline);
        if !std::thread::panicking() {
            let left = self.tp.residue();
            assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
        }
    }
}

impl common::Harness for Virtual {
    type Bus = VirtualBus;
    fn open(&self) -> VirtualBus {
        let cfg = self.tp.load().config;
        let n = self.nodes.borrow().len();
        let node = transport::create_node(&cfg.pipeline, &format!("bus{n}")).unwrap();
        let bus = VirtualBus::open(
            &node,
            &cfg.pipeline.service_prefix,
            "vcan0",
            Duration::from_millis(10),
        )
        .unwrap();
        self.nodes.borrow_mut().push(node);
        bus
    }
    fn set_link(&self, up: bool) {
        set_virtual_link(&self.prefix(), "vcan0", up).unwrap();
    }
    fn inject_error(&self, bus: &mut VirtualBus, e: &ErrorFrame) {
        bus.inject_error_frame(e).unwrap();
    }
    fn frames_per_lost(&self, flushed: usize) -> usize {
        flushed
    }
}

#[test]
fn frames_reach_others_not_self() {
    common::frames_reach_others_not_self(&Virtual::new("vbframes"));
}

#[test]
fn recv_times_out() {
    common::recv_times_out(&Virtual::new("vbtimeout"));
}

#[test]
fn error_frames_are_reported() {
    common::error_frames_are_reported(&Virtual::new("vberror"));
}

#[test]
fn link_down_and_up() {
    common::link_down_and_up(&Virtual::new("vblink"));
}

#[test]
fn burst_arrives_complete() {
    common::burst_arrives_complete(&Virtual::new("vbburst"));
}

#[test]
fn an_overrun_is_counted() {
    common::an_overrun_is_counted(&Virtual::new("vboverrun"));
}
