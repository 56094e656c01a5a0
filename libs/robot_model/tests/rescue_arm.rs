//! The project's default arm, `config/robots/rescue_arm.{urdf,toml,srdf}`.

mod common;

use std::path::PathBuf;

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use robot_model::{
    CollisionModel, CollisionOptions, ConfigError, IkOptions, IkSolver, JointKind, Robot,
    RobotConfig, load_robot_config,
};

fn config_path() -> PathBuf {
    common::config_robots_dir().join("rescue_arm.toml")
}

fn load() -> (Robot, RobotConfig) {
    load_robot_config(&config_path(), &[]).unwrap_or_else(|e| panic!("{e}"))
}

const ARM: [&str; 6] = [
    "shoulder_yaw_joint",
    "shoulder_pitch_joint",
    "elbow_joint",
    "wrist_roll_joint",
    "wrist_pitch_joint",
    "flange_roll_joint",
];

#[test]
fn loads_with_the_expected_structure_and_limits() {
    let (robot, config) = load();
    assert_eq!(robot.name(), "rescue_arm");
    assert_eq!(robot.root_link(), "base_link");
    let mut names = ARM.to_vec();
    names.extend(["finger_left_joint", "finger_right_joint"]);
    assert_eq!(robot.joint_names(), names);
    assert_eq!(robot.dof(), 8);
    for (name, limits) in robot.joint_names().iter().zip(robot.joint_limits()) {
        let joint = robot.joint(name).unwrap();
        assert!(limits.is_bounded() && limits.lower < limits.upper, "{name}");
        assert!(limits.velocity > 0.0 && limits.effort > 0.0, "{name}");
        if name.starts_with("finger") {
            assert_eq!(joint.kind, JointKind::Prismatic);
            assert_eq!(
                (limits.lower, limits.upper),
                (0.0, 0.05),
                "{name}: 0..0.05 m per finger"
            );
        } else {
            assert_eq!(joint.kind, JointKind::Revolute);
        }
    }
    let mimics = robot.mimic_joints();
    assert_eq!(mimics.len(), 1);
    assert_eq!(
        (mimics[0].0, mimics[0].2),
        (7, 6),
        "right finger follows the left one"
    );
    // Arm mass of a rescue-robot manipulator (not a toy, not an industrial arm).
    let mass = robot.total_mass_kg();
    assert!((10.0..30.0).contains(&mass), "{mass} kg");
    for link in robot.links() {
        let inertial = link.inertial.as_ref();
        let massless = ["tool0", "camera_optical"].contains(&link.name.as_str());
        assert_eq!(inertial.is_none(), massless, "{}", link.name);
        if let Some(i) = inertial {
            let eig = i.inertia_kgm2.symmetric_eigenvalues();
            assert!(
                eig.iter().all(|v| *v > 0.0),
                "{}: inertia not positive definite",
                link.name
            );
            // Triangle inequality of principal moments (physically realisable).
            let (a, b, c) = (eig[0], eig[1], eig[2]);
            assert!(a + b >= c && a + c >= b && b + c >= a, "{}", link.name);
        }
    }
    assert_eq!(config.tcp.parent_link, "tool0");
}

#[test]
fn fk_is_sane_reach_and_geometry() {
    let (robot, config) = load();
    let zero = vec![0.0; robot.dof()];
    // Straight up: 0.12 base + 0.14 shoulder + 0.45 + 0.22 + 0.18 + 0.08 + 0.03.
    let tool0 = robot.link_pose(&zero, "tool0").unwrap();
    assert!((tool0.translation.vector - Vector3::new(0.0, 0.0, 1.22)).norm() < 1e-12);
    // Reach from the shoulder pitch axis to the TCP: 0.9..1.1 m.
    let shoulder = robot
        .link_pose(&zero, "upper_arm_link")
        .unwrap()
        .translation
        .vector;
    let tcp = (tool0 * config.flange_from_tcp()).translation.vector;
    let reach = (tcp - shoulder).norm();
    assert!((0.9..=1.1).contains(&reach), "reach {reach} m");
    // Shoulder pitch of +90 degrees lays the arm along +x at shoulder height.
    let mut q = zero.clone();
    q[1] = std::f64::consts::FRAC_PI_2;
    let flange = robot.link_pose(&q, "tool0").unwrap().translation.vector;
    assert!(
        (flange - Vector3::new(0.96, 0.0, 0.26)).norm() < 1e-12,
        "{flange}"
    );
    // Fingers: inner faces 2q apart, outer faces 2q + 2 x 0.01 (GPD: outer diameter 0.12 m).
    let model = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
    for opening_q in [0.0, 0.025, 0.05] {
        let mut q = zero.clone();
        q[6] = opening_q;
        robot.apply_mimic(&mut q).unwrap();
        let poses = model.geometry_poses(&robot, &q).unwrap();
        let y_of = |name: &str| {
            let i = model
                .geometries()
                .iter()
                .position(|g| g.name == name)
                .unwrap();
            poses[i].translation.vector.y
        };
        let (left, right) = (y_of("finger_left_link_0"), y_of("finger_right_link_0"));
        // Box centres sit half a finger width (0.005 m) outside the inner faces.
        assert!(((left - right) - (2.0 * opening_q + 0.01)).abs() < 1e-12);
        assert!(((left - right) + 0.01 - (2.0 * opening_q + 0.02)).abs() < 1e-12);
    }
    // Centre of mass at home: in front of the base, below the raised arm's flange.
    let home = config.home_configuration(&robot).unwrap();
    let com = robot.center_of_mass(&home).unwrap();
    let flange = robot.link_pose(&home, "tool0").unwrap().translation.vector;
    assert!(
        com.x > 0.0 && com.x < flange.x && com.z > 0.0 && com.z < 0.8,
        "{com}"
    );
}

