//! Coverage against the number of views, offline: how much of the area of interest each
//! exploration order has seen after `k` views (`operator coverage`).
//!
//! For a scene with ground truth, the area of interest and the arm:
//!
//! 1. The view poses are planned on the real arm as in the pipeline ([`crate::views`]): for
//!    `random` (the paper's method) directions drawn uniformly on the cap with the run's
//!    seed, drawn on until `n` of them are feasible (IK, self-collision, links outside the
//!    area) or `max_draws_per_view · n` were drawn; for `nbv` the Fibonacci spiral's feasible
//!    views as candidates, chosen greedily by expected information gain
//!    ([`crate::nbv::next_best_view`], the pipeline's rule, without its stopping rule).
//! 2. Views are taken one by one: the scene's simulated depth image from the view's camera
//!    pose ([`DepthRenderer`]; the pipeline's camera model and noise in `operator coverage`)
//!    is integrated into the [`AreaGrid`] as the pipeline does (every `depth_stride`-th
//!    pixel), and every pixel is back-projected into the world.
//! 3. After view `k`: **known** = the share of the area's grid cells that are no longer
//!    unknown (`1 - unknown_fraction`), **surface** = the share of points sampled on the true
//!    object surfaces inside the area's sphere (support surfaces excluded) that lie within
//!    `surface_tolerance_m` of some back-projected pixel of the views so far
//!    ([`SurfaceCoverage`]).
//!
//! `random` is repeated with `runs` seeds (`seed`, `seed + 1`, ...) and reported as the
//! median per `k`. The surface **ceiling** is the coverage of every view rendered in the
//! evaluation together: parts no view of the cap sees (undersides resting on the ground, a
//! pipe's inside) keep every curve below 1.
//!
//! Plain code: no iceoryx2, no pipeline; unit-tested on analytic scenes.

use std::collections::HashMap;

use camera_ingest::{NoiseConfig, Scene, SensorConfig, SimCamera};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};

use crate::config::{ExplorationOrder, ExplorationSection};
use crate::nbv::{AreaGrid, DepthView, RayFan, next_best_view};
use crate::procedure::AreaOfInterest;
use crate::views::{
    ViewArm, ViewError, ViewPose, cap_directions, direction_rng, plan_views_along,
    random_cap_directions,
};

/// One depth image, as a [`DepthRenderer`] gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Pixels, row-major, units of `scale_m`, 0 = no measurement.
    pub pixels: Vec<u16>,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Metres per unit.
    pub scale_m: f32,
    /// `fx, fy, cx, cy`, pixels.
    pub intrinsics: [f64; 4],
}

impl DepthImage {
    /// The image seen from `world_from_camera`, for [`AreaGrid::integrate_depth`].
    pub fn view(&self, world_from_camera: Isometry3<f64>) -> DepthView<'_> {
        DepthView {
            pixels: &self.pixels,
            width: self.width,
            height: self.height,
            scale_m: self.scale_m,
            intrinsics: self.intrinsics,
            world_from_camera,
        }
    }
}

/// Renders the scene's depth image seen from a camera pose (optical frame).
pub trait DepthRenderer {
    /// The depth image at `world_from_camera`.
    fn render(&mut self, world_from_camera: &Isometry3<f64>) -> DepthImage;
}

/// Camera ingest's simulated camera (rasteriser and noise model) as a [`DepthRenderer`];
/// each capture uses the next noise frame.
#[derive(Debug)]
pub struct SimRenderer {
    camera: SimCamera,
    depth_scale_m: f64,
    labels: Vec<u16>,
    frame: u64,
}

impl SimRenderer {
    /// A renderer of `scene` with the given camera, noise and sensor range.
    pub fn new(
        scene: &Scene,
        model: camera_ingest::CameraModel,
        noise: NoiseConfig,
        sensor: SensorConfig,
    ) -> Result<Self, camera_ingest::SimCameraError> {
        let depth_scale_m = sensor.depth_scale_m;
        Ok(Self {
            camera: SimCamera::new(scene, model, noise, sensor)?,
            depth_scale_m,
            labels: vec![0; model.pixel_count()],
            frame: 0,
        })
    }
}

