//! `segmentation`: the pipeline process (`run`, the default) and the evaluation on labelled
//! depth images (`eval`). All algorithm code is in the library; this file wires it to the
//! transport, the config file and the dataset.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, anyhow};
use clap::{Args, Parser, Subcommand};
use segmentation::dataset::{self, Dataset};
use segmentation::evaluation;
use segmentation::{DepthImage, Intrinsics, SegmentationConfig, Segmenter};
use shared_types::{CameraIntrinsics, DepthFrame, HealthState, LabelFrame};
use transport::{Flow, Runtime};

/// The default config file, relative to the working directory.
const DEFAULT_CONFIG: &str = "config/segmentation.toml";

/// Geometric depth-image segmentation (Schnaubelt et al. III-B.1): subscribes `DepthFrame`s
/// on topic "depth" and publishes `LabelFrame`s on topic "labels"; or evaluates against
/// labelled depth images.
///
/// Without a subcommand it runs as a pipeline process (as the supervisor starts it), with
/// the pipeline file from RG_PIPELINE_CONFIG (default config/pipeline.toml) and the process
/// name from RG_PROCESS_NAME (default "segmentation").
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    /// Segmentation parameters (TOML; keys in the crate README). Default
    /// config/segmentation.toml, and the built-in defaults when that file does not exist;
    /// a file named here must exist.
    #[arg(long, global = true, value_name = "PATH")]
    config: Option<PathBuf>,
    /// Override one parameter after the file, e.g. `--set tau=0.005 --set merge.enabled=false`
    /// (value in TOML syntax; repeatable).
    #[arg(long = "set", global = true, value_name = "KEY=VALUE")]
    set: Vec<String>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Join the pipeline: segment the newest depth frame whenever one arrives (default).
    Run,
    /// Segment every scene of a labelled dataset and score it: per-scene table, then one
    /// JSON line with the totals as the last line of stdout.
    Eval(EvalArgs),
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Dataset folder in the layout of shared/data/osd: summary.json with per-scene size
    /// and intrinsics, png/<scene>_depth_mm.png (uint16 mm) and
    /// png/<scene>_label_objects.png (uint16: 0 invalid, 1 table, 2.. objects).
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// Write <scene>_segments.png (uint16, full resolution, 0 = no segment) per scene here.
    #[arg(long, value_name = "OUTDIR")]
    out: Option<PathBuf>,
    /// Also write <scene>_segments_vis.png and <scene>_truth_vis.png (false colours) and
    /// <scene>_edges_vis.png (the edge map at label resolution) into OUTDIR.
    #[arg(long, requires = "out")]
    vis: bool,
    /// Print one JSON object per scene instead of the table (the totals line stays last).
    #[arg(long)]
    json: bool,
    /// Score the label images <scene>_segments.png found in this folder (e.g. written by
    /// the PCL peer, benches/pcl_peer) instead of segmenting: same metrics, no timing.
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    segments: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    transport::init_logging();
    let cli = Cli::parse();
    let config = load_config(cli.config.as_deref(), &cli.set)?;
    match cli.command.unwrap_or(Command::Run) {
        Command::Run => run(config),
        Command::Eval(args) => eval(config, &args),
    }
}

/// Reads the config file (or the defaults), applies `--set` overrides, validates.
fn load_config(path: Option<&Path>, overrides: &[String]) -> anyhow::Result<SegmentationConfig> {
    let (path, explicit) = match path {
        Some(p) => (p, true),
        None => (Path::new(DEFAULT_CONFIG), false),
    };
    let mut config = match std::fs::read_to_string(path) {
        Ok(text) => transport::config::parse_toml::<SegmentationConfig>(&text, path)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound && !explicit => {
            tracing::info!(
                "no config file {} (working directory {}): using the built-in defaults",
                path.display(),
                std::env::current_dir()
                    .map(|d| d.display().to_string())
                    .unwrap_or_default()
            );
            SegmentationConfig::default()
        }
        Err(e) => {
            return Err(e)
                .with_context(|| format!("{}: cannot read the config file", path.display()));
        }
    };
    for o in overrides {
        config = config
            .with_override(o)
            .with_context(|| format!("--set {o}"))?;
    }
    config
        .validate()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(config)
}

fn camera(k: &CameraIntrinsics) -> Intrinsics {
    Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    }
}

