//! Forward kinematics, geometric Jacobians, centre of mass and manipulability.
//!
//! Conventions:
//! - poses are `root_from_link`, mapping points in the link frame to the root frame;
//! - the Jacobian of a point `p` rigidly attached to a link is 6×[`Robot::dof`], rows
//!   `(vx, vy, vz, wx, wy, wz)`: the linear velocity of `p` and the angular velocity of the
//!   link, both expressed in the root frame (Pinocchio's `LOCAL_WORLD_ALIGNED`); columns of
//!   joints that do not move the link are zero. Units: m/s and rad/s per rad/s (revolute) or
//!   per m/s (prismatic).

use nalgebra::{Isometry3, Matrix6xX, Point3, Translation3, UnitQuaternion, Vector3};

use crate::error::RobotError;
use crate::model::{JointKind, Robot, com_in_root};

/// One movable joint of a [`KinematicChain`].
#[derive(Debug, Clone, Copy)]
struct Segment {
    /// The joint frame in the frame of the previous segment's child (or the root).
    prev_from_joint: Isometry3<f64>,
    /// Unit axis in the joint frame.
    axis: Vector3<f64>,
    /// Translation (prismatic) rather than rotation.
    prismatic: bool,
    /// Entry of the full joint vector.
    q_index: usize,
}

/// The movable joints from the root to one tip link, with the fixed transforms between them
/// folded together, for allocation-free FK and Jacobians (used by IK).
///
/// All methods take the robot's full joint vector (length [`Robot::dof`]); entries of joints
/// not on the chain are ignored.
#[derive(Debug, Clone)]
pub struct KinematicChain {
    tip_link: String,
    segments: Vec<Segment>,
    /// The tip (tool) frame in the last segment's child frame (or the root when no segment).
    last_from_tip: Isometry3<f64>,
    dof: usize,
}

impl KinematicChain {
    /// The link the chain ends at.
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }

    /// The joint-vector indices of the chain's joints, root to tip.
    pub fn q_indices(&self) -> impl Iterator<Item = usize> + '_ {
        self.segments.iter().map(|s| s.q_index)
    }

    /// Number of movable joints on the chain.
    pub fn len(&self) -> usize {
        self.segments.len()
    }

    /// Whether no movable joint moves the tip.
    pub fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    /// Length of the full joint vector this chain indexes into.
    pub fn robot_dof(&self) -> usize {
        self.dof
    }

    /// `root_from_tip` at `q` (full joint vector, unchecked length: panics if too short).
    pub fn tip_pose(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for s in &self.segments {
            t *= s.prev_from_joint;
            apply_motion(&mut t, s, q[s.q_index]);
        }
        t * self.last_from_tip
    }

    /// `root_from_tip` at `q`, writing each chain joint's axis and origin in the root frame
    /// into `axes` / `origins` (length [`KinematicChain::len`]).
    pub(crate) fn tip_pose_with_frames(
        &self,
        q: &[f64],
        axes: &mut [Vector3<f64>],
        origins: &mut [Vector3<f64>],
    ) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (i, s) in self.segments.iter().enumerate() {
            t *= s.prev_from_joint;
            axes[i] = t.rotation * s.axis;
            origins[i] = t.translation.vector;
            apply_motion(&mut t, s, q[s.q_index]);
        }
        t * self.last_from_tip
    }

    /// The 6×len Jacobian column of chain joint `i` for a tip at `tip` (root frame).
    #[inline]
    pub(crate) fn column(
        &self,
        i: usize,
        axis: &Vector3<f64>,
        origin: &Vector3<f64>,
        tip: &Vector3<f64>,
    ) -> [f64; 6] {
        if self.segments[i].prismatic {
            [axis.x, axis.y, axis.z, 0.0, 0.0, 0.0]
        } else {
            let v = axis.cross(&(tip - origin));
            [v.x, v.y, v.z, axis.x, axis.y, axis.z]
        }
    }

    /// The 6×[`Robot::dof`] Jacobian of the tip (see the module docs for the convention) and
    /// the tip pose at `q`.
    pub fn jacobian(&self, q: &[f64]) -> (Matrix6xX<f64>, Isometry3<f64>) {
        let n = self.segments.len();
        let mut axes = vec![Vector3::zeros(); n];
        let mut origins = vec![Vector3::zeros(); n];
        let tip = self.tip_pose_with_frames(q, &mut axes, &mut origins);
        let mut j = Matrix6xX::zeros(self.dof);
        for i in 0..n {
            let c = self.column(i, &axes[i], &origins[i], &tip.translation.vector);
            let qi = self.segments[i].q_index;
            for (r, v) in c.iter().enumerate() {
                j[(r, qi)] += v;
            }
        }
        (j, tip)
    }
}

