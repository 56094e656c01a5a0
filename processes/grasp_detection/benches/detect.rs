//! Click to ranked grasps: a 10,000-point segment (a 7 cm can, fused from all sides) on the
//! ground in front of the default arm, 500 samples, one thread, median of 7 runs (seeds
//! 1..=7), two ways in the same run:
//!
//! - the process's click path with the default `config/grasp_detection.toml` settings
//!   ([`grasps_for_segment`]: candidates, the learned classifier re-scoring at most
//!   `max_rescored` of them, validation (IK for grasp and pre-grasp, self- and map collision)
//!   and ranking) on map surface points with the surface's normals -- the JSON line;
//! - candidates with the geometric `Q_GPD` only, then validation and ranking of all of them
//!   (the figures of earlier runs, printed above it).
//!
//! The figures are the thread's CPU time (what one dedicated core would take; this machine
//! is shared), the wall-clock medians are printed beside them.
//!
//! `cargo bench -p grasp_detection --bench detect`

use std::path::PathBuf;
use std::time::Instant;

use grasp_detection::candidates::detect;
use grasp_detection::classifier::Scoring;
use grasp_detection::config::GraspConfig;
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::quality::GeometricScorer;
use grasp_detection::ranking::RankingWeights;
use grasp_detection::selection::{SelectionContext, grasps_for_segment};
use grasp_detection::synthetic::{cylinder, ground};
use grasp_detection::validate::{GraspValidator, ValidationParams};
use nalgebra::{Isometry3, Point3, Vector3};
use shared_types::map_service::SurfacePoint;

/// CPU time of the calling thread, ms.
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

