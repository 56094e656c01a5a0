//! The kinematic tree loaded from a URDF: links, joints, limits, inertials and the
//! (unloaded) collision geometry descriptions.
//!
//! Frames: every link has the frame its URDF defines; a joint's frame is placed in its
//! parent link's frame by `<origin>` (`parent_from_joint`), and the child link's frame is the
//! joint frame moved by the joint value about (revolute, continuous) or along (prismatic)
//! `<axis>`, given in the joint frame. The root frame is the frame of the one link that is no
//! joint's child.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;

use crate::error::RobotError;

/// How a joint moves its child link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rigid connection; takes no entry in the joint vector.
    Fixed,
    /// Rotation about the axis within `[lower, upper]` rad.
    Revolute,
    /// Rotation about the axis without limits (rad).
    Continuous,
    /// Translation along the axis within `[lower, upper]` m.
    Prismatic,
}

impl JointKind {
    /// Whether the joint takes an entry in the joint vector.
    pub fn is_movable(self) -> bool {
        !matches!(self, JointKind::Fixed)
    }
}

/// Limits of one movable joint, as written in the URDF `<limit>` element.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit: rad for revolute, m for prismatic; `-inf` for continuous joints.
    pub lower: f64,
    /// Upper position limit: rad for revolute, m for prismatic; `+inf` for continuous joints.
    pub upper: f64,
    /// Maximum speed magnitude: rad/s or m/s.
    pub velocity: f64,
    /// Maximum effort magnitude: N·m for revolute/continuous, N for prismatic.
    pub effort: f64,
}

impl JointLimits {
    /// Whether the position limits are finite.
    pub fn is_bounded(&self) -> bool {
        self.lower.is_finite() && self.upper.is_finite()
    }

    /// Whether `value` lies in `[lower, upper]` (always true for continuous joints).
    pub fn contains(&self, value: f64) -> bool {
        value >= self.lower && value <= self.upper
    }

    /// `value` moved into `[lower, upper]`.
    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.lower, self.upper)
    }

    /// The interval random configurations are drawn from: the limits, or `[-pi, pi]` for an
    /// unbounded (continuous) joint.
    pub fn sampling_range(&self) -> (f64, f64) {
        if self.is_bounded() {
            (self.lower, self.upper)
        } else {
            (-std::f64::consts::PI, std::f64::consts::PI)
        }
    }
}

/// A `<mimic>` element. Mimic joints are kept as independent entries of the joint vector
/// (as Pinocchio's `buildModelFromUrdf` does); [`Robot::apply_mimic`] makes them follow their
/// leader when the caller wants the coupled behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct Mimic {
    /// The joint being followed.
    pub leader: String,
    /// `q_mimic = multiplier * q_leader + offset`.
    pub multiplier: f64,
    /// Offset, rad or m.
    pub offset: f64,
}

/// One joint of the tree.
#[derive(Debug, Clone)]
pub struct Joint {
    /// URDF name.
    pub name: String,
    /// How it moves.
    pub kind: JointKind,
    /// Index of the parent link in [`Robot::links`].
    pub parent_link: usize,
    /// Index of the child link in [`Robot::links`].
    pub child_link: usize,
    /// The joint frame in the parent link's frame (`<origin>`).
    pub parent_from_joint: Isometry3<f64>,
    /// Unit axis in the joint frame (x for fixed joints, unused).
    pub axis: Unit<Vector3<f64>>,
    /// Position in the joint vector, `None` for fixed joints.
    pub q_index: Option<usize>,
    /// Limits (movable joints); for fixed joints all zero.
    pub limits: JointLimits,
    /// The `<mimic>` element, if any.
    pub mimic: Option<Mimic>,
}

impl Joint {
    /// `joint_from_child`: the motion of the joint at value `value` (rad or m).
    pub fn motion(&self, value: f64) -> Isometry3<f64> {
        match self.kind {
            JointKind::Fixed => Isometry3::identity(),
            JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&self.axis, value),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(self.axis.into_inner() * value),
                UnitQuaternion::identity(),
            ),
        }
    }
}

/// Mass properties of a link (`<inertial>`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass in kg.
    pub mass_kg: f64,
    /// Centre-of-mass frame in the link frame (`<inertial><origin>`).
    pub link_from_com: Isometry3<f64>,
    /// Rotational inertia about the centre of mass, in the centre-of-mass frame, kg·m².
    pub inertia_kgm2: Matrix3<f64>,
}

