//! The fusion process survives its own crash: it runs as a child in a test pipeline, is fed
//! analytic depth and label frames (a floor and a box seen from a ring of poses), killed
//! (SIGKILL, or an abort half-way through a frame) and restarted as the supervisor would
//! (`RG_START_COUNT=2`); the map it then answers with through the request API, and the segment
//! table it publishes, must be those of the frames integrated before the crash. The expected
//! map is computed in this process with the library from the same frames and config.

mod common;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::{Shape, quantize, render, ring};
use fusion::config::FusionConfig;
use fusion::math::{Pinhole, Rigid};
use fusion::service::MapClient;
use fusion::tsdf::{DepthView, LabelView, TsdfMap};
use shared_types::map_service::{MapResponseHeader, MeshRequest, PointsRequest, WITH_CHECKSUM};
use shared_types::{DepthFrame, LabelFrame, SegmentTable, VoxelBlockBatch};
use shared_types::{FrameId, OperatorCommand, OperatorCommandKind, SegmentInfo};
use transport::testing::{TestPipeline, wait_for};
use transport::{Publisher, Runtime, Subscriber};

const TOPICS: &str = r#"
[topics.depth]
type = "rescue_grasp/DepthFrame/v1"
subscriber_buffer = 8
[topics.labels]
type = "rescue_grasp/LabelFrame/v1"
subscriber_buffer = 8
[topics.operator_commands]
type = "rescue_grasp/OperatorCommand/v1"
subscriber_buffer = 16
overflow = "block"
[topics.map_blocks]
type = "rescue_grasp/VoxelBlockBatch/v1"
subscriber_buffer = 64
[topics.segments]
type = "rescue_grasp/SegmentTable/v1"
history = 1
"#;

const W: usize = 320;
const H: usize = 240;
const K: Pinhole = Pinhole {
    fx: 280.0,
    fy: 280.0,
    cx: 159.5,
    cy: 119.5,
};

/// One analytic frame: millimetre depth, half-resolution labels (1 floor, 2 box), the pose.
struct Frame {
    depth_mm: Vec<u16>,
    labels: Vec<u16>,
    pose: shared_types::Pose,
}

fn frames(n: usize) -> Vec<Frame> {
    let shapes = [
        Shape::Floor {
            height: 0.0,
            half: 0.6,
        },
        Shape::Box {
            min: [0.0, -0.05, 0.0],
            max: [0.1, 0.05, 0.08],
        },
    ];
    ring([0.05, 0.0, 0.04], 0.5, 55.0, n)
        .iter()
        .map(|pose| {
            let (depth, ids) = render(&shapes, &K, W, H, pose);
            let labels = (0..(W / 2) * (H / 2))
                .map(|i| {
                    let (u, v) = (i % (W / 2), i / (W / 2));
                    ids[2 * v * W + 2 * u]
                })
                .collect();
            Frame {
                depth_mm: quantize(&depth, 0.001),
                labels,
                pose: pose.to_pose(),
            }
        })
        .collect()
}

fn label_k() -> Pinhole {
    Pinhole {
        fx: K.fx / 2.0,
        fy: K.fy / 2.0,
        cx: K.cx / 2.0,
        cy: K.cy / 2.0,
    }
}

/// The map the process should hold after the first `n` frames.
fn expected_checksum(config: &FusionConfig, frames: &[Frame], n: usize) -> u64 {
    let mut map = TsdfMap::in_memory(config.validate().unwrap(), 1 << 14).unwrap();
    for (i, f) in frames[..n].iter().enumerate() {
        let dv = DepthView {
            depth: &f.depth_mm,
            width: W,
            height: H,
            depth_scale_m: 0.001,
            intrinsics: Pinhole::from_message(&K.to_message()),
            world_from_camera: Rigid::from_pose(&f.pose).unwrap(),
            sequence: i as u64,
            stamp_ns: 1000 + i as u64,
        };
        let lv = LabelView {
            labels: &f.labels,
            width: W / 2,
            height: H / 2,
            intrinsics: Pinhole::from_message(&label_k().to_message()),
        };
        map.integrate(&dv, Some(&lv)).unwrap();
    }
    map.checksum()
}

