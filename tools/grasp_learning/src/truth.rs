//! Ground-truth labels of grasp candidates from the true, complete object surfaces.
//!
//! The rule (what "the grasp holds" means here), for a candidate's open hand (the pose
//! `detect` returns: fingers `hand_depth` long from the palm's inner face along approach,
//! centred on the contacts, inner faces as far apart as the gripper opens for the approach:
//! [`HandGeometry::approach_opening`], the pre-shaped width the motion planner commands, or
//! `max_aperture` for a hand that always opens fully):
//!
//! 1. **No collision**: no point of any object's true surface (densely sampled, 1.5 mm, from
//!    the same tessellation the camera renders, the hidden sides included) lies inside either
//!    finger box or the palm box, and no corner of them is below the ground plane (z = 0).
//! 2. **One object**: no point of another object lies in the closing region (between the
//!    fingers, `|z| ≤ hand_height/2`).
//! 3. **Something to grasp**: the target's true surface has points in the closing region.
//! 4. **Antipodal within the friction cone**: closing the parallel fingers, each touches the
//!    target at its extreme point along the closing axis; the contact patch (target points in
//!    the closing region within `PATCH_BAND` = 1.5 mm of that extreme) must face the finger:
//!    the direction of its mean outward normal within the friction cone (`friction_cone_deg`,
//!    the detector's 20°) of the finger's pushing direction, and at least a third of its
//!    points individually inside the cone (a curved surface touches in a small patch around
//!    its extreme; an edge between two faces both tilted out of the cone does not hold).
//!
//! Ends at those kinematic checks: no physics simulation (mass, torque about the contacts).

use camera_ingest::scene::Scene;
use camera_ingest::tessellate::tessellate;
use grasp_detection::cloud::Grid;
use grasp_detection::grasp_image::HandPose;
use grasp_detection::hand::HandGeometry;
use nalgebra::{Point3, Vector3};
use rand::Rng;

/// Spacing of the true-surface samples, m.
pub const SURFACE_SPACING: f64 = 0.0015;
/// Thickness of a contact patch along closing, m.
pub const PATCH_BAND: f64 = 0.0015;

/// The rule in one sentence, for manifests and file headers.
pub const LABEL_RULE: &str = "positive iff, on the true complete surfaces (1.5 mm samples): no surface point inside the open hand's fingers (opened as the planner opens them: the grasp width plus the pre-shape margin on each side) or palm and none of them below the ground; no other object between the fingers; the target between the fingers; each finger's contact patch (1.5 mm band at the extreme along closing) faces it: the direction of its mean outward normal within the 20 deg friction cone of the finger's push and at least a third of its points inside the cone";

/// Why a candidate is negative (or that it is positive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The grasp holds.
    Positive,
    /// Fingers or palm hit a surface or the ground.
    Collision,
    /// Another object between the fingers.
    Foreign,
    /// Nothing of the target between the fingers.
    Empty,
    /// A contact patch is outside the friction cone.
    Friction,
}

/// The true surfaces of a scene (ground excluded: it is the plane z = 0).
#[derive(Debug)]
pub struct Truth {
    points: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
    labels: Vec<u16>,
    grid: Grid,
}

impl Truth {
    /// Samples every non-support instance of `scene`.
    pub fn new(scene: &Scene, rng: &mut impl Rng) -> Self {
        let mut points = Vec::new();
        let mut normals = Vec::new();
        let mut labels = Vec::new();
        let area_per_point = SURFACE_SPACING * SURFACE_SPACING;
        for prim in &scene.primitives {
            if scene.instances[prim.label as usize - 1].support {
                continue;
            }
            let mesh = tessellate(&prim.shape, scene.tessellation_tolerance_m)
                .transformed(&prim.world_from_object);
            for t in &mesh.triangles {
                let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
                let cr = (b - a).cross(&(c - a));
                let area = 0.5 * cr.norm();
                if area <= 0.0 {
                    continue;
                }
                let n = cr / (2.0 * area);
                let want = area / area_per_point;
                let mut k = want.floor() as usize;
                if rng.random::<f64>() < want.fract() {
                    k += 1;
                }
                for _ in 0..k {
                    let (mut r1, mut r2): (f64, f64) = (rng.random(), rng.random());
                    if r1 + r2 > 1.0 {
                        (r1, r2) = (1.0 - r1, 1.0 - r2);
                    }
                    points.push(a + (b - a) * r1 + (c - a) * r2);
                    normals.push(n);
                    labels.push(prim.label);
                }
            }
        }
        let grid = Grid::new(&points, 0.04);
        Self {
            points,
            normals,
            labels,
            grid,
        }
    }