/// The shape of one `<collision>` element, before it is turned into a parry shape.
#[derive(Debug, Clone, PartialEq)]
pub enum GeometrySpec {
    /// Box centred on its frame, full edge lengths in m.
    Box {
        /// Edge lengths along x, y, z (m).
        size_m: Vector3<f64>,
    },
    /// Cylinder centred on its frame, axis along z.
    Cylinder {
        /// Radius (m).
        radius_m: f64,
        /// Full length along z (m).
        length_m: f64,
    },
    /// Capsule centred on its frame, axis along z (urdf-rs extension).
    Capsule {
        /// Radius (m).
        radius_m: f64,
        /// Length of the cylindrical part along z (m).
        length_m: f64,
    },
    /// Sphere centred on its frame.
    Sphere {
        /// Radius (m).
        radius_m: f64,
    },
    /// Triangle mesh file (STL or OBJ), vertices in the geometry frame after scaling.
    Mesh {
        /// The filename as written in the URDF.
        uri: String,
        /// The resolved path on this machine.
        path: PathBuf,
        /// Per-axis scale applied to the file's vertices.
        scale: Vector3<f64>,
    },
}

/// One `<collision>` element of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionSpec {
    /// The geometry frame in the link frame (`<collision><origin>`).
    pub link_from_geometry: Isometry3<f64>,
    /// The shape.
    pub geometry: GeometrySpec,
}

/// One link of the tree.
#[derive(Debug, Clone)]
pub struct Link {
    /// URDF name.
    pub name: String,
    /// Index in [`Robot::joints`] of the joint whose child this link is; `None` for the root.
    pub parent_joint: Option<usize>,
    /// Mass properties; `None` when the URDF has no `<inertial>` (or a zero mass).
    pub inertial: Option<Inertial>,
    /// Collision elements in URDF order.
    pub collisions: Vec<CollisionSpec>,
}

/// A robot loaded from a URDF: a tree of links joined by fixed, revolute, continuous and
/// prismatic joints.
///
/// The joint vector `q` has one entry per movable joint, in depth-first tree order with
/// children visited in URDF order ([`Robot::joint_names`]); revolute and continuous values are
/// in rad, prismatic ones in m. Poses are `root_from_link`: they map points in the link frame
/// to the root frame.
#[derive(Debug, Clone)]
pub struct Robot {
    pub(crate) name: String,
    /// Links in depth-first order: index 0 is the root, a parent precedes its children.
    pub(crate) links: Vec<Link>,
    /// Joints; joint `links[i].parent_joint` connects link `i` to its parent.
    pub(crate) joints: Vec<Joint>,
    /// Joint index of each entry of `q`.
    pub(crate) movable: Vec<usize>,
    pub(crate) link_index: HashMap<String, usize>,
    pub(crate) joint_index: HashMap<String, usize>,
    /// For each link, the index of the nearest link above it (itself included) whose parent
    /// joint is movable, or the root: links with the same body move rigidly together.
    pub(crate) body_of_link: Vec<usize>,
    pub(crate) source_name: String,
}

