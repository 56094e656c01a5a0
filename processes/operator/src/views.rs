//! Exploration view poses: camera poses on a spherical cap around the area of interest, each
//! looking at the area's centre, kept when the arm reaches them (IK of the camera frame) and
//! is then free of self-collision and outside the area's sphere.
//!
//! The camera frame follows the arm as in camera ingest: `world_from_camera = world_from_base
//! · base_from_flange(q) · flange_from_camera`, where the flange is the hand-eye's parent link
//! and `flange_from_camera` the hand-eye transform of the robot config. The camera frame is
//! the optical frame (x right, y down, z forward). The rotation about the optical axis does not
//! change what the camera sees, so `roll_steps` rotations are tried for IK.
//!
//! The directions come from [`view_directions`]: with `order = "nbv"` a Fibonacci spiral over
//! the cap ([`cap_directions`], evenly spread, visited by information gain), with `order =
//! "random"` the paper's random view poses ([`random_cap_directions`]: uniform on the cap's
//! area, seeded by `seed`, visited as drawn). Either way each direction goes through the same
//! IK and collision filtering ([`plan_views_along`]).

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use robot_model::{CollisionModel, IkOptions, IkSolver, Robot};

use crate::config::{ExplorationOrder, ExplorationSection};
use crate::procedure::AreaOfInterest;

/// A view pose that the arm can reach.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewPose {
    /// Index of the direction on the cap it was sampled from.
    pub index: usize,
    /// Camera optical frame in the world frame.
    pub world_from_camera: Isometry3<f64>,
    /// Joint vector reaching it, robot joint order.
    pub q: Vec<f64>,
}

/// Why a sampled direction gave no view.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejected {
    /// Index of the direction on the cap.
    pub index: usize,
    /// Why (of the last roll tried).
    pub reason: String,
}

/// The result of [`plan_views`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewSet {
    /// Reachable views in sampling order.
    pub views: Vec<ViewPose>,
    /// Directions without a feasible view.
    pub rejected: Vec<Rejected>,
}

/// View generation could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// The robot model refused (unknown link, joint count).
    #[error(transparent)]
    Robot(#[from] robot_model::RobotError),
    /// The IK solver could not be built.
    #[error(transparent)]
    Ik(#[from] robot_model::IkError),
    /// A collision query failed.
    #[error(transparent)]
    Collision(#[from] robot_model::CollisionError),
}

/// The arm as far as view planning needs it.
#[derive(Debug)]
pub struct ViewArm<'a> {
    /// The robot model.
    pub robot: &'a Robot,
    /// Collision model for self-collision and the area check.
    pub collision: &'a CollisionModel,
    /// The hand-eye's parent link (the flange).
    pub flange_link: &'a str,
    /// `flange_from_camera` (optical frame).
    pub flange_from_camera: Isometry3<f64>,
    /// The robot base in the world frame.
    pub world_from_base: Isometry3<f64>,
    /// IK settings (restarts are taken from the exploration section).
    pub ik: IkOptions,
}

/// Any rotation taking +z to `axis`.
fn rotation_to(axis: Vector3<f64>) -> UnitQuaternion<f64> {
    let axis = Unit::new_normalize(axis);
    UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

/// `n` unit directions spread over the cap of half angle `half_angle_rad` around `axis`
/// (a Fibonacci spiral on the cap: equal area per direction, the first near the axis).
pub fn cap_directions(
    n: usize,
    half_angle_rad: f64,
    axis: Vector3<f64>,
) -> Vec<Unit<Vector3<f64>>> {
    let to_axis = rotation_to(axis);
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let cos_min = half_angle_rad.cos();
    (0..n)
        .map(|i| {
            let cos_t = 1.0 - (1.0 - cos_min) * (i as f64 + 0.5) / n as f64;
            let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
            let phi = golden * i as f64;
            let local = Vector3::new(sin_t * phi.cos(), sin_t * phi.sin(), cos_t);
            Unit::new_normalize(to_axis * local)
        })
        .collect()
}

/// `n` unit directions drawn independently and uniformly over the area of the cap of half
/// angle `half_angle_rad` around `axis` (Archimedes: on a sphere, area is uniform in the
/// height, so `cos θ` is uniform in `[cos half_angle, 1]` and the azimuth in `[0, 2π)`).
/// Continuing to draw from the same `rng` gives further directions of the same distribution.
pub fn random_cap_directions(
    n: usize,
    half_angle_rad: f64,
    axis: Vector3<f64>,
    rng: &mut impl Rng,
) -> Vec<Unit<Vector3<f64>>> {
    let to_axis = rotation_to(axis);
    let cos_min = half_angle_rad.cos();
    (0..n)
        .map(|_| {
            let cos_t = 1.0 - (1.0 - cos_min) * rng.random::<f64>();
            let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
            let phi = std::f64::consts::TAU * rng.random::<f64>();
            let local = Vector3::new(sin_t * phi.cos(), sin_t * phi.sin(), cos_t);
            Unit::new_normalize(to_axis * local)
        })
        .collect()
}

/// The random generator of `order = "random"` for `seed` (ChaCha8: the same on every
/// platform).
pub fn direction_rng(seed: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed)
}

/// The `params.views` directions of the configured order: the spiral for `"nbv"`, the seeded
/// random draw for `"random"`.
pub fn view_directions(params: &ExplorationSection) -> Vec<Unit<Vector3<f64>>> {
    let half = params.cap_half_angle_deg.to_radians();
    let axis = Vector3::from(params.cap_axis);
    match params.order {
        ExplorationOrder::Nbv => cap_directions(params.views, half, axis),
        ExplorationOrder::Random => {
            random_cap_directions(params.views, half, axis, &mut direction_rng(params.seed))
        }
    }
}

/// The optical frame at `eye` looking at `target` (z forward), image "down" (y) along the
/// world's `-up` as far as possible, then rotated by `roll_rad` about the optical axis.
pub fn look_at(
    eye: Point3<f64>,
    target: Point3<f64>,
    up: Vector3<f64>,
    roll_rad: f64,
) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let mut up_perp = up - z * up.dot(&z);
    if up_perp.norm() < 1e-6 {
        // Looking along `up`: take any perpendicular direction as image up.
        let alt = if z.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        up_perp = alt - z * alt.dot(&z);
    }
    let y = -up_perp.normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_basis_unchecked(&[x, y, z]);
    let rot = UnitQuaternion::from_rotation_matrix(&r)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_rad);
    Isometry3::from_parts(Translation3::from(eye.coords), rot)
}

