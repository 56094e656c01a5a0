//! `grasp_detection`: the pipeline process (`run`: on the operator's segment selection, fetch
//! the segment's map points from fusion, detect, validate, rank, publish `GraspCandidates`)
//! and the offline `detect` on PCD files and `select` on a dumped selection.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

mod process;

use anyhow::Context;
use clap::{Parser, Subcommand};
use grasp_detection::candidates::detect;
use grasp_detection::config::GraspConfig;
use grasp_detection::pcd::read_pcd;
use grasp_detection::quality::GeometricScorer;
use nalgebra::Point3;

/// GPD-style antipodal grasp detection on the operator's selected segment.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Config [default: config/grasp_detection.toml if it exists, else built-in defaults].
    #[arg(long, global = true)]
    config: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run as the pipeline process: on each `SelectSegment` command (`operator_commands`),
    /// ask fusion for the segment's surface points and the scene around it, detect antipodal
    /// candidates, validate them on the robot (IK, limits, self and map collision), rank them
    /// by the paper's Eq. 8 and publish the ranked valid grasps on `grasp_candidates`.
    Run,
    /// Antipodal candidates on a point cloud, before robot validation.
    ///
    /// Prints a table, then as the last line one JSON object
    /// `{"candidates":[{"position","approach","closing","width","q_gpd","contacts",...}],"time_ms":t}`
    /// in the cloud's frame (metres, unit vectors; `contacts` = where the fingers touch the
    /// surface; `base` = centre of the palm's inner face, fingers extending `hand_depth` along
    /// `approach`; `hand_axis` = approach × closing).
    Detect {
        /// The object's points (PCD: ascii, binary or binary_compressed).
        #[arg(long)]
        cloud: PathBuf,
        /// Further scene points the hand must not touch.
        #[arg(long)]
        scene: Option<PathBuf>,
        /// JSON only (no table).
        #[arg(long)]
        json: bool,
        /// Override the number of samples.
        #[arg(long)]
        samples: Option<usize>,
        /// Override the sampler seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Print at most this many candidates (best first); 0 = all.
        #[arg(long, default_value_t = 0)]
        top: usize,
    },
    /// Replay one selection offline: what `run` does on a `SelectSegment` command (detect,
    /// re-score, validate on the robot, rank), on a dump the process wrote with
    /// `[process] dump_dir` set (segment and scene map points, IK seed).
    ///
    /// Prints the counters (hands evaluated and rejected, candidates, rejections by cause and
    /// by link), the ranked valid grasps, then as the last line one JSON object
    /// `{"segment_id","points","scene_points","candidates","valid","detection":{..},"rejections":{..},"grasps":[..],"detect_ms","validate_ms"}`
    /// (grasps in the robot base frame).
    Select {
        /// A `selection-<segment>-<ms>.json` dump.
        #[arg(long)]
        input: PathBuf,
        /// JSON only (no table).
        #[arg(long)]
        json: bool,
        /// Print at most this many valid grasps (best first).
        #[arg(long, default_value_t = 10)]
        top: usize,
    },
}

fn load_points(path: &Path) -> anyhow::Result<(Vec<Point3<f64>>, Point3<f64>)> {
    let pcd = read_pcd(path)?;
    let xyz = pcd
        .xyz()
        .with_context(|| format!("{}: the cloud has no x, y, z fields", path.display()))?;
    let v = pcd.viewpoint_position();
    Ok((
        xyz.into_iter()
            .map(|(_, p)| Point3::new(p[0], p[1], p[2]))
            .collect(),
        Point3::new(v[0], v[1], v[2]),
    ))
}