impl Robot {
    /// Loads a URDF file.
    ///
    /// `package_paths`: (package name, folder) pairs resolving `package://name/...` mesh URIs;
    /// relative mesh paths are resolved against the URDF's folder.
    pub fn from_urdf_file(
        path: &Path,
        package_paths: &[(String, PathBuf)],
    ) -> Result<Robot, RobotError> {
        let xml = std::fs::read_to_string(path).map_err(|source| RobotError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let base_dir = path.parent().unwrap_or_else(|| Path::new("."));
        Self::build(&xml, base_dir, package_paths, path.display().to_string())
    }

    /// Loads a URDF from a string; relative mesh paths are resolved against `base_dir`.
    pub fn from_urdf_str(
        xml: &str,
        base_dir: &Path,
        package_paths: &[(String, PathBuf)],
    ) -> Result<Robot, RobotError> {
        Self::build(
            xml,
            base_dir,
            package_paths,
            format!("<string, base {}>", base_dir.display()),
        )
    }

    fn build(
        xml: &str,
        base_dir: &Path,
        package_paths: &[(String, PathBuf)],
        source_name: String,
    ) -> Result<Robot, RobotError> {
        let urdf = urdf_rs::read_from_string(xml).map_err(|e| RobotError::Parse {
            source_name: source_name.clone(),
            message: e.to_string(),
        })?;
        Builder {
            source_name,
            base_dir,
            package_paths,
        }
        .build(urdf)
    }

    /// The robot's name (`<robot name>`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of movable (revolute, continuous, prismatic) joints: the length of `q`.
    pub fn dof(&self) -> usize {
        self.movable.len()
    }

    /// Names of the movable joints in joint-vector order (depth-first tree order, children in
    /// URDF order).
    pub fn joint_names(&self) -> Vec<&str> {
        self.movable
            .iter()
            .map(|&j| self.joints[j].name.as_str())
            .collect()
    }

    /// The root link's name.
    pub fn root_link(&self) -> &str {
        &self.links[0].name
    }

    /// Limits of the movable joints in joint-vector order.
    pub fn joint_limits(&self) -> Vec<JointLimits> {
        self.movable
            .iter()
            .map(|&j| self.joints[j].limits)
            .collect()
    }

    /// All links, depth-first (index 0 is the root).
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// All joints (fixed ones included).
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Link names in [`Robot::links`] order.
    pub fn link_names(&self) -> Vec<&str> {
        self.links.iter().map(|l| l.name.as_str()).collect()
    }

    /// Index of link `name` in [`Robot::links`].
    pub fn link_index(&self, name: &str) -> Result<usize, RobotError> {
        self.link_index
            .get(name)
            .copied()
            .ok_or_else(|| RobotError::UnknownLink {
                robot: self.name.clone(),
                link: name.to_string(),
            })
    }

    /// The joint named `name`.
    pub fn joint(&self, name: &str) -> Result<&Joint, RobotError> {
        self.joint_index
            .get(name)
            .map(|&j| &self.joints[j])
            .ok_or_else(|| RobotError::UnknownJoint {
                robot: self.name.clone(),
                joint: name.to_string(),
            })
    }

    /// Position of movable joint `name` in the joint vector.
    pub fn q_index(&self, name: &str) -> Result<usize, RobotError> {
        let joint = self.joint(name)?;
        joint.q_index.ok_or_else(|| RobotError::UnknownJoint {
            robot: self.name.clone(),
            joint: format!("{name} (fixed, not in the joint vector)"),
        })
    }

    /// The name of the parent link of `link`, `None` for the root.
    pub fn parent_link(&self, link: &str) -> Result<Option<&str>, RobotError> {
        let i = self.link_index(link)?;
        Ok(self.links[i]
            .parent_joint
            .map(|j| self.links[self.joints[j].parent_link].name.as_str()))
    }

    /// Whether links `a` and `b` (indices) move rigidly together (connected by fixed joints only).
    pub fn same_body(&self, a: usize, b: usize) -> bool {
        self.body_of_link[a] == self.body_of_link[b]
    }

    /// Whether links `a` and `b` (indices) are different bodies joined directly by one
    /// movable joint (fixed joints on either side are looked through).
    pub fn adjacent_bodies(&self, a: usize, b: usize) -> bool {
        let (ba, bb) = (self.body_of_link[a], self.body_of_link[b]);
        if ba == bb {
            return false;
        }
        let parent_body = |body: usize| {
            self.links[body]
                .parent_joint
                .map(|j| self.body_of_link[self.joints[j].parent_link])
        };
        parent_body(ba) == Some(bb) || parent_body(bb) == Some(ba)
    }

    /// Movable joints with a `<mimic>` element: (joint-vector index, mimic, leader's index).
    pub fn mimic_joints(&self) -> Vec<(usize, &Mimic, usize)> {
        self.movable
            .iter()
            .enumerate()
            .filter_map(|(qi, &j)| {
                let mimic = self.joints[j].mimic.as_ref()?;
                let leader = self.joint_index[&mimic.leader];
                Some((qi, mimic, self.joints[leader].q_index?))
            })
            .collect()
    }

    /// Copies named joint positions (as a joint-state message lists them) into `q` (robot
    /// joint order), then lets the mimic joints follow their leaders. Names the robot does
    /// not have are ignored; returns how many robot joints were found.
    pub fn set_named_positions<'a>(
        &self,
        named: impl IntoIterator<Item = (&'a str, f64)>,
        q: &mut [f64],
    ) -> Result<usize, RobotError> {
        self.check_q(q)?;
        let names = self.joint_names();
        let mut found = 0;
        for (name, value) in named {
            if let Some(qi) = names.iter().position(|n| *n == name) {
                q[qi] = value;
                found += 1;
            }
        }
        self.apply_mimic(q)?;
        Ok(found)
    }

    /// Sets every mimic joint of `q` to `multiplier * leader + offset` (leaders before
    /// followers, so chains of mimics resolve in tree order).
    pub fn apply_mimic(&self, q: &mut [f64]) -> Result<(), RobotError> {
        self.check_q(q)?;
        for (qi, mimic, leader) in self.mimic_joints() {
            q[qi] = mimic.multiplier * q[leader] + mimic.offset;
        }
        Ok(())
    }

    /// Whether every entry of `q` is within its joint's limits.
    pub fn within_limits(&self, q: &[f64]) -> Result<bool, RobotError> {
        self.check_q(q)?;
        Ok(self
            .movable
            .iter()
            .zip(q)
            .all(|(&j, &v)| self.joints[j].limits.contains(v)))
    }

    /// `q` moved into the joint limits, entry by entry.
    pub fn clamp_to_limits(&self, q: &mut [f64]) -> Result<(), RobotError> {
        self.check_q(q)?;
        for (v, &j) in q.iter_mut().zip(&self.movable) {
            *v = self.joints[j].limits.clamp(*v);
        }
        Ok(())
    }

    /// A configuration drawn uniformly within the limits ([`JointLimits::sampling_range`]).
    pub fn random_configuration<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        self.movable
            .iter()
            .map(|&j| {
                let (lo, hi) = self.joints[j].limits.sampling_range();
                if hi > lo {
                    rng.random_range(lo..=hi)
                } else {
                    lo
                }
            })
            .collect()
    }