impl DepthRenderer for SimRenderer {
    fn render(&mut self, world_from_camera: &Isometry3<f64>) -> DepthImage {
        let c = *self.camera.camera();
        let mut pixels = vec![0u16; c.pixel_count()];
        self.frame += 1;
        // The buffers have the camera's size: capture cannot fail.
        if let Err(e) =
            self.camera
                .capture(world_from_camera, self.frame, &mut pixels, &mut self.labels)
        {
            tracing::warn!(%e, "capture failed");
            pixels.fill(0);
        }
        DepthImage {
            pixels,
            width: c.width as usize,
            height: c.height as usize,
            scale_m: self.depth_scale_m as f32,
            intrinsics: [c.fx, c.fy, c.cx, c.cy],
        }
    }
}

/// Which sample points on the true surface have been seen: a point counts once some
/// observed point lies within the tolerance of it.
#[derive(Debug, Clone)]
pub struct SurfaceCoverage {
    points: Vec<Point3<f64>>,
    covered: Vec<bool>,
    count: usize,
    tolerance: f64,
    /// Not yet covered samples by hash cell of edge `tolerance`.
    cells: HashMap<[i64; 3], Vec<u32>>,
    /// Bounding box of the samples, grown by the tolerance (observations outside are skipped).
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

impl SurfaceCoverage {
    /// Coverage of `points` with tolerance `tolerance_m` (> 0).
    pub fn new(points: Vec<Point3<f64>>, tolerance_m: f64) -> Self {
        let tolerance = tolerance_m.max(1e-6);
        let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for (i, p) in points.iter().enumerate() {
            cells
                .entry(Self::key(p, tolerance))
                .or_default()
                .push(i as u32);
            lo = lo.inf(&p.coords);
            hi = hi.sup(&p.coords);
        }
        let n = points.len();
        Self {
            points,
            covered: vec![false; n],
            count: 0,
            tolerance,
            cells,
            lo: lo - Vector3::repeat(tolerance),
            hi: hi + Vector3::repeat(tolerance),
        }
    }

    fn key(p: &Point3<f64>, cell: f64) -> [i64; 3] {
        [
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        ]
    }

    /// Number of sample points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are no sample points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Sample points covered so far.
    pub fn covered_count(&self) -> usize {
        self.count
    }

    /// Share of the sample points covered (0 without samples).
    pub fn fraction(&self) -> f64 {
        self.count as f64 / self.points.len().max(1) as f64
    }

    /// An observed point: covers every sample within the tolerance.
    pub fn observe(&mut self, p: &Point3<f64>) {
        if (0..3).any(|a| !(p[a] >= self.lo[a] && p[a] <= self.hi[a])) {
            return;
        }
        let t2 = self.tolerance * self.tolerance;
        let k = Self::key(p, self.tolerance);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let key = [k[0] + dx, k[1] + dy, k[2] + dz];
                    let Some(list) = self.cells.get_mut(&key) else {
                        continue;
                    };
                    let mut j = 0;
                    while j < list.len() {
                        let i = list[j] as usize;
                        if (self.points[i] - p).norm_squared() <= t2 {
                            self.covered[i] = true;
                            self.count += 1;
                            list.swap_remove(j);
                        } else {
                            j += 1;
                        }
                    }
                }
            }
        }
    }

    /// Back-projects every pixel of `depth` (no measurement: skipped) and observes it.
    pub fn observe_depth(&mut self, depth: &DepthView<'_>) {
        let [fx, fy, cx, cy] = depth.intrinsics;
        if !(fx > 0.0 && fy > 0.0) || depth.pixels.len() < depth.width * depth.height {
            return;
        }
        for v in 0..depth.height {
            for u in 0..depth.width {
                let raw = depth.pixels[v * depth.width + u];
                if raw == 0 {
                    continue;
                }
                let z = f64::from(raw) * f64::from(depth.scale_m);
                let pc = Point3::new((u as f64 - cx) * z / fx, (v as f64 - cy) * z / fy, z);
                self.observe(&(depth.world_from_camera * pc));
            }
        }
    }
}

/// Appends to `out` points sampled uniformly by area on the triangles (about one per
/// `spacing_m²`), keeping those for which `keep` holds.
pub fn sample_triangles(
    vertices: &[Point3<f64>],
    triangles: &[[u32; 3]],
    spacing_m: f64,
    rng: &mut impl Rng,
    keep: &dyn Fn(&Point3<f64>) -> bool,
    out: &mut Vec<Point3<f64>>,
) {
    let per_m2 = 1.0 / (spacing_m * spacing_m);
    for t in triangles {
        let [a, b, c] = t.map(|i| vertices[i as usize]);
        let area = (b - a).cross(&(c - a)).norm() / 2.0;
        let expected = area * per_m2;
        let mut n = expected.floor() as usize;
        if rng.random::<f64>() < expected - n as f64 {
            n += 1;
        }
        for _ in 0..n {
            let (mut r1, mut r2) = (rng.random::<f64>(), rng.random::<f64>());
            if r1 + r2 > 1.0 {
                (r1, r2) = (1.0 - r1, 1.0 - r2);
            }
            let p = a + (b - a) * r1 + (c - a) * r2;
            if keep(&p) {
                out.push(p);
            }
        }
    }
}

