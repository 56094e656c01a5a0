//! Segmentation quality against ground-truth labels (object IoU, over-/under-segmentation).
//!
//! Ground truth: `0` invalid, `1` table (support plane), `2..` objects. Only pixels whose
//! ground-truth label is valid (≠ 0) count: a segment's size is its number of GT-valid
//! pixels. Segment label `0` means "no segment" and never matches anything.

use std::collections::BTreeMap;

/// A segment covering at least this fraction of an object "covers" it (over/under counts).
pub const COVER_FRACTION: f64 = 0.2;

/// The scores of one labelled image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneMetrics {
    /// Per ground-truth object (label ≥ 2, ascending): `(label, best IoU with any segment)`.
    pub object_iou: Vec<(u16, f64)>,
    /// Best IoU of the table (label 1) with any segment; `None` without a table.
    pub table_iou: Option<f64>,
    /// Objects that two or more segments each cover by ≥ 20 %.
    pub oversegmented: u32,
    /// Segments that each cover ≥ 20 % of two or more objects (label ≥ 2).
    pub undersegmented: u32,
    /// Segments that each cover ≥ 20 % of two or more of the objects and the table.
    pub undersegmented_with_table: u32,
    /// Distinct non-zero segment labels on GT-valid pixels.
    pub segments: u32,
}

impl SceneMetrics {
    /// Mean of the objects' best IoUs (0 without objects).
    pub fn mean_object_iou(&self) -> f64 {
        if self.object_iou.is_empty() {
            0.0
        } else {
            self.object_iou.iter().map(|o| o.1).sum::<f64>() / self.object_iou.len() as f64
        }
    }
}

/// Scores `segments` against `truth` (same size, row-major).
///
/// # Panics
/// When the two slices differ in length (a caller bug: sizes are checked on loading).
pub fn evaluate(truth: &[u16], segments: &[u16]) -> SceneMetrics {
    assert_eq!(truth.len(), segments.len(), "label images differ in size");
    let mut inter: BTreeMap<(u16, u16), u64> = BTreeMap::new();
    let mut gt_size: BTreeMap<u16, u64> = BTreeMap::new();
    let mut seg_size: BTreeMap<u16, u64> = BTreeMap::new();
    for (&g, &s) in truth.iter().zip(segments) {
        if g == 0 {
            continue;
        }
        *gt_size.entry(g).or_default() += 1;
        if s != 0 {
            *seg_size.entry(s).or_default() += 1;
            *inter.entry((g, s)).or_default() += 1;
        }
    }
    let best_iou = |g: u16| -> f64 {
        let gs = gt_size[&g] as f64;
        inter
            .range((g, 1)..=(g, u16::MAX))
            .map(|(&(_, s), &i)| i as f64 / (gs + seg_size[&s] as f64 - i as f64))
            .fold(0.0, f64::max)
    };
    let covers = |g: u16, s: u16| -> bool {
        inter.get(&(g, s)).copied().unwrap_or(0) as f64 >= COVER_FRACTION * gt_size[&g] as f64
    };
    let mut m = SceneMetrics {
        segments: seg_size.len() as u32,
        table_iou: gt_size.contains_key(&1).then(|| best_iou(1)),
        ..SceneMetrics::default()
    };
    for &g in gt_size.keys().filter(|&&g| g >= 2) {
        m.object_iou.push((g, best_iou(g)));
        let covering = seg_size.keys().filter(|&&s| covers(g, s)).count();
        if covering >= 2 {
            m.oversegmented += 1;
        }
    }
    for &s in seg_size.keys() {
        let objects = gt_size.keys().filter(|&&g| g >= 2 && covers(g, s)).count();
        let with_table = objects + usize::from(gt_size.contains_key(&1) && covers(1, s));
        if objects >= 2 {
            m.undersegmented += 1;
        }
        if with_table >= 2 {
            m.undersegmented_with_table += 1;
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `check(truth, segments, expected)` on tiny images written as strings, one char per
    /// pixel (digits are labels).
    fn check(truth: &str, segments: &str, expected: SceneMetrics) {
        let parse = |s: &str| -> Vec<u16> {
            s.chars()
                .filter(|c| !c.is_whitespace())
                .map(|c| c.to_digit(10).unwrap() as u16)
                .collect()
        };
        let got = evaluate(&parse(truth), &parse(segments));
        assert_eq!(got, expected);
    }

    #[test]
    fn perfect_segmentation() {
        check(
            "1122 1122 0000",
            "3355 3355 7777",
            SceneMetrics {
                object_iou: vec![(2, 1.0)],
                table_iou: Some(1.0),
                segments: 2,
                ..Default::default()
            },
        );
    }

    #[test]
    fn invalid_truth_pixels_do_not_count_and_segment_zero_never_matches() {
        // Object 2 has 4 pixels; segment 5 covers 2 of them plus 2 GT-invalid ones.
        check(
            "2222 0000",
            "5500 5500",
            SceneMetrics {
                object_iou: vec![(2, 0.5)],
                segments: 1,
                ..Default::default()
            },
        );
    }

    #[test]
    fn over_and_under_segmentation() {
        // Object 2 split in halves by segments 1 and 2 (over); segment 3 covers objects 3
        // and 4 completely (under); segment 4 covers the table and half of object 5.
        check(
            "22223344 11115555",
            "11223333 44444499",
            SceneMetrics {
                object_iou: vec![(2, 0.5), (3, 0.5), (4, 0.5), (5, 0.5)],
                table_iou: Some(4.0 / 6.0),
                oversegmented: 2, // object 2; object 5 (segments 4 and 9)
                undersegmented: 1,
                undersegmented_with_table: 2,
                segments: 5,
            },
        );
    }

    #[test]
    fn small_overlaps_are_not_cover() {
        // Segment 8 takes 1 of 10 pixels of object 2 (10 % < 20 %): not over-segmented.
        check(
            "2222222222",
            "9999999998",
            SceneMetrics {
                object_iou: vec![(2, 0.9)],
                segments: 2,
                ..Default::default()
            },
        );
    }
}