fn main() -> ExitCode {
    transport::init_logging();
    transport::default_sigpipe();
    match try_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("grasp_detection: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// One candidate for the tables: score, width, position, approach.
fn candidate_row(c: &grasp_detection::candidates::Candidate) -> String {
    format!(
        "q_gpd {:.3}  width {:5.1} mm  at [{:+.3} {:+.3} {:+.3}]  approach [{:+.2} {:+.2} {:+.2}]",
        c.q_gpd,
        c.width * 1e3,
        c.position.x,
        c.position.y,
        c.position.z,
        c.approach.x,
        c.approach.y,
        c.approach.z
    )
}

fn v3(v: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn p3(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// `grasp_detection select`.
fn select(config: &GraspConfig, input: &Path, json: bool, top: usize) -> anyhow::Result<()> {
    let dump = grasp_detection::dump::SelectionDump::read(input)?;
    let mut selector = process::Selector::new(config)?;
    let (segment, scene) = (dump.segment_points(), dump.scene_points());
    let r = selector
        .select(&segment, &scene, &dump.view_cameras(), &dump.seed)
        .with_context(|| format!("detecting grasps on {}", input.display()))?;
    let grasps: Vec<serde_json::Value> = r
        .valid
        .iter()
        .take(top)
        .map(|g| {
            let c = &g.candidate;
            serde_json::json!({
                "position": p3(&c.position),
                "approach": v3(&c.approach),
                "closing": v3(&c.closing),
                "width": c.width,
                "q_gpd": c.q_gpd,
                "q_grasp_score": g.terms.q_grasp,
                "q_grasp": g.q_grasp,
            })
        })
        .collect();
    if !json {
        let d = &r.detect_stats;
        println!(
            "segment {}: {} points ({} after downsampling), {} scene points ({})",
            dump.segment_id,
            segment.len(),
            d.segment_points,
            scene.len(),
            d.scene_points
        );
        println!(
            "support: {} planar support label(s), {} of their points given back to the segment",
            r.flank.supports, r.flank.reclaimed
        );
        println!(
            "hands: {} evaluated, {} in collision (empty {}, body {}, foreign {}), {} not antipodal; {} candidates ({:.0} ms)",
            d.hands_evaluated,
            d.rejected_collision,
            d.rejected_empty,
            d.rejected_blocked,
            d.rejected_foreign,
            d.rejected_not_antipodal,
            r.candidates.len(),
            r.detect_ms
        );
        let f = &r.free_space;
        if f.checked > 0 {
            println!(
                "free space: {} of {} candidates reach into space none of the {} views saw free",
                f.unseen, f.checked, f.views
            );
        } else {
            println!(
                "free space: not checked ({} views; off or none known)",
                f.views
            );
        }
        let j = &r.rejections;
        println!(
            "validation: {} valid; rejected ik {}, limits {}, collision {} (self {}, map {:?}), refused by the planner {}, untried {} ({:.0} ms)",
            r.valid.len(),
            j.ik,
            j.limits,
            j.collision,
            j.self_collision,
            j.map_collision_links,
            j.refused,
            j.untried,
            r.validate_ms
        );
        let p = &r.plan_check;
        println!(
            "plan check: {} planned, {} refused {:?} ({} ms)",
            p.planned, p.refused, p.reasons, p.time_ms
        );
        for (i, g) in r.valid.iter().take(top).enumerate() {
            let c = &g.candidate;
            println!("{i:>3} Q {:+.3}  {}", g.terms.q_grasp, candidate_row(c));
        }
    }
    let out = serde_json::json!({
        "segment_id": dump.segment_id,
        "points": segment.len(),
        "scene_points": scene.len(),
        "candidates": r.candidates.len(),
        "valid": r.valid.len(),
        "detection": r.detect_stats,
        "flank": r.flank,
        "free_space": r.free_space,
        "plan_check": r.plan_check,
        "rejections": {
            "ik": r.rejections.ik,
            "limits": r.rejections.limits,
            "collision": r.rejections.collision,
            "self_collision": r.rejections.self_collision,
            "map_collision_links": r.rejections.map_collision_links,
            "refused": r.rejections.refused,
            "untried": r.rejections.untried,
        },
        "grasps": grasps,
        "detect_ms": r.detect_ms,
        "validate_ms": r.validate_ms,
    });
    println!("{out}");
    Ok(())
}

fn try_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let mut config = GraspConfig::load(cli.config.as_deref())?;
    match cli.command {
        Command::Run => process::run(&config)?,
        Command::Select { input, json, top } => select(&config, &input, json, top)?,
        Command::Detect {
            cloud,
            scene,
            json,
            samples,
            seed,
            top,
        } => {
            if let Some(n) = samples {
                config.detect.num_samples = n;
            }
            if let Some(s) = seed {
                config.detect.seed = s;
            }
            let (segment, viewpoint) = load_points(&cloud)?;
            let scene_points = match &scene {
                Some(s) => load_points(s)?.0,
                None => Vec::new(),
            };
            let scorer = GeometricScorer {
                friction_cone_deg: config.detect.friction_cone_deg,
                min_viable: config.detect.min_viable,
            };
            let t0 = Instant::now();
            let (cands, stats) = detect(
                &segment,
                &scene_points,
                &viewpoint,
                &config.hand,
                &config.detect,
                &scorer,
            )
            .with_context(|| format!("detecting grasps on {}", cloud.display()))?;
            let time_ms = t0.elapsed().as_secs_f64() * 1e3;
            let shown = if top == 0 {
                cands.len()
            } else {
                top.min(cands.len())
            };
            if !json {
                println!(
                    "{} points ({} after downsampling), {} samples: {} candidates in {time_ms:.1} ms",
                    segment.len(),
                    stats.segment_points,
                    stats.samples,
                    cands.len()
                );
                for (i, c) in cands.iter().take(shown.min(20)).enumerate() {
                    println!("{i:>4} {}", candidate_row(c));
                }
            }
            let list: Vec<serde_json::Value> = cands
                .iter()
                .take(shown)
                .map(|c| {
                    serde_json::json!({
                        "position": p3(&c.position),
                        "approach": v3(&c.approach),
                        "closing": v3(&c.closing),
                        "hand_axis": v3(&c.hand_axis),
                        "base": p3(&c.base),
                        "width": c.width,
                        "q_gpd": c.q_gpd,
                        "contacts": [p3(&c.contacts[0]), p3(&c.contacts[1])],
                    })
                })
                .collect();
            let out = serde_json::json!({
                "candidates": list,
                "time_ms": time_ms,
                "stats": stats,
                "hand": {
                    "finger_width": config.hand.finger_width,
                    "outer_diameter": config.hand.outer_diameter,
                    "hand_depth": config.hand.hand_depth,
                    "hand_height": config.hand.hand_height,
                },
            });
            println!("{out}");
        }
    }
    Ok(())
}
