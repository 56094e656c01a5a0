//! The parameters of the segmentation (`config/segmentation.toml`).
//!
//! Every key has a default (chosen by the parameter sweep on the OSD scenes documented in the
//! crate README); unknown keys are errors. [`SegmentationConfig::validate`] checks the ranges
//! once, before a [`Segmenter`](crate::Segmenter) is built from it.

use serde::{Deserialize, Serialize};

/// How the depth image is reduced by [`SegmentationConfig::subsample`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SubsampleMethod {
    /// Lower median of the valid depths of each `s x s` block (the second smallest of four
    /// for `s = 2`): always a measured value, robust to one outlier, and on a depth
    /// discontinuity it keeps the nearer surface rather than inventing a depth in between.
    Median,
    /// The first valid depth of each block in raster order (the top-left pixel when valid).
    Nearest,
}

/// How missing depth (0, or outside the depth range) is filled before normals and edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InpaintMethod {
    /// No filling: holes stay holes (their neighbours see no data there).
    Off,
    /// Row, then column interpolation across holes of at most `inpaint_max_hole_px`
    /// pixels between two valid pixels: linear where the two ends lie on one continuous
    /// surface, otherwise the farther depth (sensor shadows lie on the background).
    Lines,
}

/// The merge of adjacent segments whose shared boundary is convex or coplanar (reduces the
/// over-segmentation the paper names as the method's weakness).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergeConfig {
    /// Whether the merge steps run (both: across boundaries and across occluders).
    pub enabled: bool,
    /// Pixel pairs a shared boundary needs before it is judged (shorter ones never merge).
    pub min_boundary_px: u32,
    /// Fraction of the boundary's pixel pairs that must be continuous and convex/coplanar.
    pub min_convex_fraction: f32,
    /// `1 - n_a . n_b` below which a concave pair still counts as coplanar.
    pub coplanar_tolerance: f32,
    /// How far on each side of the boundary the normals are sampled, pixels (of the
    /// subsampled image): beyond the band that normal estimation blurs.
    pub offset_px: u32,
    /// Also merge planar segments that lie on one plane and are both occluded by the same
    /// nearer segment (one surface cut in two by something in front of it).
    pub across_occluders: bool,
    /// Largest RMS distance of a segment's points to its fitted plane for it to count as
    /// planar there, metres.
    pub plane_rms_m: f32,
    /// Largest angle between the two planes' normals, degrees.
    pub plane_angle_deg: f32,
    /// Largest growth of the RMS plane distance when the two are fitted as one, metres.
    pub plane_rms_growth_m: f32,
}

impl Default for MergeConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_boundary_px: 4,
            min_convex_fraction: 0.85,
            coplanar_tolerance: 0.03,
            offset_px: 3,
            across_occluders: true,
            plane_rms_m: 0.006,
            plane_angle_deg: 10.0,
            plane_rms_growth_m: 0.0015,
        }
    }
}

/// All parameters of the segmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentationConfig {
    /// Subsampling factor `s` of the depth image along each axis (1..=4); the label image is
    /// `width / s` x `height / s`.
    pub subsample: u32,
    /// How each `s x s` block is reduced to one depth.
    pub subsample_method: SubsampleMethod,
    /// Depths below this are treated as missing, metres.
    pub min_depth_m: f32,
    /// Depths beyond this are treated as missing, metres (the sensor's noise grows with the
    /// square of the depth).
    pub max_depth_m: f32,
    /// How missing depth is filled.
    pub inpaint: InpaintMethod,
    /// Longest hole filled along a row or column, pixels of the subsampled image.
    pub inpaint_max_hole_px: u32,
    /// Half baseline of the cross product normals, pixels of the subsampled image:
    /// `n = (P[v+k] - P[v-k]) x (P[u+k] - P[u-k])`.
    pub normal_step_px: u32,
    /// Radius of the box filter applied to the normals (0 = none), pixels.
    pub normal_smooth_px: u32,
    /// Two neighbouring points `k` pixels apart lie on one continuous surface when their
    /// depths differ by at most `continuity_factor * k * z / f` (`z / f` is the footprint of
    /// one pixel); used by normals, inpainting, border assignment and merging.
    pub continuity_factor: f32,
    /// Largest neighbour distance `rho` of the edge terms, pixels (Eq. 2, 3: averaged over
    /// `rho = 1..=rho_max` in 8 directions).
    pub rho_max: u32,
    /// Weight `lambda` of the concavity term in `phi_d + lambda * phi_c > tau` (Eq. 1).
    pub lambda: f32,
    /// Edge threshold `tau` (Eq. 1).
    pub tau: f32,
    /// Connected components smaller than this (pixels of the subsampled image) are not
    /// segments: they are returned to the border pixels and assigned with them.
    pub min_segment_px: u32,
    /// Merge of convex/coplanar adjacent segments.
    pub merge: MergeConfig,
}

