//! The planner on the default robot (`config/robots/rescue_arm.*`) in the default clutter
//! scene (`config/scenes/clutter.toml`), with `config/motion_planner.toml`.
//!
//! The dense trajectories are verified by an independent check: the arm driver's Hermite
//! interpolation sampled at its SYNC period (4 ms), each sample's robot geometry tested
//! with `robot_model`'s exact parry queries (`CollisionModel::distance_to_shape`,
//! `in_self_collision`) against the scene's tessellated surfaces (`camera_ingest`'s
//! tessellation as parry triangle meshes) and a floor box — not the planner's spheres and
//! distance grid.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use motion_planner::checker::ArmModel;
use motion_planner::environment::{Environment, GridBuilder, SolidShape};
use motion_planner::setup::{Setup, build_planner, scene_environment};
use motion_planner::timing::{TimedPoint, check_hermite, sample_hermite};
use motion_planner::{GraspGoal, Plan, PlanError, PlannerConfig};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use robot_model::collision::shape_signed_distance;
use robot_model::{CollisionModel, CollisionOptions, load_robot_config};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn config() -> PlannerConfig {
    transport::config::load_toml(&root().join("config/motion_planner.toml")).expect("config")
}

fn setup() -> Setup {
    build_planner(&config(), &root().join("config")).expect("planner")
}

fn clutter() -> Arc<Environment> {
    static ENV: OnceLock<Arc<Environment>> = OnceLock::new();
    ENV.get_or_init(|| {
        scene_environment(&config(), &root().join("config/scenes/clutter.toml"))
            .expect("scene")
            .0
    })
    .clone()
}

/// Name, `base_from_shape`, shape, and its base-frame box.
type SceneShape = (
    String,
    Isometry3<f64>,
    parry3d::shape::SharedShape,
    [f64; 3],
    [f64; 3],
);

/// The independent checker (module docs).
struct Oracle {
    arm: ArmModel,
    model: CollisionModel,
    /// The scene's tessellated primitives and the floor.
    shapes: Vec<SceneShape>,
    exempt: Vec<String>,
}

impl Oracle {
    fn new() -> Oracle {
        let (robot, rc) =
            load_robot_config(&root().join("config/robots/rescue_arm.toml"), &[]).expect("robot");
        let model = rc
            .collision_model(
                &robot,
                &root().join("config/robots/rescue_arm.toml"),
                &CollisionOptions::default(),
            )
            .expect("collision model");
        let arm = ArmModel::new(robot, &config().trajectory_joints).expect("arm");
        let scene =
            camera_ingest::Scene::load(&root().join("config/scenes/clutter.toml")).expect("scene");
        let mut shapes = Vec::new();
        for p in &scene.primitives {
            let mesh = camera_ingest::tessellate::tessellate(&p.shape, 0.001)
                .transformed(&(scene.world_from_base.inverse() * p.world_from_object));
            let verts: Vec<parry3d::math::Vector> = mesh
                .vertices
                .iter()
                .map(|v| parry3d::math::Vector::new(v.x as f32, v.y as f32, v.z as f32))
                .collect();
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for v in &mesh.vertices {
                for a in 0..3 {
                    lo[a] = lo[a].min(v[a]);
                    hi[a] = hi[a].max(v[a]);
                }
            }
            let tri = parry3d::shape::TriMesh::new(verts, mesh.triangles.clone()).expect("trimesh");
            shapes.push((
                p.name.clone(),
                Isometry3::identity(),
                parry3d::shape::SharedShape::new(tri),
                lo,
                hi,
            ));
        }
        // The floor: everything below z = 0 (base frame), as the planner's keep-out.
        shapes.push((
            "floor".into(),
            Isometry3::translation(0.0, 0.0, -1.0),
            parry3d::shape::SharedShape::cuboid(5.0, 5.0, 1.0),
            [-5.0, -5.0, -2.0],
            [5.0, 5.0, 0.0],
        ));
        Oracle {
            arm,
            model,
            shapes,
            exempt: config().collision.environment_exempt_links,
        }
    }

