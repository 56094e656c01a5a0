//! A flat finger in a ring's hole holds on the two edges of its face only while the hole's
//! wall is centred under it. The hand search moves such hands sideways onto the wall's
//! vertex (`DetectParams::recentre_concave`): checked here on a tape roll lying on the floor,
//! against the same search without it, by how far the closing line of every hand with a
//! finger in the hole passes from the ring's axis.

use grasp_detection::candidates::{Candidate, detect};
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::quality::GeometricScorer;
use nalgebra::{Point3, Vector3};

const MAJOR: f64 = 0.045;
const MINOR: f64 = 0.018;

/// A torus lying flat with its centre at `centre`: the part a camera above sees (the upper
/// half of the tube and its inner and outer flanks down to the floor), 1.5 mm spacing.
fn ring(centre: Point3<f64>) -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    let (nu, nv) = (190, 60);
    for i in 0..nu {
        let u = std::f64::consts::TAU * i as f64 / nu as f64;
        for j in 0..nv {
            // From the inner equator over the top to the outer equator, and below both
            // equators down to the floor.
            let w = -std::f64::consts::FRAC_PI_2 * 1.6
                + std::f64::consts::PI * 1.6 * j as f64 / (nv - 1) as f64;
            let (r, z) = (MAJOR - MINOR * w.sin(), MINOR * w.cos());
            let p = Point3::new(centre.x + r * u.cos(), centre.y + r * u.sin(), centre.z + z);
            if p.z > 0.002 {
                v.push(p);
            }
        }
    }
    v
}

/// Per hand with one finger in the hole: how far the finger sits across its width (along the
/// hand axis) from the ring's axis at the height of its contact, m. The fingers are centred
/// across their width on the hand's base point.
fn offsets(cands: &[Candidate], centre: &Point3<f64>) -> Vec<f64> {
    cands
        .iter()
        .filter_map(|c| {
            let inner = c.contacts.iter().find(|p| {
                Vector3::new(p.x - centre.x, p.y - centre.y, 0.0).norm() < MAJOR - 0.005
            })?;
            let axis_there = Point3::new(centre.x, centre.y, inner.z);
            Some((axis_there - c.base).dot(&c.hand_axis).abs())
        })
        .collect()
}

#[test]
fn hands_in_a_rings_hole_are_centred_on_its_wall() {
    let centre = Point3::new(0.6, 0.1, 0.014);
    let roll = ring(centre);
    let mut floor = Vec::new();
    for i in -50..=50 {
        for j in -50..=50 {
            let p = Point3::new(
                centre.x + i as f64 * 0.003,
                centre.y + j as f64 * 0.003,
                0.0,
            );
            let r = Vector3::new(p.x - centre.x, p.y - centre.y, 0.0).norm();
            // The floor under the tube is hidden.
            if !(MAJOR - MINOR..=MAJOR + MINOR).contains(&r) {
                floor.push(p);
            }
        }
    }
    let hand = HandGeometry::default();
    let scorer = GeometricScorer {
        friction_cone_deg: 20.0,
        min_viable: 4,
    };
    let view = Point3::new(0.3, 0.1, 0.6);
    let run = |recentre: bool| {
        let params = DetectParams {
            num_samples: 300,
            min_viable: 4,
            preshape_margin: 0.01,
            recentre_concave: recentre,
            ..DetectParams::default()
        };
        detect(&roll, &floor, &view, &hand, &params, &scorer).unwrap()
    };
    let (plain, plain_stats) = run(false);
    let (centred, stats) = run(true);
    assert_eq!(plain_stats.recentred, 0);
    assert!(stats.recentred > 0, "no sample was recentred: {stats:?}");
    let (a, b) = (offsets(&plain, &centre), offsets(&centred, &centre));
    assert!(
        a.len() >= 10 && b.len() >= 10,
        "hands in the hole: {} and {}",
        a.len(),
        b.len()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let far = |v: &[f64]| v.iter().filter(|&&o| o > 0.0015).count() as f64 / v.len() as f64;
    eprintln!(
        "hands in the hole: {} plain, mean offset {:.2} mm, {:.0} % beyond 1.5 mm; {} recentred, {:.2} mm, {:.0} %",
        a.len(),
        mean(&a) * 1e3,
        far(&a) * 100.0,
        b.len(),
        mean(&b) * 1e3,
        far(&b) * 100.0
    );
    assert!(
        mean(&b) < 0.7 * mean(&a),
        "recentred mean offset {:.2} mm, plain {:.2} mm",
        mean(&b) * 1e3,
        mean(&a) * 1e3
    );
    assert!(far(&b) < far(&a));
}
