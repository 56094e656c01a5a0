//! Metrics of a scorer on labelled samples grouped by scene.

use std::collections::BTreeMap;

use grasp_detection::grasp_set::{roc_auc, top1_hit};

/// Figures of one scorer on one set of samples.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// Share of samples classified right at `threshold`.
    pub accuracy: f64,
    /// The decision threshold used for `accuracy`.
    pub threshold: f64,
    /// Share of scenes whose best-scored candidate is positive (ties: share among them).
    pub top1_precision: f64,
    /// ROC AUC over all samples.
    pub auc: f64,
    /// Scenes counted.
    pub scenes: usize,
    /// Scenes with at least one positive candidate (the ceiling of `top1_precision`).
    pub scenes_with_positive: usize,
}

/// Metrics of `scores` (one per sample of `idx`) against `labels`, grouped by `scene`.
pub fn metrics(
    idx: &[usize],
    scores: &[f64],
    labels: &[bool],
    scene: &[u32],
    threshold: f64,
) -> Metrics {
    let lab: Vec<bool> = idx.iter().map(|&i| labels[i]).collect();
    let correct = scores
        .iter()
        .zip(&lab)
        .filter(|(s, l)| (**s >= threshold) == **l)
        .count();
    let mut groups: BTreeMap<u32, (Vec<f64>, Vec<bool>)> = BTreeMap::new();
    for (k, &i) in idx.iter().enumerate() {
        let g = groups.entry(scene[i]).or_default();
        g.0.push(scores[k]);
        g.1.push(labels[i]);
    }
    let hits: Vec<f64> = groups
        .values()
        .filter_map(|(s, l)| top1_hit(s, l))
        .collect();
    Metrics {
        accuracy: correct as f64 / idx.len().max(1) as f64,
        threshold,
        top1_precision: hits.iter().sum::<f64>() / hits.len().max(1) as f64,
        auc: roc_auc(scores, &lab).unwrap_or(f64::NAN),
        scenes: groups.len(),
        scenes_with_positive: groups
            .values()
            .filter(|(_, l)| l.iter().any(|&x| x))
            .count(),
    }
}

/// The threshold on `scores` that classifies `labels` best (for the geometric score, which
/// is not a probability; chosen on validation data).
pub fn best_threshold(scores: &[f64], labels: &[bool]) -> f64 {
    let mut cands: Vec<f64> = scores.to_vec();
    cands.sort_by(f64::total_cmp);
    cands.dedup();
    let mut best = (0usize, 0.5);
    // Evaluate up to 200 quantiles.
    let step = (cands.len() / 200).max(1);
    for &t in cands.iter().step_by(step) {
        let c = scores
            .iter()
            .zip(labels)
            .filter(|(s, l)| (**s >= t) == **l)
            .count();
        if c > best.0 {
            best = (c, t);
        }
    }
    best.1
}
