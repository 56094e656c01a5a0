//! Antipodal grasp candidates, GPD-style (ten Pas et al.): samples on the segment, a local
//! frame per sample, a hand search over orientations and finger placements, the antipodal
//! test with a friction cone, and rejection of hands that collide with any scene point.
//!
//! Hand frame of a candidate (see [`crate::hand::HandGeometry`]): `x` along `approach`, `y`
//! along `closing`, `z` along `hand_axis = approach × closing`. For a sample `p` with normal
//! `n` and curvature axis `a`, orientation `θ ∈ (-90°, 90°)` gives
//! `approach = -(cos θ n + sin θ (a × n))`, `hand_axis = a`, `closing = a × approach`. Only the
//! points in the slab `|z| ≤ hand_height / 2` can touch the hand. Finger placements shift the
//! open hand along `y` with the sample between the fingers; the hand is pushed along
//! `approach` as deep as it goes (fingertips at most `hand_depth` past the first surface point
//! between the fingers, never into a point in front of a finger, and `clearance` short of any
//! point of another object between the fingers: the support under the object, a neighbour),
//! with at least `init_bite` of the object between the fingers and the sample inside the hand. A parallel gripper closes
//! symmetrically, so a hand that fits is re-centred on the contacts and checked again.
//!
//! Rejected: a finger or the hand body (`palm_*`: its box behind the fingers, wider and
//! higher than them; conservatively, any point in front of its face) would hit a scene point
//! (segment or not); the hand cannot get `init_bite` of the object between its fingers before
//! it would reach another object's point there (it would grasp that too); the contact regions
//! (points of the segment within `contact_band` of each finger's contact) do not each hold
//! `min_viable` points whose normal lies inside the friction cone about the closing axis
//! (unsigned: `|n · closing| ≥ cos(cone)`, since a single view gives no reliable inside/outside);
//! a finger's push is not held by the friction cones (less the margin) at the points where its
//! flat face first touches, those within `touch_depth` of the extreme
//! ([`crate::contact::in_friction_hull`]: a face on a concave wall rests on its two edges and
//! holds when they lie on either side, one beside a rounding rests on the rounding).

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand::seq::index::sample;

use crate::cloud::{Grid, NormalOrientation, local_frame, oriented_normals, voxelize};
use crate::contact::in_friction_hull;
use crate::hand::{DetectParams, HandGeometry};
use crate::quality::GraspScorer;

/// Contact statistics of a candidate (the input of a [`GraspScorer`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactStats {
    /// Mean `|n · closing|` over each contact region (left, right).
    pub mean_cos: [f64; 2],
    /// Points inside the friction cone per region.
    pub viable: [usize; 2],
    /// Points per region.
    pub points: [usize; 2],
    /// Depth of the object between the fingers as a share of the finger length.
    pub bite: f64,
}

/// One antipodal, collision-free hand pose on the segment, in the cloud's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Midpoint between the two contacts (the grasped point).
    pub position: Point3<f64>,
    /// Unit approach direction.
    pub approach: Vector3<f64>,
    /// Unit closing direction.
    pub closing: Vector3<f64>,
    /// Unit hand axis, `approach × closing`.
    pub hand_axis: Vector3<f64>,
    /// Centre of the palm's inner face (fingers start here and extend `hand_depth` along
    /// `approach`), with the open hand centred on the contacts.
    pub base: Point3<f64>,
    /// Where the hand search placed `base` before centring it between the contacts: centred
    /// between the object's extremes (at most `clearance` from `base` along `closing`). The
    /// frame of the learned classifier's grasp image, whose model was trained on hands
    /// placed there ([`Candidate::image_pose`]).
    pub image_base: Point3<f64>,
    /// Opening needed: the object's extent along `closing` between the fingers (its extreme
    /// points in the hand's reach), m; at least the contacts' separation.
    pub width: f64,
    /// Where the fingers touch the surface: for each contact region, its in-cone point nearest
    /// to the centroid of its in-cone points (a point of the downsampled cloud).
    pub contacts: [Point3<f64>; 2],
    /// Contact statistics.
    pub stats: ContactStats,
    /// Grasp quality from the scorer, `[0, 1]`.
    pub q_gpd: f64,
    /// Index of the sample (into the downsampled segment) it was found at.
    pub sample: usize,
}

/// Counters of one detection run.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct DetectStats {
    /// Points of the segment after downsampling.
    pub segment_points: usize,
    /// Points of the collision cloud after downsampling.
    pub scene_points: usize,
    /// Samples drawn.
    pub samples: usize,
    /// Samples without a usable local frame.
    pub degenerate_frames: usize,
    /// Hands (sample × orientation × placement) evaluated.
    pub hands_evaluated: usize,
    /// Hands rejected for collision or for enclosing another object (the sum of the four
    /// counters below).
    pub rejected_collision: usize,
    /// Of those: no point of the segment between the fingers.
    pub rejected_empty: usize,
    /// Of those: the fingers or the hand body would hit a point before the fingertips reach
    /// `init_bite` past the object's front.
    pub rejected_blocked: usize,
    /// Of those: another object's point between the fingers stops them before that depth.
    pub rejected_foreign: usize,
    /// Hands rejected by the antipodal test or the aperture.
    pub rejected_not_antipodal: usize,
    /// Samples moved sideways onto a concave wall's vertex and searched again (the counters
    /// above include the repeated searches).
    pub recentred: usize,
    /// Candidates returned (best placement per sample and orientation).
    pub candidates: usize,
}

