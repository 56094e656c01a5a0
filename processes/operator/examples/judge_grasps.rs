//! Judges every ranked grasp of a `grasp_detection select --json` replay against a scene's
//! ground truth, as if each were executed exactly as planned (closed by the motion planner's
//! squeeze, no lift): which of the ranked grasps would have held (conditions 1-4 of
//! `operator::truth`; the lift is judged with `min_lift_m` = 0).
//!
//!     grasp_detection --config C select --input DUMP --json | tail -1 > replay.json
//!     cargo run --release -p operator --example judge_grasps -- SCENE TARGET replay.json [SQUEEZE_M]
use anyhow::Context;
use camera_ingest::Scene;
use operator::truth::{GraspJudge, JudgeParams};
use std::path::Path;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() >= 4,
        "usage: judge_grasps SCENE TARGET REPLAY_JSON [SQUEEZE_M (default 0.010)]"
    );
    let scene = Scene::load(Path::new(&args[1])).with_context(|| format!("loading {}", args[1]))?;
    let label = scene
        .label_of(&args[2])
        .with_context(|| format!("no object `{}` in {}", args[2], args[1]))?;
    let squeeze: f64 = args.get(4).map_or(Ok(0.010), |s| s.parse())?;
    let text = std::fs::read_to_string(&args[3]).with_context(|| format!("reading {}", args[3]))?;
    let replay: serde_json::Value = serde_json::from_str(text.trim().lines().last().unwrap_or(""))
        .with_context(|| format!("{}: not a replay JSON line", args[3]))?;
    let (robot, _) =
        robot_model::load_robot_config(Path::new("config/robots/rescue_arm.toml"), &[])?;
    // Executed as planned, with no lift: the rise is not judged.
    let params = JudgeParams {
        min_lift_m: 0.0,
        ..JudgeParams::default()
    };
    let judge_in =
        |s: &Scene| GraspJudge::new(&robot, s, params.clone()).map_err(|e| anyhow::anyhow!("{e}"));
    let judge = judge_in(&scene)?;
    // The target shifted sideways (along the hand axis) by these, m: how far the grasp is
    // from losing its hold to a map or placement error.
    const SHIFTS: [f64; 4] = [-0.002, -0.001, 0.001, 0.002];
    let shifted = |axis: &nalgebra::Vector3<f64>, e: f64| {
        let mut s = scene.clone();
        for p in s.primitives.iter_mut().filter(|p| p.label == label) {
            p.world_from_object.translation.vector += axis * e;
        }
        s
    };
    let finger = robot
        .joint_names()
        .iter()
        .position(|n| *n == "finger_left_joint")
        .context("no finger_left_joint")?;
    let grasps = replay["grasps"].as_array().context("no `grasps`")?;
    let mut held = 0;
    for (i, g) in grasps.iter().enumerate() {
        let q: Vec<f64> = serde_json::from_value(g["q_grasp"].clone())?;
        let width = g["width"].as_f64().context("no width")?;
        let mut closed = q.clone();
        closed[finger] = (0.5 * (width - squeeze)).max(0.0);
        let samples = [q.clone(), closed.clone()];
        let v = judge.judge(label, &samples);
        if v.success {
            held += 1;
        }
        let vec3 = |k: &str| -> anyhow::Result<nalgebra::Vector3<f64>> {
            let v: [f64; 3] = serde_json::from_value(g[k].clone())?;
            Ok(nalgebra::Vector3::from(v))
        };
        let axis = vec3("approach")?.cross(&vec3("closing")?).normalize();
        // How far each finger's face centre sits sideways (along the face's width) from the
        // target's first primitive's origin (the axis of a ring lying flat).
        let mut closed_m = closed.clone();
        robot.apply_mimic(&mut closed_m).ok();
        let poses = robot.forward_kinematics(&closed_m)?;
        let origin = scene
            .primitives
            .iter()
            .find(|p| p.label == label)
            .map(|p| p.world_from_object.translation.vector)
            .unwrap_or_default();
        let lateral: Vec<f64> = ["finger_left_link", "finger_right_link"]
            .iter()
            .filter_map(|n| robot.link_index(n).ok())
            .map(|li| {
                let pose = poses[li];
                let centre = pose * nalgebra::Point3::new(0.0, 0.0, 0.03);
                let across = pose.rotation * nalgebra::Vector3::x();
                ((centre.coords - origin).dot(&across) * 1e4).round() / 10.0
            })
            .collect();
        let mut robust = 0;
        for e in SHIFTS {
            robust += judge_in(&shifted(&axis, e))?.judge(label, &samples).success as usize;
        }
        println!(
            "{i:2} lateral_mm {lateral:?} shifted {robust}/{} q_gpd {:.3} width {:.4} angles {:?} {}",
            SHIFTS.len(),
            g["q_gpd"].as_f64().unwrap_or(f64::NAN),
            width,
            v.contact_angles_deg
                .iter()
                .map(|a| a
                    .iter()
                    .map(|x| (x * 10.0).round() / 10.0)
                    .collect::<Vec<_>>())
                .collect::<Vec<_>>(),
            if v.success {
                "HOLDS".to_string()
            } else {
                format!("{:?}", v.failures)
            }
        );
    }
    println!("{held} of {} hold", grasps.len());
    Ok(())
}
