//! The space the camera saw empty, and the check that a hand stays inside it.
//!
//! The collision test of [`crate::candidates`] can only reject a hand that hits a *seen*
//! point. A finger that goes down the side of an object no view saw, or past the ground hidden
//! behind it, passes that test and then collides with the real object. GPD has the same blind
//! spot (its candidates are checked against the observed cloud alone); the learned labels
//! showed it is the cause of most scenes whose every candidate fails (BENCHMARKS, "Learned
//! grasp quality").
//!
//! [`SeenSpace`] keeps, for every view the map was built from, a coarse depth buffer of the
//! observed points as that camera sees them (each point splatted over the pixels its surface
//! patch covers, nearest depth kept). A point `q` was **seen free** when some view has it in
//! its field of view, in front of the camera, and at least `margin` nearer than the observed
//! surface along the same pixel (a pixel with no observed point: the ray went on past the
//! points, so `q` is free too). A hand is accepted when the sample points of its open fingers
//! were all seen free ([`SeenSpace::hand_seen_free`]: the fingers up to their last quarter).
//!
//! The buffers are built from the points, not from the raw depth images, so the pipeline can
//! run the check on the map's points and the poses of the views that built the map; the
//! training data generator runs it on the points of its rendered views.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use crate::grasp_image::HandPose;
use crate::hand::HandGeometry;

/// A camera the observed points were seen from: its pose and pinhole intrinsics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCamera {
    /// Camera optical frame (z forward, x right, y down) in the frame of the points.
    pub world_from_camera: Isometry3<f64>,
    /// `fx, fy, cx, cy` of the full image, pixels.
    pub intrinsics: [f64; 4],
    /// Image width and height, pixels.
    pub size: [u32; 2],
}

/// `[free_space]` of `config/grasp_detection.toml`: the free-space check and the views it
/// keeps.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FreeSpaceParams {
    /// Drop the candidates whose fingers reach into space no view saw free.
    pub enabled: bool,
    /// Image pixels per buffer pixel along each axis.
    pub downscale: u32,
    /// Radius of the surface patch each observed point stands for (about the point spacing),
    /// metres.
    pub splat_radius_m: f64,
    /// How much nearer than the observed surface a point must be to count as seen free
    /// (depth noise, the patch's tilt), metres.
    pub margin_m: f64,
    /// Points nearer to a camera than this are not seen by it, metres.
    pub min_range_m: f64,
    /// Only frames taken while the camera stood still are views: within this distance of the
    /// previous frame's optical centre, metres...
    pub still_translation_m: f64,
    /// ... and this angle of its optical axis, degrees. (At 30 Hz the moving arm yields a
    /// distinct pose every frame, which would fill `max_views` before the last view pose.)
    pub still_angle_deg: f64,
    /// A still camera pose is kept as another view when its optical centre is this far from
    /// every kept one, metres...
    pub view_separation_m: f64,
    /// ... or its optical axis this far from theirs, degrees.
    pub view_angle_deg: f64,
    /// At most this many views are kept (later ones are counted and dropped).
    pub max_views: usize,
}

impl Default for FreeSpaceParams {
    fn default() -> Self {
        Self {
            enabled: true,
            downscale: 4,
            splat_radius_m: 0.004,
            margin_m: 0.005,
            min_range_m: 0.1,
            still_translation_m: 0.001,
            still_angle_deg: 0.2,
            view_separation_m: 0.02,
            view_angle_deg: 5.0,
            max_views: 64,
        }
    }
}

impl FreeSpaceParams {
    /// Checks the values; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("free_space.splat_radius_m", self.splat_radius_m),
            ("free_space.margin_m", self.margin_m),
            ("free_space.min_range_m", self.min_range_m),
            ("free_space.still_translation_m", self.still_translation_m),
            ("free_space.still_angle_deg", self.still_angle_deg),
            ("free_space.view_separation_m", self.view_separation_m),
            ("free_space.view_angle_deg", self.view_angle_deg),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{key}: expected a positive number, found {v}"));
            }
        }
        if !(1..=16).contains(&self.downscale) {
            return Err(format!(
                "free_space.downscale: expected 1 to 16 image pixels per buffer pixel, found {}",
                self.downscale
            ));
        }
        if self.max_views == 0 {
            return Err("free_space.max_views: expected at least 1".into());
        }
        Ok(())
    }
}