struct Rig {
    pipeline: TestPipeline,
    config_path: PathBuf,
    config: FusionConfig,
    pool: PathBuf,
}

impl Rig {
    fn new(tag: &str) -> Self {
        let pipeline = TestPipeline::new(tag, TOPICS);
        let pool = PathBuf::from(format!("/dev/shm/{}-fusion.pool", pipeline.id));
        let config_path = pipeline.path("fusion.toml");
        let text = format!(
            "[tsdf]\nblock_capacity = 16384\n[sync]\nlabel_wait_ms = 5000\n[persistence]\npath = \"{}\"\n",
            pool.display()
        );
        std::fs::write(&config_path, &text).unwrap();
        let config: FusionConfig = transport::config::parse_toml(&text, &config_path).unwrap();
        Self {
            pipeline,
            config_path,
            config,
            pool,
        }
    }

    fn spawn(&self, start_count: u32, extra: &[&str]) -> Guard {
        let child = Command::new(env!("CARGO_BIN_EXE_fusion"))
            .arg("--config")
            .arg(&self.config_path)
            .arg("run")
            .args(extra)
            .env(transport::ENV_PIPELINE_CONFIG, &self.pipeline.config_path)
            .env(transport::ENV_PROCESS_NAME, "fusion")
            .env(transport::ENV_START_COUNT, start_count.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("spawn fusion");
        Guard(child)
    }

    /// After a crash, as the supervisor does before a restart.
    fn clean_dead(&self) {
        transport::cleanup::remove_dead_nodes(&self.pipeline.load().config.pipeline).unwrap();
    }
}

/// The fusion child; killed if the test fails before it ends it.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        // Also after a failed test: a killed child's resources, then the pool file (the test
        // pipeline removes the rest of its domain).
        if let Ok(cfg) = transport::LoadedConfig::load(&self.pipeline.config_path) {
            let _ = transport::cleanup::remove_dead_nodes(&cfg.config.pipeline);
        }
        let _ = std::fs::remove_file(&self.pool);
    }
}

struct Feeder {
    rt: Runtime,
    depth: Publisher<DepthFrame>,
    labels: Publisher<LabelFrame>,
    commands: Publisher<OperatorCommand>,
    segments: Subscriber<SegmentTable>,
    blocks: Subscriber<VoxelBlockBatch>,
    client: MapClient,
    published: usize,
}

impl Feeder {
    fn new(rig: &Rig) -> Self {
        let rt = Runtime::new(rig.pipeline.load(), "feeder").unwrap();
        let client = MapClient::new(rt.node(), &rig.pipeline.load().config).unwrap();
        Self {
            depth: rt.publisher("depth").unwrap(),
            labels: rt.publisher("labels").unwrap(),
            commands: rt.publisher("operator_commands").unwrap(),
            segments: rt.subscriber("segments").unwrap(),
            blocks: rt.subscriber("map_blocks").unwrap(),
            client,
            rt,
            published: 0,
        }
    }

    /// Publishes frame `i`: its labels first (so that the depth frame finds them), then the
    /// depth frame.
    fn publish(&mut self, i: usize, f: &Frame) {
        let stamp = 1000 + i as u64;
        let seq = self.depth.next_sequence();
        let mut l = self.labels.loan().unwrap();
        l.header.stamp_ns = stamp;
        l.header.frame_id = FrameId::truncating("camera_optical");
        l.depth_sequence = seq;
        l.world_from_camera = f.pose;
        l.intrinsics = label_k().to_message();
        l.width = (W / 2) as u32;
        l.height = (H / 2) as u32;
        l.subsample = 2;
        l.segment_count = 2;
        l.labels[..f.labels.len()].copy_from_slice(&f.labels);
        l.send().unwrap();
        let mut d = self.depth.loan().unwrap();
        d.header.stamp_ns = stamp;
        d.header.frame_id = FrameId::truncating("camera_optical");
        d.world_from_camera = f.pose;
        d.intrinsics = K.to_message();
        d.width = W as u32;
        d.height = H as u32;
        d.depth_scale_m = 0.001;
        d.reserved = 0;
        d.pixels[..f.depth_mm.len()].copy_from_slice(&f.depth_mm);
        d.send().unwrap();
        self.published += 1;
    }

