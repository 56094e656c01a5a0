//! The D435-class depth noise model.
//!
//! Applied to the exact inverse depth of the rasteriser, in this order (the crate README
//! gives the sources and the numbers):
//!
//! 1. **Stereo shadows.** The depth image is that of the left IR imager; the right imager
//!    sits `baseline_m` along +x. A surface point is only measured when the right imager sees
//!    it too. Along each (rectified) row, the ray from the right imager to the point of pixel
//!    `u` with disparity `d(u) = fx·b/z` passes pixel `u' > u` at disparity `d(u) + (u' − u)`;
//!    it is blocked when a surface there is nearer, i.e. when `d(u') − u' > d(u) − u`. One
//!    right-to-left scan per row with a running maximum finds all such pixels; they appear on
//!    the left side of near objects, as on the real camera.
//! 2. **Lateral edge noise.** A pixel at a depth discontinuity (a disparity step above
//!    `edge_disparity_step_px` to a 4-neighbour) takes, with probability
//!    `lateral_jitter_prob`, the depth of a random 4-neighbour: edges jitter by ±1 px.
//! 3. **Invalid band at discontinuities.** Pixels on the far side of a step, within
//!    `edge_band_px` of the nearer surface, get no measurement (stereo matching fails where
//!    the correlation window straddles two depths).
//! 4. **Dropouts by surface class**: each pixel of a `dark` or `specular` (or `matte`)
//!    primitive is lost with that class's probability.
//! 5. **Axial noise**, in the disparity domain where stereo errors arise: `d + N(0, σ_d²)`,
//!    `σ_d = subpixel_rms_px`, then `z = fx·b/d`. To first order this is the RealSense RMS
//!    formula `σ_z = z²·σ_d / (fx·b)`.
//!
//! The sensor then applies its valid range and 1 mm quantisation (see [`SensorConfig`]).
//! Randomness comes from a ChaCha8 stream per frame (`seed`, stream = frame index), so a
//! frame is reproducible from the seed and its index alone; normal draws use a
//! [`NormalTable`] (inverse-CDF sampling on 4096 levels).

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::scene::Surface;

/// `[noise]`: parameters of the D435-class noise model.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// false: the ideal sensor (exact depth, only range and quantisation applied).
    pub enabled: bool,
    /// Seed of the random streams.
    pub seed: u64,
    /// Stereo baseline, metres (D435: 50 mm), along the optical +x axis.
    pub baseline_m: f64,
    /// RMS disparity error of the stereo matcher, pixels (Intel: ~0.08 for a
    /// well-textured target, up to ~0.2 in poor conditions).
    pub subpixel_rms_px: f64,
    /// Whether stereo shadows (occlusion from the right imager) are invalidated.
    pub stereo_shadows: bool,
    /// How much nearer (in disparity pixels) a surface must be to block the right imager.
    pub shadow_tolerance_px: f64,
    /// Disparity step between 4-neighbours that counts as a depth discontinuity, pixels.
    pub edge_disparity_step_px: f64,
    /// Probability that a pixel at a discontinuity takes a neighbour's depth.
    pub lateral_jitter_prob: f64,
    /// Width of the invalid band on the far side of a discontinuity, pixels (0: none).
    pub edge_band_px: u32,
    /// Dropout probability per pixel for each surface class.
    pub dropout: DropoutConfig,
}

/// `[noise.dropout]`: probability that a pixel of each surface class has no measurement.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DropoutConfig {
    /// Diffuse surfaces.
    pub matte: f64,
    /// Dark, light-absorbing surfaces.
    pub dark: f64,
    /// Shiny surfaces.
    pub specular: f64,
}

impl Default for DropoutConfig {
    fn default() -> Self {
        Self {
            matte: 0.0,
            dark: 0.3,
            specular: 0.5,
        }
    }
}

impl DropoutConfig {
    /// The probability for `surface`.
    pub fn of(&self, surface: Surface) -> f64 {
        match surface {
            Surface::Matte => self.matte,
            Surface::Dark => self.dark,
            Surface::Specular => self.specular,
        }
    }
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            seed: 0,
            baseline_m: 0.05,
            subpixel_rms_px: 0.08,
            stereo_shadows: true,
            shadow_tolerance_px: 0.25,
            edge_disparity_step_px: 1.0,
            lateral_jitter_prob: 0.5,
            edge_band_px: 1,
            dropout: DropoutConfig::default(),
        }
    }
}