    /// Number of surface samples.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The label of a candidate hand on `target`, its fingers `opening` apart
    /// ([`HandGeometry::approach_opening`]; see the module doc).
    pub fn label(
        &self,
        hand: &HandGeometry,
        pose: &HandPose,
        opening: f64,
        target: u16,
        friction_cone_deg: f64,
        near: &mut Vec<u32>,
    ) -> Outcome {
        let w = opening;
        let (fw, hd, hh) = (hand.finger_width, hand.hand_depth, hand.hand_height / 2.0);
        let (pd, pw, ph) = (
            hand.palm_depth,
            hand.palm_width / 2.0,
            hand.palm_height / 2.0,
        );
        let to_world = |x: f64, y: f64, z: f64| {
            pose.base + pose.approach * x + pose.closing * y + pose.hand_axis * z
        };
        // Boxes as (x range, |y| range, |z| max); the ground test on their corners.
        let boxes = [
            ([0.0, hd], [w / 2.0, w / 2.0 + fw], hh),
            ([-pd, 0.0], [0.0, pw], ph),
        ];
        for (xr, yr, zm) in boxes {
            for x in xr {
                for y in [-yr[1], yr[1]] {
                    for z in [-zm, zm] {
                        if to_world(x, y, z).z < 0.0 {
                            return Outcome::Collision;
                        }
                    }
                }
            }
        }
        let r = (hd.max(pd).powi(2) + pw.max(w / 2.0 + fw).powi(2) + ph.max(hh).powi(2)).sqrt();
        near.clear();
        self.grid.within(&self.points, &pose.base, r, near);
        let cos_fc = friction_cone_deg.to_radians().cos();
        let mut ymin = f64::INFINITY;
        let mut ymax = f64::NEG_INFINITY;
        let mut inside: Vec<(f64, Vector3<f64>)> = Vec::new();
        for &i in near.iter() {
            let d = self.points[i as usize] - pose.base;
            let (x, y, z) = (
                d.dot(&pose.approach),
                d.dot(&pose.closing),
                d.dot(&pose.hand_axis),
            );
            let ay = y.abs();
            let finger =
                (0.0..=hd).contains(&x) && ay >= w / 2.0 && ay <= w / 2.0 + fw && z.abs() <= hh;
            let palm = (-pd..=0.0).contains(&x) && ay <= pw && z.abs() <= ph;
            if finger || palm {
                return Outcome::Collision;
            }
            if (0.0..=hd).contains(&x) && ay < w / 2.0 && z.abs() <= hh {
                if self.labels[i as usize] != target {
                    return Outcome::Foreign;
                }
                inside.push((y, self.normals[i as usize]));
                ymin = ymin.min(y);
                ymax = ymax.max(y);
            }
        }
        if inside.is_empty() {
            return Outcome::Empty;
        }
        // Left finger (at -y) pushes along +closing: the patch's outward normal must point to
        // -closing, within the cone; the right one mirrored.
        for (extreme, sign) in [(ymin, -1.0), (ymax, 1.0)] {
            let patch = inside
                .iter()
                .filter(|(y, _)| (y - extreme).abs() <= PATCH_BAND);
            let (mut sum, mut ok, mut n) = (Vector3::zeros(), 0usize, 0usize);
            for (_, nv) in patch {
                sum += nv;
                n += 1;
                if sign * nv.dot(&pose.closing) >= cos_fc {
                    ok += 1;
                }
            }
            let norm = sum.norm();
            if n == 0 || norm < 1e-9 || sign * sum.dot(&pose.closing) / norm < cos_fc || 3 * ok < n
            {
                return Outcome::Friction;
            }
        }
        Outcome::Positive
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn scene(width: f64) -> Scene {
        let text = format!(
            "[[objects]]\nname = \"ground\"\nshape = \"plane\"\nsupport = true\nextent_m = [1, 1]\n\n[[objects]]\nname = \"box\"\nshape = \"box\"\nsize_m = [{width}, 0.04, 0.05]\npose = {{ position_m = [0.0, 0.0, 0.025] }}\n"
        );
        Scene::from_toml_str(&text, "t.toml".as_ref()).unwrap()
    }

    fn top_down(z: f64) -> HandPose {
        // Approach straight down, closing along x.
        let approach = -Vector3::z();
        let closing = Vector3::x();
        HandPose {
            base: Point3::new(0.0, 0.0, z),
            approach,
            closing,
            hand_axis: approach.cross(&closing),
        }
    }

    #[test]
    fn a_box_between_the_fingers_holds_and_a_wide_one_collides() {
        let hand = HandGeometry::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut near = Vec::new();
        let open = hand.max_aperture();
        let t = Truth::new(&scene(0.04), &mut rng);
        assert!(t.len() > 1000);
        assert_eq!(
            t.label(&hand, &top_down(0.07), open, 2, 20.0, &mut near),
            Outcome::Positive
        );
        // Too low: the fingertips go below the ground.
        assert_eq!(
            t.label(&hand, &top_down(0.05), open, 2, 20.0, &mut near),
            Outcome::Collision
        );
        // Too high: nothing between the fingers.
        assert_eq!(
            t.label(&hand, &top_down(0.12), open, 2, 20.0, &mut near),
            Outcome::Empty
        );
        // Closing along the diagonal of the box's top view: the contacts are edges.
        let mut diag = top_down(0.07);
        diag.closing = Vector3::new(1.0, 1.0, 0.0).normalize();
        diag.hand_axis = diag.approach.cross(&diag.closing);
        assert_eq!(
            t.label(&hand, &diag, open, 2, 20.0, &mut near),
            Outcome::Friction
        );
        // A neighbour 2 mm beyond the fully open finger's inner face: the fully open hand
        // lands on it, the pre-shaped one (40 mm box + 10 mm each side) clears it.
        let text = "[[objects]]\nname = \"ground\"\nshape = \"plane\"\nsupport = true\nextent_m = [1, 1]\n\n[[objects]]\nname = \"box\"\nshape = \"box\"\nsize_m = [0.04, 0.04, 0.05]\npose = { position_m = [0.0, 0.0, 0.025] }\n\n[[objects]]\nname = \"neighbour\"\nshape = \"box\"\nsize_m = [0.03, 0.04, 0.05]\npose = { position_m = [0.067, 0.0, 0.025] }\n";
        let crowded = Truth::new(
            &Scene::from_toml_str(text, "t.toml".as_ref()).unwrap(),
            &mut rng,
        );
        assert_eq!(
            crowded.label(&hand, &top_down(0.07), open, 2, 20.0, &mut near),
            Outcome::Collision
        );
        let shaped = hand.approach_opening(0.04, 0.01);
        assert!((shaped - 0.06).abs() < 1e-12);
        assert_eq!(hand.approach_opening(0.04, 0.0), open);
        assert_eq!(hand.approach_opening(0.095, 0.01), open);
        assert_eq!(
            crowded.label(&hand, &top_down(0.07), shaped, 2, 20.0, &mut near),
            Outcome::Positive
        );
        let wide = Truth::new(&scene(0.11), &mut rng);
        assert_eq!(
            wide.label(&hand, &top_down(0.07), open, 2, 20.0, &mut near),
            Outcome::Collision
        );
    }
}