impl Default for SegmentationConfig {
    fn default() -> Self {
        Self {
            subsample: 2,
            subsample_method: SubsampleMethod::Median,
            min_depth_m: 0.2,
            max_depth_m: 3.0,
            inpaint: InpaintMethod::Lines,
            inpaint_max_hole_px: 8,
            normal_step_px: 2,
            normal_smooth_px: 1,
            continuity_factor: 6.0,
            rho_max: 3,
            lambda: 0.05,
            tau: 0.0035,
            min_segment_px: 60,
            merge: MergeConfig::default(),
        }
    }
}

/// A parameter outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("key `{key}`: {message}")]
pub struct InvalidParameter {
    /// Dotted key, e.g. `merge.offset_px`.
    pub key: &'static str,
    /// What was expected and what was found.
    pub message: String,
}

/// A `KEY=VALUE` override that cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct OverrideError(String);

impl SegmentationConfig {
    /// This config with one parameter replaced: `item` is `key=value` with a dotted key
    /// (`tau`, `merge.enabled`) and a TOML value (`0.004`, `false`, `"lines"`).
    pub fn with_override(&self, item: &str) -> Result<Self, OverrideError> {
        let err = |m: String| OverrideError(m);
        let (key, value) = item
            .split_once('=')
            .ok_or_else(|| err("expected KEY=VALUE".into()))?;
        let key = key.trim();
        let value = toml::from_str::<toml::Table>(&format!("v = {}", value.trim()))
            .map_err(|e| err(format!("the value is not TOML: {}", e.message())))?
            .remove("v")
            .ok_or_else(|| err("no value".into()))?;
        let mut root =
            toml::Value::try_from(self).map_err(|e| err(format!("serialising the config: {e}")))?;
        let (parents, leaf) = match key.rsplit_once('.') {
            Some((p, l)) => (p.split('.').collect::<Vec<_>>(), l),
            None => (Vec::new(), key),
        };
        let mut table = root
            .as_table_mut()
            .ok_or_else(|| err("the config is not a table".into()))?;
        for part in parents {
            table = table
                .get_mut(part)
                .and_then(toml::Value::as_table_mut)
                .ok_or_else(|| err(format!("unknown table `{part}` in `{key}`")))?;
        }
        if !table.contains_key(leaf) {
            return Err(err(format!(
                "unknown key `{key}`; keys here: {}",
                table.keys().cloned().collect::<Vec<_>>().join(", ")
            )));
        }
        table.insert(leaf.to_string(), value);
        root.try_into()
            .map_err(|e: toml::de::Error| err(format!("key `{key}`: {}", e.message())))
    }