#[inline]
fn apply_motion(t: &mut Isometry3<f64>, s: &Segment, value: f64) {
    if s.prismatic {
        t.translation.vector += t.rotation * (s.axis * value);
    } else {
        let (sin, cos) = (0.5 * value).sin_cos();
        let a = s.axis * sin;
        let r = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(cos, a.x, a.y, a.z));
        t.rotation *= r;
    }
}

impl Robot {
    /// Pose of every link at `q`, `root_from_link`, indexed like [`Robot::links`].
    pub fn forward_kinematics(&self, q: &[f64]) -> Result<Vec<Isometry3<f64>>, RobotError> {
        let mut out = Vec::with_capacity(self.links.len());
        self.forward_kinematics_into(q, &mut out)?;
        Ok(out)
    }

    /// [`Robot::forward_kinematics`] into a caller-owned buffer (cleared first), so that a
    /// loop over configurations does not allocate.
    pub fn forward_kinematics_into(
        &self,
        q: &[f64],
        out: &mut Vec<Isometry3<f64>>,
    ) -> Result<(), RobotError> {
        self.check_q(q)?;
        out.clear();
        out.push(Isometry3::identity());
        for link in &self.links[1..] {
            let j = &self.joints[link.parent_joint.unwrap_or(0)];
            let value = j.q_index.map_or(0.0, |i| q[i]);
            let pose = out[j.parent_link] * j.parent_from_joint * j.motion(value);
            out.push(pose);
        }
        Ok(())
    }

    /// `root_from_link` of the link named `link` at `q`.
    pub fn link_pose(&self, q: &[f64], link: &str) -> Result<Isometry3<f64>, RobotError> {
        self.check_q(q)?;
        let mut l = self.link_index(link)?;
        let mut t = Isometry3::identity();
        while let Some(ji) = self.links[l].parent_joint {
            let j = &self.joints[ji];
            let value = j.q_index.map_or(0.0, |i| q[i]);
            t = j.parent_from_joint * j.motion(value) * t;
            l = j.parent_link;
        }
        Ok(t)
    }

    /// The chain of movable joints from the root to `tip_link`, optionally ending at a tool
    /// frame `tip_from_tool` fixed in the tip link (e.g. the tool centre point).
    pub fn chain(
        &self,
        tip_link: &str,
        tip_from_tool: Option<&Isometry3<f64>>,
    ) -> Result<KinematicChain, RobotError> {
        let mut path = Vec::new();
        let mut l = self.link_index(tip_link)?;
        while let Some(ji) = self.links[l].parent_joint {
            path.push(ji);
            l = self.joints[ji].parent_link;
        }
        path.reverse();
        let mut segments = Vec::new();
        let mut acc = Isometry3::identity();
        for ji in path {
            let j = &self.joints[ji];
            acc *= j.parent_from_joint;
            if let Some(q_index) = j.q_index {
                segments.push(Segment {
                    prev_from_joint: acc,
                    axis: j.axis.into_inner(),
                    prismatic: j.kind == JointKind::Prismatic,
                    q_index,
                });
                acc = Isometry3::identity();
            }
        }
        if let Some(tool) = tip_from_tool {
            acc *= tool;
        }
        Ok(KinematicChain {
            tip_link: tip_link.to_string(),
            segments,
            last_from_tip: acc,
            dof: self.dof(),
        })
    }

