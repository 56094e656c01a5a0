//! IK benchmark: 1,000 reachable poses (FK of seeded random configurations within the
//! limits) per robot, each solved from a different random seed configuration.
//!
//!     cargo bench -p robot_model --bench ik
//!
//! Prints a table per robot and, as the last stdout line, one JSON object with the UR5's
//! figures. A solve counts only if an independent FK of the returned configuration meets
//! the tolerances and the configuration is within the joint limits.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use robot_model::{IkOptions, IkSolver, Robot};

const POSES: usize = 1000;

struct Figures {
    solve_rate: f64,
    mean_ms: f64,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    mean_restarts: f64,
    mean_iterations: f64,
}

fn shared_data() -> PathBuf {
    let path = match std::env::var_os("SHARED_DATA") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    };
    assert!(
        path.join("robots").is_dir(),
        "shared test data not found: {} has no robots/ folder (set SHARED_DATA)",
        path.display()
    );
    path
}

fn run(
    robot: &Robot,
    tip: &str,
    tool: Option<&Isometry3<f64>>,
    options: IkOptions,
    seed: u64,
) -> Figures {
    let mut solver = IkSolver::new(robot, tip, tool, options).expect("solver");
    let chain = robot.chain(tip, tool).expect("chain");
    let mut rng_targets = ChaCha8Rng::seed_from_u64(seed);
    let mut rng_seeds = ChaCha8Rng::seed_from_u64(seed ^ 0xdead_beef);
    let cases: Vec<(Isometry3<f64>, Vec<f64>)> = (0..POSES)
        .map(|_| {
            let q = robot.random_configuration(&mut rng_targets);
            (
                chain.tip_pose(&q),
                robot.random_configuration(&mut rng_seeds),
            )
        })
        .collect();
    let mut out = vec![0.0; robot.dof()];
    let mut times_ms = Vec::with_capacity(POSES);
    let (mut solved, mut restarts, mut iterations) = (0usize, 0usize, 0usize);
    // Warm-up (page in code and data), not timed.
    for (target, seed) in cases.iter().take(20) {
        solver.solve_into(target, seed, &mut out).expect("solve");
    }
    for (target, seed) in &cases {
        let t0 = Instant::now();
        let stats = solver.solve_into(target, seed, &mut out).expect("solve");
        times_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        restarts += stats.restarts;
        iterations += stats.iterations;
        let reached = chain.tip_pose(&out);
        let p_err = (reached.translation.vector - target.translation.vector).norm();
        let r_err = reached.rotation.angle_to(&target.rotation);
        let ok = p_err <= options.position_tolerance_m
            && r_err <= options.orientation_tolerance_rad
            && robot.within_limits(&out).expect("dof");
        assert_eq!(
            ok, stats.converged,
            "stats disagree with the independent check ({p_err} m, {r_err} rad)"
        );
        solved += ok as usize;
    }
    let mut sorted = times_ms.clone();
    sorted.sort_by(f64::total_cmp);
    let pct =
        |p: f64| sorted[((p * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)];
    Figures {
        solve_rate: solved as f64 / POSES as f64,
        mean_ms: times_ms.iter().sum::<f64>() / POSES as f64,
        p50_ms: pct(0.50),
        p99_ms: pct(0.99),
        max_ms: sorted[sorted.len() - 1],
        mean_restarts: restarts as f64 / POSES as f64,
        mean_iterations: iterations as f64 / POSES as f64,
    }
}

fn print_row(name: &str, f: &Figures) {
    println!(
        "| {name:<22} | {:>10.4} | {:>8.4} | {:>8.4} | {:>8.4} | {:>8.3} | {:>9.2} | {:>10.1} |",
        f.solve_rate, f.mean_ms, f.p50_ms, f.p99_ms, f.max_ms, f.mean_restarts, f.mean_iterations
    );
}

/// Self-collision query times on the UR5 (for the planner's budget), both mesh modes.
fn collision_timings(ur5: &Robot, _packages: &[(String, PathBuf)]) {
    use robot_model::{CollisionModel, CollisionOptions, MeshMode};
    let srdf = shared_data().join("robots/example-robot-data/robots/ur_description/srdf/ur5.srdf");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let configurations: Vec<Vec<f64>> = (0..200)
        .map(|_| ur5.random_configuration(&mut rng))
        .collect();
    println!(
        "| UR5 self-collision (17 pairs) | in_self_collision mean ms | self_collision (distances) mean ms | colliding |"
    );
    println!(
        "| ----------------------------- | ------------------------- | ---------------------------------- | --------- |"
    );
    for mode in [MeshMode::ConvexHull, MeshMode::TriMesh] {
        let mut model = CollisionModel::new(ur5, &CollisionOptions { mesh_mode: mode })
            .expect("collision model");
        model
            .set_disabled_pairs_from_srdf(ur5, &srdf)
            .expect("srdf");
        let t0 = Instant::now();
        let colliding = configurations
            .iter()
            .filter(|q| model.in_self_collision(ur5, q).expect("query"))
            .count();
        let fast = t0.elapsed().as_secs_f64() * 1e3 / configurations.len() as f64;
        let t0 = Instant::now();
        for q in &configurations {
            std::hint::black_box(model.self_collision(ur5, q).expect("query"));
        }
        let full = t0.elapsed().as_secs_f64() * 1e3 / configurations.len() as f64;
        println!(
            "| {:<29} | {fast:>25.4} | {full:>34.4} | {colliding:>5}/{} |",
            format!("{mode:?}"),
            configurations.len()
        );
    }
}

fn main() {
    let options = IkOptions::default();
    let ur5_path =
        shared_data().join("robots/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf");
    let packages = vec![(
        "example-robot-data".to_string(),
        shared_data().join("robots/example-robot-data"),
    )];
    let ur5 = Robot::from_urdf_file(&ur5_path, &packages).expect("UR5 loads");

    let config_path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/rescue_arm.toml");
    let (arm, config) =
        robot_model::load_robot_config(&config_path, &[]).expect("rescue arm loads");
    let tcp = config.flange_from_tcp();

    println!(
        "IK benchmark: {POSES} random reachable poses per robot, random seeds (not the generating q)"
    );
    println!(
        "solver: Levenberg-Marquardt, joint-limit clamping, random restarts; tolerances {} m / {} rad (TRAC-IK's defaults); \
         {} iterations per attempt, up to {} restarts",
        options.position_tolerance_m,
        options.orientation_tolerance_rad,
        options.max_iterations,
        options.max_restarts
    );
    println!();
    println!(
        "| robot (tip)            | solve rate |  mean ms |   p50 ms |   p99 ms |   max ms | restarts | iterations |"
    );
    println!(
        "| ---------------------- | ---------- | -------- | -------- | -------- | -------- | --------- | ---------- |"
    );
    let ur5_figures = run(&ur5, "tool0", None, options, 1);
    print_row("UR5 (tool0)", &ur5_figures);
    let tcp_link = config.tcp.parent_link.clone();
    let arm_figures = run(&arm, &tcp_link, Some(&tcp), options, 2);
    print_row(&format!("rescue_arm ({tcp_link}+tcp)"), &arm_figures);
    println!();
    collision_timings(&ur5, &packages);
    println!();
    println!(
        "{{\"solve_rate\":{:.4},\"mean_ms\":{:.4},\"p99_ms\":{:.4}}}",
        ur5_figures.solve_rate, ur5_figures.mean_ms, ur5_figures.p99_ms
    );
}
