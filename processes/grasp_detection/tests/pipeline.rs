//! The grasp_detection process in a pipeline with the real fusion process: simulated views of
//! the clutter scene (ground-truth labels) are fused, the operator selects the pipe's map
//! segment, and the process must publish ranked, valid grasps on the pipe.
//!
//! Checks on what it publishes, independently of the process's own code paths: every grasp
//! lies on the selected object, the ranking is by `Q_grasp` and every term is consistent with
//! Eq. 8, the published IK solution reaches the published grasp pose (FK), and an unknown
//! segment yields an empty answer instead of a crash.

use std::path::{Path, PathBuf};
use std::time::Duration;

use camera_ingest::{CameraModel, NoiseConfig, Scene, SensorConfig, SimCamera, look_at};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use shared_types::{
    CameraIntrinsics, DepthFrame, FrameId, GraspCandidates, LabelFrame, OperatorCommand,
    OperatorCommandKind, SegmentTable,
};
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
[topics.joint_states]
type = "rescue_grasp/JointState/v1"
[topics.grasp_candidates]
type = "rescue_grasp/GraspCandidates/v1"
subscriber_buffer = 4
"#;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn half(k: &CameraIntrinsics) -> CameraIntrinsics {
    CameraIntrinsics {
        fx: k.fx / 2.0,
        fy: k.fy / 2.0,
        cx: k.cx / 2.0,
        cy: k.cy / 2.0,
    }
}

fn iso(p: &shared_types::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.translation_m;
    let [qx, qy, qz, qw] = p.rotation_xyzw;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
    )
}

struct Feeder {
    _rt: Runtime,
    depth: Publisher<DepthFrame>,
    labels: Publisher<LabelFrame>,
    commands: Publisher<OperatorCommand>,
    segments: Subscriber<SegmentTable>,
    grasps: Subscriber<GraspCandidates>,
}

impl Feeder {
    fn select(&self, segment_id: u32, id: u64) {
        self.commands
            .publish_with(|c| {
                c.header.stamp_ns = shared_types::now_ns();
                c.command_id = id;
                c.kind = OperatorCommandKind::SelectSegment as u32;
                c.segment_id = segment_id;
            })
            .unwrap();
    }

    fn answer(&self, segment_id: u32) -> GraspCandidates {
        wait_for(
            Duration::from_secs(120),
            &format!("grasps for segment {segment_id}"),
            || {
                while let Some(s) = self.grasps.receive().unwrap() {
                    if s.segment_id == segment_id {
                        return Some(*s.payload());
                    }
                }
                None
            },
        )
    }
}