    /// The 6×[`Robot::dof`] geometric Jacobian of the origin of `link` at `q`: rows linear
    /// then angular velocity, in the root frame (Pinocchio `LOCAL_WORLD_ALIGNED`).
    pub fn jacobian(&self, q: &[f64], link: &str) -> Result<Matrix6xX<f64>, RobotError> {
        self.check_q(q)?;
        Ok(self.chain(link, None)?.jacobian(q).0)
    }

    /// The Jacobian of the point `point_in_link` (m, link frame) rigidly attached to `link`;
    /// same convention as [`Robot::jacobian`].
    pub fn jacobian_at_point(
        &self,
        q: &[f64],
        link: &str,
        point_in_link: &Point3<f64>,
    ) -> Result<Matrix6xX<f64>, RobotError> {
        self.check_q(q)?;
        let tool = Isometry3::from_parts(
            Translation3::from(point_in_link.coords),
            UnitQuaternion::identity(),
        );
        Ok(self.chain(link, Some(&tool))?.jacobian(q).0)
    }

    /// Sum of the link masses in kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.links
            .iter()
            .filter_map(|l| l.inertial.map(|i| i.mass_kg))
            .sum()
    }

    /// The robot's centre of mass at `q` in the root frame (m), from the link `<inertial>`s.
    pub fn center_of_mass(&self, q: &[f64]) -> Result<Point3<f64>, RobotError> {
        let poses = self.forward_kinematics(q)?;
        let mut weighted = Vector3::zeros();
        let mut mass = 0.0;
        for (link, pose) in self.links.iter().zip(&poses) {
            if let Some(inertial) = &link.inertial {
                weighted += com_in_root(pose, inertial).coords * inertial.mass_kg;
                mass += inertial.mass_kg;
            }
        }
        if mass <= 0.0 {
            return Err(RobotError::NoMass {
                robot: self.name.clone(),
                mass_kg: mass,
            });
        }
        Ok(Point3::from(weighted / mass))
    }

    /// Yoshikawa manipulability of `link`'s origin at `q`: see [`manipulability`].
    pub fn manipulability(&self, q: &[f64], link: &str) -> Result<f64, RobotError> {
        Ok(manipulability(&self.jacobian(q, link)?))
    }
}