/// Points on the true surfaces of `scene`'s objects (support surfaces excluded) inside
/// `aoi`'s sphere, about one per `spacing_m²` (the scene's tessellation, seeded).
pub fn object_surface_samples(
    scene: &Scene,
    aoi: &AreaOfInterest,
    spacing_m: f64,
    seed: u64,
) -> Vec<Point3<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let centre = Point3::from(aoi.center_m);
    let r = aoi.radius_m;
    let inside = move |p: &Point3<f64>| (p - centre).norm() <= r;
    let mut out = Vec::new();
    for prim in &scene.primitives {
        if scene.instance(prim.label).is_none_or(|i| i.support) {
            continue;
        }
        let mesh =
            camera_ingest::tessellate::tessellate(&prim.shape, scene.tessellation_tolerance_m)
                .transformed(&prim.world_from_object);
        sample_triangles(
            &mesh.vertices,
            &mesh.triangles,
            spacing_m,
            &mut rng,
            &inside,
            &mut out,
        );
    }
    out
}

/// Known and surface shares after 1, 2, ... views.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Curve {
    /// `1 - unknown_fraction` of the area's grid after each view.
    pub known: Vec<f64>,
    /// Share of the true surface samples covered after each view.
    pub surface: Vec<f64>,
}

/// What the evaluation integrates: the area, its grid and gain settings, the surface truth.
#[derive(Debug)]
pub struct Setup<'a> {
    /// The area of interest.
    pub aoi: AreaOfInterest,
    /// Grid voxel, gain rays, depth stride and range (the pipeline's `[exploration]`).
    pub params: &'a ExplorationSection,
    /// Points on the true object surfaces inside the area.
    pub samples: &'a [Point3<f64>],
    /// A sample counts as seen within this distance of a back-projected pixel, m.
    pub surface_tolerance_m: f64,
}

impl Setup<'_> {
    /// The gain's ray fan of `params`.
    pub fn fan(&self) -> RayFan {
        let p = self.params;
        RayFan {
            fov_rad: [p.fov_deg[0].to_radians(), p.fov_deg[1].to_radians()],
            rays: p.gain_rays,
            max_range_m: p.max_range_m,
        }
    }
}

/// Takes up to `n` of `views` one by one (as listed for [`ExplorationOrder::Random`], the
/// largest expected gain first for [`ExplorationOrder::Nbv`]), renders and integrates each;
/// the curve after each view. Every image is also observed by `ceiling` when given.
/// Returns the curve and the indices of the views taken, in order.
pub fn evaluate(
    setup: &Setup<'_>,
    views: &[ViewPose],
    order: ExplorationOrder,
    n: usize,
    renderer: &mut dyn DepthRenderer,
    mut ceiling: Option<&mut SurfaceCoverage>,
    progress: &mut dyn FnMut(usize),
) -> (Curve, Vec<usize>) {
    let p = setup.params;
    let fan = setup.fan();
    let mut grid = AreaGrid::new(&setup.aoi, p.grid_voxel_m);
    let mut surface = SurfaceCoverage::new(setup.samples.to_vec(), setup.surface_tolerance_m);
    let mut visited = vec![false; views.len()];
    let mut curve = Curve::default();
    let mut taken = Vec::new();
    for k in 0..n.min(views.len()) {
        let i = match order {
            ExplorationOrder::Random => k,
            ExplorationOrder::Nbv => match next_best_view(&mut grid, views, &visited, &fan) {
                Some((i, _)) => i,
                None => break,
            },
        };
        visited[i] = true;
        taken.push(i);
        let pose = views[i].world_from_camera;
        let image = renderer.render(&pose);
        let view = image.view(pose);
        grid.integrate_depth(&view, p.depth_stride, p.max_range_m);
        surface.observe_depth(&view);
        if let Some(c) = ceiling.as_deref_mut() {
            c.observe_depth(&view);
        }
        curve.known.push(1.0 - grid.unknown_fraction());
        curve.surface.push(surface.fraction());
        progress(k + 1);
    }
    (curve, taken)
}