    /// A configuration with every joint at 0 clamped into its limits.
    pub fn neutral_configuration(&self) -> Vec<f64> {
        self.movable
            .iter()
            .map(|&j| self.joints[j].limits.clamp(0.0))
            .collect()
    }

    /// Checks the length and finiteness of a joint vector.
    pub(crate) fn check_q(&self, q: &[f64]) -> Result<(), RobotError> {
        if q.len() != self.movable.len() {
            return Err(RobotError::WrongDof {
                robot: self.name.clone(),
                got: q.len(),
                expected: self.movable.len(),
            });
        }
        if let Some((i, &v)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(RobotError::NonFiniteJoint {
                robot: self.name.clone(),
                joint: self.joints[self.movable[i]].name.clone(),
                value: v,
            });
        }
        Ok(())
    }

    /// Where the model was loaded from (file path or `<string, base ...>`).
    pub fn source_name(&self) -> &str {
        &self.source_name
    }
}

/// URDF `<origin xyz rpy>`: rpy is roll about x, pitch about y, yaw about z, fixed axes
/// (`R = Rz(yaw) Ry(pitch) Rx(roll)`).
pub(crate) fn pose_from_urdf(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [r, p, yaw] = pose.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yaw),
    )
}

struct Builder<'a> {
    source_name: String,
    base_dir: &'a Path,
    package_paths: &'a [(String, PathBuf)],
}

