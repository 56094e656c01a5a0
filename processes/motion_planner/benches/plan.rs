//! `cargo bench -p motion_planner --bench plan`: 100 random reachable joint goals in the
//! default clutter scene (`config/scenes/clutter.toml`), one thread, from the robot's home
//! configuration.
//!
//! Goals: joint configurations drawn uniformly within the arm's limits (seeded ChaCha8,
//! seed 2026, gripper at its home opening) and kept when the planner's own checker finds
//! them collision-free (self and scene, with the configured padding); every such goal is
//! reachable in principle, so a failure is the planner's. Each plan is the whole request:
//! start and goal checks, RRT-Connect, shortcut smoothing and time parameterisation. A plan
//! counts as a success when it returns a trajectory that ends at the goal.
//!
//! Progress goes to stderr; the last line on stdout is
//! `{"success_rate":...,"median_ms":...,"p95_ms":...}` (times over all 100 goals).

use std::path::Path;
use std::time::Instant;

use motion_planner::PlannerConfig;
use motion_planner::setup::{build_planner, scene_environment};
use rand::SeedableRng;

const GOALS: usize = 100;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn main() -> anyhow::Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let config_path = root.join("config/motion_planner.toml");
    let config: PlannerConfig = transport::config::load_toml(&config_path)?;
    let mut setup = build_planner(&config, config_path.parent().expect("config dir"))?;
    let scene = root.join("config/scenes/clutter.toml");
    let t = Instant::now();
    let (env, stats) = scene_environment(&config, &scene)?;
    eprintln!(
        "clutter scene: {} shapes on a {:?} grid in {:.1} ms",
        stats.shapes,
        env.grid.as_ref().map(|g| g.dims()),
        t.elapsed().as_secs_f64() * 1e3
    );
    let planner = &mut setup.planner;
    planner.set_environment(env);
    let home = setup.home.clone();
    if let Some(why) = planner.checker().check_state(&home)? {
        anyhow::bail!("the home configuration is not valid in the scene: {why}");
    }
    let gripper = home[home.len() - 1];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let mut goals = Vec::with_capacity(GOALS);
    while goals.len() < GOALS {
        let q = planner
            .random_valid_configuration(&mut rng, gripper, 100_000)
            .ok_or_else(|| anyhow::anyhow!("no collision-free configuration found"))?;
        goals.push(q);
    }
    let dof = home.len() - 1;
    let mut times = Vec::with_capacity(GOALS);
    let mut successes = 0usize;
    for (i, goal) in goals.iter().enumerate() {
        let t = Instant::now();
        let result = planner.plan_to_joints(&home, &goal[..dof]);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        times.push(ms);
        match result {
            Ok(plan) => {
                let end = &plan.points.last().expect("points").q;
                let reached = end.iter().zip(goal).all(|(a, b)| (a - b).abs() < 1e-9);
                if reached {
                    successes += 1;
                }
                eprintln!(
                    "goal {i:3}: {} {ms:7.2} ms  samples {:5} nodes {:5} direct {:5} path {:.2} -> {:.2} rad  {} waypoints  {:.2} s  checks {} exact pairs {}",
                    if reached { "ok  " } else { "MISS" },
                    plan.stats.rrt.samples,
                    plan.stats.rrt.nodes,
                    plan.stats.rrt.direct,
                    plan.stats.raw_length_rad,
                    plan.stats.smoothed_length_rad,
                    plan.waypoints.len(),
                    plan.duration_s(),
                    plan.stats.checks.states,
                    plan.stats.checks.exact_pairs,
                );
            }
            Err(e) => eprintln!("goal {i:3}: FAIL {ms:7.2} ms  {e}"),
        }
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    // For information (stderr): the same goals with the direct edge disabled, so that every
    // plan grows RRT-Connect trees.
    let mut rrt_config = config.clone();
    rrt_config.rrt.try_direct = false;
    let mut rrt_setup = build_planner(&rrt_config, config_path.parent().expect("config dir"))?;
    rrt_setup
        .planner
        .set_environment(scene_environment(&rrt_config, &scene)?.0);
    let mut rrt_times = Vec::with_capacity(GOALS);
    let mut rrt_ok = 0usize;
    for goal in &goals {
        let t = Instant::now();
        let ok = rrt_setup
            .planner
            .plan_to_joints(&home, &goal[..dof])
            .is_ok();
        rrt_times.push(t.elapsed().as_secs_f64() * 1e3);
        rrt_ok += usize::from(ok);
    }
    rrt_times.sort_by(f64::total_cmp);
    eprintln!(
        "without the direct edge (RRT-Connect every time): success {:.2}, median {:.3} ms, p95 {:.3} ms",
        rrt_ok as f64 / GOALS as f64,
        percentile(&rrt_times, 0.5),
        percentile(&rrt_times, 0.95)
    );
    println!(
        "{{\"success_rate\":{:.4},\"median_ms\":{:.3},\"p95_ms\":{:.3}}}",
        successes as f64 / GOALS as f64,
        percentile(&sorted, 0.5),
        percentile(&sorted, 0.95)
    );
    Ok(())
}