/// The per-index median of `curves` (over the curves long enough at each index; the result
/// is as long as the longest curve).
pub fn median_curve(curves: &[Curve]) -> Curve {
    let len = curves.iter().map(|c| c.known.len()).max().unwrap_or(0);
    let med = |pick: &dyn Fn(&Curve) -> &Vec<f64>, k: usize| {
        let mut v: Vec<f64> = curves
            .iter()
            .filter_map(|c| pick(c).get(k).copied())
            .collect();
        median(&mut v)
    };
    Curve {
        known: (0..len).map(|k| med(&|c| &c.known, k)).collect(),
        surface: (0..len).map(|k| med(&|c| &c.surface, k)).collect(),
    }
}

/// The median (mean of the middle two for an even count; NaN when empty).
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

/// The paper's random view poses for one run: directions drawn uniformly on the cap with
/// `seed`, in batches of `n`, through the pipeline's IK and collision filter, until `n` are
/// feasible or `max_draws` were drawn. Returns the feasible views (at most `n`, in the order
/// drawn) and the number of directions drawn.
pub fn plan_random_views(
    arm: &ViewArm<'_>,
    aoi: &AreaOfInterest,
    params: &ExplorationSection,
    n: usize,
    seed: u64,
    max_draws: usize,
    q0: &[f64],
) -> Result<(Vec<ViewPose>, usize), ViewError> {
    let mut rng = direction_rng(seed);
    let half = params.cap_half_angle_deg.to_radians();
    let axis = Vector3::from(params.cap_axis);
    let mut views: Vec<ViewPose> = Vec::new();
    let mut drawn = 0;
    let mut q = q0.to_vec();
    while views.len() < n && drawn < max_draws {
        let batch = (n - views.len()).min(max_draws - drawn);
        let dirs = random_cap_directions(batch, half, axis, &mut rng);
        let set = plan_views_along(arm, aoi, params, &dirs, &q)?;
        for mut v in set.views {
            v.index += drawn;
            q.clone_from(&v.q);
            views.push(v);
        }
        drawn += batch;
    }
    Ok((views, drawn))
}

/// The `nbv` candidates: the feasible views of the spiral of `candidates` directions.
pub fn plan_spiral_views(
    arm: &ViewArm<'_>,
    aoi: &AreaOfInterest,
    params: &ExplorationSection,
    candidates: usize,
    q0: &[f64],
) -> Result<Vec<ViewPose>, ViewError> {
    let dirs = cap_directions(
        candidates,
        params.cap_half_angle_deg.to_radians(),
        Vector3::from(params.cap_axis),
    );
    Ok(plan_views_along(arm, aoi, params, &dirs, q0)?.views)
}

/// What [`compare`] evaluates.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Scene name (reported).
    pub scene: String,
    /// The object the area is centred on (reported).
    pub target: String,
    /// Views taken per order.
    pub views: usize,
    /// Random runs (seeds `seed`, `seed + 1`, ...).
    pub runs: usize,
    /// Seed of the first random run.
    pub seed: u64,
    /// Spiral directions planned as the NBV candidates.
    pub candidates: usize,
    /// A random run draws at most this many directions per view wanted.
    pub max_draws_per_view: usize,
}

/// The result of [`compare`]; the first four fields are the benchmark's JSON contract.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Report {
    /// Scene name.
    pub scene: String,
    /// Views asked for per order.
    pub views: usize,
    /// Median over the random runs per number of views.
    pub random: Curve,
    /// Greedy next-best-view order.
    pub nbv: Curve,
    /// The object the area is centred on.
    pub target: String,
    /// The area's centre (world), m.
    pub center_m: [f64; 3],
    /// The area's radius, m.
    pub radius_m: f64,
    /// Random runs.
    pub runs: usize,
    /// Seed of the first random run.
    pub seed: u64,
    /// Each random run's curve.
    pub random_runs: Vec<Curve>,
    /// Directions each random run drew to find its feasible views.
    pub random_drawn: Vec<usize>,
    /// Spiral directions planned as NBV candidates.
    pub nbv_candidates: usize,
    /// Feasible NBV candidates.
    pub nbv_feasible: usize,
    /// The candidates (spiral index) in the order NBV took them.
    pub nbv_taken: Vec<usize>,
    /// Points sampled on the true object surfaces in the area.
    pub surface_samples: usize,
    /// Surface coverage of every view of the evaluation together.
    pub surface_ceiling: f64,
}