/// The camera pose at joint vector `q`.
pub fn camera_pose(arm: &ViewArm<'_>, q: &[f64]) -> Result<Isometry3<f64>, ViewError> {
    Ok(arm.world_from_base * arm.robot.link_pose(q, arm.flange_link)? * arm.flange_from_camera)
}

/// Plans the view poses of `aoi`: the `params.views` directions of [`view_directions`] (the
/// configured order), each at `params.distance_m` from the centre looking at it; IK from
/// `seed` (then from the previous solution), kept when collision-free and every link is
/// `link_clearance_m` outside the area.
pub fn plan_views(
    arm: &ViewArm<'_>,
    aoi: &AreaOfInterest,
    params: &ExplorationSection,
    seed: &[f64],
) -> Result<ViewSet, ViewError> {
    plan_views_along(arm, aoi, params, &view_directions(params), seed)
}

/// [`plan_views`] for the given unit directions (from the centre to the camera); a view's
/// and a rejection's `index` is the position in `dirs`.
pub fn plan_views_along(
    arm: &ViewArm<'_>,
    aoi: &AreaOfInterest,
    params: &ExplorationSection,
    dirs: &[Unit<Vector3<f64>>],
    seed: &[f64],
) -> Result<ViewSet, ViewError> {
    let mut ik = arm.ik;
    ik.max_restarts = params.ik_max_restarts;
    let mut solver = IkSolver::new(
        arm.robot,
        arm.flange_link,
        Some(&arm.flange_from_camera),
        ik,
    )?;
    let base_from_world = arm.world_from_base.inverse();
    let centre = Point3::from(aoi.center_m);
    let centre_in_base = base_from_world * centre;
    let up = Vector3::from(params.cap_axis).normalize();
    let mut set = ViewSet::default();
    let mut seed = seed.to_vec();
    for (index, d) in dirs.iter().enumerate() {
        let eye = centre + d.into_inner() * params.distance_m;
        let mut reason = String::from("no roll tried");
        let mut found = None;
        for k in 0..params.roll_steps {
            let roll = std::f64::consts::TAU * k as f64 / params.roll_steps as f64;
            let world_from_camera = look_at(eye, centre, up, roll);
            let target = base_from_world * world_from_camera;
            let sol = solver.solve(&target, &seed)?;
            if !sol.stats.converged {
                reason = format!(
                    "no IK solution (best {:.3} m, {:.3} rad off)",
                    sol.stats.position_error_m, sol.stats.orientation_error_rad
                );
                continue;
            }
            if arm.collision.in_self_collision(arm.robot, &sol.q)? {
                reason = "the arm collides with itself".into();
                continue;
            }
            let dists = arm
                .collision
                .distance_to_points(arm.robot, &sol.q, &[centre_in_base])?;
            if let Some(l) = dists
                .iter()
                .filter(|l| l.distance_m.is_finite())
                .find(|l| l.distance_m < aoi.radius_m + params.link_clearance_m)
            {
                reason = format!(
                    "link {} would enter the area ({:.3} m from its centre)",
                    l.link_name, l.distance_m
                );
                continue;
            }
            found = Some(ViewPose {
                index,
                world_from_camera,
                q: sol.q,
            });
            break;
        }
        match found {
            Some(v) => {
                seed.clone_from(&v.q);
                set.views.push(v);
            }
            None => set.rejected.push(Rejected { index, reason }),
        }
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn cap_directions_stay_in_the_cap() {
        let axis = Vector3::new(0.0, 1.0, 1.0);
        let dirs = cap_directions(12, 40f64.to_radians(), axis);
        assert_eq!(dirs.len(), 12);
        let a = axis.normalize();
        for d in &dirs {
            let angle = d.dot(&a).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle <= 40.0 + 1e-9, "{angle}");
        }
        // Spread: no two directions coincide.
        for i in 0..dirs.len() {
            for j in i + 1..dirs.len() {
                assert!(dirs[i].dot(&dirs[j]) < 0.9999);
            }
        }
        // A zero-angle cap is the axis itself.
        let d = cap_directions(1, 0.0, Vector3::z());
        assert!((d[0].into_inner() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn random_cap_directions_are_uniform_on_the_cap() {
        let axis = Vector3::new(1.0, 0.0, 1.0);
        let a = axis.normalize();
        let half = 50f64.to_radians();
        let dirs = random_cap_directions(4000, half, axis, &mut direction_rng(3));
        let cos_min = half.cos();
        let mut heights = Vec::new();
        for d in &dirs {
            let c = d.dot(&a);
            assert!(c >= cos_min - 1e-12, "outside the cap: {c}");
            heights.push((1.0 - c) / (1.0 - cos_min));
        }
        // Uniform area = uniform height: each quarter of the height holds about a quarter.
        for q in 0..4 {
            let lo = q as f64 / 4.0;
            let n = heights
                .iter()
                .filter(|h| **h >= lo && **h < lo + 0.25)
                .count();
            assert!((850..=1150).contains(&n), "quarter {q}: {n}");
        }
        // Azimuth: the mean direction lies on the axis.
        let mean = dirs.iter().map(|d| d.into_inner()).sum::<Vector3<f64>>() / 4000.0;
        assert!((mean.normalize() - a).norm() < 0.03, "{mean:?}");
        // The same seed draws the same directions, another seed others.
        let again = random_cap_directions(5, half, axis, &mut direction_rng(3));
        assert_eq!(&again[..], &dirs[..5]);
        let other = random_cap_directions(5, half, axis, &mut direction_rng(4));
        assert_ne!(&other[..], &dirs[..5]);
    }

    #[test]
    fn view_directions_follow_the_order() {
        let mut p = ExplorationSection {
            views: 7,
            ..Default::default()
        };
        let spiral = view_directions(&p);
        assert_eq!(
            spiral,
            cap_directions(7, p.cap_half_angle_deg.to_radians(), Vector3::z())
        );
        p.order = ExplorationOrder::Random;
        let r1 = view_directions(&p);
        assert_eq!(r1.len(), 7);
        assert_ne!(r1, spiral);
        assert_eq!(view_directions(&p), r1);
        p.seed = 2;
        assert_ne!(view_directions(&p), r1);
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let eye = Point3::new(0.3, -0.2, 0.5);
        let target = Point3::new(0.6, 0.0, 0.0);
        for roll in [0.0, 1.0, 3.0] {
            let t = look_at(eye, target, Vector3::z(), roll);
            let z = t.rotation * Vector3::z();
            assert!((z - (target - eye).normalize()).norm() < 1e-12);
            assert!((t.translation.vector - eye.coords).norm() < 1e-12);
        }
        // Without roll, image down (y) has a downward world component.
        let t = look_at(eye, target, Vector3::z(), 0.0);
        assert!((t.rotation * Vector3::y()).z < 0.0);
        // Straight down is handled.
        let t = look_at(
            Point3::new(0.0, 0.0, 1.0),
            Point3::origin(),
            Vector3::z(),
            0.0,
        );
        assert!(((t.rotation * Vector3::z()) + Vector3::z()).norm() < 1e-12);
    }

    pub(crate) fn rescue_arm() -> (Robot, robot_model::RobotConfig, CollisionModel) {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/rescue_arm.toml");
        let (robot, cfg) = robot_model::load_robot_config(&path, &[]).unwrap();
        let col = cfg
            .collision_model(&robot, &path, &Default::default())
            .unwrap();
        (robot, cfg, col)
    }

    #[test]
    fn views_of_a_reachable_area_are_feasible_and_look_at_it() {
        let (robot, cfg, col) = rescue_arm();
        let arm = ViewArm {
            robot: &robot,
            collision: &col,
            flange_link: &cfg.hand_eye.parent_link,
            flange_from_camera: cfg.flange_from_camera(),
            world_from_base: Isometry3::identity(),
            ik: cfg.ik.options(),
        };
        let aoi = AreaOfInterest {
            center_m: [0.55, 0.0, 0.05],
            radius_m: 0.12,
        };
        let seed = cfg.home_configuration(&robot).unwrap();
        let centre = Point3::from(aoi.center_m);
        // Both orders' directions pass the same filter.
        for order in [ExplorationOrder::Nbv, ExplorationOrder::Random] {
            let params = ExplorationSection {
                views: 6,
                order,
                distance_m: 0.4,
                cap_half_angle_deg: 40.0,
                ..Default::default()
            };
            let set = plan_views(&arm, &aoi, &params, &seed).unwrap();
            assert_eq!(set.views.len() + set.rejected.len(), 6);
            assert!(
                set.views.len() >= 3,
                "{order:?}: too few feasible views: {:?}",
                set.rejected
            );
            let dirs = view_directions(&params);
            for v in &set.views {
                let eye = centre + dirs[v.index].into_inner() * 0.4;
                assert!((v.world_from_camera.translation.vector - eye.coords).norm() < 1e-9);
            }
            check_views(&arm, &robot, &col, &set, centre);
        }
    }

    fn check_views(
        arm: &ViewArm<'_>,
        robot: &Robot,
        col: &CollisionModel,
        set: &ViewSet,
        centre: Point3<f64>,
    ) {
        for v in &set.views {
            let cam = camera_pose(arm, &v.q).unwrap();
            assert!(
                (cam.translation.vector - v.world_from_camera.translation.vector).norm() < 1e-3
            );
            let z = cam.rotation * Vector3::z();
            let to_centre = (centre - Point3::from(cam.translation.vector)).normalize();
            assert!(
                z.dot(&to_centre) > 0.999,
                "camera does not look at the centre"
            );
            let d = (centre - Point3::from(cam.translation.vector)).norm();
            assert!((d - 0.4).abs() < 1e-3);
            assert!(!col.in_self_collision(robot, &v.q).unwrap());
            let limits = robot.joint_limits();
            for (q, l) in v.q.iter().zip(&limits) {
                assert!(l.contains(*q));
            }
        }
    }

    #[test]
    fn an_unreachable_area_gives_reasons() {
        let (robot, cfg, col) = rescue_arm();
        let arm = ViewArm {
            robot: &robot,
            collision: &col,
            flange_link: &cfg.hand_eye.parent_link,
            flange_from_camera: cfg.flange_from_camera(),
            world_from_base: Isometry3::identity(),
            ik: cfg.ik.options(),
        };
        let aoi = AreaOfInterest {
            center_m: [1.4, 0.0, 0.0],
            radius_m: 0.1,
        };
        let params = ExplorationSection {
            views: 2,
            roll_steps: 1,
            ik_max_restarts: 3,
            ..Default::default()
        };
        let seed = cfg.home_configuration(&robot).unwrap();
        let set = plan_views(&arm, &aoi, &params, &seed).unwrap();
        assert!(set.views.is_empty());
        assert_eq!(set.rejected.len(), 2);
        assert!(
            set.rejected[0].reason.contains("no IK solution"),
            "{:?}",
            set.rejected
        );
    }

    #[test]
    fn views_that_would_enter_the_area_are_rejected() {
        let (robot, cfg, col) = rescue_arm();
        let arm = ViewArm {
            robot: &robot,
            collision: &col,
            flange_link: &cfg.hand_eye.parent_link,
            flange_from_camera: cfg.flange_from_camera(),
            world_from_base: Isometry3::identity(),
            ik: cfg.ik.options(),
        };
        // A camera 0.1 m from the centre of a 0.12 m area is inside it.
        let aoi = AreaOfInterest {
            center_m: [0.5, 0.0, 0.1],
            radius_m: 0.12,
        };
        let params = ExplorationSection {
            views: 2,
            distance_m: 0.1,
            cap_half_angle_deg: 20.0,
            ..Default::default()
        };
        let seed = cfg.home_configuration(&robot).unwrap();
        let set = plan_views(&arm, &aoi, &params, &seed).unwrap();
        assert!(set.views.is_empty(), "{:?}", set.views);
        assert!(
            set.rejected
                .iter()
                .any(|r| r.reason.contains("would enter the area")),
            "{:?}",
            set.rejected
        );
    }
}