#[test]
fn camera_looks_along_the_tool_axis_and_matches_the_hand_eye_config() {
    let (robot, config) = load();
    assert_eq!(config.hand_eye.camera_frame, "camera_optical");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut configurations = vec![config.home_configuration(&robot).unwrap()];
    configurations.extend((0..50).map(|_| robot.random_configuration(&mut rng)));
    for q in &configurations {
        let flange = robot.link_pose(q, &config.hand_eye.parent_link).unwrap();
        let camera = robot.link_pose(q, "camera_optical").unwrap();
        let tcp = flange * config.flange_from_tcp();
        // Optical z (viewing direction) parallel to the tool's approach axis (z).
        let view = camera.rotation * Vector3::z();
        let approach = tcp.rotation * Vector3::z();
        assert!(view.dot(&approach) > 1.0 - 1e-12, "{view} vs {approach}");
        // URDF camera chain == TOML hand-eye transform.
        let from_config = flange * config.flange_from_camera();
        assert!((from_config.to_homogeneous() - camera.to_homogeneous()).norm() < 1e-12);
        // The TCP (between the fingertips) is in front of the camera, below the image centre
        // (+y); a grasp target 0.25 m beyond it lies inside the D435 depth view cone (HFOV 87
        // degrees, VFOV 58 degrees) and beyond its minimum range (~0.2 m).
        let tcp_in_camera = camera.inverse() * Point3::from(tcp.translation.vector);
        assert!(
            tcp_in_camera.z > 0.02 && tcp_in_camera.y > 0.0,
            "{tcp_in_camera}"
        );
        let target = tcp * Point3::new(0.0, 0.0, 0.25);
        let target_in_camera = camera.inverse() * target;
        assert!(target_in_camera.z > 0.2);
        assert!(target_in_camera.x.abs() / target_in_camera.z < (43.5f64).to_radians().tan());
        assert!(target_in_camera.y.abs() / target_in_camera.z < (29.0f64).to_radians().tan());
    }
}

#[test]
fn home_is_collision_free_and_a_folded_arm_is_not() {
    let (robot, config) = load();
    let home = config.home_configuration(&robot).unwrap();
    assert!(robot.within_limits(&home).unwrap());
    let with_srdf = config
        .collision_model(&robot, &config_path(), &CollisionOptions::default())
        .unwrap();
    let adjacency_only = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
    for model in [&with_srdf, &adjacency_only] {
        let report = model.self_collision(&robot, &home).unwrap();
        assert!(!report.any_collision);
        assert!(
            report.min_distance_m > 0.01,
            "home clearance {} m",
            report.min_distance_m
        );
        assert!(!model.in_self_collision(&robot, &home).unwrap());
    }
    // Closed gripper: the fingers touch, which the SRDF (not the adjacency default) allows.
    let mut closed = home.clone();
    closed[6] = 0.0;
    robot.apply_mimic(&mut closed).unwrap();
    assert!(!with_srdf.in_self_collision(&robot, &closed).unwrap());
    assert!(adjacency_only.in_self_collision(&robot, &closed).unwrap());
    // Elbow folded, wrist pitched back: the gripper hits the upper arm.
    let folded = [0.0, -0.3, 2.6, 0.0, 2.0, 0.0, 0.02, 0.02];
    let report = with_srdf.self_collision(&robot, &folded).unwrap();
    assert!(report.any_collision);
    let hits: Vec<_> = with_srdf
        .link_pair_distances(&robot, &report)
        .into_iter()
        .filter(|p| p.colliding)
        .collect();
    assert!(hits.iter().all(|p| p.distance_m <= 0.0), "{hits:?}");
    assert!(
        hits.iter()
            .any(|p| [p.link1.as_str(), p.link2.as_str()].contains(&"upper_arm_link")),
        "{hits:?}"
    );
}

