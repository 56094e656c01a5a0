//! Validation of antipodal candidates on the robot (paper section III-E): IK for the grasp
//! and its pre-grasp pose within joint limits, free of self-collision and of collision with the
//! map, then ranked by `Q_grasp` ([`crate::ranking`]).

use std::time::{Duration, Instant};

use nalgebra::{
    DMatrix, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use robot_model::{CollisionModel, CollisionOptions, IkOptions, IkSolver, Robot};
use serde::Deserialize;

use crate::candidates::Candidate;
use crate::hand::HandGeometry;
use crate::ranking::{RankingWeights, ScoreTerms, q_com, q_grasp, q_lim, q_sing};

/// Settings of the validation (config `[validation]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationParams {
    /// Pre-grasp stand-off along `-approach`, m.
    pub pregrasp_distance: f64,
    /// Minimum distance between the arm's links and the map, m.
    pub map_clearance: f64,
    /// Minimum distance of the hand body links (`palm_links`) to the map, m: they work close
    /// to the object; the hand search already kept `clearance` on the downsampled cloud.
    pub palm_clearance: f64,
    /// Links of the hand body.
    pub palm_links: Vec<String>,
    /// Map points farther than this from the robot base are ignored, m.
    pub map_radius: f64,
    /// The map is downsampled to voxels of this edge for the collision checks, m (the
    /// clearances absorb the half-diagonal).
    pub map_voxel: f64,
    /// Candidates tried at most (best `Q_GPD` first).
    pub max_tried: usize,
    /// Stop once this many valid grasps are found.
    pub max_valid: usize,
    /// Time budget of the validation, ms.
    pub budget_ms: u64,
    /// Links that do not count for map collisions (the fingers, checked by the hand search).
    pub finger_links: Vec<String>,
    /// Prismatic finger joints set to half the opening.
    pub finger_joints: Vec<String>,
    /// Finger opening margin on each side, m.
    pub finger_margin: f64,
    /// IK restarts per pose (an unreachable candidate should not eat the budget; the seed is
    /// the current configuration, from which reachable grasps converge at once).
    pub ik_max_restarts: usize,
}

impl Default for ValidationParams {
    fn default() -> Self {
        Self {
            pregrasp_distance: 0.10,
            map_clearance: 0.01,
            palm_clearance: 0.001,
            palm_links: vec!["gripper_base_link".into()],
            map_radius: 1.5,
            map_voxel: 0.01,
            max_tried: 200,
            max_valid: 32,
            budget_ms: 150,
            finger_links: vec!["finger_left_link".into(), "finger_right_link".into()],
            finger_joints: vec!["finger_left_joint".into(), "finger_right_joint".into()],
            finger_margin: 0.01,
            ik_max_restarts: 10,
        }
    }
}

/// Why candidates were dropped.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Rejections {
    /// No IK solution for the grasp or the pre-grasp.
    pub ik: u32,
    /// A solution outside the joint limits.
    pub limits: u32,
    /// Self-collision or collision with the map.
    pub collision: u32,
    /// Not tried (budget or `max_tried` reached).
    pub untried: u32,
    /// Passed IK, limits and collisions but refused by the last check (the motion planner).
    pub refused: u32,
    /// Of the collisions: self-collisions.
    pub self_collision: u32,
    /// Of the collisions with the map: how often each link was the one too close.
    pub map_collision_links: std::collections::BTreeMap<String, u32>,
}

/// A candidate that passed, with everything the motion planner and the operator need.
#[derive(Debug, Clone)]
pub struct ValidGrasp {
    /// The candidate (in the robot base frame).
    pub candidate: Candidate,
    /// `base_from_tcp` at the grasp.
    pub base_from_grasp: Isometry3<f64>,
    /// `base_from_tcp` at the pre-grasp.
    pub base_from_pregrasp: Isometry3<f64>,
    /// Joint solution at the grasp (robot order, fingers open).
    pub q_grasp: Vec<f64>,
    /// Joint solution at the pre-grasp.
    pub q_pregrasp: Vec<f64>,
    /// Ranking terms.
    pub terms: ScoreTerms,
}

/// Setup errors.
#[derive(Debug, thiserror::Error)]
pub enum ValidateError {
    /// The robot model cannot be used.
    #[error("robot model: {0}")]
    Robot(String),
}

