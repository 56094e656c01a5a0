//! Collision geometry as parry3d shapes, self-collision with a disabled-pairs list, and
//! distance queries against caller-given shapes and point sets.
//!
//! Geometry `i` of link `L` is named `L_i` (Pinocchio's naming), `i` counting the link's
//! `<collision>` elements in URDF order.
//!
//! # Signed distance convention
//!
//! Every query returns a signed distance in m: the separation when the shapes are apart;
//! when they intersect, minus the penetration depth where one of the two shapes is a solid
//! (box, cylinder, sphere, capsule, convex hull), and exactly `0.0` when both are surface
//! triangle meshes ([`MeshMode::TriMesh`]), which have no inside and hence no depth. This is
//! what coal (Pinocchio's collision library) reports for BVH meshes and primitives, so that
//! the values compare with Pinocchio's. `colliding` is true exactly when the shapes
//! intersect (touching included).
//!
//! # How convex hulls are queried
//!
//! parry3d 0.31's GJK is unreliable on hulls with hundreds of vertices (on the UR5 meshes
//! its point projection put hull-interior vertices up to 1 cm outside, and hull-to-box
//! distances came out 0.7 mm too large). A hull geometry therefore carries three views of the
//! same f64 hull ([`crate::hull`]): a solid `ConvexPolyhedron` (penetration depth only), the
//! hull's surface as a `TriMesh` (separation distances and surface intersection, computed
//! triangle by triangle, as accurate as the mesh queries), and its face planes in f64 (exact
//! containment tests). Two shapes collide when their surfaces intersect or one contains a
//! point of the other.
//!
//! # Which pairs are checked
//!
//! All pairs of geometries on links that do not move rigidly together (links joined only by
//! fixed joints are one body and are never checked against each other, as in Pinocchio),
//! minus the disabled link pairs: by default the adjacent bodies (joined by one movable
//! joint, fixed joints looked through); [`CollisionModel::set_disabled_pairs_from_srdf`]
//! replaces that default by an SRDF's `<disable_collisions>` list.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use parry3d::math::{Pose, Vector};
use parry3d::query::{DefaultQueryDispatcher, QueryDispatcher};
use parry3d::shape::{Shape, SharedShape};

use crate::error::CollisionError;
use crate::exact_distance::ExactDispatcher;
use crate::hull;
use crate::mesh::{self, MeshData};
use crate::model::{GeometrySpec, Robot};
use crate::parry_bridge::{point_to_parry, pose_to_parry, real_to_parry, vector_from_parry};
use crate::srdf;

/// How mesh collision elements become parry shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MeshMode {
    /// The convex hull of each mesh part (OBJ objects are hulled separately and joined in a
    /// compound): fast, solid (penetration depths), conservative (never farther than the
    /// mesh).
    #[default]
    ConvexHull,
    /// The triangles themselves (parry `TriMesh` with a BVH): exact surface distances, as
    /// coal/Pinocchio compute them; a surface has no inside, so a mesh fully inside another
    /// is not reported as colliding.
    TriMesh,
}

/// Options of [`CollisionModel::new`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CollisionOptions {
    /// Mesh representation.
    pub mesh_mode: MeshMode,
}

/// One collision element as a parry shape.
#[derive(Clone)]
pub struct CollisionGeometry {
    /// `<link>_<index>`.
    pub name: String,
    /// Index of the link in [`Robot::links`].
    pub link: usize,
    /// The link's name.
    pub link_name: String,
    /// Index of the `<collision>` element within the link.
    pub index: usize,
    /// The shape's local frame in the link frame (includes the z-to-y rotation of cylinders,
    /// parry's cylinder axis being y).
    pub link_from_shape: Isometry3<f64>,
    /// The parry shape in its local frame (f32).
    pub shape: SharedShape,
    /// Whether the shape is a surface triangle mesh (no inside).
    pub is_surface: bool,
    /// For convex hulls: the hull's surface as a triangle mesh, used for distances.
    pub hull_surface: Option<SharedShape>,
    /// For convex hulls: outward face planes `(n, d)` per part (`n·x <= d` inside), shape frame.
    hull_planes: Vec<Vec<(Vector3<f64>, f64)>>,
    /// A point of the shape (shape frame), for containment tests.
    sample_point: Vector3<f64>,
}

impl std::fmt::Debug for CollisionGeometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CollisionGeometry")
            .field("name", &self.name)
            .field("link", &self.link_name)
            .field("shape", &self.shape.shape_type())
            .field("link_from_shape", &self.link_from_shape)
            .finish()
    }
}

/// Signed distance and collision flag of one geometry pair (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairDistance {
    /// Index of the first geometry in [`CollisionModel::geometries`].
    pub geometry1: usize,
    /// Index of the second geometry.
    pub geometry2: usize,
    /// Signed distance in m.
    pub distance_m: f64,
    /// Whether the shapes intersect.
    pub colliding: bool,
}

/// Minimum signed distance between two links over their geometry pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkPairDistance {
    /// First link name.
    pub link1: String,
    /// Second link name.
    pub link2: String,
    /// Minimum signed distance in m.
    pub distance_m: f64,
    /// Whether any geometry pair of the two links intersects.
    pub colliding: bool,
}