#[test]
fn ik_round_trip_to_the_tcp() {
    let (robot, config) = load();
    let tcp = config.flange_from_tcp();
    let options = config.ik.options();
    let mut solver = IkSolver::new(&robot, "tool0", Some(&tcp), options).unwrap();
    let chain = robot.chain("tool0", Some(&tcp)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let home = config.home_configuration(&robot).unwrap();
    for _ in 0..50 {
        let q = robot.random_configuration(&mut rng);
        let target = chain.tip_pose(&q);
        let solution = solver.solve(&target, &home).unwrap();
        assert!(solution.stats.converged, "{:?}", solution.stats);
        let reached = chain.tip_pose(&solution.q);
        assert!(
            (reached.translation.vector - target.translation.vector).norm()
                <= options.position_tolerance_m
        );
        assert!(reached.rotation.angle_to(&target.rotation) <= options.orientation_tolerance_rad);
        assert!(robot.within_limits(&solution.q).unwrap());
        // Fingers are not on the chain: they keep the seed's values.
        assert_eq!(&solution.q[6..], &home[6..]);
    }
}

/// `text` with `from` replaced by `to`; fails if `from` is not there (a silent no-op would
/// make the error tests vacuous).
fn replaced(text: &str, from: &str, to: &str) -> String {
    assert!(
        text.contains(from),
        "rescue_arm.toml no longer contains {from:?}"
    );
    text.replace(from, to)
}

#[test]
fn config_errors_name_file_key_and_line() {
    let path = config_path();
    let text = std::fs::read_to_string(&path).unwrap();
    let short = replaced(
        &text,
        "translation_m = [0.04, 0.0, 0.0325]",
        "translation_m = [0.04, 0.0]",
    );
    let err = RobotConfig::parse(&short, &path).unwrap_err().to_string();
    let line = short
        .lines()
        .position(|l| l.starts_with("translation_m = [0.04, 0.0]"))
        .unwrap()
        + 1;
    assert!(
        err.starts_with(&format!(
            "{}: key `hand_eye.translation_m`: invalid length 2",
            path.display()
        )),
        "{err}"
    );
    assert!(err.ends_with(&format!("(line {line})")), "{err}");

    let unknown = replaced(&text, "[tcp]\n", "[tcp]\nlength_m = 3\n");
    let err = RobotConfig::parse(&unknown, &path).unwrap_err().to_string();
    assert!(err.contains("length_m") && err.contains("tcp"), "{err}");

    let wrong_type = replaced(&text, "max_iterations = 25", "max_iterations = \"many\"");
    let err = RobotConfig::parse(&wrong_type, &path).unwrap_err();
    assert!(
        matches!(&err, ConfigError::Invalid { key, .. } if key == "ik.max_iterations"),
        "{err}"
    );

    let bad_tol = replaced(
        &text,
        "position_tolerance_m = 1e-5",
        "position_tolerance_m = -1.0",
    );
    let err = RobotConfig::parse(&bad_tol, &path).unwrap_err().to_string();
    assert!(
        err.contains("ik.position_tolerance_m") && err.contains("-1"),
        "{err}"
    );

    let (robot, _) = load();
    let bad_home = replaced(
        &text,
        "elbow_joint = 1.4",
        "elbow_joint = 1.4\nknee_joint = 0.1",
    );
    let config = RobotConfig::parse(&bad_home, &path).unwrap();
    let err = config.validate(&robot, &path).unwrap_err().to_string();
    assert!(
        err.contains("home.knee_joint") && err.contains("no movable joint"),
        "{err}"
    );
    let out_of_range = replaced(&text, "elbow_joint = 1.4", "elbow_joint = 3.0");
    let err = RobotConfig::parse(&out_of_range, &path)
        .unwrap()
        .validate(&robot, &path)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("home.elbow_joint") && err.contains("outside"),
        "{err}"
    );

    let missing = std::env::temp_dir().join("robot_model_no_such_config.toml");
    let err = RobotConfig::load(&missing).unwrap_err().to_string();
    assert!(err.contains("robot_model_no_such_config.toml"), "{err}");
}

#[test]
fn ik_options_defaults_are_trac_ik_tolerances() {
    let o = IkOptions::default();
    assert_eq!(
        (o.position_tolerance_m, o.orientation_tolerance_rad),
        (1e-5, 1e-5)
    );
}

#[test]
fn named_positions_fill_the_robot_order_and_the_mimic_finger_follows() {
    let (robot, _) = load();
    let names = robot.joint_names();
    let mut q = vec![0.0; robot.dof()];
    // The drives' order reversed, without the mimic finger, plus a name the robot lacks.
    let named: Vec<(&str, f64)> = names
        .iter()
        .enumerate()
        .rev()
        .filter(|(_, n)| **n != "finger_right_joint")
        .map(|(i, n)| (*n, 0.01 * (i + 1) as f64))
        .chain([("no_such_joint", 9.0)])
        .collect();
    let found = robot.set_named_positions(named, &mut q).unwrap();
    assert_eq!(found, robot.dof() - 1);
    let left = names
        .iter()
        .position(|n| *n == "finger_left_joint")
        .unwrap();
    let right = names
        .iter()
        .position(|n| *n == "finger_right_joint")
        .unwrap();
    for (i, v) in q.iter().enumerate().filter(|(i, _)| *i != right) {
        assert!((v - 0.01 * (i + 1) as f64).abs() < 1e-12, "joint {i}");
    }
    let (_, rule, leader) = robot.mimic_joints()[0];
    assert_eq!(leader, left);
    assert!((q[right] - (rule.multiplier * q[left] + rule.offset)).abs() < 1e-12);
    assert!(robot.set_named_positions([], &mut [0.0; 2]).is_err());
}
