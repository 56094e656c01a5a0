//! The `camera_ingest` binary as a child process in a throw-away pipeline: depth frames and
//! ground-truth labels arrive over real shared memory, follow the arm's joint states, and
//! the process stops in order on SIGTERM. Also the folder source and start-up errors.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use camera_ingest::{ArmCamera, DepthFolder, pose_from_message};
use shared_types::{DepthFrame, JointState, LabelFrame, MAX_DEPTH_PIXELS, Name};
use transport::testing::{TestPipeline, wait_for};
use transport::{Runtime, Subscriber};

const BIN: &str = env!("CARGO_BIN_EXE_camera_ingest");

const BODY: &str = r#"
[topics.depth]
type = "rescue_grasp/DepthFrame/v1"
subscriber_buffer = 8
[topics.labels_truth]
type = "rescue_grasp/LabelFrame/v1"
subscriber_buffer = 8
[topics.joint_states]
type = "rescue_grasp/JointState/v1"
subscriber_buffer = 16
"#;

/// The initial joint positions of the shipped config.
const Q0: [f64; 8] = [0.0, -0.3626, 1.2179, 0.0, 1.7551, 0.0, 0.025, 0.025];

/// The camera process, killed on drop if still running; its log is kept for messages.
struct Camera {
    child: Option<Child>,
    log: PathBuf,
}

