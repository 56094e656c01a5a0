//! The configuration-space collision checker: robot self-collision and robot against the
//! environment, for single configurations and for straight joint-space edges.
//!
//! # Robot geometry
//!
//! Every collision geometry of the robot model ([`robot_model::CollisionModel`]) is covered
//! by spheres fixed in its link: a ball is itself; a cylinder or capsule gets a row of
//! spheres along its axis, spaced `sphere_spacing * radius`, each of radius
//! `sqrt(r^2 + (s/2)^2)`; a box (and any other shape, via its bounding box) is cut into
//! sub-boxes whose edge is about `sphere_spacing` times its smallest edge, each covered by its
//! circumscribed sphere. The spheres contain the geometry, so a check on them is
//! conservative.
//!
//! # Checks
//!
//! - **Environment:** sphere `(c, r)` of link `L` is free when the environment's distance
//!   lower bound at `c` ([`Environment::lower_bound`]) is at least `r + padding(L)`.
//!   Links listed as exempt (the base) are not checked; in contact mode
//!   ([`CollisionChecker::set_contact_mode`]) the grasp's contact links are not either.
//! - **Self:** the geometry pairs of the robot model (SRDF disabled pairs removed) are
//!   filtered by bounding spheres, then by the covering spheres; a pair whose spheres
//!   overlap is decided by the exact parry query of the two shapes
//!   ([`robot_model::collision::shape_signed_distance`]).
//! - **Edges:** `a -> b` is sampled so that no sphere centre moves more than `edge_step_m`
//!   between samples. The bound is `sum_i R_i |b_i - a_i|`, with `R_i` the largest distance
//!   from joint `i` to any sphere centre it moves (summing the fixed offsets of the chain:
//!   valid in every configuration). Samples are visited in bisection order, so that a
//!   colliding edge fails early. With `edge_step_m <= 2 * padding_m` the environment check is
//!   continuous (the robot keeps `padding - edge_step/2 >= 0` between samples); the
//!   self-collision check holds at the samples.

use std::sync::Arc;

use nalgebra::{Isometry3, Vector3};
use robot_model::collision::shape_signed_distance;
use robot_model::parry_bridge::vector_from_parry;
use robot_model::{CollisionModel, JointKind, Robot};

use crate::config::CollisionSection;
use crate::environment::Environment;
use crate::error::PlanError;

/// The robot as the planner sees it: the trajectory joints (arm joints, then the gripper)
/// mapped into the robot model's joint vector.
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// The robot model.
    pub robot: Robot,
    /// Names of the trajectory joints (arm joints, then the gripper).
    pub joint_names: Vec<String>,
    /// Robot joint-vector index of each trajectory joint.
    pub q_index: Vec<usize>,
    /// Number of arm joints (the trajectory joints before the gripper).
    pub arm_dof: usize,
    /// Position limits of the trajectory joints, `(lower, upper)`.
    pub limits: Vec<(f64, f64)>,
    /// Mimic followers: (robot index, leader's trajectory index, multiplier, offset).
    mimic: Vec<(usize, usize, f64, f64)>,
    /// The full joint vector for joints that are neither trajectory joints nor followers.
    template: Vec<f64>,
}

impl ArmModel {
    /// Maps `joint_names` (arm joints, then the gripper) into `robot`.
    pub fn new(robot: Robot, joint_names: &[String]) -> Result<Self, PlanError> {
        let mut q_index = Vec::new();
        let limits_all = robot.joint_limits();
        let mut limits = Vec::new();
        for name in joint_names {
            let qi = robot
                .q_index(name)
                .map_err(|e| PlanError::Setup(format!("trajectory joint `{name}`: {e}")))?;
            let (lo, hi) = limits_all[qi].sampling_range();
            q_index.push(qi);
            limits.push((lo, hi));
        }
        let mut mimic = Vec::new();
        for (qi, m, leader) in robot.mimic_joints() {
            if let Some(t) = q_index.iter().position(|&x| x == leader) {
                mimic.push((qi, t, m.multiplier, m.offset));
            }
        }
        let template = robot.neutral_configuration();
        Ok(Self {
            arm_dof: joint_names.len().saturating_sub(1),
            joint_names: joint_names.to_vec(),
            q_index,
            limits,
            mimic,
            template,
            robot,
        })
    }

    /// Number of trajectory joints.
    pub fn dof(&self) -> usize {
        self.q_index.len()
    }

