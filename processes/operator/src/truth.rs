//! Did the executed grasp hold the object? Decided against the simulator's ground truth (the
//! scene file the simulated camera renders) from the arm's measured joint states.
//!
//! The simulated drives model no contact forces (a closing finger stops where it is told, not
//! where it meets the object), so the criterion is kinematic and conservative:
//!
//! 1. **Closed**: the joint state where the gripper finished closing: after the widest opening
//!    of the execution, the first sample whose finger position is within `settle_m` of the
//!    smallest position that follows.
//! 2. **Contact**: each finger's inner face (sampled on a grid, in the finger link's frame)
//!    touches the target object: the face's smallest signed distance to the object is at
//!    most `contact_tolerance_m` (a finger that stops short holds nothing) and at least
//!    `-max_penetration_m` (a finger that ended deep inside the object closed on something
//!    else than its surface; the planner squeezes by `close_squeeze_m`, a few mm).
//! 3. **Antipodal**: each finger's face touches the object in one or more patches (the face
//!    points within `contact_depth_m` of its deepest one, the give of a finger pad; a flat
//!    face on a convex surface makes one patch, on a concave one, such as a ring's inner side,
//!    it rests on two separate ones at its edges). A patch's contact is the centre of its
//!    deepest face points, backed off along the finger's closing travel to where it first
//!    touched the surface. A face point whose closing travel took it through a wall and out
//!    of it (the simulation squeezes a finger through a pipe's 4 mm wall into its bore; a
//!    real finger stops on the wall) is read where it first touched instead: its depth is the
//!    travel past that touch. The finger holds when its push lies in the convex cone spanned by
//!    the friction cones (`friction_cone_deg`) about the object's outward normals at its
//!    contacts: every contact force can then stay inside its cone. With one contact this is
//!    the two-contact test of GPD's labels (Nguyen's force-closure condition for two soft
//!    fingers with Coulomb friction `mu >= tan(cone)`): the normal within the cone of the
//!    direction from the object to that finger. The verdict also says whether the deepest
//!    contact alone passes (`single_contact_success`, the stricter reading).
//! 4. **Nothing else**: no other object (the support included) is within
//!    `contact_tolerance_m` inside a finger's face, and the line between the two contacts
//!    passes through no other object.
//! 5. **Lifted**: after the close the hand rises by at least `min_lift_m` with the fingers
//!    still closed (within `settle_m`): the object, held by 2-4, rises with it and leaves its
//!    support.
//!
//! Meshes in the scene have no analytic signed distance and are left out (a mesh target
//! cannot be judged: the verdict says so).

use camera_ingest::Scene;
use grasp_detection::contact::in_friction_hull;
use motion_planner::environment::SolidShape;
use motion_planner::scene::solid_of;
use nalgebra::{Isometry3, Point3, Vector3};
use robot_model::Robot;

/// The thresholds and the gripper's finger geometry.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JudgeParams {
    /// The prismatic joint of the first finger (its position is one finger's travel).
    pub finger_joint: String,
    /// The two finger links, with the sign of their closing axis: the finger's inner face
    /// lies in the plane `y = 0` of its link frame and faces `-sign * y` (toward the other
    /// finger).
    pub finger_links: [(String, f64); 2],
    /// The inner face's extent in the finger link frame: `x` range and `z` range, m.
    pub face_x_m: [f64; 2],
    /// See `face_x_m`.
    pub face_z_m: [f64; 2],
    /// The link whose origin's height tells the lift.
    pub hand_link: String,
    /// Contact when the face comes this close to the object, m.
    pub contact_tolerance_m: f64,
    /// Deepest a finger face may end inside the object, m.
    pub max_penetration_m: f64,
    /// Friction cone half-angle of the antipodal test, degrees.
    pub friction_cone_deg: f64,
    /// Face points this much deeper than the face's deepest one still touch (the give of a
    /// finger pad), m: they make the face's contact patches.
    pub contact_depth_m: f64,
    /// Smallest rise of the hand after the close, m.
    pub min_lift_m: f64,
    /// Finger position tolerance for "closed" and "still closed", m.
    pub settle_m: f64,
}

impl Default for JudgeParams {
    /// The default rescue arm's gripper (`config/robots/rescue_arm.urdf`: 20 x 60 mm finger
    /// faces) and the GPD friction cone of `config/grasp_detection.toml`.
    fn default() -> Self {
        Self {
            finger_joint: "finger_left_joint".into(),
            finger_links: [
                ("finger_left_link".into(), 1.0),
                ("finger_right_link".into(), -1.0),
            ],
            face_x_m: [-0.01, 0.01],
            face_z_m: [0.0, 0.06],
            hand_link: "gripper_base_link".into(),
            contact_tolerance_m: 0.003,
            max_penetration_m: 0.008,
            friction_cone_deg: 20.0,
            contact_depth_m: 0.0015,
            min_lift_m: 0.05,
            settle_m: 0.0005,
        }
    }
}

