//! Evaluation on simulated views of a scene file: surface accuracy and segment purity.
//!
//! The views are rendered by camera_ingest's simulated D435 (its scene loader, rasteriser
//! and noise model), labelled by the segmentation library's `Segmenter` (or, as a reference,
//! by the renderer's ground-truth instance image), and fused into an in-memory map with the
//! area of interest set around the scene's objects. Then:
//!
//! - **surface accuracy**: every surface point of the map inside the area of interest (TSDF
//!   zero crossings, [`crate::surface`]) is compared with the true surface, i.e. the exact
//!   distance to the nearest triangle of the scene's tessellation (what the renderer draws;
//!   within the scene's tessellation tolerance, 0.5 mm by default, of the analytic shapes).
//!   Triangles are bucketed in a 2 cm grid; a point farther than [`DISTANCE_CAP_M`] from every
//!   triangle counts with that cap (and as an outlier). The mean absolute distance is
//!   reported in millimetres;
//! - **segment purity**: every surface voxel of the map inside the area of interest is given
//!   the instance of its nearest triangle (within 1.5 voxels, else none); per object (every
//!   instance that is not a support, with at least [`MIN_OBJECT_VOXELS`] surface voxels), the
//!   purity is the share of its surface voxels that carry its majority map label (unlabelled
//!   voxels count against it); the reported purity is the mean over objects. Voxels whose
//!   nearest other instance is less than one voxel farther than their own (they straddle a
//!   contact, e.g. a box standing on the table) have no well-defined ground truth and are
//!   left out; the purity including them is reported as `segment_purity_with_contacts`.
//!   Purity does not see an object whose voxels went into another object's label (a rope
//!   taking the ground's label has purity 1): per object, `precision` is the share of its
//!   majority label's voxels that lie on it, and `own_share` the share of its voxels in its
//!   largest label of its own (at least half of whose voxels lie on it: what a click on the
//!   object selects); their mean is `own_label_purity`.

use std::path::Path;

use camera_ingest::{CameraModel, NoiseConfig, Scene, SensorConfig, SimCamera, look_at};
use nalgebra::{Point3, Vector3};
use serde::Serialize;

use crate::math::{Aabb, Pinhole, Rigid, Sphere, Vec3};
use crate::surface::{PointQuery, query_points};
use crate::tsdf::{DepthView, LabelView, MapParams, TsdfMap};

/// Distances are capped here (points farther from every true surface are outliers), metres.
pub const DISTANCE_CAP_M: f64 = 0.02;
/// Objects with fewer surface voxels are left out of the purity.
pub const MIN_OBJECT_VOXELS: usize = 30;

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Number of views, on a ring around the objects.
    pub views: usize,
    /// Distance of the camera from the centre of the objects, metres.
    pub distance_m: f64,
    /// Map parameters.
    pub params: MapParams,
    /// Margin of the area of interest around the objects, metres.
    pub aoi_margin_m: f64,
    /// Seed of the noise model.
    pub noise_seed: u64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            views: 12,
            distance_m: 0.6,
            params: MapParams::default(),
            aoi_margin_m: 0.08,
            noise_seed: 1,
        }
    }
}

/// Where the labels of the views come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LabelSource {
    /// The segmentation library's `Segmenter` on the (noisy) depth.
    Segmentation,
    /// The renderer's ground-truth instance image (subsampled by 2 like segmentation).
    GroundTruth,
}

/// Purity of one object.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectPurity {
    /// Instance name.
    pub name: String,
    /// Instance label.
    pub instance: u16,
    /// Surface voxels of the object.
    pub voxels: usize,
    /// Its majority map label.
    pub majority_label: u32,
    /// Share of its voxels with that label.
    pub purity: f64,
    /// Share of that label's voxels that lie on the object (1 when the label is the object's
    /// alone; low when the object went into another's label, the ground's say, which purity
    /// does not see).
    pub precision: f64,
    /// Share of its voxels in its largest *own* label, one at least half of whose voxels lie
    /// on the object: what a click on the object selects. Equals `purity` unless the
    /// majority label is mostly another object's.
    pub own_share: f64,
    /// Share of its voxels without a label.
    pub unlabelled: f64,
    /// The other labels among its voxels, `(label, share)`, largest first (at most 3).
    pub others: Vec<(u32, f64)>,
}