/// The result of [`CollisionModel::self_collision`].
#[derive(Debug, Clone, PartialEq)]
pub struct SelfCollisionReport {
    /// One entry per checked geometry pair, in [`CollisionModel::pairs`] order.
    pub pairs: Vec<PairDistance>,
    /// Whether any pair intersects.
    pub any_collision: bool,
    /// Smallest signed distance (m); `+inf` when no pair is checked.
    pub min_distance_m: f64,
}

/// Minimum signed distance from one link to something outside the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkDistance {
    /// Link index in [`Robot::links`].
    pub link: usize,
    /// The link's name.
    pub link_name: String,
    /// Minimum signed distance in m over the link's geometries (`+inf` for an empty set).
    pub distance_m: f64,
    /// Whether any of the link's geometries intersects / contains a point.
    pub colliding: bool,
}

/// Where the disabled pairs came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DisabledPairsSource {
    /// Adjacent bodies (the default).
    Adjacency,
    /// An SRDF file or string.
    Srdf(String),
}

/// The robot's collision geometry and the list of geometry pairs to check.
///
/// Built from a [`Robot`]; every query takes the same robot (and its joint vector) again, so
/// that one robot can be shared by threads each holding their own model.
#[derive(Debug, Clone)]
pub struct CollisionModel {
    geometries: Vec<CollisionGeometry>,
    disabled_links: HashSet<(usize, usize)>,
    disabled_source: DisabledPairsSource,
    pairs: Vec<(usize, usize)>,
    robot_name: String,
    link_count: usize,
}

fn link_pair(a: usize, b: usize) -> (usize, usize) {
    if a < b { (a, b) } else { (b, a) }
}

impl CollisionModel {
    /// Loads every `<collision>` element of `robot` (meshes are read from disk) and disables
    /// the adjacent link pairs.
    pub fn new(
        robot: &Robot,
        options: &CollisionOptions,
    ) -> Result<CollisionModel, CollisionError> {
        let mut geometries = Vec::new();
        for (li, link) in robot.links().iter().enumerate() {
            for (ci, spec) in link.collisions.iter().enumerate() {
                let built = build_shape(&link.name, ci, &spec.geometry, options.mesh_mode)?;
                geometries.push(CollisionGeometry {
                    name: format!("{}_{ci}", link.name),
                    link: li,
                    link_name: link.name.clone(),
                    index: ci,
                    link_from_shape: spec.link_from_geometry * built.geometry_from_shape,
                    shape: built.shape,
                    is_surface: built.is_surface,
                    hull_surface: built.hull_surface,
                    hull_planes: built.hull_planes,
                    sample_point: built.sample_point,
                });
            }
        }
        let n = robot.links().len();
        let mut disabled_links = HashSet::new();
        for a in 0..n {
            for b in a + 1..n {
                if robot.adjacent_bodies(a, b) {
                    disabled_links.insert((a, b));
                }
            }
        }
        let mut model = CollisionModel {
            geometries,
            disabled_links,
            disabled_source: DisabledPairsSource::Adjacency,
            pairs: Vec::new(),
            robot_name: robot.name().to_string(),
            link_count: robot.links().len(),
        };
        model.rebuild_pairs(robot);
        Ok(model)
    }

    fn rebuild_pairs(&mut self, robot: &Robot) {
        self.pairs.clear();
        for a in 0..self.geometries.len() {
            for b in a + 1..self.geometries.len() {
                let (la, lb) = (self.geometries[a].link, self.geometries[b].link);
                if robot.same_body(la, lb) || self.disabled_links.contains(&link_pair(la, lb)) {
                    continue;
                }
                self.pairs.push((a, b));
            }
        }
    }

    /// Replaces the disabled link pairs by the `<disable_collisions>` list of an SRDF file.
    pub fn set_disabled_pairs_from_srdf(
        &mut self,
        robot: &Robot,
        path: &Path,
    ) -> Result<(), CollisionError> {
        let xml = std::fs::read_to_string(path).map_err(|source| CollisionError::SrdfIo {
            path: path.to_path_buf(),
            source,
        })?;
        self.set_disabled_pairs_from_srdf_str(robot, &xml, &path.display().to_string())
    }

    /// Replaces the disabled link pairs by the `<disable_collisions>` list of an SRDF string;
    /// `source_name` is used in messages.
    pub fn set_disabled_pairs_from_srdf_str(
        &mut self,
        robot: &Robot,
        xml: &str,
        source_name: &str,
    ) -> Result<(), CollisionError> {
        let pairs = srdf::parse_disabled_pairs(xml, source_name)?;
        let index = |link: &str| {
            robot
                .link_index(link)
                .map_err(|_| CollisionError::SrdfUnknownLink {
                    source_name: source_name.to_string(),
                    link: link.to_string(),
                    robot: robot.name().to_string(),
                })
        };
        let mut disabled = HashSet::new();
        for p in &pairs {
            disabled.insert(link_pair(index(&p.link1)?, index(&p.link2)?));
        }
        self.disabled_links = disabled;
        self.disabled_source = DisabledPairsSource::Srdf(source_name.to_string());
        self.rebuild_pairs(robot);
        Ok(())
    }

    /// Disables one more link pair.
    pub fn disable_link_pair(
        &mut self,
        robot: &Robot,
        link1: &str,
        link2: &str,
    ) -> Result<(), CollisionError> {
        let pair = link_pair(robot.link_index(link1)?, robot.link_index(link2)?);
        self.disabled_links.insert(pair);
        self.rebuild_pairs(robot);
        Ok(())
    }