    /// Writes the robot joint vector of trajectory-joint vector `cmd` into `full`.
    #[inline]
    pub fn full_q(&self, cmd: &[f64], full: &mut Vec<f64>) {
        full.clear();
        full.extend_from_slice(&self.template);
        for (&qi, &v) in self.q_index.iter().zip(cmd) {
            full[qi] = v;
        }
        for &(qi, t, m, o) in &self.mimic {
            full[qi] = m * cmd[t] + o;
        }
    }

    /// The trajectory-joint vector of a robot joint vector.
    pub fn from_full(&self, full: &[f64]) -> Vec<f64> {
        self.q_index.iter().map(|&qi| full[qi]).collect()
    }

    /// Whether `cmd` lies within the position limits.
    pub fn within_limits(&self, cmd: &[f64]) -> bool {
        cmd.iter()
            .zip(&self.limits)
            .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
    }
}

#[derive(Debug, Clone, Copy)]
struct Sphere {
    link: usize,
    centre: Vector3<f64>,
    radius: f64,
    padding: f64,
}

/// Counters of a checker.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CheckStats {
    /// Configurations checked.
    pub states: u64,
    /// Exact self-collision pair queries.
    pub exact_pairs: u64,
}

/// The collision checker (see the module docs).
#[derive(Debug, Clone)]
pub struct CollisionChecker {
    arm: Arc<ArmModel>,
    model: CollisionModel,
    spheres: Vec<Sphere>,
    /// Sphere range of each geometry.
    geom_spheres: Vec<std::ops::Range<usize>>,
    /// Bounding sphere of each geometry in its link frame.
    geom_bound: Vec<(usize, Vector3<f64>, f64)>,
    /// Per geometry: the largest `|sphere centre - bound centre| + radius + padding - bound
    /// radius` of its covering spheres (so that `lower_bound(centre) >= reach + bound radius`
    /// clears them all).
    geom_reach: Vec<f64>,
    /// Geometry pairs checked for self-collision.
    self_pairs: Vec<(usize, usize)>,
    env_exempt: Vec<bool>,
    contact: Vec<bool>,
    contact_mode: bool,
    env: Arc<Environment>,
    lever: Vec<f64>,
    edge_step: f64,
    approach_padding: f64,
    link_poses: Vec<Isometry3<f64>>,
    centres: Vec<Vector3<f64>>,
    q_full: Vec<f64>,
    sample: Vec<f64>,
    stats: CheckStats,
}

impl CollisionChecker {
    /// A checker of `arm` with collision model `model` (the SRDF's disabled pairs applied),
    /// settings `cfg` and the grasp's `contact_links`.
    pub fn new(
        arm: Arc<ArmModel>,
        model: CollisionModel,
        cfg: &CollisionSection,
        contact_links: &[String],
    ) -> Result<Self, PlanError> {
        let robot = &arm.robot;
        let link_flags = |names: &[String], key: &str| -> Result<Vec<bool>, PlanError> {
            let mut flags = vec![false; robot.links().len()];
            for n in names {
                let i = robot
                    .link_index(n)
                    .map_err(|e| PlanError::Setup(format!("{key}: {e}")))?;
                flags[i] = true;
            }
            Ok(flags)
        };
        let env_exempt = link_flags(
            &cfg.environment_exempt_links,
            "collision.environment_exempt_links",
        )?;
        let contact = link_flags(contact_links, "grasp.contact_links")?;
        for name in cfg.link_padding_m.keys() {
            robot
                .link_index(name)
                .map_err(|e| PlanError::Setup(format!("collision.link_padding_m: {e}")))?;
        }
        let mut spheres = Vec::new();
        let mut geom_spheres = Vec::new();
        let mut geom_bound = Vec::new();
        let mut geom_reach = Vec::new();
        for g in model.geometries() {
            let padding = cfg
                .link_padding_m
                .get(&g.link_name)
                .copied()
                .unwrap_or(cfg.padding_m);
            let start = spheres.len();
            for (c, r) in covering_spheres(&*g.shape, cfg.sphere_spacing) {
                spheres.push(Sphere {
                    link: g.link,
                    centre: (g.link_from_shape * nalgebra::Point3::from(c)).coords,
                    radius: r,
                    padding,
                });
            }
            let range = start..spheres.len();
            let aabb = g.shape.compute_local_aabb();
            let lo = vector_from_parry(aabb.mins);
            let hi = vector_from_parry(aabb.maxs);
            let centre = (g.link_from_shape * nalgebra::Point3::from((lo + hi) * 0.5)).coords;
            let bound = 0.5 * (hi - lo).norm();
            let reach = spheres[range.clone()]
                .iter()
                .map(|s| (s.centre - centre).norm() + s.radius + s.padding - bound)
                .fold(0.0, f64::max);
            geom_bound.push((g.link, centre, bound));
            geom_reach.push(reach);
            geom_spheres.push(range);
        }
        let self_pairs = model.pairs().to_vec();
        let lever = lever_arms(&arm, &spheres);
        let n_links = robot.links().len();
        Ok(Self {
            model,
            spheres,
            geom_spheres,
            geom_bound,
            geom_reach,
            self_pairs,
            env_exempt,
            contact,
            contact_mode: false,
            env: Arc::new(Environment::default()),
            lever,
            edge_step: cfg.edge_step_m,
            approach_padding: cfg.approach_padding_m,
            link_poses: Vec::with_capacity(n_links),
            centres: Vec::new(),
            q_full: Vec::new(),
            sample: Vec::new(),
            stats: CheckStats::default(),
            arm,
        })
    }

