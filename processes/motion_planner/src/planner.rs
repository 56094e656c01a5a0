//! The planner: joint goals, pose goals and grasp sequences, from a start state to a
//! time-parameterised trajectory.
//!
//! - **Joint goal:** start and goal checked, RRT-Connect in the arm's joint space (gripper
//!   held), shortcut smoothing, time parameterisation.
//! - **Pose goal:** collision-free IK solutions of the TCP pose (seeded from the start, then
//!   from random configurations, no restarts within a solve), the one nearest the start
//!   (Euclidean in joint space) becomes the joint goal.
//! - **Grasp sequence** ([`GraspGoal`]): `open` (the gripper opens to `width + open_margin`
//!   at the start), `transit` (joint-goal plan to the pre-grasp, `pregrasp_distance_m` back
//!   along `-approach`, with the pre-grasp IK seeded by the grasp's), `approach` (straight
//!   line to the grasp), `close` (gripper to `width - squeeze`), `lift` (straight line along
//!   the base's +z), `retreat` (straight line along `-approach`). From the approach on the
//!   contact links are exempt from environment checks. The motion stops between phases.

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot_model::{CollisionModel, IkOptions, IkSolver};

use crate::cartesian::{straight_line, tcp_pose};
use crate::checker::{ArmModel, CheckStats, CollisionChecker};
use crate::config::PlannerConfig;
use crate::environment::Environment;
use crate::error::PlanError;
use crate::rrt::{RrtOptions, RrtStats, Space, path_length, rrt_connect, shortcut};
use crate::timing::{JointLimits, TimedPoint, parameterize};

/// A grasp to execute: the TCP pose at the grasp (z along `approach`, y along the closing
/// direction), the approach direction and the object width, robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspGoal {
    /// `base_from_tcp` at the grasp.
    pub base_from_grasp: Isometry3<f64>,
    /// Unit approach direction (base frame); zero: the pose's z axis.
    pub approach: Vector3<f64>,
    /// Finger opening the object needs, m.
    pub width_m: f64,
}

/// A named part of a trajectory.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Phase {
    /// `transit`, `open`, `approach`, `close`, `lift`, `retreat`.
    pub name: &'static str,
    /// Start time, s.
    pub start_s: f64,
    /// End time, s.
    pub end_s: f64,
    /// Index of the phase's first waypoint in [`Plan::waypoints`].
    pub first_waypoint: usize,
    /// Index of its last waypoint.
    pub last_waypoint: usize,
}

/// What a plan did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PlanStats {
    /// Wall time of the whole plan, ms.
    pub planning_ms: f64,
    /// RRT-Connect of the (last) transit.
    pub rrt: RrtStats,
    /// Joint-space length of the RRT path before smoothing, rad.
    pub raw_length_rad: f64,
    /// After smoothing, rad.
    pub smoothed_length_rad: f64,
    /// Collision checker counters.
    pub checks: CheckStats,
    /// Time stretch of the parameterisation's check (1: none).
    pub stretch: f64,
}

/// A planned trajectory.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Plan {
    /// The trajectory joints' names (arm joints, then the gripper).
    pub joint_names: Vec<String>,
    /// The geometric path (trajectory-joint vectors), stops between phases.
    pub waypoints: Vec<Vec<f64>>,
    /// The time-parameterised trajectory.
    pub points: Vec<TimedPoint>,
    /// Its phases in order.
    pub phases: Vec<Phase>,
    /// Figures.
    pub stats: PlanStats,
}

impl Plan {
    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.t)
    }
}

/// The planner (see the module docs).
#[derive(Debug)]
pub struct Planner {
    arm: Arc<ArmModel>,
    checker: CollisionChecker,
    ik_goal: IkSolver,
    ik_step: IkSolver,
    config: PlannerConfig,
    limits: JointLimits,
}

struct ArmSpace<'a> {
    checker: &'a mut CollisionChecker,
    gripper: f64,
    limits: Vec<(f64, f64)>,
    a: Vec<f64>,
    b: Vec<f64>,
}

impl ArmSpace<'_> {
    fn fill(buf: &mut Vec<f64>, q: &[f64], gripper: f64) {
        buf.clear();
        buf.extend_from_slice(q);
        buf.push(gripper);
    }
}

