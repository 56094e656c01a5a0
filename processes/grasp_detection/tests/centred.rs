//! A parallel gripper closes symmetrically about its centre, so the hand search centres it
//! between the two contacts, not between the outermost points of the object. On a fused map
//! the outermost point on one side is often a convex edge's bulge (a box's top rim seen from
//! one side); centred on it, the hand sat off the true object and its far finger closed that
//! much deeper into it. Checked on a box whose +y wall carries a 3 mm lip along its top edge:
//! the top-down hands that close across the box sit on the walls' midplane.

use grasp_detection::candidates::detect;
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::quality::GeometricScorer;
use grasp_detection::synthetic::ground;
use nalgebra::Point3;

const HALF_W: f64 = 0.020;
const HALF_L: f64 = 0.050;
const HEIGHT: f64 = 0.060;
const LIP: f64 = 0.003;
const STEP: f64 = 0.002;

/// The box's walls, ends and top (1 mm spacing; the hand search downsamples to 3 mm), centred
/// on the origin in x and y and standing on z = 0, and a horizontal lip `LIP` wide outside the
/// +y wall's top edge.
fn box_with_lip() -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    let n = |half: f64| (2.0 * half / STEP).round() as i64;
    let at = |half: f64, i: i64| -half + i as f64 * STEP;
    for i in 0..=n(HALF_L) {
        for k in 1..=(HEIGHT / STEP) as i64 {
            let (x, z) = (at(HALF_L, i), k as f64 * STEP);
            v.push(Point3::new(x, -HALF_W, z));
            v.push(Point3::new(x, HALF_W, z));
        }
        for j in 0..=n(HALF_W) {
            v.push(Point3::new(at(HALF_L, i), at(HALF_W, j), HEIGHT));
        }
        for j in 1..=(LIP / 0.001) as i64 {
            v.push(Point3::new(
                at(HALF_L, i),
                HALF_W + j as f64 * 0.001,
                HEIGHT,
            ));
        }
    }
    for j in 0..=n(HALF_W) {
        for k in 1..=(HEIGHT / STEP) as i64 {
            let (y, z) = (at(HALF_W, j), k as f64 * STEP);
            v.push(Point3::new(-HALF_L, y, z));
            v.push(Point3::new(HALF_L, y, z));
        }
    }
    v
}

#[test]
fn top_down_hands_close_about_the_walls_midplane_not_the_lip() {
    let object = box_with_lip();
    let floor: Vec<_> = ground(0.0, 0.0, 0.0, 0.15, 0.003)
        .into_iter()
        .filter(|p| p.x.abs() > HALF_L + 0.002 || p.y.abs() > HALF_W + LIP + 0.002)
        .collect();
    let params = DetectParams {
        num_samples: 300,
        min_viable: 4,
        ..DetectParams::default()
    };
    let scorer = GeometricScorer {
        friction_cone_deg: params.friction_cone_deg,
        min_viable: params.min_viable,
    };
    let (cands, _) = detect(
        &object,
        &floor,
        &Point3::new(-0.2, 0.0, 0.5),
        &HandGeometry::default(),
        &params,
        &scorer,
    )
    .expect("detection runs");
    // Hands from above that close across the box (along y), with the lip between the fingers:
    // where the hand's centre line (through `base` along `approach`) crosses the height of the
    // contacts, its distance from the walls' midplane y = 0.
    let offsets: Vec<f64> = cands
        .iter()
        .filter(|c| c.approach.z < -0.95 && c.closing.y.abs() > 0.95)
        .map(|c| {
            let s = (c.position.z - c.base.z) / c.approach.z;
            (c.base + c.approach * s).y
        })
        .collect();
    assert!(
        offsets.len() >= 5,
        "only {} top-down hands across the box",
        offsets.len()
    );
    let mut sorted: Vec<f64> = offsets.iter().map(|y| y.abs()).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    // Centred between the extremes (the -y wall and the lip, LIP / 2 = 1.5 mm toward the lip
    // where the lip is in the hand's reach) the median was 0.8 mm; between the contacts, 0.
    assert!(
        median < 0.4e-3,
        "median offset of the hand centre from the walls' midplane {:.2} mm over {} hands (the \
         extremes' midpoint is {:.1} mm off)",
        median * 1e3,
        offsets.len(),
        LIP / 2.0 * 1e3
    );
}