/// The outcome, with every measured quantity (for the scenario's report).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Verdict {
    /// All five conditions hold.
    pub success: bool,
    /// Why not (empty on success).
    pub failures: Vec<String>,
    /// Index of the closed sample in the joint states given.
    pub closed_sample: Option<usize>,
    /// Opening between the finger faces when closed, m.
    pub closed_opening_m: Option<f64>,
    /// Per finger: smallest signed distance of its face to the target, m.
    pub face_distance_m: [Option<f64>; 2],
    /// Per finger: angle between the target's normal at the deepest contact and the
    /// direction to the finger, degrees.
    pub normal_angle_deg: [Option<f64>; 2],
    /// Per finger: the same angle at each of its contact patches, degrees.
    pub contact_angles_deg: [Vec<f64>; 2],
    /// `success`, and each finger's deepest contact alone is within the friction cone (the
    /// single-contact reading of the antipodal test).
    pub single_contact_success: bool,
    /// Other objects a finger touches or the fingers enclose.
    pub other_objects: Vec<String>,
    /// Rise of the hand after the close with the fingers closed, m.
    pub lift_m: Option<f64>,
}

/// One scene primitive as an analytic solid in the robot base frame.
struct Solid {
    label: u16,
    object_from_base: Isometry3<f64>,
    shape: SolidShape,
}

/// The judge of one scene and robot.
pub struct GraspJudge<'r> {
    robot: &'r Robot,
    solids: Vec<Solid>,
    names: Vec<String>,
    supports: Vec<u16>,
    mesh_labels: Vec<u16>,
    params: JudgeParams,
    finger_q: usize,
    finger_links: [(usize, f64); 2],
    hand_link: usize,
}

impl std::fmt::Debug for GraspJudge<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GraspJudge")
            .field("solids", &self.solids.len())
            .field("params", &self.params)
            .finish()
    }
}

/// The scene camera ingest renders, when `camera_config` (its config file) exists and its
/// source is the simulated camera: the ground truth an executed grasp is judged against in
/// simulation. `Ok(None)`: no simulator (a real camera, or no such file).
pub fn simulated_scene(camera_config: &std::path::Path) -> Result<Option<Scene>, String> {
    let text = match std::fs::read_to_string(camera_config) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", camera_config.display())),
    };
    let config: camera_ingest::config::IngestConfig =
        transport::config::parse_toml(&text, camera_config).map_err(|e| e.to_string())?;
    if config.source != camera_ingest::config::SourceKind::Sim {
        return Ok(None);
    }
    let dir = camera_config.parent().unwrap_or(std::path::Path::new("."));
    let path = dir.join(&config.sim.scene);
    Scene::load(&path)
        .map(Some)
        .map_err(|e| format!("the simulated scene {}: {e}", path.display()))
}

impl<'r> GraspJudge<'r> {
    /// A judge for `scene` (world frame; the robot base at `scene.world_from_base`).
    pub fn new(robot: &'r Robot, scene: &Scene, params: JudgeParams) -> Result<Self, String> {
        let base_from_world = scene.world_from_base.inverse();
        let mut solids = Vec::new();
        let mut mesh_labels = Vec::new();
        for p in &scene.primitives {
            match solid_of(&p.shape) {
                Some(shape) => solids.push(Solid {
                    label: p.label,
                    object_from_base: (base_from_world * p.world_from_object).inverse(),
                    shape,
                }),
                None => mesh_labels.push(p.label),
            }
        }
        let names = scene.instances.iter().map(|i| i.name.clone()).collect();
        let supports = scene
            .instances
            .iter()
            .filter(|i| i.support)
            .map(|i| i.label)
            .collect();
        let joint = robot
            .joints()
            .iter()
            .find(|j| j.name == params.finger_joint)
            .ok_or_else(|| format!("the robot has no joint `{}`", params.finger_joint))?;
        let finger_q = joint
            .q_index
            .ok_or_else(|| format!("joint `{}` does not move", params.finger_joint))?;
        let link = |name: &str| robot.link_index(name).map_err(|e| e.to_string());
        let finger_links = [
            (link(&params.finger_links[0].0)?, params.finger_links[0].1),
            (link(&params.finger_links[1].0)?, params.finger_links[1].1),
        ];
        let hand_link = link(&params.hand_link)?;
        Ok(Self {
            robot,
            solids,
            names,
            supports,
            mesh_labels,
            params,
            finger_q,
            finger_links,
            hand_link,
        })
    }

