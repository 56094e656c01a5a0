//! `camera_ingest`: the camera process of the rescue-grasp pipeline.
//!
//! Thin wiring of the `camera_ingest` library to the transport runtime and the config file:
//! `run` (the default) publishes depth frames on `depth` (and ground-truth labels on
//! `labels_truth` for the simulated camera); `render` writes one simulated frame to PNGs.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use camera_ingest::config::{CameraPoseSource, IngestConfig, SourceKind};
use camera_ingest::{
    ArmCamera, CameraModel, DepthFolder, NoiseConfig, Scene, SimCamera, look_at, png_io,
    pose_to_message,
};
use clap::{Args, Parser, Subcommand};
use nalgebra::{Isometry3, Point3, Vector3};
use shared_types::{DepthFrame, FrameId, HealthState, JointState, LabelFrame};
use transport::{Flow, Runtime};

const ABOUT: &str = "Camera ingest of rescue-grasp: publishes depth frames from a simulated \
D435-class wrist camera (scene file + arm kinematics) or from a folder of depth PNGs.";

const LONG_ABOUT: &str = "Camera ingest of rescue-grasp: publishes depth frames from a simulated \
D435-class wrist camera (scene file + arm kinematics) or from a folder of depth PNGs.

Without a subcommand it runs as a pipeline process: it joins the pipeline named by \
RG_PIPELINE_CONFIG (default config/pipeline.toml) as RG_PROCESS_NAME (default camera_ingest) \
and publishes DepthFrame on topic `depth` and, for the simulated camera, the ground-truth \
LabelFrame on `labels_truth`; it follows the arm on `joint_states`.

`render` writes one simulated frame as 16-bit PNGs (depth in units of depth_scale_m, labels \
as instance ids) plus optional 8-bit previews, e.g.:

  camera_ingest render --scene config/scenes/clutter.toml --out depth.png \\
      --labels labels.png --preview depth_preview.png";

#[derive(Parser, Debug)]
#[command(version, about = ABOUT, long_about = LONG_ABOUT)]
struct Cli {
    /// The camera ingest config (TOML). Default: camera_ingest.toml next to the pipeline file
    /// named by RG_PIPELINE_CONFIG, else config/camera_ingest.toml.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run as a pipeline process (the default).
    Run,
    /// Render one simulated frame offline into 16-bit PNGs.
    Render(Box<RenderArgs>),
}

#[derive(Args, Debug)]
struct RenderArgs {
    /// Scene file; default: `sim.scene` of the config.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Output depth PNG (16-bit, units of camera.depth_scale_m, 0 = no measurement).
    #[arg(long)]
    out: PathBuf,
    /// Output label PNG (16-bit instance ids, 0 = nothing).
    #[arg(long)]
    labels: Option<PathBuf>,
    /// 8-bit preview of the depth image (near bright, far dark, invalid dark red).
    #[arg(long)]
    preview: Option<PathBuf>,
    /// 8-bit shaded relief of the depth image (normals lit from the camera; shows bumps).
    #[arg(long)]
    shaded: Option<PathBuf>,
    /// 8-bit colour preview of the labels.
    #[arg(long)]
    labels_preview: Option<PathBuf>,
    /// Camera pose world_from_camera as "x,y,z,roll,pitch,yaw" (m, degrees) of the optical
    /// frame (x right, y down, z forward). Default: the config's camera pose (forward
    /// kinematics at sim.initial_joint_positions_rad, or sim.fixed_world_from_camera).
    #[arg(long, allow_hyphen_values = true, conflicts_with_all = ["eye", "joints"])]
    pose: Option<String>,
    /// Camera position "x,y,z" (m, world), with --target.
    #[arg(
        long,
        allow_hyphen_values = true,
        requires = "target",
        conflicts_with = "joints"
    )]
    eye: Option<String>,
    /// Point the camera looks at, "x,y,z" (m, world), with --eye.
    #[arg(long, allow_hyphen_values = true, requires = "eye")]
    target: Option<String>,
    /// Joint positions "q1,q2,..." (rad) for the arm's forward kinematics.
    #[arg(long, allow_hyphen_values = true)]
    joints: Option<String>,
    /// Render the ideal sensor (no noise).
    #[arg(long)]
    no_noise: bool,
    /// Frame index (selects the noise stream).
    #[arg(long, default_value_t = 0)]
    frame: u64,
}

