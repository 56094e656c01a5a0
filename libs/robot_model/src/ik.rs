//! Numeric inverse kinematics: Levenberg–Marquardt on the 6-D pose error with joint-limit
//! clamping and seeded random restarts.
//!
//! The error of a configuration is `e = (p_target - p, log(R_target Rᵀ))` in the root frame
//! (m and rad), the matching Jacobian is the `LOCAL_WORLD_ALIGNED` one of the tip
//! ([`crate::KinematicChain`]). One iteration solves `(J Jᵀ + λ I) y = e` (6×6, whatever the
//! number of joints), steps `Δq = Jᵀ y`, clamps into the limits and keeps the step only if the
//! error norm dropped; `λ` shrinks after a kept step (towards Gauss–Newton) and grows after a
//! refused one. When an attempt stalls (λ at its ceiling) or uses its iteration budget, the
//! solver restarts from a configuration drawn uniformly within the limits by a ChaCha8
//! generator seeded with [`IkOptions::seed`], so the same request gives the same answer.
//!
//! The inner loop does not allocate: the chain is precomputed, all buffers live in the
//! [`IkSolver`], and the 6×6 system is a stack matrix.

use nalgebra::{Isometry3, Matrix6, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::IkError;
use crate::kinematics::KinematicChain;
use crate::model::{JointLimits, Robot};

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Converged when the tip position error is at most this (m).
    pub position_tolerance_m: f64,
    /// Converged when the tip orientation error angle is at most this (rad).
    pub orientation_tolerance_rad: f64,
    /// Iterations per attempt (kept and refused steps both count).
    pub max_iterations: usize,
    /// Random restarts after the attempt from the seed (0: the seed only).
    pub max_restarts: usize,
    /// Seed of the restart generator.
    pub seed: u64,
    /// Weight of the orientation error relative to the position error, m/rad: the
    /// least-squares problem minimises `|e_p|² + (w e_r)²`.
    pub orientation_weight_m_per_rad: f64,
}

impl Default for IkOptions {
    /// TRAC-IK's default tolerances (1e-5 m, 1e-5 rad), 25 iterations per attempt (a
    /// converging attempt needs about 10; on the UR5 a longer budget doubled the work without
    /// saving restarts), up to 200 restarts.
    fn default() -> Self {
        IkOptions {
            position_tolerance_m: 1e-5,
            orientation_tolerance_rad: 1e-5,
            max_iterations: 25,
            max_restarts: 200,
            seed: 0x5eed_1c0d_e000_0001,
            orientation_weight_m_per_rad: 0.3,
        }
    }
}

impl IkOptions {
    /// Checks every option's domain.
    pub fn validate(&self) -> Result<(), IkError> {
        let bad = |option, value: f64, expected| {
            Err(IkError::InvalidOption {
                option,
                value,
                expected,
            })
        };
        if !(self.position_tolerance_m.is_finite() && self.position_tolerance_m > 0.0) {
            return bad(
                "position_tolerance_m",
                self.position_tolerance_m,
                "expected a finite value > 0 m",
            );
        }
        if !(self.orientation_tolerance_rad.is_finite() && self.orientation_tolerance_rad > 0.0) {
            return bad(
                "orientation_tolerance_rad",
                self.orientation_tolerance_rad,
                "expected a finite value > 0 rad",
            );
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", 0.0, "expected at least 1");
        }
        if !(self.orientation_weight_m_per_rad.is_finite()
            && self.orientation_weight_m_per_rad > 0.0)
        {
            return bad(
                "orientation_weight_m_per_rad",
                self.orientation_weight_m_per_rad,
                "expected a finite value > 0",
            );
        }
        Ok(())
    }
}

/// What a solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkStats {
    /// Whether both tolerances were met.
    pub converged: bool,
    /// Iterations over all attempts.
    pub iterations: usize,
    /// Restarts used (0: solved from the seed).
    pub restarts: usize,
    /// Final tip position error (m).
    pub position_error_m: f64,
    /// Final tip orientation error angle (rad).
    pub orientation_error_rad: f64,
}