    /// `None` when `cmd` is free of collisions, else what collides.
    fn collision(&self, cmd: &[f64], contact_exempt: &[String]) -> Option<String> {
        let mut q = Vec::new();
        self.arm.full_q(cmd, &mut q);
        let robot = &self.arm.robot;
        if self.model.in_self_collision(robot, &q).expect("self") {
            return Some("self-collision".into());
        }
        let poses = robot.forward_kinematics(&q).expect("fk");
        for g in self.model.geometries() {
            if self.exempt.contains(&g.link_name) || contact_exempt.contains(&g.link_name) {
                continue;
            }
            // Cheap prefilter: the geometry's bounding sphere against each shape's box.
            let aabb = g.shape.compute_local_aabb();
            let r = 0.5 * f64::from((aabb.maxs - aabb.mins).length()) + 0.01;
            let mid = 0.5 * (aabb.mins + aabb.maxs);
            let root_from_geom = poses[g.link] * g.link_from_shape;
            let c =
                root_from_geom * Point3::new(f64::from(mid.x), f64::from(mid.y), f64::from(mid.z));
            for (name, pose, shape, lo, hi) in &self.shapes {
                if !(0..3).all(|a| c[a] + r >= lo[a] && c[a] - r <= hi[a]) {
                    continue;
                }
                let (d, colliding) =
                    shape_signed_distance(&root_from_geom, &*g.shape, pose, &**shape)
                        .expect("distance");
                if colliding || d <= 0.0 {
                    return Some(format!("{} touches {name} ({d:.4} m)", g.link_name));
                }
            }
        }
        None
    }
}

/// Samples `points` as the arm driver does (Hermite, every 4 ms) over `[from_s, to_s]`.
fn driver_samples(points: &[TimedPoint], from_s: f64, to_s: f64) -> Vec<(f64, Vec<f64>)> {
    let n = points[0].q.len();
    let mut out = Vec::new();
    let mut t = from_s;
    loop {
        let mut q = vec![0.0; n];
        sample_hermite(points, t.min(to_s), &mut q);
        out.push((t.min(to_s), q));
        if t >= to_s {
            break;
        }
        t += 0.004;
    }
    out
}

fn assert_within_limits(plan: &Plan, setup: &mut Setup) {
    let r = check_hermite(&plan.points, setup.planner.limits());
    assert!(
        r.velocity_ratio <= 1.0 + 1e-6
            && r.acceleration_ratio <= 1.0 + 1e-6
            && r.position_excess <= 1e-9,
        "{r:?}"
    );
}

/// A start and goal whose straight joint-space edge collides with the scene (so the
/// planner has to go around): the gripper pointing down 12 cm above the ground, once on
/// each side of the pipe (which lies along y at x = 0.6 m, its top at about 0.12 m).
fn blocked_pair(setup: &mut Setup) -> (Vec<f64>, Vec<f64>) {
    let planner = &mut setup.planner;
    let home = setup.home.clone();
    let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
    let at = |x: f64, y: f64| Isometry3::from_parts(Translation3::new(x, y, 0.12), down);
    let a = planner
        .ik_solutions(&at(0.45, -0.1), &home, "start")
        .expect("start IK");
    let b = planner
        .ik_solutions(&at(0.75, -0.15), &home, "goal")
        .expect("goal IK");
    for qa in &a {
        for qb in &b {
            if !planner.checker().motion_valid(qa, qb) {
                return (qa.clone(), qb.clone());
            }
        }
    }
    panic!("every straight edge between the IK solutions is free");
}