    /// The arm model.
    pub fn arm(&self) -> &Arc<ArmModel> {
        &self.arm
    }

    /// Replaces the environment.
    pub fn set_environment(&mut self, env: Arc<Environment>) {
        self.env = env;
    }

    /// The environment.
    pub fn environment(&self) -> &Arc<Environment> {
        &self.env
    }

    /// In contact mode the grasp's contact links are not checked against the environment.
    /// In contact mode every sphere's padding is also at most `approach_padding_m` (and
    /// edges are sampled finely enough for it): see `CollisionSection::approach_padding_m`.
    pub fn set_contact_mode(&mut self, on: bool) {
        self.contact_mode = on;
    }

    /// The clearance sphere `s` must keep now.
    #[inline]
    fn padding_of(&self, s: &Sphere) -> f64 {
        if self.contact_mode {
            s.padding.min(self.approach_padding)
        } else {
            s.padding
        }
    }

    /// Counters since the last [`CollisionChecker::reset_stats`].
    pub fn stats(&self) -> CheckStats {
        self.stats
    }

    /// Clears the counters.
    pub fn reset_stats(&mut self) {
        self.stats = CheckStats::default();
    }

    /// Number of covering spheres.
    pub fn sphere_count(&self) -> usize {
        self.spheres.len()
    }

    /// The displacement bound `R_i` of each trajectory joint, m per rad (or per m).
    pub fn lever_arms(&self) -> &[f64] {
        &self.lever
    }

    fn pose(&mut self, cmd: &[f64]) -> Result<(), PlanError> {
        self.arm.full_q(cmd, &mut self.q_full);
        self.arm
            .robot
            .forward_kinematics_into(&self.q_full, &mut self.link_poses)
            .map_err(|e| PlanError::Robot(e.to_string()))?;
        self.centres.clear();
        for s in &self.spheres {
            self.centres
                .push((self.link_poses[s.link] * nalgebra::Point3::from(s.centre)).coords);
        }
        Ok(())
    }

    fn env_checked(&self, link: usize) -> bool {
        !(self.env_exempt[link] || (self.contact_mode && self.contact[link]))
    }

    /// Whether `cmd` (trajectory joints) is within the limits and free of collisions.
    pub fn state_valid(&mut self, cmd: &[f64]) -> bool {
        matches!(self.check_state(cmd), Ok(None))
    }

    /// `None` when `cmd` is valid, else why not (limits, the link too close to the
    /// environment, or the self-colliding pair).
    pub fn check_state(&mut self, cmd: &[f64]) -> Result<Option<String>, PlanError> {
        self.stats.states += 1;
        if !self.arm.within_limits(cmd) {
            return Ok(Some("outside the joint limits".into()));
        }
        self.pose(cmd)?;
        for (gi, range) in self.geom_spheres.iter().enumerate() {
            let (link, centre, radius) = self.geom_bound[gi];
            if range.is_empty() || !self.env_checked(link) {
                continue;
            }
            // The geometry's bounding sphere (which contains its covering spheres' centres)
            // first: far from everything, its spheres need no look-up.
            let c = (self.link_poses[link] * nalgebra::Point3::from(centre)).coords;
            let reach = self.geom_reach[gi];
            if self.env.lower_bound_above(&c, reach + radius) >= reach + radius {
                continue;
            }
            for i in range.clone() {
                let s = &self.spheres[i];
                let padding = self.padding_of(s);
                let need = s.radius + padding;
                let d = self.env.lower_bound_above(&self.centres[i], need);
                if d < need {
                    return Ok(Some(format!(
                        "link `{}` within {:.3} m of the environment (clearance needed {:.3} m)",
                        self.arm.robot.links()[s.link].name,
                        (d - s.radius).max(0.0),
                        padding
                    )));
                }
            }
        }
        for pi in 0..self.self_pairs.len() {
            let (a, b) = self.self_pairs[pi];
            if self.pair_collides(a, b)? {
                let g = self.model.geometries();
                return Ok(Some(format!(
                    "self-collision between `{}` and `{}`",
                    g[a].link_name, g[b].link_name
                )));
            }
        }
        Ok(None)
    }