impl Space for ArmSpace<'_> {
    fn dim(&self) -> usize {
        self.limits.len()
    }
    fn sample(&mut self, rng: &mut ChaCha8Rng, out: &mut [f64]) {
        for (v, (lo, hi)) in out.iter_mut().zip(&self.limits) {
            *v = rng.random_range(*lo..=*hi);
        }
    }
    fn valid(&mut self, q: &[f64]) -> bool {
        Self::fill(&mut self.a, q, self.gripper);
        self.checker.state_valid(&self.a)
    }
    fn motion_valid(&mut self, from: &[f64], to: &[f64]) -> bool {
        Self::fill(&mut self.a, from, self.gripper);
        Self::fill(&mut self.b, to, self.gripper);
        self.checker.motion_valid(&self.a, &self.b)
    }
}

impl Planner {
    /// A planner for `arm` (its trajectory joints as in `config`), with the robot's
    /// collision model (SRDF applied) and `tip_link` + `tip_from_tcp` as the TCP.
    pub fn new(
        arm: ArmModel,
        model: CollisionModel,
        tip_link: &str,
        tip_from_tcp: &Isometry3<f64>,
        config: PlannerConfig,
    ) -> Result<Self, PlanError> {
        config
            .validate()
            .map_err(|e| PlanError::Setup(e.to_string()))?;
        let arm = Arc::new(arm);
        let checker = CollisionChecker::new(
            arm.clone(),
            model,
            &config.collision,
            &config.grasp.contact_links,
        )?;
        let options = IkOptions {
            max_restarts: 0,
            ..IkOptions::default()
        };
        let ik_goal = IkSolver::new(&arm.robot, tip_link, Some(tip_from_tcp), options)
            .map_err(|e| PlanError::Setup(e.to_string()))?;
        let ik_step = ik_goal.clone();
        let l = &config.limits;
        let mut limits = JointLimits {
            lower: Vec::new(),
            upper: Vec::new(),
            max_velocity: Vec::new(),
            max_acceleration: Vec::new(),
        };
        for (name, &(lo, hi)) in arm.joint_names.iter().zip(&arm.limits) {
            let j = l.joints[name];
            limits.lower.push(lo);
            limits.upper.push(hi);
            limits.max_velocity.push(j.max_velocity * l.velocity_scale);
            limits
                .max_acceleration
                .push(j.max_acceleration * l.acceleration_scale);
        }
        Ok(Self {
            arm,
            checker,
            ik_goal,
            ik_step,
            config,
            limits,
        })
    }

    /// The arm model.
    pub fn arm(&self) -> &Arc<ArmModel> {
        &self.arm
    }

    /// The collision checker.
    pub fn checker(&mut self) -> &mut CollisionChecker {
        &mut self.checker
    }

    /// The configuration.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// The (scaled) limits of the time parameterisation.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// Replaces the environment.
    pub fn set_environment(&mut self, env: Arc<Environment>) {
        self.checker.set_environment(env);
    }

    /// `base_from_tcp` at trajectory-joint vector `cmd`.
    pub fn tcp_pose(&self, cmd: &[f64]) -> Isometry3<f64> {
        tcp_pose(&self.checker, &self.ik_step, cmd)
    }

    fn check_start(&mut self, start: &[f64]) -> Result<(), PlanError> {
        if start.len() != self.arm.dof() {
            return Err(PlanError::InvalidRequest(format!(
                "start has {} joints, expected {} ({:?})",
                start.len(),
                self.arm.dof(),
                self.arm.joint_names
            )));
        }
        if let Some(why) = self.checker.check_state(start)? {
            return Err(PlanError::StartInvalid(why));
        }
        Ok(())
    }

