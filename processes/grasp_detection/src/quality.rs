//! Grasp quality `Q_GPD` behind an interface, so that a learned classifier (GPD's CNN on
//! grasp images) can replace the geometric score.

use crate::candidates::ContactStats;

/// Scores an antipodal candidate in `[0, 1]`.
pub trait GraspScorer {
    /// Name for logs and reports.
    fn name(&self) -> &'static str;
    /// The score of a candidate from its contact statistics.
    fn score(&self, stats: &ContactStats) -> f64;
}

/// The geometric score:
///
/// `Q_GPD = angle · support · (0.5 + 0.5 · bite)`, each term in `[0, 1]`:
/// - `angle`: for each contact region, the mean `|n · c|` of its points (n the surface
///   normal, c the closing axis) mapped from `[cos(friction cone), 1]` to `[0, 1]`; the
///   smaller side counts (a grasp is as good as its worse contact);
/// - `support`: for each side, the share of its points inside the friction cone times
///   `min(1, viable / (2 · min_viable))`; the smaller side counts (contacts backed by many
///   well-aligned points hold; a single touching point does not);
/// - `bite`: how deep the object sits between the fingers, as a share of the finger length.
#[derive(Debug, Clone, Copy)]
pub struct GeometricScorer {
    /// Friction cone half-angle, degrees.
    pub friction_cone_deg: f64,
    /// Viable points per side that give full support at twice this number.
    pub min_viable: usize,
}

impl GraspScorer for GeometricScorer {
    fn name(&self) -> &'static str {
        "geometric"
    }

    fn score(&self, s: &ContactStats) -> f64 {
        let cos_fc = self.friction_cone_deg.to_radians().cos();
        let angle_side = |mean_cos: f64| ((mean_cos - cos_fc) / (1.0 - cos_fc)).clamp(0.0, 1.0);
        let angle = angle_side(s.mean_cos[0]).min(angle_side(s.mean_cos[1]));
        let full = (2 * self.min_viable.max(1)) as f64;
        let support_side = |viable: usize, total: usize| {
            if total == 0 {
                0.0
            } else {
                (viable as f64 / total as f64) * (viable as f64 / full).min(1.0)
            }
        };
        let support =
            support_side(s.viable[0], s.points[0]).min(support_side(s.viable[1], s.points[1]));
        let bite = s.bite.clamp(0.0, 1.0);
        (angle * support * (0.5 + 0.5 * bite)).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(
        mean_cos: [f64; 2],
        viable: [usize; 2],
        points: [usize; 2],
        bite: f64,
    ) -> ContactStats {
        ContactStats {
            mean_cos,
            viable,
            points,
            bite,
        }
    }

    #[test]
    fn perfect_contacts_score_one_and_the_worse_side_counts() {
        let q = GeometricScorer {
            friction_cone_deg: 20.0,
            min_viable: 6,
        };
        assert!((q.score(&stats([1.0, 1.0], [12, 12], [12, 12], 1.0)) - 1.0).abs() < 1e-12);
        // Half the bite: 0.75.
        assert!((q.score(&stats([1.0, 1.0], [12, 12], [12, 12], 0.5)) - 0.75).abs() < 1e-12);
        // One side at the cone boundary: zero.
        assert_eq!(
            q.score(&stats(
                [1.0, 20f64.to_radians().cos()],
                [12, 12],
                [12, 12],
                1.0
            )),
            0.0
        );
        // Six of twelve viable on one side: support = 0.5 * 0.5.
        assert!((q.score(&stats([1.0, 1.0], [12, 6], [12, 12], 1.0)) - 0.25).abs() < 1e-12);
        assert_eq!(q.score(&stats([1.0, 1.0], [0, 12], [0, 12], 1.0)), 0.0);
    }
}