fn main() -> anyhow::Result<()> {
    transport::init_logging();
    let cli = Cli::parse();
    let config_path = cli.config.clone().unwrap_or_else(default_config_path);
    let loaded = load_config(&config_path)?;
    match cli.command.unwrap_or(Command::Run) {
        Command::Run => run(&loaded),
        Command::Render(args) => render(&loaded, &args),
    }
}

fn default_config_path() -> PathBuf {
    std::env::var_os(transport::ENV_PIPELINE_CONFIG)
        .map(PathBuf::from)
        .and_then(|p| p.parent().map(|d| d.join("camera_ingest.toml")))
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from("config/camera_ingest.toml"))
}

/// The config and the folder its relative paths start from.
struct Loaded {
    config: IngestConfig,
    path: PathBuf,
    base: PathBuf,
}

fn load_config(path: &Path) -> anyhow::Result<Loaded> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the camera ingest config", path.display()))?;
    let config: IngestConfig = transport::config::parse_toml(&text, path)?;
    if let Err((key, message)) = config.validate() {
        let line = camera_ingest::toml_key_line(&text, &key)
            .map(|l| format!(" (line {l})"))
            .unwrap_or_default();
        bail!("{}: key `{key}`: {message}{line}", path.display());
    }
    Ok(Loaded {
        config,
        path: path.to_path_buf(),
        base: path.parent().unwrap_or(Path::new(".")).to_path_buf(),
    })
}

/// Where the simulated camera is: the arm's forward kinematics or a fixed pose.
enum CameraPose {
    Arm(Box<ArmCamera>),
    Fixed(Isometry3<f64>),
}

impl CameraPose {
    fn new(l: &Loaded, scene: &Scene) -> anyhow::Result<Self> {
        let sim = &l.config.sim;
        Ok(match sim.camera_pose {
            CameraPoseSource::Fixed => {
                let pose = sim
                    .fixed_world_from_camera
                    .as_ref()
                    .context("sim.fixed_world_from_camera is required")?;
                tracing::info!("camera pose: fixed (sim.fixed_world_from_camera)");
                CameraPose::Fixed(pose.isometry())
            }
            CameraPoseSource::ForwardKinematics => {
                let robot_path = l.base.join(&sim.robot);
                let packages: Vec<(String, PathBuf)> = sim
                    .package_paths
                    .iter()
                    .map(|(k, v)| (k.clone(), l.base.join(v)))
                    .collect();
                let world_from_base = sim
                    .world_from_base
                    .map(|p| p.isometry())
                    .unwrap_or(scene.world_from_base);
                let initial = (!sim.initial_joint_positions_rad.is_empty())
                    .then_some(sim.initial_joint_positions_rad.as_slice());
                let arm = ArmCamera::load(&robot_path, &packages, world_from_base, initial)
                    .with_context(|| {
                        format!(
                            "{}: key `sim.robot`: cannot set up the arm kinematics",
                            l.path.display()
                        )
                    })?;
                tracing::info!(
                    robot = arm.robot().name(),
                    joints = ?arm.robot().joint_names(),
                    q = ?arm.joint_positions(),
                    "camera pose: forward kinematics"
                );
                CameraPose::Arm(Box::new(arm))
            }
        })
    }

    fn world_from_camera(&self) -> anyhow::Result<Isometry3<f64>> {
        match self {
            CameraPose::Arm(arm) => Ok(arm.world_from_camera()?),
            CameraPose::Fixed(p) => Ok(*p),
        }
    }
}

fn load_scene(l: &Loaded, path: Option<&Path>) -> anyhow::Result<Scene> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => l.base.join(&l.config.sim.scene),
    };
    let scene = Scene::load(&path)?;
    tracing::info!(
        scene = %path.display(),
        instances = scene.instances.len(),
        primitives = scene.primitives.len(),
        "scene loaded"
    );
    Ok(scene)
}