    fn rng(&self, salt: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(self.config.rrt.seed ^ salt.wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }

    /// The collision-free path (trajectory-joint vectors, `start` first) to `goal_arm`
    /// (arm joints; the gripper holds `start`'s value).
    fn transit(
        &mut self,
        start: &[f64],
        goal_arm: &[f64],
        stats: &mut PlanStats,
    ) -> Result<Vec<Vec<f64>>, PlanError> {
        let dof = self.arm.arm_dof;
        if goal_arm.len() != dof {
            return Err(PlanError::InvalidRequest(format!(
                "joint goal has {} values, expected {dof} arm joints",
                goal_arm.len()
            )));
        }
        let gripper = start[dof];
        let mut goal = goal_arm.to_vec();
        goal.push(gripper);
        if let Some(why) = self.checker.check_state(&goal)? {
            return Err(PlanError::GoalInvalid(why));
        }
        let mut rng = self.rng(hash(goal_arm));
        let r = &self.config.rrt;
        let options = RrtOptions {
            max_step: r.max_step_rad,
            max_samples: r.max_samples,
            timeout: Duration::from_millis(r.timeout_ms),
            try_direct: r.try_direct,
        };
        let s = &self.config.smoothing;
        let (attempts, budget) = (s.shortcut_attempts, Duration::from_millis(s.budget_ms));
        let mut space = ArmSpace {
            checker: &mut self.checker,
            gripper,
            limits: self.arm.limits[..dof].to_vec(),
            a: Vec::new(),
            b: Vec::new(),
        };
        let (path, rrt) = rrt_connect(&mut space, &start[..dof], goal_arm, &options, &mut rng);
        stats.rrt = rrt;
        let Some(path) = path else {
            return Err(PlanError::NoPath {
                samples: rrt.samples,
                elapsed_ms: rrt.elapsed_ms,
            });
        };
        stats.raw_length_rad = path_length(&path);
        let path = shortcut(&mut space, path, attempts, budget, &mut rng);
        stats.smoothed_length_rad = path_length(&path);
        Ok(path
            .into_iter()
            .map(|mut q| {
                q.push(gripper);
                q
            })
            .collect())
    }

    /// Time-parameterises each phase on its own (the motion stops between phases, so each
    /// gets its own check and stretch) and joins them.
    fn finish(
        &self,
        t0: Instant,
        mut stats: PlanStats,
        waypoints: Vec<Vec<f64>>,
        phases: Vec<(&'static str, usize, usize)>,
    ) -> Result<Plan, PlanError> {
        let max = shared_types::MAX_TRAJECTORY_POINTS;
        let period = self.config.limits.sample_period_s;
        let time_phase = |a: usize, b: usize, budget: usize| {
            let wps = &waypoints[a..=b];
            let mut stops = vec![false; wps.len()];
            stops[0] = true;
            stops[wps.len() - 1] = true;
            parameterize(wps, &stops, &self.limits, period, budget)
        };
        let mut parts = phases
            .iter()
            .map(|&(_, a, b)| time_phase(a, b, max))
            .collect::<Result<Vec<_>, _>>()?;
        let count = |parts: &[crate::timing::Timed]| {
            parts.iter().map(|p| p.points.len()).sum::<usize>() + 1 - parts.len()
        };
        if count(&parts) > max {
            // Share the message's points in proportion to the phases' durations.
            let total: f64 = parts
                .iter()
                .map(|p| p.points.last().map_or(0.0, |x| x.t))
                .sum();
            let spare = max - 2 * parts.len();
            for (part, &(_, a, b)) in parts.iter_mut().zip(&phases) {
                let d = part.points.last().map_or(0.0, |x| x.t);
                let budget = 8.max((spare as f64 * d / total.max(1e-9)).floor() as usize);
                *part = time_phase(a, b, budget)?;
            }
            if count(&parts) > max {
                return Err(PlanError::Timing(format!(
                    "the trajectory needs {} points, a JointTrajectory holds {max}",
                    count(&parts)
                )));
            }
        }
        let mut points: Vec<TimedPoint> = Vec::new();
        let mut out_phases = Vec::with_capacity(phases.len());
        let mut offset = 0.0;
        stats.stretch = 1.0;
        for (part, &(name, a, b)) in parts.into_iter().zip(&phases) {
            stats.stretch = stats.stretch.max(part.stretch);
            let duration = part.points.last().map_or(0.0, |x| x.t);
            let skip = usize::from(!points.is_empty());
            points.extend(part.points.into_iter().skip(skip).map(|mut p| {
                p.t += offset;
                p
            }));
            out_phases.push(Phase {
                name,
                start_s: offset,
                end_s: offset + duration,
                first_waypoint: a,
                last_waypoint: b,
            });
            offset += duration;
        }
        stats.checks = self.checker.stats();
        stats.planning_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok(Plan {
            joint_names: self.arm.joint_names.clone(),
            waypoints,
            points,
            phases: out_phases,
            stats,
        })
    }

    /// Plans from `start` (trajectory joints) to the arm configuration `goal_arm`.
    pub fn plan_to_joints(&mut self, start: &[f64], goal_arm: &[f64]) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        self.checker.reset_stats();
        self.checker.set_contact_mode(false);
        self.check_start(start)?;
        let mut stats = PlanStats::default();
        let path = self.transit(start, goal_arm, &mut stats)?;
        let last = path.len() - 1;
        self.finish(t0, stats, path, vec![("transit", 0, last)])
    }

    /// Collision-free IK solutions of `base_from_tcp` (trajectory joints, the gripper at
    /// `near`'s value), nearest to `near` first; `what` names the pose in errors.
    pub fn ik_solutions(
        &mut self,
        base_from_tcp: &Isometry3<f64>,
        near: &[f64],
        what: &str,
    ) -> Result<Vec<Vec<f64>>, PlanError> {
        let dof = self.arm.dof();
        let mut rng = self.rng(hash(base_from_tcp.translation.vector.as_slice()) ^ 0x1c);
        let mut found: Vec<Vec<f64>> = Vec::new();
        let mut last_reason = String::from("IK did not converge");
        let mut seed_full = Vec::new();
        let mut full = vec![0.0; self.arm.robot.dof()];
        for attempt in 0..self.config.ik.attempts {
            if found.len() >= self.config.ik.solutions {
                break;
            }
            let mut seed = near.to_vec();
            if attempt > 0 {
                for (v, (lo, hi)) in seed.iter_mut().zip(&self.arm.limits).take(dof - 1) {
                    *v = rng.random_range(*lo..=*hi);
                }
            }
            self.arm.full_q(&seed, &mut seed_full);
            let st = self
                .ik_goal
                .solve_into(base_from_tcp, &seed_full, &mut full)
                .map_err(|e| PlanError::Robot(e.to_string()))?;
            if !st.converged {
                continue;
            }
            let mut q = self.arm.from_full(&full);
            q[dof - 1] = near[dof - 1];
            if found
                .iter()
                .any(|f| crate::rrt::distance(&f[..dof - 1], &q[..dof - 1]) < 1e-3)
            {
                continue;
            }
            match self.checker.check_state(&q)? {
                None => found.push(q),
                Some(why) => last_reason = why,
            }
        }
        if found.is_empty() {
            return Err(PlanError::NoIk {
                what: what.into(),
                detail: last_reason,
            });
        }
        let d = |q: &Vec<f64>| crate::rrt::distance(&q[..dof - 1], &near[..dof - 1]);
        found.sort_by(|a, b| d(a).total_cmp(&d(b)));
        Ok(found)
    }

    /// Plans from `start` to a TCP pose (base frame).
    pub fn plan_to_pose(
        &mut self,
        start: &[f64],
        base_from_tcp: &Isometry3<f64>,
    ) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        self.checker.reset_stats();
        self.checker.set_contact_mode(false);
        self.check_start(start)?;
        let goals = self.ik_solutions(base_from_tcp, start, "goal")?;
        let dof = self.arm.arm_dof;
        let mut stats = PlanStats::default();
        let mut last_err = None;
        for g in goals {
            match self.transit(start, &g[..dof], &mut stats) {
                Ok(path) => {
                    let last = path.len() - 1;
                    return self.finish(t0, stats, path, vec![("transit", 0, last)]);
                }
                Err(e) => last_err = Some(e),
            }
        }
        Err(last_err.expect("at least one IK solution"))
    }