/// The pipeline process.
fn run(config: SegmentationConfig) -> anyhow::Result<()> {
    let rt = Runtime::from_env("segmentation").context("joining the pipeline")?;
    let depth = rt
        .subscriber::<DepthFrame>("depth")
        .context("subscribing to depth frames")?;
    let labels = rt
        .publisher::<LabelFrame>("labels")
        .context("creating the label publisher")?;
    let subsample = config.subsample;
    let mut seg = Segmenter::new(config).context("segmentation parameters")?;
    tracing::info!(
        process = rt.name(),
        ?subsample,
        "segmenting depth -> labels"
    );
    rt.run(&[&depth], None, |rt, wake| {
        if !wake.input(0) {
            return Ok(Flow::Continue);
        }
        let Some(frame) = depth.receive_latest()? else {
            return Ok(Flow::Continue);
        };
        let started = Instant::now();
        let mut loan = labels.loan()?;
        let result = frame
            .validate()
            .map_err(|e| anyhow!("depth frame {}: {e}", frame.header.sequence))
            .and_then(|()| {
                let img = DepthImage {
                    depth: frame.depth(),
                    width: frame.width as usize,
                    height: frame.height as usize,
                    depth_scale_m: frame.depth_scale_m,
                    intrinsics: camera(&frame.intrinsics),
                };
                seg.segment(&img, &mut loan.labels[..])
                    .map_err(|e| anyhow!("depth frame {}: {e}", frame.header.sequence))
            });
        let stats = match result {
            Ok(stats) => stats,
            Err(e) => {
                // Handled here: reported in the heartbeat (and logged once by set_state).
                rt.count_error();
                rt.set_state(HealthState::Degraded, &format!("{e:#}"));
                return Ok(Flow::Continue);
            }
        };
        let k = seg.label_intrinsics();
        loan.header.stamp_ns = frame.header.stamp_ns;
        loan.header.frame_id = frame.header.frame_id;
        loan.depth_sequence = frame.header.sequence;
        loan.world_from_camera = frame.world_from_camera;
        loan.intrinsics = CameraIntrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        };
        loan.width = stats.width;
        loan.height = stats.height;
        loan.subsample = subsample;
        loan.segment_count = stats.segment_count;
        loan.send()?;
        if rt.state() != HealthState::Running {
            rt.set_state(HealthState::Running, "");
        }
        tracing::debug!(
            depth_sequence = frame.header.sequence,
            segments = stats.segment_count,
            elapsed_us = started.elapsed().as_micros() as u64,
            "labels published"
        );
        Ok::<_, anyhow::Error>(Flow::Continue)
    })?;
    tracing::info!("terminated in order");
    Ok(())
}

/// The evaluation.
fn eval(config: SegmentationConfig, args: &EvalArgs) -> anyhow::Result<()> {
    let ds = Dataset::open(&args.dataset)?;
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out)
            .with_context(|| format!("{}: cannot create the output folder", out.display()))?;
    }
    let mut seg = Segmenter::new(config).context("segmentation parameters")?;
    let mut rows = Vec::with_capacity(ds.scenes.len());
    for info in &ds.scenes {
        let scene = ds.load(info)?;
        let r = match &args.segments {
            Some(dir) => {
                let path = dir.join(format!("{}_segments.png", info.name));
                let img = dataset::read_png_u16(&path)?;
                anyhow::ensure!(
                    (img.width, img.height) == (info.width, info.height),
                    "{}: image is {}x{}, the scene is {}x{}",
                    path.display(),
                    img.width,
                    img.height,
                    info.width,
                    info.height
                );
                evaluation::SceneResult {
                    name: info.name.clone(),
                    metrics: segmentation::metrics::evaluate(&scene.truth, &img.data),
                    labels: img.data,
                    preprocess_ms: 0.0,
                    segment_ms: 0.0,
                }
            }
            None => evaluation::run_scene(&mut seg, &scene)
                .with_context(|| ds.depth_path(&info.name).display().to_string())?,
        };
        if let Some(out) = &args.out {
            let path = |what: &str| out.join(format!("{}_{what}.png", info.name));
            dataset::write_png_u16(&path("segments"), info.width, info.height, &r.labels)?;
            if args.vis {
                dataset::write_png_labels_rgb(
                    &path("segments_vis"),
                    info.width,
                    info.height,
                    &r.labels,
                )?;
                dataset::write_png_labels_rgb(
                    &path("truth_vis"),
                    info.width,
                    info.height,
                    &scene.truth,
                )?;
                let (lw, lh) = seg.label_size(info.width, info.height);
                let mut edges = vec![0u16; lw * lh];
                seg.edge_image(&mut edges);
                dataset::write_png_labels_rgb(&path("edges_vis"), lw, lh, &edges)?;
            }
        }
        if args.json {
            println!("{}", evaluation::scene_json_line(&r));
        }
        rows.push(r);
    }
    if !args.json {
        println!(
            "{:<12} {:>7} {:>9} {:>9} {:>5} {:>5} {:>8} {:>8} {:>8}",
            "scene",
            "objects",
            "mean_iou",
            "table_iou",
            "over",
            "under",
            "segments",
            "pre_ms",
            "seg_ms"
        );
        for r in &rows {
            let m = &r.metrics;
            println!(
                "{:<12} {:>7} {:>9.3} {:>9} {:>5} {:>5} {:>8} {:>8.2} {:>8.2}",
                r.name,
                m.object_iou.len(),
                m.mean_object_iou(),
                m.table_iou
                    .map(|t| format!("{t:.3}"))
                    .unwrap_or_else(|| "-".into()),
                m.oversegmented,
                m.undersegmented,
                m.segments,
                r.preprocess_ms,
                r.segment_ms
            );
        }
    }
    println!("{}", evaluation::Summary::of(&rows).to_json_line());
    Ok(())
}