impl Camera {
    fn start(tp: &TestPipeline, config: &Path) -> Self {
        let log = tp.path("camera_ingest.log");
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(BIN)
            .arg("--config")
            .arg(config)
            .env(transport::ENV_PIPELINE_CONFIG, &tp.config_path)
            .env(transport::ENV_PROCESS_NAME, "camera_ingest")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        Self {
            child: Some(child),
            log,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGTERM, then the exit status within 20 s.
    fn terminate(&mut self) -> std::process::ExitStatus {
        let mut child = self.child.take().unwrap();
        let ok = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "no exit after SIGTERM; log:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Camera {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn config_path(rel: &str) -> String {
    common::config_dir().join(rel).display().to_string()
}

fn next<T: shared_types::Message>(
    sub: &Subscriber<T>,
    cam: &Camera,
    what: &str,
) -> transport::Sample<T> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(s) = sub.receive().unwrap() {
            return s;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}; log:\n{}",
            cam.log()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn check_depth(f: &DepthFrame) {
    f.validate().unwrap();
    assert_eq!((f.width, f.height), (640, 480));
    assert_eq!(f.header.frame_id.as_str(), "camera_optical");
    assert_eq!(f.depth_scale_m, 0.001);
    assert_eq!(
        (
            f.intrinsics.fx,
            f.intrinsics.fy,
            f.intrinsics.cx,
            f.intrinsics.cy
        ),
        (615.0, 615.0, 319.5, 239.5)
    );
    let now = shared_types::now_ns();
    assert!(f.header.stamp_ns <= now && now - f.header.stamp_ns < 120_000_000_000);
    let valid: Vec<u16> = f.depth().iter().copied().filter(|&d| d != 0).collect();
    assert!(
        valid.len() > 640 * 480 * 8 / 10,
        "only {} valid pixels",
        valid.len()
    );
    assert!(valid.iter().all(|&d| (200..=4000).contains(&d)));
}

fn same_pose(a: &shared_types::Pose, b: &nalgebra::Isometry3<f64>) -> bool {
    let a = pose_from_message(a).unwrap();
    (a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-9
}

#[test]
fn simulated_camera_publishes_depth_and_truth_labels_and_follows_the_arm() {
    let tp = TestPipeline::new("camsim", BODY);
    let cfg = tp.path("camera_ingest.toml");
    std::fs::write(
        &cfg,
        format!(
            "source = \"sim\"\n[camera]\nrate_hz = 30.0\n[noise]\nseed = 3\n[sim]\n\
             scene = \"{}\"\nrobot = \"{}\"\ninitial_joint_positions_rad = {Q0:?}\n",
            config_path("scenes/clutter.toml"),
            config_path("robots/rescue_arm.toml"),
        ),
    )
    .unwrap();
    let rt = Runtime::new(tp.load(), "tester").unwrap();
    let depth = rt.subscriber::<DepthFrame>("depth").unwrap();
    let labels = rt.subscriber::<LabelFrame>("labels_truth").unwrap();
    let joints = rt.publisher::<JointState>("joint_states").unwrap();
    let mut cam = Camera::start(&tp, &cfg);

    let scene_base = camera_ingest::Scene::load(&common::config_dir().join("scenes/clutter.toml"))
        .unwrap()
        .world_from_base;
    let mut arm = ArmCamera::load(
        &common::config_dir().join("robots/rescue_arm.toml"),
        &[],
        scene_base,
        Some(&Q0),
    )
    .unwrap();
    let pose0 = arm.world_from_camera().unwrap();

    // Frames with increasing sequences, valid content, and the pose of the initial joints.
    let mut depth_seqs = Vec::new();
    let mut stamps = Vec::new();
    let mut by_seq = std::collections::HashMap::new();
    while depth_seqs.len() < 5 {
        let f = next(&depth, &cam, "depth frames");
        check_depth(&f);
        assert!(
            same_pose(&f.world_from_camera, &pose0),
            "{:?}",
            f.world_from_camera
        );
        depth_seqs.push(f.header.sequence);
        stamps.push(f.header.stamp_ns);
        by_seq.insert(f.header.sequence, (f.header.stamp_ns, f.depth().to_vec()));
    }
    assert!(depth_seqs.windows(2).all(|w| w[1] > w[0]), "{depth_seqs:?}");
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "{stamps:?}");

    // A ground-truth label frame belonging to one of the received depth frames.
    let lf = wait_for(
        Duration::from_secs(60),
        "a matching labels_truth frame",
        || {
            let l = next(&labels, &cam, "label frames");
            by_seq.contains_key(&l.depth_sequence).then_some(l)
        },
    );
    let (stamp, depth_px) = &by_seq[&lf.depth_sequence];
    assert_eq!(lf.header.stamp_ns, *stamp);
    assert_eq!(lf.header.frame_id.as_str(), "camera_optical");
    assert_eq!(
        (lf.width, lf.height, lf.subsample, lf.segment_count),
        (640, 480, 1, 9)
    );
    assert!(same_pose(&lf.world_from_camera, &pose0));
    assert_eq!(lf.intrinsics.fx, 615.0);
    let img = lf.label_image();
    assert!(
        img.iter().all(|&l| (1..=9).contains(&l)),
        "the ground fills the background"
    );
    let mut seen: Vec<u16> = img.to_vec();
    seen.sort_unstable();
    seen.dedup();
    assert_eq!(
        seen,
        (1..=9).collect::<Vec<u16>>(),
        "every instance is in view"
    );
    // The depth image's invalid pixels (shadows, dropouts) lie on labelled surfaces.
    let invalid = depth_px.iter().filter(|&&d| d == 0).count();
    assert!(invalid > 0 && invalid < 640 * 480 / 5, "{invalid}");
    drop(lf);

    // The arm moves: the next frames come from the new forward kinematics.
    let mut q1 = Q0;
    q1[0] = 0.25; // shoulder yaw
    q1[4] -= 0.2; // wrist pitch
    arm.set_joint_positions(&q1).unwrap();
    let pose1 = arm.world_from_camera().unwrap();
    let names = arm
        .robot()
        .joint_names()
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>();
    let send_joints = || {
        joints
            .publish_with(|js| {
                js.header.stamp_ns = shared_types::now_ns();
                // Named, in reverse order: the camera must map by name.
                js.joint_count = names.len() as u32;
                for (i, k) in (0..names.len()).rev().enumerate() {
                    js.names[i] = Name::new(&names[k]).unwrap();
                    js.position[i] = q1[k];
                }
            })
            .unwrap();
    };
    let moved = wait_for(
        Duration::from_secs(60),
        "a frame at the new arm pose",
        || {
            send_joints();
            std::thread::sleep(Duration::from_millis(20));
            let mut found = None;
            while let Some(f) = depth.receive().unwrap() {
                if same_pose(&f.world_from_camera, &pose1) {
                    found = Some(f.header.sequence);
                }
            }
            found
        },
    );
    assert!(moved > *depth_seqs.last().unwrap());

    let status = cam.terminate();
    assert!(status.success(), "exit {status:?}; log:\n{}", cam.log());
    assert!(cam.log().contains("terminated in order"), "{}", cam.log());
}

#[test]
fn folder_source_replays_the_osd_images_in_a_loop() {
    let data = common::shared_data().join("osd/png");
    let tp = TestPipeline::new("camfiles", BODY);
    let cfg = tp.path("camera_ingest.toml");
    std::fs::write(
        &cfg,
        format!(
            "source = \"files\"\n[files]\ndir = \"{}\"\ndepth_pattern = \"*_depth_mm.png\"\n\
             intrinsics_file = \"../summary.json\"\nrate_hz = 40.0\nloop = true\n",
            data.display()
        ),
    )
    .unwrap();
    let rt = Runtime::new(tp.load(), "tester").unwrap();
    let depth = rt.subscriber::<DepthFrame>("depth").unwrap();
    let mut cam = Camera::start(&tp, &cfg);
    let folder = DepthFolder::open(&camera_ingest::FolderSpec {
        intrinsics_file: Some("../summary.json".into()),
        ..camera_ingest::FolderSpec::new(&data, "*_depth_mm.png")
    })
    .unwrap();
    let mut expected = vec![0u16; MAX_DEPTH_PIXELS];
    let mut seqs = Vec::new();
    while seqs.len() < 12 {
        let f = next(&depth, &cam, "replayed frames");
        f.validate().unwrap();
        let index = (f.header.sequence % 10) as usize;
        let info = folder.read_depth_into(index, &mut expected).unwrap();
        assert_eq!((f.width, f.height), (info.width, info.height));
        assert_eq!(f.intrinsics.fx, 525.0);
        assert!(
            f.depth() == &expected[..640 * 480],
            "frame {} differs from {}",
            f.header.sequence,
            info.name
        );
        assert!(same_pose(
            &f.world_from_camera,
            &nalgebra::Isometry3::identity()
        ));
        seqs.push(f.header.sequence);
    }
    assert!(seqs.windows(2).all(|w| w[1] > w[0]));
    assert!(
        *seqs.last().unwrap() >= 11,
        "looped past the 10 frames: {seqs:?}"
    );
    let status = cam.terminate();
    assert!(status.success(), "exit {status:?}; log:\n{}", cam.log());
}

/// Runs the binary to completion with `args`, returning (success, stderr).
fn run_cli(args: &[&str]) -> (bool, String) {
    let out = Command::new(BIN)
        .args(args)
        .env_remove(transport::ENV_PIPELINE_CONFIG)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn start_up_errors_name_the_file_key_and_line() {
    let dir = common::temp_dir("cli");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let p = write("a.toml", "source = \"sim\"\n[camera]\nrate_hz = 0.0\n");
    let (ok, err) = run_cli(&["--config", &p, "run"]);
    assert!(!ok);
    assert!(
        err.contains(&format!(
            "{p}: key `camera.rate_hz`: expected a rate in (0, 1000] Hz, found 0 (line 3)"
        )),
        "{err}"
    );

    let p = write("b.toml", "[camera]\nwidht = 640\n");
    let (ok, err) = run_cli(&["--config", &p, "run"]);
    assert!(!ok);
    assert!(
        err.contains(&format!("{p}: key `camera.widht`: unknown field `widht`"))
            && err.contains("(line 2)"),
        "{err}"
    );

    let scene = write(
        "bad_scene.toml",
        "[[objects]]\nname = \"x\"\nshape = \"box\"\nsize_m = [1, 2]\n",
    );
    let p = write(
        "c.toml",
        &format!(
            "[sim]\nscene = \"{scene}\"\ncamera_pose = \"fixed\"\nfixed_world_from_camera = {{ position_m = [0, 0, 1] }}\n"
        ),
    );
    let (ok, err) = run_cli(&["--config", &p, "run"]);
    assert!(!ok);
    assert!(
        err.contains(&format!(
            "{scene}: key `objects[0].size_m`: invalid length 2"
        )) && err.contains("(line 4)"),
        "{err}"
    );

    let p = write(
        "d.toml",
        "source = \"files\"\n[files]\ndir = \"nowhere\"\nintrinsics = { fx = 1.0, fy = 1.0, cx = 0.0, cy = 0.0 }\n",
    );
    let (ok, err) = run_cli(&["--config", &p, "run"]);
    assert!(!ok);
    assert!(
        err.contains("key `files`: cannot open the folder") && err.contains("nowhere"),
        "{err}"
    );

    let (ok, err) = run_cli(&["--config", &dir.join("missing.toml").display().to_string()]);
    assert!(
        !ok && err.contains("missing.toml: cannot read the camera ingest config"),
        "{err}"
    );
}

#[test]
fn render_subcommand_writes_16_bit_pngs() {
    let dir = common::temp_dir("render");
    let out = dir.join("depth.png");
    let labels = dir.join("labels.png");
    let preview = dir.join("preview.png");
    let config = config_path("camera_ingest.toml");
    let o = Command::new(BIN)
        .args(["--config", &config, "render", "--out"])
        .arg(&out)
        .arg("--labels")
        .arg(&labels)
        .arg("--preview")
        .arg(&preview)
        .arg("--no-noise")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["labels"]["1"], "ground");
    assert_eq!(summary["valid_pixels"], 640 * 480);
    let (w, h, depth) = camera_ingest::png_io::read_depth_png(&out).unwrap();
    assert_eq!((w, h), (640, 480));
    assert!(depth.iter().all(|&d| (200..=4000).contains(&d)));
    let (_, _, l) = camera_ingest::png_io::read_depth_png(&labels).unwrap();
    assert!(l.iter().all(|&v| (1..=9).contains(&v)));
    assert!(preview.exists());
    // An explicit pose: straight down from 0.5 m over bare (bumpy) ground beyond the clutter.
    let o = Command::new(BIN)
        .args([
            "--config",
            &config,
            "render",
            "--pose",
            "1.3,-0.65,0.5,180,0,0",
            "--no-noise",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, _, depth) = camera_ingest::png_io::read_depth_png(&out).unwrap();
    assert!(depth.iter().all(|&d| d != 0));
    let mean = depth.iter().map(|&d| f64::from(d)).sum::<f64>() / depth.len() as f64;
    assert!((mean - 500.0).abs() < 25.0, "{mean}");
}
