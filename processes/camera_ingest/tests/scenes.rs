//! The shipped scene files, and scene files with errors.

mod common;

use camera_ingest::scene::{Shape, Surface};
use camera_ingest::{Scene, SceneError};
use common::{config_dir, temp_dir};

#[test]
fn clutter_scene_has_the_experiments_objects_in_front_of_the_robot() {
    let s = Scene::load(&config_dir().join("scenes/clutter.toml")).unwrap();
    let names: Vec<&str> = s.instances.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "ground",
            "pipe",
            "rope",
            "wooden_block",
            "tape_roll",
            "carrier",
            "traffic_cone",
            "slab_left",
            "slab_right"
        ]
    );
    let support: Vec<bool> = s.instances.iter().map(|i| i.support).collect();
    assert_eq!(
        support,
        [true, false, false, false, false, false, false, true, true]
    );
    let shape_of = |name: &str| &s.primitives.iter().find(|p| p.name == name).unwrap().shape;
    assert!(matches!(
        shape_of("ground"),
        Shape::Heightfield { bumps: Some(_), .. }
    ));
    assert!(
        matches!(shape_of("pipe"), Shape::Cylinder { inner_radius_m, .. } if *inner_radius_m > 0.0)
    );
    assert!(
        matches!(shape_of("rope"), Shape::CapsuleChain { points_m, .. } if points_m.len() >= 5)
    );
    assert!(matches!(shape_of("tape_roll"), Shape::Torus { .. }));
    assert!(matches!(shape_of("cone_body"), Shape::Cone { .. }));
    // The carrier is one instance of three boxes; every surface class is used.
    let carrier = s.label_of("carrier").unwrap();
    assert_eq!(
        s.primitives.iter().filter(|p| p.label == carrier).count(),
        3
    );
    for class in Surface::ALL {
        assert!(s.primitives.iter().any(|p| p.surface == class), "{class:?}");
    }
    // The objects lie within about 0.8 m in front of the base (x forward).
    let base = s.world_from_base;
    for p in s
        .primitives
        .iter()
        .filter(|p| !s.instance(p.label).unwrap().support)
    {
        let local = match &p.shape {
            Shape::CapsuleChain { points_m, .. } => nalgebra::Point3::from(
                points_m
                    .iter()
                    .map(|q| nalgebra::Vector3::from(*q))
                    .sum::<nalgebra::Vector3<f64>>()
                    / points_m.len() as f64,
            ),
            _ => nalgebra::Point3::origin(),
        };
        let at = base.inverse() * p.world_from_object * local;
        let reach = (at.x * at.x + at.y * at.y).sqrt();
        assert!(at.x > 0.3 && reach < 0.9, "{} at {at}", p.name);
    }
}

#[test]
fn tabletop_scene_parses() {
    let s = Scene::load(&config_dir().join("scenes/tabletop.toml")).unwrap();
    assert_eq!(s.instances.len(), 5);
    assert_eq!(s.label_of("table"), Some(1));
    assert!(s.instance(1).unwrap().support);
}

#[test]
fn scene_file_errors_name_the_file() {
    let dir = temp_dir("scenes");
    let missing = dir.join("missing.toml");
    let e = Scene::load(&missing).unwrap_err();
    assert!(matches!(e, SceneError::Read { .. }));
    assert!(e.to_string().starts_with(&format!(
        "{}: cannot read the scene file",
        missing.display()
    )));

    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "[scene]\nname = \"b\"\n\n[[objects]]\nname = \"a\"\nshape = \"sphere\"\nradius_m = 0.1\n\n\
         [[objects]]\nname = \"b\"\nshape = \"box\"\nsize_m = [0.1, 0.2]\n",
    )
    .unwrap();
    let e = Scene::load(&bad).unwrap_err().to_string();
    assert_eq!(
        e,
        format!(
            "{}: key `objects[1].size_m`: invalid length 2, expected an array of length 3 (line 12)",
            bad.display()
        )
    );

    let mesh = dir.join("mesh.toml");
    std::fs::write(
        &mesh,
        "[[objects]]\nname = \"m\"\nshape = \"mesh\"\nfile = \"part.stl\"\nscale = 0.001\n",
    )
    .unwrap();
    std::fs::write(dir.join("part.stl"), "solid nothing\nendsolid nothing\n").unwrap();
    let e = Scene::load(&mesh).unwrap_err().to_string();
    assert!(
        e.starts_with(&format!(
            "{}: key `objects[0].file`: cannot load mesh",
            mesh.display()
        )),
        "{e}"
    );
    assert!(e.contains("part.stl"), "{e}");
}
