//! Click to ranked grasps: a 10,000-point segment (a 7 cm can, fused from all sides) on the
//! ground in front of the default arm, 500 samples, one thread: candidate generation and
//! scoring, then validation (IK for grasp and pre-grasp, self- and map collision) and ranking.
//! Median of 7 runs (seeds 1..=7). The JSON figures are the thread's CPU time (what one
//! dedicated core would take; this machine is shared), the wall-clock medians are printed
//! beside them.
//!
//! `cargo bench -p grasp_detection --bench detect`

use std::path::PathBuf;
use std::time::Instant;

use grasp_detection::candidates::detect;
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::quality::GeometricScorer;
use grasp_detection::ranking::RankingWeights;
use grasp_detection::synthetic::{cylinder, ground};
use grasp_detection::validate::{GraspValidator, ValidationParams, ValidatorSetup};
use nalgebra::Point3;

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

fn main() {
    let cfg_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/rescue_arm.toml");
    let (robot, cfg) = robot_model::load_robot_config(&cfg_path, &[]).expect("default robot");
    let can = cylinder(Point3::new(0.55, 0.05, 0.0), 0.035, 0.16, 10_000);
    let floor = ground(0.55, 0.05, 0.0, 0.3, 0.006);
    let mut map = can.clone();
    map.extend_from_slice(&floor);
    let hand = HandGeometry::default();
    let srdf = cfg
        .srdf
        .as_ref()
        .map(|s| cfg_path.parent().unwrap().join(s));
    let home = cfg.home_configuration(&robot).unwrap();
    let view = Point3::new(0.3, 0.0, 0.8);
    let mut rows = Vec::new();
    println!(
        "{:>4} {:>10} {:>14} {:>10} {:>6}  rejections",
        "seed", "detect ms", "validate ms", "candidates", "valid (thread CPU time)"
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
        let mut v = GraspValidator::new(
            &robot,
            ValidatorSetup {
                tip: &cfg.tcp.parent_link,
                tip_from_tcp: cfg.tcp.isometry(),
                srdf: srdf.as_deref(),
                ik: cfg.ik.options(),
                hand,
                params: ValidationParams::default(),
                weights: RankingWeights::default(),
            },
        )
        .unwrap();
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        let (cands, _) = detect(&can, &floor, &view, &hand, &params, &scorer).unwrap();
        let (t1, c1) = (Instant::now(), thread_cpu_ms());
        let (valid, rej) = v.validate(&cands, &map, &home);
        let (t2, c2) = (Instant::now(), thread_cpu_ms());
        let (dw, rw) = ((t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3);
        let (d, r) = (c1 - c0, c2 - c1);
        println!(
            "{seed:>4} {d:>10.1} {r:>14.1} {:>10} {:>6}  (wall {dw:.1} + {rw:.1} ms) {rej:?}",
            cands.len(),
            valid.len()
        );
        rows.push((d, r, cands.len(), valid.len(), dw, rw));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let d = median(rows.iter().map(|r| r.0).collect());
    let r = median(rows.iter().map(|r| r.1).collect());
    let c = median(rows.iter().map(|r| r.2 as f64).collect());
    let n = median(rows.iter().map(|r| r.3 as f64).collect());
    let dw = median(rows.iter().map(|r| r.4).collect());
    let rw = median(rows.iter().map(|r| r.5).collect());
    println!(
        "median thread CPU: detect {d:.1} ms + validate and rank {r:.1} ms = {:.1} ms (target: click to ranked valid grasps <= 200 ms); wall: {dw:.1} + {rw:.1} ms",
        d + r
    );
    println!(
        "{{\"detect_ms\":{d:.1},\"validate_rank_ms\":{r:.1},\"candidates\":{c},\"valid\":{n}}}"
    );
}