fn sim_camera(l: &Loaded, scene: &Scene, noise: NoiseConfig) -> anyhow::Result<SimCamera> {
    let c = &l.config.camera;
    SimCamera::new(scene, c.model(), noise, c.sensor())
        .with_context(|| format!("{}: cannot set up the simulated camera", l.path.display()))
}

fn run(l: &Loaded) -> anyhow::Result<()> {
    // Everything that can fail on bad input is set up before joining the pipeline.
    match l.config.source {
        SourceKind::Sim => {
            let sim = SimSource::new(l)?;
            let rt = Runtime::from_env("camera_ingest").context("joining the pipeline")?;
            run_sim(&rt, l, sim)?;
        }
        SourceKind::Files => {
            let files = FilesSource::new(l)?;
            let rt = Runtime::from_env("camera_ingest").context("joining the pipeline")?;
            run_files(&rt, l, files)?;
        }
    }
    tracing::info!("terminated in order");
    Ok(())
}

/// The simulated camera, ready to capture.
struct SimSource {
    scene: Scene,
    camera: SimCamera,
    pose: CameraPose,
}

impl SimSource {
    fn new(l: &Loaded) -> anyhow::Result<Self> {
        let scene = load_scene(l, None)?;
        let camera = sim_camera(l, &scene, l.config.noise.clone())?;
        let pose = CameraPose::new(l, &scene)?;
        Ok(Self {
            scene,
            camera,
            pose,
        })
    }
}

fn run_sim(rt: &Runtime, l: &Loaded, src: SimSource) -> anyhow::Result<()> {
    let SimSource {
        scene,
        camera: mut sim,
        mut pose,
    } = src;
    let cam = *sim.camera();
    let cfg = &l.config;
    let frame_id = FrameId::new(&cfg.camera.frame_id).context("camera.frame_id")?;
    let depth_out = rt
        .publisher::<DepthFrame>("depth")
        .context("creating the depth publisher")?;
    let labels_out = cfg
        .sim
        .publish_labels
        .then(|| rt.publisher::<LabelFrame>("labels_truth"))
        .transpose()
        .context("creating the labels_truth publisher")?;
    let joints = match pose {
        CameraPose::Arm(_) => Some(
            rt.subscriber::<JointState>("joint_states")
                .context("subscribing to joint_states")?,
        ),
        CameraPose::Fixed(_) => None,
    };
    // Labels go to a heap buffer when they are not published.
    let mut label_scratch = vec![0u16; cam.pixel_count()];
    let period = Duration::from_secs_f64(1.0 / cfg.camera.rate_hz);
    let instance_count = scene.instances.len() as u32;
    let mut frame_index = 0u64;
    let inputs: Vec<&dyn transport::Input> =
        joints.iter().map(|j| j as &dyn transport::Input).collect();
    tracing::info!(
        rate_hz = cfg.camera.rate_hz,
        width = cam.width,
        height = cam.height,
        noise = cfg.noise.enabled,
        "publishing simulated depth frames"
    );
    rt.run(&inputs, Some(period), |rt, wake| {
        if wake.input(0)
            && let (Some(sub), CameraPose::Arm(arm)) = (&joints, &mut pose)
            && let Some(js) = sub.receive_latest()?
        {
            match arm.set_joint_state(&js) {
                Ok(()) if rt.state() == HealthState::Degraded => {
                    rt.set_state(HealthState::Running, "")
                }
                Ok(()) => {}
                Err(e) => {
                    // The camera stays at the last good pose; the supervisor sees why.
                    rt.count_error();
                    rt.set_state(HealthState::Degraded, &format!("joint state ignored: {e}"));
                }
            }
        }
        if !wake.tick {
            return Ok(Flow::Continue);
        }
        let world_from_camera = pose.world_from_camera()?;
        let stamp_ns = shared_types::now_ns();
        let mut depth = depth_out.loan()?;
        let mut labels = labels_out.as_ref().map(|p| p.loan()).transpose()?;
        {
            let f: &mut DepthFrame = &mut depth;
            f.width = cam.width;
            f.height = cam.height;
            let label_buf: &mut [u16] = match labels.as_mut() {
                Some(lf) => {
                    lf.width = cam.width;
                    lf.height = cam.height;
                    let n = cam.pixel_count();
                    &mut lf.labels[..n]
                }
                None => &mut label_scratch,
            };
            let stats = sim.capture(&world_from_camera, frame_index, f.depth_mut(), label_buf)?;
            if cfg.sim.labels_mask_invalid_depth {
                camera_ingest::mask_labels_by_depth(label_buf, f.depth());
            }
            tracing::trace!(?stats, frame_index, "captured");
            f.header.stamp_ns = stamp_ns;
            f.header.frame_id = frame_id;
            f.world_from_camera = pose_to_message(&world_from_camera);
            f.intrinsics = cam.intrinsics();
            f.depth_scale_m = cfg.camera.depth_scale_m as f32;
            f.reserved = 0;
        }
        let seq = depth.send()?;
        if let Some(mut lf) = labels {
            lf.header.stamp_ns = stamp_ns;
            lf.header.frame_id = frame_id;
            lf.depth_sequence = seq;
            lf.world_from_camera = pose_to_message(&world_from_camera);
            lf.intrinsics = cam.intrinsics();
            lf.subsample = 1;
            lf.segment_count = instance_count;
            lf.send()?;
        }
        frame_index += 1;
        Ok::<_, anyhow::Error>(Flow::Continue)
    })?;
    Ok(())
}

