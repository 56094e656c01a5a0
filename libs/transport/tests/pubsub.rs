//! Two real processes exchanging messages through iceoryx2 shared memory.
//!
//! The test binary re-executes itself as the child process (`RG_TEST_CHILD` selects the
//! role), so the test needs no other binary.

use std::process::{Command, Stdio};
use std::time::Duration;

use shared_types::{DepthFrame, Message, ProbeSample};
use transport::testing::{TestPipeline, wait_for};

mod common;
use common::fill_frame;
use transport::{Flow, Runtime, TransportError};

const BODY: &str = r#"
[topics.depth]
type = "rescue_grasp/DepthFrame/v1"
subscriber_buffer = 8
overflow = "block"
[topics.probe]
type = "rescue_grasp/ProbeSample/v1"
"#;

const FRAMES: u64 = 20;

/// Child role: publishes `FRAMES` depth frames once a subscriber is there, then exits.
#[test]
fn child_depth_publisher() {
    let Ok(path) = std::env::var("RG_TEST_CHILD_CONFIG") else {
        return; // not the child
    };
    let rt = Runtime::new(
        transport::LoadedConfig::load(path.as_ref()).unwrap(),
        "child",
    )
    .unwrap();
    let out = rt.publisher::<DepthFrame>("depth").unwrap();
    let ready = rt.subscriber::<ProbeSample>("probe").unwrap();
    // Wait for the parent's "ready" probe sample so that no frame is sent before it listens.
    wait_for(Duration::from_secs(10), "parent ready", || {
        ready.receive().unwrap()
    });
    for seq in 0..FRAMES {
        let mut loan = out.loan().unwrap();
        fill_frame(&mut loan, seq);
        assert_eq!(loan.send().unwrap(), seq);
    }
    // Keep the node alive until the parent has read everything.
    wait_for(Duration::from_secs(10), "parent done", || {
        ready.receive().unwrap()
    });
}

#[test]
fn depth_frames_cross_processes_in_order_and_intact() {
    let tp = TestPipeline::new("pubsub", BODY);
    let rt = Runtime::new(tp.load(), "parent").unwrap();
    let frames = rt.subscriber::<DepthFrame>("depth").unwrap();
    let ready = rt.publisher::<ProbeSample>("probe").unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_depth_publisher", "--nocapture"])
        .env("RG_TEST_CHILD_CONFIG", &tp.config_path)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let child_pid = child.id();
    // Announce readiness until the child's publisher is connected to us.
    let mut received = Vec::new();
    wait_for(Duration::from_secs(20), "first frame", || {
        ready.publish_with(|s| s.pid = std::process::id()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        frames
            .receive()
            .unwrap()
            .map(|s| received.push((s.header.sequence, check(&s))))
    });
    rt.run(&[&frames], Some(Duration::from_secs(20)), |_, wake| {
        assert!(!wake.tick, "timed out waiting for frames");
        while let Some(s) = frames.receive()? {
            received.push((s.header.sequence, check(&s)));
        }
        Ok::<_, TransportError>(if received.len() as u64 >= FRAMES {
            Flow::Stop
        } else {
            Flow::Continue
        })
    })
    .unwrap();
    ready.publish_with(|s| s.pid = std::process::id()).unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "child {child_pid} failed: {status}");
    let seqs: Vec<u64> = received.iter().map(|r| r.0).collect();
    assert_eq!(
        seqs,
        (0..FRAMES).collect::<Vec<_>>(),
        "every frame, in order, no gap"
    );
    assert!(received.iter().all(|r| r.1), "every frame's content intact");
    assert_eq!(frames.dropped(), 0);
}

fn check(s: &DepthFrame) -> bool {
    let seq = s.header().sequence;
    let mut expect: Box<DepthFrame> = bytemuck::zeroed_box();
    fill_frame(&mut expect, seq);
    s.width == 640
        && s.height == 480
        && s.intrinsics == expect.intrinsics
        && s.world_from_camera == expect.world_from_camera
        && s.header.stamp_ns == expect.header.stamp_ns
        && s.header.frame_id.as_str() == "camera_optical"
        && s.depth() == expect.depth()
}

#[test]
fn wrong_type_for_topic_is_refused_with_names() {
    let tp = TestPipeline::new("types", BODY);
    let rt = Runtime::new(tp.load(), "p").unwrap();
    let err = rt
        .publisher::<ProbeSample>("depth")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("topic `depth`")
            && err.contains("rescue_grasp/DepthFrame/v1")
            && err.contains("rescue_grasp/ProbeSample/v1"),
        "{err}"
    );
    let err = rt
        .subscriber::<ProbeSample>("nope")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`nope`") && err.contains("depth, probe"),
        "{err}"
    );
}

#[test]
fn dropping_the_ports_leaves_no_residue() {
    let tp = TestPipeline::new("residue", BODY);
    {
        let rt = Runtime::new(tp.load(), "p").unwrap();
        let p = rt.publisher::<ProbeSample>("probe").unwrap();
        let s = rt.subscriber::<ProbeSample>("probe").unwrap();
        p.publish_with(|x| x.pid = 1).unwrap();
        assert_eq!(s.receive().unwrap().unwrap().pid, 1);
        assert!(
            !tp.residue().is_empty(),
            "the live pipeline has shared memory"
        );
        let pipeline = tp.load().config.pipeline;
        assert!(
            !transport::cleanup::remove_domain_if_unused(&pipeline).unwrap(),
            "refused while in use"
        );
    }
    let pipeline = tp.load().config.pipeline;
    assert!(transport::cleanup::remove_domain_if_unused(&pipeline).unwrap());
    assert_eq!(tp.residue(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn sequence_gaps_are_counted() {
    let body = BODY.replace(
        "[topics.probe]\n",
        "[topics.probe]\nsubscriber_buffer = 2\n",
    );
    let tp = TestPipeline::new("gaps", &body);
    let rt = Runtime::new(tp.load(), "p").unwrap();
    let p = rt.publisher::<ProbeSample>("probe").unwrap();
    let s = rt.subscriber::<ProbeSample>("probe").unwrap();
    p.publish_with(|_| {}).unwrap();
    assert_eq!(s.receive().unwrap().unwrap().header.sequence, 0);
    // Five more into a buffer of two: the oldest three are overwritten (safe overflow).
    for _ in 0..5 {
        p.publish_with(|_| {}).unwrap();
    }
    let mut seqs = Vec::new();
    while let Some(x) = s.receive().unwrap() {
        seqs.push(x.header.sequence);
    }
    assert_eq!(seqs, vec![4, 5]);
    assert_eq!(s.dropped(), 3);
}