    /// Plans the grasp sequence (module docs) from `start`.
    pub fn plan_grasp(&mut self, start: &[f64], grasp: &GraspGoal) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        self.checker.reset_stats();
        self.checker.set_contact_mode(false);
        self.check_start(start)?;
        let g = &self.config.grasp;
        let approach = if grasp.approach.norm() > 1e-9 {
            grasp.approach.normalize()
        } else {
            grasp.base_from_grasp.rotation * Vector3::z()
        };
        if !(grasp.width_m.is_finite() && grasp.width_m >= 0.0) {
            return Err(PlanError::InvalidRequest(format!(
                "grasp width {} m: expected a finite value >= 0",
                grasp.width_m
            )));
        }
        let dof = self.arm.dof();
        let (g_lo, g_hi) = self.arm.limits[dof - 1];
        // The gripper's targets stay a hair inside its travel: a target on the limit itself
        // comes out a rounding error beyond it in the trajectory message, and the arm driver
        // (rightly) refuses any sample past a limit.
        let inset = 1e-4 * (g_hi - g_lo);
        let (g_lo, g_hi) = (g_lo + inset, g_hi - inset);
        // The gripper joint is one finger's travel: half the opening.
        let open = (0.5 * (grasp.width_m + g.open_margin_m)).clamp(g_lo, g_hi);
        let closed = (0.5 * (grasp.width_m - g.close_squeeze_m)).clamp(g_lo, g_hi);
        if 2.0 * g_hi < grasp.width_m {
            return Err(PlanError::InvalidRequest(format!(
                "grasp width {} m exceeds the gripper's opening {} m",
                grasp.width_m,
                2.0 * g_hi
            )));
        }
        let shift = |pose: &Isometry3<f64>, d: Vector3<f64>| {
            Isometry3::from_parts(
                Translation3::from(pose.translation.vector + d),
                pose.rotation,
            )
        };
        let grasp_pose = grasp.base_from_grasp;
        let pregrasp = shift(&grasp_pose, -approach * g.pregrasp_distance_m);
        let lifted = shift(&grasp_pose, Vector3::z() * g.lift_distance_m);
        let retreated = shift(&lifted, -approach * g.retreat_distance_m);
        let cart = self.config.cartesian.clone();