    /// Whether collisions between links `link1` and `link2` are disabled (explicitly, or
    /// because they are one rigid body).
    pub fn is_disabled(
        &self,
        robot: &Robot,
        link1: &str,
        link2: &str,
    ) -> Result<bool, CollisionError> {
        let (a, b) = (robot.link_index(link1)?, robot.link_index(link2)?);
        Ok(robot.same_body(a, b) || self.disabled_links.contains(&link_pair(a, b)))
    }

    /// Where the disabled pairs came from.
    pub fn disabled_pairs_source(&self) -> &DisabledPairsSource {
        &self.disabled_source
    }

    /// The collision geometries, links in [`Robot::links`] order.
    pub fn geometries(&self) -> &[CollisionGeometry] {
        &self.geometries
    }

    /// The geometry pairs [`CollisionModel::self_collision`] checks (indices into
    /// [`CollisionModel::geometries`], first < second).
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    fn check_robot(&self, robot: &Robot) -> Result<(), CollisionError> {
        if robot.name() != self.robot_name || robot.links().len() != self.link_count {
            return Err(CollisionError::RobotMismatch {
                built_for: self.robot_name.clone(),
                queried_with: robot.name().to_string(),
            });
        }
        Ok(())
    }

    /// `root_from_shape` of every geometry at `q`.
    pub fn geometry_poses(
        &self,
        robot: &Robot,
        q: &[f64],
    ) -> Result<Vec<Isometry3<f64>>, CollisionError> {
        self.check_robot(robot)?;
        let links = robot.forward_kinematics(q)?;
        Ok(self
            .geometries
            .iter()
            .map(|g| links[g.link] * g.link_from_shape)
            .collect())
    }

    /// Signed distance and collision flag of every checked pair at `q`.
    pub fn self_collision(
        &self,
        robot: &Robot,
        q: &[f64],
    ) -> Result<SelfCollisionReport, CollisionError> {
        let poses = self.geometry_poses(robot, q)?;
        let mut pairs = Vec::with_capacity(self.pairs.len());
        let mut any_collision = false;
        let mut min_distance_m = f64::INFINITY;
        for &(a, b) in &self.pairs {
            let pos12 = pose_to_parry(&(poses[a].inverse() * poses[b]));
            let (d, colliding) = signed_distance(&pos12, &self.geometries[a], &self.geometries[b])?;
            any_collision |= colliding;
            min_distance_m = min_distance_m.min(d);
            pairs.push(PairDistance {
                geometry1: a,
                geometry2: b,
                distance_m: d,
                colliding,
            });
        }
        Ok(SelfCollisionReport {
            pairs,
            any_collision,
            min_distance_m,
        })
    }