#[test]
fn selected_segment_gets_ranked_valid_grasps_on_the_object() {
    let pipeline = TestPipeline::new("graspproc", TOPICS);
    let fusion_cfg = pipeline.path("fusion.toml");
    std::fs::write(
        &fusion_cfg,
        "[tsdf]\nblock_capacity = 16384\npreallocate_blocks = 0\n[sync]\nlabel_wait_ms = 5000\n[persistence]\nmode = \"memory\"\n",
    )
    .unwrap();
    let fusion_exe = transport::testing::workspace_binary("fusion", "fusion");
    let _fusion = pipeline.spawn(
        "fusion",
        &fusion_exe,
        &["--config", fusion_cfg.to_str().unwrap(), "run"],
        &repo(),
    );
    // The shipped config, with fewer samples and no validation time budget: a debug build on
    // a loaded machine is 50x slower than the release build the budget is made for.
    let grasp_cfg = pipeline.path("grasp_detection.toml");
    let shipped = std::fs::read_to_string(repo().join("config/grasp_detection.toml")).unwrap();
    let mut cfg: toml::Table = toml::from_str(&shipped).unwrap();
    let section = |cfg: &mut toml::Table, name: &str| -> toml::Table {
        cfg.remove(name)
            .and_then(|v| v.as_table().cloned())
            .unwrap_or_default()
    };
    let mut detect = section(&mut cfg, "detect");
    detect.insert("num_samples".into(), 150.into());
    cfg.insert("detect".into(), detect.into());
    let mut validation = section(&mut cfg, "validation");
    validation.insert("budget_ms".into(), 600_000.into());
    cfg.insert("validation".into(), validation.into());
    std::fs::write(&grasp_cfg, toml::to_string(&cfg).unwrap()).unwrap();
    let _grasp = pipeline.spawn(
        "grasp_detection",
        Path::new(env!("CARGO_BIN_EXE_grasp_detection")),
        &["--config", grasp_cfg.to_str().unwrap(), "run"],
        &repo(),
    );
    let rt = Runtime::new(pipeline.load(), "feeder").unwrap();
    let f = Feeder {
        depth: rt.publisher("depth").unwrap(),
        labels: rt.publisher("labels").unwrap(),
        commands: rt.publisher("operator_commands").unwrap(),
        segments: rt.subscriber("segments").unwrap(),
        grasps: rt.subscriber("grasp_candidates").unwrap(),
        _rt: rt,
    };

    // Views around the pipe, ground-truth labels (the segmentation is tested on its
    // own; here the question is what grasp detection does with a segment).
    let scene = Scene::load(&repo().join("config/scenes/clutter.toml")).unwrap();
    assert!(
        scene.instances.iter().any(|o| o.name == "pipe"),
        "the clutter scene has the pipe"
    );
    // The pipe: radius 45 mm, 500 mm long, its axis in the ground plane at 10 deg yaw from y.
    let pipe_center = Point3::new(0.60, 0.0, 0.0808);
    let camera = CameraModel::D435_SIM_640X480;
    let mut sim = SimCamera::new(
        &scene,
        camera,
        NoiseConfig::disabled(),
        SensorConfig::default(),
    )
    .unwrap();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut depth = vec![0u16; w * h];
    let mut truth = vec![0u16; w * h];
    let views = 6;
    for i in 0..views {
        let az = i as f64 / views as f64 * std::f64::consts::TAU;
        let el = 55f64.to_radians();
        let eye =
            pipe_center + Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * 0.55;
        let pose = look_at(&eye, &pipe_center, &Vector3::z()).unwrap();
        sim.capture(&pose, i as u64, &mut depth, &mut truth)
            .unwrap();
        let msg_pose = camera_ingest::pose_to_message(&pose);
        let seq = f.depth.next_sequence();
        let mut l = f.labels.loan().unwrap();
        l.header.stamp_ns = 1000 + i as u64;
        l.header.frame_id = FrameId::truncating("camera_optical");
        l.depth_sequence = seq;
        l.world_from_camera = msg_pose;
        l.intrinsics = half(&camera.intrinsics());
        l.width = (w / 2) as u32;
        l.height = (h / 2) as u32;
        l.subsample = 2;
        l.segment_count = scene.instances.len() as u32;
        for v in 0..h / 2 {
            for u in 0..w / 2 {
                l.labels[v * (w / 2) + u] = truth[2 * v * w + 2 * u];
            }
        }
        l.send().unwrap();
        let mut d = f.depth.loan().unwrap();
        d.header.stamp_ns = 1000 + i as u64;
        d.header.frame_id = FrameId::truncating("camera_optical");
        d.world_from_camera = msg_pose;
        d.intrinsics = camera.intrinsics();
        d.width = w as u32;
        d.height = h as u32;
        d.depth_scale_m = 0.001;
        d.reserved = 0;
        d.pixels[..w * h].copy_from_slice(&depth);
        d.send().unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }

    // The map segment of the block: the one whose centroid is nearest the block's centre,
    // once every view is in.
    let segment = wait_for(Duration::from_secs(120), "the pipe's segment", || {
        let table = f.segments.receive_latest().unwrap()?;
        if table.header.sequence < views as u64 {
            return None;
        }
        table
            .entries()
            .iter()
            .filter(|s| s.voxel_count > 100)
            .min_by(|a, b| {
                let d = |s: &shared_types::SegmentInfo| {
                    (Point3::from(s.centroid_m.map(f64::from)) - pipe_center).norm()
                };
                d(a).total_cmp(&d(b))
            })
            .copied()
            .filter(|s| (Point3::from(s.centroid_m.map(f64::from)) - pipe_center).norm() < 0.06)
    });

    f.select(segment.id, 1);
    let answer = f.answer(segment.id);
    let ranked = answer.ranked();
    assert!(
        !ranked.is_empty(),
        "no valid grasp on the block: {} sampled, rejected ik {} collision {} limits {}",
        answer.sampled,
        answer.rejected_ik,
        answer.rejected_collision,
        answer.rejected_limits
    );
    // Each candidate is validated in both wrist turns about its approach.
    assert!(2 * answer.sampled as usize >= ranked.len());
    assert_eq!(answer.header.frame_id.as_str(), "base_link");

    let cfg_path = repo().join("config/robots/rescue_arm.toml");
    let (robot, cfg) = robot_model::load_robot_config(&cfg_path, &[]).unwrap();
    let weights = grasp_detection::ranking::RankingWeights::default();
    // The pipe's axis in the base frame (the base is at the world origin in this scene).
    let axis = UnitQuaternion::from_euler_angles((-84.87f64).to_radians(), 0.0, 10f64.to_radians())
        * Vector3::z();
    for (i, g) in ranked.iter().enumerate() {
        assert_eq!(g.rank as usize, i);
        if i > 0 {
            assert!(ranked[i - 1].q_grasp >= g.q_grasp, "ranking order at {i}");
        }
        let want =
            g.q_sing * (g.q_gpd - weights.lambda_com * g.q_com - weights.lambda_lim * g.q_lim);
        assert!((want - g.q_grasp).abs() < 1e-9, "Eq. 8 at rank {i}");
        assert!((0.0..=1.0).contains(&g.q_gpd));
        // On the object: the grasp centre within the pipe's outer radius of its axis (plus
        // the half finger length the TCP may sit off the surface) and along its length.
        let grasp = iso(&g.base_from_grasp);
        let d = grasp.translation.vector - pipe_center.coords;
        let along = d.dot(&axis);
        let radial = (d - axis * along).norm();
        assert!(
            along.abs() < 0.26 && radial < 0.045 + 0.03,
            "grasp {i} at {} is not on the pipe (along {along:.3}, radial {radial:.3})",
            grasp.translation.vector
        );
        // The published IK solution reaches the published pose.
        let n = g.joint_count as usize;
        assert_eq!(n, robot.dof());
        let tcp = robot
            .link_pose(&g.ik_grasp[..n], &cfg.tcp.parent_link)
            .unwrap()
            * cfg.tcp.isometry();
        assert!(
            (tcp.translation.vector - grasp.translation.vector).norm() < 2e-3,
            "IK of grasp {i} misses its pose"
        );
        assert!(tcp.rotation.angle_to(&grasp.rotation) < 0.02);
        let approach = Vector3::from(g.approach);
        assert!((grasp.rotation * Vector3::z() - approach).norm() < 1e-6);
        assert!(robot.within_limits(&g.ik_grasp[..n]).unwrap());
    }

    // An unknown segment: an empty answer, and the process keeps serving.
    f.select(60_000, 2);
    let none = f.answer(60_000);
    assert_eq!(none.candidate_count, 0);
    f.select(segment.id, 3);
    assert!(f.answer(segment.id).candidate_count > 0);
}
