//! The detector's output checked independently, on the raw clouds (not the downsampled ones
//! the detector used): the hand boxes built from the output contain no point, the contacts lie
//! on the surface, and the surface normal at each contact (brute-force PCA over the raw
//! points) lies inside the 20° friction cone about the closing axis.

use std::path::PathBuf;

use grasp_detection::candidates::{Candidate, detect};
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::pcd::read_pcd;
use grasp_detection::quality::GeometricScorer;
use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

fn shared_data() -> PathBuf {
    let p = std::env::var_os("SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    assert!(
        p.join("gpd").is_dir(),
        "the shared test data is missing at {} (set SHARED_DATA)",
        p.display()
    );
    p
}

fn load(rel: &str) -> (Vec<Point3<f64>>, Point3<f64>) {
    let pcd = read_pcd(&shared_data().join(rel)).unwrap();
    let v = pcd.viewpoint_position();
    (
        pcd.xyz()
            .unwrap()
            .into_iter()
            .map(|(_, p)| Point3::new(p[0], p[1], p[2]))
            .collect(),
        Point3::new(v[0], v[1], v[2]),
    )
}

/// Penetration-free: no raw point inside a finger or the palm of the open hand.
fn collides(c: &Candidate, hand: &HandGeometry, points: &[Point3<f64>]) -> Option<Point3<f64>> {
    let w = hand.max_aperture();
    points.iter().copied().find(|p| {
        let d = p - c.base;
        let (x, y, z) = (d.dot(&c.approach), d.dot(&c.closing), d.dot(&c.hand_axis));
        let finger = (0.0..=hand.hand_depth).contains(&x)
            && (y.abs() >= w / 2.0 && y.abs() <= w / 2.0 + hand.finger_width);
        let finger = finger && z.abs() <= hand.hand_height / 2.0;
        let palm = (-hand.palm_depth..0.0).contains(&x)
            && y.abs() <= hand.palm_width / 2.0
            && z.abs() <= hand.palm_height / 2.0;
        finger || palm
    })
}

fn pca_normal(points: &[Point3<f64>], at: &Point3<f64>, radius: f64) -> Option<Vector3<f64>> {
    let nb: Vec<_> = points
        .iter()
        .filter(|p| (*p - at).norm() <= radius)
        .collect();
    if nb.len() < 5 {
        return None;
    }
    let mean = nb.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nb.len() as f64;
    let cov = nb.iter().fold(Matrix3::zeros(), |m, p| {
        m + (p.coords - mean) * (p.coords - mean).transpose()
    });
    let e = SymmetricEigen::new(cov);
    Some(e.eigenvectors.column(e.eigenvalues.imin()).into_owned())
}

fn check_cloud(rel: &str, min_candidates: usize) {
    let (points, viewpoint) = load(rel);
    let hand = HandGeometry::default();
    let params = DetectParams::default();
    let scorer = GeometricScorer {
        friction_cone_deg: 20.0,
        min_viable: params.min_viable,
    };
    let (cands, stats) = detect(&points, &[], &viewpoint, &hand, &params, &scorer).unwrap();
    assert!(
        cands.len() >= min_candidates,
        "{rel}: {} candidates ({stats:?})",
        cands.len()
    );
    let cos_cone = 20f64.to_radians().cos();
    // Every candidate, checked one by one.
    for (i, c) in cands.iter().enumerate() {
        for v in [c.approach, c.closing, c.hand_axis] {
            assert!((v.norm() - 1.0).abs() < 1e-9);
        }
        assert!(c.approach.dot(&c.closing).abs() < 1e-9);
        assert!((c.approach.cross(&c.closing) - c.hand_axis).norm() < 1e-9);
        assert!((0.0..=1.0).contains(&c.q_gpd));
        assert!(
            c.width > 0.0 && c.width <= hand.max_aperture(),
            "{rel} #{i}: width {}",
            c.width
        );
        if let Some(p) = collides(c, &hand, &points) {
            panic!("{rel} #{i}: point {p:?} inside the hand {c:?}");
        }
        let along = (c.contacts[1] - c.contacts[0]).dot(&c.closing);
        assert!(
            along > 0.0 && (along - c.width).abs() <= 2.0 * params.contact_band,
            "{rel} #{i}: contacts {along} apart, width {}",
            c.width
        );
        for (k, contact) in c.contacts.iter().enumerate() {
            let nearest = points
                .iter()
                .map(|p| (p - contact).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest <= 0.004,
                "{rel} #{i}: contact {k} is {nearest} m off the surface"
            );
            let n = pca_normal(&points, contact, 0.01).expect("enough points around a contact");
            let cos = n.dot(&c.closing).abs();
            assert!(
                cos >= cos_cone,
                "{rel} #{i}: contact {k} normal {:.1}° off the closing axis",
                cos.acos().to_degrees()
            );
        }
    }
}

