//! Geometric segmentation of depth images into surface patches, as in Schnaubelt,
//! Kohlbrecher and von Stryk, "Autonomous Assistance for Versatile Grasping with Rescue
//! Robots", section III-B.1 (after Uckermann et al., "Real-time 3D segmentation of cluttered
//! scenes for robot grasping").
//!
//! In: a depth image (`u16` with a scale, pinhole intrinsics). Out: a label image at
//! `1 / subsample` resolution, 0 = no segment, `1..=K` segments. The steps (formulas in the
//! crate README):
//!
//! 1. preprocessing: block subsampling, row/column inpainting of holes, back-projection,
//!    cross-product normals;
//! 2. the edge map `phi_d + lambda * phi_c > tau` (Eq. 1) with the concavity term `phi_c`
//!    (Eq. 2) and the depth-discontinuity term `phi_d` (Eq. 3), averaged over neighbours at
//!    distances `rho = 1..=rho_max` in 8 directions;
//! 3. segments = 4-connected components of the non-edge pixels; components below the
//!    minimum size and the edge pixels are assigned to the adjacent segment with the nearest
//!    3D point;
//! 4. adjacent segments whose shared boundary is continuous and convex/coplanar are merged.
//!
//! This crate is plain algorithm code on plain data: it knows nothing of the transport; the
//! binary (`src/main.rs`) wires it to the pipeline and to the evaluation.
//!
//! [`dataset`] reads labelled scenes in the OSD layout, [`metrics`] scores label images,
//! [`evaluation`] runs and sums up both,
//! [`synthetic`] renders analytic test scenes.
#![warn(missing_docs)]

pub mod config;
pub mod dataset;
pub mod evaluation;
pub mod metrics;
mod segmenter;
pub mod synthetic;

pub use config::{
    InpaintMethod, InvalidParameter, MergeConfig, OverrideError, SegmentationConfig,
    SubsampleMethod,
};
pub use segmenter::{DepthImage, Intrinsics, SegmentError, SegmentStats, Segmenter, StageTimes};

/// Upsamples a label image `label_w` pixels wide by nearest neighbour to the image `out`,
/// `width` pixels wide (full-resolution pixel `(u, v)` takes label `(u / s, v / s)`,
/// clamped at the border); where `depth` (same size as `out`) is given, pixels without depth
/// (0) get label 0.
///
/// # Panics
/// When a slice length is not a multiple of its width, or `depth` differs from `out` in size.
pub fn upsample_labels(
    labels: &[u16],
    label_w: usize,
    subsample: usize,
    depth: Option<&[u16]>,
    out: &mut [u16],
    width: usize,
) {
    assert!(
        label_w > 0 && labels.len().is_multiple_of(label_w),
        "label image size"
    );
    assert!(
        width > 0 && out.len().is_multiple_of(width),
        "output image size"
    );
    let label_h = labels.len() / label_w;
    if let Some(d) = depth {
        assert_eq!(d.len(), out.len(), "depth image size");
    }
    for (v, row) in out.chunks_exact_mut(width).enumerate() {
        let lv = (v / subsample).min(label_h - 1);
        let src = &labels[lv * label_w..(lv + 1) * label_w];
        for (u, o) in row.iter_mut().enumerate() {
            *o = src[(u / subsample).min(label_w - 1)];
        }
        if let Some(d) = depth {
            for (o, &d) in row.iter_mut().zip(&d[v * width..(v + 1) * width]) {
                if d == 0 {
                    *o = 0;
                }
            }
        }
    }
}