        let mut waypoints: Vec<Vec<f64>> = vec![start.to_vec()];
        let mut phases: Vec<(&'static str, usize, usize)> = Vec::new();
        // open: the gripper opens where the arm is.
        let mut opened = start.to_vec();
        opened[dof - 1] = open;
        if (open - start[dof - 1]).abs() > 1e-9 {
            if !self.checker.motion_valid(start, &opened) {
                let why = self.checker.check_state(&opened)?.unwrap_or_default();
                return Err(PlanError::StartInvalid(format!(
                    "the gripper cannot open to {:.3} m here: {why}",
                    2.0 * open
                )));
            }
            waypoints.push(opened.clone());
            phases.push(("open", 0, 1));
        }
        // transit to the pre-grasp: IK seeded near the start; the pre-grasp must then reach
        // the grasp along a straight line, so try the solutions until one does.
        let mut stats = PlanStats::default();
        let candidates = self.ik_solutions(&pregrasp, &opened, "pre-grasp")?;
        let mut chosen = None;
        let mut last_err = None;
        for q_pre in candidates {
            self.checker.set_contact_mode(true);
            let approach_path = straight_line(
                &mut self.checker,
                &mut self.ik_step,
                &q_pre,
                &grasp_pose,
                &cart,
                "approach",
            );
            self.checker.set_contact_mode(false);
            match approach_path {
                Ok(a) => {
                    chosen = Some((q_pre, a));
                    break;
                }
                Err(e) => last_err = Some(e),
            }
        }
        let Some((q_pre, approach_path)) = chosen else {
            return Err(last_err.expect("at least one candidate"));
        };
        let first = waypoints.len() - 1;
        let transit = self.transit(&opened, &q_pre[..dof - 1], &mut stats)?;
        waypoints.extend(transit.into_iter().skip(1));
        phases.push(("transit", first, waypoints.len() - 1));
        // approach
        let first = waypoints.len() - 1;
        waypoints.extend(approach_path);
        phases.push(("approach", first, waypoints.len() - 1));
        self.checker.set_contact_mode(true);
        let result = (|| {
            // close
            let first = waypoints.len() - 1;
            let mut closed_q = waypoints[first].clone();
            closed_q[dof - 1] = closed;
            if !self.checker.motion_valid(&waypoints[first], &closed_q) {
                let why = self.checker.check_state(&closed_q)?.unwrap_or_default();
                return Err(PlanError::Cartesian {
                    segment: "close".into(),
                    fraction: 0.0,
                    reason: why,
                });
            }
            waypoints.push(closed_q);
            phases.push(("close", first, waypoints.len() - 1));
            for (name, target) in [("lift", lifted), ("retreat", retreated)] {
                let first = waypoints.len() - 1;
                let from = waypoints[first].clone();
                let seg = straight_line(
                    &mut self.checker,
                    &mut self.ik_step,
                    &from,
                    &target,
                    &cart,
                    name,
                )?;
                waypoints.extend(seg);
                phases.push((name, first, waypoints.len() - 1));
            }
            Ok(())
        })();
        self.checker.set_contact_mode(false);
        result?;
        self.finish(t0, stats, waypoints, phases)
    }

    /// A configuration drawn uniformly within the arm's limits that is collision-free (the
    /// gripper at `gripper`), or `None` after `attempts` draws.
    pub fn random_valid_configuration(
        &mut self,
        rng: &mut ChaCha8Rng,
        gripper: f64,
        attempts: usize,
    ) -> Option<Vec<f64>> {
        let dof = self.arm.arm_dof;
        for _ in 0..attempts {
            let mut q: Vec<f64> = self.arm.limits[..dof]
                .iter()
                .map(|(lo, hi)| rng.random_range(*lo..=*hi))
                .collect();
            q.push(gripper);
            if self.checker.state_valid(&q) {
                return Some(q);
            }
        }
        None
    }
}

fn hash(v: &[f64]) -> u64 {
    v.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, x| {
        (h ^ x.to_bits()).wrapping_mul(0x0100_0000_01b3)
    })
}