    /// Whether any checked pair intersects at `q` (intersection tests only, stops at the
    /// first hit: the fast check for planners).
    pub fn in_self_collision(&self, robot: &Robot, q: &[f64]) -> Result<bool, CollisionError> {
        let poses = self.geometry_poses(robot, q)?;
        for &(a, b) in &self.pairs {
            let pos12 = pose_to_parry(&(poses[a].inverse() * poses[b]));
            let (ga, gb) = (&self.geometries[a], &self.geometries[b]);
            if intersects(&pos12, &ga.view(), &gb.view())
                .map_err(|q| unsupported(q, ga, &gb.name))?
            {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// The minimum signed distance per link pair (over the pairs' geometries) of a report.
    pub fn link_pair_distances(
        &self,
        robot: &Robot,
        report: &SelfCollisionReport,
    ) -> Vec<LinkPairDistance> {
        let mut out: Vec<LinkPairDistance> = Vec::new();
        let mut index: std::collections::HashMap<(usize, usize), usize> = Default::default();
        for p in &report.pairs {
            let (la, lb) = (
                self.geometries[p.geometry1].link,
                self.geometries[p.geometry2].link,
            );
            let key = link_pair(la, lb);
            match index.get(&key) {
                Some(&i) => {
                    let e = &mut out[i];
                    e.distance_m = e.distance_m.min(p.distance_m);
                    e.colliding |= p.colliding;
                }
                None => {
                    index.insert(key, out.len());
                    out.push(LinkPairDistance {
                        link1: robot.links()[key.0].name.clone(),
                        link2: robot.links()[key.1].name.clone(),
                        distance_m: p.distance_m,
                        colliding: p.colliding,
                    });
                }
            }
        }
        out
    }

    /// Minimum signed distance of each link that has collision geometry to an external parry
    /// shape placed at `root_from_shape` (root frame), at configuration `q`.
    pub fn distance_to_shape(
        &self,
        robot: &Robot,
        q: &[f64],
        root_from_shape: &Isometry3<f64>,
        shape: &dyn Shape,
    ) -> Result<Vec<LinkDistance>, CollisionError> {
        let poses = self.geometry_poses(robot, q)?;
        let mut out = self.empty_link_distances(robot);
        let external = external_view(shape);
        for (g, pose) in self.geometries.iter().zip(&poses) {
            let pos12 = pose_to_parry(&(pose.inverse() * root_from_shape));
            let (d, colliding) = signed_distance_views(&pos12, &g.view(), &external)
                .map_err(|q| unsupported(q, g, "external"))?;
            let e = out
                .iter_mut()
                .find(|e| e.link == g.link)
                .expect("link listed");
            e.distance_m = e.distance_m.min(d);
            e.colliding |= colliding;
        }
        Ok(out)
    }

    /// Minimum signed distance of each link that has collision geometry to a set of points
    /// given in the root frame (m), at configuration `q`: negative inside a solid shape, the
    /// unsigned distance to the surface for surface meshes.
    pub fn distance_to_points(
        &self,
        robot: &Robot,
        q: &[f64],
        points_in_root: &[Point3<f64>],
    ) -> Result<Vec<LinkDistance>, CollisionError> {
        let poses = self.geometry_poses(robot, q)?;
        let mut out = self.empty_link_distances(robot);
        for (g, pose) in self.geometries.iter().zip(&poses) {
            // Points into the shape's frame in f64, so that f32 only sees local coordinates.
            let shape_from_root = pose.inverse();
            let view = g.view();
            let aabb = view.surface.compute_local_aabb();
            let mut best = f64::INFINITY;
            let mut inside = false;
            for p in points_in_root {
                let local = shape_from_root * p;
                let lower = aabb_distance(&aabb.mins, &aabb.maxs, &local);
                if lower > best {
                    continue;
                }
                let proj = view
                    .surface
                    .project_local_point(point_to_parry(&local), false);
                let dist = (vector_from_parry(proj.point) - local.coords).norm();
                let contained = view.contains(&local.coords);
                let signed = if contained { -dist } else { dist };
                best = best.min(signed);
                inside |= contained || dist == 0.0;
            }
            let e = out
                .iter_mut()
                .find(|e| e.link == g.link)
                .expect("link listed");
            e.distance_m = e.distance_m.min(best);
            e.colliding |= inside;
        }
        Ok(out)
    }

    fn empty_link_distances(&self, robot: &Robot) -> Vec<LinkDistance> {
        let mut out: Vec<LinkDistance> = Vec::new();
        for g in &self.geometries {
            if out.last().is_none_or(|e| e.link != g.link) {
                out.push(LinkDistance {
                    link: g.link,
                    link_name: robot.links()[g.link].name.clone(),
                    distance_m: f64::INFINITY,
                    colliding: false,
                });
            }
        }
        out
    }
}

/// Lower bound of the distance from `p` to the box `[mins, maxs]` (0 inside).
fn aabb_distance(mins: &Vector, maxs: &Vector, p: &Point3<f64>) -> f64 {
    let d = |lo: f32, hi: f32, x: f64| (lo as f64 - x).max(0.0).max(x - hi as f64);
    let v = Vector3::new(
        d(mins.x, maxs.x, p.x),
        d(mins.y, maxs.y, p.y),
        d(mins.z, maxs.z, p.z),
    );
    // Generous margin for the f32 rounding of the box.
    v.norm() - 1e-5
}

fn unsupported(query: &'static str, g1: &CollisionGeometry, g2: &str) -> CollisionError {
    CollisionError::Unsupported {
        query,
        geometry1: g1.name.clone(),
        geometry2: g2.to_string(),
    }
}

/// How the queries see one shape.
struct View<'a> {
    /// Penetration depth (the solid, or the surface mesh itself).
    solid: &'a dyn Shape,
    /// Distances and surface intersection.
    surface: &'a dyn Shape,
    /// Containment test of the shape's inside.
    inside: Inside<'a>,
    /// A point of the shape, shape frame.
    sample_point: Vector3<f64>,
}

enum Inside<'a> {
    /// A surface mesh: nothing is inside.
    Nothing,
    /// Convex parts as planes.
    Planes(&'a [Vec<(Vector3<f64>, f64)>]),
    /// parry's exact test of a primitive.
    Parry(&'a dyn Shape),
}

impl View<'_> {
    fn contains(&self, p: &Vector3<f64>) -> bool {
        match &self.inside {
            Inside::Nothing => false,
            Inside::Planes(parts) => parts
                .iter()
                .any(|planes| planes.iter().all(|(n, d)| n.dot(p) <= *d)),
            Inside::Parry(shape) => {
                shape.contains_local_point(crate::parry_bridge::vector_to_parry(p))
            }
        }
    }

    fn is_solid(&self) -> bool {
        !matches!(self.inside, Inside::Nothing)
    }
}

impl CollisionGeometry {
    fn view(&self) -> View<'_> {
        View {
            solid: &*self.shape,
            surface: self.hull_surface.as_deref().unwrap_or(&*self.shape),
            inside: if self.is_surface {
                Inside::Nothing
            } else if self.hull_surface.is_some() {
                Inside::Planes(&self.hull_planes)
            } else {
                Inside::Parry(&*self.shape)
            },
            sample_point: self.sample_point,
        }
    }
}

fn external_view(shape: &dyn Shape) -> View<'_> {
    use parry3d::shape::ShapeType;
    let surface_only = matches!(
        shape.shape_type(),
        ShapeType::TriMesh | ShapeType::HeightField | ShapeType::Polyline
    );
    let sample_point = match shape.as_trimesh() {
        Some(m) if !m.vertices().is_empty() => vector_from_parry(m.vertices()[0]),
        _ => {
            let aabb = shape.compute_local_aabb();
            vector_from_parry(aabb.center())
        }
    };
    View {
        solid: shape,
        surface: shape,
        inside: if surface_only {
            Inside::Nothing
        } else {
            Inside::Parry(shape)
        },
        sample_point,
    }
}