/// Bad input to [`detect`].
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The segment has too few points.
    #[error("the segment has {0} points after downsampling; at least 10 are needed")]
    TooFewPoints(usize),
    /// A parameter is out of range.
    #[error("invalid parameters: {0}")]
    Params(String),
}

/// A segment point of a sample's slab in the sample's frame: `d = point - sample`,
/// `dn = d . n`, `db = d . b`, and the normal's components `nn`, `nb`, `na`.
struct LocalPoint {
    dn: f64,
    db: f64,
    nn: f64,
    nb: f64,
    na: f64,
    idx: u32,
}

struct SlabPoint {
    x: f64,
    y: f64,
    nc: f64,
    idx: u32,
}

/// The collision points of a sample's slab in the sample's frame (see [`LocalPoint`]),
/// struct-of-arrays and split by what they can hit, so that the per-orientation binning is
/// three branch-free loops.
#[derive(Default)]
struct CollSlab {
    /// Only the hand body's slab (outside the fingers'): `(dn, db)`.
    palm_only: Vec<[f64; 2]>,
    /// The fingers' slab, the segment's own points.
    own: Vec<[f64; 2]>,
    /// The fingers' slab, points of other objects.
    foreign: Vec<[f64; 2]>,
}

impl CollSlab {
    fn clear(&mut self) {
        self.palm_only.clear();
        self.own.clear();
        self.foreign.clear();
    }
}

/// Per-bin minimum `x` of the slab points, over `y` bins.
struct Bins {
    y0: f64,
    /// `1 / bin width` (the hot loops multiply).
    inv_width: f64,
    min_all: Vec<f64>,
    min_foreign: Vec<f64>,
    min_segment: Vec<f64>,
    min_palm: Vec<f64>,
}

impl Bins {
    fn new(y_half: f64, width: f64) -> Self {
        let n = ((2.0 * y_half) / width).ceil() as usize + 1;
        Self {
            y0: -y_half,
            inv_width: 1.0 / width,
            min_all: vec![f64::INFINITY; n],
            min_foreign: vec![f64::INFINITY; n],
            min_segment: vec![f64::INFINITY; n],
            min_palm: vec![f64::INFINITY; n],
        }
    }

    fn reset(&mut self) {
        self.min_all.fill(f64::INFINITY);
        self.min_foreign.fill(f64::INFINITY);
        self.min_segment.fill(f64::INFINITY);
        self.min_palm.fill(f64::INFINITY);
    }

    /// The bin of `y`, `None` outside the bins. (`t as usize` truncates, which is the floor
    /// for `t >= 0`: no libm call in the hot loop.)
    #[inline]
    fn bin(&self, y: f64) -> Option<usize> {
        let t = (y - self.y0) * self.inv_width;
        (t >= 0.0 && t < self.min_all.len() as f64).then_some(t as usize)
    }

    /// The bin of `y` clamped to `[0, last]`.
    #[inline]
    fn clamped(&self, y: f64, last: usize) -> usize {
        let t = (y - self.y0) * self.inv_width;
        if t > 0.0 { (t as usize).min(last) } else { 0 }
    }

    /// The bin coordinate `t = y sy + oy` (bin `floor(t)`).
    fn scale(&self) -> (f64, f64) {
        (self.inv_width, -self.y0 * self.inv_width)
    }

    /// Bins every point of `pts` (`(dn, db)` in the sample's frame) at hand coordinates
    /// `x = dn an + db ab`, `y = dn cn + db cb` (`dirs = (an, ab, cn, cb)`) into the per-bin
    /// minima of `x`: every slice of `mins` (each with one entry per bin) is updated.
    /// `(sy, oy)` come from [`Bins::scale`].
    #[inline]
    fn bin_min<const N: usize>(
        (sy, oy): (f64, f64),
        pts: &[[f64; 2]],
        (an, ab, cn, cb): (f64, f64, f64, f64),
        mut mins: [&mut [f64]; N],
    ) {
        let n = mins[0].len();
        debug_assert!(mins.iter().all(|m| m.len() == n));
        let (nf, last) = (n as f64, n - 1);
        for &[dn, db] in pts {
            let x = dn * an + db * ab;
            let t = (dn * cn + db * cb) * sy + oy;
            // Branch-free (the points' bins are unpredictable): a point outside the bins
            // goes to a clamped bin with x = +inf, which changes nothing; the saturating
            // cast takes t < 0 to bin 0. Plain comparisons, not f64::min: x is never NaN
            // here, and min's NaN handling doubles the cost of this loop.
            let x = if t >= 0.0 && t < nf { x } else { f64::INFINITY };
            let bi = (t as usize).min(last);
            for m in mins.iter_mut() {
                let v = m[bi];
                m[bi] = if x < v { x } else { v };
            }
        }
    }