impl Builder<'_> {
    fn tree_error(&self, message: String) -> RobotError {
        RobotError::Tree {
            source_name: self.source_name.clone(),
            message,
        }
    }

    fn invalid(&self, element: &'static str, name: &str, message: String) -> RobotError {
        RobotError::InvalidValue {
            source_name: self.source_name.clone(),
            element,
            name: name.to_string(),
            message,
        }
    }

    fn build(self, urdf: urdf_rs::Robot) -> Result<Robot, RobotError> {
        // Name tables of the URDF as written.
        let mut urdf_link: HashMap<&str, usize> = HashMap::new();
        for (i, l) in urdf.links.iter().enumerate() {
            if urdf_link.insert(l.name.as_str(), i).is_some() {
                return Err(self.tree_error(format!("duplicate link `{}`", l.name)));
            }
        }
        if urdf.links.is_empty() {
            return Err(self.tree_error("no <link> elements".into()));
        }
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); urdf.links.len()];
        let mut parent_joint_of: Vec<Option<usize>> = vec![None; urdf.links.len()];
        let mut joint_names: HashMap<&str, usize> = HashMap::new();
        for (ji, j) in urdf.joints.iter().enumerate() {
            if joint_names.insert(j.name.as_str(), ji).is_some() {
                return Err(self.tree_error(format!("duplicate joint `{}`", j.name)));
            }
            let parent = *urdf_link.get(j.parent.link.as_str()).ok_or_else(|| {
                self.tree_error(format!(
                    "joint `{}` has unknown parent link `{}`",
                    j.name, j.parent.link
                ))
            })?;
            let child = *urdf_link.get(j.child.link.as_str()).ok_or_else(|| {
                self.tree_error(format!(
                    "joint `{}` has unknown child link `{}`",
                    j.name, j.child.link
                ))
            })?;
            if let Some(other) = parent_joint_of[child] {
                return Err(self.tree_error(format!(
                    "link `{}` is the child of two joints, `{}` and `{}`",
                    j.child.link, urdf.joints[other].name, j.name
                )));
            }
            parent_joint_of[child] = Some(ji);
            children[parent].push(ji);
        }
        let roots: Vec<usize> = (0..urdf.links.len())
            .filter(|&i| parent_joint_of[i].is_none())
            .collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots.iter().map(|&i| urdf.links[i].name.as_str()).collect();
            return Err(self.tree_error(format!(
                "expected exactly one root link (a link that is no joint's child), found {}: {names:?}",
                roots.len()
            )));
        }

        // Depth-first pre-order from the root, children in URDF joint order.
        let mut order: Vec<usize> = Vec::with_capacity(urdf.links.len());
        let mut stack = vec![roots[0]];
        while let Some(l) = stack.pop() {
            order.push(l);
            for &ji in children[l].iter().rev() {
                stack.push(urdf_link[urdf.joints[ji].child.link.as_str()]);
            }
        }
        if order.len() != urdf.links.len() {
            let reached: std::collections::HashSet<usize> = order.iter().copied().collect();
            let missing: Vec<&str> = (0..urdf.links.len())
                .filter(|i| !reached.contains(i))
                .map(|i| urdf.links[i].name.as_str())
                .collect();
            return Err(self.tree_error(format!(
                "links not reachable from root `{}` (a joint cycle): {missing:?}",
                urdf.links[roots[0]].name
            )));
        }

        let mut new_index = vec![0usize; urdf.links.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }

        let mut links = Vec::with_capacity(order.len());
        let mut joints: Vec<Joint> = Vec::with_capacity(urdf.joints.len());
        let mut movable = Vec::new();
        for &old in &order {
            let ul = &urdf.links[old];
            let parent_joint = match parent_joint_of[old] {
                None => None,
                Some(ji) => {
                    let uj = &urdf.joints[ji];
                    let mut joint =
                        self.joint(uj, new_index[urdf_link[uj.parent.link.as_str()]])?;
                    joint.child_link = links.len();
                    if joint.kind.is_movable() {
                        joint.q_index = Some(movable.len());
                        movable.push(joints.len());
                    }
                    joints.push(joint);
                    Some(joints.len() - 1)
                }
            };
            links.push(Link {
                name: ul.name.clone(),
                parent_joint,
                inertial: self.inertial(ul)?,
                collisions: self.collisions(ul)?,
            });
        }

        let link_index: HashMap<String, usize> = links
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.clone(), i))
            .collect();
        let joint_index: HashMap<String, usize> = joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.clone(), i))
            .collect();
        for j in &joints {
            if let Some(m) = &j.mimic {
                match joint_index.get(&m.leader) {
                    Some(&leader)
                        if joints[leader].kind.is_movable() && leader != joint_index[&j.name] => {}
                    _ => {
                        return Err(self.invalid(
                            "joint",
                            &j.name,
                            format!(
                                "<mimic joint=\"{}\"> does not name another movable joint",
                                m.leader
                            ),
                        ));
                    }
                }
            }
        }

        let mut body_of_link = vec![0usize; links.len()];
        for i in 1..links.len() {
            let j = &joints[links[i].parent_joint.unwrap_or(0)];
            body_of_link[i] = if j.kind.is_movable() {
                i
            } else {
                body_of_link[j.parent_link]
            };
        }

        Ok(Robot {
            name: urdf.name,
            links,
            joints,
            movable,
            link_index,
            joint_index,
            body_of_link,
            source_name: self.source_name,
        })
    }

    fn joint(&self, uj: &urdf_rs::Joint, parent_link: usize) -> Result<Joint, RobotError> {
        use urdf_rs::JointType as T;
        let kind = match uj.joint_type {
            T::Fixed => JointKind::Fixed,
            T::Revolute => JointKind::Revolute,
            T::Continuous => JointKind::Continuous,
            T::Prismatic => JointKind::Prismatic,
            ref other => {
                return Err(RobotError::UnsupportedJoint {
                    source_name: self.source_name.clone(),
                    joint: uj.name.clone(),
                    joint_type: format!("{other:?}").to_lowercase(),
                });
            }
        };
        let finite3 = |v: [f64; 3]| v.iter().all(|x| x.is_finite());
        if !finite3(uj.origin.xyz.0) || !finite3(uj.origin.rpy.0) {
            return Err(self.invalid(
                "joint",
                &uj.name,
                format!(
                    "<origin xyz={:?} rpy={:?}> is not finite",
                    uj.origin.xyz.0, uj.origin.rpy.0
                ),
            ));
        }
        let axis_raw = Vector3::from(uj.axis.xyz.0);
        let axis = if kind.is_movable() {
            let norm = axis_raw.norm();
            if !norm.is_finite() || norm < 1e-12 {
                return Err(self.invalid(
                    "joint",
                    &uj.name,
                    format!("<axis xyz={:?}> has no direction", uj.axis.xyz.0),
                ));
            }
            Unit::new_normalize(axis_raw)
        } else {
            Vector3::x_axis()
        };
        let l = &uj.limit;
        let limits = match kind {
            JointKind::Fixed => JointLimits {
                lower: 0.0,
                upper: 0.0,
                velocity: 0.0,
                effort: 0.0,
            },
            JointKind::Continuous => JointLimits {
                lower: f64::NEG_INFINITY,
                upper: f64::INFINITY,
                velocity: l.velocity,
                effort: l.effort,
            },
            JointKind::Revolute | JointKind::Prismatic => {
                if l.lower.is_nan() || l.upper.is_nan() || l.lower > l.upper {
                    return Err(self.invalid(
                        "joint",
                        &uj.name,
                        format!(
                            "<limit lower={} upper={}>: expected lower <= upper",
                            l.lower, l.upper
                        ),
                    ));
                }
                JointLimits {
                    lower: l.lower,
                    upper: l.upper,
                    velocity: l.velocity,
                    effort: l.effort,
                }
            }
        };
        if limits.velocity.is_nan()
            || limits.velocity < 0.0
            || limits.effort.is_nan()
            || limits.effort < 0.0
        {
            return Err(self.invalid(
                "joint",
                &uj.name,
                format!(
                    "<limit velocity={} effort={}>: expected values >= 0",
                    limits.velocity, limits.effort
                ),
            ));
        }
        let mimic = match (&uj.mimic, kind.is_movable()) {
            (Some(m), true) => Some(Mimic {
                leader: m.joint.clone(),
                multiplier: m.multiplier.unwrap_or(1.0),
                offset: m.offset.unwrap_or(0.0),
            }),
            _ => None,
        };
        Ok(Joint {
            name: uj.name.clone(),
            kind,
            parent_link,
            child_link: 0,
            parent_from_joint: pose_from_urdf(&uj.origin),
            axis,
            q_index: None,
            limits,
            mimic,
        })
    }

    fn inertial(&self, ul: &urdf_rs::Link) -> Result<Option<Inertial>, RobotError> {
        let i = &ul.inertial;
        let m = i.mass.value;
        if !m.is_finite() || m < 0.0 {
            return Err(self.invalid(
                "link",
                &ul.name,
                format!("<mass value={m}>: expected a finite value >= 0 kg"),
            ));
        }
        if m == 0.0 {
            return Ok(None);
        }
        let t = &i.inertia;
        let inertia = Matrix3::new(
            t.ixx, t.ixy, t.ixz, //
            t.ixy, t.iyy, t.iyz, //
            t.ixz, t.iyz, t.izz,
        );
        if inertia.iter().any(|v| !v.is_finite()) {
            return Err(self.invalid("link", &ul.name, "<inertia> is not finite".into()));
        }
        Ok(Some(Inertial {
            mass_kg: m,
            link_from_com: pose_from_urdf(&i.origin),
            inertia_kgm2: inertia,
        }))
    }

    fn collisions(&self, ul: &urdf_rs::Link) -> Result<Vec<CollisionSpec>, RobotError> {
        ul.collision
            .iter()
            .map(|c| {
                let positive = |what: &str, v: f64| {
                    if v.is_finite() && v > 0.0 {
                        Ok(v)
                    } else {
                        Err(self.invalid(
                            "link",
                            &ul.name,
                            format!("collision {what} = {v}: expected a finite value > 0 m"),
                        ))
                    }
                };
                let geometry = match &c.geometry {
                    urdf_rs::Geometry::Box { size } => {
                        for v in size.0 {
                            positive("box size", v)?;
                        }
                        GeometrySpec::Box {
                            size_m: Vector3::from(size.0),
                        }
                    }
                    urdf_rs::Geometry::Cylinder { radius, length } => GeometrySpec::Cylinder {
                        radius_m: positive("cylinder radius", *radius)?,
                        length_m: positive("cylinder length", *length)?,
                    },
                    urdf_rs::Geometry::Capsule { radius, length } => GeometrySpec::Capsule {
                        radius_m: positive("capsule radius", *radius)?,
                        length_m: positive("capsule length", *length)?,
                    },
                    urdf_rs::Geometry::Sphere { radius } => GeometrySpec::Sphere {
                        radius_m: positive("sphere radius", *radius)?,
                    },
                    urdf_rs::Geometry::Mesh { filename, scale } => {
                        let scale = scale
                            .map(|s| Vector3::from(s.0))
                            .unwrap_or(Vector3::repeat(1.0));
                        if scale.iter().any(|v| !v.is_finite() || *v == 0.0) {
                            return Err(self.invalid(
                                "link",
                                &ul.name,
                                format!(
                                    "mesh `{filename}` scale {:?} has a zero or non-finite entry",
                                    scale.as_slice()
                                ),
                            ));
                        }
                        GeometrySpec::Mesh {
                            uri: filename.clone(),
                            path: self.resolve(&ul.name, filename)?,
                            scale,
                        }
                    }
                };
                Ok(CollisionSpec {
                    link_from_geometry: pose_from_urdf(&c.origin),
                    geometry,
                })
            })
            .collect()
    }

    /// `package://name/rest` through the search path, `file://` as an absolute path, anything
    /// else relative to the URDF's folder.
    fn resolve(&self, link: &str, uri: &str) -> Result<PathBuf, RobotError> {
        if let Some(rest) = uri.strip_prefix("package://") {
            let (package, tail) = rest.split_once('/').unwrap_or((rest, ""));
            return self
                .package_paths
                .iter()
                .find(|(name, _)| name == package)
                .map(|(_, folder)| folder.join(tail))
                .ok_or_else(|| RobotError::UnknownPackage {
                    source_name: self.source_name.clone(),
                    link: link.to_string(),
                    uri: uri.to_string(),
                    package: package.to_string(),
                    known: self.package_paths.iter().map(|(n, _)| n.clone()).collect(),
                });
        }
        if let Some(abs) = uri.strip_prefix("file://") {
            return Ok(PathBuf::from(abs));
        }
        Ok(self.base_dir.join(uri))
    }
}