/// The result of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Whether the D435 noise model was on.
    pub noise: bool,
    /// Label source.
    pub labels: LabelSource,
    /// Views integrated.
    pub views: usize,
    /// Surface points compared.
    pub points: usize,
    /// Mean absolute distance of the points to the true surfaces, millimetres.
    pub surface_mad_mm: f64,
    /// Median absolute distance, millimetres.
    pub surface_median_mm: f64,
    /// 95th percentile, millimetres.
    pub surface_p95_mm: f64,
    /// Points farther than the cap.
    pub outliers: usize,
    /// Mean purity over the objects (surface voxels with an unambiguous ground truth).
    pub segment_purity: f64,
    /// Mean purity counting also the voxels within one voxel of another object (contacts).
    pub segment_purity_with_contacts: f64,
    /// Mean of the objects' `own_share` (as purity, with a label that is mostly another
    /// object's counting as none).
    pub own_label_purity: f64,
    /// Per object.
    pub objects: Vec<ObjectPurity>,
    /// Map segments with surface voxels.
    pub map_segments: usize,
    /// Blocks allocated.
    pub blocks: usize,
    /// Mean integration time per frame (with labels), milliseconds.
    pub integrate_ms: f64,
    /// The label images themselves, per view and object (mean): the share of the object's
    /// pixels that lie in a segment whose pixels are mostly that object. 1 for ground-truth
    /// labels; it bounds what the fused labels can reach.
    pub frame_object_purity: f64,
    /// The label images per object (mean over the views that see it with at least 50
    /// pixels): the share of its pixels in its largest segment. Below 1 where every view
    /// cuts the object into parts; fused labels join parts only where some view has them in
    /// one segment (merges), so this bounds the purity from the other side.
    pub frame_object_coverage: Vec<(String, f64)>,
}

/// An evaluation that could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The scene could not be loaded.
    #[error(transparent)]
    Scene(#[from] camera_ingest::SceneError),
    /// The simulated camera could not be set up or capture.
    #[error(transparent)]
    Camera(#[from] camera_ingest::SimCameraError),
    /// The scene has no object that is not a support.
    #[error("{0}: the scene has no object besides supports")]
    NoObjects(String),
    /// A view could not be placed (camera parallel to the up axis).
    #[error("view {0}: cannot place the camera")]
    View(usize),
    /// Segmentation refused a frame or its parameters.
    #[error("segmentation: {0}")]
    Segmentation(String),
    /// The map could not be created or refused a frame.
    #[error("map: {0}")]
    Map(String),
}

/// The scene's triangles with their instances, bucketed for distance queries.
pub struct TruthSurface {
    tris: Vec<([Point3<f64>; 3], u16)>,
    cell_m: f64,
    origin: [f64; 3],
    dims: [usize; 3],
    cells: Vec<Vec<u32>>,
}

impl core::fmt::Debug for TruthSurface {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TruthSurface")
            .field("triangles", &self.tris.len())
            .field("dims", &self.dims)
            .finish()
    }
}