    /// The object (not a support) nearest to `p` (base frame), e.g. to the executed grasp's
    /// TCP: the object the grasp was meant for.
    pub fn object_at(&self, p: &Point3<f64>) -> Option<u16> {
        self.solids
            .iter()
            .filter(|s| !self.supports.contains(&s.label))
            .map(|s| (s.label, s.shape.signed_distance(&(s.object_from_base * p))))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(l, _)| l)
    }

    /// The name of instance `label`.
    pub fn name(&self, label: u16) -> &str {
        self.names
            .get(usize::from(label).wrapping_sub(1))
            .map_or("?", String::as_str)
    }

    /// The label of the instance called `name`.
    pub fn label_of(&self, name: &str) -> Option<u16> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| (i + 1) as u16)
    }

    /// Signed distance of `p` (base frame) to instance `label` (min over its primitives;
    /// infinite for a label without analytic solids).
    pub fn distance_to(&self, label: u16, p: &Point3<f64>) -> f64 {
        self.solids
            .iter()
            .filter(|s| s.label == label)
            .map(|s| s.shape.signed_distance(&(s.object_from_base * p)))
            .fold(f64::INFINITY, f64::min)
    }

    /// The nearest other instance to `p` and its signed distance.
    fn nearest_other(&self, label: u16, p: &Point3<f64>) -> Option<(u16, f64)> {
        self.solids
            .iter()
            .filter(|s| s.label != label)
            .map(|s| (s.label, s.shape.signed_distance(&(s.object_from_base * p))))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Outward unit normal of instance `label` at `p` (central differences).
    pub fn normal(&self, label: u16, p: &Point3<f64>) -> Vector3<f64> {
        let h = 1e-4;
        let d =
            |v: Vector3<f64>| self.distance_to(label, &(p + v)) - self.distance_to(label, &(p - v));
        let g = Vector3::new(
            d(Vector3::x() * h),
            d(Vector3::y() * h),
            d(Vector3::z() * h),
        );
        g.try_normalize(1e-12).unwrap_or_else(Vector3::z)
    }

    /// Judges the execution given by `samples` (measured joint positions, robot joint order,
    /// in time order; mimic joints are applied here) on instance `target`.
    pub fn judge(&self, target: u16, samples: &[Vec<f64>]) -> Verdict {
        let mut v = Verdict {
            success: false,
            failures: Vec::new(),
            closed_sample: None,
            closed_opening_m: None,
            face_distance_m: [None; 2],
            normal_angle_deg: [None; 2],
            contact_angles_deg: [Vec::new(), Vec::new()],
            single_contact_success: false,
            other_objects: Vec::new(),
            lift_m: None,
        };
        if self.mesh_labels.contains(&target) || !self.solids.iter().any(|s| s.label == target) {
            v.failures.push(format!(
                "`{}` has no analytic shape to judge",
                self.name(target)
            ));
            return v;
        }
        let p = &self.params;
        let mut qs: Vec<Vec<f64>> = samples.to_vec();
        for q in &mut qs {
            if self.robot.apply_mimic(q).is_err() {
                v.failures
                    .push("a joint state does not fit the robot".into());
                return v;
            }
        }
        let finger: Vec<f64> = qs.iter().map(|q| q[self.finger_q]).collect();
        let Some(peak) = (0..finger.len()).max_by(|&a, &b| finger[a].total_cmp(&finger[b])) else {
            v.failures.push("no joint states recorded".into());
            return v;
        };
        let lowest = finger[peak..].iter().copied().fold(f64::INFINITY, f64::min);
        let Some(closed) = (peak..finger.len()).find(|&i| finger[i] <= lowest + p.settle_m) else {
            v.failures.push("the gripper never closed".into());
            return v;
        };
        if finger[peak] - lowest < p.settle_m {
            v.failures.push("the gripper never closed".into());
            return v;
        }
        v.closed_sample = Some(closed);
        v.closed_opening_m = Some(2.0 * finger[closed]);
        // How far each finger travelled from the widest opening to the close.
        let travel = finger[peak] - finger[closed];
        let Ok(poses) = self.robot.forward_kinematics(&qs[closed]) else {
            v.failures.push("forward kinematics failed".into());
            return v;
        };

        // 2-4 at the closed configuration.
        let mut contacts = [Point3::origin(); 2];
        let mut single_off = false;
        let mut others = std::collections::BTreeSet::new();
        for (k, &(link, sign)) in self.finger_links.iter().enumerate() {
            let pose = poses[link];
            // The direction from the object to this finger: the finger's closing axis
            // reversed (the face pushes along -sign * y).
            let to_finger = pose.rotation * (Vector3::y() * sign);
            const N: usize = 9;
            let mut face = Vec::with_capacity(N * N);
            for i in 0..N {
                for j in 0..N {
                    let x =
                        p.face_x_m[0] + (p.face_x_m[1] - p.face_x_m[0]) * i as f64 / (N - 1) as f64;
                    let z =
                        p.face_z_m[0] + (p.face_z_m[1] - p.face_z_m[0]) * j as f64 / (N - 1) as f64;
                    let pt = pose * Point3::new(x, 0.0, z);
                    face.push(self.face_point(target, &pt, &to_finger, travel));
                    if let Some((l, od)) = self.nearest_other(target, &pt)
                        && od < -p.contact_tolerance_m
                    {
                        others.insert(l);
                    }
                }
            }
            let best = face.iter().map(|f| f.0).fold(f64::INFINITY, f64::min);
            v.face_distance_m[k] = Some(best);
            if best > p.contact_tolerance_m {
                v.failures.push(format!(
                    "finger {k} stops {:.1} mm short of `{}`",
                    best * 1e3,
                    self.name(target)
                ));
            } else if best < -p.max_penetration_m {
                v.failures.push(format!(
                    "finger {k} ends {:.1} mm inside `{}`",
                    -best * 1e3,
                    self.name(target)
                ));
            }
            let touches: Vec<Touch> = contact_patches(&face, N, best + p.contact_depth_m)
                .iter()
                .map(|patch| self.touch(target, &face, patch, &to_finger))
                .collect();
            // The deepest patch is the contact of the single-contact test and of the line
            // between the fingers.
            let first = touches
                .iter()
                .min_by(|a, b| a.depth.total_cmp(&b.depth))
                .expect("the deepest face point is in a patch");
            contacts[k] = first.face_point;
            let angle = first.angle_deg(&to_finger);
            v.normal_angle_deg[k] = Some(angle);
            v.contact_angles_deg[k] = touches.iter().map(|t| t.angle_deg(&to_finger)).collect();
            single_off |= angle > p.friction_cone_deg;
            let normals: Vec<Vector3<f64>> = touches.iter().map(|t| t.normal).collect();
            if !in_friction_hull(&to_finger, &normals, p.friction_cone_deg.to_radians()) {
                v.failures.push(format!(
                    "finger {k}: the surface normal is {angle:.1} deg off the closing axis (cone {:.0} deg){}",
                    p.friction_cone_deg,
                    if touches.len() > 1 {
                        format!(
                            ", and its {} contacts' cones together do not hold the push either",
                            touches.len()
                        )
                    } else {
                        String::new()
                    }
                ));
            }
        }
        const M: usize = 16;
        for i in 1..M {
            let t = i as f64 / M as f64;
            let pt = contacts[0] + (contacts[1] - contacts[0]) * t;
            if let Some((l, od)) = self.nearest_other(target, &pt)
                && od < 0.0
            {
                others.insert(l);
            }
        }
        v.other_objects = others.iter().map(|&l| self.name(l).to_string()).collect();
        if !v.other_objects.is_empty() {
            v.failures.push(format!(
                "the fingers also hold {}",
                v.other_objects.join(", ")
            ));
        }

        // 5: the rise with the fingers still closed.
        let z0 = poses[self.hand_link].translation.z;
        let mut rise = 0.0f64;
        for q in qs[closed..].iter() {
            if q[self.finger_q] > finger[closed] + p.settle_m {
                break;
            }
            if let Ok(l) = self.robot.forward_kinematics(q) {
                rise = rise.max(l[self.hand_link].translation.z - z0);
            }
        }
        v.lift_m = Some(rise);
        if rise < p.min_lift_m {
            v.failures.push(format!(
                "lifted {:.0} mm with the fingers closed (at least {:.0} mm needed)",
                rise * 1e3,
                p.min_lift_m * 1e3
            ));
        }
        v.success = v.failures.is_empty();
        v.single_contact_success = v.success && !single_off;
        v
    }

    /// A face point at the close (`p`) as the contact test reads it: its signed distance to
    /// the object and `p`; but when its closing travel (from `p + to_finger * travel`, the
    /// widest opening, to `p`) entered the object and left it again, it passed through a
    /// wall, which a real finger does not: then minus the travel past its first touch, and
    /// the touch point. The path is walked in steps of at most 1 mm and never more than the
    /// distance to the object's surface, so no wall is skipped; the entry is bisected.
    fn face_point(
        &self,
        target: u16,
        p: &Point3<f64>,
        to_finger: &Vector3<f64>,
        travel: f64,
    ) -> (f64, Point3<f64>) {
        let closed = (self.distance_to(target, p), *p);
        let at = |t: f64| p + to_finger * t;
        let step = |d: f64| d.abs().clamp(1e-4, 1e-3);
        // From the opening to the first entry.
        let (mut t, mut d) = (travel, self.distance_to(target, &at(travel)));
        if d <= 0.0 {
            return closed;
        }
        loop {
            if t <= 0.0 {
                return closed;
            }
            let next = (t - step(d)).max(0.0);
            let dn = self.distance_to(target, &at(next));
            if dn <= 0.0 {
                let (mut inside, mut outside) = (next, t);
                for _ in 0..30 {
                    let mid = 0.5 * (inside + outside);
                    if self.distance_to(target, &at(mid)) <= 0.0 {
                        inside = mid;
                    } else {
                        outside = mid;
                    }
                }
                (t, d) = (next, dn);
                let entry = outside;
                // Through the material towards the close: out again?
                loop {
                    if d > 0.0 {
                        return (-entry, at(entry));
                    }
                    if t <= 0.0 {
                        return closed;
                    }
                    t = (t - step(d)).max(0.0);
                    d = self.distance_to(target, &at(t));
                }
            }
            (t, d) = (next, dn);
        }
    }

    /// One contact patch of a finger face: its contact at the centre of its deepest points
    /// (within half a millimetre: a flat face on a flat side touches all over), backed off
    /// along the finger's closing travel to where it first touched the surface (the drives
    /// model no contact, so a squeezing finger ends inside the object; inside a thin wall the
    /// deepest point's nearest surface is the wall's far side, whose normal points the wrong
    /// way), and the object's outward normal there.
    fn touch(
        &self,
        target: u16,
        face: &[(f64, Point3<f64>)],
        patch: &[usize],
        to_finger: &Vector3<f64>,
    ) -> Touch {
        let depth = patch
            .iter()
            .map(|&i| face[i].0)
            .fold(f64::INFINITY, f64::min);
        let deep: Vec<Vector3<f64>> = patch
            .iter()
            .filter(|&&i| face[i].0 <= depth + 0.0005)
            .map(|&i| face[i].1.coords)
            .collect();
        let face_point = Point3::from(deep.iter().sum::<Vector3<f64>>() / deep.len() as f64);
        let at = if depth < 0.0 {
            let (mut lo, mut hi) = (0.0, -depth + self.params.max_penetration_m);
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                if self.distance_to(target, &(face_point + to_finger * mid)) < 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            face_point + to_finger * hi
        } else {
            face_point
        };
        Touch {
            face_point,
            depth,
            normal: self.normal(target, &at),
        }
    }
}