/// The folder source, opened and checked.
struct FilesSource {
    folder: DepthFolder,
    dir: PathBuf,
    fallback_pose: Isometry3<f64>,
}

impl FilesSource {
    fn new(l: &Loaded) -> anyhow::Result<Self> {
        let files = l
            .config
            .files
            .as_ref()
            .context("source = \"files\" needs a [files] section")?;
        let spec = files.folder_spec(&l.base);
        let folder = DepthFolder::open(&spec).with_context(|| {
            format!("{}: key `files`: cannot open the folder", l.path.display())
        })?;
        let fallback_pose = files
            .world_from_camera
            .map(|p| p.isometry())
            .unwrap_or_else(Isometry3::identity);
        Ok(Self {
            folder,
            dir: spec.dir,
            fallback_pose,
        })
    }
}

fn run_files(rt: &Runtime, l: &Loaded, src: FilesSource) -> anyhow::Result<()> {
    let files = l.config.files.as_ref().context("[files] section")?;
    let FilesSource {
        folder,
        dir,
        fallback_pose,
    } = src;
    let frame_id = FrameId::new(&l.config.camera.frame_id).context("camera.frame_id")?;
    let out = rt
        .publisher::<DepthFrame>("depth")
        .context("creating the depth publisher")?;
    tracing::info!(
        dir = %dir.display(),
        frames = folder.len(),
        rate_hz = files.rate_hz,
        looping = files.looping,
        "publishing depth frames from files"
    );
    let period = Duration::from_secs_f64(1.0 / files.rate_hz);
    let mut index = 0usize;
    let mut finished = false;
    rt.run(&[], Some(period), |rt, _wake| {
        if index >= folder.len() {
            if files.looping {
                index = 0;
            } else {
                if !finished {
                    finished = true;
                    tracing::info!("all {} frames published; idle", folder.len());
                    rt.set_state(HealthState::Running, "all frames published");
                }
                return Ok(Flow::Continue);
            }
        }
        let stamp_ns = shared_types::now_ns();
        let mut loan = out.loan()?;
        let frame = match folder.read_depth_into(index, &mut loan.pixels) {
            Ok(frame) => frame,
            Err(e) => {
                // The folder was checked at start; a frame that went bad since is skipped.
                rt.count_error();
                rt.set_state(HealthState::Degraded, &e.to_string());
                index += 1;
                return Ok(Flow::Continue);
            }
        };
        loan.header.stamp_ns = stamp_ns;
        loan.header.frame_id = frame_id;
        loan.width = frame.width;
        loan.height = frame.height;
        loan.intrinsics = frame.intrinsics;
        loan.world_from_camera = pose_to_message(&frame.world_from_camera.unwrap_or(fallback_pose));
        loan.depth_scale_m = folder.depth_scale_m() as f32;
        loan.reserved = 0;
        loan.send()?;
        index += 1;
        Ok::<_, anyhow::Error>(Flow::Continue)
    })?;
    Ok(())
}