impl TruthSurface {
    /// The tessellated primitives of `scene` that come within `region` (grown by the cap).
    pub fn new(scene: &Scene, region: &Aabb) -> Self {
        let cap = DISTANCE_CAP_M;
        let cell_m = 0.02;
        let origin = region.min.map(|v| f64::from(v) - cap);
        let ext: [f64; 3] = std::array::from_fn(|k| f64::from(region.max[k]) + cap - origin[k]);
        let dims = ext.map(|e| ((e / cell_m).ceil() as usize).max(1));
        let mut cells = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        let mut tris = Vec::new();
        for prim in &scene.primitives {
            let mesh =
                camera_ingest::tessellate::tessellate(&prim.shape, scene.tessellation_tolerance_m)
                    .transformed(&prim.world_from_object);
            for t in &mesh.triangles {
                let p = t.map(|i| mesh.vertices[i as usize]);
                let lo: [f64; 3] = std::array::from_fn(|k| p[0][k].min(p[1][k]).min(p[2][k]) - cap);
                let hi: [f64; 3] = std::array::from_fn(|k| p[0][k].max(p[1][k]).max(p[2][k]) + cap);
                let a: [i64; 3] =
                    std::array::from_fn(|k| ((lo[k] - origin[k]) / cell_m).floor() as i64);
                let b: [i64; 3] =
                    std::array::from_fn(|k| ((hi[k] - origin[k]) / cell_m).floor() as i64);
                if (0..3).any(|k| b[k] < 0 || a[k] >= dims[k] as i64) {
                    continue;
                }
                let id = tris.len() as u32;
                tris.push((p, prim.label));
                for z in a[2].max(0)..=b[2].min(dims[2] as i64 - 1) {
                    for y in a[1].max(0)..=b[1].min(dims[1] as i64 - 1) {
                        for x in a[0].max(0)..=b[0].min(dims[0] as i64 - 1) {
                            cells[x as usize + dims[0] * (y as usize + dims[1] * z as usize)]
                                .push(id);
                        }
                    }
                }
            }
        }
        Self {
            tris,
            cell_m,
            origin,
            dims,
            cells,
        }
    }

    /// Distance to the nearest triangle, its instance, and the distance to the nearest
    /// triangle of any other instance (capped at [`DISTANCE_CAP_M`]), when the nearest is
    /// within the cap.
    pub fn nearest_with_other(&self, p: Vec3) -> Option<(f64, u16, f64)> {
        let q = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let c: [i64; 3] =
            std::array::from_fn(|k| ((q[k] - self.origin[k]) / self.cell_m).floor() as i64);
        if (0..3).any(|k| c[k] < 0 || c[k] >= self.dims[k] as i64) {
            return None;
        }
        let cell = &self.cells
            [c[0] as usize + self.dims[0] * (c[1] as usize + self.dims[1] * c[2] as usize)];
        let mut per: Vec<(u16, f64)> = Vec::new();
        for &i in cell {
            let (t, label) = &self.tris[i as usize];
            let d = (closest_point_on_triangle(&q, t) - q).norm();
            match per.iter_mut().find(|(l, _)| l == label) {
                Some((_, b)) => *b = b.min(d),
                None => per.push((*label, d)),
            }
        }
        per.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (inst, d1) = *per.first()?;
        (d1 <= DISTANCE_CAP_M).then(|| {
            (
                d1,
                inst,
                per.get(1)
                    .map_or(DISTANCE_CAP_M, |o| o.1.min(DISTANCE_CAP_M)),
            )
        })
    }

    /// Distance to the nearest triangle and its instance, when within [`DISTANCE_CAP_M`].
    pub fn nearest(&self, p: Vec3) -> Option<(f64, u16)> {
        let q = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let c: [i64; 3] =
            std::array::from_fn(|k| ((q[k] - self.origin[k]) / self.cell_m).floor() as i64);
        if (0..3).any(|k| c[k] < 0 || c[k] >= self.dims[k] as i64) {
            return None;
        }
        let cell = &self.cells
            [c[0] as usize + self.dims[0] * (c[1] as usize + self.dims[1] * c[2] as usize)];
        let mut best: Option<(f64, u16)> = None;
        for &i in cell {
            let (t, label) = &self.tris[i as usize];
            let d = (closest_point_on_triangle(&q, t) - q).norm();
            if d <= DISTANCE_CAP_M && best.is_none_or(|(b, _)| d < b) {
                best = Some((d, *label));
            }
        }
        best
    }
}