/// Whether two views intersect: their surfaces meet, or one contains a point of the other
/// (then, surfaces being disjoint, it contains all of it). `pos12` = `shape1_from_shape2`.
fn intersects(pos12: &Pose, v1: &View, v2: &View) -> Result<bool, &'static str> {
    let hit = DefaultQueryDispatcher
        .intersection_test(pos12, v1.surface, v2.surface)
        .map_err(|_| "intersection")?
        .intersecting;
    if hit {
        return Ok(true);
    }
    let pos12_f64 = crate::parry_bridge::pose_from_parry(pos12);
    if v1.is_solid() && v1.contains(&(pos12_f64 * Point3::from(v2.sample_point)).coords) {
        return Ok(true);
    }
    if v2.is_solid() && v2.contains(&(pos12_f64.inverse() * Point3::from(v1.sample_point)).coords) {
        return Ok(true);
    }
    Ok(false)
}

/// Signed distance and collision flag (module docs), `pos12` = `shape1_from_shape2`.
fn signed_distance_views(pos12: &Pose, v1: &View, v2: &View) -> Result<(f64, bool), &'static str> {
    let d = DefaultQueryDispatcher;
    if !intersects(pos12, v1, v2)? {
        // Two solids: parry's GJK distance of the solids is a distance between two of their
        // points, hence an upper bound (up to ~1 % high on big hulls); it prunes the exact
        // surface search to the few triangle pairs that can still be closer.
        if let (true, true, Some(m1), Some(m2)) = (
            v1.is_solid(),
            v2.is_solid(),
            v1.surface.as_trimesh(),
            v2.surface.as_trimesh(),
        ) {
            let gjk = d
                .distance(pos12, v1.solid, v2.solid)
                .map_err(|_| "distance")?
                .distance as f64;
            let bound = gjk * 1.05 + 1e-6;
            return Ok((
                crate::exact_distance::trimesh_distance_with_bound(pos12, m1, m2, bound),
                false,
            ));
        }
        let dist = ExactDispatcher
            .distance(pos12, v1.surface, v2.surface)
            .map_err(|_| "distance")?
            .distance;
        return Ok((dist as f64, false));
    }
    if !v1.is_solid() && !v2.is_solid() {
        return Ok((0.0, true));
    }
    let contact = d
        .contact(pos12, v1.solid, v2.solid, 0.0)
        .map_err(|_| "contact")?;
    let depth = contact.map_or(0.0, |c| (c.dist as f64).min(0.0));
    Ok((depth, true))
}

/// Signed distance of two robot geometries, `pos12` = `shape1_from_shape2`.
fn signed_distance(
    pos12: &Pose,
    g1: &CollisionGeometry,
    g2: &CollisionGeometry,
) -> Result<(f64, bool), CollisionError> {
    signed_distance_views(pos12, &g1.view(), &g2.view())
        .map_err(|query| unsupported(query, g1, &g2.name))
}

struct BuiltShape {
    shape: SharedShape,
    geometry_from_shape: Isometry3<f64>,
    is_surface: bool,
    hull_surface: Option<SharedShape>,
    hull_planes: Vec<Vec<(Vector3<f64>, f64)>>,
    sample_point: Vector3<f64>,
}

impl BuiltShape {
    fn primitive(shape: SharedShape, geometry_from_shape: Isometry3<f64>) -> BuiltShape {
        BuiltShape {
            shape,
            geometry_from_shape,
            is_surface: false,
            hull_surface: None,
            hull_planes: Vec::new(),
            sample_point: Vector3::zeros(),
        }
    }
}

