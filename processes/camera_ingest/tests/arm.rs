//! The camera pose from the arm: robot_model forward kinematics times the hand-eye transform.

mod common;

use camera_ingest::{ArmCamera, ArmError};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use shared_types::{JointState, Name};

fn robot_config() -> std::path::PathBuf {
    common::config_dir().join("robots/rescue_arm.toml")
}

fn arm(world_from_base: Isometry3<f64>, q: Option<&[f64]>) -> ArmCamera {
    ArmCamera::load(&robot_config(), &[], world_from_base, q).unwrap()
}

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
    (a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12
}

#[test]
fn camera_pose_is_base_times_flange_times_hand_eye() {
    let (robot, config) = robot_model::load_robot_config(&robot_config(), &[]).unwrap();
    let world_from_base = Isometry3::from_parts(
        Translation3::new(0.1, -0.2, 0.05),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
    );
    let q = [0.1, -0.3, 1.2, 0.2, 1.5, -0.4, 0.01, 0.01];
    let a = arm(world_from_base, Some(&q));
    let want = world_from_base
        * robot.link_pose(&q, &config.hand_eye.parent_link).unwrap()
        * config.flange_from_camera();
    assert!(close(&a.world_from_camera().unwrap(), &want));
    // The optical axis is the flange's approach axis (the hand-eye only turns about it).
    let z_cam = a.world_from_camera().unwrap().rotation * Vector3::z();
    let flange = world_from_base * robot.link_pose(&q, &config.hand_eye.parent_link).unwrap();
    assert!((z_cam - flange.rotation * Vector3::z()).norm() < 1e-12);
    // Without initial joints: the robot config's home pose.
    let home = config.home_configuration(&robot).unwrap();
    assert_eq!(
        arm(world_from_base, None).joint_positions(),
        home.as_slice()
    );
}

#[test]
fn shipped_initial_joints_put_the_camera_over_the_clutter() {
    let text = std::fs::read_to_string(common::config_dir().join("camera_ingest.toml")).unwrap();
    let config: camera_ingest::IngestConfig = toml::from_str(&text).unwrap();
    let a = arm(
        Isometry3::identity(),
        Some(&config.sim.initial_joint_positions_rad),
    );
    let pose = a.world_from_camera().unwrap();
    // The documented view: 0.8 m up, looking down at the clutter 0.65 m in front of the base.
    assert!(
        (pose.translation.vector - Vector3::new(0.18, 0.0, 0.80)).norm() < 1e-3,
        "{pose}"
    );
    let fixed = config.sim.fixed_world_from_camera.unwrap().isometry();
    assert!((fixed.translation.vector - pose.translation.vector).norm() < 1e-3);
    assert!(fixed.rotation.angle_to(&pose.rotation) < 1e-4);
    let z = pose.rotation * Vector3::z();
    let hit = pose.translation.vector - z * (pose.translation.vector.z / z.z);
    assert!((hit.x - 0.65).abs() < 0.01 && hit.y.abs() < 1e-6, "{hit}");
}

#[test]
fn joint_states_map_by_name_or_in_order() {
    let mut a = arm(Isometry3::identity(), None);
    let names: Vec<String> = a
        .robot()
        .joint_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    let q: Vec<f64> = (0..names.len()).map(|i| 0.05 * i as f64).collect();
    // By name, in reverse order.
    let mut js = JointState {
        joint_count: names.len() as u32,
        ..bytemuck::Zeroable::zeroed()
    };
    for (slot, k) in (0..names.len()).rev().enumerate() {
        js.names[slot] = Name::new(&names[k]).unwrap();
        js.position[slot] = q[k];
    }
    a.set_joint_state(&js).unwrap();
    assert_eq!(a.joint_positions(), q.as_slice());
    // Unnamed: in the robot's order.
    let mut plain = JointState {
        joint_count: names.len() as u32,
        ..bytemuck::Zeroable::zeroed()
    };
    plain.position[..q.len()].copy_from_slice(&q);
    plain.position[0] = 0.7;
    a.set_joint_state(&plain).unwrap();
    assert_eq!(a.joint_positions()[0], 0.7);
    // The drives' state leaves out the mimic finger: it follows its leader.
    let (mimic, rule, leader) = {
        let m = a.robot().mimic_joints();
        let (qi, rule, leader) = m
            .first()
            .expect("the rescue arm's second finger is a mimic");
        (*qi, (*rule).clone(), *leader)
    };
    let mut drives = JointState {
        joint_count: (names.len() - 1) as u32,
        ..bytemuck::Zeroable::zeroed()
    };
    for (slot, k) in (0..names.len()).filter(|&k| k != mimic).enumerate() {
        drives.names[slot] = Name::new(&names[k]).unwrap();
        drives.position[slot] = q[k] + 0.01;
    }
    a.set_joint_state(&drives).unwrap();
    let got = a.joint_positions();
    assert!((got[leader] - (q[leader] + 0.01)).abs() < 1e-12);
    assert!((got[mimic] - (rule.multiplier * got[leader] + rule.offset)).abs() < 1e-12);
    // Too few joints: an error that lists the robot's joints; the pose is kept.
    let before = a.world_from_camera().unwrap();
    let short = JointState {
        joint_count: 3,
        ..bytemuck::Zeroable::zeroed()
    };
    let e = a.set_joint_state(&short).unwrap_err();
    assert!(matches!(e, ArmError::JointCount { got: 3, .. }), "{e}");
    assert!(e.to_string().contains("shoulder_yaw_joint"), "{e}");
    assert!(close(&a.world_from_camera().unwrap(), &before));
    assert!(a.set_joint_positions(&[0.0; 2]).is_err());
}

#[test]
fn bad_robot_config_names_the_file() {
    let dir = common::temp_dir("robot");
    let p = dir.join("r.toml");
    std::fs::write(
        &p,
        "urdf = \"missing.urdf\"\n[hand_eye]\ntranslation_m = [0, 0, 0]\n",
    )
    .unwrap();
    let e = ArmCamera::load(&p, &[], Isometry3::identity(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("r.toml") && e.contains("missing.urdf"), "{e}");
}