/// What a [`GraspValidator`] needs besides the robot.
#[derive(Debug, Clone)]
pub struct ValidatorSetup<'a> {
    /// Link carrying the TCP (the flange).
    pub tip: &'a str,
    /// `tip_from_tcp`.
    pub tip_from_tcp: Isometry3<f64>,
    /// SRDF with the disabled collision pairs (default: adjacent links).
    pub srdf: Option<&'a std::path::Path>,
    /// IK settings.
    pub ik: IkOptions,
    /// The hand.
    pub hand: HandGeometry,
    /// Validation settings.
    pub params: ValidationParams,
    /// Ranking weights.
    pub weights: RankingWeights,
}

/// Validates and ranks candidates on one robot.
pub struct GraspValidator<'r> {
    robot: &'r Robot,
    collision: CollisionModel,
    ik: IkSolver,
    tip: String,
    tip_from_tcp: Isometry3<f64>,
    hand: HandGeometry,
    params: ValidationParams,
    weights: RankingWeights,
    finger_q: Vec<usize>,
    arm_q: Vec<usize>,
    limits: Vec<(f64, f64)>,
    finger_link_ids: Vec<usize>,
}

impl core::fmt::Debug for GraspValidator<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("GraspValidator")
            .field("tip", &self.tip)
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

/// The last check's answer on a grasp that passed validation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Offer it.
    Accept,
    /// Drop it.
    Refuse,
    /// Drop it and validate no more (the check's budget is spent).
    Stop,
}

/// Why one candidate pose failed validation.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Failure {
    Ik,
    Limits,
    SelfCollision,
    /// The link that came too close to the map.
    Map(String),
}

/// `c` turned half a turn about its approach: closing and hand axis reversed, contacts
/// swapped (the same grasp of a symmetric parallel gripper, the wrist on the other side).
pub fn flipped(c: &Candidate) -> Candidate {
    Candidate {
        closing: -c.closing,
        hand_axis: -c.hand_axis,
        contacts: [c.contacts[1], c.contacts[0]],
        ..c.clone()
    }
}

