//! The segmentation itself: preprocessing, edge map, components, border assignment, merge.
//!
//! All buffers live in [`Segmenter`] and are sized once per image size; a frame of the size
//! seen before allocates nothing. Images are stored as structure-of-arrays `f32` planes
//! (row-major, stride = width of the subsampled image), so that the inner loops run along
//! contiguous rows and vectorise.

use crate::config::{InpaintMethod, SegmentationConfig, SubsampleMethod};

/// Defines `fn name(args)` (returning `()`) whose body is compiled twice: for AVX2, used
/// where the CPU has it (run-time check, cached by std), and for the baseline target. The
/// hot loops are written as plain slice loops that the compiler vectorises for either.
macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        fn $name($($a: $t),*) {
            #[inline(always)]
            fn body($($a: $t),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($a: $t),*) {
                    body($($a),*)
                }
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU supports AVX2 (checked just above).
                    unsafe { avx2($($a),*) };
                    return;
                }
            }
            body($($a),*)
        }
    };
}

/// Pinhole intrinsics in pixels; pixel `(u, v)` with depth `z` is the point
/// `((u - cx) z / fx, (v - cy) z / fy, z)` (origin at the centre of the top-left pixel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point, column, pixels.
    pub cx: f64,
    /// Principal point, row, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The intrinsics of the image subsampled by `s` along each axis, where label pixel `u'`
    /// stands for the block of full-resolution pixels `s u' ..= s u' + s - 1`, i.e. its
    /// centre is at `s u' + (s - 1) / 2`: `f' = f / s`, `c' = (c - (s - 1) / 2) / s`.
    /// (For `s = 2` and `cx = 319.5` that is `cx' = 159.5`, the exact centre of 320 columns.)
    pub fn subsampled(&self, s: u32) -> Intrinsics {
        let s = f64::from(s);
        let o = (s - 1.0) / 2.0;
        Intrinsics {
            fx: self.fx / s,
            fy: self.fy / s,
            cx: (self.cx - o) / s,
            cy: (self.cy - o) / s,
        }
    }

    fn is_usable(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite()
    }
}

/// A depth image as plain data (borrowed, e.g. from a shared-memory sample).
#[derive(Debug, Clone, Copy)]
pub struct DepthImage<'a> {
    /// Depth in units of `depth_scale_m`, row-major, `width * height` values, 0 = missing.
    pub depth: &'a [u16],
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Metres per depth unit (0.001 for millimetres).
    pub depth_scale_m: f32,
    /// Intrinsics of this image.
    pub intrinsics: Intrinsics,
}

/// Why a frame could not be segmented.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SegmentError {
    /// The depth slice does not hold `width * height` values.
    #[error("depth image {width}x{height} needs {expected} values, the buffer holds {len}")]
    DepthSize {
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// `width * height`.
        expected: usize,
        /// Values given.
        len: usize,
    },
    /// The image is too small for the subsampling and the edge window.
    #[error(
        "depth image {width}x{height} is too small: subsampled by {subsample} it must be at \
         least {min}x{min} pixels"
    )]
    TooSmall {
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// Subsampling factor.
        subsample: u32,
        /// Smallest subsampled side accepted.
        min: usize,
    },
    /// Focal lengths not positive or values not finite, or a depth scale not positive.
    #[error("unusable camera model: {0}")]
    Camera(String),
    /// The output slice is shorter than the label image.
    #[error("output buffer holds {len} labels, the {width}x{height} label image needs {needed}")]
    OutputTooSmall {
        /// Label image width.
        width: usize,
        /// Label image height.
        height: usize,
        /// `width * height`.
        needed: usize,
        /// Labels the buffer holds.
        len: usize,
    },
    /// [`Segmenter::segment_preprocessed`] was called before any frame was preprocessed.
    #[error("no frame has been preprocessed")]
    NotPreprocessed,
}

/// What one segmentation produced.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SegmentStats {
    /// Distinct segments; labels are `1..=segment_count`.
    pub segment_count: u32,
    /// Label image width, pixels.
    pub width: u32,
    /// Label image height, pixels.
    pub height: u32,
    /// Pixels with depth classified as edge (before border assignment).
    pub edge_px: u32,
    /// Connected components before the size filter and the merge.
    pub components: u32,
    /// Segment pairs joined by the merge step.
    pub merges: u32,
    /// Pixels with measured depth left without a segment (unreachable or isolated).
    pub unlabelled_px: u32,
    /// Segments beyond the `u16` label range, left unlabelled (0 in practice).
    pub overflow_segments: u32,
}

/// Wall-clock time of each step of the last frame, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Block subsampling and depth range check.
    pub subsample_ms: f64,
    /// Hole filling.
    pub inpaint_ms: f64,
    /// Back-projection to 3D points.
    pub back_project_ms: f64,
    /// Cross-product normals and their smoothing.
    pub normals_ms: f64,
    /// Edge map (Eq. 1-3).
    pub edges_ms: f64,
    /// Connected components and the size filter.
    pub components_ms: f64,
    /// Assignment of the border pixels.
    pub assign_ms: f64,
    /// Merge of convex/coplanar neighbours.
    pub merge_ms: f64,
    /// Compaction and output.
    pub output_ms: f64,
}

/// Milliseconds since `*t`, and moves `*t` to now.
fn lap(t: &mut std::time::Instant) -> f64 {
    let now = std::time::Instant::now();
    let ms = (now - *t).as_secs_f64() * 1e3;
    *t = now;
    ms
}

const VALID: u8 = 1; // has depth (measured or inpainted)
const MEASURED: u8 = 2; // depth measured (not inpainted)
const EDGE: u8 = 8; // edge pixel (Eq. 1)
const QUEUED: u8 = 16; // in the border assignment ring

/// The 8 directions (vertical, horizontal, diagonal) of the edge terms.
const DIRS: [(isize, isize); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (-1, -1),
    (1, -1),
    (-1, 1),
];

/// The geometric segmenter (Schnaubelt et al. III-B.1, after Uckermann et al.) with all its
/// per-frame buffers.
///
/// ```
/// use segmentation::{DepthImage, Intrinsics, SegmentationConfig, Segmenter};
/// let mut seg = Segmenter::new(SegmentationConfig::default()).unwrap();
/// // A fronto-parallel wall at 1 m: one segment.
/// let depth = vec![1000u16; 64 * 48];
/// let img = DepthImage {
///     depth: &depth,
///     width: 64,
///     height: 48,
///     depth_scale_m: 0.001,
///     intrinsics: Intrinsics { fx: 52.5, fy: 52.5, cx: 31.5, cy: 23.5 },
/// };
/// let mut labels = vec![0u16; 32 * 24];
/// let stats = seg.segment(&img, &mut labels).unwrap();
/// assert_eq!(stats.segment_count, 1);
/// assert!(labels.iter().all(|&l| l == 1));
/// ```
#[derive(Debug)]
pub struct Segmenter {
    cfg: SegmentationConfig,
    /// Full-resolution size of the last frame.
    full: (usize, usize),
    w: usize,
    h: usize,
    /// Focal length of the subsampled image (mean of fx', fy').
    f: f32,
    intrinsics: Intrinsics,
    preprocessed: bool,
    kx: Vec<f32>,
    ky: Vec<f32>,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    nx: Vec<f32>,
    ny: Vec<f32>,
    nz: Vec<f32>,
    /// 1.0 where the pixel has depth and a normal, else 0.0 (multiplies the edge terms).
    mask: Vec<f32>,
    flags: Vec<u8>,
    tmp: [Vec<f32>; 3],
    pair_tmp: [Vec<f32>; 4],
    sum_d: Vec<f32>,
    sum_c: Vec<f32>,
    count: Vec<f32>,
    col_last: Vec<u32>,
    labels: Vec<u32>,
    parent: Vec<u32>,
    sizes: Vec<u32>,
    remap: Vec<u32>,
    ring: Vec<u32>,
    next_ring: Vec<u32>,
    pending: Vec<(u32, u32)>,
    pairs: Vec<u64>,
    adjacent: Vec<u64>,
    /// Per segment: point count and the sums of x, y, z, xx, xy, xz, yy, yz, zz.
    moments: Vec<[f64; 10]>,
    times: StageTimes,
}