/// Yoshikawa's manipulability measure of a Jacobian: the product of its singular values,
/// which equals `sqrt(det(J Jᵀ))` when `J` has at least as many columns as rows (a
/// redundant or square arm). For fewer columns than rows the product of the `N` singular
/// values (`sqrt(det(Jᵀ J))`) is returned instead, since `det(J Jᵀ)` is then always 0.
/// Zero columns (joints not moving the link) do not change the value for a full-rank arm.
pub fn manipulability(jacobian: &Matrix6xX<f64>) -> f64 {
    // Drop all-zero columns: they contribute zero singular values only when the Jacobian
    // has fewer columns than rows, and they would zero the product there.
    let cols: Vec<usize> = (0..jacobian.ncols())
        .filter(|&c| jacobian.column(c).iter().any(|v| *v != 0.0))
        .collect();
    if cols.is_empty() {
        return 0.0;
    }
    let reduced = jacobian.select_columns(cols.iter());
    reduced.svd(false, false).singular_values.iter().product()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_robots::{self, PLANAR_2R, SPATIAL_6};
    use nalgebra::{DMatrix, Matrix6};

    #[test]
    fn planar_two_link_fk_by_hand() {
        let r = test_robots::load(PLANAR_2R);
        let (l1, l2) = (0.5, 0.3);
        for &(q1, q2) in &[
            (0.0, 0.0),
            (0.7, -1.2),
            (-2.0, 2.5),
            (std::f64::consts::FRAC_PI_2, 0.0),
        ] {
            let tip = r.link_pose(&[q1, q2], "tip").unwrap();
            let expected = Vector3::new(
                l1 * q1.cos() + l2 * (q1 + q2).cos(),
                l1 * q1.sin() + l2 * (q1 + q2).sin(),
                0.0,
            );
            assert!(
                (tip.translation.vector - expected).norm() < 1e-14,
                "{q1} {q2}"
            );
            // The tip's x axis points along the second link, angle q1 + q2 about z.
            let (axis_angle, angle) = (tip.rotation.axis(), tip.rotation.angle());
            let signed = axis_angle.map_or(0.0, |a| a.z.signum() * angle);
            let d = (signed - (q1 + q2)).rem_euclid(std::f64::consts::TAU);
            assert!(d < 1e-12 || (std::f64::consts::TAU - d) < 1e-12);
            // link_pose agrees with the all-links pass.
            let all = r.forward_kinematics(&[q1, q2]).unwrap();
            let i = r.link_index("tip").unwrap();
            assert!((all[i].to_homogeneous() - tip.to_homogeneous()).norm() < 1e-14);
        }
        // Hand-worked Jacobian at q = (0, pi/2): tip at (0.5, 0.3).
        let j = r
            .jacobian(&[0.0, std::f64::consts::FRAC_PI_2], "tip")
            .unwrap();
        let expected = nalgebra::Matrix6x2::new(
            -0.3, -0.3, //
            0.5, 0.0, //
            0.0, 0.0, //
            0.0, 0.0, //
            0.0, 0.0, //
            1.0, 1.0,
        );
        assert!((&j - expected).norm() < 1e-14, "{j}");
    }

    /// Central differences: linear rows from the origin, angular rows from log(R(q+h) R(q-h)ᵀ).
    fn numeric_jacobian(r: &Robot, q: &[f64], link: &str, h: f64) -> DMatrix<f64> {
        let mut j = DMatrix::zeros(6, q.len());
        for c in 0..q.len() {
            let (mut qp, mut qm) = (q.to_vec(), q.to_vec());
            qp[c] += h;
            qm[c] -= h;
            let (tp, tm) = (
                r.link_pose(&qp, link).unwrap(),
                r.link_pose(&qm, link).unwrap(),
            );
            let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for k in 0..3 {
                j[(k, c)] = v[k];
                j[(k + 3, c)] = w[k];
            }
        }
        j
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let r = test_robots::load(SPATIAL_6);
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let q = r.random_configuration(&mut rng);
            for link in ["tool", "l3", "l5"] {
                let analytic = r.jacobian(&q, link).unwrap();
                let numeric = numeric_jacobian(&r, &q, link, 1e-6);
                let diff = (DMatrix::from_iterator(6, q.len(), analytic.iter().copied())
                    - &numeric)
                    .abs()
                    .max();
                assert!(diff < 1e-8, "{link} {q:?}: {diff}\n{analytic}\n{numeric}");
            }
            // A point offset on the tool moves like the tool frame with that offset.
            let p = Point3::new(0.1, -0.05, 0.2);
            let jp = r.jacobian_at_point(&q, "tool", &p).unwrap();
            let jt = r.jacobian(&q, "tool").unwrap();
            let offset = r.link_pose(&q, "tool").unwrap().rotation * p.coords;
            for c in 0..q.len() {
                let w = Vector3::new(jt[(3, c)], jt[(4, c)], jt[(5, c)]);
                let v = Vector3::new(jt[(0, c)], jt[(1, c)], jt[(2, c)]) + w.cross(&offset);
                for k in 0..3 {
                    assert!((jp[(k, c)] - v[k]).abs() < 1e-12);
                    assert!((jp[(k + 3, c)] - w[k]).abs() < 1e-12);
                }
            }
        }
        // Joints beyond the link have zero columns.
        let j = r.jacobian(&[0.1, 0.2, 0.05, 0.3, 0.4, 0.5], "l3").unwrap();
        assert!(j.columns(3, 3).iter().all(|v| *v == 0.0));
        assert!(j.column(0).norm() > 0.0);
    }

    #[test]
    fn com_of_two_point_masses() {
        // 2 kg at (0,0,0.3) on l1, 1.5 kg at 0.2 m along l2's x axis.
        let r = test_robots::load(SPATIAL_6);
        assert!((r.total_mass_kg() - 3.5).abs() < 1e-15);
        for q in [[0.0; 6], [0.4, -0.7, 0.1, 1.0, 2.0, -1.0]] {
            let poses = r.forward_kinematics(&q).unwrap();
            let p1 = poses[r.link_index("l1").unwrap()] * Point3::new(0.0, 0.0, 0.1);
            let p2 = poses[r.link_index("l2").unwrap()] * Point3::new(0.2, 0.0, 0.0);
            let expected = (p1.coords * 2.0 + p2.coords * 1.5) / 3.5;
            let com = r.center_of_mass(&q).unwrap();
            assert!((com.coords - expected).norm() < 1e-14);
        }
        // By hand at q = 0: l1 origin at (0,0,0.2) rotated 0.3 about z; COM 0.1 above -> (0,0,0.3).
        // l2 origin: l1 + Rz(0.3)(0.05, 0, 0.1); l2's x axis = l1's x axis (roll about x only).
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let p2 = Vector3::new(0.25 * c, 0.25 * s, 0.3);
        let expected = (Vector3::new(0.0, 0.0, 0.3) * 2.0 + p2 * 1.5) / 3.5;
        assert!((r.center_of_mass(&[0.0; 6]).unwrap().coords - expected).norm() < 1e-6);

        let massless = test_robots::load(PLANAR_2R);
        assert!(matches!(
            massless.center_of_mass(&[0.0, 0.0]),
            Err(RobotError::NoMass { .. })
        ));
    }

    #[test]
    fn manipulability_is_the_product_of_singular_values() {
        let r = test_robots::load(SPATIAL_6);
        let q = [0.3, -0.5, 0.1, 0.9, 1.1, -0.4];
        let j = r.jacobian(&q, "tool").unwrap();
        let jjt: Matrix6<f64> = &j * j.transpose();
        let w = manipulability(&j);
        assert!(w > 1e-4);
        assert!(
            (w - jjt.determinant().sqrt()).abs() < 1e-10 * w.max(1.0),
            "{w}"
        );
        assert!((r.manipulability(&q, "tool").unwrap() - w).abs() < 1e-15);

        // Planar 2R: sqrt(det(JᵀJ)) of the 6x2 Jacobian (N < 6); stretched arm is singular.
        let p = test_robots::load(PLANAR_2R);
        let j = p.jacobian(&[0.4, 1.0], "tip").unwrap();
        let jtj = j.transpose() * &j;
        assert!((manipulability(&j) - jtj.determinant().sqrt()).abs() < 1e-12);
        let stretched = manipulability(&p.jacobian(&[0.4, 0.0], "tip").unwrap());
        let bent = manipulability(&p.jacobian(&[0.4, 1.2], "tip").unwrap());
        assert!(stretched < bent);
        // Only the position part is singular when stretched: the 2x2 linear block vanishes.
        let jl = p.jacobian(&[0.4, 0.0], "tip").unwrap();
        let lin = nalgebra::Matrix2::new(jl[(0, 0)], jl[(0, 1)], jl[(1, 0)], jl[(1, 1)]);
        assert!(lin.determinant().abs() < 1e-15);
    }

    #[test]
    fn chain_tip_pose_matches_link_pose_with_tool() {
        let r = test_robots::load(SPATIAL_6);
        let tool = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.12),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        let chain = r.chain("tool", Some(&tool)).unwrap();
        assert_eq!(chain.len(), 6);
        assert_eq!(
            chain.q_indices().collect::<Vec<_>>(),
            vec![0, 1, 2, 3, 4, 5]
        );
        let q = [0.3, -0.5, 0.1, 0.9, 1.1, -0.4];
        let expected = r.link_pose(&q, "tool").unwrap() * tool;
        let got = chain.tip_pose(&q);
        assert!((got.to_homogeneous() - expected.to_homogeneous()).norm() < 1e-14);
        assert!(r.chain("nope", None).is_err());
    }
}