#[test]
fn plans_around_an_obstacle_and_the_dense_trajectory_is_collision_free() {
    let mut setup = setup();
    setup.planner.set_environment(clutter());
    let (start, goal) = blocked_pair(&mut setup);
    let oracle = Oracle::new();
    assert_eq!(oracle.collision(&start, &[]), None, "start {start:?}");
    assert_eq!(oracle.collision(&goal, &[]), None, "goal {goal:?}");
    let dof = start.len() - 1;
    let plan = setup
        .planner
        .plan_to_joints(&start, &goal[..dof])
        .expect("plan");
    assert!(!plan.stats.rrt.direct, "the direct edge was blocked");
    assert!(
        plan.waypoints.len() >= 3,
        "a detour has intermediate waypoints"
    );
    let last = plan.points.last().unwrap();
    assert_eq!(last.q, goal);
    assert_eq!(plan.points[0].q, start);
    assert_within_limits(&plan, &mut setup);
    // Somewhere along the straight edge the oracle also finds a collision (the detour was
    // needed), and nowhere along the executed trajectory.
    let straight_hits = (0..=200)
        .filter(|k| {
            let t = *k as f64 / 200.0;
            let q: Vec<f64> = start
                .iter()
                .zip(&goal)
                .map(|(a, b)| a + (b - a) * t)
                .collect();
            oracle.collision(&q, &[]).is_some()
        })
        .count();
    assert!(straight_hits > 0, "the oracle sees the straight edge free");
    for (t, q) in driver_samples(&plan.points, 0.0, plan.duration_s()) {
        if let Some(why) = oracle.collision(&q, &[]) {
            panic!("collision at t = {t:.3} s: {why}");
        }
    }
}