/// The distinct camera poses, taken while the camera stood still, that the map was built
/// from, in arrival order (see [`FreeSpaceParams::still_translation_m`] and
/// [`FreeSpaceParams::view_separation_m`]).
#[derive(Debug, Clone, Default)]
pub struct ViewSet {
    views: Vec<ViewCamera>,
    previous: Option<ViewCamera>,
    dropped: u64,
}

/// Whether `a` and `b` are within `dist` of each other and their optical axes within `deg`,
/// with the same intrinsics.
fn close(a: &ViewCamera, b: &ViewCamera, dist: f64, deg: f64) -> bool {
    let (ta, tb) = (&a.world_from_camera, &b.world_from_camera);
    let axis = |t: &Isometry3<f64>| t.rotation * nalgebra::Vector3::z();
    (ta.translation.vector - tb.translation.vector).norm() < dist
        && axis(ta).dot(&axis(tb)) > deg.to_radians().cos()
        && a.intrinsics == b.intrinsics
        && a.size == b.size
}

impl ViewSet {
    /// Takes the camera of the next depth frame: kept as a view when the camera stood still
    /// since the previous frame and no kept view is within the separation and the angle of
    /// it; returns whether it was kept.
    pub fn offer(&mut self, view: ViewCamera, p: &FreeSpaceParams) -> bool {
        let still = self
            .previous
            .replace(view)
            .is_some_and(|prev| close(&prev, &view, p.still_translation_m, p.still_angle_deg));
        if !still
            || self
                .views
                .iter()
                .any(|k| close(k, &view, p.view_separation_m, p.view_angle_deg))
        {
            return false;
        }
        if self.views.len() >= p.max_views {
            self.dropped += 1;
            return false;
        }
        self.views.push(view);
        true
    }

    /// Forgets every view (the map was reset).
    pub fn clear(&mut self) {
        self.views.clear();
        self.previous = None;
        self.dropped = 0;
    }

    /// The kept views.
    pub fn views(&self) -> &[ViewCamera] {
        &self.views
    }

    /// Distinct views dropped because [`FreeSpaceParams::max_views`] were kept.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// One view's depth buffer.
#[derive(Debug, Clone)]
struct ViewBuffer {
    camera_from_world: Isometry3<f64>,
    /// `fx, fy, cx, cy` at the buffer's resolution.
    k: [f64; 4],
    w: usize,
    h: usize,
    /// Nearest observed depth per pixel, metres; `INFINITY` where nothing was observed.
    depth: Vec<f32>,
}

impl ViewBuffer {
    fn new(view: &ViewCamera, points: &[Point3<f64>], p: &FreeSpaceParams) -> Self {
        let s = f64::from(p.downscale.max(1));
        let [fx, fy, cx, cy] = view.intrinsics;
        // Pixel centres: image pixel u covers [u, u + 1); buffer pixel b covers image pixels
        // [b s, (b + 1) s).
        let k = [fx / s, fy / s, cx / s, cy / s];
        let w = (f64::from(view.size[0]) / s).ceil() as usize;
        let h = (f64::from(view.size[1]) / s).ceil() as usize;
        let mut buf = Self {
            camera_from_world: view.world_from_camera.inverse(),
            k,
            w,
            h,
            depth: vec![f32::INFINITY; w * h],
        };
        for q in points {
            let c = buf.camera_from_world * q;
            if c.z <= p.min_range_m {
                continue;
            }
            let u = k[0] * c.x / c.z + k[2];
            let v = k[1] * c.y / c.z + k[3];
            let ru = (p.splat_radius_m * k[0] / c.z).max(0.5);
            let rv = (p.splat_radius_m * k[1] / c.z).max(0.5);
            let (u0, u1) = (
                (u - ru).floor().max(0.0),
                (u + ru).floor().min(w as f64 - 1.0),
            );
            let (v0, v1) = (
                (v - rv).floor().max(0.0),
                (v + rv).floor().min(h as f64 - 1.0),
            );
            if u0 > u1 || v0 > v1 {
                continue;
            }
            let z = c.z as f32;
            for y in v0 as usize..=v1 as usize {
                let row = &mut buf.depth[y * w..(y + 1) * w];
                for d in &mut row[u0 as usize..=u1 as usize] {
                    if z < *d {
                        *d = z;
                    }
                }
            }
        }
        buf
    }