/// Builds the parry shape(s) of one collision element.
fn build_shape(
    link: &str,
    index: usize,
    spec: &GeometrySpec,
    mode: MeshMode,
) -> Result<BuiltShape, CollisionError> {
    let shape_err = |message: String| CollisionError::Shape {
        link: link.to_string(),
        index,
        message,
    };
    let identity = Isometry3::identity();
    Ok(match spec {
        GeometrySpec::Box { size_m } => BuiltShape::primitive(
            SharedShape::cuboid(
                real_to_parry(size_m.x / 2.0),
                real_to_parry(size_m.y / 2.0),
                real_to_parry(size_m.z / 2.0),
            ),
            identity,
        ),
        GeometrySpec::Cylinder { radius_m, length_m } => BuiltShape::primitive(
            SharedShape::cylinder(real_to_parry(length_m / 2.0), real_to_parry(*radius_m)),
            // parry's cylinder axis is y; URDF's is z: rotate +90° about x (y -> z).
            Isometry3::from_parts(
                nalgebra::Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            ),
        ),
        GeometrySpec::Capsule { radius_m, length_m } => BuiltShape::primitive(
            SharedShape::capsule_z(real_to_parry(length_m / 2.0), real_to_parry(*radius_m)),
            identity,
        ),
        GeometrySpec::Sphere { radius_m } => {
            BuiltShape::primitive(SharedShape::ball(real_to_parry(*radius_m)), identity)
        }
        GeometrySpec::Mesh { path, scale, .. } => {
            let data = load_mesh(link, path)?;
            let scaled = |v: &[f64; 3]| [v[0] * scale.x, v[1] * scale.y, v[2] * scale.z];
            let to_f32 = |v: &[f64; 3]| {
                Vector::new(
                    real_to_parry(v[0]),
                    real_to_parry(v[1]),
                    real_to_parry(v[2]),
                )
            };
            match mode {
                MeshMode::TriMesh => {
                    let vertices: Vec<Vector> =
                        data.vertices.iter().map(|v| to_f32(&scaled(v))).collect();
                    let mut triangles = data.triangles.clone();
                    // A negative scale mirrors the mesh: flip the winding to keep normals out.
                    if scale.x * scale.y * scale.z < 0.0 {
                        for t in &mut triangles {
                            t.swap(1, 2);
                        }
                    }
                    let sample_point =
                        Vector3::from(scaled(&data.vertices[data.triangles[0][0] as usize]));
                    let mesh = parry3d::shape::TriMesh::new(vertices, triangles).map_err(|e| {
                        shape_err(format!("triangle mesh {}: {e:?}", path.display()))
                    })?;
                    BuiltShape {
                        shape: SharedShape::new(mesh),
                        geometry_from_shape: identity,
                        is_surface: true,
                        hull_surface: None,
                        hull_planes: Vec::new(),
                        sample_point,
                    }
                }
                MeshMode::ConvexHull => {
                    let mut solids = Vec::with_capacity(data.parts.len());
                    let mut planes = Vec::with_capacity(data.parts.len());
                    let mut surface_vertices: Vec<Vector> = Vec::new();
                    let mut surface_triangles: Vec<[u32; 3]> = Vec::new();
                    let mut sample_point = Vector3::zeros();
                    for part in 0..data.parts.len() {
                        let points: Vec<[f64; 3]> =
                            data.part_vertices(part).iter().map(scaled).collect();
                        let degenerate = || {
                            shape_err(format!(
                                "convex hull of part {part} of {} ({} points) is degenerate",
                                path.display(),
                                points.len()
                            ))
                        };
                        let hull::ConvexHull {
                            vertices,
                            triangles,
                        } = hull::convex_hull(&points).ok_or_else(degenerate)?;
                        if part == 0 {
                            sample_point = Vector3::from(vertices[0]);
                        }
                        let mut part_planes = Vec::with_capacity(triangles.len());
                        for t in &triangles {
                            let [a, b, c] = t.map(|i| Vector3::from(vertices[i as usize]));
                            if let Some(n) = (b - a).cross(&(c - a)).try_normalize(0.0) {
                                part_planes.push((n, n.dot(&a)));
                            }
                        }
                        planes.push(part_planes);
                        let base = surface_vertices.len() as u32;
                        let f32_vertices: Vec<Vector> = vertices.iter().map(to_f32).collect();
                        surface_vertices.extend_from_slice(&f32_vertices);
                        surface_triangles.extend(triangles.iter().map(|t| t.map(|i| i + base)));
                        solids.push(
                            SharedShape::convex_mesh(f32_vertices, &triangles)
                                .ok_or_else(degenerate)?,
                        );
                    }
                    let shape = if solids.len() == 1 {
                        solids.pop().expect("one hull")
                    } else {
                        SharedShape::compound(
                            solids.into_iter().map(|h| (Pose::IDENTITY, h)).collect(),
                        )
                    };
                    let surface = parry3d::shape::TriMesh::new(surface_vertices, surface_triangles)
                        .map_err(|e| {
                            shape_err(format!("hull surface of {}: {e:?}", path.display()))
                        })?;
                    BuiltShape {
                        shape,
                        geometry_from_shape: identity,
                        is_surface: false,
                        hull_surface: Some(SharedShape::new(surface)),
                        hull_planes: planes,
                        sample_point,
                    }
                }
            }
        }
    })
}