/// A solution: the joint vector (full robot dof, within limits) and the stats. When
/// `stats.converged` is false, `q` is the best configuration found.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joint vector, [`Robot::joint_names`] order.
    pub q: Vec<f64>,
    /// Convergence figures.
    pub stats: IkStats,
}

/// An IK request: `root_from_tip` of the frame `tip_link * tip_from_tool`.
#[derive(Debug, Clone, PartialEq)]
pub struct IkTarget {
    /// The link whose pose is constrained.
    pub tip_link: String,
    /// The wanted pose of the tool frame (the tip link frame when `tip_from_tool` is `None`)
    /// in the root frame.
    pub root_from_tip: Isometry3<f64>,
    /// Tool offset fixed in the tip link (e.g. the tool centre point).
    pub tip_from_tool: Option<Isometry3<f64>>,
}

impl Robot {
    /// Solves one IK request from `seed` (builds an [`IkSolver`]; keep a solver for repeated
    /// requests on the same tip).
    pub fn solve_ik(
        &self,
        target: &IkTarget,
        seed: &[f64],
        options: &IkOptions,
    ) -> Result<IkSolution, IkError> {
        IkSolver::new(
            self,
            &target.tip_link,
            target.tip_from_tool.as_ref(),
            *options,
        )?
        .solve(&target.root_from_tip, seed)
    }
}

/// A reusable IK solver for one tip (and optional tool offset) of one robot.
#[derive(Debug, Clone)]
pub struct IkSolver {
    chain: KinematicChain,
    /// Limits of the chain joints, chain order.
    limits: Vec<JointLimits>,
    options: IkOptions,
    axes: Vec<Vector3<f64>>,
    origins: Vec<Vector3<f64>>,
    columns: Vec<[f64; 6]>,
    q: Vec<f64>,
    q_try: Vec<f64>,
    q_best: Vec<f64>,
    chain_q: Vec<usize>,
    robot_name: String,
}

const LAMBDA_MIN: f64 = 1e-12;
const LAMBDA_MAX: f64 = 1e6;

impl IkSolver {
    /// A solver for `tip_link` of `robot`; the target is `root_from_tool` where
    /// `tool = tip_link * tip_from_tool` (the tip link's own frame when `None`).
    pub fn new(
        robot: &Robot,
        tip_link: &str,
        tip_from_tool: Option<&Isometry3<f64>>,
        options: IkOptions,
    ) -> Result<IkSolver, IkError> {
        options.validate()?;
        let chain = robot.chain(tip_link, tip_from_tool)?;
        let all = robot.joint_limits();
        let chain_q: Vec<usize> = chain.q_indices().collect();
        let n = chain_q.len();
        Ok(IkSolver {
            limits: chain_q.iter().map(|&i| all[i]).collect(),
            chain,
            options,
            axes: vec![Vector3::zeros(); n],
            origins: vec![Vector3::zeros(); n],
            columns: vec![[0.0; 6]; n],
            q: vec![0.0; robot.dof()],
            q_try: vec![0.0; robot.dof()],
            q_best: vec![0.0; robot.dof()],
            chain_q,
            robot_name: robot.name().to_string(),
        })
    }

    /// The solver settings.
    pub fn options(&self) -> &IkOptions {
        &self.options
    }

    /// Changes the solver settings.
    pub fn set_options(&mut self, options: IkOptions) -> Result<(), IkError> {
        options.validate()?;
        self.options = options;
        Ok(())
    }

    /// The chain being solved.
    pub fn chain(&self) -> &KinematicChain {
        &self.chain
    }

    /// Solves for `root_from_tool` starting at `seed` (full joint vector; joints off the
    /// chain keep their seed value).
    pub fn solve(
        &mut self,
        root_from_tool: &Isometry3<f64>,
        seed: &[f64],
    ) -> Result<IkSolution, IkError> {
        let mut q = vec![0.0; seed.len()];
        let stats = self.solve_into(root_from_tool, seed, &mut q)?;
        Ok(IkSolution { q, stats })
    }