    fn sees_free(&self, q: &Point3<f64>, p: &FreeSpaceParams) -> bool {
        let c = self.camera_from_world * q;
        if c.z <= p.min_range_m {
            return false;
        }
        let u = self.k[0] * c.x / c.z + self.k[2];
        let v = self.k[1] * c.y / c.z + self.k[3];
        if !(u >= 0.0 && v >= 0.0 && u < self.w as f64 && v < self.h as f64) {
            return false;
        }
        let d = self.depth[v as usize * self.w + u as usize];
        c.z + p.margin_m < f64::from(d)
    }
}

/// The space seen free by a set of views (see the module doc).
#[derive(Debug, Clone)]
pub struct SeenSpace {
    views: Vec<ViewBuffer>,
    params: FreeSpaceParams,
}

impl SeenSpace {
    /// Depth buffers of `points` (everything observed around the object: segment and scene)
    /// as each of `views` sees them.
    pub fn new(views: &[ViewCamera], points: &[Point3<f64>], params: FreeSpaceParams) -> Self {
        Self {
            views: views
                .iter()
                .map(|v| ViewBuffer::new(v, points, &params))
                .collect(),
            params,
        }
    }

    /// Number of views.
    pub fn view_count(&self) -> usize {
        self.views.len()
    }

    /// Whether some view saw `q` free.
    pub fn seen_free(&self, q: &Point3<f64>) -> bool {
        self.views.iter().any(|v| v.sees_free(q, &self.params))
    }