impl NoiseConfig {
    /// The ideal sensor: no noise at all.
    pub fn disabled() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }

    /// Checks the ranges; returns `(key, message)` naming the offending key below `[noise]`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let prob = |key: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err((
                    key.to_string(),
                    format!("expected a probability in [0, 1], found {v}"),
                ))
            }
        };
        if !(self.baseline_m.is_finite() && self.baseline_m > 0.0 && self.baseline_m < 1.0) {
            return Err((
                "baseline_m".into(),
                format!("expected a baseline in (0, 1) m, found {}", self.baseline_m),
            ));
        }
        for (key, v) in [
            ("subpixel_rms_px", self.subpixel_rms_px),
            ("shadow_tolerance_px", self.shadow_tolerance_px),
        ] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return Err((key.into(), format!("expected 0..=10 px, found {v}")));
            }
        }
        if !(self.edge_disparity_step_px.is_finite() && self.edge_disparity_step_px > 0.0) {
            return Err((
                "edge_disparity_step_px".into(),
                format!(
                    "expected a positive step, found {}",
                    self.edge_disparity_step_px
                ),
            ));
        }
        if self.edge_band_px > 8 {
            return Err((
                "edge_band_px".into(),
                format!("expected at most 8 px, found {}", self.edge_band_px),
            ));
        }
        prob("lateral_jitter_prob", self.lateral_jitter_prob)?;
        prob("dropout.matte", self.dropout.matte)?;
        prob("dropout.dark", self.dropout.dark)?;
        prob("dropout.specular", self.dropout.specular)?;
        Ok(())
    }

    /// The model's axial RMS error at depth `z_m` for focal length `fx_px`:
    /// `z² · subpixel_rms_px / (fx · baseline)`, metres (before 1 mm quantisation).
    pub fn axial_rms_m(&self, z_m: f64, fx_px: f64) -> f64 {
        z_m * z_m * self.subpixel_rms_px / (fx_px * self.baseline_m)
    }
}

/// `[camera]` output format of the sensor: valid range and quantisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorConfig {
    /// Nearest valid depth, metres (D435 at 640x480: ~0.2 m).
    pub min_depth_m: f64,
    /// Farthest valid depth, metres.
    pub max_depth_m: f64,
    /// Metres per depth unit (0.001: millimetres).
    pub depth_scale_m: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            min_depth_m: 0.2,
            max_depth_m: 4.0,
            depth_scale_m: 0.001,
        }
    }
}

impl SensorConfig {
    /// The depth unit value of `z` metres, 0 when outside the valid range.
    #[inline]
    pub fn quantize(&self, z: f64) -> u16 {
        self.quantize_units(z / self.depth_scale_m)
    }

    /// The depth unit value of a depth of `units` (metres / `depth_scale_m`), 0 when outside
    /// the valid range.
    #[inline]
    pub fn quantize_units(&self, units: f64) -> u16 {
        let (lo, hi) = self.valid_units();
        if units >= lo && units <= hi {
            // Round half up by truncation (units > 0; cheaper than `f64::round` without
            // SSE4.1); `as` saturates at 65535.
            (units + 0.5) as u16
        } else {
            0
        }
    }

    /// The valid range in depth units, `[min_depth_m, max_depth_m] / depth_scale_m`.
    #[inline]
    pub fn valid_units(&self) -> (f64, f64) {
        (
            self.min_depth_m / self.depth_scale_m,
            self.max_depth_m / self.depth_scale_m,
        )
    }
}

/// Counts of what the noise model did to one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoiseStats {
    /// Pixels invalidated as stereo shadow.
    pub shadow: usize,
    /// Pixels that took a neighbour's depth.
    pub jittered: usize,
    /// Pixels invalidated in the band at discontinuities.
    pub edge_band: usize,
    /// Pixels dropped for their surface class.
    pub dropout: usize,
}

/// Reusable per-frame buffers of the noise model (allocated once, on the heap).
#[derive(Debug, Clone, Default)]
pub struct NoiseScratch {
    /// Disparity per pixel, fx·b/z (0 = nothing); jittered in place.
    disparity: Vec<f32>,
    /// Per pixel: [`STEP`] (at a discontinuity), [`SHADOW`], [`BAND`].
    flags: Vec<u8>,
    /// Lateral jitter of this frame: (pixel, the disparity it takes).
    moves: Vec<(u32, f32)>,
    /// Quantiles of N(0, 1) for [`Bits::normal`].
    normal: Option<Box<NormalTable>>,
}

