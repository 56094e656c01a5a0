//! The robot as the UI draws it: each link's collision primitives (boxes, cylinders,
//! spheres, capsules of the URDF) at the forward kinematics of the measured joint state.

use nalgebra::Isometry3;
use robot_model::{GeometrySpec, Robot, RobotError};
use shared_types::JointState;

use crate::api::LinkShapeJson;

/// Copies the positions of `js` into `q` (robot joint order) by joint name; mimic joints the
/// state leaves out follow their leader. Returns how many joints were found.
pub fn update_from_joint_state(robot: &Robot, js: &JointState, q: &mut [f64]) -> usize {
    let n = (js.joint_count as usize).min(shared_types::MAX_JOINTS);
    let named = js.names[..n].iter().map(|m| m.as_str()).zip(js.position);
    robot.set_named_positions(named, q).unwrap_or(0)
}

fn pose_parts(p: &Isometry3<f64>) -> ([f64; 3], [f64; 4]) {
    let t = p.translation.vector;
    let r = p.rotation.coords; // x, y, z, w
    ([t.x, t.y, t.z], [r.x, r.y, r.z, r.w])
}

/// Link primitives at `q`, world frame (mesh geometry is left out).
pub fn link_shapes(
    robot: &Robot,
    q: &[f64],
    world_from_base: &Isometry3<f64>,
) -> Result<Vec<LinkShapeJson>, RobotError> {
    let poses = robot.forward_kinematics(q)?;
    let mut out = Vec::new();
    for (link, base_from_link) in robot.links().iter().zip(&poses) {
        for c in &link.collisions {
            let (shape, size) = match &c.geometry {
                GeometrySpec::Box { size_m } => ("box", [size_m.x, size_m.y, size_m.z]),
                GeometrySpec::Cylinder { radius_m, length_m } => {
                    ("cylinder", [*radius_m, *length_m, 0.0])
                }
                GeometrySpec::Capsule { radius_m, length_m } => {
                    ("capsule", [*radius_m, *length_m, 0.0])
                }
                GeometrySpec::Sphere { radius_m } => ("sphere", [*radius_m, 0.0, 0.0]),
                GeometrySpec::Mesh { .. } => continue,
            };
            let (position, orientation) =
                pose_parts(&(world_from_base * base_from_link * c.link_from_geometry));
            out.push(LinkShapeJson {
                link: link.name.clone(),
                shape,
                size,
                position,
                orientation,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::Name;

    #[test]
    fn shapes_follow_the_joint_state() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/robots/rescue_arm.toml");
        let (robot, cfg) = robot_model::load_robot_config(&path, &[]).unwrap();
        let mut q = cfg.home_configuration(&robot).unwrap();
        let home = link_shapes(&robot, &q, &Isometry3::identity()).unwrap();
        assert!(home.len() >= 10, "{}", home.len());
        assert!(home.iter().any(|s| s.shape == "cylinder"));
        assert!(home.iter().any(|s| s.shape == "box"));

        let mut js = JointState {
            header: Default::default(),
            joint_count: 1,
            fault_mask: 0,
            names: [Name::default(); shared_types::MAX_JOINTS],
            position: [0.0; shared_types::MAX_JOINTS],
            velocity: [0.0; shared_types::MAX_JOINTS],
            effort: [0.0; shared_types::MAX_JOINTS],
        };
        js.names[0] = Name::new("shoulder_yaw_joint").unwrap();
        js.position[0] = 1.0;
        assert_eq!(update_from_joint_state(&robot, &js, &mut q), 1);
        let turned = link_shapes(&robot, &q, &Isometry3::identity()).unwrap();
        let last = |v: &[LinkShapeJson]| v.last().unwrap().position;
        assert!((last(&home)[1] - last(&turned)[1]).abs() > 0.05);
    }
}