impl Segmenter {
    /// A segmenter with validated parameters; buffers are sized by the first frame.
    pub fn new(cfg: SegmentationConfig) -> Result<Self, crate::InvalidParameter> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            full: (0, 0),
            w: 0,
            h: 0,
            f: 1.0,
            intrinsics: Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
            },
            preprocessed: false,
            kx: Vec::new(),
            ky: Vec::new(),
            x: Vec::new(),
            y: Vec::new(),
            z: Vec::new(),
            nx: Vec::new(),
            ny: Vec::new(),
            nz: Vec::new(),
            mask: Vec::new(),
            flags: Vec::new(),
            tmp: [Vec::new(), Vec::new(), Vec::new()],
            pair_tmp: [Vec::new(), Vec::new(), Vec::new(), Vec::new()],
            sum_d: Vec::new(),
            sum_c: Vec::new(),
            count: Vec::new(),
            col_last: Vec::new(),
            labels: Vec::new(),
            parent: Vec::new(),
            sizes: Vec::new(),
            remap: Vec::new(),
            ring: Vec::new(),
            next_ring: Vec::new(),
            pending: Vec::new(),
            pairs: Vec::new(),
            adjacent: Vec::new(),
            moments: Vec::new(),
            times: StageTimes::default(),
        })
    }

    /// Time per step of the last frame.
    pub fn stage_times(&self) -> &StageTimes {
        &self.times
    }

    /// The parameters.
    pub fn config(&self) -> &SegmentationConfig {
        &self.cfg
    }

    /// Size of the label image of a `width x height` depth image.
    pub fn label_size(&self, width: usize, height: usize) -> (usize, usize) {
        let s = self.cfg.subsample as usize;
        (width / s, height / s)
    }

    /// Intrinsics of the label image of the last preprocessed frame.
    pub fn label_intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    /// The 3D points of the last preprocessed frame (subsampled, inpainted), camera frame,
    /// metres, as `(x, y, z)` planes of `width * height` (label image size); `z = 0` where
    /// there is no depth.
    pub fn points(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.x, &self.y, &self.z)
    }

    /// The edge map of the last segmentation (label image size): 2 = edge (Eq. 1), 1 = not
    /// an edge, 0 = no depth; for looking at results.
    pub fn edge_image(&self, out: &mut [u16]) {
        for (o, &f) in out.iter_mut().zip(&self.flags) {
            *o = if f & VALID == 0 {
                0
            } else if f & EDGE != 0 {
                2
            } else {
                1
            };
        }
    }

    /// Preprocesses and segments `img`, writing the `width / s x height / s` label image
    /// into the start of `out` (0 = no segment; labels `1..=segment_count`).
    pub fn segment(
        &mut self,
        img: &DepthImage<'_>,
        out: &mut [u16],
    ) -> Result<SegmentStats, SegmentError> {
        self.preprocess(img)?;
        self.segment_preprocessed(out)
    }

    /// Preprocessing: subsampling, inpainting, back-projection, normals.
    pub fn preprocess(&mut self, img: &DepthImage<'_>) -> Result<(), SegmentError> {
        self.preprocessed = false;
        let expected = img.width * img.height;
        if img.depth.len() != expected {
            return Err(SegmentError::DepthSize {
                width: img.width,
                height: img.height,
                expected,
                len: img.depth.len(),
            });
        }
        if !img.intrinsics.is_usable() {
            return Err(SegmentError::Camera(format!("{:?}", img.intrinsics)));
        }
        if !(img.depth_scale_m.is_finite() && img.depth_scale_m > 0.0) {
            return Err(SegmentError::Camera(format!(
                "depth scale {} m per unit",
                img.depth_scale_m
            )));
        }
        let (w, h) = self.label_size(img.width, img.height);
        let min = 4;
        if w < min || h < min {
            return Err(SegmentError::TooSmall {
                width: img.width,
                height: img.height,
                subsample: self.cfg.subsample,
                min,
            });
        }
        self.resize(img.width, img.height, w, h);
        self.intrinsics = img.intrinsics.subsampled(self.cfg.subsample);
        let k = self.intrinsics;
        self.f = (0.5 * (k.fx + k.fy)) as f32;
        for (u, kx) in self.kx.iter_mut().enumerate() {
            *kx = ((u as f64 - k.cx) / k.fx) as f32;
        }
        for (v, ky) in self.ky.iter_mut().enumerate() {
            *ky = ((v as f64 - k.cy) / k.fy) as f32;
        }
        let mut t = std::time::Instant::now();
        self.subsample(img);
        self.times.subsample_ms = lap(&mut t);
        if self.cfg.inpaint == InpaintMethod::Lines {
            self.inpaint_rows();
            self.inpaint_columns();
        }
        self.times.inpaint_ms = lap(&mut t);
        self.back_project();
        self.times.back_project_ms = lap(&mut t);
        self.normals();
        if self.cfg.normal_smooth_px > 0 {
            self.smooth_normals();
        }
        self.times.normals_ms = lap(&mut t);
        self.preprocessed = true;
        Ok(())
    }

    fn resize(&mut self, full_w: usize, full_h: usize, w: usize, h: usize) {
        self.full = (full_w, full_h);
        if (w, h) == (self.w, self.h) {
            return;
        }
        self.w = w;
        self.h = h;
        let n = w * h;
        self.kx.resize(w, 0.0);
        self.ky.resize(h, 0.0);
        self.col_last.resize(w, 0);
        for v in [
            &mut self.x,
            &mut self.y,
            &mut self.z,
            &mut self.nx,
            &mut self.ny,
            &mut self.nz,
            &mut self.mask,
            &mut self.sum_d,
            &mut self.sum_c,
            &mut self.count,
        ] {
            v.resize(n, 0.0);
        }
        for t in &mut self.tmp {
            t.resize(n, 0.0);
        }
        for t in &mut self.pair_tmp {
            t.resize(w, 0.0);
        }
        self.flags.resize(n, 0);
        self.labels.resize(n, 0);
        self.parent.resize(n + 1, 0);
        self.sizes.resize(n + 1, 0);
        self.remap.resize(n + 1, 0);
        self.ring.reserve(n.saturating_sub(self.ring.len()));
        self.next_ring
            .reserve(n.saturating_sub(self.next_ring.len()));
        self.pending.reserve(n.saturating_sub(self.pending.len()));
        self.pairs.reserve((2 * n).saturating_sub(self.pairs.len()));
        self.adjacent
            .reserve((2 * n).saturating_sub(self.adjacent.len()));
        // Every segment holds a component of at least min_segment_px pixels.
        let max_segments = n / self.cfg.min_segment_px as usize + 2;
        self.moments
            .reserve(max_segments.saturating_sub(self.moments.len()));
    }

    /// Block reduction to `w x h`; sets `z` (metres, 0 = missing) and the flags.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn subsample(&mut self, img: &DepthImage<'_>) {
        let s = self.cfg.subsample as usize;
        let scale = img.depth_scale_m;
        let lo = ((self.cfg.min_depth_m / scale).ceil() as u32).clamp(1, 65_535) as u16;
        let hi = ((self.cfg.max_depth_m / scale).floor() as u32).min(65_535) as u16;
        // A range narrower than one depth unit holds no depth (lo = hi = 0 accepts only 0,
        // which means "missing" anyway).
        let (lo, hi) = if hi < lo { (0, 0) } else { (lo, hi) };
        let fw = img.width;
        let median = self.cfg.subsample_method == SubsampleMethod::Median;
        let w = self.w;
        if s == 2 {
            subsample_2x2(self, img.depth, fw, lo, hi, scale, median);
            return;
        }
        for v in 0..self.h {
            let zrow = &mut self.z[v * w..(v + 1) * w];
            let frow = &mut self.flags[v * w..(v + 1) * w];
            for (u, (z, fl)) in zrow.iter_mut().zip(frow.iter_mut()).enumerate() {
                let mut vals = [0u16; 16];
                let mut n = 0;
                for dv in 0..s {
                    let row = &img.depth[(v * s + dv) * fw + u * s..][..s];
                    for &d in row {
                        if d >= lo && d <= hi {
                            vals[n] = d;
                            n += 1;
                        }
                    }
                }
                let d = if n == 0 {
                    0
                } else if median {
                    let vals = &mut vals[..n];
                    vals.sort_unstable();
                    vals[(n - 1) / 2]
                } else {
                    vals[0]
                };
                *z = f32::from(d) * scale;
                *fl = if d == 0 { 0 } else { VALID | MEASURED };
            }
        }
    }

    /// Largest depth difference of two points `k` pixels apart on one continuous surface.
    #[inline]
    fn continuity(&self, z: f32, k: f32) -> f32 {
        self.cfg.continuity_factor * k * z / self.f
    }

    /// Fills the gap between valid `a` and `b` (indices `step` apart per pixel).
    fn fill_gap(z: &mut [f32], flags: &mut [u8], a: usize, b: usize, step: usize, tol: f32) {
        let (za, zb) = (z[a], z[b]);
        let len = (b - a) / step;
        let linear = (za - zb).abs() <= tol * za.min(zb) * len as f32;
        let far = za.max(zb);
        for k in 1..len {
            let i = a + k * step;
            z[i] = if linear {
                za + (zb - za) * (k as f32 / len as f32)
            } else {
                far
            };
            flags[i] |= VALID;
        }
    }

    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn inpaint_rows(&mut self) {
        let max = self.cfg.inpaint_max_hole_px as usize;
        let tol = self.cfg.continuity_factor / self.f;
        for v in 0..self.h {
            let row = v * self.w;
            let mut last: Option<usize> = None;
            for u in 0..self.w {
                let i = row + u;
                if self.flags[i] & VALID != 0 {
                    if let Some(a) = last
                        && i - a > 1
                        && i - a - 1 <= max
                    {
                        Self::fill_gap(&mut self.z, &mut self.flags, a, i, 1, tol);
                    }
                    last = Some(i);
                }
            }
        }
    }

    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn inpaint_columns(&mut self) {
        let max = self.cfg.inpaint_max_hole_px as usize;
        let tol = self.cfg.continuity_factor / self.f;
        let w = self.w;
        const NONE: u32 = u32::MAX;
        self.col_last.fill(NONE);
        for v in 0..self.h {
            for u in 0..w {
                let i = v * w + u;
                if self.flags[i] & VALID == 0 {
                    continue;
                }
                let last = self.col_last[u];
                if last != NONE {
                    let gap = v - last as usize - 1;
                    if gap > 0 && gap <= max {
                        let a = last as usize * w + u;
                        Self::fill_gap(&mut self.z, &mut self.flags, a, i, w, tol);
                    }
                }
                self.col_last[u] = v as u32;
            }
        }
    }

    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn back_project(&mut self) {
        let w = self.w;
        for v in 0..self.h {
            let ky = self.ky[v];
            let r = v * w..(v + 1) * w;
            let z = &self.z[r.clone()];
            let x = &mut self.x[r.clone()];
            let y = &mut self.y[r];
            for (((x, y), &z), &kx) in x.iter_mut().zip(y.iter_mut()).zip(z).zip(&self.kx) {
                *x = kx * z;
                *y = ky * z;
            }
        }
    }

    #[inline]
    fn point(&self, i: usize) -> [f32; 3] {
        [self.x[i], self.y[i], self.z[i]]
    }

    /// Cross-product normals: `n = t_v x t_u` with `t_u = P[u+k] - P[u-k]` and
    /// `t_v = P[v+k] - P[v-k]` (one-sided where a side is missing or not continuous),
    /// oriented towards the camera; `mask` = 1 where a normal exists.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn normals(&mut self) {
        let (w, h) = (self.w, self.h);
        let k = self.cfg.normal_step_px as usize;
        let tol = self.cfg.continuity_factor * k as f32 / self.f;
        if w > 2 * k {
            normals_interior(self, k, tol);
        }
        for v in 0..h {
            for u in (0..k.min(w)).chain(w.saturating_sub(k).max(k.min(w))..w) {
                self.normal_scalar(u, v, k, tol);
            }
        }
    }

    /// The normal of one pixel, with all bounds checks (image border columns).
    fn normal_scalar(&mut self, u: usize, v: usize, k: usize, tol: f32) {
        let (w, h) = (self.w, self.h);
        let i = v * w + u;
        self.nx[i] = 0.0;
        self.ny[i] = 0.0;
        self.nz[i] = 0.0;
        self.mask[i] = 0.0;
        let zp = self.z[i];
        if zp <= 0.0 {
            return;
        }
        let p = self.point(i);
        let side = |j: Option<usize>| match j {
            Some(j) if self.z[j] > 0.0 && (self.z[j] - zp).abs() <= tol * zp => self.point(j),
            _ => p,
        };
        let sub = |a: [f32; 3], b: [f32; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let tu = sub(
            side((u + k < w).then(|| i + k)),
            side((u >= k).then(|| i - k)),
        );
        let tv = sub(
            side((v + k < h).then(|| i + k * w)),
            side((v >= k).then(|| i - k * w)),
        );
        if let Some(n) = oriented_normal(tv, tu, p).filter(|n| n[2] != 0.0) {
            self.nx[i] = n[0];
            self.ny[i] = n[1];
            self.nz[i] = n[2];
            self.mask[i] = 1.0;
        }
    }

    /// Box filter of radius `r` over the unit normals (pixels without a normal hold the zero
    /// vector and so do not count), renormalised; separable, row-wise adds.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn smooth_normals(&mut self) {
        smooth_normals(self);
    }

    /// Runs the segmentation on the last preprocessed frame.
    pub fn segment_preprocessed(&mut self, out: &mut [u16]) -> Result<SegmentStats, SegmentError> {
        if !self.preprocessed {
            return Err(SegmentError::NotPreprocessed);
        }
        let n = self.w * self.h;
        if out.len() < n {
            return Err(SegmentError::OutputTooSmall {
                width: self.w,
                height: self.h,
                needed: n,
                len: out.len(),
            });
        }
        let mut stats = SegmentStats {
            width: self.w as u32,
            height: self.h as u32,
            ..SegmentStats::default()
        };
        let mut t = std::time::Instant::now();
        stats.edge_px = self.edge_map();
        self.times.edges_ms = lap(&mut t);
        stats.components = self.components();
        self.times.components_ms = lap(&mut t);
        self.assign_border();
        self.times.assign_ms = lap(&mut t);
        if self.cfg.merge.enabled {
            stats.merges = self.merge();
        }
        self.times.merge_ms = lap(&mut t);
        self.finish(&mut out[..n], &mut stats);
        if self.cfg.merge.enabled && self.cfg.merge.across_occluders {
            let merged = self.merge_across_occluders(&mut out[..n]);
            if merged > 0 {
                stats.merges += merged;
                stats.unlabelled_px = 0;
                stats.overflow_segments = 0;
                self.labels[..n]
                    .iter_mut()
                    .zip(&out[..n])
                    .for_each(|(l, &o)| *l = u32::from(o));
                self.finish(&mut out[..n], &mut stats);
            }
        }
        self.times.output_ms = lap(&mut t);
        Ok(stats)
    }

    /// The edge map, Eq. 1-3; sets the EDGE flag, returns the number of edge pixels.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn edge_map(&mut self) -> u32 {
        edge_terms(self);
        let mut edges = 0;
        classify_edges(self, &mut edges);
        edges
    }

    fn find(parent: &mut [u32], mut a: u32) -> u32 {
        while parent[a as usize] != a {
            let p = parent[a as usize];
            parent[a as usize] = parent[p as usize];
            a = p;
        }
        a
    }

    fn union(parent: &mut [u32], a: u32, b: u32) -> u32 {
        let (ra, rb) = (Self::find(parent, a), Self::find(parent, b));
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
        lo
    }

    /// 4-connected components of the non-edge pixels; components below the minimum size
    /// are unlabelled (returned to the border). Returns the number of components.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn components(&mut self) -> u32 {
        let (w, h) = (self.w, self.h);
        let mut next = 1u32;
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let fl = self.flags[i];
                if fl & VALID == 0 || fl & EDGE != 0 {
                    self.labels[i] = 0;
                    continue;
                }
                let l = if u > 0 { self.labels[i - 1] } else { 0 };
                let t = if v > 0 { self.labels[i - w] } else { 0 };
                self.labels[i] = match (l, t) {
                    (0, 0) => {
                        self.parent[next as usize] = next;
                        next += 1;
                        next - 1
                    }
                    (a, 0) | (0, a) => a,
                    (a, b) if a == b => a,
                    (a, b) => Self::union(&mut self.parent, a, b),
                };
            }
        }
        self.sizes[..next as usize].fill(0);
        for i in 0..w * h {
            let l = self.labels[i];
            if l != 0 {
                let r = Self::find(&mut self.parent, l);
                self.labels[i] = r;
                self.sizes[r as usize] += 1;
            }
        }
        let min = self.cfg.min_segment_px;
        let mut count = 0;
        for r in 1..next as usize {
            if self.parent[r] == r as u32 && self.sizes[r] > 0 {
                count += 1;
            }
        }
        for l in &mut self.labels[..w * h] {
            if *l != 0 && self.sizes[*l as usize] < min {
                *l = 0;
            }
        }
        count
    }

    /// Assigns every unlabelled pixel with depth (edges, small components) to the adjacent
    /// segment with the nearest 3D point, ring by ring outwards from the segments: a ring
    /// reads only labels of earlier rings, so the result does not depend on scan order.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn assign_border(&mut self) {
        let (w, h) = (self.w, self.h);
        self.ring.clear();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if self.labels[i] != 0 || self.flags[i] & VALID == 0 {
                    continue;
                }
                let mut any = false;
                for_neighbours8(w, h, u, v, |q| any |= self.labels[q] != 0);
                if any {
                    self.flags[i] |= QUEUED;
                    self.ring.push(i as u32);
                }
            }
        }
        while !self.ring.is_empty() {
            self.pending.clear();
            for k in 0..self.ring.len() {
                let i = self.ring[k] as usize;
                self.flags[i] &= !QUEUED;
                if let Some(l) = self.nearest_label(i) {
                    self.pending.push((i as u32, l));
                }
            }
            for &(i, l) in &self.pending {
                self.labels[i as usize] = l;
            }
            self.next_ring.clear();
            let Segmenter {
                pending,
                next_ring,
                flags,
                labels,
                ..
            } = self;
            for &(i, _) in pending.iter() {
                let i = i as usize;
                for_neighbours8(w, h, i % w, i / w, |q| {
                    let fl = flags[q];
                    if labels[q] == 0 && fl & VALID != 0 && fl & QUEUED == 0 {
                        flags[q] |= QUEUED;
                        next_ring.push(q as u32);
                    }
                });
            }
            std::mem::swap(&mut self.ring, &mut self.next_ring);
        }
    }

    /// The label of the 8-neighbour nearest to pixel `i` in 3D, if one is within the
    /// continuity distance.
    fn nearest_label(&self, i: usize) -> Option<u32> {
        let w = self.w;
        let p = self.point(i);
        let cap = self.continuity(p[2], std::f32::consts::SQRT_2);
        let mut best = (cap * cap, 0u32);
        for_neighbours8(w, self.h, i % w, i / w, |q| {
            let l = self.labels[q];
            if l != 0 {
                let d = dist2(p, self.point(q));
                if d <= best.0 {
                    best = (d, l);
                }
            }
        });
        (best.1 != 0).then_some(best.1)
    }

    /// Merges adjacent segments whose shared boundary is mostly continuous and convex or
    /// coplanar (see the README); returns the number of merges. Labels afterwards are the
    /// union-find roots.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn merge(&mut self) -> u32 {
        let (w, h) = (self.w, self.h);
        let m = self.cfg.merge.clone();
        let k = m.offset_px as usize;
        self.pairs.clear();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let a = self.labels[i];
                if a == 0 {
                    continue;
                }
                // Right (step 1) and down (step w) neighbours.
                for (step, inside) in [(1usize, u + 1 < w), (w, v + 1 < h)] {
                    if !inside {
                        continue;
                    }
                    let j = i + step;
                    let b = self.labels[j];
                    if b == 0 || b == a {
                        continue;
                    }
                    let good = self.boundary_pair_is_convex(i, j, step, k, a, b);
                    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                    self.pairs
                        .push((u64::from(lo) << 33) | (u64::from(hi) << 1) | u64::from(good));
                }
            }
        }
        self.pairs.sort_unstable();
        // Labels are union-find roots of `components` (self-parented); reuse `parent`.
        let mut merges = 0;
        let mut s = 0;
        while s < self.pairs.len() {
            let key = self.pairs[s] >> 1;
            let mut e = s;
            let mut good = 0u32;
            while e < self.pairs.len() && self.pairs[e] >> 1 == key {
                good += (self.pairs[e] & 1) as u32;
                e += 1;
            }
            let total = (e - s) as u32;
            tracing::trace!(
                a = key >> 32,
                b = key & 0xFFFF_FFFF,
                total,
                good,
                "merge candidate"
            );
            if total >= m.min_boundary_px && good as f32 >= m.min_convex_fraction * total as f32 {
                let a = (key >> 32) as u32;
                let b = (key & 0xFFFF_FFFF) as u32;
                if Self::find(&mut self.parent, a) != Self::find(&mut self.parent, b) {
                    Self::union(&mut self.parent, a, b);
                    merges += 1;
                }
            }
            s = e;
        }
        if merges > 0 {
            for l in &mut self.labels[..w * h] {
                if *l != 0 {
                    *l = Self::find(&mut self.parent, *l);
                }
            }
        }
        merges
    }

    /// Pixel `i` (segment `a`) and its neighbour `j = i + step` (segment `b`): continuous
    /// in depth, and the normals `offset` pixels inside each segment form a convex or
    /// coplanar pair.
    fn boundary_pair_is_convex(
        &self,
        i: usize,
        j: usize,
        step: usize,
        offset: usize,
        a: u32,
        b: u32,
    ) -> bool {
        let p = self.point(i);
        let cap = self.continuity(p[2], 1.0);
        if dist2(p, self.point(j)) > cap * cap {
            return false;
        }
        let n = self.w * self.h;
        // Move `offset` pixels away from the boundary on each side, staying in the segment
        // (for a horizontal step, stay in the row).
        let inward = |start: usize, forward: bool, label: u32| {
            let mut at = start;
            for _ in 0..offset {
                let next = if forward {
                    at.checked_add(step).filter(|&q| q < n)
                } else {
                    at.checked_sub(step)
                };
                let Some(q) = next else { break };
                if step == 1 && q / self.w != start / self.w {
                    break;
                }
                if self.labels[q] != label || self.mask[q] == 0.0 {
                    break;
                }
                at = q;
            }
            at
        };
        let pa = inward(i, false, a);
        let qb = inward(j, true, b);
        if self.mask[pa] == 0.0 || self.mask[qb] == 0.0 {
            return false;
        }
        let (pp, qq) = (self.point(pa), self.point(qb));
        let np = [self.nx[pa], self.ny[pa], self.nz[pa]];
        let nq = [self.nx[qb], self.ny[qb], self.nz[qb]];
        let d = [qq[0] - pp[0], qq[1] - pp[1], qq[2] - pp[2]];
        let dn = (nq[0] - np[0]) * d[0] + (nq[1] - np[1]) * d[1] + (nq[2] - np[2]) * d[2];
        let dot = np[0] * nq[0] + np[1] * nq[1] + np[2] * nq[2];
        !(dn < 0.0 && 1.0 - dot > self.cfg.merge.coplanar_tolerance)
    }

    /// Merges segments that are planar, lie on one plane and are both occluded by the
    /// same segment (a nearer segment borders each with a depth jump). `out` holds compact
    /// labels `1..=K`; merged ones are rewritten to one of them (not compact). Returns the
    /// number of merges.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn merge_across_occluders(&mut self, out: &mut [u16]) -> u32 {
        let (w, h) = (self.w, self.h);
        let k = out.iter().copied().max().unwrap_or(0) as usize;
        if k < 3 {
            return 0;
        }
        // (occluder, occluded) pairs along depth jumps between 4-neighbours, and the pairs
        // of segments that touch without a jump.
        self.pairs.clear();
        self.adjacent.clear();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let a = out[i];
                if a == 0 {
                    continue;
                }
                for (j, inside) in [(i + 1, u + 1 < w), (i + w, v + 1 < h)] {
                    if !inside {
                        continue;
                    }
                    let b = out[j];
                    if b == 0 || b == a {
                        continue;
                    }
                    let (zi, zj) = (self.z[i], self.z[j]);
                    let near = zi.min(zj);
                    if (zi - zj).abs() <= self.continuity(near, 1.0) {
                        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                        self.adjacent.push((u64::from(lo) << 32) | u64::from(hi));
                        continue;
                    }
                    let (occluder, occluded) = if zi < zj { (a, b) } else { (b, a) };
                    self.pairs
                        .push((u64::from(occluder) << 32) | u64::from(occluded));
                }
            }
        }
        self.pairs.sort_unstable();
        self.pairs.dedup();
        self.adjacent.sort_unstable();
        self.adjacent.dedup();
        // Only an occluder with two or more occluded segments makes a candidate pair.
        let candidates = self.pairs.windows(2).any(|p| p[0] >> 32 == p[1] >> 32);
        if !candidates {
            return 0;
        }
        self.moments.clear();
        self.moments.resize(k + 1, [0.0; 10]);
        for (i, &l) in out.iter().enumerate() {
            if l != 0 {
                let (x, y, z) = (
                    f64::from(self.x[i]),
                    f64::from(self.y[i]),
                    f64::from(self.z[i]),
                );
                let m = &mut self.moments[l as usize];
                for (acc, v) in
                    m.iter_mut()
                        .zip([1.0, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z])
                {
                    *acc += v;
                }
            }
        }
        for l in 0..=k {
            self.parent[l] = l as u32;
        }
        let mut merges = 0;
        let mut s = 0;
        while s < self.pairs.len() {
            let occluder = self.pairs[s] >> 32;
            let mut e = s;
            while e < self.pairs.len() && self.pairs[e] >> 32 == occluder {
                e += 1;
            }
            for x in s..e {
                for y in x + 1..e {
                    let a = (self.pairs[x] & 0xFFFF_FFFF) as u32;
                    let b = (self.pairs[y] & 0xFFFF_FFFF) as u32;
                    if Self::find(&mut self.parent, a) == Self::find(&mut self.parent, b) {
                        continue;
                    }
                    // Segments that touch were judged by the adjacency merge already.
                    let key = (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
                    if self.adjacent.binary_search(&key).is_ok() {
                        continue;
                    }
                    if self.one_plane(a as usize, b as usize) {
                        tracing::trace!(a, b, occluder, "merged across the occluder");
                        Self::union(&mut self.parent, a, b);
                        merges += 1;
                    }
                }
            }
            s = e;
        }
        if merges > 0 {
            for l in out.iter_mut() {
                if *l != 0 {
                    *l = Self::find(&mut self.parent, u32::from(*l)) as u16;
                }
            }
        }
        merges
    }

    /// Whether segments `a` and `b` are planar and lie on one plane (see
    /// [`MergeConfig`](crate::MergeConfig)).
    fn one_plane(&self, a: usize, b: usize) -> bool {
        let m = &self.cfg.merge;
        let min_points = f64::from(self.cfg.min_segment_px);
        let (ma, mb) = (self.moments[a], self.moments[b]);
        if ma[0] < min_points || mb[0] < min_points {
            return false;
        }
        let mut mu = ma;
        for (u, v) in mu.iter_mut().zip(mb) {
            *u += v;
        }
        let (Some((na, ra)), Some((nb, rb)), Some((_, ru))) =
            (plane_fit(&ma), plane_fit(&mb), plane_fit(&mu))
        else {
            return false;
        };
        let limit = f64::from(m.plane_rms_m);
        let cos = (na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2]).abs();
        ra <= limit
            && rb <= limit
            && cos >= f64::from(m.plane_angle_deg).to_radians().cos()
            && ru <= ra.max(rb) + f64::from(m.plane_rms_growth_m)
    }

    /// Compacts the labels to `1..=K` in raster order and writes them; pixels without
    /// measured depth get 0.
    #[inline(never)] // one call per frame; keeps the steps apart in profiles
    fn finish(&mut self, out: &mut [u16], stats: &mut SegmentStats) {
        let n = self.w * self.h;
        self.remap[..=n].fill(0);
        let mut next = 1u32;
        for ((o, &fl), &l) in out[..n].iter_mut().zip(&self.flags).zip(&self.labels) {
            *o = 0;
            if fl & MEASURED == 0 {
                continue;
            }
            if l == 0 {
                stats.unlabelled_px += 1;
                continue;
            }
            let id = &mut self.remap[l as usize];
            if *id == 0 {
                if next > u32::from(u16::MAX) {
                    *id = u32::MAX;
                    stats.overflow_segments += 1;
                } else {
                    *id = next;
                    next += 1;
                }
            }
            if *id != u32::MAX {
                *o = *id as u16;
            }
        }
        stats.segment_count = next - 1;
    }
}