    fn pair_collides(&mut self, a: usize, b: usize) -> Result<bool, PlanError> {
        let (la, ca, ra) = self.geom_bound[a];
        let (lb, cb, rb) = self.geom_bound[b];
        let wa = (self.link_poses[la] * nalgebra::Point3::from(ca)).coords;
        let wb = (self.link_poses[lb] * nalgebra::Point3::from(cb)).coords;
        if (wa - wb).norm_squared() >= (ra + rb) * (ra + rb) {
            return Ok(false);
        }
        let mut overlap = false;
        'outer: for i in self.geom_spheres[a].clone() {
            for j in self.geom_spheres[b].clone() {
                let r = self.spheres[i].radius + self.spheres[j].radius;
                if (self.centres[i] - self.centres[j]).norm_squared() < r * r {
                    overlap = true;
                    break 'outer;
                }
            }
        }
        if !overlap {
            return Ok(false);
        }
        self.stats.exact_pairs += 1;
        let g = self.model.geometries();
        let (ga, gb) = (&g[a], &g[b]);
        let pa = self.link_poses[ga.link] * ga.link_from_shape;
        let pb = self.link_poses[gb.link] * gb.link_from_shape;
        let (_, colliding) = shape_signed_distance(&pa, &*ga.shape, &pb, &*gb.shape)
            .map_err(|e| PlanError::Robot(e.to_string()))?;
        Ok(colliding)
    }

    /// Number of samples `a -> b` is checked at (at least 1).
    pub fn edge_samples(&self, a: &[f64], b: &[f64]) -> usize {
        let bound: f64 = a
            .iter()
            .zip(b)
            .zip(&self.lever)
            .map(|((x, y), r)| (y - x).abs() * r)
            .sum();
        let step = if self.contact_mode {
            self.edge_step.min(2.0 * self.approach_padding)
        } else {
            self.edge_step
        };
        ((bound / step).ceil() as usize).max(1)
    }

    /// Whether the straight joint-space edge `a -> b` is valid; `a` is assumed valid (it is
    /// not checked again), `b` is checked.
    pub fn motion_valid(&mut self, a: &[f64], b: &[f64]) -> bool {
        let n = self.edge_samples(a, b);
        // The end first, then bisection order over the interior samples.
        if !self.state_valid(b) {
            return false;
        }
        let mut sample = std::mem::take(&mut self.sample);
        let mut ok = true;
        let mut step = n.next_power_of_two();
        'levels: while step > 1 {
            let half = step / 2;
            let mut k = half;
            while k < n {
                let t = k as f64 / n as f64;
                sample.clear();
                sample.extend(a.iter().zip(b).map(|(x, y)| x + (y - x) * t));
                if !self.state_valid(&sample) {
                    ok = false;
                    break 'levels;
                }
                k += step;
            }
            step = half;
        }
        self.sample = sample;
        ok
    }
}

/// Spheres `(centre, radius)` in the shape's frame covering `shape`.
fn covering_spheres(shape: &dyn parry3d::shape::Shape, spacing: f64) -> Vec<(Vector3<f64>, f64)> {
    if let Some(b) = shape.as_ball() {
        return vec![(Vector3::zeros(), f64::from(b.radius))];
    }
    if let Some(c) = shape.as_cylinder() {
        // parry's cylinder axis is y.
        return row(
            Vector3::new(0.0, -f64::from(c.half_height), 0.0),
            Vector3::new(0.0, f64::from(c.half_height), 0.0),
            f64::from(c.radius),
            spacing,
            false,
        );
    }
    if let Some(c) = shape.as_capsule() {
        return row(
            vector_from_parry(c.segment.a),
            vector_from_parry(c.segment.b),
            f64::from(c.radius),
            spacing,
            true,
        );
    }
    let (lo, hi) = if let Some(c) = shape.as_cuboid() {
        let h = vector_from_parry(c.half_extents);
        (-h, h)
    } else {
        let aabb = shape.compute_local_aabb();
        (vector_from_parry(aabb.mins), vector_from_parry(aabb.maxs))
    };
    boxes(lo, hi, spacing)
}

