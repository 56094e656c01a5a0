//! The ranking of validated grasps (paper section III-E, Eqs. 4–8):
//!
//! - `Q_COM = ||COM(q)||`: distance of the robot's centre of mass from the base origin at the
//!   grasp configuration (robot base frame, m) — grasps that keep the mass close to the base
//!   keep a tracked rescue robot stable (Eq. 5);
//! - `Q_lim`: a Lorentzian joint-limit penalty, `Σ_i (1 − c² / ((q_i − a_i)² + c²))` with
//!   `a_i` the middle of joint i's range and scale `c` (rad): 0 with every joint centred,
//!   approaching 1 per joint far from the middle (Eq. 6). The paper's exact normalisation was
//!   not available to us; this form has its stated ingredients (Lorentzian in the distance
//!   from the range middle, scale `c`) and is bounded by the number of joints;
//! - `Q_sing = sqrt(det(J Jᵀ))`: Yoshikawa's manipulability, the product of the singular
//!   values of the 6×n geometric Jacobian at the tool (Eq. 7) — 0 at a singularity;
//! - `Q_grasp = Q_sing · (Q_GPD − λ1 · Q_COM − λ2 · Q_lim)` (Eq. 8), highest first.

use nalgebra::{DMatrix, Point3};
use serde::Deserialize;

/// Weights of the ranking (config `[ranking]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RankingWeights {
    /// λ1, weight of `Q_COM` (1/m).
    pub lambda_com: f64,
    /// λ2, weight of `Q_lim`.
    pub lambda_lim: f64,
    /// Scale `c` of the Lorentzian, rad (or m for prismatic joints).
    pub lorentz_scale: f64,
}

impl Default for RankingWeights {
    fn default() -> Self {
        Self {
            lambda_com: 0.5,
            lambda_lim: 0.05,
            lorentz_scale: 1.0,
        }
    }
}

/// The terms of one ranked grasp.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScoreTerms {
    /// `Q_GPD`.
    pub q_gpd: f64,
    /// `Q_COM`, m.
    pub q_com: f64,
    /// `Q_lim`.
    pub q_lim: f64,
    /// `Q_sing`.
    pub q_sing: f64,
    /// `Q_grasp`.
    pub q_grasp: f64,
}

/// `Q_COM = ||COM(q)||` from the centre of mass in the robot base frame.
pub fn q_com(com_in_base: &Point3<f64>) -> f64 {
    com_in_base.coords.norm()
}

/// `Q_lim` for joint positions `q` and their `(lower, upper)` limits.
pub fn q_lim(q: &[f64], limits: &[(f64, f64)], c: f64) -> f64 {
    let c2 = c * c;
    q.iter()
        .zip(limits)
        .map(|(qi, (lo, hi))| {
            let a = 0.5 * (lo + hi);
            let d = qi - a;
            1.0 - c2 / (d * d + c2)
        })
        .sum()
}

/// `Q_sing = sqrt(det(J Jᵀ))` of a 6×n Jacobian (0 when `J Jᵀ` is singular or n < 6).
pub fn q_sing(jacobian: &DMatrix<f64>) -> f64 {
    let jjt = jacobian * jacobian.transpose();
    jjt.determinant().max(0.0).sqrt()
}

/// `Q_grasp = Q_sing · (Q_GPD − λ1 · Q_COM − λ2 · Q_lim)`.
pub fn q_grasp(q_gpd: f64, q_com: f64, q_lim: f64, q_sing: f64, w: &RankingWeights) -> ScoreTerms {
    ScoreTerms {
        q_gpd,
        q_com,
        q_lim,
        q_sing,
        q_grasp: q_sing * (q_gpd - w.lambda_com * q_com - w.lambda_lim * q_lim),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn q_com_is_the_distance_from_the_base_origin() {
        assert_eq!(q_com(&Point3::new(3.0, 4.0, 0.0)), 5.0);
        assert_eq!(q_com(&Point3::origin()), 0.0);
    }

    #[test]
    fn q_lim_by_hand() {
        let limits = [(-2.0, 2.0), (0.0, 2.0)];
        // Both joints in the middle: no penalty.
        assert_eq!(q_lim(&[0.0, 1.0], &limits, 1.0), 0.0);
        // One joint 1 rad off the middle with c = 1: 1 - 1/(1+1) = 0.5.
        assert!((q_lim(&[1.0, 1.0], &limits, 1.0) - 0.5).abs() < 1e-12);
        // 2 rad off with c = 1: 1 - 1/5 = 0.8; the other 1 rad off: + 0.5.
        assert!((q_lim(&[2.0, 0.0], &limits, 1.0) - 1.3).abs() < 1e-12);
        // A larger scale penalises less: c = 2, 2 rad off: 1 - 4/8 = 0.5.
        assert!((q_lim(&[2.0, 1.0], &limits, 2.0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn q_sing_is_the_product_of_singular_values() {
        // A diagonal 6x6 Jacobian: singular values are the diagonal.
        let j = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            1.0, 2.0, 3.0, 0.5, 1.0, 2.0,
        ]));
        assert!((q_sing(&j) - 6.0).abs() < 1e-12);
        // A rank-deficient Jacobian (two equal columns of a 6x6): zero.
        let mut k = DMatrix::identity(6, 6);
        k.set_column(5, &k.column(4).clone_owned());
        assert!(q_sing(&k).abs() < 1e-12);
        // A 6x7 Jacobian: product of the singular values from an SVD.
        let r = DMatrix::from_fn(6, 7, |i, c| ((i * 7 + c) as f64 * 0.37).sin());
        let svd = r.clone().svd(false, false);
        let prod: f64 = svd.singular_values.iter().product();
        assert!((q_sing(&r) - prod).abs() < 1e-9 * prod.max(1.0));
    }

    #[test]
    fn q_grasp_combines_the_terms() {
        let w = RankingWeights {
            lambda_com: 0.5,
            lambda_lim: 0.1,
            lorentz_scale: 1.0,
        };
        let t = q_grasp(0.9, 0.4, 1.0, 2.0, &w);
        assert!((t.q_grasp - 2.0 * (0.9 - 0.2 - 0.1)).abs() < 1e-12);
        // A singular configuration ranks at zero whatever its other terms.
        assert_eq!(q_grasp(1.0, 0.0, 0.0, 0.0, &w).q_grasp, 0.0);
    }
}