impl Report {
    /// The human-readable table: views k | random known% | random surface% | nbv known% |
    /// nbv surface%.
    pub fn table(&self) -> String {
        let pct = |c: &Curve, k: usize, known: bool| {
            let v = if known { &c.known } else { &c.surface };
            v.get(k)
                .map_or("-".to_string(), |x| format!("{:.1}", x * 100.0))
        };
        let mut out = String::new();
        out.push_str(&format!(
            "scene {}, area at `{}` [{:.3}, {:.3}, {:.3}] r {:.2} m, {} surface samples, \
             random: median of {} runs (seed {}..; views per run {:?}), nbv: {} of {} spiral \
             candidates feasible\n",
            self.scene,
            self.target,
            self.center_m[0],
            self.center_m[1],
            self.center_m[2],
            self.radius_m,
            self.surface_samples,
            self.runs,
            self.seed,
            self.random_runs
                .iter()
                .map(|c| c.known.len())
                .collect::<Vec<_>>(),
            self.nbv_feasible,
            self.nbv_candidates,
        ));
        out.push_str(
            "| views k | random known % | random surface % | nbv known % | nbv surface % |\n",
        );
        out.push_str("| --- | --- | --- | --- | --- |\n");
        let len = self.random.known.len().max(self.nbv.known.len());
        for k in 0..len {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                k + 1,
                pct(&self.random, k, true),
                pct(&self.random, k, false),
                pct(&self.nbv, k, true),
                pct(&self.nbv, k, false),
            ));
        }
        out.push_str(&format!(
            "surface ceiling (every view of the evaluation together): {:.1} %\n",
            self.surface_ceiling * 100.0
        ));
        let reach = |c: &Curve, share: f64| {
            views_to_reach(&c.surface, share).map_or("not within the views".into(), |k| {
                format!("{k} view{}", if k == 1 { "" } else { "s" })
            })
        };
        for (what, share) in [
            ("90 % surface", 0.9),
            ("90 % of the ceiling", 0.9 * self.surface_ceiling),
        ] {
            out.push_str(&format!(
                "to reach {what}: random {}, nbv {}\n",
                reach(&self.random, share),
                reach(&self.nbv, share)
            ));
        }
        out
    }
}

/// Views needed for `curve` to reach `share` (1-based), if it does.
pub fn views_to_reach(curve: &[f64], share: f64) -> Option<usize> {
    curve.iter().position(|v| *v >= share).map(|i| i + 1)
}