/// The least-squares plane of the points with moments `m` (count, sums of x, y, z, xx, xy,
/// xz, yy, yz, zz): `(unit normal, RMS distance of the points to it)`; `None` when
/// degenerate. The normal is the eigenvector of the smallest eigenvalue of the covariance
/// (closed-form eigenvalues of a symmetric 3x3 matrix).
fn plane_fit(m: &[f64; 10]) -> Option<([f64; 3], f64)> {
    let n = m[0];
    if n < 3.0 {
        return None;
    }
    let c = [m[1] / n, m[2] / n, m[3] / n];
    let cov = [
        [
            m[4] / n - c[0] * c[0],
            m[5] / n - c[0] * c[1],
            m[6] / n - c[0] * c[2],
        ],
        [0.0, m[7] / n - c[1] * c[1], m[8] / n - c[1] * c[2]],
        [0.0, 0.0, m[9] / n - c[2] * c[2]],
    ];
    let (a, b, cc) = (cov[0][0], cov[1][1], cov[2][2]);
    let (d, e, f) = (cov[0][1], cov[0][2], cov[1][2]);
    let q = (a + b + cc) / 3.0;
    let p1 = d * d + e * e + f * f;
    let p2 = (a - q).powi(2) + (b - q).powi(2) + (cc - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if p.is_nan() || p <= 1e-15 {
        return None;
    }
    let bm = [
        [(a - q) / p, d / p, e / p],
        [d / p, (b - q) / p, f / p],
        [e / p, f / p, (cc - q) / p],
    ];
    let det = bm[0][0] * (bm[1][1] * bm[2][2] - bm[1][2] * bm[2][1])
        - bm[0][1] * (bm[1][0] * bm[2][2] - bm[1][2] * bm[2][0])
        + bm[0][2] * (bm[1][0] * bm[2][1] - bm[1][1] * bm[2][0]);
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    // Smallest eigenvalue.
    let lambda = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    // Its eigenvector: the largest cross product of two rows of (cov - lambda I).
    let r = [[a - lambda, d, e], [d, b - lambda, f], [e, f, cc - lambda]];
    let cross = |u: [f64; 3], v: [f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let mut best = [0.0; 3];
    let mut best_len = 0.0;
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let v = cross(r[i], r[j]);
        let len = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
        if len > best_len {
            best = v;
            best_len = len;
        }
    }
    if best_len.is_nan() || best_len <= 0.0 {
        return None;
    }
    let inv = 1.0 / best_len.sqrt();
    Some((
        [best[0] * inv, best[1] * inv, best[2] * inv],
        lambda.max(0.0).sqrt(),
    ))
}

/// Calls `f(q)` for each 8-neighbour `q` (an index) of pixel `(u, v)` of a `w x h` image.
#[inline(always)]
fn for_neighbours8(w: usize, h: usize, u: usize, v: usize, mut f: impl FnMut(usize)) {
    let i = v * w + u;
    if u > 0 && v > 0 && u + 1 < w && v + 1 < h {
        for q in [
            i + 1,
            i - 1,
            i + w,
            i - w,
            i + w + 1,
            i - w - 1,
            i - w + 1,
            i + w - 1,
        ] {
            f(q);
        }
    } else {
        for (du, dv) in DIRS {
            if let (Some(uq), Some(vq)) = (u.checked_add_signed(du), v.checked_add_signed(dv))
                && uq < w
                && vq < h
            {
                f(vq * w + uq);
            }
        }
    }
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

multiversion! {
    /// [`Segmenter::subsample`] for `s = 2`, row by row.
    #[allow(clippy::too_many_arguments)]
    fn subsample_2x2(
        s: &mut Segmenter,
        depth: &[u16],
        fw: usize,
        lo: u16,
        hi: u16,
        scale: f32,
        median: bool,
    ) {
        let w = s.w;
        for v in 0..s.h {
            let zrow = &mut s.z[v * w..(v + 1) * w];
            let frow = &mut s.flags[v * w..(v + 1) * w];
            let r0 = &depth[2 * v * fw..][..2 * w];
            let r1 = &depth[(2 * v + 1) * fw..][..2 * w];
            if median {
                subsample_row_2x2::<true>(r0, r1, zrow, frow, lo, hi, scale);
            } else {
                subsample_row_2x2::<false>(r0, r1, zrow, frow, lo, hi, scale);
            }
        }
    }
}

/// 2x2 block reduction of one output row: the lower median (or the first) of the valid
/// depths among `r0[2u], r0[2u+1], r1[2u], r1[2u+1]`; branchless sorting network.
#[inline(always)]
fn subsample_row_2x2<const MEDIAN: bool>(
    r0: &[u16],
    r1: &[u16],
    z: &mut [f32],
    flags: &mut [u8],
    lo: u16,
    hi: u16,
    scale: f32,
) {
    let n = z.len();
    let (r0, r1, flags) = (&r0[..2 * n], &r1[..2 * n], &mut flags[..n]);
    for u in 0..n {
        // lo <= d <= hi in one unsigned compare (lo >= 1, so 0 is out of range).
        let m = |d: u16| {
            if d.wrapping_sub(lo) <= hi.wrapping_sub(lo) {
                d
            } else {
                u16::MAX
            }
        };
        let (a, b, c, d) = (
            m(r0[2 * u]),
            m(r0[2 * u + 1]),
            m(r1[2 * u]),
            m(r1[2 * u + 1]),
        );
        let valid = u16::from(a != u16::MAX)
            + u16::from(b != u16::MAX)
            + u16::from(c != u16::MAX)
            + u16::from(d != u16::MAX);
        let out = if MEDIAN {
            let (a, b) = (a.min(b), a.max(b));
            let (c, d) = (c.min(d), c.max(d));
            // Now a <= b and c <= d: the minimum is min(a, c), the two middle values are
            // max(a, c) and min(b, d), and the lower median is the smaller of those.
            let (a, c) = (a.min(c), a.max(c));
            let b = b.min(d);
            if valid <= 2 { a } else { b.min(c) }
        } else if a != u16::MAX {
            a
        } else if b != u16::MAX {
            b
        } else if c != u16::MAX {
            c
        } else {
            d
        };
        let out = if valid == 0 { 0 } else { out };
        z[u] = f32::from(out) * scale;
        flags[u] = if out == 0 { 0 } else { VALID | MEASURED };
    }
}

/// `tv x tu`, normalised and turned towards the camera (`n . p < 0`); `None` when
/// degenerate.
fn oriented_normal(tv: [f32; 3], tu: [f32; 3], p: [f32; 3]) -> Option<[f32; 3]> {
    let n = [
        tv[1] * tu[2] - tv[2] * tu[1],
        tv[2] * tu[0] - tv[0] * tu[2],
        tv[0] * tu[1] - tv[1] * tu[0],
    ];
    let len2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
    if len2.is_nan() || len2 <= 1e-18 {
        return None;
    }
    let mut inv = 1.0 / len2.sqrt();
    if n[0] * p[0] + n[1] * p[1] + n[2] * p[2] > 0.0 {
        inv = -inv;
    }
    Some([n[0] * inv, n[1] * inv, n[2] * inv])
}

multiversion! {
    /// The normals of the columns `k..w-k` (see [`Segmenter::normals`]): branchless, one
    /// row at a time, so that it vectorises.
    fn normals_interior(s: &mut Segmenter, k: usize, tol: f32) {
        let (w, h) = (s.w, s.h);
        let Segmenter {
            x,
            y,
            z,
            nx,
            ny,
            nz,
            mask,
            ..
        } = s;
        let n = w - 2 * k;
        for v in 0..h {
            let c = v * w + k;
            let (cu, has_up) = if v >= k { (c - k * w, true) } else { (c, false) };
            let (cd, has_down) = if v + k < h { (c + k * w, true) } else { (c, false) };
            // Every slice below has length n (bounds checks hoisted out of the loop).
            let (xc, yc, zc) = (&x[c..c + n], &y[c..c + n], &z[c..c + n]);
            let (xl, yl, zl) = (&x[c - k..c - k + n], &y[c - k..c - k + n], &z[c - k..c - k + n]);
            let (xr, yr, zr) = (&x[c + k..c + k + n], &y[c + k..c + k + n], &z[c + k..c + k + n]);
            let (xu, yu, zu) = (&x[cu..cu + n], &y[cu..cu + n], &z[cu..cu + n]);
            let (xd, yd, zd) = (&x[cd..cd + n], &y[cd..cd + n], &z[cd..cd + n]);
            let (onx, ony, onz, om) = (
                &mut nx[c..c + n],
                &mut ny[c..c + n],
                &mut nz[c..c + n],
                &mut mask[c..c + n],
            );
            for j in 0..n {
                let zp = zc[j];
                let t = tol * zp;
                let near = |zq: f32| zq > 0.0 && (zq - zp).abs() <= t;
                let okr = near(zr[j]);
                let okl = near(zl[j]);
                let oku = has_up && near(zu[j]);
                let okd = has_down && near(zd[j]);
                let sel = |ok: bool, a: f32, b: f32| if ok { a } else { b };
                let tux = sel(okr, xr[j], xc[j]) - sel(okl, xl[j], xc[j]);
                let tuy = sel(okr, yr[j], yc[j]) - sel(okl, yl[j], yc[j]);
                let tuz = sel(okr, zr[j], zp) - sel(okl, zl[j], zp);
                let tvx = sel(okd, xd[j], xc[j]) - sel(oku, xu[j], xc[j]);
                let tvy = sel(okd, yd[j], yc[j]) - sel(oku, yu[j], yc[j]);
                let tvz = sel(okd, zd[j], zp) - sel(oku, zu[j], zp);
                let n0 = tvy * tuz - tvz * tuy;
                let n1 = tvz * tux - tvx * tuz;
                let n2 = tvx * tuy - tvy * tux;
                let len2 = n0 * n0 + n1 * n1 + n2 * n2;
                // n_z != 0 is how the edge terms tell "has a normal" (see edge_terms).
                let ok = zp > 0.0 && len2 > 1e-18 && n2 != 0.0;
                let inv = 1.0 / len2.max(1e-30).sqrt();
                let inv = if n0 * xc[j] + n1 * yc[j] + n2 * zp > 0.0 { -inv } else { inv };
                let inv = if ok { inv } else { 0.0 };
                onx[j] = n0 * inv;
                ony[j] = n1 * inv;
                onz[j] = n2 * inv;
                om[j] = if ok { 1.0 } else { 0.0 };
            }
        }
    }
}

multiversion! {
    /// See [`Segmenter::smooth_normals`].
    fn smooth_normals(s: &mut Segmenter) {
        let (w, h) = (s.w, s.h);
        let r = s.cfg.normal_smooth_px as usize;
        let [tx, ty, tz] = &mut s.tmp;
        // Horizontal: t = sum of n over [u - r, u + r].
        for (src, dst) in [
            (&s.nx, &mut *tx),
            (&s.ny, &mut *ty),
            (&s.nz, &mut *tz),
        ] {
            for v in 0..h {
                let s = &src[v * w..(v + 1) * w];
                let d = &mut dst[v * w..(v + 1) * w];
                d.copy_from_slice(s);
                for o in 1..=r.min(w - 1) {
                    let n = w - o;
                    for (a, b) in d[..n].iter_mut().zip(&s[o..]) {
                        *a += *b;
                    }
                    for (a, b) in d[o..].iter_mut().zip(&s[..n]) {
                        *a += *b;
                    }
                }
            }
        }
        // Vertical: n = sum of t over [v - r, v + r], then, while the row is in cache,
        // renormalised where a normal was estimated (elsewhere, and where opposite normals
        // cancelled out, zero and no mask).
        for v in 0..h {
            let v0 = v.saturating_sub(r);
            let v1 = (v + r).min(h - 1);
            let row = v * w..(v + 1) * w;
            for (src, dst) in [
                (&*tx, &mut s.nx),
                (&*ty, &mut s.ny),
                (&*tz, &mut s.nz),
            ] {
                let d = &mut dst[row.clone()];
                d.copy_from_slice(&src[v0 * w..(v0 + 1) * w]);
                for vv in v0 + 1..=v1 {
                    add_row(d, &src[vv * w..(vv + 1) * w]);
                }
            }
            let (nx, ny, nz, mask) = (
                &mut s.nx[row.clone()],
                &mut s.ny[row.clone()],
                &mut s.nz[row.clone()],
                &mut s.mask[row],
            );
            for j in 0..w {
                let (x, y, z) = (nx[j], ny[j], nz[j]);
                let len2 = x * x + y * y + z * z;
                let ok = mask[j] > 0.0 && len2 > 1e-12 && z != 0.0;
                let inv = if ok { 1.0 / len2.max(1e-30).sqrt() } else { 0.0 };
                nx[j] = x * inv;
                ny[j] = y * inv;
                nz[j] = z * inv;
                mask[j] = if ok { 1.0 } else { 0.0 };
            }
        }
    }
}

multiversion! {
    /// Eq. 1 per pixel from the sums of [`edge_terms`]: edge where
    /// `phi_d + lambda * phi_c > tau` with `phi_d = sum_d / (count |p|)` and
    /// `phi_c = sum_c / (count lambda)` (`sum_c` carries `lambda`), i.e. where
    /// `sum_d + sum_c |p| > tau count |p|`; also where the pixel has no normal or no
    /// neighbour with one. Sets the EDGE flag and counts the edges into `edges`.
    fn classify_edges(s: &mut Segmenter, edges: &mut u32) {
        let n = s.w * s.h;
        let tau = s.cfg.tau;
        let (x, y, z) = (&s.x[..n], &s.y[..n], &s.z[..n]);
        let (sd, sc, cnt, mask) = (&s.sum_d[..n], &s.sum_c[..n], &s.count[..n], &s.mask[..n]);
        let flags = &mut s.flags[..n];
        let mut total = 0u32;
        for i in 0..n {
            let range = (x[i] * x[i] + y[i] * y[i] + z[i] * z[i]).sqrt();
            let c = cnt[i];
            let fl = flags[i] & !(EDGE | QUEUED);
            let valid = fl & VALID != 0;
            let edge = valid && (mask[i] == 0.0 || c < 0.5 || sd[i] + sc[i] * range > tau * c * range);
            flags[i] = fl | if edge { EDGE } else { 0 };
            total += u32::from(edge);
        }
        *edges = total;
    }
}

/// The 4 directions of the unordered neighbour pairs `(p, p + rho * d)`; with their
/// opposites they are the 8 directions of Eq. 2-3.
const PAIR_DIRS: [(isize, usize); 4] = [(1, 0), (0, 1), (1, 1), (-1, 1)];

multiversion! {
    /// The sums of Eq. 2-3 for every pixel: for each unordered pair `(p, q)` at distance
    /// `rho = 1..=rho_max` along the 4 pair directions, `sum_d[p] += |(q - p) . n_p|`,
    /// `sum_d[q] += |(q - p) . n_q|`, both `sum_c += lambda * (1 - n_p . n_q)` if the pair
    /// is concave (`(n_q - n_p) . (q - p) < 0`), both `count += 1`; only pairs where both
    /// have a normal count. Equivalent to visiting the 8 directions from every pixel, at
    /// half the cost (the concavity term is symmetric in `p` and `q`).
    ///
    /// Memory traffic limits this loop, so it reads 5 planes per pixel: `x` and `y` are
    /// recomputed from `z` and the per-column and per-row ray factors, and "has a normal"
    /// is `n_z != 0` (a pixel without a normal holds the zero vector; an estimated normal
    /// faces the camera, `n . P < 0`, and its `n_z` is not exactly 0 in practice).
    fn edge_terms(s: &mut Segmenter) {
        let (w, h) = (s.w, s.h);
        let rho_max = s.cfg.rho_max as usize;
        let lambda = s.cfg.lambda;
        let Segmenter {
            kx,
            ky,
            z,
            nx,
            ny,
            nz,
            sum_d,
            sum_c,
            count,
            pair_tmp,
            ..
        } = s;
        sum_d.fill(0.0);
        sum_c.fill(0.0);
        count.fill(0.0);
        let [td, tq, tc, tm] = pair_tmp;
        for v in 0..h {
            for rho in 1..=rho_max {
                for (du, dv) in PAIR_DIRS {
                    let vq = v + rho * dv;
                    if vq >= h {
                        continue;
                    }
                    let ou = du * rho as isize;
                    let u0 = (-ou).max(0) as usize;
                    let u1 = (w as isize - ou.max(0)) as usize;
                    if u1 <= u0 {
                        continue;
                    }
                    let n = u1 - u0;
                    let ip = v * w + u0;
                    let iq = (vq * w + u0).wrapping_add_signed(ou);
                    let uq0 = u0.wrapping_add_signed(ou);
                    // Slices of exactly n values: no bounds checks in the loops.
                    let (pz, pnx, pny, pnz, pkx) = (
                        &z[ip..ip + n],
                        &nx[ip..ip + n],
                        &ny[ip..ip + n],
                        &nz[ip..ip + n],
                        &kx[u0..u0 + n],
                    );
                    let (qz, qnx, qny, qnz, qkx) = (
                        &z[iq..iq + n],
                        &nx[iq..iq + n],
                        &ny[iq..iq + n],
                        &nz[iq..iq + n],
                        &kx[uq0..uq0 + n],
                    );
                    let (pky, qky) = (ky[v], ky[vq]);
                    macro_rules! terms {
                        ($j:expr) => {{
                            let (zp, zq) = (pz[$j], qz[$j]);
                            pair_terms(
                                [pkx[$j] * zp, pky * zp, zp],
                                [pnx[$j], pny[$j], pnz[$j]],
                                [qkx[$j] * zq, qky * zq, zq],
                                [qnx[$j], qny[$j], qnz[$j]],
                                if pnz[$j] != 0.0 && qnz[$j] != 0.0 { 1.0 } else { 0.0 },
                                lambda,
                            )
                        }};
                    }
                    if dv == 0 {
                        // p and q in one row: the two accumulator ranges overlap, so the
                        // pair terms go through a temporary row.
                        let (td, tq, tc, tm) =
                            (&mut td[..n], &mut tq[..n], &mut tc[..n], &mut tm[..n]);
                        for j in 0..n {
                            let (a, b, c, m) = terms!(j);
                            td[j] = a;
                            tq[j] = b;
                            tc[j] = c;
                            tm[j] = m;
                        }
                        add_row(&mut sum_d[ip..ip + n], td);
                        add_row(&mut sum_d[iq..iq + n], tq);
                        add_row(&mut sum_c[ip..ip + n], tc);
                        add_row(&mut sum_c[iq..iq + n], tc);
                        add_row(&mut count[ip..ip + n], tm);
                        add_row(&mut count[iq..iq + n], tm);
                    } else {
                        // q in a later row: disjoint ranges (iq >= (v + 1) w >= ip + n).
                        let (dl, dh) = sum_d.split_at_mut(iq);
                        let (cl, ch) = sum_c.split_at_mut(iq);
                        let (nl, nh) = count.split_at_mut(iq);
                        let (dp, dq) = (&mut dl[ip..ip + n], &mut dh[..n]);
                        let (cp, cq) = (&mut cl[ip..ip + n], &mut ch[..n]);
                        let (np, nq) = (&mut nl[ip..ip + n], &mut nh[..n]);
                        for j in 0..n {
                            let (a, b, c, m) = terms!(j);
                            dp[j] += a;
                            dq[j] += b;
                            cp[j] += c;
                            cq[j] += c;
                            np[j] += m;
                            nq[j] += m;
                        }
                    }
                }
            }
        }
    }
}

/// The terms of the pair `(p, q)` with normals `np`, `nq` and mask `m` (1 where both have
/// a normal): `(|d . n_p|, |d . n_q|, lambda * concavity, 1)` with `d = q - p`, each
/// multiplied by `m`.
#[inline(always)]
fn pair_terms(
    p: [f32; 3],
    np: [f32; 3],
    q: [f32; 3],
    nq: [f32; 3],
    m: f32,
    lambda: f32,
) -> (f32, f32, f32, f32) {
    let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
    let dp = d[0] * np[0] + d[1] * np[1] + d[2] * np[2];
    let dq = d[0] * nq[0] + d[1] * nq[1] + d[2] * nq[2];
    let dot = np[0] * nq[0] + np[1] * nq[1] + np[2] * nq[2];
    // (n_q - n_p) . (q - p) = dq - dp < 0: concave.
    let conc = if dq < dp { 1.0 - dot } else { 0.0 };
    (m * dp.abs(), m * dq.abs(), m * lambda * conc, m)
}

#[inline(always)]
fn add_row(acc: &mut [f32], v: &[f32]) {
    for (a, b) in acc.iter_mut().zip(v) {
        *a += *b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{self, SceneMetrics};
    use crate::synthetic::{self, SyntheticScene};

    fn image(s: &SyntheticScene) -> DepthImage<'_> {
        DepthImage {
            depth: &s.depth_mm,
            width: s.width,
            height: s.height,
            depth_scale_m: 0.001,
            intrinsics: s.intrinsics,
        }
    }

    /// Segments `scene` with `cfg` and scores it against its truth at full resolution.
    fn score(cfg: SegmentationConfig, scene: &SyntheticScene) -> (SegmentStats, SceneMetrics) {
        let mut seg = Segmenter::new(cfg).unwrap();
        let (w, h) = seg.label_size(scene.width, scene.height);
        let mut labels = vec![0u16; w * h];
        let stats = seg.segment(&image(scene), &mut labels).unwrap();
        let mut full = vec![0u16; scene.width * scene.height];
        let s = seg.config().subsample as usize;
        crate::upsample_labels(&labels, w, s, Some(&scene.depth_mm), &mut full, scene.width);
        (stats, metrics::evaluate(&scene.truth, &full))
    }

    /// `check(scene, config)`: both boxes and the table are found whole and apart.
    fn check(scene: &SyntheticScene, cfg: SegmentationConfig) {
        let (stats, m) = score(cfg, scene);
        assert_eq!(m.object_iou.len(), 2, "{m:?}");
        for &(label, iou) in &m.object_iou {
            assert!(iou > 0.9, "box {label}: IoU {iou:.3}; {m:?} {stats:?}");
        }
        assert!(m.table_iou.unwrap() > 0.95, "{m:?}");
        assert_eq!(
            (m.oversegmented, m.undersegmented_with_table),
            (0, 0),
            "{m:?}"
        );
        assert!(stats.segment_count >= 3, "{stats:?}");
    }

    #[test]
    fn two_boxes_on_a_table_are_three_segments() {
        check(
            &synthetic::two_boxes_on_table(640, 480),
            SegmentationConfig::default(),
        );
    }

    #[test]
    fn every_option_still_separates_the_boxes() {
        let scene = synthetic::two_boxes_on_table(640, 480);
        for o in [
            "subsample = 1",
            "subsample = 3",
            "subsample_method = \"nearest\"",
            "inpaint = \"off\"",
            "normal_smooth_px = 0",
            "normal_step_px = 1",
            "rho_max = 5",
        ] {
            let cfg = SegmentationConfig::default().with_override(o).unwrap();
            eprintln!("{o}");
            check(&scene, cfg);
        }
    }

    #[test]
    fn merge_reunites_the_faces_of_sharp_boxes() {
        // The 90-degree convex edges of exact boxes exceed tau through phi_d (the faces
        // bend away from each other's tangent planes): without the merge each visible
        // face is a segment of its own.
        let scene = synthetic::two_boxes_on_table(640, 480);
        let no_merge = SegmentationConfig::default()
            .with_override("merge.enabled = false")
            .unwrap();
        let (stats, m) = score(no_merge, &scene);
        assert_eq!(stats.merges, 0);
        assert_eq!(m.oversegmented, 2, "{m:?}");
        let (stats, m) = score(SegmentationConfig::default(), &scene);
        assert!(stats.merges >= 2, "{stats:?}");
        assert_eq!(
            (m.oversegmented, m.undersegmented_with_table),
            (0, 0),
            "{m:?}"
        );
    }

    #[test]
    fn holes_and_dropouts_are_survived() {
        let mut scene = synthetic::two_boxes_on_table(640, 480);
        // Vertical dropout stripes (2 px wide every 37 columns), a block of missing depth on
        // the table and on a box, isolated invalid pixels.
        for v in 0..480 {
            for u in 0..640 {
                let i = v * 640 + u;
                let stripe = u % 37 < 2;
                let block = (300..330).contains(&v) && (100..140).contains(&u);
                let speck = (u * 7 + v * 13) % 97 == 0;
                if stripe || block || speck {
                    // As in real data: no depth, no ground truth.
                    scene.depth_mm[i] = 0;
                    scene.truth[i] = 0;
                }
            }
        }
        check(&scene, SegmentationConfig::default());
        // It is the inpainting that bridges the stripes: without it they cut the table
        // into strips (no segment crosses a pixel without depth).
        let (stats, m) = score(
            SegmentationConfig::default()
                .with_override("inpaint = \"off\"")
                .unwrap(),
            &scene,
        );
        assert!(m.table_iou.unwrap() < 0.5, "{m:?}");
        assert!(stats.segment_count > 6, "{stats:?}");
    }

    #[test]
    fn subsampled_intrinsics_use_block_centres() {
        let k = Intrinsics {
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
        };
        assert_eq!(
            k.subsampled(2),
            Intrinsics {
                fx: 262.5,
                fy: 262.5,
                cx: 159.5,
                cy: 119.5
            }
        );
        assert_eq!(k.subsampled(1), k);
    }

    #[test]
    fn lower_median_and_first_valid_of_2x2_blocks() {
        // Blocks: (all valid) (3 valid) (2 valid) (1 valid) (none) (out of range).
        let r0 = [1000u16, 1010, 0, 1200, 0, 900, 0, 0, 0, 0, 9000, 9000];
        let r1 = [1020u16, 990, 1300, 1100, 0, 950, 0, 777, 0, 0, 9000, 100];
        let (mut z, mut f) = ([0f32; 6], [0u8; 6]);
        subsample_row_2x2::<true>(&r0, &r1, &mut z, &mut f, 200, 3000, 0.001);
        let mm = z.map(|v| (v * 1000.0).round() as u16);
        assert_eq!(mm, [1000, 1200, 900, 777, 0, 0]);
        assert_eq!(f, [3, 3, 3, 3, 0, 0]);
        subsample_row_2x2::<false>(&r0, &r1, &mut z, &mut f, 200, 3000, 0.001);
        let mm = z.map(|v| (v * 1000.0).round() as u16);
        assert_eq!(mm, [1000, 1200, 900, 777, 0, 0]);
        let r0 = [0u16, 1010];
        let r1 = [1020u16, 990];
        let (mut z, mut f) = ([0f32; 1], [0u8; 1]);
        subsample_row_2x2::<false>(&r0, &r1, &mut z, &mut f, 200, 3000, 0.001);
        assert_eq!((z[0] * 1000.0).round(), 1010.0);
        subsample_row_2x2::<true>(&r0, &r1, &mut z, &mut f, 200, 3000, 0.001);
        assert_eq!((z[0] * 1000.0).round(), 1010.0); // lower median of 990, 1010, 1020
    }

    #[test]
    fn plane_normals_point_at_the_camera() {
        // A plane tilted about the x axis: z = 1 + 0.5 y.
        let (w, h) = (64, 48);
        let k = Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 31.5,
            cy: 23.5,
        };
        let mut depth = vec![0u16; w * h];
        for v in 0..h {
            let ky = (v as f64 - k.cy) / k.fy;
            for u in 0..w {
                // z = 1 + 0.5 * y with y = ky * z  =>  z = 1 / (1 - 0.5 ky)
                depth[v * w + u] = (1000.0 / (1.0 - 0.5 * ky)).round() as u16;
            }
        }
        let mut seg = Segmenter::new(SegmentationConfig::default()).unwrap();
        let img = DepthImage {
            depth: &depth,
            width: w,
            height: h,
            depth_scale_m: 0.001,
            intrinsics: k,
        };
        seg.preprocess(&img).unwrap();
        // Expected normal: gradient of z - 0.5 y - 1 = (0, -0.5, 1), towards the camera.
        let e = [0.0, 0.5, -1.0].map(|c: f32| c / 1.25f32.sqrt());
        let (lw, lh) = seg.label_size(w, h);
        for v in 2..lh - 2 {
            for u in 0..lw {
                let i = v * lw + u;
                assert_eq!(seg.mask[i], 1.0);
                let dot = seg.nx[i] * e[0] + seg.ny[i] * e[1] + seg.nz[i] * e[2];
                assert!(
                    dot > 0.995,
                    "({u}, {v}): normal {:?}",
                    [seg.nx[i], seg.ny[i], seg.nz[i]]
                );
            }
        }
        let mut labels = vec![0u16; lw * lh];
        let stats = seg.segment_preprocessed(&mut labels).unwrap();
        assert_eq!(stats.segment_count, 1, "{stats:?}");
    }

    #[test]
    fn plane_fit_recovers_normal_and_rms() {
        // z = 1 + 0.2 x - 0.1 y, points displaced by +-2 mm along the normal, alternately.
        let n = {
            let v = [0.2f64, -0.1, -1.0];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            v.map(|c| c / l)
        };
        let mut m = [0.0f64; 10];
        for i in 0..40 {
            for j in 0..30 {
                let (x, y) = (i as f64 * 0.01 - 0.2, j as f64 * 0.01 - 0.15);
                let off = if (i + j) % 2 == 0 { 0.002 } else { -0.002 };
                let p = [
                    x + off * n[0],
                    y + off * n[1],
                    1.0 + 0.2 * x - 0.1 * y + off * n[2],
                ];
                for (acc, v) in m.iter_mut().zip([
                    1.0,
                    p[0],
                    p[1],
                    p[2],
                    p[0] * p[0],
                    p[0] * p[1],
                    p[0] * p[2],
                    p[1] * p[1],
                    p[1] * p[2],
                    p[2] * p[2],
                ]) {
                    *acc += v;
                }
            }
        }
        let (normal, rms) = plane_fit(&m).unwrap();
        let cos = (normal[0] * n[0] + normal[1] * n[1] + normal[2] * n[2]).abs();
        assert!(cos > 0.9999, "{normal:?}");
        assert!((rms - 0.002).abs() < 1e-5, "{rms}");
        // Collinear points: no plane.
        let mut line = [0.0f64; 10];
        for i in 0..10 {
            let x = f64::from(i);
            for (acc, v) in
                line.iter_mut()
                    .zip([1.0, x, x, x, x * x, x * x, x * x, x * x, x * x, x * x])
            {
                *acc += v;
            }
        }
        assert!(plane_fit(&line).is_none_or(|(_, r)| r < 1e-6));
    }

    #[test]
    fn a_second_frame_of_the_same_size_allocates_nothing() {
        let scene = synthetic::two_boxes_on_table(640, 480);
        let mut seg = Segmenter::new(SegmentationConfig::default()).unwrap();
        let mut labels = vec![0u16; 320 * 240];
        seg.segment(&image(&scene), &mut labels).unwrap();
        let buffers = |s: &Segmenter| {
            // The two rings swap roles: compare them as a set.
            let mut rings = [s.ring.as_ptr(), s.next_ring.as_ptr()];
            rings.sort();
            (
                [
                    s.x.as_ptr(),
                    s.nx.as_ptr(),
                    s.sum_d.as_ptr(),
                    s.tmp[0].as_ptr(),
                ],
                [s.labels.as_ptr(), s.parent.as_ptr(), s.remap.as_ptr()],
                rings,
                (s.pairs.as_ptr(), s.pairs.capacity(), s.pending.capacity()),
            )
        };
        let before = buffers(&seg);
        let first = labels.clone();
        seg.segment(&image(&scene), &mut labels).unwrap();
        assert_eq!(buffers(&seg), before);
        assert_eq!(labels, first, "same frame, same labels");
    }

    #[test]
    fn bad_input_is_rejected_with_reasons() {
        let mut seg = Segmenter::new(SegmentationConfig::default()).unwrap();
        let mut out = vec![0u16; 10];
        assert_eq!(
            seg.segment_preprocessed(&mut out),
            Err(SegmentError::NotPreprocessed)
        );
        let depth = vec![1000u16; 64 * 48];
        fn img(width: usize, height: usize, depth: &[u16]) -> DepthImage<'_> {
            DepthImage {
                depth: &depth[..width * height],
                width,
                height,
                depth_scale_m: 0.001,
                intrinsics: Intrinsics {
                    fx: 50.0,
                    fy: 50.0,
                    cx: 32.0,
                    cy: 24.0,
                },
            }
        }
        let e = seg
            .segment(
                &DepthImage {
                    width: 65,
                    ..img(64, 48, &depth)
                },
                &mut out,
            )
            .unwrap_err();
        assert!(
            matches!(e, SegmentError::DepthSize { len: 3072, .. }),
            "{e}"
        );
        let e = seg.segment(&img(6, 6, &depth), &mut out).unwrap_err();
        assert!(e.to_string().contains("too small"), "{e}");
        let e = seg.segment(&img(64, 48, &depth), &mut out).unwrap_err();
        assert_eq!(
            e.to_string(),
            "output buffer holds 10 labels, the 32x24 label image needs 768"
        );
        let e = seg
            .segment(
                &DepthImage {
                    depth_scale_m: 0.0,
                    ..img(64, 48, &depth)
                },
                &mut out,
            )
            .unwrap_err();
        assert!(matches!(e, SegmentError::Camera(_)), "{e}");
        // All depth missing: no segments, no panic.
        let empty = vec![0u16; 64 * 48];
        let mut out = vec![7u16; 32 * 24];
        let stats = seg.segment(&img(64, 48, &empty), &mut out).unwrap();
        assert_eq!(stats.segment_count, 0);
        assert!(out.iter().all(|&l| l == 0));
    }
}