    /// [`IkSolver::solve`] writing the joint vector into `out` (length dof), allocation-free.
    pub fn solve_into(
        &mut self,
        root_from_tool: &Isometry3<f64>,
        seed: &[f64],
        out: &mut [f64],
    ) -> Result<IkStats, IkError> {
        let dof = self.chain.robot_dof();
        let wrong = |got| {
            IkError::Robot(crate::RobotError::WrongDof {
                robot: self.robot_name.clone(),
                got,
                expected: dof,
            })
        };
        if seed.len() != dof {
            return Err(wrong(seed.len()));
        }
        if out.len() != dof {
            return Err(wrong(out.len()));
        }
        if let Some(i) = seed.iter().position(|v| !v.is_finite()) {
            return Err(IkError::Robot(crate::RobotError::NonFiniteJoint {
                robot: self.robot_name.clone(),
                joint: format!("#{i}"),
                value: seed[i],
            }));
        }
        let t = root_from_tool;
        if !(t.translation.vector.iter().all(|v| v.is_finite())
            && t.rotation.coords.iter().all(|v| v.is_finite()))
        {
            return Err(IkError::NonFiniteTarget {
                tip: self.chain.tip_link().to_string(),
            });
        }

        let mut rng = ChaCha8Rng::seed_from_u64(self.options.seed);
        let mut q = std::mem::take(&mut self.q);
        let mut q_best = std::mem::take(&mut self.q_best);
        q.copy_from_slice(seed);
        for (k, &qi) in self.chain_q.iter().enumerate() {
            q[qi] = clamp_joint(&self.limits[k], q[qi]);
        }
        q_best.copy_from_slice(&q);
        let mut best = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut iterations = 0;
        let mut restarts = 0;
        let mut converged = false;
        loop {
            let (ok, it, p_err, r_err) = self.attempt(t, &mut q);
            iterations += it;
            let score = p_err + self.options.orientation_weight_m_per_rad * r_err;
            if ok || score < best.0 {
                best = (score, p_err, r_err);
                q_best.copy_from_slice(&q);
            }
            if ok {
                converged = true;
                break;
            }
            if restarts >= self.options.max_restarts {
                break;
            }
            restarts += 1;
            for (k, &qi) in self.chain_q.iter().enumerate() {
                let (lo, hi) = self.limits[k].sampling_range();
                q[qi] = if hi > lo {
                    rng.random_range(lo..=hi)
                } else {
                    lo
                };
            }
        }
        // Continuous joints back into (-pi, pi].
        for (k, &qi) in self.chain_q.iter().enumerate() {
            if !self.limits[k].is_bounded() {
                q_best[qi] = wrap_angle(q_best[qi]);
            }
        }
        out.copy_from_slice(&q_best);
        self.q = q;
        self.q_best = q_best;
        Ok(IkStats {
            converged,
            iterations,
            restarts,
            position_error_m: best.1,
            orientation_error_rad: best.2,
        })
    }