    fn status(&self) -> Option<MapResponseHeader> {
        let mut pts = Vec::new();
        let req = PointsRequest {
            segment_id: 0,
            flags: WITH_CHECKSUM,
            ..Default::default()
        };
        self.client
            .points(req, Duration::from_secs(20), &mut pts)
            .ok()
    }

    /// Waits until the process reports `frames` integrated frames.
    fn wait_frames(&self, frames: u64) -> MapResponseHeader {
        wait_for(
            Duration::from_secs(60),
            &format!("{frames} integrated frames"),
            || {
                let h = self.status()?;
                assert!(h.frames_integrated <= frames, "more frames than fed: {h:?}");
                (h.frames_integrated == frames).then_some(h)
            },
        )
    }

    /// The newest segment table (waits for one).
    fn latest_segments(&self) -> Vec<SegmentInfo> {
        wait_for(Duration::from_secs(30), "a segment table", || {
            self.segments
                .receive_latest()
                .unwrap()
                .map(|s| s.entries().to_vec())
        })
    }

    /// Drains the block batches; returns (batches, blocks) and checks their bookkeeping.
    fn drain_blocks(&self) -> (usize, usize) {
        let (mut batches, mut blocks) = (0, 0);
        while let Some(b) = self.blocks.receive().unwrap() {
            assert!(b.batch_index < b.batch_count, "{b:?}");
            assert!(b.block_count as usize <= shared_types::MAX_BLOCKS_PER_BATCH);
            assert_eq!(b.voxel_size_m, 0.005);
            batches += 1;
            blocks += b.block_count as usize;
        }
        (batches, blocks)
    }
}

fn wait_exit(child: &mut Guard) -> std::process::ExitStatus {
    wait_for(
        Duration::from_secs(30),
        "the fusion process to exit",
        || child.0.try_wait().unwrap(),
    )
}

fn terminate(child: &mut Guard) {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let status = wait_exit(child);
    assert!(status.success(), "orderly exit after SIGTERM: {status:?}");
}