const STEP: u8 = 1;
const SHADOW: u8 = 2;
const BAND: u8 = 4;

/// Writes the sensor's depth image `out` from the exact inverse depth `inv_depth`
/// (`1/z`, 0 = nothing) and the primitive buffer `primitive` (index + 1 into `surfaces`).
///
/// `fx` is the focal length in pixels; `frame_index` selects the random stream.
#[allow(clippy::too_many_arguments)]
pub fn apply(
    noise: &NoiseConfig,
    sensor: &SensorConfig,
    fx: f64,
    width: usize,
    height: usize,
    inv_depth: &[f32],
    primitive: &[u16],
    surfaces: &[Surface],
    frame_index: u64,
    scratch: &mut NoiseScratch,
    out: &mut [u16],
) -> NoiseStats {
    let n = width * height;
    assert!(
        inv_depth.len() == n && primitive.len() == n && out.len() == n,
        "buffer sizes must equal width * height"
    );
    let mut stats = NoiseStats::default();
    if !noise.enabled {
        // Branch-free (it vectorises): the range test on 1/z, then units = 1 / (w · scale).
        let (w_lo, w_hi) = (
            (1.0 / sensor.max_depth_m) as f32,
            (1.0 / sensor.min_depth_m) as f32,
        );
        let units_per_inv_m = (1.0 / sensor.depth_scale_m) as f32;
        for (o, &w) in out.iter_mut().zip(inv_depth) {
            let valid = w >= w_lo && w <= w_hi && w > 0.0;
            let q = (units_per_inv_m / w + 0.5) as u16;
            *o = if valid { q } else { 0 };
        }
        return stats;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(noise.seed);
    rng.set_stream(frame_index);
    let mut bits = Bits::default();
    let mut drop_bits = Bits::default();
    let fb = (fx * noise.baseline_m) as f32;
    let s = scratch;
    s.disparity.clear();
    s.disparity.extend(inv_depth.iter().map(|&w| w * fb));
    s.flags.clear();
    s.flags.resize(n, 0);
    let step = noise.edge_disparity_step_px as f32;

    // 1. Stereo shadows: right-to-left scan of max(d(u') − u') over u' > u.
    if noise.stereo_shadows {
        let tol = noise.shadow_tolerance_px as f32;
        for (row_d, row_f) in s
            .disparity
            .chunks_exact(width)
            .zip(s.flags.chunks_exact_mut(width))
        {
            let mut best = f32::NEG_INFINITY;
            for u in (0..width).rev() {
                let d = row_d[u];
                if d <= 0.0 {
                    continue;
                }
                let key = d - u as f32;
                if best > key + tol {
                    row_f[u] |= SHADOW;
                }
                if key > best {
                    best = key;
                }
            }
        }
    }

    // 2. Lateral jitter: pixels at a discontinuity take a random 4-neighbour's depth (all
    //    moves decided on the unjittered image, then applied).
    let p_jitter = noise.lateral_jitter_prob;
    s.moves.clear();
    if p_jitter > 0.0 {
        mark_steps(&s.disparity, width, step, &mut s.flags);
        let d = &s.disparity;
        let threshold = probability_threshold(p_jitter);
        for (k, &f) in s.flags.iter().enumerate() {
            if f & STEP == 0 || bits.take(&mut rng, 16) >= threshold {
                continue;
            }
            let (i, j) = (k % width, k / width);
            let pick = match bits.take(&mut rng, 2) {
                0 if i > 0 => k - 1,
                1 if i + 1 < width => k + 1,
                2 if j > 0 => k - width,
                3 if j + 1 < height => k + width,
                _ => k,
            };
            if pick != k {
                s.moves.push((k as u32, d[pick]));
            }
        }
        stats.jittered = s.moves.len();
        for &(k, v) in &s.moves {
            s.disparity[k as usize] = v;
        }
    }

    // 3. Invalid band on the far side of a discontinuity (of the jittered image).
    for r in 1..=noise.edge_band_px as usize {
        mark_far_side(&s.disparity, width, r, step, &mut s.flags);
    }

    // 4. Dropouts, 5. axial noise, then range and quantisation.
    let drop_threshold: Vec<u64> = surfaces
        .iter()
        .map(|&c| probability_threshold(noise.dropout.of(c)))
        .collect();
    let normal = s.normal.get_or_insert_with(|| Box::new(NormalTable::new()));
    let sigma = noise.subpixel_rms_px as f32;
    // Depth units straight from disparity: q = fb / (scale · d), one division per pixel.
    let units_per_disparity = (f64::from(fb) / sensor.depth_scale_m) as f32;
    let (lo, hi) = sensor.valid_units();
    let (units_lo, units_hi) = (lo as f32, hi as f32);
    for (((o, &d), &f), &p) in out
        .iter_mut()
        .zip(&s.disparity)
        .zip(&s.flags)
        .zip(primitive)
    {
        if d <= 0.0 || f & (SHADOW | BAND) != 0 {
            if d > 0.0 {
                if f & SHADOW != 0 {
                    stats.shadow += 1;
                } else {
                    stats.edge_band += 1;
                }
            }
            *o = 0;
            continue;
        }
        // Branch-free from here (random outcomes would defeat the branch predictor); the
        // two kinds of draws use separate bit pools so that each refills regularly.
        let t = drop_threshold.get(p as usize).copied().unwrap_or(0);
        let dropped = t > 0 && drop_bits.take(&mut rng, 16) < t;
        let dn = d + sigma * bits.normal(&mut rng, normal);
        let units = units_per_disparity / dn;
        let valid = !dropped && dn > 0.0 && units >= units_lo && units <= units_hi;
        stats.dropout += usize::from(dropped);
        *o = if valid { (units + 0.5) as u16 } else { 0 };
    }
    stats
}

/// `p` as a threshold on 16 random bits: an event of probability `p` is `bits < threshold`.
fn probability_threshold(p: f64) -> u64 {
    (p.clamp(0.0, 1.0) * 65536.0).round() as u64
}

/// Random bits taken a few at a time from the ChaCha stream (one `u64` serves several
/// draws).
#[derive(Debug, Default)]
struct Bits {
    pool: u64,
    left: u32,
}

impl Bits {
    /// The next `n` (≤ 32) random bits.
    #[inline]
    fn take(&mut self, rng: &mut ChaCha8Rng, n: u32) -> u64 {
        if self.left < n {
            self.pool = rng.next_u64();
            self.left = 64;
        }
        let v = self.pool & ((1 << n) - 1);
        self.pool >>= n;
        self.left -= n;
        v
    }

    /// A standard normal draw from [`NormalTable`] (12 random bits).
    #[inline]
    fn normal(&mut self, rng: &mut ChaCha8Rng, table: &NormalTable) -> f32 {
        table.0[self.take(rng, NORMAL_BITS) as usize]
    }
}

/// Bits per normal draw: the table has 2^12 = 4096 equiprobable levels.
const NORMAL_BITS: u32 = 12;

/// N(0, 1) by inverse transform sampling on a table: entry `i` is the quantile at
/// `(i + 0.5) / 4096`, the table rescaled to exactly unit variance. Tails are cut at
/// ±3.67 σ (a real sensor's errors are bounded too); mean 0 and RMS 1 hold exactly, and a
/// draw costs 12 random bits and one L1 lookup instead of a ziggurat step.
#[derive(Debug, Clone)]
pub struct NormalTable(Vec<f32>);

impl Default for NormalTable {
    fn default() -> Self {
        Self::new()
    }
}

impl NormalTable {
    /// Builds the table.
    pub fn new() -> Self {
        let n = 1usize << NORMAL_BITS;
        let q: Vec<f64> = (0..n)
            .map(|i| inverse_normal_cdf((i as f64 + 0.5) / n as f64))
            .collect();
        let rms = (q.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
        Self(q.iter().map(|x| (x / rms) as f32).collect())
    }

    /// The levels, ascending.
    pub fn levels(&self) -> &[f32] {
        &self.0
    }
}

/// The standard normal quantile function Φ⁻¹(p) for `0 < p < 1` (P. J. Acklam's rational
/// approximation, relative error below 1.2e-9).
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    }
}