    /// One LM descent from `q` (modified in place). Returns (converged, iterations,
    /// position error, orientation error).
    fn attempt(&mut self, target: &Isometry3<f64>, q: &mut [f64]) -> (bool, usize, f64, f64) {
        let w = self.options.orientation_weight_m_per_rad;
        let n = self.chain_q.len();
        let mut tip = self
            .chain
            .tip_pose_with_frames(q, &mut self.axes, &mut self.origins);
        let (mut e, mut p_err, mut r_err) = pose_error(target, &tip, w);
        let mut e_norm2 = e.norm_squared();
        let mut lambda = 1e-3;
        let mut need_jacobian = true;
        let mut q_try = std::mem::take(&mut self.q_try);
        let mut iterations = 0;
        let mut ok = p_err <= self.options.position_tolerance_m
            && r_err <= self.options.orientation_tolerance_rad;
        while !ok && iterations < self.options.max_iterations {
            iterations += 1;
            if need_jacobian {
                let p = tip.translation.vector;
                for i in 0..n {
                    let mut c = self.chain.column(i, &self.axes[i], &self.origins[i], &p);
                    for v in &mut c[3..] {
                        *v *= w;
                    }
                    self.columns[i] = c;
                }
                need_jacobian = false;
            }
            // A = J Jᵀ + λ I, 6×6.
            let mut a = Matrix6::<f64>::zeros();
            for c in &self.columns[..n] {
                let cv = Vector6::from_row_slice(c);
                a.ger(1.0, &cv, &cv, 1.0);
            }
            for d in 0..6 {
                a[(d, d)] += lambda;
            }
            let Some(chol) = a.cholesky() else {
                lambda = (lambda * 10.0).min(LAMBDA_MAX);
                continue;
            };
            let y = chol.solve(&e);
            q_try.copy_from_slice(q);
            for (i, c) in self.columns[..n].iter().enumerate() {
                let dq: f64 = c.iter().zip(y.iter()).map(|(a, b)| a * b).sum();
                let qi = self.chain_q[i];
                q_try[qi] = clamp_joint(&self.limits[i], q_try[qi] + dq);
            }
            let tip_try = self.chain.tip_pose(&q_try);
            let (e_try, p_try, r_try) = pose_error(target, &tip_try, w);
            let e_try_norm2 = e_try.norm_squared();
            if e_try_norm2 < e_norm2 {
                q.copy_from_slice(&q_try);
                tip = self
                    .chain
                    .tip_pose_with_frames(q, &mut self.axes, &mut self.origins);
                e = e_try;
                e_norm2 = e_try_norm2;
                p_err = p_try;
                r_err = r_try;
                need_jacobian = true;
                lambda = (lambda * 0.1).max(LAMBDA_MIN);
                ok = p_err <= self.options.position_tolerance_m
                    && r_err <= self.options.orientation_tolerance_rad;
            } else {
                lambda *= 10.0;
                if lambda > LAMBDA_MAX {
                    break; // stalled (at a joint limit or a local minimum)
                }
            }
        }
        self.q_try = q_try;
        (ok, iterations, p_err, r_err)
    }
}

/// `(e, |e_p|, |e_r|)` with `e = (p_t - p, w log(R_t Rᵀ))`.
#[inline]
fn pose_error(
    target: &Isometry3<f64>,
    current: &Isometry3<f64>,
    w: f64,
) -> (Vector6<f64>, f64, f64) {
    let dp = target.translation.vector - current.translation.vector;
    let dr: UnitQuaternion<f64> = target.rotation * current.rotation.inverse();
    let rot = dr.scaled_axis();
    let e = Vector6::new(dp.x, dp.y, dp.z, w * rot.x, w * rot.y, w * rot.z);
    (e, dp.norm(), rot.norm())
}

#[inline]
fn clamp_joint(limits: &JointLimits, v: f64) -> f64 {
    if limits.is_bounded() {
        v.clamp(limits.lower, limits.upper)
    } else {
        v
    }
}

fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