/// Where a finger face touches the object.
struct Touch {
    /// The centre of the patch's deepest face points.
    face_point: Point3<f64>,
    /// The patch's smallest signed distance to the object, m.
    depth: f64,
    /// The object's outward normal where the face first touched it.
    normal: Vector3<f64>,
}

impl Touch {
    /// Angle between the normal and the direction to the finger, degrees.
    fn angle_deg(&self, to_finger: &Vector3<f64>) -> f64 {
        self.normal
            .dot(to_finger)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }
}

/// The contact patches of a face sampled on an `n` x `n` grid (`face[i * n + j]`, signed
/// distance first): the face points within `depth` of the object, grouped into 8-connected
/// regions of the grid. A flat face on a convex surface touches in one patch; on a concave one
/// (a ring's inner side) it can rest on two separate ones, at its edges.
fn contact_patches(face: &[(f64, Point3<f64>)], n: usize, depth: f64) -> Vec<Vec<usize>> {
    let mut seen = vec![false; face.len()];
    let mut patches = Vec::new();
    for start in 0..face.len() {
        if seen[start] || face[start].0 > depth {
            continue;
        }
        seen[start] = true;
        let mut patch = vec![start];
        let mut next = 0;
        while next < patch.len() {
            let (i, j) = (patch[next] / n, patch[next] % n);
            next += 1;
            for di in -1i64..=1 {
                for dj in -1i64..=1 {
                    let (a, b) = (i as i64 + di, j as i64 + dj);
                    if a < 0 || b < 0 || a >= n as i64 || b >= n as i64 {
                        continue;
                    }
                    let m = a as usize * n + b as usize;
                    if !seen[m] && face[m].0 <= depth {
                        seen[m] = true;
                        patch.push(m);
                    }
                }
            }
        }
        patches.push(patch);
    }
    patches
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::{Path, PathBuf};

    fn robot() -> (Robot, Vec<f64>) {
        let path =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/rescue_arm.toml");
        let (robot, cfg) = robot_model::load_robot_config(&path, &[]).unwrap();
        let home = cfg.home_configuration(&robot).unwrap();
        (robot, home)
    }

    fn with_fingers(robot: &Robot, q: &[f64], f: f64) -> Vec<f64> {
        let mut q = q.to_vec();
        let i = robot
            .joints()
            .iter()
            .find(|j| j.name == "finger_left_joint")
            .and_then(|j| j.q_index)
            .unwrap();
        q[i] = f;
        robot.apply_mimic(&mut q).unwrap();
        q
    }

    /// A scene with one box between the fingers at `q` (centred on the finger faces, turned
    /// by `yaw_deg` about the hand's finger axis), `width` m wide along the closing axis, and
    /// a ground plane 0.5 m below the base.
    fn scene_around(robot: &Robot, q: &[f64], width: f64, turn_deg: f64) -> Scene {
        parse(&scene_text(robot, q, width, turn_deg, ""))
    }

    fn parse(text: &str) -> Scene {
        Scene::from_toml_str(text, Path::new("t.toml")).unwrap()
    }

    /// A scene of one object called `block` (`shape` holds its shape keys) at `centre`, turned
    /// by `rotation` (robot base frame = world).
    fn one_block(
        shape: &str,
        centre: &Point3<f64>,
        rotation: &nalgebra::UnitQuaternion<f64>,
    ) -> Scene {
        let (roll, pitch, yaw) = rotation.euler_angles();
        parse(&format!(
            "[scene]\nname = \"t\"\n[[objects]]\nname = \"block\"\n{shape}\n\
             pose = {{ position_m = [{}, {}, {}], rpy_deg = [{}, {}, {}] }}\n",
            centre.x,
            centre.y,
            centre.z,
            roll.to_degrees(),
            pitch.to_degrees(),
            yaw.to_degrees()
        ))
    }

    /// [`scene_around`]'s file; `extra` is a box `extra_size` at the block's centre.
    fn scene_text(robot: &Robot, q: &[f64], width: f64, turn_deg: f64, extra: &str) -> String {
        let poses = robot.forward_kinematics(q).unwrap();
        let l = poses[robot.link_index("finger_left_link").unwrap()];
        let r = poses[robot.link_index("finger_right_link").unwrap()];
        let centre = nalgebra::center(
            &(l * Point3::new(0.0, 0.0, 0.03)),
            &(r * Point3::new(0.0, 0.0, 0.03)),
        );
        let hand = poses[robot.link_index("gripper_base_link").unwrap()].rotation
            * nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_deg.to_radians());
        let (roll, pitch, yaw) = hand.euler_angles();
        let text = format!(
            "[scene]\nname = \"t\"\n\
             [[objects]]\nname = \"ground\"\nshape = \"plane\"\nsupport = true\nextent_m = [3.0, 3.0]\n\
             pose = {{ position_m = [0.5, 0.0, -0.5] }}\n\
             [[objects]]\nname = \"block\"\nshape = \"box\"\nsize_m = [0.04, {width}, 0.1]\n\
             pose = {{ position_m = [{x}, {y}, {z}], rpy_deg = [{}, {}, {}] }}\n{extra}",
            roll.to_degrees(),
            pitch.to_degrees(),
            yaw.to_degrees(),
            x = centre.x,
            y = centre.y,
            z = centre.z,
        );
        text.replace(
            "CENTRE",
            &format!("[{}, {}, {}]", centre.x, centre.y, centre.z),
        )
    }

    /// A configuration with the hand `rise` m higher than at `q` or more (shoulder pitch).
    fn lifted(robot: &Robot, q: &[f64]) -> Vec<f64> {
        let hand = robot.link_index("gripper_base_link").unwrap();
        let z = |q: &[f64]| robot.forward_kinematics(q).unwrap()[hand].translation.z;
        let i = robot
            .joints()
            .iter()
            .find(|j| j.name == "shoulder_pitch_joint")
            .and_then(|j| j.q_index)
            .unwrap();
        for d in [-0.15, 0.15] {
            let mut up = q.to_vec();
            up[i] += d;
            if z(&up) > z(q) + 0.06 {
                return up;
            }
        }
        panic!("no lifting shoulder motion");
    }

    #[test]
    fn an_antipodal_closed_lifted_grasp_succeeds() {
        let (robot, home) = robot();
        let closed = with_fingers(&robot, &home, 0.025);
        // 1 mm of squeeze on each side.
        let scene = scene_around(&robot, &closed, 0.052, 0.0);
        let judge = GraspJudge::new(&robot, &scene, JudgeParams::default()).unwrap();
        let block = judge.label_of("block").unwrap();
        let samples = vec![
            with_fingers(&robot, &home, 0.04),
            with_fingers(&robot, &home, 0.03),
            closed.clone(),
            closed.clone(),
            lifted(&robot, &closed),
        ];
        let v = judge.judge(block, &samples);
        assert!(v.success, "{v:?}");
        assert_eq!(v.closed_sample, Some(2));
        assert!((v.closed_opening_m.unwrap() - 0.05).abs() < 1e-12);
        for k in 0..2 {
            assert!(
                (v.face_distance_m[k].unwrap() + 0.001).abs() < 1e-6,
                "{v:?}"
            );
            assert!(v.normal_angle_deg[k].unwrap() < 1e-3, "{v:?}");
        }
        assert!(v.lift_m.unwrap() > 0.06);
        assert!(v.other_objects.is_empty());
    }

    #[test]
    fn the_simulated_scene_comes_from_camera_ingests_config_and_objects_are_found_by_position() {
        let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
        let shipped = simulated_scene(&repo.join("config/camera_ingest.toml"))
            .unwrap()
            .expect("the shipped camera is simulated");
        assert!(shipped.instances.iter().any(|i| i.name == "pipe"));
        assert!(
            simulated_scene(&repo.join("config/no-such-camera.toml"))
                .unwrap()
                .is_none()
        );
        let dir = std::env::temp_dir().join(format!("op-truth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = dir.join("camera_ingest.toml");
        std::fs::write(&files, "source = \"files\"\n[files]\ndir = \"x\"\n").unwrap();
        assert!(
            simulated_scene(&files).unwrap().is_none(),
            "a real camera: no verdicts"
        );
        std::fs::write(&files, "[sim]\nscene = \"missing.toml\"\n").unwrap();
        let e = simulated_scene(&files).unwrap_err();
        assert!(e.contains("missing.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();

        let (robot, home) = robot();
        let closed = with_fingers(&robot, &home, 0.025);
        let scene = scene_around(&robot, &closed, 0.052, 0.0);
        let judge = GraspJudge::new(&robot, &scene, JudgeParams::default()).unwrap();
        let block = judge.label_of("block").unwrap();
        let poses = robot.forward_kinematics(&closed).unwrap();
        let finger = poses[robot.link_index("finger_left_link").unwrap()];
        // Between the fingers: the block; the ground (a support) is never the object.
        assert_eq!(
            judge.object_at(&(finger * Point3::new(0.0, 0.0, 0.03))),
            Some(block)
        );
        assert_eq!(judge.object_at(&Point3::new(0.5, 0.0, -0.6)), Some(block));
    }

    /// A squeezing finger that ends past the middle of a thin wall (a pipe's, here a 6 mm
    /// plate) touched its near side: the contact normal is that side's, not the far one's.
    #[test]
    fn a_finger_deep_in_a_thin_wall_touched_its_near_side() {
        let (robot, home) = robot();
        let closed = with_fingers(&robot, &home, 0.025);
        let poses = robot.forward_kinematics(&closed).unwrap();
        let left = poses[robot.link_index("finger_left_link").unwrap()];
        let face = left * Point3::new(0.0, 0.0, 0.03);
        let to_finger = left.rotation * Vector3::y();
        let (thickness, depth) = (0.006, 0.004);
        let c = face - to_finger * (thickness / 2.0 - depth);
        let hand = poses[robot.link_index("gripper_base_link").unwrap()].rotation;
        let scene = one_block(
            &format!("shape = \"box\"\nsize_m = [0.04, {thickness}, 0.1]"),
            &c,
            &hand,
        );
        let judge = GraspJudge::new(&robot, &scene, JudgeParams::default()).unwrap();
        let v = judge.judge(
            judge.label_of("block").unwrap(),
            &[with_fingers(&robot, &home, 0.04), closed.clone(), closed],
        );
        // The deepest face point is 2 mm from the far side and 4 mm from the near one.
        assert!(
            (v.face_distance_m[0].unwrap() + 0.002).abs() < 1e-4,
            "{v:?}"
        );
        assert!(v.normal_angle_deg[0].unwrap() < 1.0, "{v:?}");
    }

    /// The simulation squeezes a finger through a pipe's 4.4 mm wall into its bore (a
    /// 44.2 mm pipe closed to 35.5 mm, off centre by 1 mm, its axis 5 mm short of the
    /// fingertips, as in a scenario run): that face first touched the outside at the pipe's
    /// widest line, along the closing axis. Read where the face ended, its deepest points lie
    /// where it crosses the middle of the wall, 25-35 deg up the pipe, and the grasp failed.
    #[test]
    fn a_finger_squeezed_through_a_pipe_wall_touched_its_outside() {
        let (robot, home) = robot();
        let closed = with_fingers(&robot, &home, 0.01775);
        let poses = robot.forward_kinematics(&closed).unwrap();
        let left = poses[robot.link_index("finger_left_link").unwrap()];
        let face =
            |link: &str| poses[robot.link_index(link).unwrap()] * Point3::new(0.0, 0.0, 0.055);
        // 1 mm towards the right finger: the right face ends in the bore (16.75 mm from the
        // axis, the bore's radius is 17.7 mm), the left one in the wall (18.75 mm).
        let centre = nalgebra::center(&face("finger_left_link"), &face("finger_right_link"))
            - left.rotation * Vector3::y() * 0.001;
        // The pipe's axis (the cylinder's z) along the faces' width (the finger links' x).
        let rotation = poses[robot.link_index("gripper_base_link").unwrap()].rotation
            * nalgebra::UnitQuaternion::from_axis_angle(
                &Vector3::y_axis(),
                std::f64::consts::FRAC_PI_2,
            );
        let scene = one_block(
            "shape = \"cylinder\"\nradius_m = 0.0221\ninner_radius_m = 0.0177\nlength_m = 0.16",
            &centre,
            &rotation,
        );
        let params = JudgeParams {
            min_lift_m: 0.0,
            ..JudgeParams::default()
        };
        let judge = GraspJudge::new(&robot, &scene, params).unwrap();
        let v = judge.judge(
            judge.label_of("block").unwrap(),
            &[with_fingers(&robot, &home, 0.04), closed.clone(), closed],
        );
        assert!(v.success, "{v:?}");
        // Within the face grid's 7.5 mm spacing of the widest line.
        assert!(v.normal_angle_deg.iter().all(|a| a.unwrap() < 5.0), "{v:?}");
        // The right face travelled up to 5.35 mm past its first touch.
        assert!(
            (v.face_distance_m[1].unwrap() + 0.00535).abs() < 5e-4,
            "{v:?}"
        );
    }

    /// A flat finger inside a ring's bore rests on the concave inner wall at its two edges,
    /// each 29 deg off the closing axis: the deepest contact alone fails the cone, the two
    /// together hold the push (the grasp a tape roll's wall gets).
    #[test]
    fn a_face_resting_on_a_concave_wall_at_both_edges_holds() {
        let (robot, home) = robot();
        // Opening 7.6 mm across a 6 mm wall: 0.5 mm of squeeze on each side.
        let closed = with_fingers(&robot, &home, 0.0038);
        let poses = robot.forward_kinematics(&closed).unwrap();
        let left = poses[robot.link_index("finger_left_link").unwrap()];
        // The bore (radius 20 mm) along the finger's length, its axis 17.9 mm behind the
        // left face: the face's edges (x = +-10 mm) are 0.5 mm into the wall, its middle
        // 2.1 mm clear of it.
        let (r_in, r_out, h) = (0.020, 0.026, (0.0205f64.powi(2) - 0.01f64.powi(2)).sqrt());
        let c = left * Point3::new(0.0, h, 0.03);
        let pipe = |dx: f64| {
            one_block(
                &format!(
                    "shape = \"cylinder\"\nradius_m = {r_out}\ninner_radius_m = {r_in}\nlength_m = 0.1"
                ),
                &(c + left.rotation * Vector3::new(dx, 0.0, 0.0)),
                &left.rotation,
            )
        };
        let samples = [
            with_fingers(&robot, &home, 0.02),
            closed.clone(),
            lifted(&robot, &closed),
        ];
        let scene = pipe(0.0);
        let judge = GraspJudge::new(&robot, &scene, JudgeParams::default()).unwrap();
        let v = judge.judge(judge.label_of("block").unwrap(), &samples);
        assert!(v.success, "{v:?}");
        assert!(!v.single_contact_success, "{v:?}");
        assert_eq!(v.contact_angles_deg[0].len(), 2, "{v:?}");
        for a in &v.contact_angles_deg[0] {
            assert!((a - 29.2).abs() < 1.5, "{v:?}");
        }
        assert!(v.normal_angle_deg[0].unwrap() > 25.0, "{v:?}");
        // The outer finger on the convex outside: one contact, on the axis.
        assert_eq!(v.contact_angles_deg[1].len(), 1, "{v:?}");
        assert!(v.normal_angle_deg[1].unwrap() < 1.0, "{v:?}");
        // Shifted 4 mm along the face's width: one edge 2.7 mm deeper than the other, so
        // the face rests on that edge alone, whose normal is out of the cone.
        let scene = pipe(0.004);
        let judge = GraspJudge::new(&robot, &scene, JudgeParams::default()).unwrap();
        let v = judge.judge(judge.label_of("block").unwrap(), &samples);
        assert_eq!(v.contact_angles_deg[0].len(), 1, "{v:?}");
        assert!(
            v.failures
                .iter()
                .any(|f| f.starts_with("finger 0") && f.contains("off the closing axis")),
            "{v:?}"
        );
    }

    #[test]
    fn each_condition_fails_on_its_own() {
        let (robot, home) = robot();
        let closed = with_fingers(&robot, &home, 0.025);
        let up = lifted(&robot, &closed);
        let open = with_fingers(&robot, &home, 0.04);
        let run = |scene: &Scene, samples: &[Vec<f64>]| {
            let judge = GraspJudge::new(&robot, scene, JudgeParams::default()).unwrap();
            judge.judge(judge.label_of("block").unwrap(), samples)
        };
        let good = [open.clone(), closed.clone(), up.clone()];
        // Too narrow: the fingers close on air.
        let v = run(&scene_around(&robot, &closed, 0.03, 0.0), &good);
        assert!(!v.success);
        assert!(v.failures.iter().all(|f| f.contains("short of")), "{v:?}");
        // Much wider than the closed hand: the fingers ended deep inside.
        let v = run(&scene_around(&robot, &closed, 0.08, 0.0), &good);
        assert!(v.failures.iter().any(|f| f.contains("inside")), "{v:?}");
        // Turned by 40 degrees about the finger axis: the faces meet edges at a slant.
        let v = run(&scene_around(&robot, &closed, 0.052, 40.0), &good);
        assert!(
            v.failures
                .iter()
                .any(|f| f.contains("off the closing axis")),
            "{v:?}"
        );
        // Not lifted.
        let v = run(
            &scene_around(&robot, &closed, 0.052, 0.0),
            &[open.clone(), closed.clone(), closed.clone()],
        );
        assert_eq!(v.failures.len(), 1, "{v:?}");
        assert!(v.failures[0].contains("lifted 0 mm"), "{v:?}");
        // Opened again before the lift: the lift does not count.
        let reopened = with_fingers(&robot, &up, 0.03);
        let v = run(
            &scene_around(&robot, &closed, 0.052, 0.0),
            &[open.clone(), closed.clone(), reopened],
        );
        assert!(v.failures.iter().any(|f| f.contains("lifted")), "{v:?}");
        // A stone between the fingers (inside the block, on the line between the contacts).
        let stone = "[[objects]]\nname = \"stone\"\nshape = \"sphere\"\nradius_m = 0.005\n\
                     pose = { position_m = CENTRE }\n";
        let v = run(
            &parse(&scene_text(&robot, &closed, 0.052, 0.0, stone)),
            &good,
        );
        assert_eq!(v.other_objects, vec!["stone".to_string()], "{v:?}");
        assert!(
            v.failures.iter().any(|f| f.contains("also hold stone")),
            "{v:?}"
        );
        // Never closed.
        let v = run(
            &scene_around(&robot, &closed, 0.052, 0.0),
            &[open.clone(), open],
        );
        assert!(
            v.failures.iter().any(|f| f.contains("never closed")),
            "{v:?}"
        );
    }
}