fn load_mesh(link: &str, path: &PathBuf) -> Result<MeshData, CollisionError> {
    let format_err = |message: String| CollisionError::MeshFormat {
        link: link.to_string(),
        path: path.clone(),
        message,
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    if ext != "stl" && ext != "obj" {
        return Err(format_err(format!(
            "unsupported mesh format `.{ext}` (collision meshes must be STL or OBJ)"
        )));
    }
    let bytes = std::fs::read(path).map_err(|source| CollisionError::MeshIo {
        link: link.to_string(),
        path: path.clone(),
        source,
    })?;
    if ext == "stl" {
        mesh::parse_stl(&bytes).map_err(format_err)
    } else {
        let text = std::str::from_utf8(&bytes)
            .map_err(|e| format_err(format!("OBJ is not UTF-8: {e}")))?;
        mesh::parse_obj(text).map_err(format_err)
    }
}

/// Signed distance and collision flag between two caller-given parry shapes placed in the
/// root frame, with the convention of the module docs (triangle meshes, height fields and
/// polylines are surfaces, every other shape is solid).
pub fn shape_signed_distance(
    root_from_shape1: &Isometry3<f64>,
    shape1: &dyn Shape,
    root_from_shape2: &Isometry3<f64>,
    shape2: &dyn Shape,
) -> Result<(f64, bool), CollisionError> {
    let pos12 = pose_to_parry(&(root_from_shape1.inverse() * root_from_shape2));
    signed_distance_views(&pos12, &external_view(shape1), &external_view(shape2)).map_err(|query| {
        CollisionError::Unsupported {
            query,
            geometry1: "shape1".into(),
            geometry2: "shape2".into(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_robots;

    /// base (box) - j1 - a (box) - j2 - b (sphere) - j3 - c (box), all along x, plus a fixed
    /// link `c_tip` (sphere) on c.
    const CHAIN: &str = r#"<robot name="chain">
      <link name="base"><collision><origin xyz="0 0 -0.05"/><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
      <link name="a"><collision><origin xyz="0.25 0 0"/><geometry><box size="0.5 0.05 0.05"/></geometry></collision></link>
      <link name="b"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
      <link name="c"><collision><origin xyz="0.2 0 0"/><geometry><cylinder radius="0.02" length="0.1"/></geometry></collision></link>
      <link name="c_tip"><collision><geometry><sphere radius="0.03"/></geometry></collision></link>
      <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0.5 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j3" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="tipj" type="fixed"><parent link="c"/><child link="c_tip"/><origin xyz="0.3 0 0"/></joint>
    </robot>"#;

    fn names(model: &CollisionModel) -> Vec<(String, String)> {
        let g = model.geometries();
        model
            .pairs()
            .iter()
            .map(|&(a, b)| (g[a].link_name.clone(), g[b].link_name.clone()))
            .collect()
    }

    #[test]
    fn adjacent_links_and_rigid_bodies_are_disabled_by_default() {
        let robot = test_robots::load(CHAIN);
        let model = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
        assert_eq!(
            model.disabled_pairs_source(),
            &DisabledPairsSource::Adjacency
        );
        let pairs = names(&model);
        let s = |a: &str, b: &str| (a.to_string(), b.to_string());
        // Adjacent: base-a, a-b, b-c, b-c_tip (c_tip is on c's body); same body: c-c_tip.
        assert_eq!(
            pairs,
            vec![
                s("base", "b"),
                s("base", "c"),
                s("base", "c_tip"),
                s("a", "c"),
                s("a", "c_tip")
            ]
        );
        assert!(model.is_disabled(&robot, "b", "c_tip").unwrap());
        assert!(model.is_disabled(&robot, "c", "c_tip").unwrap());
        assert!(!model.is_disabled(&robot, "a", "c").unwrap());
    }

    #[test]
    fn srdf_replaces_the_default_but_never_enables_a_rigid_body() {
        let robot = test_robots::load(CHAIN);
        let mut model = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
        let srdf = r#"<robot name="chain"><disable_collisions link1="a" link2="c" reason="Never"/></robot>"#;
        model
            .set_disabled_pairs_from_srdf_str(&robot, srdf, "chain.srdf")
            .unwrap();
        let pairs = names(&model);
        assert!(
            pairs.contains(&("base".into(), "a".into())),
            "adjacency no longer implied"
        );
        assert!(!pairs.contains(&("a".into(), "c".into())));
        assert!(!pairs.contains(&("c".into(), "c_tip".into())));
        let bad = r#"<robot name="chain"><disable_collisions link1="a" link2="zz"/></robot>"#;
        let err = model
            .set_disabled_pairs_from_srdf_str(&robot, bad, "bad.srdf")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.srdf") && err.contains("`zz`"), "{err}");
        model.disable_link_pair(&robot, "base", "a").unwrap();
        assert!(!names(&model).contains(&("base".into(), "a".into())));
    }

    #[test]
    fn distances_and_penetration_depths_by_hand() {
        let robot = test_robots::load(CHAIN);
        let mut model = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
        model
            .set_disabled_pairs_from_srdf_str(&robot, "<robot/>", "none")
            .unwrap();
        let dist = |q: [f64; 3], la: &str, lb: &str| {
            let report = model.self_collision(&robot, &q).unwrap();
            let pairs = model.link_pair_distances(&robot, &report);
            pairs
                .into_iter()
                .find(|p| (p.link1 == la && p.link2 == lb) || (p.link1 == lb && p.link2 == la))
                .map(|p| (p.distance_m, p.colliding))
                .unwrap()
        };
        // Stretched: sphere b at x = 0.5, z = 0.1; c_tip sphere at x = 0.8: 0.3 - 0.05 - 0.03.
        let (d, c) = dist([0.0, 0.0, 0.0], "b", "c_tip");
        assert!((d - 0.22).abs() < 1e-6 && !c, "{d}");
        // Base box top at z = 0, half width 0.1; sphere b at z = 0.1: gap 0.05 once above it.
        // j2 = pi folds b back over... b stays at x = 0.5; rotate j1 so b is over the base: no,
        // b is always 0.5 from the axis. Use c_tip: j2 = pi puts c_tip at x = 0.5 - 0.3 = 0.2.
        let (d, _) = dist([0.0, std::f64::consts::PI, 0.0], "base", "c_tip");
        // c_tip centre (0.2, 0, 0.1), radius 0.03; base box x <= 0.1, z <= 0: corner (0.1, 0, 0).
        let expected = (0.1f64.powi(2) + 0.1f64.powi(2)).sqrt() - 0.03;
        assert!((d - expected).abs() < 1e-5, "{d} vs {expected}");
        // Folded so that c_tip (x = 0.5 - 0.3 cos) overlaps link a's box: j2 = pi, c_tip centre at
        // x = 0.2 on a's axis, inside the 0.05-wide box: depth = 0.025 + 0.03.
        let (d, c) = dist([0.0, std::f64::consts::PI, 0.0], "a", "c_tip");
        assert!(c && (d + 0.055).abs() < 1e-4, "{d}");
        // With nothing disabled the adjacent a/b overlap (b sits on a's end) is reported...
        let (d, c) = dist([0.0, 0.0, 0.0], "a", "b");
        assert!(c && d < 0.0, "{d}");
        assert!(model.in_self_collision(&robot, &[0.0, 0.0, 0.0]).unwrap());
        // ...and with the adjacency default only the folded arm collides (c_tip into a).
        let default = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
        assert!(
            default
                .in_self_collision(&robot, &[0.0, std::f64::consts::PI, 0.0])
                .unwrap()
        );
        assert!(!default.in_self_collision(&robot, &[0.0, 0.0, 0.0]).unwrap());
    }

    #[test]
    fn distances_to_external_shapes_and_points() {
        let robot = test_robots::load(CHAIN);
        let model = CollisionModel::new(&robot, &CollisionOptions::default()).unwrap();
        let q = [0.0; 3];
        // A ball of radius 0.1 at (0.5, 0.3, 0.1): 0.3 - 0.1 - 0.05 from sphere b.
        let ball = parry3d::shape::Ball::new(0.1);
        let at = Isometry3::translation(0.5, 0.3, 0.1);
        let d = model.distance_to_shape(&robot, &q, &at, &ball).unwrap();
        let b = d.iter().find(|e| e.link_name == "b").unwrap();
        assert!((b.distance_m - 0.15).abs() < 1e-6 && !b.colliding);
        assert_eq!(d.len(), 5, "one entry per link with geometry");
        let other = test_robots::load(test_robots::PLANAR_2R);
        let err = model
            .distance_to_shape(&other, &[0.0, 0.0], &at, &ball)
            .unwrap_err();
        assert!(matches!(err, CollisionError::RobotMismatch { .. }), "{err}");
        // Points: one 0.02 m above sphere b, one inside link a's box.
        let points = [Point3::new(0.5, 0.0, 0.17), Point3::new(0.25, 0.0, 0.1)];
        let d = model.distance_to_points(&robot, &q, &points).unwrap();
        let b = d.iter().find(|e| e.link_name == "b").unwrap();
        assert!((b.distance_m - 0.02).abs() < 1e-6 && !b.colliding, "{b:?}");
        let a = d.iter().find(|e| e.link_name == "a").unwrap();
        assert!(a.colliding && (a.distance_m + 0.025).abs() < 1e-6, "{a:?}");
        // Free function on two caller shapes.
        let (d, c) = shape_signed_distance(
            &Isometry3::identity(),
            &ball,
            &Isometry3::translation(0.0, 0.0, 0.15),
            &ball,
        )
        .unwrap();
        assert!(c && (d + 0.05).abs() < 1e-6, "{d}");
    }

    #[test]
    fn meshes_load_as_hulls_or_triangles() {
        let dir =
            std::env::temp_dir().join(format!("robot_model_mesh_test_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A unit cube as OBJ, in two parts: two unit cubes 2 m apart.
        let mut obj = String::new();
        for (part, x0) in [(0, 0.0), (1, 2.0)] {
            obj += &format!("o part{part}\n");
            for v in 0..8 {
                obj += &format!(
                    "v {} {} {}\n",
                    x0 + (v & 1) as f64,
                    ((v >> 1) & 1) as f64,
                    ((v >> 2) & 1) as f64
                );
            }
            let b = 8 * part + 1;
            for f in [
                [0, 2, 3, 1],
                [4, 5, 7, 6],
                [0, 1, 5, 4],
                [2, 6, 7, 3],
                [0, 4, 6, 2],
                [1, 3, 7, 5],
            ] {
                obj += &format!("f {} {} {} {}\n", b + f[0], b + f[1], b + f[2], b + f[3]);
            }
        }
        std::fs::write(dir.join("cubes.obj"), obj).unwrap();
        let xml = r#"<robot name="m"><link name="a"><collision><geometry><mesh filename="cubes.obj" scale="0.1 0.1 0.1"/></geometry></collision></link>
          <link name="b"><collision><geometry><mesh filename="missing.stl"/></geometry></collision></link>
          <joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint></robot>"#;
        let robot = Robot::from_urdf_str(xml, &dir, &[]).unwrap();
        let err = CollisionModel::new(&robot, &CollisionOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("link `b`") && err.contains("missing.stl"),
            "{err}"
        );

        let xml = xml.replace("missing.stl", "cubes.obj");
        let robot = Robot::from_urdf_str(&xml, &dir, &[]).unwrap();
        for mode in [MeshMode::ConvexHull, MeshMode::TriMesh] {
            let model = CollisionModel::new(&robot, &CollisionOptions { mesh_mode: mode }).unwrap();
            assert_eq!(model.geometries().len(), 2);
            // Between the two 0.1 m cubes (x in [0, 0.1] and [0.2, 0.3]) the hull of each part is
            // separate: a point at x = 0.15 is 0.05 from both, outside.
            let d = model
                .distance_to_points(&robot, &[], &[Point3::new(0.15, 0.05, 0.05)])
                .unwrap();
            assert!(
                (d[0].distance_m - 0.05).abs() < 1e-6 && !d[0].colliding,
                "{mode:?} {d:?}"
            );
            // Inside the first cube: solid for hulls (negative), surface distance for meshes.
            let d = model
                .distance_to_points(&robot, &[], &[Point3::new(0.05, 0.05, 0.02)])
                .unwrap();
            match mode {
                MeshMode::ConvexHull => assert!(
                    d[0].colliding && (d[0].distance_m + 0.02).abs() < 1e-6,
                    "{d:?}"
                ),
                MeshMode::TriMesh => assert!(
                    !d[0].colliding && (d[0].distance_m - 0.02).abs() < 1e-6,
                    "{d:?}"
                ),
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