    /// Minimum over the bins overlapping `[lo, hi]` (inclusive of partial bins: conservative).
    fn min(&self, v: &[f64], lo: f64, hi: f64) -> f64 {
        let last = v.len() - 1;
        let (a, b) = (self.clamped(lo, last), self.clamped(hi, last));
        if a > b {
            return f64::INFINITY;
        }
        v[a..=b].iter().copied().fold(f64::INFINITY, f64::min)
    }
}

/// The sideways offset (along the hand axis, m) that centres a flat face on the concave wall
/// it touches, or `None` when the wall is not concave across the face, already centred
/// (within 0.3 mm) or its vertex lies beyond the face (`|z| > half_height`).
///
/// `points`: the contact region in hand coordinates `(x, y, z)` (approach, closing, hand
/// axis), `y` signed so that the face first touches at the largest `y`. The wall is fitted
/// as `y = c0 + c1 z + c2 z^2 + c3 x + c4 x^2 + c5 x z` (least squares; the `x` terms take
/// the wall's shape along the finger, a doubly curved one such as a torus's seen at a slant);
/// concave across the face means `c2` at least [`MIN_CONCAVE_CURVATURE`] (a radius of 15 cm
/// or less), and its vertex, at the height `x_t` of the wall's first touch, is
/// `-(c1 + c5 x_t) / (2 c2)`.
fn concave_vertex(points: impl Iterator<Item = (f64, f64, f64)>, half_height: f64) -> Option<f64> {
    let mut ata = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    let mut aty = nalgebra::SVector::<f64, 6>::zeros();
    let (mut count, mut below, mut above) = (0usize, false, false);
    let (mut x_at_max, mut y_max) = (0.0, f64::NEG_INFINITY);
    // Coordinates in units of the half height keep the normal equations well conditioned.
    let s = half_height;
    for (x, y, z) in points {
        let (u, v) = (z / s, x / s);
        let row = nalgebra::SVector::<f64, 6>::from_column_slice(&[1.0, u, u * u, v, v * v, u * v]);
        ata += row * row.transpose();
        aty += row * (y / s);
        count += 1;
        if y > y_max {
            (x_at_max, y_max) = (x, y);
        }
        below |= u < -0.3;
        above |= u > 0.3;
    }
    if count < MIN_FIT_POINTS || !below || !above {
        return None;
    }
    // A sparse region (a 5 mm map seen at a slant) gets the plain model without the `x^2`
    // and `x z` terms.
    let (c1, c2, c5) = if count >= 12 {
        let c = ata.cholesky()?.solve(&aty);
        (c[1], c[2], c[5])
    } else {
        let a4: nalgebra::SMatrix<f64, 4, 4> = ata.fixed_view::<4, 4>(0, 0).into();
        let c = a4.cholesky()?.solve(&aty.fixed_rows::<4>(0).into_owned());
        (c[1], c[2], 0.0)
    };
    // Back to metres: y = s * (c0 + c1 z/s + c2 z^2/s^2 ...): curvature coefficient c2 / s.
    if c2 / s < MIN_CONCAVE_CURVATURE {
        return None;
    }
    // The vertex at the contact's height along the finger (the largest y there): the cross
    // term tilts the wall's centre line across the face.
    let x_touch = x_at_max / s;
    let vertex = -(c1 + c5 * x_touch) / (2.0 * c2) * s;
    (vertex.abs() >= 0.0003 && vertex.abs() <= half_height).then_some(vertex)
}

/// Fewest contact-region points a wall is fitted to (one more than the plain model's four
/// coefficients and its offset: a 20 mm face over a 5 mm map's points at a slant).
const MIN_FIT_POINTS: usize = 6;

/// How often one sample may move onto its wall's vertex: the quadratic fit of a circular wall
/// whose vertex lies near the face's edge falls short of it, the second fit is centred.
const MAX_RECENTRINGS: usize = 2;

/// Smallest `c2` (1/m) of a wall that counts as concave across a finger's face: a circle of
/// radius `r` has `c2 = 1 / (2 r)`, here `r` = 0.15 m.
const MIN_CONCAVE_CURVATURE: f64 = 1.0 / (2.0 * 0.15);

/// What one hand placement gives.
struct Hand {
    t: f64,
    x_front: f64,
}

/// Why a hand placement is impossible.
#[derive(Clone, Copy)]
enum Blocked {
    /// No segment point between the fingers.
    Empty,
    /// The fingers or the hand body hit something first.
    Body,
    /// Another object between the fingers.
    Foreign,
}

impl DetectStats {
    fn reject(&mut self, why: Blocked) {
        self.rejected_collision += 1;
        match why {
            Blocked::Empty => self.rejected_empty += 1,
            Blocked::Body => self.rejected_blocked += 1,
            Blocked::Foreign => self.rejected_foreign += 1,
        }
    }
}