/// Spheres along `a -> b` covering a cylinder (flat ends) or capsule of radius `r`.
fn row(
    a: Vector3<f64>,
    b: Vector3<f64>,
    r: f64,
    spacing: f64,
    capsule: bool,
) -> Vec<(Vector3<f64>, f64)> {
    let len = (b - a).norm();
    if capsule {
        let n = ((len / (spacing * r)).ceil() as usize).max(1);
        return (0..=n)
            .map(|k| (a + (b - a) * (k as f64 / n as f64), r))
            .collect();
    }
    // n slabs of thickness s = len / n, one sphere at each slab's centre.
    let n = ((len / (spacing * r)).ceil() as usize).max(1);
    let s = len / n as f64;
    let radius = (r * r + 0.25 * s * s).sqrt();
    (0..n)
        .map(|k| (a + (b - a) * ((k as f64 + 0.5) / n as f64), radius))
        .collect()
}

/// Circumscribed spheres of the sub-boxes of `[lo, hi]`.
fn boxes(lo: Vector3<f64>, hi: Vector3<f64>, spacing: f64) -> Vec<(Vector3<f64>, f64)> {
    let size = hi - lo;
    let min_edge = size.min().max(1e-6);
    let cell = (min_edge * spacing).max(1e-3);
    let n = size.map(|e| ((e / cell).ceil() as usize).max(1));
    let sub = Vector3::new(
        size.x / n.x as f64,
        size.y / n.y as f64,
        size.z / n.z as f64,
    );
    let radius = 0.5 * sub.norm();
    let mut out = Vec::with_capacity(n.x * n.y * n.z);
    for i in 0..n.x {
        for j in 0..n.y {
            for k in 0..n.z {
                let c = lo
                    + Vector3::new(
                        (i as f64 + 0.5) * sub.x,
                        (j as f64 + 0.5) * sub.y,
                        (k as f64 + 0.5) * sub.z,
                    );
                out.push((c, radius));
            }
        }
    }
    out
}

/// `R_i` of each trajectory joint: an upper bound, valid in every configuration, of the
/// distance from the joint's axis to the centre of any sphere it moves (per unit of joint
/// motion: m per rad, or the mimic multiplier for prismatic joints).
fn lever_arms(arm: &ArmModel, spheres: &[Sphere]) -> Vec<f64> {
    let robot = &arm.robot;
    let joints = robot.joints();
    let links = robot.links();
    let mut out = vec![0.0f64; arm.dof()];
    for (t, &qi) in arm.q_index.iter().enumerate() {
        // The joints this trajectory joint drives: itself and its mimic followers.
        let mut driven: Vec<(usize, f64)> = vec![(qi, 1.0)];
        for &(fq, leader, m, _) in &arm.mimic {
            if leader == t {
                driven.push((fq, m.abs()));
            }
        }
        for s in spheres {
            // Walk up from the sphere's link, summing the fixed offsets, until a driven joint.
            let mut reach = s.centre.norm();
            let mut link = s.link;
            while let Some(ji) = links[link].parent_joint {
                let j = &joints[ji];
                if let Some((_, factor)) = j.q_index.and_then(|q| driven.iter().find(|d| d.0 == q))
                {
                    let r = match j.kind {
                        JointKind::Prismatic => *factor,
                        _ => reach * factor,
                    };
                    out[t] = out[t].max(r);
                    break;
                }
                reach += j.parent_from_joint.translation.vector.norm();
                if j.kind == JointKind::Prismatic {
                    reach += j.limits.lower.abs().max(j.limits.upper.abs());
                }
                link = j.parent_link;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn covering_spheres_contain_the_shapes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let cyl = parry3d::shape::Cylinder::new(0.2, 0.05);
        let cub = parry3d::shape::Cuboid::new(parry3d::math::Vector::new(0.025, 0.075, 0.025));
        for (shape, name) in [
            (&cyl as &dyn parry3d::shape::Shape, "cylinder"),
            (&cub as &dyn parry3d::shape::Shape, "cuboid"),
        ] {
            let spheres = covering_spheres(shape, 0.5);
            let aabb = shape.compute_local_aabb();
            let (lo, hi) = (vector_from_parry(aabb.mins), vector_from_parry(aabb.maxs));
            for _ in 0..5000 {
                let p = Vector3::new(
                    rng.random_range(lo.x..hi.x),
                    rng.random_range(lo.y..hi.y),
                    rng.random_range(lo.z..hi.z),
                );
                if !shape.contains_local_point(robot_model::parry_bridge::vector_to_parry(&p)) {
                    continue;
                }
                assert!(
                    spheres.iter().any(|(c, r)| (p - c).norm() <= r + 1e-9),
                    "{name}: {p:?} not covered"
                );
            }
        }
    }
}
