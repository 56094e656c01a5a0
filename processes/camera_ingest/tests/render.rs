//! Renderer geometry: exact depth on planes, silhouettes, labels, hollow and curved shapes.

mod common;

use camera_ingest::{CameraModel, NoiseConfig, look_at};
use common::{FLOOR, capture, looking_down, scene, scene_in, temp_dir};
use nalgebra::{Point3, Vector3};

const CAM: CameraModel = CameraModel::D435_SIM_640X480;

/// The world point hit by the ray of pixel (u, v) on the plane z = `z_plane`, for `pose`.
fn ray_hit(pose: &nalgebra::Isometry3<f64>, u: f64, v: f64, z_plane: f64) -> (Point3<f64>, f64) {
    let dir_cam = Vector3::new((u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, 1.0);
    let dir = pose.rotation * dir_cam;
    let origin = Point3::from(pose.translation.vector);
    let t = (z_plane - origin.z) / dir.z; // depth along the optical axis = t (dir_cam.z = 1)
    (origin + dir * t, t)
}

#[test]
fn plane_at_known_distance_gives_exactly_that_depth() {
    let s = scene(FLOOR);
    for (height, expected) in [(1.0, 1000u16), (0.5, 500), (0.7316, 732), (2.25, 2250)] {
        let f = capture(&s, NoiseConfig::disabled(), &looking_down(height), 0);
        assert!(
            f.depth.iter().all(|&d| d == expected),
            "height {height}: depths {:?}",
            f.depth
                .iter()
                .filter(|&&d| d != expected)
                .take(5)
                .collect::<Vec<_>>()
        );
        assert!(f.labels.iter().all(|&l| l == 1));
    }
}

#[test]
fn tilted_plane_depth_matches_ray_casting() {
    let s = scene(FLOOR);
    let pose = look_at(
        &Point3::new(-0.3, 0.2, 0.8),
        &Point3::new(0.6, -0.1, 0.0),
        &Vector3::z(),
    )
    .unwrap();
    let f = capture(&s, NoiseConfig::disabled(), &pose, 0);
    let mut off_by_rounding = 0;
    for v in 0..CAM.height as usize {
        for u in 0..CAM.width as usize {
            let (_, z) = ray_hit(&pose, u as f64, v as f64, 0.0);
            let want = z * 1000.0;
            let got = f64::from(f.depth[v * CAM.width as usize + u]);
            assert!(
                (got - want).abs() <= 0.5 + 1e-3,
                "({u}, {v}): {got} vs {want:.4}"
            );
            if (got - want.round()).abs() > 0.0 {
                off_by_rounding += 1;
            }
        }
    }
    // Only pixels within float precision of a rounding boundary may round the other way.
    assert!(
        off_by_rounding < 50,
        "{off_by_rounding} pixels rounded differently"
    );
}

#[test]
fn box_silhouette_and_labels_are_exact() {
    // Box 0.2 (x) x 0.1 (y) x 0.3 (z) standing on the floor, camera 1 m above its centre.
    let s = scene(&format!(
        "{FLOOR}[[objects]]\nname = \"box\"\nshape = \"box\"\nsize_m = [0.2, 0.1, 0.3]\n\
         pose = {{ position_m = [0.01, -0.02, 0.15] }}\n"
    ));
    let pose = looking_down(1.0);
    let f = capture(&s, NoiseConfig::disabled(), &pose, 0);
    let mut box_pixels = 0;
    for v in 0..CAM.height as usize {
        for u in 0..CAM.width as usize {
            let k = v * CAM.width as usize + u;
            let (p, _) = ray_hit(&pose, u as f64, v as f64, 0.3);
            let (dx, dy) = ((p.x - 0.01).abs() - 0.1, (p.y + 0.02).abs() - 0.05);
            if dx.abs() < 1e-6 || dy.abs() < 1e-6 {
                continue; // a pixel centre on the silhouette edge
            }
            if dx < 0.0 && dy < 0.0 {
                assert_eq!((f.labels[k], f.depth[k]), (2, 700), "({u}, {v}) top face");
                box_pixels += 1;
            } else {
                assert_eq!((f.labels[k], f.depth[k]), (1, 1000), "({u}, {v}) floor");
            }
        }
    }
    // The top face spans 0.2 m x 0.1 m at 0.7 m: 175.7 x 87.9 px.
    let area = (0.2 * CAM.fx / 0.7) * (0.1 * CAM.fy / 0.7);
    assert!(
        (f64::from(box_pixels) - area).abs() < 0.02 * area,
        "{box_pixels} vs {area}"
    );
}

#[test]
fn tabletop_labels_match_the_objects() {
    let s = camera_ingest::Scene::load(&common::config_dir().join("scenes/tabletop.toml")).unwrap();
    assert_eq!(s.instances.len(), 5);
    let pose = look_at(
        &Point3::new(0.6, 0.0, 1.55),
        &Point3::new(0.6, 0.0, 0.75),
        &Vector3::x(),
    )
    .unwrap();
    let f = capture(&s, NoiseConfig::disabled(), &pose, 0);
    let inv = pose.inverse();
    // (instance, a point on its top, its depth from the camera)
    for (name, top) in [
        ("table", Point3::new(0.3, -0.3, 0.75)),
        ("box_a", Point3::new(0.55, 0.12, 0.83)),
        ("box_b", Point3::new(0.70, -0.10, 0.78)),
        ("can", Point3::new(0.45, -0.12, 0.87)),
        ("tube", Point3::new(0.72, 0.15, 0.81)),
    ] {
        let label = s.label_of(name).unwrap();
        let (u, v) = CAM.project(&(inv * top)).unwrap();
        let k = v.round() as usize * CAM.width as usize + u.round() as usize;
        assert_eq!(f.labels[k], label, "{name} at ({u:.1}, {v:.1})");
        let want = (1.55 - top.z) * 1000.0;
        assert!(
            (f64::from(f.depth[k]) - want).abs() <= 1.0,
            "{name}: depth {} vs {want}",
            f.depth[k]
        );
    }
    let mut seen: Vec<u16> = f.labels.clone();
    seen.sort_unstable();
    seen.dedup();
    // The table (0.8 m wide) ends just inside the 0.84 m wide view: background at the sides.
    assert_eq!(seen, [0, 1, 2, 3, 4, 5]);
}

#[test]
fn pipe_is_hollow_and_sphere_is_round() {
    // An upright pipe: through its hole the camera sees the floor.
    let s = scene(&format!(
        "{FLOOR}[[objects]]\nname = \"pipe\"\nshape = \"cylinder\"\nradius_m = 0.05\n\
         inner_radius_m = 0.04\nlength_m = 0.2\npose = {{ position_m = [0, 0, 0.1] }}\n"
    ));
    let f = capture(&s, NoiseConfig::disabled(), &looking_down(1.0), 0);
    let at = |u: usize, v: usize| {
        let k = v * CAM.width as usize + u;
        (f.labels[k], f.depth[k])
    };
    assert_eq!(at(320, 240), (1, 1000), "centre: floor through the hole");
    // 45 mm from the axis on the rim at 0.8 m: 34.6 px from the centre.
    assert_eq!(at(320 + 35, 240), (2, 800), "rim");
    assert_eq!(at(320 + 60, 240), (1, 1000), "outside");

    // A sphere of radius 0.1 m on the floor: its top is 0.8 m away, its outline a circle.
    let s = scene(&format!(
        "{FLOOR}[[objects]]\nname = \"ball\"\nshape = \"sphere\"\nradius_m = 0.1\n\
         pose = {{ position_m = [0, 0, 0.1] }}\n"
    ));
    let f = capture(&s, NoiseConfig::disabled(), &looking_down(1.0), 0);
    let centre = f.depth[240 * CAM.width as usize + 320];
    assert!((800..=801).contains(&centre), "{centre}");
    let pixels = f.labels.iter().filter(|&&l| l == 2).count() as f64;
    // Seen from 0.9 m from its centre: cone half-angle asin(0.1/0.9).
    let r_px = CAM.fx * (0.1f64 / 0.9).asin().tan();
    let area = std::f64::consts::PI * r_px * r_px;
    assert!((pixels - area).abs() < 0.02 * area, "{pixels} vs {area}");
}

#[test]
fn meshes_render_two_sided_and_back_faces_of_solids_are_culled() {
    let dir = temp_dir("mesh");
    // A square wound so that its normal points down (away from the camera).
    std::fs::write(
        dir.join("square.obj"),
        "v -0.1 -0.1 0.2\nv -0.1 0.1 0.2\nv 0.1 0.1 0.2\nv 0.1 -0.1 0.2\nf 1 2 3 4\n",
    )
    .unwrap();
    let s = scene_in(
        &format!("{FLOOR}[[objects]]\nname = \"sheet\"\nshape = \"mesh\"\nfile = \"square.obj\"\n"),
        &dir,
    );
    let f = capture(&s, NoiseConfig::disabled(), &looking_down(1.0), 0);
    let k = 240 * CAM.width as usize + 320;
    assert_eq!((f.labels[k], f.depth[k]), (2, 800));
    // The same square as a plane primitive facing down is invisible (one-sided).
    let s = scene(&format!(
        "{FLOOR}[[objects]]\nname = \"sheet\"\nshape = \"plane\"\nextent_m = [0.2, 0.2]\n\
         pose = {{ position_m = [0, 0, 0.2], rpy_deg = [180, 0, 0] }}\n"
    ));
    let f = capture(&s, NoiseConfig::disabled(), &looking_down(1.0), 0);
    assert_eq!((f.labels[k], f.depth[k]), (1, 1000));
}

#[test]
fn camera_inside_the_scene_clips_at_the_near_plane() {
    // Camera 5 cm above a big plane, looking almost along it: huge triangles crossing the
    // near plane and the guard band must still give correct depths.
    let s = scene(FLOOR);
    let pose = look_at(
        &Point3::new(0.0, 0.0, 0.05),
        &Point3::new(1.0, 0.0, 0.0),
        &Vector3::z(),
    )
    .unwrap();
    let f = capture(&s, NoiseConfig::disabled(), &pose, 0);
    let mut checked = 0;
    for v in (0..CAM.height as usize).step_by(7) {
        for u in (0..CAM.width as usize).step_by(5) {
            let (p, z) = ray_hit(&pose, u as f64, v as f64, 0.0);
            let k = v * CAM.width as usize + u;
            if z > 0.0 && p.x.abs() < 3.9 && p.y.abs() < 3.9 && (0.2..4.0).contains(&z) {
                assert!(
                    (f64::from(f.depth[k]) - z * 1000.0).abs() <= 0.5 + 1e-3 * z * 1000.0,
                    "({u}, {v}): {} vs {:.1}",
                    f.depth[k],
                    z * 1000.0
                );
                checked += 1;
            } else if z < 0.0 {
                assert_eq!(f.labels[k], 0, "({u}, {v}) above the horizon");
            }
        }
    }
    assert!(checked > 1000);
}