#[test]
fn krylon_spray_can() {
    check_cloud("gpd/tutorials/krylon.pcd", 50);
}

#[test]
fn milk_carton() {
    check_cloud("pcl/milk.pcd", 20);
}

#[test]
fn scene_points_block_hands_and_foreign_objects_are_not_enclosed() {
    // A 4 cm cube on a table; the table is scene, not segment.
    let mut cube = Vec::new();
    let mut table = Vec::new();
    let s = 0.002;
    for i in 0..=20 {
        for j in 0..=20 {
            let (u, v) = (i as f64 * s - 0.02, j as f64 * s - 0.02);
            cube.push(Point3::new(u, v, 0.04)); // top
            cube.push(Point3::new(u, -0.02, v + 0.02)); // four sides
            cube.push(Point3::new(u, 0.02, v + 0.02));
            cube.push(Point3::new(-0.02, u, v + 0.02));
            cube.push(Point3::new(0.02, u, v + 0.02));
        }
    }
    for i in -60..=60 {
        for j in -60..=60 {
            table.push(Point3::new(i as f64 * 0.003, j as f64 * 0.003, 0.0));
        }
    }
    let hand = HandGeometry::default();
    let params = DetectParams {
        num_samples: 300,
        ..DetectParams::default()
    };
    let scorer = GeometricScorer {
        friction_cone_deg: 20.0,
        min_viable: 6,
    };
    let view = Point3::new(0.0, 0.0, 1.0);
    let (with_table, _) = detect(&cube, &table, &view, &hand, &params, &scorer).unwrap();
    let (alone, _) = detect(&cube, &[], &view, &hand, &params, &scorer).unwrap();
    assert!(
        !with_table.is_empty() && alone.len() > with_table.len(),
        "the table removes hands: {} vs {}",
        with_table.len(),
        alone.len()
    );
    let mut all = cube.clone();
    all.extend_from_slice(&table);
    for c in &with_table {
        assert!(collides(c, &hand, &all).is_none(), "{c:?}");
        // Nothing from below: the table is in the way.
        assert!(
            c.approach.z < 0.5,
            "approach {:?} comes up through the table",
            c.approach
        );
    }
    // The best grasps close across two opposite faces (4 cm); corner-to-corner grasps on the
    // PCA-blurred edges may pass the cone test but must rank far below.
    for c in with_table.iter().take(10) {
        assert!(
            (c.width - 0.04).abs() < 0.006,
            "grasps the 4 cm cube across: {}",
            c.width
        );
    }
    let diagonal = with_table
        .iter()
        .filter(|c| c.width > 0.05)
        .map(|c| c.q_gpd)
        .fold(0.0, f64::max);
    assert!(
        diagonal < 0.5 * with_table[0].q_gpd,
        "diagonal grasps score {diagonal}, best {}",
        with_table[0].q_gpd
    );
}