/// Map surface points as fusion's points service returns them: the can's side with radial
/// normals, its top and the ground with normals up.
fn surface(points: &[Point3<f64>], axis: Point3<f64>, top_z: f64, label: u32) -> Vec<SurfacePoint> {
    points
        .iter()
        .map(|p| {
            let radial = Vector3::new(p.x - axis.x, p.y - axis.y, 0.0);
            let n = if label == 0 || p.z >= top_z - 1e-9 || radial.norm() < 1e-9 {
                Vector3::z()
            } else {
                radial.normalize()
            };
            SurfacePoint {
                position_m: [p.x as f32, p.y as f32, p.z as f32],
                normal: [n.x as f32, n.y as f32, n.z as f32],
                label,
                confidence: 1.0,
            }
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let cfg_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/rescue_arm.toml");
    let (robot, cfg) = robot_model::load_robot_config(&cfg_path, &[]).expect("default robot");
    let axis = Point3::new(0.55, 0.05, 0.0);
    let (radius, height) = (0.035, 0.16);
    let can = cylinder(axis, radius, height, 10_000);
    let floor = ground(0.55, 0.05, 0.0, 0.3, 0.006);
    let mut map = can.clone();
    map.extend_from_slice(&floor);
    let can_surface = surface(&can, axis, height, 1);
    let floor_surface = surface(&floor, axis, height, 0);
    let defaults = GraspConfig::default();
    let scoring = Scoring::from_config(&defaults.scoring).expect("the committed model");
    let hand = HandGeometry::default();
    let home = cfg.home_configuration(&robot).unwrap();
    let view = Point3::new(0.3, 0.0, 0.8);
    // Three views of the can 120 degrees apart about its axis (as the exploration's oblique
    // views), for the free-space check of the click path.
    let camera = camera_ingest::CameraModel::D435_SIM_640X480;
    let centre = Point3::new(axis.x, axis.y, height / 2.0);
    let views: Vec<_> = [0.0f64, 120.0, -120.0]
        .iter()
        .map(|deg| {
            let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), deg.to_radians());
            let eye = centre + turn * (view - centre);
            grasp_detection::free_space::ViewCamera {
                world_from_camera: camera_ingest::look_at(&eye, &centre, &Vector3::z())
                    .expect("camera pose"),
                intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
                size: [camera.width, camera.height],
            }
        })
        .collect();
    let validator = || {
        GraspValidator::for_robot_config(
            &robot,
            &cfg,
            &cfg_path,
            hand,
            ValidationParams::default(),
            RankingWeights::default(),
        )
        .unwrap()
    };
    let mut geo = Vec::new();
    let mut click = Vec::new();
    println!(
        "{:>4} {:>10} {:>14} {:>10} {:>6}  rejections (thread CPU time)",
        "seed", "detect ms", "validate ms", "candidates", "valid"
    );
    for seed in 1..=7u64 {
        let params = DetectParams {
            seed,
            ..DetectParams::default()
        };
        let scorer = GeometricScorer {
            friction_cone_deg: params.friction_cone_deg,
            min_viable: params.min_viable,
        };
        // Geometric Q_GPD, every candidate validated.
        let mut v = validator();
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        let (cands, _) = detect(&can, &floor, &view, &hand, &params, &scorer).unwrap();
        let (t1, c1) = (Instant::now(), thread_cpu_ms());
        let (valid, rej) = v.validate(&cands, &map, &home);
        let (t2, c2) = (Instant::now(), thread_cpu_ms());
        let (dw, rw) = ((t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3);
        let (d, r) = (c1 - c0, c2 - c1);
        println!(
            "{seed:>4} {d:>10.1} {r:>14.1} {:>10} {:>6}  geometric (wall {dw:.1} + {rw:.1} ms) {rej:?}",
            cands.len(),
            valid.len()
        );
        geo.push((d, r, cands.len(), valid.len(), dw, rw));

        // The process's click path with the default settings.
        let mut v = validator();
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        let res = grasps_for_segment(
            &can_surface,
            &floor_surface,
            SelectionContext {
                world_from_base: Isometry3::identity(),
                hand: &hand,
                detect: &params,
                support: &defaults.support,
                scorer: &scorer,
                scoring: &scoring,
                max_rescored: defaults.process.max_rescored,
                validator: &mut v,
                plan_check: None,
                seed: &home,
                fallback_viewpoint_world: view,
                free_space: &defaults.free_space,
                views: &views,
            },
        )
        .unwrap();
        let (t1, c1) = (Instant::now(), thread_cpu_ms());
        let total_wall = (t1 - t0).as_secs_f64() * 1e3;
        // The split between the two stages: wall-clock shares from the result, applied to
        // the thread CPU time of the whole call.
        let share = res.detect_ms / (res.detect_ms + res.validate_ms).max(1e-9);
        let (d, r) = ((c1 - c0) * share, (c1 - c0) * (1.0 - share));
        println!(
            "{seed:>4} {d:>10.1} {r:>14.1} {:>10} {:>6}  click path, {} scoring (wall {total_wall:.1} ms) {:?}",
            res.candidates.len(),
            res.valid.len(),
            scoring.name(),
            res.rejections
        );
        click.push((d, r, res.candidates.len(), res.valid.len(), total_wall));
    }
    let col = |rows: &[(f64, f64, usize, usize, f64)], k: usize| -> f64 {
        median(
            rows.iter()
                .map(|r| match k {
                    0 => r.0,
                    1 => r.1,
                    2 => r.2 as f64,
                    3 => r.3 as f64,
                    _ => r.4,
                })
                .collect(),
        )
    };
    let geo5: Vec<_> = geo
        .iter()
        .map(|g| (g.0, g.1, g.2, g.3, g.4 + g.5))
        .collect();
    let (gd, gr) = (col(&geo5, 0), col(&geo5, 1));
    println!(
        "geometric Q_GPD, all validated: median thread CPU detect {gd:.1} ms + validate and rank {gr:.1} ms = {:.1} ms; wall {:.1} ms; {} candidates, {} valid",
        gd + gr,
        col(&geo5, 4),
        col(&geo5, 2),
        col(&geo5, 3)
    );
    let (d, r) = (col(&click, 0), col(&click, 1));
    println!(
        "click path ({} scoring, at most {} re-scored): median thread CPU detect and score {d:.1} ms + validate and rank {r:.1} ms = {:.1} ms; wall {:.1} ms (target: click to ranked valid grasps <= 200 ms)",
        scoring.name(),
        defaults.process.max_rescored,
        d + r,
        col(&click, 4)
    );
    println!(
        "{{\"detect_ms\":{d:.1},\"validate_rank_ms\":{r:.1},\"candidates\":{},\"valid\":{},\"scoring\":\"{}\",\"geometric_detect_ms\":{gd:.1},\"geometric_validate_rank_ms\":{gr:.1}}}",
        col(&click, 2),
        col(&click, 3),
        scoring.name()
    );
}