/// Sets [`STEP`] on both pixels of every 4-neighbour pair whose disparities differ by more
/// than `step`.
fn mark_steps(d: &[f32], width: usize, step: f32, flags: &mut [u8]) {
    // Each loop reads two shifted views and writes one: no aliasing, so it vectorises.
    let jump = |a: f32, b: f32| u8::from((a - b).abs() > step) * STEP;
    for (row, f) in d.chunks_exact(width).zip(flags.chunks_exact_mut(width)) {
        for (f, (&a, &b)) in f[..width - 1].iter_mut().zip(row.iter().zip(&row[1..])) {
            *f |= jump(a, b);
        }
        for (f, (&a, &b)) in f[1..].iter_mut().zip(row.iter().zip(&row[1..])) {
            *f |= jump(a, b);
        }
    }
    mark_vertical(d, width, flags, jump, jump);
}

/// Sets [`BAND`] on pixels that have a nearer pixel (disparity larger by more than `step`)
/// `r` pixels away along a row or a column.
fn mark_far_side(d: &[f32], width: usize, r: usize, step: f32, flags: &mut [u8]) {
    // `far(a, b)`: a is on the far side of a step to b.
    let far = |a: f32, b: f32| u8::from(b - a > step) * BAND;
    if r < width {
        for (row, f) in d.chunks_exact(width).zip(flags.chunks_exact_mut(width)) {
            for (f, (&a, &b)) in f[..width - r].iter_mut().zip(row.iter().zip(&row[r..])) {
                *f |= far(a, b);
            }
            for (f, (&a, &b)) in f[r..].iter_mut().zip(row.iter().zip(&row[r..])) {
                *f |= far(b, a);
            }
        }
    }
    mark_vertical(d, r * width, flags, far, |a, b| far(b, a));
}

