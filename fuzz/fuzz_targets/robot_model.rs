//! Robot descriptions: URDF through urdf-rs and `robot_model`'s own model building
//! (kinematic tree, limits, mimic joints, collision geometry, self-collision), SRDF
//! `<disable_collisions>` lists, the robot TOML config (checked against the project's arm),
//! and the STL/OBJ collision mesh parsers. Every input goes to every parser.
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use robot_model::{CollisionModel, CollisionOptions, MeshMode, Robot, RobotConfig};

fn rescue_arm() -> &'static Robot {
    static ARM: OnceLock<Robot> = OnceLock::new();
    ARM.get_or_init(|| {
        let xml = include_str!("../../config/robots/rescue_arm.urdf");
        Robot::from_urdf_str(xml, Path::new("."), &[]).expect("the project's arm loads")
    })
}

/// Mesh files named by a fuzzed URDF resolve into an empty folder (never to real files).
fn mesh_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| rescue_grasp_fuzz::fresh_dir("robot_meshes"))
}

fuzz_target!(|data: &[u8]| {
    let _ = robot_model::mesh::parse_stl(data);
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = robot_model::mesh::parse_obj(text);
    let _ = robot_model::srdf::parse_disabled_pairs(text, "fuzz.srdf");
    if let Ok(config) = RobotConfig::parse(text, Path::new("fuzz.toml")) {
        let arm = rescue_arm();
        if config.validate(arm, Path::new("fuzz.toml")).is_ok() {
            let _ = config.home_configuration(arm);
            let _ = config.flange_from_camera();
            let _ = config.flange_from_tcp();
        }
    }
    let packages = [("pkg".to_string(), mesh_dir().to_path_buf())];
    let Ok(robot) = Robot::from_urdf_str(text, mesh_dir(), &packages) else {
        return;
    };
    let mut q = robot.neutral_configuration();
    let _ = robot.apply_mimic(&mut q);
    let _ = robot.within_limits(&q);
    let _ = robot.clamp_to_limits(&mut q);
    let _ = robot.forward_kinematics(&q);
    let _ = robot.center_of_mass(&q);
    for link in robot.link_names() {
        let _ = robot.parent_link(link);
    }
    for mode in [MeshMode::default(), MeshMode::TriMesh] {
        let options = CollisionOptions { mesh_mode: mode };
        if let Ok(mut model) = CollisionModel::new(&robot, &options) {
            // The SRDF of the same input, against the fuzzed robot.
            let _ = model.set_disabled_pairs_from_srdf_str(&robot, text, "fuzz.srdf");
            // Bound the work: pairs grow with the square of the geometries.
            if robot.links().len() <= 32 {
                let _ = model.self_collision(&robot, &q);
            }
        }
    }
});
