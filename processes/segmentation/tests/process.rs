//! The `segmentation` binary as a pipeline process: started as the supervisor would start
//! it (pipeline file and process name in the environment), fed analytic depth frames over
//! real iceoryx2 shared memory by this test, its label frames checked.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use segmentation::synthetic::{self, SyntheticScene};
use shared_types::{DepthFrame, FrameId, LabelFrame};
use transport::Runtime;
use transport::testing::{TestPipeline, wait_for};

const BODY: &str = r#"
[topics.depth]
type = "rescue_grasp/DepthFrame/v1"
subscriber_buffer = 4
[topics.labels]
type = "rescue_grasp/LabelFrame/v1"
subscriber_buffer = 4
"#;

/// Stamp of the frame with sequence `seq` (lets the test tie labels to their frame).
fn stamp(seq: u64) -> u64 {
    1_700_000_000_000_000_000 + 1000 * seq
}

/// The child process, killed on drop if the test fails half-way.
struct Proc {
    child: Child,
    log: std::path::PathBuf,
}

impl Proc {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn assert_alive(&mut self) {
        if let Some(status) = self.child.try_wait().unwrap() {
            panic!("segmentation exited with {status}; log:\n{}", self.log());
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn fill(f: &mut DepthFrame, scene: &SyntheticScene, seq: u64) {
    f.width = scene.width as u32;
    f.height = scene.height as u32;
    f.depth_scale_m = 0.001;
    f.reserved = 0;
    f.intrinsics.fx = scene.intrinsics.fx;
    f.intrinsics.fy = scene.intrinsics.fy;
    f.intrinsics.cx = scene.intrinsics.cx;
    f.intrinsics.cy = scene.intrinsics.cy;
    f.world_from_camera.translation_m = [0.5, -0.25, 1.0 + seq as f64];
    f.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 1.0];
    f.header.stamp_ns = stamp(seq);
    f.header.frame_id = FrameId::new("wrist_camera_optical").unwrap();
    f.depth_mut().copy_from_slice(&scene.depth_mm);
}

/// What the test keeps of a received label frame.
#[derive(Debug)]
struct Got {
    sequence: u64,
    depth_sequence: u64,
    stamp_ns: u64,
    frame_id: String,
    translation: [f64; 3],
    fx: f64,
    cx: f64,
    width: u32,
    height: u32,
    subsample: u32,
    segment_count: u32,
    labels: Vec<u16>,
}

fn take(s: &LabelFrame) -> Got {
    Got {
        sequence: s.header.sequence,
        depth_sequence: s.depth_sequence,
        stamp_ns: s.header.stamp_ns,
        frame_id: s.header.frame_id.as_str().to_string(),
        translation: s.world_from_camera.translation_m,
        fx: s.intrinsics.fx,
        cx: s.intrinsics.cx,
        width: s.width,
        height: s.height,
        subsample: s.subsample,
        segment_count: s.segment_count,
        labels: s.label_image().to_vec(),
    }
}

/// Each of the scene's regions (table, boxes) is covered to 90 % by one label, and the
/// three labels differ.
fn check_labels(got: &Got, scene: &SyntheticScene) {
    let (w, h) = (got.width as usize, got.height as usize);
    assert_eq!(got.labels.len(), w * h);
    assert_eq!(
        u32::from(*got.labels.iter().max().unwrap()),
        got.segment_count
    );
    let mut majority = Vec::new();
    for region in 1..=3u16 {
        let mut counts = vec![0usize; got.segment_count as usize + 1];
        let mut total = 0;
        for v in 0..h {
            for u in 0..w {
                // Block centre of the label pixel in the full-resolution truth.
                let t = scene.truth[(2 * v) * scene.width + 2 * u];
                if t == region {
                    counts[got.labels[v * w + u] as usize] += 1;
                    total += 1;
                }
            }
        }
        let (label, &n) = counts
            .iter()
            .enumerate()
            .skip(1)
            .max_by_key(|c| *c.1)
            .unwrap();
        assert!(
            n as f64 >= 0.9 * total as f64,
            "region {region}: label {label} covers {n} of {total}"
        );
        majority.push(label);
    }
    majority.sort();
    majority.dedup();
    assert_eq!(majority.len(), 3, "table and boxes got distinct labels");
}

#[test]
fn labels_the_depth_frames_it_receives() {
    let tp = TestPipeline::new("seg", BODY);
    let log = tp.path("segmentation.log");
    let out = std::fs::File::create(&log).unwrap();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/segmentation.toml");
    let mut proc_ = Proc {
        child: Command::new(env!("CARGO_BIN_EXE_segmentation"))
            .arg("--config")
            .arg(&config)
            .env(transport::ENV_PIPELINE_CONFIG, &tp.config_path)
            .env(transport::ENV_PROCESS_NAME, "segmentation")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap(),
        log,
    };
    let rt = Runtime::new(tp.load(), "tester").unwrap();
    let depth = rt.publisher::<DepthFrame>("depth").unwrap();
    let labels = rt.subscriber::<LabelFrame>("labels").unwrap();
    let scene = synthetic::two_boxes_on_table(640, 480);

    // Valid frames until the process is connected and answers.
    let started = Instant::now();
    let first = wait_for(Duration::from_secs(30), "a label frame", || {
        proc_.assert_alive();
        let mut loan = depth.loan().unwrap();
        let seq = depth.next_sequence();
        fill(&mut loan, &scene, seq);
        assert_eq!(loan.send().unwrap(), seq);
        std::thread::sleep(Duration::from_millis(20));
        labels.receive().unwrap().map(|s| take(&s))
    });
    eprintln!(
        "first labels after {:?}: depth_sequence {}, {} segments",
        started.elapsed(),
        first.depth_sequence,
        first.segment_count
    );
    assert_eq!(
        first.stamp_ns,
        stamp(first.depth_sequence),
        "labels of another frame"
    );
    assert_eq!(first.frame_id, "wrist_camera_optical");
    assert_eq!(
        first.translation,
        [0.5, -0.25, 1.0 + first.depth_sequence as f64]
    );
    assert_eq!((first.width, first.height, first.subsample), (320, 240, 2));
    assert_eq!(first.fx, 262.5);
    assert_eq!(first.cx, 159.5);
    check_labels(&first, &scene);

    // An invalid frame (width 0): reported in the health detail, survived, not answered.
    std::thread::sleep(Duration::from_millis(200));
    while labels.receive().unwrap().is_some() {}
    let bad_seq = depth.next_sequence();
    {
        let mut bad = depth.loan_zeroed().unwrap();
        bad.header.stamp_ns = stamp(bad_seq);
        bad.send().unwrap();
    }
    let reported = format!("depth frame {bad_seq}: width 0 outside");
    wait_for(
        Duration::from_secs(10),
        "the invalid frame's report",
        || {
            proc_.assert_alive();
            proc_.log().contains(&reported).then_some(())
        },
    );
    // Labels of valid frames still in flight may arrive; none may belong to the bad one.
    while let Some(s) = labels.receive().unwrap() {
        assert_ne!(s.depth_sequence, bad_seq, "labels for an invalid frame");
    }

    // One more valid frame: its labels carry its sequence.
    let seq = depth.next_sequence();
    {
        let mut loan = depth.loan().unwrap();
        fill(&mut loan, &scene, seq);
        loan.send().unwrap();
    }
    let next = wait_for(Duration::from_secs(10), "labels of the last frame", || {
        proc_.assert_alive();
        labels
            .receive()
            .unwrap()
            .map(|s| take(&s))
            .filter(|g| g.depth_sequence == seq)
    });
    assert_eq!(next.stamp_ns, stamp(seq));
    assert!(next.sequence > first.sequence);
    check_labels(&next, &scene);

    // SIGTERM: an orderly exit with status 0.
    // SAFETY: plain kill(2) on the child's pid.
    let rc = unsafe { libc::kill(proc_.child.id() as i32, libc::SIGTERM) };
    assert_eq!(rc, 0);
    let status = wait_for(Duration::from_secs(10), "the process to exit", || {
        proc_.child.try_wait().unwrap()
    });
    assert!(status.success(), "{status}; log:\n{}", proc_.log());
}
