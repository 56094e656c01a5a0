//! Segmenting labelled scenes and summarising the scores (shared by `segmentation eval`, the
//! benchmark and the parameter sweep).

use std::time::Instant;

use crate::dataset::Scene;
use crate::metrics::{self, SceneMetrics};
use crate::{DepthImage, SegmentError, Segmenter};

/// One scene's segmentation and scores.
#[derive(Debug, Clone)]
pub struct SceneResult {
    /// Scene name.
    pub name: String,
    /// Scores against the ground truth.
    pub metrics: SceneMetrics,
    /// Labels upsampled to the depth image's resolution (0 where there is no depth).
    pub labels: Vec<u16>,
    /// Preprocessing time, milliseconds.
    pub preprocess_ms: f64,
    /// Segmentation time, milliseconds.
    pub segment_ms: f64,
}

/// Segments `scene` (depth in millimetres) with `seg` and scores the result at full
/// resolution.
pub fn run_scene(seg: &mut Segmenter, scene: &Scene) -> Result<SceneResult, SegmentError> {
    let info = &scene.info;
    let img = DepthImage {
        depth: &scene.depth_mm,
        width: info.width,
        height: info.height,
        depth_scale_m: 0.001,
        intrinsics: info.intrinsics,
    };
    let (lw, lh) = seg.label_size(info.width, info.height);
    let mut labels = vec![0u16; lw * lh];
    let t0 = Instant::now();
    seg.preprocess(&img)?;
    let t1 = Instant::now();
    seg.segment_preprocessed(&mut labels)?;
    let t2 = Instant::now();
    let mut full = vec![0u16; info.width * info.height];
    crate::upsample_labels(
        &labels,
        lw,
        seg.config().subsample as usize,
        Some(&scene.depth_mm),
        &mut full,
        info.width,
    );
    Ok(SceneResult {
        name: info.name.clone(),
        metrics: metrics::evaluate(&scene.truth, &full),
        labels: full,
        preprocess_ms: (t1 - t0).as_secs_f64() * 1e3,
        segment_ms: (t2 - t1).as_secs_f64() * 1e3,
    })
}

/// The totals over scenes.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Scenes.
    pub scenes: usize,
    /// Ground-truth objects (label ≥ 2) over all scenes.
    pub objects: usize,
    /// Mean over all objects of their best IoU.
    pub mean_object_iou: f64,
    /// Mean over scenes of the scenes' mean object IoU.
    pub mean_scene_iou: f64,
    /// Mean over scenes (with a table) of the table's best IoU.
    pub table_iou: f64,
    /// Over-segmented objects.
    pub oversegmented: u32,
    /// Under-segmented segments (objects only).
    pub undersegmented: u32,
    /// Under-segmented segments, the table counted as an object.
    pub undersegmented_with_table: u32,
    /// Segments on ground-truth-valid pixels, all scenes.
    pub segments: u32,
    /// Median preprocessing time, milliseconds.
    pub preprocess_ms_median: f64,
    /// Median segmentation time, milliseconds.
    pub segment_ms_median: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn round(x: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (x * f).round() / f
}

impl Summary {
    /// Sums up `rows`.
    pub fn of(rows: &[SceneResult]) -> Self {
        let objects: usize = rows.iter().map(|r| r.metrics.object_iou.len()).sum();
        let iou_sum: f64 = rows
            .iter()
            .flat_map(|r| r.metrics.object_iou.iter().map(|o| o.1))
            .sum();
        let tables: Vec<f64> = rows.iter().filter_map(|r| r.metrics.table_iou).collect();
        let sum = |f: fn(&SceneMetrics) -> u32| rows.iter().map(|r| f(&r.metrics)).sum::<u32>();
        Self {
            scenes: rows.len(),
            objects,
            mean_object_iou: if objects > 0 {
                iou_sum / objects as f64
            } else {
                0.0
            },
            mean_scene_iou: rows
                .iter()
                .map(|r| r.metrics.mean_object_iou())
                .sum::<f64>()
                / rows.len().max(1) as f64,
            table_iou: tables.iter().sum::<f64>() / tables.len().max(1) as f64,
            oversegmented: sum(|m| m.oversegmented),
            undersegmented: sum(|m| m.undersegmented),
            undersegmented_with_table: sum(|m| m.undersegmented_with_table),
            segments: sum(|m| m.segments),
            preprocess_ms_median: median(rows.iter().map(|r| r.preprocess_ms).collect()),
            segment_ms_median: median(rows.iter().map(|r| r.segment_ms).collect()),
        }
    }

    /// The summary as one line of JSON (the last line of the evaluation), keys in this
    /// order: scenes, objects, mean_object_iou, oversegmented, undersegmented, then extras.
    pub fn to_json_line(&self) -> String {
        json_line(&[
            ("scenes", self.scenes.into()),
            ("objects", self.objects.into()),
            ("mean_object_iou", round(self.mean_object_iou, 4).into()),
            ("oversegmented", self.oversegmented.into()),
            ("undersegmented", self.undersegmented.into()),
            (
                "undersegmented_with_table",
                self.undersegmented_with_table.into(),
            ),
            ("table_iou", round(self.table_iou, 4).into()),
            ("mean_scene_iou", round(self.mean_scene_iou, 4).into()),
            ("segments", self.segments.into()),
            (
                "preprocess_ms_median",
                round(self.preprocess_ms_median, 3).into(),
            ),
            ("segment_ms_median", round(self.segment_ms_median, 3).into()),
        ])
    }
}

/// One JSON object with the keys in the given order.
pub fn json_line(pairs: &[(&str, serde_json::Value)]) -> String {
    let body: Vec<String> = pairs
        .iter()
        .map(|(k, v)| format!("{}:{v}", serde_json::Value::from(*k)))
        .collect();
    format!("{{{}}}", body.join(","))
}

/// One scene's result as one line of JSON.
pub fn scene_json_line(r: &SceneResult) -> String {
    let m = &r.metrics;
    json_line(&[
        ("scene", r.name.as_str().into()),
        ("objects", m.object_iou.len().into()),
        ("mean_object_iou", round(m.mean_object_iou(), 4).into()),
        (
            "object_iou",
            m.object_iou
                .iter()
                .map(|o| round(o.1, 4))
                .collect::<Vec<_>>()
                .into(),
        ),
        ("table_iou", m.table_iou.map(|t| round(t, 4)).into()),
        ("oversegmented", m.oversegmented.into()),
        ("undersegmented", m.undersegmented.into()),
        (
            "undersegmented_with_table",
            m.undersegmented_with_table.into(),
        ),
        ("segments", m.segments.into()),
        ("preprocess_ms", round(r.preprocess_ms, 3).into()),
        ("segment_ms", round(r.segment_ms, 3).into()),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_line_keeps_key_order_and_parses() {
        let line = json_line(&[("z", 1.into()), ("a", serde_json::Value::Null)]);
        assert_eq!(line, r#"{"z":1,"a":null}"#);
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["z"], 1);
    }
}