#[test]
fn the_grasp_sequence_runs_in_order_and_stays_free() {
    let mut setup = setup();
    setup.planner.set_environment(clutter());
    // The pipe of the clutter scene, grasped from above at its middle.
    let scene = camera_ingest::Scene::load(&root().join("config/scenes/clutter.toml")).unwrap();
    let pipe = scene.primitives.iter().find(|p| p.name == "pipe").unwrap();
    let axis = pipe.world_from_object.rotation * Vector3::z();
    let centre = pipe.world_from_object.translation.vector;
    let approach = -Vector3::z();
    let closing = axis.cross(&approach).normalize();
    let x = closing.cross(&approach);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, closing, approach]));
    let grasp_pose = Isometry3::from_parts(
        // The TCP (half-way along the fingers) 3 cm above the pipe's axis: the fingertips
        // reach 1 cm below it, and the camera (beside the palm, above the pipe) stays clear.
        Translation3::from(centre + Vector3::new(0.0, 0.0, 0.03)),
        UnitQuaternion::from_rotation_matrix(&rot),
    );
    let goal = GraspGoal {
        base_from_grasp: grasp_pose,
        approach,
        width_m: 0.09,
    };
    let home = setup.home.clone();
    let plan = setup.planner.plan_grasp(&home, &goal).expect("grasp plan");
    let names: Vec<&str> = plan.phases.iter().map(|p| p.name).collect();
    assert_eq!(
        names,
        ["open", "transit", "approach", "close", "lift", "retreat"]
    );
    for w in plan.phases.windows(2) {
        assert_eq!(w[0].end_s, w[1].start_s);
        assert_eq!(w[0].last_waypoint, w[1].first_waypoint);
    }
    assert_within_limits(&plan, &mut setup);
    let cfg = config();
    let dof = home.len();
    let tcp_at = |setup: &Setup, i: usize| setup.planner.tcp_pose(&plan.waypoints[i]);
    let phase = |name: &str| plan.phases.iter().find(|p| p.name == name).unwrap().clone();
    // Pre-grasp above the grasp, then the grasp, the lift, the retreat.
    let pre = tcp_at(&setup, phase("approach").first_waypoint);
    let expect_pre = grasp_pose.translation.vector - approach * cfg.grasp.pregrasp_distance_m;
    assert!((pre.translation.vector - expect_pre).norm() < 1e-4);
    let at_grasp = tcp_at(&setup, phase("approach").last_waypoint);
    assert!((at_grasp.translation.vector - grasp_pose.translation.vector).norm() < 1e-4);
    assert!(at_grasp.rotation.angle_to(&grasp_pose.rotation) < 1e-3);
    let close = phase("close");
    let open_q = plan.waypoints[close.first_waypoint][dof - 1];
    let closed_q = plan.waypoints[close.last_waypoint][dof - 1];
    // Opened as far as it goes, a hair (1e-4 of the travel) inside the limit: a target on
    // the limit itself comes out beyond it after rounding and the arm driver refuses it.
    assert!(
        open_q < 0.05 && (open_q - 0.05).abs() < 1e-5,
        "opened to just inside the gripper's limit: {open_q}"
    );
    assert!((closed_q - 0.5 * (0.09 - cfg.grasp.close_squeeze_m)).abs() < 1e-12);
    assert_eq!(
        plan.waypoints[close.first_waypoint][..dof - 1],
        plan.waypoints[close.last_waypoint][..dof - 1],
        "the arm holds while the gripper closes"
    );
    let lifted = tcp_at(&setup, phase("lift").last_waypoint);
    let expect_lift = grasp_pose.translation.vector + Vector3::z() * cfg.grasp.lift_distance_m;
    assert!((lifted.translation.vector - expect_lift).norm() < 1e-4);
    let retreated = tcp_at(&setup, phase("retreat").last_waypoint);
    let expect_retreat = expect_lift - approach * cfg.grasp.retreat_distance_m;
    assert!((retreated.translation.vector - expect_retreat).norm() < 1e-4);
    // At rest at every phase boundary.
    for p in &plan.phases {
        for t in [p.start_s, p.end_s] {
            let point = plan
                .points
                .iter()
                .find(|x| (x.t - t).abs() < 1e-9)
                .expect("boundary point");
            assert!(
                point.v.iter().all(|v| v.abs() < 1e-12),
                "{} moving at {t}",
                p.name
            );
        }
    }
    // The Cartesian phases stay on their lines (driver samples), and everything is free of
    // collisions (the contact links exempt from the approach on, as planned).
    let oracle = Oracle::new();
    for (name, from, to) in [
        ("approach", expect_pre, grasp_pose.translation.vector),
        ("lift", grasp_pose.translation.vector, expect_lift),
        ("retreat", expect_lift, expect_retreat),
    ] {
        let p = phase(name);
        for (t, q) in driver_samples(&plan.points, p.start_s, p.end_s) {
            let tcp = setup.planner.tcp_pose(&q).translation.vector;
            let d = motion_planner::cartesian::distance_to_segment(
                &Point3::from(tcp),
                &Point3::from(from),
                &Point3::from(to),
            );
            assert!(
                d <= cfg.cartesian.tolerance_m + 1e-6,
                "{name} at {t:.3} s: {d:.5} m off the line"
            );
        }
    }
    let transit_end = phase("transit").end_s;
    for (t, q) in driver_samples(&plan.points, 0.0, plan.duration_s()) {
        let exempt = if t <= transit_end {
            &[][..]
        } else {
            &cfg.grasp.contact_links[..]
        };
        if let Some(why) = oracle.collision(&q, exempt) {
            panic!("collision at t = {t:.3} s: {why}");
        }
    }
}