/// Runs candidate generation on `segment` (points of the object) with `scene` (every other
/// point that the hand must not touch; may contain the segment's points too), seen from
/// `viewpoint` (for normal orientation). Returns candidates sorted by `q_gpd`, best first.
pub fn detect(
    segment: &[Point3<f64>],
    scene: &[Point3<f64>],
    viewpoint: &Point3<f64>,
    hand: &HandGeometry,
    params: &DetectParams,
    scorer: &dyn GraspScorer,
) -> Result<(Vec<Candidate>, DetectStats), DetectError> {
    detect_oriented(
        segment,
        scene,
        &NormalOrientation::Viewpoint(*viewpoint),
        hand,
        params,
        scorer,
    )
}

/// [`detect`] with the normals oriented as `orientation` says (e.g. like a fused map's
/// outward normals, for an object seen from several sides).
pub fn detect_oriented(
    segment: &[Point3<f64>],
    scene: &[Point3<f64>],
    orientation: &NormalOrientation<'_>,
    hand: &HandGeometry,
    params: &DetectParams,
    scorer: &dyn GraspScorer,
) -> Result<(Vec<Candidate>, DetectStats), DetectError> {
    hand.validate().map_err(DetectError::Params)?;
    params.validate().map_err(DetectError::Params)?;
    let mut stats = DetectStats::default();
    let seg = voxelize(segment, params.voxel_size);
    if seg.len() < 10 {
        return Err(DetectError::TooFewPoints(seg.len()));
    }
    let mut all: Vec<Point3<f64>> = scene.to_vec();
    all.extend_from_slice(segment);
    let coll = voxelize(&all, params.voxel_size);
    stats.segment_points = seg.len();
    stats.scene_points = coll.len();
    let nn_grid = Grid::new(&seg, params.nn_radius);
    let normals = oriented_normals(&seg, &nn_grid, params.nn_radius, orientation);
    // A collision point is the segment's own when a segment point is within `own_radius`.
    let own = params.own_radius.max(params.voxel_size);
    let foreign: Vec<bool> = coll
        .iter()
        .map(|p| !nn_grid.any_within(&seg, p, own))
        .collect();

    let w = hand.max_aperture();
    let fw = hand.finger_width;
    let hd = hand.hand_depth;
    let clr = params.clearance;
    let y_half = w / 2.0 + hand.palm_width.max(hand.outer_diameter) / 2.0 + clr;
    let half_palm = hand.palm_height / 2.0 + clr;
    let crop = ((hd + hand.palm_depth + clr).powi(2) + y_half.powi(2) + half_palm.powi(2)).sqrt();
    let seg_grid = Grid::new(&seg, crop);
    let coll_grid = Grid::new(&coll, crop);
    let cos_fc = params.friction_cone_deg.to_radians().cos();
    let cos_contact = (params.friction_cone_deg - params.contact_cone_margin_deg)
        .max(0.0)
        .to_radians()
        .cos();
    let half_h = hand.hand_height / 2.0;
    let preshape = params.preshape_margin > 0.0;
    let touch_cone = (params.friction_cone_deg - params.contact_cone_margin_deg)
        .max(0.0)
        .to_radians();
    let mut touch: [Vec<Vector3<f64>>; 2] = [Vec::new(), Vec::new()];

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(params.seed);
    let n_samples = params.num_samples.min(seg.len());
    let sample_ids = sample(&mut rng, seg.len(), n_samples).into_vec();
    stats.samples = n_samples;

    let mut nb = Vec::new();
    let mut seg_slab_idx = Vec::new();
    let mut coll_slab_idx = Vec::new();
    let mut seg_local: Vec<LocalPoint> = Vec::new();
    let mut coll_slab = CollSlab::default();
    let mut seg_pts: Vec<SlabPoint> = Vec::new();
    let mut sorted: Vec<SlabPoint> = Vec::new();
    let mut bin_of: Vec<usize> = Vec::new();
    let mut bins = Bins::new(y_half, 0.002);
    let mut counts = vec![0usize; bins.min_all.len()];
    let mut starts = vec![0usize; bins.min_all.len() + 1];
    let mut fill = vec![0usize; bins.min_all.len()];
    let mut out = Vec::new();

    for &si in &sample_ids {
        let p = seg[si];
        nb.clear();
        nn_grid.within(&seg, &p, params.nn_radius, &mut nb);
        let Some(frame) = local_frame(&normals, &nb, &normals[si]) else {
            stats.degenerate_frames += 1;
            continue;
        };
        let a = frame.axis;
        let n = frame.normal;
        let b = a.cross(&n);
        // A face on a concave wall (a ring's hole, a pipe's bore) holds on its two edges only
        // while the wall is centred under it: a millimetre or two to the side and it rests on
        // one edge, outside the friction cone. When the sample's best hand has such a wall
        // off-centre, the sample moves sideways (along `a`) onto the wall's vertex and its
        // hands are searched again, at most `MAX_RECENTRINGS` times.
        let mut p = p;
        let mut recentred = 0;
        loop {
            let first = out.len();
            let may_move = params.recentre_concave && recentred < MAX_RECENTRINGS;
            // The best of this pass's hands that rest on a concave wall off-centre:
            // (`q_gpd`, the sideways offset to its vertex).
            let mut move_to: Option<(f64, f64)> = None;
            // The slab |z| <= hand_height/2 is the same for every orientation (z = hand axis = a).
            // Every point in it is expressed once in the sample's frame (n, b); per orientation
            // its hand coordinates are then two 2-D dot products.
            seg_slab_idx.clear();
            seg_grid.within(&seg, &p, crop, &mut seg_slab_idx);
            seg_local.clear();
            seg_local.extend(seg_slab_idx.iter().filter_map(|&i| {
                let d = seg[i as usize] - p;
                (d.dot(&a).abs() <= half_h).then(|| {
                    let nr = &normals[i as usize];
                    LocalPoint {
                        dn: d.dot(&n),
                        db: d.dot(&b),
                        nn: nr.dot(&n),
                        nb: nr.dot(&b),
                        na: nr.dot(&a),
                        idx: i,
                    }
                })
            }));
            coll_slab_idx.clear();
            coll_grid.within(&coll, &p, crop, &mut coll_slab_idx);
            coll_slab.clear();
            for &i in &coll_slab_idx {
                let d = coll[i as usize] - p;
                let da = d.dot(&a).abs();
                if da > half_palm {
                    continue;
                }
                let q = [d.dot(&n), d.dot(&b)];
                if da > half_h + clr {
                    coll_slab.palm_only.push(q);
                } else if foreign[i as usize] {
                    coll_slab.foreign.push(q);
                } else {
                    coll_slab.own.push(q);
                }
            }

            for k in 0..params.num_orientations {
                let theta = -std::f64::consts::FRAC_PI_2
                    + std::f64::consts::PI * (k as f64 + 0.5) / params.num_orientations as f64;
                let approach = -(n * theta.cos() + b * theta.sin());
                let closing = a.cross(&approach);
                // approach and closing in the (n, b, a) frame: x = d . approach, y = d . closing
                // (d has no component along a that matters for x and y: a is orthogonal to both).
                let (an, ab) = (approach.dot(&n), approach.dot(&b));
                let (cn, cb, ca) = (closing.dot(&n), closing.dot(&b), closing.dot(&a));
                bins.reset();
                let (dirs, scale) = ((an, ab, cn, cb), bins.scale());
                // The hand body's minima: the palm-only points here, the fingers' slab below.
                Bins::bin_min(scale, &coll_slab.palm_only, dirs, [&mut bins.min_palm]);
                Bins::bin_min(scale, &coll_slab.own, dirs, [&mut bins.min_all]);
                Bins::bin_min(
                    scale,
                    &coll_slab.foreign,
                    dirs,
                    [&mut bins.min_all, &mut bins.min_foreign],
                );
                for (p, &f) in bins.min_palm.iter_mut().zip(&bins.min_all) {
                    if f < *p {
                        *p = f;
                    }
                }
                // Segment slab points bucketed by y-bin (counting sort), so that a y-range is a
                // contiguous slice and a placement touches only the bins it needs.
                seg_pts.clear();
                bin_of.clear();
                counts.fill(0);
                for q in &seg_local {
                    let (x, y) = (q.dn * an + q.db * ab, q.dn * cn + q.db * cb);
                    let Some(bi) = bins.bin(y) else { continue };
                    let v = bins.min_segment[bi];
                    bins.min_segment[bi] = if x < v { x } else { v };
                    counts[bi] += 1;
                    bin_of.push(bi);
                    seg_pts.push(SlabPoint {
                        x,
                        y,
                        nc: q.nn * cn + q.nb * cb + q.na * ca,
                        idx: q.idx,
                    });
                }
                starts[0] = 0;
                for b in 0..counts.len() {
                    starts[b + 1] = starts[b] + counts[b];
                }
                fill.copy_from_slice(&starts[..counts.len()]);
                sorted.clear();
                sorted.resize_with(seg_pts.len(), || SlabPoint {
                    x: 0.0,
                    y: 0.0,
                    nc: 0.0,
                    idx: 0,
                });
                for (q, &b) in seg_pts.drain(..).zip(&bin_of) {
                    sorted[fill[b]] = q;
                    fill[b] += 1;
                }
                let sorted = &sorted;
                let starts = &starts;
                let slice = |lo: f64, hi: f64| -> &[SlabPoint] {
                    let last = starts.len() - 2;
                    let (a, b) = (bins.clamped(lo, last), bins.clamped(hi, last));
                    if a > b {
                        return &[];
                    }
                    &sorted[starts[a]..starts[b + 1]]
                };
                // Extreme y of the segment points between the fingers (lo, hi) and in reach (x <= t),
                // found from the outside in, bin by bin.
                let extremes = |lo: f64, hi: f64, t: f64| -> Option<(f64, f64)> {
                    let last = starts.len() - 2;
                    let (a, b) = (bins.clamped(lo, last), bins.clamped(hi, last));
                    let ok = |q: &&SlabPoint| q.y > lo && q.y < hi && q.x <= t;
                    let ymin = (a..=b)
                        .filter(|&k| bins.min_segment[k] <= t)
                        .find_map(|k| {
                            sorted[starts[k]..starts[k + 1]]
                                .iter()
                                .filter(ok)
                                .map(|q| q.y)
                                .min_by(f64::total_cmp)
                        })?;
                    let ymax = (a..=b)
                        .rev()
                        .filter(|&k| bins.min_segment[k] <= t)
                        .find_map(|k| {
                            sorted[starts[k]..starts[k + 1]]
                                .iter()
                                .filter(ok)
                                .map(|q| q.y)
                                .max_by(f64::total_cmp)
                        })?;
                    Some((ymin, ymax))
                };
                // A hand centred at `yc` with its fingers' inner faces `half` from the centre.
                let place = |yc: f64, half: f64| -> Result<Hand, Blocked> {
                    let (lo, hi) = (yc - half, yc + half);
                    let x_front_all = bins.min(&bins.min_all, lo + clr, hi - clr);
                    let x_front = bins.min(&bins.min_segment, lo + clr, hi - clr);
                    if !x_front.is_finite() {
                        return Err(Blocked::Empty);
                    }
                    let fingers = bins
                        .min(&bins.min_all, lo - fw - clr, lo + clr)
                        .min(bins.min(&bins.min_all, hi - clr, hi + fw + clr));
                    // The hand body (wider and higher than the fingers) must stay clear too.
                    let palm = bins.min(
                        &bins.min_palm,
                        yc - hand.palm_width / 2.0 - clr,
                        yc + hand.palm_width / 2.0 + clr,
                    );
                    // Another object between the fingers (the support under the object, the band
                    // of its base that segmentation gave to the support, a neighbour) stops the
                    // hand before it: the fingertips close clear of it, on the object alone.
                    let foreign = bins.min(&bins.min_foreign, lo + clr, hi - clr);
                    let t_body = (x_front_all + hd - clr)
                        .min(fingers - clr)
                        .min(palm + hd - clr);
                    let t = t_body.min(foreign - clr);
                    let t_min = (x_front + hand.init_bite).max(0.0);
                    if t_body < t_min {
                        return Err(Blocked::Body);
                    }
                    if t < t_min {
                        return Err(Blocked::Foreign);
                    }
                    Ok(Hand { t, x_front })
                };
                let mut best: Option<Candidate> = None;
                // Where the best hand's fingers closed: (ymin, ymax, lo, hi, x_front, t).
                let mut best_at: Option<(f64, f64, f64, f64, f64, f64)> = None;
                for j in 0..params.num_finger_placements {
                    stats.hands_evaluated += 1;
                    let y0 = -w / 2.0 + w * (j as f64 + 0.5) / params.num_finger_placements as f64;
                    // How deep the fully open hand reaches; a pre-shaped hand only needs the
                    // minimum bite here (its fingers are checked where they will be, below).
                    let reach = if preshape {
                        let x_front =
                            bins.min(&bins.min_segment, y0 - w / 2.0 + clr, y0 + w / 2.0 - clr);
                        if !x_front.is_finite() {
                            stats.reject(Blocked::Empty);
                            continue;
                        }
                        (x_front + hand.init_bite).max(0.0)
                    } else {
                        match place(y0, w / 2.0) {
                            Ok(h) => h.t,
                            Err(why) => {
                                stats.reject(why);
                                continue;
                            }
                        }
                    };
                    // The object between the fingers of the open hand.
                    let Some((ymin, ymax)) = extremes(y0 - w / 2.0, y0 + w / 2.0, reach) else {
                        stats.rejected_not_antipodal += 1;
                        continue;
                    };
                    let width = ymax - ymin;
                    if !(width >= params.min_aperture && width <= w - 2.0 * clr) {
                        stats.rejected_not_antipodal += 1;
                        continue;
                    }
                    // Re-centre the symmetric gripper on the object (pre-shaped: open just past
                    // it) and check again.
                    let yc = 0.5 * (ymin + ymax);
                    let fit = |half: f64| -> Result<(Hand, f64, f64), Option<Blocked>> {
                        let h = place(yc, half).map_err(Some)?;
                        let (ymin, ymax) = extremes(yc - half, yc + half, h.t).ok_or(None)?;
                        Ok((h, ymin, ymax))
                    };
                    // The opening a pre-shaped finger needs beyond the object's extremes.
                    let needed = |ymin: f64, ymax: f64| {
                        (ymax - yc).max(yc - ymin) + params.preshape_margin + clr
                    };
                    let mut half = if preshape {
                        (0.5 * width + params.preshape_margin + clr).min(w / 2.0)
                    } else {
                        w / 2.0
                    };
                    let mut placed = fit(half);
                    // The pre-shaped hand reaches deeper, where the object may be wider than at
                    // the minimum bite: the lanes were checked for the finger opened to `half`,
                    // the planner opens it to the final width plus the margin, which must stay
                    // inside the checked lane (2 clearances wide beyond the finger). One more
                    // placement at the wider opening, then give up.
                    if preshape
                        && let Ok((_, a, b)) = placed
                        && needed(a, b) > half + 2.0 * clr
                    {
                        half = needed(a, b).min(w / 2.0);
                        placed = fit(half).and_then(|(h, a, b)| {
                            if needed(a, b) <= half + 2.0 * clr {
                                Ok((h, a, b))
                            } else {
                                Err(None)
                            }
                        });
                    }
                    let (h, ymin, ymax) = match placed {
                        Ok(v) => v,
                        Err(Some(why)) => {
                            stats.reject(why);
                            continue;
                        }
                        Err(None) => {
                            stats.rejected_not_antipodal += 1;
                            continue;
                        }
                    };
                    let (lo, hi) = (yc - half, yc + half);
                    let inside =
                        |q: &&SlabPoint| q.y > lo && q.y < hi && q.x >= h.x_front && q.x <= h.t;
                    let width = ymax - ymin;
                    if !(width >= params.min_aperture && width <= w - 2.0 * clr) {
                        stats.rejected_not_antipodal += 1;
                        continue;
                    }
                    // The contact regions: only the bins within `contact_band` of each extreme.
                    let (left, right): (&[SlabPoint], &[SlabPoint]) =
                        if ymin + params.contact_band >= ymax - params.contact_band {
                            (slice(ymin, ymax), &[])
                        } else {
                            (
                                slice(ymin, ymin + params.contact_band),
                                slice(ymax - params.contact_band, ymax),
                            )
                        };
                    let band_points = || left.iter().chain(right.iter()).filter(inside);
                    let mut sum_cos = [0.0f64; 2];
                    let mut viable = [0usize; 2];
                    let mut count = [0usize; 2];
                    let mut centroid = [Vector3::zeros(); 2];
                    let side_of = |q: &SlabPoint| {
                        if q.y <= ymin + params.contact_band {
                            Some(0)
                        } else if q.y >= ymax - params.contact_band {
                            Some(1)
                        } else {
                            None
                        }
                    };
                    for q in band_points() {
                        let Some(side) = side_of(q) else { continue };
                        let c = q.nc.abs();
                        sum_cos[side] += c;
                        count[side] += 1;
                        if c >= cos_fc {
                            viable[side] += 1;
                            centroid[side] += seg[q.idx as usize].coords;
                        }
                    }
                    if viable[0] < params.min_viable || viable[1] < params.min_viable {
                        stats.rejected_not_antipodal += 1;
                        continue;
                    }
                    // Where each flat face first touches (within `touch_depth` of the extreme):
                    // its push must be held by the friction cones there, unsigned normals turned
                    // toward the finger (the judge of the simulation reads a contact the same way).
                    let to_finger = [-closing, closing];
                    for t in &mut touch {
                        t.clear();
                    }
                    for q in band_points() {
                        let side = if q.y <= ymin + params.touch_depth {
                            0
                        } else if q.y >= ymax - params.touch_depth {
                            1
                        } else {
                            continue;
                        };
                        let n = normals[q.idx as usize];
                        touch[side].push(if n.dot(&to_finger[side]) < 0.0 { -n } else { n });
                    }
                    if !(0..2).all(|k| in_friction_hull(&to_finger[k], &touch[k], touch_cone)) {
                        stats.rejected_not_antipodal += 1;
                        continue;
                    }
                    // The contact is a real surface point: the point nearest to the centroid of the
                    // viable points of its region whose normal is inside the cone with a margin
                    // (normals estimated elsewhere, from other neighbourhoods, differ by a few
                    // degrees).
                    let mut contact_pt = [None::<(f64, Point3<f64>)>; 2];
                    for q in band_points() {
                        let Some(side) = side_of(q) else { continue };
                        if q.nc.abs() < cos_contact {
                            continue;
                        }
                        let pt = seg[q.idx as usize];
                        let d = (pt.coords - centroid[side] / viable[side] as f64).norm_squared();
                        if contact_pt[side].is_none_or(|(best, _)| d < best) {
                            contact_pt[side] = Some((d, pt));
                        }
                    }
                    let (Some((_, c0)), Some((_, c1))) = (contact_pt[0], contact_pt[1]) else {
                        stats.rejected_not_antipodal += 1;
                        continue;
                    };
                    let cs = ContactStats {
                        mean_cos: [sum_cos[0] / count[0] as f64, sum_cos[1] / count[1] as f64],
                        viable,
                        points: count,
                        bite: (h.t - h.x_front) / hd,
                    };
                    let q_gpd = scorer.score(&cs);
                    let contacts = [c0, c1];
                    // The hand closes symmetrically about its centre: centre it between the
                    // contacts, not between the extremes. The extremes are the outermost
                    // points, and on a fused map one of them is often a convex edge's bulge on
                    // one side only (a can's or a box's top rim seen from one side, 2-5 mm
                    // out), which put the centre that far off the true object and squeezed
                    // the finger on the other side that much deeper into it. The shift stays
                    // within `clearance`, where the finger lanes were checked free; the
                    // opening stays the extremes' (`width`).
                    let position = Point3::from((c0.coords + c1.coords) / 2.0);
                    let image_base = p + approach * (h.t - hd) + closing * yc;
                    let shift = ((position - p).dot(&closing) - yc).clamp(-clr, clr);
                    let cand = Candidate {
                        position,
                        approach,
                        closing,
                        hand_axis: a,
                        base: image_base + closing * shift,
                        image_base,
                        width,
                        contacts,
                        stats: cs,
                        q_gpd,
                        sample: si,
                    };
                    if best.as_ref().is_none_or(|b| cand.q_gpd > b.q_gpd) {
                        best = Some(cand);
                        best_at = Some((ymin, ymax, lo, hi, h.x_front, h.t));
                    }
                }
                // Whether the orientation's best hand rests on a concave wall off its vertex:
                // its contact regions (as above) fitted across the face, once.
                let best_offset =
                    best_at
                        .filter(|_| may_move)
                        .and_then(|(ymin, ymax, lo, hi, x0, t)| {
                            let band = params.contact_band;
                            let (left, right): (&[SlabPoint], &[SlabPoint]) =
                                if ymin + band >= ymax - band {
                                    (slice(ymin, ymax), &[])
                                } else {
                                    (slice(ymin, ymin + band), slice(ymax - band, ymax))
                                };
                            let side_of = |y: f64| {
                                if y <= ymin + band {
                                    Some(0)
                                } else if y >= ymax - band {
                                    Some(1)
                                } else {
                                    None
                                }
                            };
                            let z_of = |q: &SlabPoint| (seg[q.idx as usize] - p).dot(&a);
                            (0..2).find_map(|k| {
                                let sign = if k == 0 { -1.0 } else { 1.0 };
                                concave_vertex(
                                    left.iter()
                                        .chain(right.iter())
                                        .filter(|q| q.y > lo && q.y < hi && q.x >= x0 && q.x <= t)
                                        .filter(|q| side_of(q.y) == Some(k))
                                        .map(|q| (q.x, sign * q.y, z_of(q))),
                                    half_h,
                                )
                            })
                        });
                if let Some(c) = best {
                    if let Some(z) = best_offset
                        && move_to.is_none_or(|(q, _)| c.q_gpd >= q)
                    {
                        move_to = Some((c.q_gpd, z));
                    }
                    out.push(c);
                }
            }
            if let Some((_, z)) = move_to {
                out.truncate(first);
                p += a * z;
                recentred += 1;
                stats.recentred += 1;
                continue;
            }
            break;
        }
    }
    out.sort_by(|x, y| y.q_gpd.total_cmp(&x.q_gpd));
    stats.candidates = out.len();
    Ok((out, stats))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wall across a 20 mm face (`z` in +-10 mm), 1 mm grid over 12 mm of the finger's
    /// length (`x`), `y` signed so that the face first touches at the largest `y`.
    fn wall(y: impl Fn(f64, f64) -> f64) -> Vec<(f64, f64, f64)> {
        let mut v = Vec::new();
        for i in 0..=20 {
            for j in 0..=12 {
                let (z, x) = (-0.01 + 0.001 * i as f64, 0.001 * j as f64);
                v.push((x, y(x, z), z));
            }
        }
        v
    }

    #[test]
    fn the_vertex_of_a_concave_wall_is_found_and_nothing_else_moves_the_hand() {
        let half = 0.01;
        // A 27 mm hole whose axis is 2.5 mm to the side, tilted along the finger.
        let hole = |z0: f64| {
            move |x: f64, z: f64| {
                let r: f64 = 0.027;
                r - (r * r - (z - z0).powi(2)).sqrt() + 0.2 * x
            }
        };
        let v = concave_vertex(wall(hole(0.0025)).into_iter(), half).unwrap();
        assert!((v - 0.0025).abs() < 1e-4, "vertex {v}");
        let v = concave_vertex(wall(hole(-0.007)).into_iter(), half).unwrap();
        assert!((v + 0.007).abs() < 6e-4, "vertex {v}");
        // Centred already, beyond the face, convex, flat, too gently curved.
        assert_eq!(concave_vertex(wall(hole(0.0001)).into_iter(), half), None);
        assert_eq!(concave_vertex(wall(hole(0.025)).into_iter(), half), None);
        assert_eq!(
            concave_vertex(wall(|_, z| -(z - 0.002).powi(2) / 0.05).into_iter(), half),
            None
        );
        assert_eq!(
            concave_vertex(wall(|x, z| 0.1 * z + x).into_iter(), half),
            None
        );
        assert_eq!(
            concave_vertex(wall(|_, z| (z - 0.002).powi(2) / 0.8).into_iter(), half),
            None
        );
        // Too few points, or all on one side of the face.
        let few: Vec<_> = wall(hole(0.0025)).into_iter().step_by(60).collect();
        assert!(
            few.len() < MIN_FIT_POINTS
                && few.iter().any(|p| p.2 < -0.003)
                && few.iter().any(|p| p.2 > 0.003)
        );
        assert_eq!(concave_vertex(few.into_iter(), half), None);
        let one_side: Vec<_> = wall(hole(0.0025))
            .into_iter()
            .filter(|p| p.2 > 0.0)
            .collect();
        assert_eq!(concave_vertex(one_side.into_iter(), half), None);
    }
}