    /// Checks every range the types cannot express.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        let err = |key: &'static str, message: String| Err(InvalidParameter { key, message });
        let finite_pos = |v: f32| v.is_finite() && v > 0.0;
        if !(1..=4).contains(&self.subsample) {
            return err(
                "subsample",
                format!("expected 1..=4, found {}", self.subsample),
            );
        }
        if !(self.min_depth_m.is_finite() && self.min_depth_m >= 0.0) {
            return err(
                "min_depth_m",
                format!("expected a depth >= 0, found {}", self.min_depth_m),
            );
        }
        if !(finite_pos(self.max_depth_m) && self.max_depth_m > self.min_depth_m) {
            return err(
                "max_depth_m",
                format!(
                    "expected a depth above min_depth_m ({}), found {}",
                    self.min_depth_m, self.max_depth_m
                ),
            );
        }
        if self.inpaint_max_hole_px == 0 || self.inpaint_max_hole_px > 256 {
            return err(
                "inpaint_max_hole_px",
                format!("expected 1..=256, found {}", self.inpaint_max_hole_px),
            );
        }
        if !(1..=8).contains(&self.normal_step_px) {
            return err(
                "normal_step_px",
                format!("expected 1..=8, found {}", self.normal_step_px),
            );
        }
        if self.normal_smooth_px > 8 {
            return err(
                "normal_smooth_px",
                format!("expected 0..=8, found {}", self.normal_smooth_px),
            );
        }
        if !finite_pos(self.continuity_factor) {
            return err(
                "continuity_factor",
                format!(
                    "expected a positive factor, found {}",
                    self.continuity_factor
                ),
            );
        }
        if !(1..=8).contains(&self.rho_max) {
            return err("rho_max", format!("expected 1..=8, found {}", self.rho_max));
        }
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return err(
                "lambda",
                format!("expected a weight >= 0, found {}", self.lambda),
            );
        }
        if !finite_pos(self.tau) {
            return err(
                "tau",
                format!("expected a positive threshold, found {}", self.tau),
            );
        }
        if self.min_segment_px < 2 {
            // With 1-pixel segments a 640x480 image could need more than u16 labels.
            return err(
                "min_segment_px",
                format!("expected at least 2, found {}", self.min_segment_px),
            );
        }
        let m = &self.merge;
        if m.min_boundary_px == 0 {
            return err("merge.min_boundary_px", "expected at least 1".into());
        }
        if !(m.min_convex_fraction > 0.0 && m.min_convex_fraction <= 1.0) {
            return err(
                "merge.min_convex_fraction",
                format!(
                    "expected a fraction in (0, 1], found {}",
                    m.min_convex_fraction
                ),
            );
        }
        if !(m.coplanar_tolerance.is_finite() && m.coplanar_tolerance >= 0.0) {
            return err(
                "merge.coplanar_tolerance",
                format!("expected a value >= 0, found {}", m.coplanar_tolerance),
            );
        }
        for (key, v) in [
            ("merge.plane_rms_m", m.plane_rms_m),
            ("merge.plane_angle_deg", m.plane_angle_deg),
            ("merge.plane_rms_growth_m", m.plane_rms_growth_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return err(key, format!("expected a positive value, found {v}"));
            }
        }
        if !(1..=16).contains(&m.offset_px) {
            return err(
                "merge.offset_px",
                format!("expected 1..=16, found {}", m.offset_px),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        SegmentationConfig::default().validate().unwrap();
    }

    /// `check(mutation, key)`: the mutated default config is rejected naming `key`.
    fn check(mutate: impl FnOnce(&mut SegmentationConfig), key: &str) {
        let mut c = SegmentationConfig::default();
        mutate(&mut c);
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, key, "{e}");
        assert!(
            e.to_string().starts_with(&format!("key `{key}`: expected")),
            "{e}"
        );
    }

    #[test]
    fn out_of_range_values_are_rejected() {
        check(|c| c.subsample = 0, "subsample");
        check(|c| c.subsample = 5, "subsample");
        check(|c| c.max_depth_m = 0.1, "max_depth_m");
        check(|c| c.min_depth_m = f32::NAN, "min_depth_m");
        check(|c| c.tau = 0.0, "tau");
        check(|c| c.lambda = -1.0, "lambda");
        check(|c| c.rho_max = 0, "rho_max");
        check(|c| c.min_segment_px = 1, "min_segment_px");
        check(|c| c.normal_step_px = 0, "normal_step_px");
        check(
            |c| c.merge.min_convex_fraction = 1.5,
            "merge.min_convex_fraction",
        );
        check(|c| c.merge.offset_px = 0, "merge.offset_px");
    }

    #[test]
    fn overrides() {
        let c = SegmentationConfig::default();
        let o = c.with_override("tau=0.5").unwrap();
        assert_eq!(o.tau, 0.5);
        let o = c.with_override("merge.enabled = false").unwrap();
        assert!(!o.merge.enabled);
        let o = c.with_override("inpaint=\"off\"").unwrap();
        assert_eq!(o.inpaint, InpaintMethod::Off);
        for (item, fragment) in [
            ("tau", "expected KEY=VALUE"),
            ("tua=1", "unknown key `tua`"),
            ("merge.nope=1", "unknown key `merge.nope`"),
            ("nope.x=1", "unknown table `nope`"),
            ("rho_max=\"x\"", "key `rho_max`"),
            ("tau=[", "not TOML"),
        ] {
            let e = c.with_override(item).unwrap_err().to_string();
            assert!(e.contains(fragment), "{item}: {e}");
        }
    }

    #[test]
    fn toml_round_trip_and_unknown_keys() {
        let c = SegmentationConfig::default();
        let text = toml::to_string(&c).unwrap();
        let back: SegmentationConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        let partial: SegmentationConfig =
            toml::from_str("tau = 0.01\n[merge]\nenabled = false\n").unwrap();
        assert_eq!(partial.tau, 0.01);
        assert!(!partial.merge.enabled);
        assert_eq!(partial.rho_max, c.rho_max);
        let e = toml::from_str::<SegmentationConfig>("tua = 0.01\n").unwrap_err();
        assert!(e.to_string().contains("unknown field `tua`"), "{e}");
        let e = toml::from_str::<SegmentationConfig>("inpaint = \"magic\"\n").unwrap_err();
        assert!(e.to_string().contains("expected `off` or `lines`"), "{e}");
    }
}