#[test]
fn sigkill_keeps_every_integrated_frame() {
    let rig = Rig::new("fusionkill");
    let frames = frames(6);
    let mut child = rig.spawn(1, &[]);
    let mut feeder = Feeder::new(&rig);
    // Up (its subscribers exist before its servers answer) before the first frame is sent.
    feeder.wait_frames(0);
    for (i, f) in frames[..4].iter().enumerate() {
        feeder.publish(i, f);
        feeder.wait_frames(i as u64 + 1);
    }
    let before = feeder.wait_frames(4);
    assert_eq!(
        before.label_frames, 4,
        "every frame was integrated with its labels"
    );
    assert_eq!(
        before.map_checksum,
        expected_checksum(&rig.config, &frames, 4),
        "the process integrated exactly the 4 frames"
    );
    assert!(
        rig.pool.exists(),
        "the pool lives in {}",
        rig.pool.display()
    );
    let table_before = feeder.latest_segments();
    assert!(table_before.len() >= 2, "floor and box: {table_before:?}");
    let (batches, blocks) = feeder.drain_blocks();
    assert!(
        batches >= 4 && blocks > 100,
        "{batches} batches of {blocks} blocks"
    );
    let mut pts = Vec::new();
    let seg = table_before
        .iter()
        .max_by_key(|s| s.voxel_count)
        .unwrap()
        .id;
    let h = feeder
        .client
        .points(
            PointsRequest {
                segment_id: seg,
                ..Default::default()
            },
            Duration::from_secs(20),
            &mut pts,
        )
        .unwrap();
    let points_before = pts.len();
    assert!(h.item_count as usize == points_before && points_before > 100);
    assert!(pts.iter().all(|p| p.label == seg));

    child.0.kill().unwrap(); // SIGKILL
    let status = wait_exit(&mut child);
    assert!(!status.success());
    rig.clean_dead();
    let mut child = rig.spawn(2, &[]);
    let after = feeder.wait_frames(4);
    assert_eq!(
        after.map_checksum, before.map_checksum,
        "the map after the restart is the map before the kill"
    );
    assert_eq!(after.block_count, before.block_count);
    assert_eq!(after.label_frames, 4);
    // A late joiner (a restarted planner) pages through every block: the same map.
    let mut fetched = Vec::new();
    let n = feeder
        .client
        .all_blocks(100, Duration::from_secs(20), |voxel, b| {
            assert_eq!(voxel, rig.config.tsdf.voxel_size_m);
            fetched.push(*b);
        })
        .unwrap();
    assert_eq!(n, after.block_count as usize);
    assert!(n > 100, "several pages of 100: {n}");
    assert_eq!(
        fusion::tsdf::blocks_checksum(&fetched),
        after.map_checksum,
        "the blocks service sends the map's blocks"
    );
    assert_eq!(
        feeder.latest_segments(),
        table_before,
        "the republished segment table"
    );
    let h = feeder
        .client
        .points(
            PointsRequest {
                segment_id: seg,
                ..Default::default()
            },
            Duration::from_secs(20),
            &mut pts,
        )
        .unwrap();
    assert_eq!(
        (h.item_count as usize, pts.len()),
        (points_before, points_before)
    );

    // It carries on: two more frames, then the map of all six.
    for (i, f) in frames.iter().enumerate().skip(4) {
        feeder.publish(i, f);
        feeder.wait_frames(i as u64 + 1);
    }
    let six = feeder.wait_frames(6);
    assert_eq!(six.map_checksum, expected_checksum(&rig.config, &frames, 6));
    let mut tris = Vec::new();
    let h = feeder
        .client
        .mesh(MeshRequest::default(), Duration::from_secs(20), &mut tris)
        .unwrap();
    assert!(tris.len() > 1000 && h.item_count as usize == tris.len());
    // A reset clears the map (as one committed transaction).
    let mut c = feeder.commands.loan_zeroed().unwrap();
    c.kind = OperatorCommandKind::Reset as u32;
    c.send().unwrap();
    wait_for(Duration::from_secs(20), "the reset", || {
        feeder
            .status()
            .filter(|h| h.block_count == 0 && h.frames_integrated == 0)
    });
    terminate(&mut child);
    let _ = &feeder.rt;
}

#[test]
fn crash_half_way_through_a_frame_rolls_it_back() {
    let rig = Rig::new("fusionabort");
    let frames = frames(3);
    let mut child = rig.spawn(1, &["--crash-in-frame", "3"]);
    let mut feeder = Feeder::new(&rig);
    feeder.wait_frames(0);
    for (i, f) in frames[..2].iter().enumerate() {
        feeder.publish(i, f);
        feeder.wait_frames(i as u64 + 1);
    }
    let two = feeder.wait_frames(2);
    assert_eq!(two.map_checksum, expected_checksum(&rig.config, &frames, 2));
    // Frame 3 kills the process half-way through its voxel update.
    feeder.publish(2, &frames[2]);
    let status = wait_exit(&mut child);
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(
        status.signal(),
        Some(libc_sigabrt()),
        "aborted on purpose: {status:?}"
    );
    rig.clean_dead();
    let mut child = rig.spawn(2, &[]);
    let recovered = feeder.wait_frames(2);
    assert_eq!(
        recovered.map_checksum, two.map_checksum,
        "the half-integrated frame was undone"
    );
    assert_eq!(
        recovered.block_count, two.block_count,
        "its new blocks are gone too"
    );
    // The frame again, integrated whole this time.
    feeder.publish(2, &frames[2]);
    let three = feeder.wait_frames(3);
    assert_eq!(
        three.map_checksum,
        expected_checksum(&rig.config, &frames, 3)
    );
    terminate(&mut child);
}

fn libc_sigabrt() -> i32 {
    nix::sys::signal::Signal::SIGABRT as i32
}