/// The centre of mass of `inertial` in the root frame, given `root_from_link`.
pub(crate) fn com_in_root(root_from_link: &Isometry3<f64>, inertial: &Inertial) -> Point3<f64> {
    root_from_link * Point3::from(inertial.link_from_com.translation.vector)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_robots::{self, PLANAR_2R, SPATIAL_6};

    fn load_err(xml: &str) -> String {
        Robot::from_urdf_str(xml, Path::new("/base"), &[])
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn joint_order_is_depth_first_with_children_in_urdf_order() {
        // Joints listed out of tree order: root's children are, in URDF order, jb then ja.
        let xml = r#"<robot name="branch">
          <link name="root"/><link name="a"/><link name="a2"/><link name="b"/>
          <joint name="ja2" type="revolute"><parent link="a"/><child link="a2"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
          <joint name="jb" type="prismatic"><parent link="root"/><child link="b"/><limit lower="0" upper="0.1" effort="20" velocity="0.1"/></joint>
          <joint name="ja" type="continuous"><parent link="root"/><child link="a"/></joint>
        </robot>"#;
        let r = Robot::from_urdf_str(xml, Path::new("."), &[]).unwrap();
        assert_eq!(r.root_link(), "root");
        assert_eq!(r.joint_names(), ["jb", "ja", "ja2"]);
        assert_eq!(r.link_names(), ["root", "b", "a", "a2"]);
        assert_eq!(r.dof(), 3);
        let limits = r.joint_limits();
        assert_eq!(
            limits[0],
            JointLimits {
                lower: 0.0,
                upper: 0.1,
                velocity: 0.1,
                effort: 20.0
            }
        );
        assert!(limits[1].lower == f64::NEG_INFINITY && limits[1].upper == f64::INFINITY);
        assert!(!limits[1].is_bounded() && limits[2].is_bounded());
        assert_eq!(r.parent_link("a2").unwrap(), Some("a"));
        assert_eq!(r.parent_link("root").unwrap(), None);
    }

    #[test]
    fn planar_arm_structure() {
        let r = test_robots::load(PLANAR_2R);
        assert_eq!(r.name(), "planar2r");
        assert_eq!(r.dof(), 2);
        assert_eq!(r.joint_names(), ["j1", "j2"]);
        // `tip` is fixed to `link2`: one body; `link1`/`link2` are adjacent, `base`/`link2` not.
        let i = |n| r.link_index(n).unwrap();
        assert!(r.same_body(i("link2"), i("tip")));
        assert!(r.adjacent_bodies(i("link1"), i("tip")));
        assert!(r.adjacent_bodies(i("base"), i("link1")));
        assert!(!r.adjacent_bodies(i("base"), i("link2")));
    }

    #[test]
    fn limits_helpers() {
        let r = test_robots::load(SPATIAL_6);
        let mut q = vec![10.0, -10.0, 1.0, 0.0, 100.0, 0.0];
        assert!(!r.within_limits(&q).unwrap());
        r.clamp_to_limits(&mut q).unwrap();
        assert_eq!(q, vec![3.1, -2.0, 0.2, 0.0, 100.0, 0.0]); // a5 is continuous
        assert!(r.within_limits(&q).unwrap());
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..100 {
            let q = r.random_configuration(&mut rng);
            assert!(r.within_limits(&q).unwrap());
            assert!(q[4].abs() <= std::f64::consts::PI);
        }
        assert!(matches!(
            r.within_limits(&[0.0]),
            Err(RobotError::WrongDof {
                got: 1,
                expected: 6,
                ..
            })
        ));
        let err = r
            .link_pose(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0], "tool")
            .unwrap_err()
            .to_string();
        assert!(err.contains("a2") && err.contains("NaN"), "{err}");
    }

    #[test]
    fn mimic_joints_follow_their_leader_on_request() {
        let xml = r#"<robot name="grip">
          <link name="palm"/><link name="l"/><link name="r"/>
          <joint name="left" type="prismatic"><parent link="palm"/><child link="l"/><axis xyz="0 1 0"/>
            <limit lower="0" upper="0.05" effort="20" velocity="0.1"/></joint>
          <joint name="right" type="prismatic"><parent link="palm"/><child link="r"/><axis xyz="0 -1 0"/>
            <limit lower="0" upper="0.05" effort="20" velocity="0.1"/><mimic joint="left" multiplier="2" offset="0.001"/></joint>
        </robot>"#;
        let r = Robot::from_urdf_str(xml, Path::new("."), &[]).unwrap();
        assert_eq!(r.dof(), 2, "mimic joints stay in the joint vector");
        let mut q = vec![0.02, 0.0];
        r.apply_mimic(&mut q).unwrap();
        assert!((q[1] - 0.041).abs() < 1e-15);
        let bad = xml.replace(r#"<mimic joint="left""#, r#"<mimic joint="nope""#);
        let err = Robot::from_urdf_str(&bad, Path::new("."), &[])
            .unwrap_err()
            .to_string();
        assert!(err.contains("right") && err.contains("nope"), "{err}");
    }

    #[test]
    fn tree_errors_name_the_problem() {
        let two_roots = r#"<robot name="x"><link name="a"/><link name="b"/></robot>"#;
        let e = load_err(two_roots);
        assert!(
            e.contains("exactly one root") && e.contains("\"a\"") && e.contains("\"b\""),
            "{e}"
        );

        let unknown_parent = r#"<robot name="x"><link name="a"/><link name="b"/>
          <joint name="j" type="fixed"><parent link="zz"/><child link="b"/></joint></robot>"#;
        let e = load_err(unknown_parent);
        assert!(e.contains("`j`") && e.contains("`zz`"), "{e}");

        let floating = r#"<robot name="x"><link name="a"/><link name="b"/>
          <joint name="free" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
        let e = load_err(floating);
        assert!(e.contains("`free`") && e.contains("floating"), "{e}");

        let inverted = r#"<robot name="x"><link name="a"/><link name="b"/>
          <joint name="j" type="revolute"><parent link="a"/><child link="b"/>
          <limit lower="1" upper="-1" effort="1" velocity="1"/></joint></robot>"#;
        let e = load_err(inverted);
        assert!(
            e.contains("`j`") && e.contains("lower=1") && e.contains("upper=-1"),
            "{e}"
        );

        let zero_axis = r#"<robot name="x"><link name="a"/><link name="b"/>
          <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/>
          <limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        assert!(load_err(zero_axis).contains("no direction"));

        let dup = r#"<robot name="x"><link name="a"/><link name="a"/></robot>"#;
        assert!(load_err(dup).contains("duplicate link `a`"));

        let negative_mass = r#"<robot name="x"><link name="a"><inertial><mass value="-1"/>
          <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link></robot>"#;
        let e = load_err(negative_mass);
        assert!(e.contains("link `a`") && e.contains("-1"), "{e}");

        assert!(load_err("<robot name='x'><link").contains("invalid URDF"));
    }

    #[test]
    fn mesh_paths_resolve_through_packages_and_the_urdf_folder() {
        let xml = r#"<robot name="m">
          <link name="a"><collision><geometry><mesh filename="package://pkg/meshes/a.stl" scale="2 2 2"/></geometry></collision></link>
          <link name="b"><collision><geometry><mesh filename="meshes/b.obj"/></geometry></collision></link>
          <joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint>
        </robot>"#;
        let pkgs = vec![("pkg".to_string(), PathBuf::from("/data/pkg_root"))];
        let r = Robot::from_urdf_str(xml, Path::new("/urdf_dir"), &pkgs).unwrap();
        let path_of = |l: usize| match &r.links()[l].collisions[0].geometry {
            GeometrySpec::Mesh { path, scale, .. } => (path.clone(), *scale),
            other => panic!("{other:?}"),
        };
        assert_eq!(
            path_of(0),
            (
                PathBuf::from("/data/pkg_root/meshes/a.stl"),
                Vector3::repeat(2.0)
            )
        );
        assert_eq!(path_of(1).0, PathBuf::from("/urdf_dir/meshes/b.obj"));

        let err = Robot::from_urdf_str(xml, Path::new("/urdf_dir"), &[])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("package `pkg`") && err.contains("link `a`"),
            "{err}"
        );
    }
}