/// The share of each object's pixels (at label resolution: label pixel `(u, v)` reads the
/// truth at `(2u, 2v)`) lying in a segment whose pixels are mostly that object, averaged over
/// the objects seen with at least 50 pixels; `None` when none is.
fn frame_purity(
    scene: &Scene,
    labels: &[u16],
    lw: usize,
    lh: usize,
    truth: &[u16],
    w: usize,
    coverage: &mut std::collections::BTreeMap<u16, (f64, usize)>,
) -> Option<f64> {
    use std::collections::BTreeMap;
    let mut joint: BTreeMap<(u16, u16), usize> = BTreeMap::new();
    for v in 0..lh {
        for u in 0..lw {
            let s = labels[v * lw + u];
            let t = truth[2 * v * w + 2 * u];
            if s != 0 && t != 0 {
                *joint.entry((s, t)).or_insert(0) += 1;
            }
        }
    }
    let mut majority: BTreeMap<u16, (u16, usize)> = BTreeMap::new();
    for (&(s, t), &n) in &joint {
        let e = majority.entry(s).or_insert((t, n));
        if n > e.1 {
            *e = (t, n);
        }
    }
    let mut per: BTreeMap<u16, (usize, usize)> = BTreeMap::new();
    for (&(s, t), &n) in &joint {
        let e = per.entry(t).or_insert((0, 0));
        e.1 += n;
        if majority.get(&s).is_some_and(|m| m.0 == t) {
            e.0 += n;
        }
    }
    // Largest segment per object.
    let mut largest: BTreeMap<u16, usize> = BTreeMap::new();
    for (&(_, t), &n) in &joint {
        let e = largest.entry(t).or_insert(0);
        *e = (*e).max(n);
    }
    for (t, (_, total)) in &per {
        if *total >= 50 && scene.instance(*t).is_some_and(|i| !i.support) {
            let e = coverage.entry(*t).or_insert((0.0, 0));
            e.0 += largest[t] as f64 / *total as f64;
            e.1 += 1;
        }
    }
    let vals: Vec<f64> = per
        .iter()
        .filter(|(t, (_, total))| *total >= 50 && scene.instance(**t).is_some_and(|i| !i.support))
        .map(|(_, (good, total))| *good as f64 / *total as f64)
        .collect();
    (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
}

/// Diagnostics of one fused view on stderr (`FUSION_EVAL_TRACE` set): per frame segment of
/// at least 100 pixels its instances (pixel shares) and the map label it was given, and the
/// frame's merges.
#[allow(clippy::too_many_arguments)]
fn trace_frame(
    scene: &Scene,
    map: &TsdfMap,
    view: usize,
    labels: &[u16],
    lw: usize,
    lh: usize,
    truth: &[u16],
    depth: &[u16],
    dv: &DepthView<'_>,
) {
    use std::collections::BTreeMap;
    let w = dv.width;
    let k = dv.intrinsics;
    let mut joint: BTreeMap<u16, BTreeMap<u16, usize>> = BTreeMap::new();
    // Object pixels below 2.1 cm (world z): base plates and floors.
    let mut low: BTreeMap<u16, BTreeMap<u16, usize>> = BTreeMap::new();
    for v in 0..lh {
        for u in 0..lw {
            let s = labels[v * lw + u];
            if s != 0 {
                let j = 2 * v * w + 2 * u;
                let t = truth[j];
                *joint.entry(s).or_default().entry(t).or_insert(0) += 1;
                let d = f32::from(depth[j]) * dv.depth_scale_m;
                let q = [
                    ((2 * u) as f32 - k.cx) / k.fx * d,
                    ((2 * v) as f32 - k.cy) / k.fy * d,
                    d,
                ];
                if d > 0.0 && dv.world_from_camera.apply(q)[2] < 0.021 {
                    *low.entry(s).or_default().entry(t).or_insert(0) += 1;
                }
            }
        }
    }
    let m = map.last_matching();
    let name = |t: u16| {
        scene
            .instance(t)
            .map(|i| i.name.clone())
            .unwrap_or_else(|| format!("#{t}"))
    };
    eprintln!("view {view}: merges {:?}", m.merges);
    for (s, hist) in &joint {
        let total: usize = hist.values().sum();
        if total < 100 {
            continue;
        }
        let mut parts: Vec<(usize, u16)> = hist.iter().map(|(t, n)| (*n, *t)).collect();
        parts.sort_unstable_by(|a, b| b.cmp(a));
        let desc: Vec<String> = parts
            .iter()
            .take(3)
            .map(|(n, t)| {
                let l = low.get(s).and_then(|h| h.get(t)).copied().unwrap_or(0);
                format!(
                    "{} {:.2} (low {:.2})",
                    name(*t),
                    *n as f64 / total as f64,
                    l as f64 / *n as f64
                )
            })
            .collect();
        eprintln!(
            "  segment {s:3} {total:6} px -> map label {:3}: {}",
            m.label_of(*s),
            desc.join(", ")
        );
    }
}

/// The point of triangle `t` closest to `p` (Ericson, Real-Time Collision Detection 5.1.5).
pub fn closest_point_on_triangle(p: &Point3<f64>, t: &[Point3<f64>; 3]) -> Point3<f64> {
    let (a, b, c) = (t[0], t[1], t[2]);
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// The centre and radius of the scene's objects (non-support primitives' bounding spheres
/// approximated by their poses plus a size margin).
pub fn objects_sphere(scene: &Scene) -> Option<Sphere> {
    let objects: Vec<&camera_ingest::scene::Primitive> = scene
        .primitives
        .iter()
        .filter(|p| scene.instance(p.label).is_some_and(|i| !i.support))
        .collect();
    if objects.is_empty() {
        return None;
    }
    let mut b = Aabb::EMPTY;
    for p in &objects {
        let mesh = camera_ingest::tessellate::tessellate(&p.shape, 0.005)
            .transformed(&p.world_from_object);
        for v in &mesh.vertices {
            b.grow([v.x as f32, v.y as f32, v.z as f32]);
        }
    }
    let center = [
        (b.min[0] + b.max[0]) / 2.0,
        (b.min[1] + b.max[1]) / 2.0,
        (b.min[2] + b.max[2]) / 2.0,
    ];
    let half = [
        (b.max[0] - b.min[0]) / 2.0,
        (b.max[1] - b.min[1]) / 2.0,
        (b.max[2] - b.min[2]) / 2.0,
    ];
    Some(Sphere {
        center,
        radius: (half[0] * half[0] + half[1] * half[1] + half[2] * half[2]).sqrt(),
    })
}

/// The view poses: a ring around the objects at `distance`, alternating between 45° and 60°
/// elevation, looking at their centre.
pub fn view_poses(center: Vec3, distance: f64, n: usize) -> Result<Vec<Rigid>, EvalError> {
    let c = Point3::new(
        f64::from(center[0]),
        f64::from(center[1]),
        f64::from(center[2]),
    );
    (0..n)
        .map(|i| {
            let az = i as f64 / n as f64 * std::f64::consts::TAU;
            let el = if i % 2 == 0 { 45f64 } else { 60f64 }.to_radians();
            let eye =
                c + Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * distance;
            look_at(&eye, &c, &Vector3::z())
                .map(|iso| Rigid::from_isometry(&iso))
                .ok_or(EvalError::View(i))
        })
        .collect()
}

/// Runs one evaluation: fuses the ring of views ([`view_poses`], `opts.views` at
/// `opts.distance_m`) with noise on or off and labels from `labels`.
pub fn run(
    scene_path: &Path,
    opts: &EvalOptions,
    noise: bool,
    labels: LabelSource,
) -> Result<RunReport, EvalError> {
    let scene = Scene::load(scene_path)?;
    let aoi = eval_area(&scene, scene_path, opts)?;
    let poses = view_poses(aoi.center, opts.distance_m, opts.views)?;
    fuse(&scene, aoi, opts, noise, labels, &poses)
}

/// The area of interest of an evaluation: the objects' bounding sphere plus the margin.
fn eval_area(scene: &Scene, scene_path: &Path, opts: &EvalOptions) -> Result<Sphere, EvalError> {
    let objects = objects_sphere(scene)
        .ok_or_else(|| EvalError::NoObjects(scene_path.display().to_string()))?;
    Ok(Sphere {
        center: objects.center,
        radius: objects.radius + opts.aoi_margin_m as f32,
    })
}

/// As [`run`], with the camera poses (world from camera optical frame) given: a sweep of
/// consecutive frames, as the arm takes them, instead of the ring (`opts.views` and
/// `opts.distance_m` are not used).
pub fn run_views(
    scene_path: &Path,
    opts: &EvalOptions,
    noise: bool,
    labels: LabelSource,
    poses: &[Rigid],
) -> Result<RunReport, EvalError> {
    let scene = Scene::load(scene_path)?;
    let aoi = eval_area(&scene, scene_path, opts)?;
    fuse(&scene, aoi, opts, noise, labels, poses)
}

fn fuse(
    scene: &Scene,
    aoi: Sphere,
    opts: &EvalOptions,
    noise: bool,
    labels: LabelSource,
    poses: &[Rigid],
) -> Result<RunReport, EvalError> {
    let camera = CameraModel::D435_SIM_640X480;
    let noise_cfg = if noise {
        NoiseConfig {
            seed: opts.noise_seed,
            ..NoiseConfig::default()
        }
    } else {
        NoiseConfig::disabled()
    };
    let mut sim = SimCamera::new(scene, camera, noise_cfg, SensorConfig::default())?;
    let mut seg_cfg = segmentation::SegmentationConfig::default();
    // Diagnostics: `FUSION_EVAL_SEGMENTATION_SET="key=value;key=value"` overrides keys.
    if let Some(set) = std::env::var_os("FUSION_EVAL_SEGMENTATION_SET") {
        for item in set.to_string_lossy().split(';').filter(|s| !s.is_empty()) {
            seg_cfg = seg_cfg
                .with_override(item)
                .map_err(|e| EvalError::Segmentation(e.to_string()))?;
        }
    }
    let mut segmenter = segmentation::Segmenter::new(seg_cfg)
        .map_err(|e| EvalError::Segmentation(e.to_string()))?;
    let mut params = opts.params;
    params.aoi_margin_m = 0.0;
    let mut map = TsdfMap::in_memory(params, 1 << 16).map_err(|e| EvalError::Map(e.to_string()))?;
    map.set_area_of_interest(Some(aoi));
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut depth = vec![0u16; w * h];
    let mut truth = vec![0u16; w * h];
    let (lw, lh) = (w / 2, h / 2);
    let mut label_img = vec![0u16; lw * lh];
    let k = Pinhole::from_message(&camera.intrinsics());
    let mut integrate_s = 0.0;
    let trace = std::env::var_os("FUSION_EVAL_TRACE").is_some();
    let (mut frame_purity_sum, mut frame_purity_n) = (0.0, 0usize);
    let mut coverage = std::collections::BTreeMap::new();
    for (i, pose) in poses.iter().enumerate() {
        let iso = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(
                f64::from(pose.translation[0]),
                f64::from(pose.translation[1]),
                f64::from(pose.translation[2]),
            ),
            nalgebra::UnitQuaternion::from_matrix(&nalgebra::Matrix3::from_fn(|r, c| {
                f64::from(pose.rotation[r][c])
            })),
        );
        sim.capture(&iso, i as u64, &mut depth, &mut truth)?;
        let label_k = match labels {
            LabelSource::Segmentation => {
                let img = segmentation::DepthImage {
                    depth: &depth,
                    width: w,
                    height: h,
                    depth_scale_m: 0.001,
                    intrinsics: segmentation::Intrinsics {
                        fx: camera.fx,
                        fy: camera.fy,
                        cx: camera.cx,
                        cy: camera.cy,
                    },
                };
                let (sw, sh) = segmenter.label_size(w, h);
                label_img.resize(sw * sh, 0);
                segmenter
                    .segment(&img, &mut label_img)
                    .map_err(|e| EvalError::Segmentation(e.to_string()))?;
                let li = segmenter.label_intrinsics();
                (
                    sw,
                    sh,
                    Pinhole {
                        fx: li.fx as f32,
                        fy: li.fy as f32,
                        cx: li.cx as f32,
                        cy: li.cy as f32,
                    },
                )
            }
            LabelSource::GroundTruth => {
                // Subsample by 2 (top-left pixel of each 2x2 block) where there is depth.
                label_img.resize(lw * lh, 0);
                for v in 0..lh {
                    for u in 0..lw {
                        let j = 2 * v * w + 2 * u;
                        label_img[v * lw + u] = if depth[j] != 0 { truth[j] } else { 0 };
                    }
                }
                // Label pixel u' stands for depth pixels 2u' and 2u' + 1 (segmentation's
                // convention): centre 2u' + 0.5.
                (
                    lw,
                    lh,
                    Pinhole {
                        fx: k.fx / 2.0,
                        fy: k.fy / 2.0,
                        cx: (k.cx - 0.5) / 2.0,
                        cy: (k.cy - 0.5) / 2.0,
                    },
                )
            }
        };
        let dv = DepthView {
            depth: &depth,
            width: w,
            height: h,
            depth_scale_m: 0.001,
            intrinsics: k,
            world_from_camera: *pose,
            sequence: i as u64,
            stamp_ns: i as u64,
        };
        let lv = LabelView {
            labels: &label_img,
            width: label_k.0,
            height: label_k.1,
            intrinsics: label_k.2,
        };
        let t0 = std::time::Instant::now();
        map.integrate(&dv, Some(&lv))
            .map_err(|e| EvalError::Map(e.to_string()))?;
        integrate_s += t0.elapsed().as_secs_f64();
        if trace {
            trace_frame(
                scene, &map, i, &label_img, label_k.0, label_k.1, &truth, &depth, &dv,
            );
        }
        if let Some(p) = frame_purity(
            scene,
            &label_img,
            label_k.0,
            label_k.1,
            &truth,
            w,
            &mut coverage,
        ) {
            frame_purity_sum += p;
            frame_purity_n += 1;
        }
    }
    let region = Aabb {
        min: aoi.center.map(|v| v - aoi.radius),
        max: aoi.center.map(|v| v + aoi.radius),
    };
    let truth_surface = TruthSurface::new(scene, &region);
    // Surface accuracy.
    let mut scratch = crate::grid::Padded::default();
    let mut pts = Vec::new();
    query_points(
        &map,
        &PointQuery {
            segment: 0,
            scene_radius_m: None,
            within: Some(region),
        },
        &mut scratch,
        &mut pts,
    );
    let mut dists: Vec<f64> = Vec::with_capacity(pts.len());
    let mut outliers = 0;
    for p in pts.iter().filter(|p| aoi.contains(p.position)) {
        match truth_surface.nearest(p.position) {
            Some((d, _)) => dists.push(d),
            None => {
                outliers += 1;
                dists.push(DISTANCE_CAP_M);
            }
        }
    }
    dists.sort_by(f64::total_cmp);
    let n = dists.len();
    let mad = if n > 0 {
        dists.iter().sum::<f64>() / n as f64
    } else {
        f64::NAN
    };
    let pct = |q: f64| {
        if n > 0 {
            dists[((n - 1) as f64 * q).round() as usize]
        } else {
            f64::NAN
        }
    };
    // Purity.
    let vs = map.params().voxel_size_m;
    type Histograms = std::collections::BTreeMap<u16, std::collections::BTreeMap<u32, usize>>;
    let mut per_instance: Histograms = Default::default();
    let mut all_instance: Histograms = Default::default();
    for slot in 0..map.slot_count() {
        let block = map.block(slot);
        for (i, v) in block.voxels.iter().enumerate() {
            if !map.is_surface_voxel(v) {
                continue;
            }
            let p = map.voxel_center(block.block_index, i % 8, (i / 8) % 8, i / 64);
            if !aoi.contains(p) {
                continue;
            }
            if let Some((d, inst, other)) = truth_surface.nearest_with_other(p)
                && d <= 1.5 * f64::from(vs)
            {
                *all_instance
                    .entry(inst)
                    .or_default()
                    .entry(v.label)
                    .or_insert(0) += 1;
                // Where another object is within one voxel more, the voxel straddles both
                // (a contact): its ground truth is ambiguous and it is left out.
                if other >= d + f64::from(vs) {
                    *per_instance
                        .entry(inst)
                        .or_default()
                        .entry(v.label)
                        .or_insert(0) += 1;
                }
            }
        }
    }
    let purities = |h: &Histograms| {
        // Voxels per map label, over every instance (the support's too).
        let mut label_total: std::collections::BTreeMap<u32, usize> = Default::default();
        for hist in h.values() {
            for (l, c) in hist {
                *label_total.entry(*l).or_insert(0) += c;
            }
        }
        let mut out = Vec::new();
        for (inst, hist) in h {
            let Some(instance) = scene.instance(*inst) else {
                continue;
            };
            if instance.support {
                continue;
            }
            let total: usize = hist.values().sum();
            if total < MIN_OBJECT_VOXELS {
                continue;
            }
            let (majority, count) = hist
                .iter()
                .filter(|(l, _)| **l != 0)
                .max_by_key(|(l, c)| (**c, std::cmp::Reverse(**l)))
                .map(|(l, c)| (*l, *c))
                .unwrap_or((0, 0));
            let mut others: Vec<(u32, f64)> = hist
                .iter()
                .filter(|(l, _)| **l != 0 && **l != majority)
                .map(|(l, c)| (*l, *c as f64 / total as f64))
                .collect();
            others.sort_by(|a, b| b.1.total_cmp(&a.1));
            others.truncate(3);
            let own = hist
                .iter()
                .filter(|(l, c)| **l != 0 && 2 * **c >= label_total[*l])
                .map(|(_, c)| *c)
                .max()
                .unwrap_or(0);
            out.push(ObjectPurity {
                name: instance.name.clone(),
                instance: *inst,
                voxels: total,
                majority_label: majority,
                purity: count as f64 / total as f64,
                precision: if majority == 0 {
                    0.0
                } else {
                    count as f64 / label_total[&majority] as f64
                },
                own_share: own as f64 / total as f64,
                unlabelled: hist.get(&0).copied().unwrap_or(0) as f64 / total as f64,
                others,
            });
        }
        let mean = if out.is_empty() {
            f64::NAN
        } else {
            out.iter().map(|o| o.purity).sum::<f64>() / out.len() as f64
        };
        (out, mean)
    };
    let (objects_out, purity) = purities(&per_instance);
    let own_label_purity = if objects_out.is_empty() {
        f64::NAN
    } else {
        objects_out.iter().map(|o| o.own_share).sum::<f64>() / objects_out.len() as f64
    };
    let (_, purity_with_contacts) = purities(&all_instance);
    let frame_object_coverage: Vec<(String, f64)> = coverage
        .iter()
        .map(|(t, (sum, n))| {
            let name = scene
                .instance(*t)
                .map(|i| i.name.clone())
                .unwrap_or_else(|| format!("#{t}"));
            (name, sum / *n as f64)
        })
        .collect();
    if trace {
        eprintln!(
            "label images, share of each object in its largest segment: {frame_object_coverage:?}"
        );
    }
    let mut segs = Vec::new();
    let map_segments = map.segments(&mut crate::tsdf::SegmentScratch::default(), &mut segs);
    Ok(RunReport {
        noise,
        labels,
        views: poses.len(),
        points: n,
        surface_mad_mm: mad * 1000.0,
        surface_median_mm: pct(0.5) * 1000.0,
        surface_p95_mm: pct(0.95) * 1000.0,
        outliers,
        segment_purity: purity,
        segment_purity_with_contacts: purity_with_contacts,
        own_label_purity,
        objects: objects_out,
        map_segments,
        blocks: map.slot_count(),
        integrate_ms: integrate_s * 1000.0 / poses.len().max(1) as f64,
        frame_object_coverage,
        frame_object_purity: if frame_purity_n > 0 {
            frame_purity_sum / frame_purity_n as f64
        } else {
            f64::NAN
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_point_cases() {
        let t = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        let check = |p: [f64; 3], e: [f64; 3]| {
            let c = closest_point_on_triangle(&Point3::from(p), &t);
            assert!((c - Point3::from(e)).norm() < 1e-12, "{p:?} -> {c:?}");
        };
        check([0.2, 0.2, 1.0], [0.2, 0.2, 0.0]);
        check([-1.0, -1.0, 0.0], [0.0, 0.0, 0.0]);
        check([2.0, -0.5, 0.0], [1.0, 0.0, 0.0]);
        check([1.0, 1.0, 0.0], [0.5, 0.5, 0.0]);
        check([0.5, -1.0, 3.0], [0.5, 0.0, 0.0]);
    }
}