/// Penetration-free for the pre-shaped hand: its fingers' inner faces at `width / 2 +
/// margin` from the closing centre (where the motion planner opens them), not at the full
/// aperture.
fn collides_preshaped(
    c: &Candidate,
    hand: &HandGeometry,
    margin: f64,
    points: &[Point3<f64>],
) -> Option<Point3<f64>> {
    let inner = c.width / 2.0 + margin;
    points.iter().copied().find(|p| {
        let d = p - c.base;
        let (x, y, z) = (d.dot(&c.approach), d.dot(&c.closing), d.dot(&c.hand_axis));
        let finger = (0.0..=hand.hand_depth).contains(&x)
            && (y.abs() >= inner && y.abs() <= inner + hand.finger_width)
            && z.abs() <= hand.hand_height / 2.0;
        let palm = (-hand.palm_depth..0.0).contains(&x)
            && y.abs() <= hand.palm_width / 2.0
            && z.abs() <= hand.palm_height / 2.0;
        finger || palm
    })
}

#[test]
fn a_preshaped_hand_grasps_a_thin_rope_beside_a_box_that_the_open_hand_cannot() {
    // A rope of 8 mm radius lying along x on the floor (its upper three quarters seen, the
    // floor around it, none under it) beside a 4 cm high box 3.5 cm from its axis: the fully
    // open hand (fingers 5 cm out) encloses the box too, the pre-shaped one does not.
    let r = 0.008;
    let mut rope = Vec::new();
    for i in 0..=60 {
        let x = -0.06 + i as f64 * 0.002;
        for k in 0..32 {
            let a = std::f64::consts::TAU * k as f64 / 32.0;
            let (y, z) = (r * a.cos(), r + r * a.sin());
            if z > 0.25 * r {
                rope.push(Point3::new(x, y, z));
            }
        }
    }
    let floor: Vec<Point3<f64>> = (-40..=40)
        .flat_map(|i| (-40..=40).map(move |j| Point3::new(i as f64 * 0.003, j as f64 * 0.003, 0.0)))
        .filter(|p| p.y.abs() > r && p.y < 0.035)
        .collect();
    let mut scene = floor.clone();
    for i in -40..=40 {
        for k in 0..=20 {
            let (x, z) = (i as f64 * 0.003, k as f64 * 0.002);
            scene.push(Point3::new(x, 0.035, z));
            scene.push(Point3::new(x, 0.035 + 0.002 * (k % 10) as f64, 0.04));
        }
    }
    let hand = HandGeometry::default();
    let scorer = GeometricScorer {
        friction_cone_deg: 20.0,
        min_viable: 6,
    };
    let view = Point3::new(0.0, 0.0, 1.0);
    let open = DetectParams {
        num_samples: 300,
        ..DetectParams::default()
    };
    let preshaped = DetectParams {
        preshape_margin: 0.01,
        ..open.clone()
    };
    let (a, sa) = detect(&rope, &scene, &view, &hand, &open, &scorer).unwrap();
    let (b, sb) = detect(&rope, &scene, &view, &hand, &preshaped, &scorer).unwrap();
    assert!(
        b.len() >= 10 && a.is_empty(),
        "pre-shaped {} candidates ({sb:?}), fully open {} ({sa:?})",
        b.len(),
        a.len()
    );
    let mut all = rope.clone();
    all.extend_from_slice(&scene);
    for c in &b {
        assert!(
            collides_preshaped(c, &hand, preshaped.preshape_margin, &all).is_none(),
            "{c:?}"
        );
        assert!(
            (c.width - 2.0 * r).abs() < 0.005,
            "across the rope: {}",
            c.width
        );
        assert!(c.approach.z < -0.8, "from above: {:?}", c.approach);
    }
    // The fully open hand's candidates are penetration-free with its own fingers.
    for c in &a {
        assert!(collides(c, &hand, &all).is_none(), "{c:?}");
    }
}
