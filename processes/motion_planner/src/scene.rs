//! Environments from scene files (`config/scenes/*.toml`, parsed by
//! [`camera_ingest::scene`]): the scene's true geometry as analytic solids in the robot base
//! frame (`base_from_object = world_from_base⁻¹ · world_from_object`). Meshes are sampled
//! into obstacle points (their surface only).

use camera_ingest::Scene;
use camera_ingest::scene::Shape;
use nalgebra::{Isometry3, Point3};

use crate::config::EnvironmentSection;
use crate::environment::{BuildStats, DistanceGrid, GridBuilder, SolidShape};

/// The analytic solid of a scene primitive (`None` for meshes).
pub fn solid_of(shape: &Shape) -> Option<SolidShape> {
    Some(match shape {
        Shape::Plane { extent_m } => SolidShape::Rectangle {
            extent_m: *extent_m,
        },
        Shape::Box { size_m } => SolidShape::Box {
            half_extents_m: size_m.map(|s| 0.5 * s),
        },
        Shape::Cylinder {
            radius_m,
            inner_radius_m,
            length_m,
        } => SolidShape::Cylinder {
            radius_m: *radius_m,
            inner_radius_m: *inner_radius_m,
            length_m: *length_m,
        },
        Shape::Sphere { radius_m } => SolidShape::Sphere {
            radius_m: *radius_m,
        },
        Shape::Cone {
            radius_m,
            top_radius_m,
            length_m,
        } => SolidShape::Cone {
            radius_m: *radius_m,
            top_radius_m: *top_radius_m,
            length_m: *length_m,
        },
        Shape::Torus {
            major_radius_m,
            minor_radius_m,
        } => SolidShape::Torus {
            major_radius_m: *major_radius_m,
            minor_radius_m: *minor_radius_m,
        },
        Shape::CapsuleChain { radius_m, points_m } => SolidShape::CapsuleChain {
            radius_m: *radius_m,
            points_m: points_m.clone(),
        },
        Shape::Heightfield {
            extent_m, bumps, ..
        } => SolidShape::Heightfield {
            extent_m: *extent_m,
            bumps: camera_ingest::tessellate::place_bumps(*extent_m, bumps.as_ref())
                .into_iter()
                .map(|b| [b.x, b.y, b.height, b.sigma])
                .collect(),
        },
        Shape::Mesh { .. } => return None,
    })
}

/// Every primitive of `scene` as `(base_from_object, solid)` (meshes left out).
pub fn scene_solids(scene: &Scene) -> Vec<(String, Isometry3<f64>, SolidShape)> {
    let base_from_world = scene.world_from_base.inverse();
    scene
        .primitives
        .iter()
        .filter_map(|p| {
            solid_of(&p.shape).map(|s| (p.name.clone(), base_from_world * p.world_from_object, s))
        })
        .collect()
}

/// The distance grid of `scene`'s geometry over the box of `env`.
pub fn scene_grid(scene: &Scene, env: &EnvironmentSection) -> (DistanceGrid, BuildStats) {
    let mut b = GridBuilder::new(env.min_m, env.max_m, env.resolution_m, env.max_distance_m);
    for (_, pose, solid) in scene_solids(scene) {
        b.add_shape(&pose, &solid);
    }
    let base_from_world = scene.world_from_base.inverse();
    for p in &scene.primitives {
        if let Shape::Mesh {
            vertices,
            triangles,
            ..
        } = &p.shape
        {
            let pose = base_from_world * p.world_from_object;
            let spacing = 0.5 * env.resolution_m;
            let mut pts = Vec::new();
            for t in triangles {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                let n = (((b - a).norm().max((c - a).norm()) / spacing).ceil() as usize).max(1);
                for i in 0..=n {
                    for j in 0..=n - i {
                        let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                        let q = a + (b - a) * u + (c - a) * v;
                        pts.push(pose * Point3::from(q.coords));
                    }
                }
            }
            b.add_points(pts, 0.0);
        }
    }
    b.build()
}