fn parse_numbers(what: &str, text: &str, n: Option<usize>) -> anyhow::Result<Vec<f64>> {
    let v: Vec<f64> = text
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|_| anyhow::anyhow!("{what}: {t:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if let Some(n) = n
        && v.len() != n
    {
        bail!(
            "{what}: expected {n} comma-separated numbers, found {}",
            v.len()
        );
    }
    if v.iter().any(|x| !x.is_finite()) {
        bail!("{what}: expected finite numbers");
    }
    Ok(v)
}

fn render(l: &Loaded, args: &RenderArgs) -> anyhow::Result<()> {
    let scene = load_scene(l, args.scene.as_deref())?;
    let noise = if args.no_noise {
        NoiseConfig::disabled()
    } else {
        l.config.noise.clone()
    };
    let mut sim = sim_camera(l, &scene, noise)?;
    let world_from_camera = if let Some(p) = &args.pose {
        let v = parse_numbers("--pose", p, Some(6))?;
        camera_ingest::scene::PoseSpec {
            position_m: [v[0], v[1], v[2]],
            rpy_deg: [v[3], v[4], v[5]],
        }
        .isometry()
    } else if let (Some(eye), Some(target)) = (&args.eye, &args.target) {
        let e = parse_numbers("--eye", eye, Some(3))?;
        let t = parse_numbers("--target", target, Some(3))?;
        look_at(
            &Point3::new(e[0], e[1], e[2]),
            &Point3::new(t[0], t[1], t[2]),
            &Vector3::z(),
        )
        .context("--eye and --target must differ and not look straight up or down")?
    } else {
        let mut pose = CameraPose::new(l, &scene)?;
        if let Some(j) = &args.joints {
            let q = parse_numbers("--joints", j, None)?;
            match &mut pose {
                CameraPose::Arm(arm) => arm.set_joint_positions(&q)?,
                CameraPose::Fixed(_) => {
                    bail!("--joints needs sim.camera_pose = \"forward_kinematics\"")
                }
            }
        }
        pose.world_from_camera()?
    };
    let cam: CameraModel = *sim.camera();
    let mut depth = vec![0u16; cam.pixel_count()];
    let mut labels = vec![0u16; cam.pixel_count()];
    let stats = sim.capture(&world_from_camera, args.frame, &mut depth, &mut labels)?;
    png_io::write_gray16_png(&args.out, cam.width, cam.height, &depth)?;
    if let Some(p) = &args.labels {
        png_io::write_gray16_png(p, cam.width, cam.height, &labels)?;
    }
    if let Some(p) = &args.preview {
        png_io::write_rgb8_png(p, cam.width, cam.height, &png_io::depth_preview_rgb(&depth))?;
    }
    if let Some(p) = &args.shaded {
        let rgb = png_io::depth_shaded_rgb(&depth, &cam, l.config.camera.depth_scale_m);
        png_io::write_rgb8_png(p, cam.width, cam.height, &rgb)?;
    }
    if let Some(p) = &args.labels_preview {
        png_io::write_rgb8_png(
            p,
            cam.width,
            cam.height,
            &png_io::labels_preview_rgb(&labels),
        )?;
    }
    let spec = camera_ingest::scene::PoseSpec::from_isometry(&world_from_camera);
    println!(
        "{}",
        serde_json::json!({
            "out": args.out,
            "width": cam.width,
            "height": cam.height,
            "valid_pixels": stats.valid_pixels,
            "shadow_pixels": stats.noise.shadow,
            "triangles": sim.render_scene().triangle_count(),
            "world_from_camera": { "position_m": spec.position_m, "rpy_deg": spec.rpy_deg },
            "labels": scene.instances.iter().map(|i| (i.label.to_string(), i.name.clone())).collect::<std::collections::BTreeMap<_, _>>(),
        })
    );
    Ok(())
}