/// For every pixel pair `(k, k + off)`: `flags[k] |= upper(d[k], d[k+off])` and
/// `flags[k + off] |= lower(d[k], d[k+off])`.
fn mark_vertical(
    d: &[f32],
    off: usize,
    flags: &mut [u8],
    upper: impl Fn(f32, f32) -> u8,
    lower: impl Fn(f32, f32) -> u8,
) {
    let n = d.len();
    if off >= n {
        return;
    }
    let (a, b) = (&d[..n - off], &d[off..]);
    for (f, (&x, &y)) in flags[..n - off].iter_mut().zip(a.iter().zip(b)) {
        *f |= upper(x, y);
    }
    for (f, (&x, &y)) in flags[off..].iter_mut().zip(a.iter().zip(b)) {
        *f |= lower(x, y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_quantiles_and_table() {
        for (p, x) in [
            (0.5, 0.0),
            (0.975, 1.959_963_984_540_054),
            (0.841_344_746_068_543, 1.0),
            (0.001, -3.090_232_306_167_813),
            (1e-6, -4.753_424_308_822_899),
        ] {
            let got = inverse_normal_cdf(p);
            assert!(
                (got - x).abs() < 1e-8 * x.abs().max(1.0),
                "Φ⁻¹({p}) = {got}, want {x}"
            );
        }
        let t = NormalTable::new();
        let v = t.levels();
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var = v.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / n;
        let kurt = v.iter().map(|&x| f64::from(x).powi(4)).sum::<f64>() / n;
        assert!(
            mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-6,
            "{mean} {var}"
        );
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        assert!(v.windows(2).all(|w| w[0] < w[1]));
        assert!((3.6..3.7).contains(&v[v.len() - 1]), "{}", v[v.len() - 1]);
    }

    #[test]
    fn fast_quantisation_matches_the_reference() {
        let sensor = SensorConfig::default();
        let n = 20_000;
        // Depths spread irrationally over 0.1..4.6 m (not aligned to the millimetre grid).
        let inv: Vec<f32> = (0..n)
            .map(|i| 1.0 / (0.1 + 4.5 * (i as f64 * 0.618_033_988_7).fract()) as f32)
            .collect();
        let mut out = vec![0u16; n];
        let mut scratch = NoiseScratch::default();
        apply(
            &NoiseConfig::disabled(),
            &sensor,
            615.0,
            n,
            1,
            &inv,
            &vec![1; n],
            &[Surface::Matte, Surface::Matte],
            0,
            &mut scratch,
            &mut out,
        );
        let mut differ = 0;
        for (&w, &q) in inv.iter().zip(&out) {
            let want = sensor.quantize(1.0 / f64::from(w));
            assert!(q.abs_diff(want) <= 1, "1/w = {}: {q} vs {want}", 1.0 / w);
            differ += usize::from(q != want);
        }
        // Only values within float precision of a rounding or range boundary may differ.
        assert!(differ < 20, "{differ}");
        assert_eq!(sensor.quantize(0.19), 0);
        assert_eq!(sensor.quantize(4.01), 0);
        assert_eq!(sensor.quantize(1.2345), 1235);
    }
}