/// Plans both orders' views on `arm` (IK seeded from `q0`), evaluates the random runs and
/// NBV with `renderer`, and reports. `progress` gets one line per step.
pub fn compare(
    setup: &Setup<'_>,
    arm: &ViewArm<'_>,
    q0: &[f64],
    s: &Settings,
    renderer: &mut dyn DepthRenderer,
    progress: &mut dyn FnMut(String),
) -> Result<Report, ViewError> {
    let mut ceiling = SurfaceCoverage::new(setup.samples.to_vec(), setup.surface_tolerance_m);
    let mut random_runs = Vec::new();
    let mut random_drawn = Vec::new();
    for r in 0..s.runs {
        let seed = s.seed.wrapping_add(r as u64);
        let (views, drawn) = plan_random_views(
            arm,
            &setup.aoi,
            setup.params,
            s.views,
            seed,
            s.views.saturating_mul(s.max_draws_per_view.max(1)),
            q0,
        )?;
        progress(format!(
            "random run {}/{} (seed {seed}): {} feasible of {drawn} drawn",
            r + 1,
            s.runs,
            views.len()
        ));
        let (curve, _) = evaluate(
            setup,
            &views,
            ExplorationOrder::Random,
            s.views,
            renderer,
            Some(&mut ceiling),
            &mut |k| progress(format!("random run {}/{}: view {k}", r + 1, s.runs)),
        );
        random_runs.push(curve);
        random_drawn.push(drawn);
    }
    let candidates = plan_spiral_views(arm, &setup.aoi, setup.params, s.candidates, q0)?;
    progress(format!(
        "nbv: {} of {} spiral candidates feasible",
        candidates.len(),
        s.candidates
    ));
    let (nbv, taken) = evaluate(
        setup,
        &candidates,
        ExplorationOrder::Nbv,
        s.views,
        renderer,
        Some(&mut ceiling),
        &mut |k| progress(format!("nbv: view {k}")),
    );
    Ok(Report {
        scene: s.scene.clone(),
        views: s.views,
        random: median_curve(&random_runs),
        nbv,
        target: s.target.clone(),
        center_m: setup.aoi.center_m,
        radius_m: setup.aoi.radius_m,
        runs: s.runs,
        seed: s.seed,
        random_runs,
        random_drawn,
        nbv_candidates: s.candidates,
        nbv_feasible: candidates.len(),
        nbv_taken: taken.iter().map(|&i| candidates[i].index).collect(),
        surface_samples: setup.samples.len(),
        surface_ceiling: ceiling.fraction(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::views::look_at;

    /// A ground plane `z = ground` and spheres, rendered exactly by ray casting.
    struct Analytic {
        ground: Option<f64>,
        spheres: Vec<(Point3<f64>, f64)>,
        size: (usize, usize),
        intrinsics: [f64; 4],
    }

    impl Analytic {
        fn new(ground: Option<f64>, spheres: Vec<(Point3<f64>, f64)>) -> Self {
            Self {
                ground,
                spheres,
                size: (80, 60),
                intrinsics: [60.0, 60.0, 39.5, 29.5],
            }
        }
    }

    impl DepthRenderer for Analytic {
        fn render(&mut self, cam: &Isometry3<f64>) -> DepthImage {
            let (w, h) = self.size;
            let [fx, fy, cx, cy] = self.intrinsics;
            let o = Point3::from(cam.translation.vector);
            let mut pixels = vec![0u16; w * h];
            for v in 0..h {
                for u in 0..w {
                    // Unnormalised ray with unit optical z: t is the z-depth.
                    let d = cam.rotation
                        * Vector3::new((u as f64 - cx) / fx, (v as f64 - cy) / fy, 1.0);
                    let mut best = f64::INFINITY;
                    if let Some(g) = self.ground
                        && d.z.abs() > 1e-12
                    {
                        let t = (g - o.z) / d.z;
                        if t > 0.0 {
                            best = best.min(t);
                        }
                    }
                    for (c, r) in &self.spheres {
                        let oc = o - c;
                        let a = d.norm_squared();
                        let b = 2.0 * oc.dot(&d);
                        let q = oc.norm_squared() - r * r;
                        let disc = b * b - 4.0 * a * q;
                        if disc >= 0.0 {
                            let t = (-b - disc.sqrt()) / (2.0 * a);
                            if t > 0.0 {
                                best = best.min(t);
                            }
                        }
                    }
                    if best.is_finite() && best < 4.0 {
                        pixels[v * w + u] = (best * 1000.0).round() as u16;
                    }
                }
            }
            DepthImage {
                pixels,
                width: w,
                height: h,
                scale_m: 0.001,
                intrinsics: self.intrinsics,
            }
        }
    }

    const AOI: AreaOfInterest = AreaOfInterest {
        center_m: [0.5, 0.0, 0.05],
        radius_m: 0.12,
    };

    fn params() -> ExplorationSection {
        ExplorationSection {
            grid_voxel_m: 0.02,
            gain_rays: [16, 12],
            fov_deg: [67.0, 53.0],
            depth_stride: 2,
            ..Default::default()
        }
    }

    fn view(i: usize, eye: Point3<f64>, target: Point3<f64>) -> ViewPose {
        ViewPose {
            index: i,
            world_from_camera: look_at(eye, target, Vector3::z(), 0.0),
            q: vec![],
        }
    }

    /// Views on a cap of 50 degrees around up, 0.4 m from the area's centre.
    fn cap_views(n: usize) -> Vec<ViewPose> {
        let c = Point3::from(AOI.center_m);
        cap_directions(n, 50f64.to_radians(), Vector3::z())
            .into_iter()
            .enumerate()
            .map(|(i, d)| view(i, c + d.into_inner() * 0.4, c))
            .collect()
    }

    fn sphere_samples(c: Point3<f64>, r: f64, n: usize) -> Vec<Point3<f64>> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let s = (1.0 - z * z).sqrt();
                let phi = golden * i as f64;
                c + Vector3::new(s * phi.cos(), s * phi.sin(), z) * r
            })
            .collect()
    }

    #[test]
    fn a_fully_visible_plane_is_covered() {
        // Samples on the ground plane inside the area, seen from straight above.
        let c = Point3::from(AOI.center_m);
        let mut samples = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                let p = Point3::new(c.x + i as f64 * 0.005, c.y + j as f64 * 0.005, 0.0);
                if (p - c).norm() <= AOI.radius_m {
                    samples.push(p);
                }
            }
        }
        let mut cov = SurfaceCoverage::new(samples, 0.005);
        assert_eq!(cov.fraction(), 0.0);
        let mut r = Analytic::new(Some(0.0), vec![]);
        // 0.25 m up: pixels 4.2 mm apart on the plane, every sample within 3 mm of one.
        let top = look_at(Point3::new(c.x, c.y, 0.25), c, Vector3::z(), 0.0);
        let img = r.render(&top);
        cov.observe_depth(&img.view(top));
        assert!(cov.fraction() > 0.99, "{}", cov.fraction());
        assert_eq!(cov.covered_count(), cov.len());
        // Observations more than the tolerance away cover nothing.
        let mut far = SurfaceCoverage::new(vec![Point3::new(0.5, 0.0, 0.0)], 0.005);
        far.observe(&Point3::new(0.5, 0.0, 0.0051));
        far.observe(&Point3::new(0.5, 0.0051, 0.0));
        assert_eq!(far.fraction(), 0.0);
        far.observe(&Point3::new(0.5, 0.003, 0.003));
        assert_eq!(far.fraction(), 1.0);
        // No samples: nothing to cover.
        assert_eq!(SurfaceCoverage::new(vec![], 0.005).fraction(), 0.0);
    }

    #[test]
    fn coverage_of_a_sphere_rises_with_the_views() {
        let ball = (Point3::new(0.5, 0.0, 0.05), 0.05);
        let samples = sphere_samples(ball.0, ball.1, 2000);
        let p = params();
        let setup = Setup {
            aoi: AOI,
            params: &p,
            samples: &samples,
            surface_tolerance_m: 0.005,
        };
        let views = cap_views(6);
        for order in [ExplorationOrder::Random, ExplorationOrder::Nbv] {
            let mut r = Analytic::new(Some(0.0), vec![ball]);
            let mut ceiling = SurfaceCoverage::new(samples.clone(), 0.005);
            let mut seen = Vec::new();
            let (curve, taken) = evaluate(
                &setup,
                &views,
                order,
                6,
                &mut r,
                Some(&mut ceiling),
                &mut |k| seen.push(k),
            );
            assert_eq!(seen, vec![1, 2, 3, 4, 5, 6]);
            assert_eq!(curve.known.len(), 6);
            let mut sorted = taken.clone();
            sorted.sort_unstable();
            assert_eq!(sorted, (0..6).collect::<Vec<_>>(), "each view once");
            if order == ExplorationOrder::Random {
                assert_eq!(taken, (0..6).collect::<Vec<_>>(), "as listed");
            }
            for w in curve.known.windows(2).chain(curve.surface.windows(2)) {
                assert!(w[1] >= w[0], "{order:?}: {curve:?}");
            }
            assert!(curve.known[0] > 0.1 && curve.surface[0] > 0.2, "{curve:?}");
            // More views see more of the sphere; its bottom, against the ground, stays
            // unseen from a cap above.
            assert!(curve.surface[5] > curve.surface[0] + 0.1, "{curve:?}");
            assert!(curve.surface[5] < 0.9, "{curve:?}");
            // The ceiling saw what every view saw.
            assert!((ceiling.fraction() - curve.surface[5]).abs() < 1e-12);
        }
        // Fewer views than asked: the curve stops at the last one.
        let mut r = Analytic::new(Some(0.0), vec![ball]);
        let (curve, _) = evaluate(
            &setup,
            &views[..2],
            ExplorationOrder::Nbv,
            5,
            &mut r,
            None,
            &mut |_| {},
        );
        assert_eq!(curve.surface.len(), 2);
    }

    #[test]
    fn nbv_is_at_least_random_at_one_view() {
        // Candidates at the same distance, aimed at or beside the area: some see only part
        // of it. A random first view is, on average over the candidates, the mean of their
        // single-view results; NBV's first view has the largest expected gain.
        let c = Point3::from(AOI.center_m);
        let ball = (c, 0.05);
        let samples = sphere_samples(ball.0, ball.1, 1500);
        let p = params();
        let setup = Setup {
            aoi: AOI,
            params: &p,
            samples: &samples,
            surface_tolerance_m: 0.005,
        };
        let eyes = cap_views(5);
        let offsets = [0.0, 0.12, 0.2, 0.25, 0.3];
        let views: Vec<ViewPose> = eyes
            .iter()
            .zip(offsets)
            .enumerate()
            .map(|(i, (v, off))| {
                let eye = Point3::from(v.world_from_camera.translation.vector);
                view(i, eye, c + Vector3::new(0.0, off, 0.0))
            })
            .collect();
        let single: Vec<Curve> = (0..views.len())
            .map(|i| {
                let mut r = Analytic::new(Some(0.0), vec![ball]);
                evaluate(
                    &setup,
                    &views[i..=i],
                    ExplorationOrder::Random,
                    1,
                    &mut r,
                    None,
                    &mut |_| {},
                )
                .0
            })
            .collect();
        let mean = |f: &dyn Fn(&Curve) -> f64| single.iter().map(f).sum::<f64>() / 5.0;
        let mut r = Analytic::new(Some(0.0), vec![ball]);
        let (nbv, taken) = evaluate(
            &setup,
            &views,
            ExplorationOrder::Nbv,
            1,
            &mut r,
            None,
            &mut |_| {},
        );
        assert!(
            nbv.known[0] >= mean(&|c| c.known[0]),
            "{nbv:?} vs {single:?}"
        );
        assert!(
            nbv.surface[0] >= mean(&|c| c.surface[0]),
            "{nbv:?} vs {single:?}"
        );
        // It picked one of the views aimed at (or next to) the centre.
        assert!(taken[0] <= 1, "{taken:?}");
    }

    #[test]
    fn surface_samples_follow_the_area_and_skip_supports() {
        let scene = Scene::from_toml_str(
            "[[objects]]\nname = \"floor\"\nshape = \"plane\"\nsupport = true\n\
             extent_m = [2, 2]\n\n\
             [[objects]]\nname = \"ball\"\nshape = \"sphere\"\nradius_m = 0.05\n\
             pose = { position_m = [0.5, 0.0, 0.05] }\n\n\
             [[objects]]\nname = \"far_ball\"\nshape = \"sphere\"\nradius_m = 0.05\n\
             pose = { position_m = [1.5, 0.0, 0.05] }\n",
            "inline.toml".as_ref(),
        )
        .unwrap();
        let pts = object_surface_samples(&scene, &AOI, 0.002, 1);
        // One ball of area 4 pi r^2 = 0.0314 m^2 at 2 mm: about 7850 points.
        assert!((7000..8700).contains(&pts.len()), "{}", pts.len());
        let c = Point3::new(0.5, 0.0, 0.05);
        for p in &pts {
            assert!(((p - c).norm() - 0.05).abs() < 0.001, "{p:?}");
        }
        assert_eq!(object_surface_samples(&scene, &AOI, 0.002, 1), pts);
    }

    #[test]
    fn the_table_lists_every_view_and_the_views_to_reach() {
        assert_eq!(views_to_reach(&[0.2, 0.5, 0.9], 0.5), Some(2));
        assert_eq!(views_to_reach(&[0.2, 0.5], 0.6), None);
        let r = Report {
            scene: "s".into(),
            views: 3,
            random: Curve {
                known: vec![0.5, 0.6, 0.7],
                surface: vec![0.3, 0.4, 0.45],
            },
            nbv: Curve {
                known: vec![0.55, 0.65],
                surface: vec![0.35, 0.46],
            },
            target: "t".into(),
            center_m: [0.0; 3],
            radius_m: 0.2,
            runs: 1,
            seed: 1,
            random_runs: vec![],
            random_drawn: vec![3],
            nbv_candidates: 4,
            nbv_feasible: 2,
            nbv_taken: vec![1, 0],
            surface_samples: 10,
            surface_ceiling: 0.5,
        };
        let t = r.table();
        assert!(t.contains("| 1 | 50.0 | 30.0 | 55.0 | 35.0 |"), "{t}");
        assert!(t.contains("| 3 | 70.0 | 45.0 | - | - |"), "{t}");
        assert!(
            t.contains("to reach 90 % of the ceiling: random 3 views, nbv 2 views"),
            "{t}"
        );
        assert!(
            t.contains("to reach 90 % surface: random not within the views"),
            "{t}"
        );
        // The JSON starts with the benchmark's contract.
        let j = serde_json::to_string(&r).unwrap();
        assert!(
            j.starts_with(r#"{"scene":"s","views":3,"random":{"known":[0.5,0.6,0.7],"surface":"#),
            "{j}"
        );
        assert!(
            j.contains(r#""nbv":{"known":[0.55,0.65],"surface":[0.35,0.46]}"#),
            "{j}"
        );
    }

    #[test]
    fn medians() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
        let a = Curve {
            known: vec![0.1, 0.5],
            surface: vec![0.2, 0.6],
        };
        let b = Curve {
            known: vec![0.3],
            surface: vec![0.4],
        };
        let c = Curve {
            known: vec![0.2, 0.7],
            surface: vec![0.3, 0.8],
        };
        let m = median_curve(&[a, b, c]);
        assert_eq!(m.known, vec![0.2, 0.6]);
        assert_eq!(m.surface, vec![0.3, 0.7]);
    }
}