/// A box between two configurations: the edge through it is refused although both ends
/// are free, an edge beside it is accepted, and the refusal does not depend on where the
/// samples fall (the box is thinner than a naive joint step would resolve).
#[test]
fn edges_through_an_obstacle_are_refused() {
    let mut setup = setup();
    let planner = &mut setup.planner;
    let home = setup.home.clone();
    let tcp = planner.tcp_pose(&home).translation.vector;
    // A 1 cm thin plate across the TCP's path when the shoulder yaws by 0.6 rad.
    let mut yawed = home.clone();
    yawed[0] += 0.6;
    let tcp_yawed = planner.tcp_pose(&yawed).translation.vector;
    let mid = 0.5 * (tcp + tcp_yawed);
    let dir = (tcp_yawed - tcp).normalize();
    let rot = UnitQuaternion::rotation_between(&Vector3::x(), &dir).unwrap();
    let mut b = GridBuilder::new([-1.4, -1.4, -0.2], [1.6, 1.4, 1.6], 0.02, 0.2);
    b.add_shape(
        &Isometry3::from_parts(Translation3::from(mid), rot),
        &SolidShape::Box {
            half_extents_m: [0.005, 0.1, 0.1],
        },
    );
    let env = Arc::new(Environment {
        grid: Some(b.build().0),
        floor_z_m: Some(0.0),
    });
    planner.set_environment(env);
    let checker = planner.checker();
    assert!(checker.state_valid(&home));
    assert!(checker.state_valid(&yawed));
    assert!(
        !checker.motion_valid(&home, &yawed),
        "the edge passes through the plate"
    );
    assert!(!checker.motion_valid(&yawed, &home), "in both directions");
    // Yawing the other way stays clear.
    let mut other = home.clone();
    other[0] -= 0.6;
    assert!(checker.motion_valid(&home, &other));
    // Sample spacing: no sphere centre moves more than edge_step_m between samples.
    let n = checker.edge_samples(&home, &yawed);
    let lever: f64 = checker.lever_arms()[0];
    assert!(lever * 0.6 / n as f64 <= config().collision.edge_step_m + 1e-12);
    // The lever bound holds: the TCP (inside the gripper's spheres' hull) moves at most
    // lever * angle (plus the sphere offset) between yaw samples.
    let moved = (tcp_yawed - tcp).norm();
    assert!(moved <= lever * 0.6 + 0.2, "{moved} vs {}", lever * 0.6);
}

#[test]
fn a_colliding_goal_and_start_are_reported() {
    let mut setup = setup();
    setup.planner.set_environment(clutter());
    let home = setup.home.clone();
    let dof = home.len() - 1;
    // Shoulder pitched far forward and elbow straight: the arm lies in the ground.
    let mut down = home.clone();
    down[1] = 1.9;
    down[2] = 0.0;
    match setup.planner.plan_to_joints(&home, &down[..dof]) {
        Err(PlanError::GoalInvalid(why)) => assert!(why.contains("environment"), "{why}"),
        other => panic!("expected GoalInvalid, got {other:?}"),
    }
    match setup.planner.plan_to_joints(&down, &home[..dof]) {
        Err(PlanError::StartInvalid(_)) => {}
        other => panic!("expected StartInvalid, got {other:?}"),
    }
    // A pose goal: the TCP 20 cm above its home pose is reachable.
    let mut target = setup.planner.tcp_pose(&home);
    target.translation.vector.z += 0.2;
    let plan = setup
        .planner
        .plan_to_pose(&home, &target)
        .expect("pose plan");
    let end = setup.planner.tcp_pose(&plan.points.last().unwrap().q);
    assert!((end.translation.vector - target.translation.vector).norm() < 1e-4);
}

#[test]
fn the_trajectory_message_is_filled() {
    let mut setup = setup();
    setup.planner.set_environment(clutter());
    let home = setup.home.clone();
    let mut goal = home.clone();
    goal[0] += 0.5;
    let plan = setup
        .planner
        .plan_to_joints(&home, &goal[..home.len() - 1])
        .unwrap();
    let mut msg: Box<shared_types::JointTrajectory> = bytemuck::zeroed_box();
    motion_planner::message::fill_trajectory(&plan, 42, 0, "base_link", &mut msg).unwrap();
    assert_eq!(msg.trajectory_id, 42);
    assert_eq!(msg.joint_count, 7);
    assert_eq!(msg.point_count as usize, plan.points.len());
    let pts = msg.valid_points();
    assert!(
        pts.windows(2)
            .all(|w| w[1].time_from_start_ns > w[0].time_from_start_ns)
    );
    assert_eq!(pts[0].position[..7], home[..]);
    assert_eq!(pts.last().unwrap().position[..7], goal[..]);
    assert_eq!(msg.header.frame_id.as_str(), "base_link");
}