    /// Whether the open hand at `pose` (inner finger faces `opening` apart) lies in seen-free
    /// space where it matters: samples on both faces of each finger box at a quarter, half
    /// and three quarters of its length from the palm, at the middle and the two edges of its
    /// height (18 per finger).
    ///
    /// Not sampled, by measurement on the labelled data (150 objects, 22 410 candidates,
    /// BENCHMARKS "Learned grasp quality"): the fingertips' last quarter was unseen for 58 %
    /// of the true positives (the tips of a grasp that holds go down beside the object's
    /// lower half, in its shadow from every view); the palm's face for 28 % (it rests on the
    /// surface the hand is pushed against). The three sampled rows keep 96 % of the positives
    /// and reject 87 % of the hands that collide with an unseen part.
    pub fn hand_seen_free(&self, hand: &HandGeometry, pose: &HandPose, opening: f64) -> bool {
        let (fw, hd, hh) = (hand.finger_width, hand.hand_depth, hand.hand_height / 2.0);
        let w = opening / 2.0;
        let at = |x: f64, y: f64, z: f64| {
            pose.base + pose.approach * x + pose.closing * y + pose.hand_axis * z
        };
        (1..=3).all(|i| {
            let x = hd * f64::from(i) / 4.0;
            [w, w + fw, -w, -w - fw]
                .iter()
                .all(|&y| [-hh, 0.0, hh].iter().all(|&z| self.seen_free(&at(x, y, z))))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// A camera at height `h` looking straight down (optical z = -world z).
    fn down_camera(h: f64) -> ViewCamera {
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        ViewCamera {
            world_from_camera: Isometry3::from_parts(Translation3::new(0.0, 0.0, h), rot),
            intrinsics: [615.0, 615.0, 320.0, 240.0],
            size: [640, 480],
        }
    }

    /// A floor at z = 0 with a 4 cm cube on it at the origin, 3 mm samples of what a camera
    /// above sees (floor and the cube's top).
    fn floor_and_cube() -> Vec<Point3<f64>> {
        let mut pts = Vec::new();
        let n = 100;
        for i in -n..=n {
            for j in -n..=n {
                let (x, y) = (f64::from(i) * 0.003, f64::from(j) * 0.003);
                if x.abs() <= 0.02 && y.abs() <= 0.02 {
                    pts.push(Point3::new(x, y, 0.04));
                } else {
                    pts.push(Point3::new(x, y, 0.0));
                }
            }
        }
        pts
    }

    #[test]
    fn above_a_surface_is_free_below_it_is_not() {
        let space = SeenSpace::new(&[down_camera(0.5)], &floor_and_cube(), Default::default());
        assert!(space.seen_free(&Point3::new(0.1, 0.0, 0.01)));
        assert!(space.seen_free(&Point3::new(0.0, 0.0, 0.05)));
        // Inside the cube, under the floor, within the margin of the floor.
        assert!(!space.seen_free(&Point3::new(0.0, 0.0, 0.02)));
        assert!(!space.seen_free(&Point3::new(0.1, 0.0, -0.01)));
        assert!(!space.seen_free(&Point3::new(0.1, 0.0, 0.003)));
        // Outside the field of view, behind the camera.
        assert!(!space.seen_free(&Point3::new(2.0, 0.0, 0.0)));
        assert!(!space.seen_free(&Point3::new(0.0, 0.0, 0.6)));
    }

    #[test]
    fn an_oblique_view_frees_what_the_cube_hides_from_another() {
        // A camera 0.5 m to the -x side, looking at the cube: the floor just behind the
        // cube's +x face is in its shadow.
        let eye = Point3::new(-0.35, 0.0, 0.35);
        let target = Point3::new(0.0, 0.0, 0.02);
        let d = down_camera(0.5);
        let side = ViewCamera {
            world_from_camera: camera_ingest::look_at(&eye, &target, &Vector3::z()).unwrap(),
            ..d
        };
        let mut pts = floor_and_cube();
        // The cube's -x face, which this camera sees; the floor in its shadow is unseen.
        pts.retain(|p| !(p.z == 0.0 && p.x > 0.02 && p.x < 0.06 && p.y.abs() < 0.02));
        for i in 0..14 {
            for j in -7..=7 {
                pts.push(Point3::new(
                    -0.02,
                    f64::from(j) * 0.003,
                    f64::from(i) * 0.003,
                ));
            }
        }
        let shadow = Point3::new(0.03, 0.0, 0.01);
        let only_side = SeenSpace::new(&[side], &pts, Default::default());
        assert!(!only_side.seen_free(&shadow));
        let both = SeenSpace::new(&[side, down_camera(0.5)], &pts, Default::default());
        assert!(both.seen_free(&shadow));
    }

    #[test]
    fn a_hand_beside_the_cube_is_free_one_through_the_floor_is_not() {
        let space = SeenSpace::new(&[down_camera(0.5)], &floor_and_cube(), Default::default());
        let hand = HandGeometry::default();
        // Top-down grasp of the cube: fingertips 1 cm above the floor.
        let mut pose = HandPose {
            base: Point3::new(0.0, 0.0, 0.01 + hand.hand_depth),
            approach: -Vector3::z(),
            closing: Vector3::x(),
            hand_axis: Vector3::y(),
        };
        assert!(space.hand_seen_free(&hand, &pose, 0.06));
        // 3 cm lower: the fingers' three-quarter row is under the floor.
        pose.base.z -= 0.03;
        assert!(!space.hand_seen_free(&hand, &pose, 0.06));
        // Opened too little: the fingers are inside the cube.
        pose.base.z += 0.03;
        assert!(!space.hand_seen_free(&hand, &pose, 0.03));
    }

    #[test]
    fn bad_values_name_the_key() {
        assert!(FreeSpaceParams::default().validate().is_ok());
        let e = FreeSpaceParams {
            margin_m: -0.001,
            ..FreeSpaceParams::default()
        }
        .validate()
        .unwrap_err();
        assert!(
            e.contains("free_space.margin_m") && e.contains("-0.001"),
            "{e}"
        );
        let e = FreeSpaceParams {
            downscale: 0,
            ..FreeSpaceParams::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("free_space.downscale"), "{e}");
    }

    #[test]
    fn views_are_kept_once_and_up_to_the_cap() {
        let p = FreeSpaceParams {
            max_views: 2,
            ..FreeSpaceParams::default()
        };
        let mut set = ViewSet::default();
        let a = down_camera(0.5);
        // A pose is a view from its second frame on: the camera stands still.
        assert!(!set.offer(a, &p));
        assert!(set.offer(a, &p));
        assert!(!set.offer(a, &p), "the same view once");
        // Moving 5 mm per frame: no view, however far it gets.
        let mut m = a;
        for _ in 0..20 {
            m.world_from_camera.translation.vector.y += 0.005;
            assert!(!set.offer(m, &p));
        }
        // Stopped 1 cm from the first view, same axis: the same view.
        let mut b = a;
        b.world_from_camera.translation.vector.x += 0.01;
        assert!(!set.offer(b, &p) && !set.offer(b, &p));
        // Stopped turned by 10 degrees: another view.
        let mut c = a;
        c.world_from_camera.rotation *=
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians());
        assert!(!set.offer(c, &p) && set.offer(c, &p));
        // A third distinct view is over the cap.
        let mut d = a;
        d.world_from_camera.translation.vector.x += 0.1;
        assert!(!set.offer(d, &p) && !set.offer(d, &p));
        assert!(set.dropped() == 1 && set.views().len() == 2);
        set.clear();
        assert!(set.views().is_empty() && set.dropped() == 0);
        assert!(!set.offer(a, &p), "no previous frame after a reset");
    }

    #[test]
    fn a_side_view_keeps_the_can_grasps_whose_fingers_it_sees() {
        use crate::candidates::detect;
        use crate::hand::DetectParams;
        use crate::quality::GeometricScorer;
        use crate::synthetic::{cylinder, ground};
        let axis = Point3::new(0.55, 0.05, 0.0);
        let can = cylinder(axis, 0.035, 0.16, 6000);
        let floor = ground(0.55, 0.05, 0.0, 0.3, 0.006);
        let params = DetectParams::default();
        let scorer = GeometricScorer {
            friction_cone_deg: params.friction_cone_deg,
            min_viable: params.min_viable,
        };
        let hand = HandGeometry::default();
        let centre = Point3::new(axis.x, axis.y, 0.08);
        let (cands, _) = detect(
            &can,
            &floor,
            &(centre + Vector3::z()),
            &hand,
            &params,
            &scorer,
        )
        .unwrap();
        let mut all = can.clone();
        all.extend_from_slice(&floor);
        let d = down_camera(0.5);
        let view = |dx: f64| ViewCamera {
            world_from_camera: camera_ingest::look_at(
                &(centre + Vector3::new(dx, 0.0, 0.35)),
                &centre,
                &Vector3::z(),
            )
            .unwrap(),
            ..d
        };
        let kept = |views: &[ViewCamera]| -> Vec<&crate::candidates::Candidate> {
            let space = SeenSpace::new(views, &all, FreeSpaceParams::default());
            cands
                .iter()
                .filter(|c| {
                    let opening = hand.approach_opening(c.width, params.preshape_margin);
                    space.hand_seen_free(&hand, &HandPose::from(*c), opening)
                })
                .collect()
        };
        let one = kept(&[view(-0.4)]);
        assert!(
            !one.is_empty() && one.len() < cands.len(),
            "{} of {}",
            one.len(),
            cands.len()
        );
        // Seen from -x, a finger beyond the can along x is in its shadow: the kept hands
        // close across the view, not along it (the sampler also closes along it).
        assert!(cands.iter().any(|c| c.closing.x.abs() >= 0.8));
        for c in &one {
            assert!(c.closing.x.abs() < 0.8, "closing {:?}", c.closing);
        }
        let both = kept(&[view(-0.4), view(0.4)]);
        assert!(both.len() > one.len(), "{} vs {}", both.len(), one.len());
    }
}
