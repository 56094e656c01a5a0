//! Validation and ranking with the project's default arm on an analytic scene: a 7 cm can
//! on the ground in front of the robot.

use std::path::PathBuf;

use grasp_detection::candidates::detect;
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::quality::GeometricScorer;
use grasp_detection::ranking::RankingWeights;
use grasp_detection::synthetic::{cylinder, ground};
use grasp_detection::validate::{GraspValidator, ValidationParams, tcp_pose};
use nalgebra::Point3;
use robot_model::load_robot_config;

fn robot_config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/rescue_arm.toml")
}

/// A 7 cm can, 16 cm high, standing on the floor in reach, and its antipodal candidates.
fn can_on_floor(
    hand: &HandGeometry,
) -> (
    Vec<Point3<f64>>,
    Vec<Point3<f64>>,
    Vec<grasp_detection::candidates::Candidate>,
) {
    let can = cylinder(Point3::new(0.55, 0.05, 0.0), 0.035, 0.16, 6000);
    let floor = ground(0.55, 0.05, 0.0, 0.3, 0.006);
    let params = DetectParams::default();
    let scorer = GeometricScorer {
        friction_cone_deg: params.friction_cone_deg,
        min_viable: params.min_viable,
    };
    let view = Point3::new(0.3, 0.0, 0.8);
    let (cands, _) = detect(&can, &floor, &view, hand, &params, &scorer).unwrap();
    (can, floor, cands)
}

#[test]
fn grasps_on_a_can_are_reachable_collision_free_and_ranked() {
    let (robot, cfg) = load_robot_config(&robot_config(), &[]).unwrap();
    let hand = HandGeometry::default();
    let (can, floor, cands) = can_on_floor(&hand);
    assert!(cands.len() > 50, "{} candidates", cands.len());
    let vparams = ValidationParams {
        budget_ms: 60_000,
        ..ValidationParams::default()
    };
    let mut v = GraspValidator::for_robot_config(
        &robot,
        &cfg,
        &robot_config(),
        hand,
        vparams,
        RankingWeights::default(),
    )
    .unwrap();
    let home = cfg.home_configuration(&robot).unwrap();
    let mut map = can.clone();
    map.extend_from_slice(&floor);
    let (valid, rej) = v.validate(&cands, &map, &home);
    assert!(!valid.is_empty(), "no valid grasp: {rej:?}");
    assert!(
        rej.ik + rej.collision + rej.limits > 0,
        "some candidates must fail on a real arm: {rej:?}"
    );
    let tcp = cfg.tcp.isometry();
    let chain = robot.chain(&cfg.tcp.parent_link, Some(&tcp)).unwrap();
    for g in &valid {
        // The IK solutions put the TCP where the grasp says.
        let (_, at) = chain.jacobian(&g.q_grasp);
        let want = tcp_pose(&g.candidate, &hand);
        assert!((at.translation.vector - want.translation.vector).norm() < 1e-4);
        assert!(at.rotation.angle_to(&want.rotation) < 1e-3);
        assert!(
            robot.within_limits(&g.q_grasp).unwrap() && robot.within_limits(&g.q_pregrasp).unwrap()
        );
        // The pre-grasp backs off along the approach.
        let d = g.base_from_grasp.translation.vector - g.base_from_pregrasp.translation.vector;
        assert!(
            (d.normalize() - g.candidate.approach).norm() < 1e-9 && (d.norm() - 0.10).abs() < 1e-9
        );
        let t = g.terms;
        assert!(t.q_sing > 0.0 && t.q_com > 0.0 && t.q_lim >= 0.0);
        let w = RankingWeights::default();
        assert!(
            (t.q_grasp - t.q_sing * (t.q_gpd - w.lambda_com * t.q_com - w.lambda_lim * t.q_lim))
                .abs()
                < 1e-12
        );
        // Nothing approaches from below the ground.
        assert!(g.candidate.approach.z < 0.3);
    }
    assert!(
        valid
            .windows(2)
            .all(|w| w[0].terms.q_grasp >= w[1].terms.q_grasp),
        "ranked best first"
    );
}

/// The plan check drops exactly the grasps the motion planner cannot plan: a plate over the
/// can, which the validator is not shown, blocks every approach from above.
#[test]
fn the_plan_check_drops_grasps_whose_approach_the_planner_refuses() {
    use grasp_detection::plan_check::{PlanCheck, PlanCheckParams};
    use grasp_detection::validate::Verdict;
    let (robot, cfg) = load_robot_config(&robot_config(), &[]).unwrap();
    let hand = HandGeometry::default();
    let (can, floor, cands) = can_on_floor(&hand);
    let mut v = GraspValidator::for_robot_config(
        &robot,
        &cfg,
        &robot_config(),
        hand,
        ValidationParams {
            budget_ms: 60_000,
            max_valid: 40,
            ..ValidationParams::default()
        },
        RankingWeights::default(),
    )
    .unwrap();
    let home = cfg.home_configuration(&robot).unwrap();
    let mut map = can.clone();
    map.extend_from_slice(&floor);
    let planner_config =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/motion_planner.toml");
    let mut pc = PlanCheck::new(&PlanCheckParams {
        planner_config,
        budget_ms: 60_000,
        ..PlanCheckParams::default()
    })
    .unwrap()
    .expect("a planner config is set");

    pc.prepare(&map, &home);
    let (free, rej) = v.validate_with(&cands, &map, &home, &mut |g| pc.verdict(g));
    assert!(free.len() >= 10, "{rej:?} {:?}", pc.stats());

    // A plate 6 cm over the can's top (0.16 m), 30 cm across: below the pre-grasps of the
    // grasps from above (10 cm back along the approach).
    let plate_z = 0.22;
    let mut blocked = map.clone();
    for i in -50..=50 {
        for j in -50..=50 {
            blocked.push(Point3::new(
                0.55 + i as f64 * 0.003,
                0.05 + j as f64 * 0.003,
                plate_z,
            ));
        }
    }
    pc.prepare(&blocked, &home);
    let (kept, rej) = v.validate_with(&cands, &map, &home, &mut |g| pc.verdict(g));
    let stats = pc.stats();
    assert!(
        stats.refused > 0 && rej.refused as usize == stats.refused,
        "{stats:?} {rej:?}"
    );
    assert!(kept.len() < free.len(), "{} of {}", kept.len(), free.len());
    for g in &kept {
        // Nothing kept comes down through the plate.
        let (a, b) = (
            g.base_from_pregrasp.translation.vector,
            g.base_from_grasp.translation.vector,
        );
        assert!(
            a.z < plate_z - 0.02 && b.z < plate_z - 0.02,
            "approach {a:?} -> {b:?} crosses the plate"
        );
    }
    // Without the check, the validator alone keeps the grasps from above.
    let (unchecked, _) = v.validate_with(&cands, &map, &home, &mut |_| Verdict::Accept);
    assert!(
        unchecked
            .iter()
            .any(|g| g.base_from_pregrasp.translation.vector.z > plate_z),
        "the test needs grasps from above"
    );
}