/// Position and orientation errors between two poses: (`|p_a - p_b|` m, rotation angle rad).
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_robots::{self, ARM_6R, SPATIAL_6};
    use nalgebra::Translation3;

    fn check_reached(
        robot: &Robot,
        tip: &str,
        tool: Option<&Isometry3<f64>>,
        q: &[f64],
        target: &Isometry3<f64>,
        o: &IkOptions,
    ) {
        let chain = robot.chain(tip, tool).unwrap();
        let (p, r) = pose_distance(&chain.tip_pose(q), target);
        assert!(
            p <= o.position_tolerance_m && r <= o.orientation_tolerance_rad,
            "{p} m {r} rad"
        );
    }

    #[test]
    fn round_trip_from_random_seeds_within_limits() {
        let robot = test_robots::load(ARM_6R);
        let options = IkOptions::default();
        let mut solver = IkSolver::new(&robot, "tcp", None, options).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for _ in 0..100 {
            let q_true = robot.random_configuration(&mut rng);
            let seed = robot.random_configuration(&mut rng);
            let target = robot.link_pose(&q_true, "tcp").unwrap();
            let s = solver.solve(&target, &seed).unwrap();
            assert!(s.stats.converged, "{:?}", s.stats);
            assert!(s.stats.position_error_m <= 1e-5 && s.stats.orientation_error_rad <= 1e-5);
            assert!(robot.within_limits(&s.q).unwrap());
            check_reached(&robot, "tcp", None, &s.q, &target, &options);
        }
    }

    #[test]
    fn tool_offset_and_prismatic_continuous_joints() {
        let robot = test_robots::load(SPATIAL_6);
        let tool = Isometry3::from_parts(
            Translation3::new(0.0, 0.02, 0.1),
            UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0),
        );
        let options = IkOptions::default();
        let target_link = "tool";
        let mut solver = IkSolver::new(&robot, target_link, Some(&tool), options).unwrap();
        let chain = robot.chain(target_link, Some(&tool)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..30 {
            let q_true = robot.random_configuration(&mut rng);
            let target = chain.tip_pose(&q_true);
            let s = solver
                .solve(&target, &robot.neutral_configuration())
                .unwrap();
            assert!(s.stats.converged, "{:?}", s.stats);
            check_reached(&robot, target_link, Some(&tool), &s.q, &target, &options);
            assert!(robot.within_limits(&s.q).unwrap());
            assert!(
                s.q[4].abs() <= std::f64::consts::PI,
                "continuous joint wrapped"
            );
        }
    }

    #[test]
    fn joint_limits_are_respected_for_targets_only_reachable_outside_them() {
        // Planar 2R limited to |q| <= 0.5: a target at q = (1.2, 0) is out of range.
        let xml = test_robots::PLANAR_2R
            .replace("lower=\"-3\" upper=\"3\"", "lower=\"-0.5\" upper=\"0.5\"");
        let robot = test_robots::load(&xml);
        let target = robot.link_pose(&[1.2, 0.0], "tip").unwrap();
        let options = IkOptions {
            max_restarts: 5,
            ..IkOptions::default()
        };
        let s = robot
            .solve_ik(
                &IkTarget {
                    tip_link: "tip".into(),
                    root_from_tip: target,
                    tip_from_tool: None,
                },
                &[0.0, 0.0],
                &options,
            )
            .unwrap();
        assert!(!s.stats.converged);
        assert_eq!(s.stats.restarts, 5);
        assert!(robot.within_limits(&s.q).unwrap(), "{:?}", s.q);
        // The best it can do is j1 at its upper limit.
        assert!((s.q[0] - 0.5).abs() < 1e-6, "{:?}", s.q);
        assert!(s.stats.position_error_m > 0.1);
    }

    #[test]
    fn same_request_same_answer_and_seed_changes_restarts() {
        let robot = test_robots::load(ARM_6R);
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let target = robot
            .link_pose(&robot.random_configuration(&mut rng), "tcp")
            .unwrap();
        let seed = robot.random_configuration(&mut rng);
        let o = IkOptions::default();
        let a = IkSolver::new(&robot, "tcp", None, o)
            .unwrap()
            .solve(&target, &seed)
            .unwrap();
        let mut solver = IkSolver::new(&robot, "tcp", None, o).unwrap();
        solver
            .solve(&robot.link_pose(&seed, "tcp").unwrap(), &seed)
            .unwrap(); // history
        let b = solver.solve(&target, &seed).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn invalid_requests_are_errors() {
        let robot = test_robots::load(ARM_6R);
        let bad = IkOptions {
            position_tolerance_m: 0.0,
            ..IkOptions::default()
        };
        let err = IkSolver::new(&robot, "tcp", None, bad)
            .unwrap_err()
            .to_string();
        assert!(err.contains("position_tolerance_m"), "{err}");
        assert!(IkSolver::new(&robot, "nope", None, IkOptions::default()).is_err());
        let mut s = IkSolver::new(&robot, "tcp", None, IkOptions::default()).unwrap();
        let err = s
            .solve(&Isometry3::identity(), &[0.0; 3])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("3 values") && err.contains("expected 6"),
            "{err}"
        );
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert!(matches!(
            s.solve(&nan, &[0.0; 6]),
            Err(IkError::NonFiniteTarget { .. })
        ));
    }
}