/// The TCP pose of a candidate: origin between the fingers at half the finger length,
/// z along `approach`, y along `closing` (the TCP convention of `config/robots/*.toml`).
pub fn tcp_pose(c: &Candidate, hand: &HandGeometry) -> Isometry3<f64> {
    let z = c.approach;
    let y = c.closing;
    let x = y.cross(&z);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let origin = c.base + c.approach * (hand.hand_depth / 2.0);
    Isometry3::from_parts(
        Translation3::from(origin.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

impl<'r> GraspValidator<'r> {
    /// A validator for `robot` as its robot config (`config`, read from `config_path`)
    /// describes it: the TCP, the SRDF (relative to the config's folder), the IK settings.
    pub fn for_robot_config(
        robot: &'r Robot,
        config: &robot_model::RobotConfig,
        config_path: &std::path::Path,
        hand: HandGeometry,
        params: ValidationParams,
        weights: RankingWeights,
    ) -> Result<Self, ValidateError> {
        let srdf = config.srdf.as_ref().map(|s| {
            config_path
                .parent()
                .unwrap_or(std::path::Path::new("."))
                .join(s)
        });
        Self::new(
            robot,
            ValidatorSetup {
                tip: &config.tcp.parent_link,
                tip_from_tcp: config.tcp.isometry(),
                srdf: srdf.as_deref(),
                ik: config.ik.options(),
                hand,
                params,
                weights,
            },
        )
    }

    /// A validator for `robot` as described by `setup`.
    pub fn new(robot: &'r Robot, setup: ValidatorSetup<'_>) -> Result<Self, ValidateError> {
        let ValidatorSetup {
            tip,
            tip_from_tcp,
            srdf,
            ik,
            hand,
            params,
            weights,
        } = setup;
        let err = |e: &dyn std::fmt::Display| ValidateError::Robot(e.to_string());
        let mut collision =
            CollisionModel::new(robot, &CollisionOptions::default()).map_err(|e| err(&e))?;
        if let Some(s) = srdf {
            collision
                .set_disabled_pairs_from_srdf(robot, s)
                .map_err(|e| err(&e))?;
        }
        let ik = IkOptions {
            max_restarts: params.ik_max_restarts,
            ..ik
        };
        let solver = IkSolver::new(robot, tip, Some(&tip_from_tcp), ik).map_err(|e| err(&e))?;
        let names = robot.joint_names();
        let finger_q = params
            .finger_joints
            .iter()
            .map(|j| {
                names
                    .iter()
                    .position(|n| n == j)
                    .ok_or_else(|| ValidateError::Robot(format!("no finger joint {j:?}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let arm_q: Vec<usize> = solver.chain().q_indices().collect();
        let all = robot.joint_limits();
        let limits = arm_q
            .iter()
            .map(|&i| (all[i].lower, all[i].upper))
            .collect();
        let finger_link_ids = robot
            .links()
            .iter()
            .enumerate()
            .filter(|(_, l)| params.finger_links.contains(&l.name))
            .map(|(i, _)| i)
            .collect();
        Ok(Self {
            robot,
            collision,
            ik: solver,
            tip: tip.into(),
            tip_from_tcp,
            hand,
            params,
            weights,
            finger_q,
            arm_q,
            limits,
            finger_link_ids,
        })
    }

    fn open_fingers(&self, q: &mut [f64], width: f64) {
        let limits = self.robot.joint_limits();
        for &i in &self.finger_q {
            q[i] = limits[i].clamp(width / 2.0 + self.params.finger_margin);
        }
    }

    /// Why a configuration collides, if it does.
    fn collision(&self, q: &[f64], map: &[Point3<f64>]) -> Option<Failure> {
        if self
            .collision
            .in_self_collision(self.robot, q)
            .unwrap_or(true)
        {
            return Some(Failure::SelfCollision);
        }
        if map.is_empty() {
            return None;
        }
        match self.collision.distance_to_points(self.robot, q, map) {
            Ok(d) => d
                .iter()
                .filter(|l| !self.finger_link_ids.contains(&l.link))
                .find(|l| {
                    let clearance = if self.params.palm_links.contains(&l.link_name) {
                        self.params.palm_clearance
                    } else {
                        self.params.map_clearance
                    };
                    l.colliding || l.distance_m < clearance
                })
                .map(|l| Failure::Map(l.link_name.clone())),
            Err(_) => Some(Failure::SelfCollision),
        }
    }

    /// IK, limits and collisions of one candidate (TCP pose from [`tcp_pose`]).
    fn check_one(
        &mut self,
        c: &Candidate,
        map: &[Point3<f64>],
        seed: &[f64],
    ) -> Result<ValidGrasp, Failure> {
        let grasp = tcp_pose(c, &self.hand);
        let pregrasp = Isometry3::from_parts(
            Translation3::from(
                grasp.translation.vector - c.approach * self.params.pregrasp_distance,
            ),
            grasp.rotation,
        );
        let pre = self.ik.solve(&pregrasp, seed).map_err(|_| Failure::Ik)?;
        if !pre.stats.converged {
            return Err(Failure::Ik);
        }
        let at = self.ik.solve(&grasp, &pre.q).map_err(|_| Failure::Ik)?;
        if !at.stats.converged {
            return Err(Failure::Ik);
        }
        let (mut q_pre, mut q_at) = (pre.q, at.q);
        self.open_fingers(&mut q_pre, c.width);
        self.open_fingers(&mut q_at, c.width);
        if !self.robot.within_limits(&q_pre).unwrap_or(false)
            || !self.robot.within_limits(&q_at).unwrap_or(false)
        {
            return Err(Failure::Limits);
        }
        if let Some(f) = self
            .collision(&q_pre, map)
            .or_else(|| self.collision(&q_at, map))
        {
            return Err(f);
        }
        let terms = self.score(c, &q_at);
        Ok(ValidGrasp {
            candidate: c.clone(),
            base_from_grasp: grasp,
            base_from_pregrasp: pregrasp,
            q_grasp: q_at,
            q_pregrasp: q_pre,
            terms,
        })
    }

    /// Validates `candidates` (robot base frame, best `Q_GPD` first) against the map points
    /// (robot base frame), with IK seeded from `seed` (current joint positions). Returns the
    /// valid grasps ranked by `Q_grasp`, best first, and the rejection counts.
    pub fn validate(
        &mut self,
        candidates: &[Candidate],
        map: &[Point3<f64>],
        seed: &[f64],
    ) -> (Vec<ValidGrasp>, Rejections) {
        self.validate_with(candidates, map, seed, &mut |_| Verdict::Accept)
    }

    /// [`GraspValidator::validate`] with a last check of each grasp that passed (e.g. the
    /// motion planner's, [`crate::plan_check`]): `Refuse` drops it (counted in
    /// `rejections.refused`), `Stop` drops it and ends the validation (the rest untried).
    pub fn validate_with(
        &mut self,
        candidates: &[Candidate],
        map: &[Point3<f64>],
        seed: &[f64],
        last: &mut dyn FnMut(&ValidGrasp) -> Verdict,
    ) -> (Vec<ValidGrasp>, Rejections) {
        let started = Instant::now();
        let budget = Duration::from_millis(self.params.budget_ms);
        let near: Vec<Point3<f64>> = map
            .iter()
            .copied()
            .filter(|p| p.coords.norm() <= self.params.map_radius)
            .collect();
        let map = crate::cloud::voxelize(&near, self.params.map_voxel);
        let mut rej = Rejections::default();
        let mut valid = Vec::new();
        for (i, c) in candidates.iter().enumerate() {
            if i >= self.params.max_tried
                || valid.len() >= self.params.max_valid
                || started.elapsed() > budget
            {
                rej.untried = (candidates.len() - i) as u32;
                break;
            }
            // A parallel gripper grasps the same way turned half a turn about the approach:
            // the wrist (and the camera on it) is then on the other side. Both are tried;
            // each one that passes is offered (the ranking and the planner pick).
            let mut first_failure = None;
            let mut passed = false;
            let mut stop = false;
            for variant in [c.clone(), flipped(c)] {
                match self.check_one(&variant, &map, seed) {
                    Ok(g) => {
                        passed = true;
                        match last(&g) {
                            Verdict::Accept => valid.push(g),
                            Verdict::Refuse => rej.refused += 1,
                            Verdict::Stop => {
                                stop = true;
                                break;
                            }
                        }
                    }
                    Err(why) => {
                        first_failure.get_or_insert(why);
                    }
                }
            }
            if stop {
                rej.untried = (candidates.len() - i) as u32;
                break;
            }
            if !passed {
                match first_failure {
                    Some(Failure::Ik) => rej.ik += 1,
                    Some(Failure::Limits) => rej.limits += 1,
                    Some(Failure::SelfCollision) => {
                        rej.collision += 1;
                        rej.self_collision += 1;
                    }
                    Some(Failure::Map(link)) => {
                        rej.collision += 1;
                        *rej.map_collision_links.entry(link).or_insert(0) += 1;
                    }
                    None => {}
                }
            }
        }
        valid.sort_by(|a, b| b.terms.q_grasp.total_cmp(&a.terms.q_grasp));
        (valid, rej)
    }

    /// The ranking terms at configuration `q` for candidate `c`.
    pub fn score(&self, c: &Candidate, q: &[f64]) -> ScoreTerms {
        let (j, _) = self.ik.chain().jacobian(q);
        let j = DMatrix::from_fn(6, j.ncols(), |r, k| j[(r, k)]);
        let com = self
            .robot
            .center_of_mass(q)
            .unwrap_or_else(|_| Point3::origin());
        let arm: Vec<f64> = self.arm_q.iter().map(|&i| q[i]).collect();
        q_grasp(
            c.q_gpd,
            q_com(&com),
            q_lim(&arm, &self.limits, self.weights.lorentz_scale),
            q_sing(&j),
            &self.weights,
        )
    }

    /// The TCP offset on the tip link.
    pub fn tip_from_tcp(&self) -> &Isometry3<f64> {
        &self.tip_from_tcp
    }
}

/// A candidate expressed in another frame: `b_from_a` applied to a candidate given in `a`.
pub fn transform_candidate(b_from_a: &Isometry3<f64>, c: &Candidate) -> Candidate {
    let v = |v: &Vector3<f64>| b_from_a.rotation * v;
    let p = |p: &Point3<f64>| b_from_a * p;
    Candidate {
        position: p(&c.position),
        approach: v(&c.approach),
        closing: v(&c.closing),
        hand_axis: v(&c.hand_axis),
        base: p(&c.base),
        image_base: p(&c.image_base),
        contacts: [p(&c.contacts[0]), p(&c.contacts[1])],
        ..c.clone()
    }
}
