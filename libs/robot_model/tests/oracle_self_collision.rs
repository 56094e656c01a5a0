//! Self-collision of UR5 and Panda against Pinocchio + coal
//! (`shared/data/robots/SELF_COLLISION_ORACLE_pinocchio.json`).
//!
//! The oracle's generator line says coal measured "collision meshes (STL, full mesh -- coal
//! BVH, not convex hull)", so the model is built with `MeshMode::TriMesh` to compare like with
//! like; convex hulls are checked separately for what is right about them (never farther than
//! the mesh, never missing a mesh collision).

mod common;

use std::collections::HashMap;

use robot_model::{CollisionModel, CollisionOptions, MeshMode, Robot};

/// The tolerance, applied to every pair (penetration depths come from parry's EPA on
/// mesh triangles, coal's from its own GJK/EPA: they differ by up to 0.4 mm here).
const DIST_TOL_M: f64 = 1e-3;
/// Separation distances are exact feature-pair minima (src/exact_distance.rs): they match
/// coal's to the oracle's 6 printed decimals plus f32 vertex rounding.
const SEPARATION_TOL_M: f64 = 2e-6;
/// The f64 hull encloses the mesh to 2e-6 of its extent (src/hull.rs).
const HULL_SLACK_M: f64 = 1e-5;

struct Loaded {
    robot: Robot,
    model: CollisionModel,
}

fn load(entry: &serde_json::Value, mode: MeshMode) -> Loaded {
    let dir = common::robots_dir();
    let robot = Robot::from_urdf_file(
        &dir.join(entry["urdf"].as_str().unwrap()),
        &common::package_paths(),
    )
    .unwrap();
    let mut model = CollisionModel::new(&robot, &CollisionOptions { mesh_mode: mode }).unwrap();
    model
        .set_disabled_pairs_from_srdf(&robot, &dir.join(entry["srdf"].as_str().unwrap()))
        .unwrap();
    Loaded { robot, model }
}

/// Our per-pair (distance, colliding) keyed by the unordered pair of geometry names.
/// (distance m, colliding) per unordered pair of geometry names.
type PairMap = HashMap<(String, String), (f64, bool)>;

fn ours(l: &Loaded, q: &[f64]) -> (PairMap, bool, f64) {
    let report = l.model.self_collision(&l.robot, q).unwrap();
    let g = l.model.geometries();
    let mut map = HashMap::new();
    for p in &report.pairs {
        let (a, b) = (g[p.geometry1].name.clone(), g[p.geometry2].name.clone());
        let key = if a < b { (a, b) } else { (b, a) };
        map.insert(key, (p.distance_m, p.colliding));
    }
    (map, report.any_collision, report.min_distance_m)
}

fn key(a: &str, b: &str) -> (String, String) {
    if a < b {
        (a.into(), b.into())
    } else {
        (b.into(), a.into())
    }
}

fn check_robot(name: &str) {
    let oracle = common::read_json("SELF_COLLISION_ORACLE_pinocchio.json");
    let entry = &oracle["robots"][name];
    assert!(entry.is_object(), "oracle has no robot {name}");
    let mesh = load(entry, MeshMode::TriMesh);
    let hull = load(entry, MeshMode::ConvexHull);
    assert_eq!(
        mesh.model.pairs().len() as u64,
        entry["num_pairs"].as_u64().unwrap(),
        "{name}: pair count"
    );
    let cases = entry["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for (ci, case) in cases.iter().enumerate() {
        let q = common::f64s(&case["q"]);
        let (pairs, any, min) = ours(&mesh, &q);
        let (hull_pairs, hull_any, _) = ours(&hull, &q);
        let expected = case["pairs"].as_array().unwrap();
        assert_eq!(
            pairs.len(),
            expected.len(),
            "{name} case {ci}: pair set size"
        );
        for e in expected {
            let e = e.as_array().unwrap();
            let (a, b) = (e[0].as_str().unwrap(), e[1].as_str().unwrap());
            let (d_ref, c_ref) = (e[2].as_f64().unwrap(), e[3].as_bool().unwrap());
            let &(d, c) = pairs
                .get(&key(a, b))
                .unwrap_or_else(|| panic!("{name} case {ci}: pair {a}/{b} not checked"));
            println!(
                "{name} case {ci} {a:>20} {b:>20}  ours {d:>10.6} {c:<5}  coal {d_ref:>10.6} {c_ref:<5}"
            );
            assert_eq!(
                c, c_ref,
                "{name} case {ci} {a}/{b}: colliding {c} vs oracle {c_ref} (d = {d}, oracle {d_ref})"
            );
            if !c_ref {
                assert!(
                    (d - d_ref).abs() <= SEPARATION_TOL_M,
                    "{name} case {ci} {a}/{b}: separation {d} vs oracle {d_ref}"
                );
            }
            assert!(
                (d - d_ref).abs() <= DIST_TOL_M,
                "{name} case {ci} {a}/{b}: distance {d} vs oracle {d_ref}"
            );
            // Convex hulls enclose the mesh: never farther, and a mesh contact is a hull contact.
            let &(dh, ch) = hull_pairs.get(&key(a, b)).unwrap();
            let slack = HULL_SLACK_M;
            assert!(
                dh <= d + slack,
                "{name} case {ci} {a}/{b}: hull distance {dh} > mesh distance {d}"
            );
            assert!(
                !c || ch,
                "{name} case {ci} {a}/{b}: mesh collides but hull does not"
            );
        }
        assert_eq!(
            any,
            case["any_collision"].as_bool().unwrap(),
            "{name} case {ci}: any_collision"
        );
        assert!(!any || hull_any);
        let min_ref = case["min_distance"].as_f64().unwrap();
        assert!(
            (min - min_ref).abs() <= DIST_TOL_M,
            "{name} case {ci}: min distance {min} vs {min_ref}"
        );
    }
}

#[test]
fn ur5_self_collision_matches_coal() {
    check_robot("ur5");
}

#[test]
fn panda_self_collision_matches_coal() {
    check_robot("panda");
}
