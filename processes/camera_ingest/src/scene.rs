//! Scene files (`config/scenes/*.toml`): the simulated world the camera looks at.
//!
//! A scene is a list of primitives (`[[objects]]`), each with a shape, a pose in the world
//! frame, a surface class for the noise model and the instance it belongs to. Primitives with
//! the same `instance` form one labelled object (a U-profile carrier made of three boxes);
//! instances are numbered 1, 2, … in the order of their first primitive, and that number is
//! the value in the ground-truth label image (0 = nothing hit). The ground or a table is an
//! instance like any other, marked `support = true`; the default scenes list it first, so it
//! is label 1.
//!
//! Every key is documented in the crate README. Units: metres and degrees; rotations are
//! roll-pitch-yaw in degrees, applied as `R = Rz(yaw) · Ry(pitch) · Rx(roll)` (the URDF
//! convention: roll about the fixed x axis first).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3};
use serde::Deserialize;

use crate::toml_input::{self, TomlIssue};

/// A scene file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The scene file could not be read.
    #[error("{}: cannot read the scene file: {source}", path.display())]
    Read {
        /// The scene file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A key holds something other than expected (or is unknown, or missing).
    #[error("{}: {}{message}", path.display(), if key.is_empty() { String::new() } else { format!("key `{key}`: ") })]
    Invalid {
        /// The scene file.
        path: PathBuf,
        /// Dotted key path, e.g. `objects[3].size_m`; empty for the whole file.
        key: String,
        /// What was wrong and what was expected, with the line when known.
        message: String,
    },
    /// A mesh file named by the scene could not be loaded.
    #[error("{}: key `{key}`: cannot load mesh {}: {message}", path.display(), mesh.display())]
    Mesh {
        /// The scene file.
        path: PathBuf,
        /// The key naming the mesh, e.g. `objects[4].file`.
        key: String,
        /// The mesh file.
        mesh: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// The surface class of a primitive; selects the noise model's dropout probability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Surface {
    /// Diffuse, textured enough for stereo: wood, painted metal, plastic, concrete.
    #[default]
    Matte,
    /// Dark and light-absorbing: black rubber, dark fabric; the IR projector pattern is weak.
    Dark,
    /// Shiny: bare metal, tape, wet surfaces; reflections break stereo matching.
    Specular,
}

impl Surface {
    /// All classes, in the order of [`Surface::index`].
    pub const ALL: [Surface; 3] = [Surface::Matte, Surface::Dark, Surface::Specular];

    /// Dense index 0..3 (for lookup tables).
    pub fn index(self) -> usize {
        self as usize
    }
}

pub use robot_model::config::PoseSpec;

/// Shape names of `objects[].shape`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeName {
    /// A one-sided rectangle in the local x-y plane, visible from +z.
    Plane,
    /// A box centred on its pose.
    Box,
    /// A cylinder along local z, centred; hollow (a pipe) with `inner_radius_m`.
    Cylinder,
    /// A sphere.
    Sphere,
    /// A (truncated) cone along local +z, base at z = 0.
    Cone,
    /// A torus around local z.
    Torus,
    /// Spheres at the points joined by cylinders: rope, cable, hose.
    CapsuleChain,
    /// A grid surface over the local x-y plane with seeded Gaussian bumps, visible from +z.
    Heightfield,
    /// A triangle mesh from an STL or OBJ file.
    Mesh,
}

impl ShapeName {
    fn as_str(self) -> &'static str {
        match self {
            ShapeName::Plane => "plane",
            ShapeName::Box => "box",
            ShapeName::Cylinder => "cylinder",
            ShapeName::Sphere => "sphere",
            ShapeName::Cone => "cone",
            ShapeName::Torus => "torus",
            ShapeName::CapsuleChain => "capsule_chain",
            ShapeName::Heightfield => "heightfield",
            ShapeName::Mesh => "mesh",
        }
    }

    /// (required keys, optional keys) of the shape's parameters.
    fn keys(self) -> (&'static [&'static str], &'static [&'static str]) {
        match self {
            ShapeName::Plane => (&["extent_m"], &[]),
            ShapeName::Box => (&["size_m"], &[]),
            ShapeName::Cylinder => (&["radius_m", "length_m"], &["inner_radius_m"]),
            ShapeName::Sphere => (&["radius_m"], &[]),
            ShapeName::Cone => (&["radius_m", "length_m"], &["top_radius_m"]),
            ShapeName::Torus => (&["major_radius_m", "minor_radius_m"], &[]),
            ShapeName::CapsuleChain => (&["radius_m", "points_m"], &[]),
            ShapeName::Heightfield => (&["extent_m"], &["resolution_m", "bumps"]),
            ShapeName::Mesh => (&["file"], &["scale"]),
        }
    }
}

/// `[scene]`: scene-wide settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SceneSection {
    name: String,
    description: String,
    world_from_base: PoseSpec,
    tessellation_tolerance_m: f64,
}

impl Default for SceneSection {
    fn default() -> Self {
        Self {
            name: String::new(),
            description: String::new(),
            world_from_base: PoseSpec::default(),
            tessellation_tolerance_m: DEFAULT_TOLERANCE_M,
        }
    }
}

/// Default largest distance between a tessellated surface and the true one, metres.
pub const DEFAULT_TOLERANCE_M: f64 = 0.0005;

/// `bumps = { … }` of a heightfield.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bumps {
    /// Number of Gaussian bumps.
    pub count: u32,
    /// Range of bump heights `[min, max]`, metres (negative: dents).
    pub height_m: [f64; 2],
    /// Range of bump widths (Gaussian sigma) `[min, max]`, metres.
    pub sigma_m: [f64; 2],
    /// Seed of the bump placement.
    #[serde(default)]
    pub seed: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectSpec {
    name: String,
    shape: ShapeName,
    #[serde(default)]
    instance: Option<String>,
    #[serde(default)]
    surface: Surface,
    #[serde(default)]
    support: bool,
    #[serde(default)]
    pose: PoseSpec,
    // Shape parameters; which are allowed depends on `shape`.
    size_m: Option<[f64; 3]>,
    extent_m: Option<[f64; 2]>,
    radius_m: Option<f64>,
    inner_radius_m: Option<f64>,
    top_radius_m: Option<f64>,
    length_m: Option<f64>,
    major_radius_m: Option<f64>,
    minor_radius_m: Option<f64>,
    points_m: Option<Vec<[f64; 3]>>,
    resolution_m: Option<f64>,
    bumps: Option<Bumps>,
    file: Option<PathBuf>,
    scale: Option<f64>,
}

impl ObjectSpec {
    /// Which shape parameters are set.
    fn present(&self) -> Vec<&'static str> {
        let mut out = Vec::new();
        let mut add = |set: bool, key: &'static str| {
            if set {
                out.push(key)
            }
        };
        add(self.size_m.is_some(), "size_m");
        add(self.extent_m.is_some(), "extent_m");
        add(self.radius_m.is_some(), "radius_m");
        add(self.inner_radius_m.is_some(), "inner_radius_m");
        add(self.top_radius_m.is_some(), "top_radius_m");
        add(self.length_m.is_some(), "length_m");
        add(self.major_radius_m.is_some(), "major_radius_m");
        add(self.minor_radius_m.is_some(), "minor_radius_m");
        add(self.points_m.is_some(), "points_m");
        add(self.resolution_m.is_some(), "resolution_m");
        add(self.bumps.is_some(), "bumps");
        add(self.file.is_some(), "file");
        add(self.scale.is_some(), "scale");
        out
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    #[serde(default)]
    scene: SceneSection,
    #[serde(default)]
    objects: Vec<ObjectSpec>,
}

/// The geometry of one primitive, in its own frame, validated.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// One-sided rectangle `extent_m` = (x, y), centred, visible from local +z.
    Plane {
        /// Edge lengths along local x and y, metres.
        extent_m: [f64; 2],
    },
    /// Box with edge lengths `size_m` along local x, y, z, centred.
    Box {
        /// Full edge lengths, metres.
        size_m: [f64; 3],
    },
    /// Cylinder along local z from `-length/2` to `+length/2`; a pipe when
    /// `inner_radius_m > 0` (open ends: annuli).
    Cylinder {
        /// Outer radius, metres.
        radius_m: f64,
        /// Inner radius, metres; 0 for a solid cylinder.
        inner_radius_m: f64,
        /// Length along local z, metres.
        length_m: f64,
    },
    /// Sphere around the origin.
    Sphere {
        /// Radius, metres.
        radius_m: f64,
    },
    /// Truncated cone: base disc of `radius_m` at z = 0, top disc of `top_radius_m` at
    /// z = `length_m`.
    Cone {
        /// Base radius, metres.
        radius_m: f64,
        /// Top radius, metres (0: pointed).
        top_radius_m: f64,
        /// Height along local +z, metres.
        length_m: f64,
    },
    /// Torus around local z: tube of `minor_radius_m` around a circle of `major_radius_m`.
    Torus {
        /// Radius of the tube's centre circle, metres.
        major_radius_m: f64,
        /// Radius of the tube, metres.
        minor_radius_m: f64,
    },
    /// Capsules (spheres joined by cylinders) through `points_m` (object frame).
    CapsuleChain {
        /// Radius of the spheres and cylinders, metres.
        radius_m: f64,
        /// The chain's points, at least two, object frame, metres.
        points_m: Vec<[f64; 3]>,
    },
    /// Height field over `extent_m` (local x, y, centred) sampled every `resolution_m`,
    /// height (local z) the sum of seeded Gaussian bumps; visible from local +z.
    Heightfield {
        /// Edge lengths along local x and y, metres.
        extent_m: [f64; 2],
        /// Grid spacing, metres.
        resolution_m: f64,
        /// The bumps, if any (none: flat).
        bumps: Option<Bumps>,
    },
    /// Triangle mesh, vertices in the object frame (already scaled), rendered two-sided.
    Mesh {
        /// The file it was loaded from.
        file: PathBuf,
        /// Vertices, metres.
        vertices: Vec<Point3<f64>>,
        /// Triangles as vertex indices.
        triangles: Vec<[u32; 3]>,
    },
}

/// One primitive of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    /// Unique name within the scene.
    pub name: String,
    /// Instance label, `1..=scene.instances.len()`.
    pub label: u16,
    /// Surface class for the noise model.
    pub surface: Surface,
    /// Pose of the primitive's frame in the world.
    pub world_from_object: Isometry3<f64>,
    /// The geometry.
    pub shape: Shape,
}

/// One labelled object: a named group of primitives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instance {
    /// Name (the primitives' `instance`, or the primitive's name).
    pub name: String,
    /// The label of its pixels.
    pub label: u16,
    /// Ground, table or other support surface (not an object to grasp).
    pub support: bool,
}

/// A validated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Scene name (`[scene].name`, default: the file stem).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Pose of the robot base in the world.
    pub world_from_base: Isometry3<f64>,
    /// Largest distance between a tessellated surface and the true one, metres.
    pub tessellation_tolerance_m: f64,
    /// The instances; `instances[i].label == i + 1`.
    pub instances: Vec<Instance>,
    /// The primitives, in file order.
    pub primitives: Vec<Primitive>,
}

/// Largest number of instances a scene may hold (labels are `u16`).
pub const MAX_INSTANCES: usize = u16::MAX as usize;

impl Scene {
    /// Reads and validates a scene file; mesh files are relative to the scene file's folder.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates scene text; `path` names the file in errors, and mesh files are
    /// relative to its folder.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SceneError> {
        let invalid = |issue: TomlIssue| SceneError::Invalid {
            path: path.to_path_buf(),
            key: issue.key,
            message: issue.message,
        };
        let file: SceneFile = toml_input::parse(text).map_err(invalid)?;
        let err = |key: String, message: String| invalid(toml_input::at_key(text, &key, message));
        let s = &file.scene;
        if !(s.tessellation_tolerance_m.is_finite()
            && (1e-5..=0.01).contains(&s.tessellation_tolerance_m))
        {
            return Err(err(
                "scene.tessellation_tolerance_m".into(),
                format!(
                    "expected a tolerance in 0.00001..=0.01 m, found {}",
                    s.tessellation_tolerance_m
                ),
            ));
        }
        check_pose(&s.world_from_base, "scene.world_from_base").map_err(|(k, m)| err(k, m))?;
        if file.objects.is_empty() {
            return Err(err(
                "objects".into(),
                "expected at least one [[objects]] entry".into(),
            ));
        }
        let base_dir = path.parent().unwrap_or(Path::new("."));
        let mut instances: Vec<Instance> = Vec::new();
        let mut primitives = Vec::with_capacity(file.objects.len());
        for (i, o) in file.objects.iter().enumerate() {
            let k = |field: &str| format!("objects[{i}].{field}");
            if o.name.trim().is_empty() {
                return Err(err(k("name"), "expected a non-empty name".into()));
            }
            if let Some(j) = file.objects[..i].iter().position(|p| p.name == o.name) {
                return Err(err(
                    k("name"),
                    format!("name {:?} is already used by objects[{j}]", o.name),
                ));
            }
            check_pose(&o.pose, &k("pose")).map_err(|(key, m)| err(key, m))?;
            let (required, optional) = o.shape.keys();
            for key in o.present() {
                if !required.contains(&key) && !optional.contains(&key) {
                    let mut allowed: Vec<&str> = required.to_vec();
                    allowed.extend_from_slice(optional);
                    return Err(err(
                        k(key),
                        format!(
                            "not a parameter of shape \"{}\" (its parameters: {})",
                            o.shape.as_str(),
                            allowed.join(", ")
                        ),
                    ));
                }
            }
            let present = o.present();
            for key in required {
                if !present.contains(key) {
                    return Err(err(
                        format!("objects[{i}]"),
                        format!(
                            "shape \"{}\" needs `{key}` (object {:?})",
                            o.shape.as_str(),
                            o.name
                        ),
                    ));
                }
            }
            let shape = build_shape(o, base_dir).map_err(|e| match e {
                ShapeIssue::Key(field, message) => err(k(field), message),
                ShapeIssue::Mesh(mesh, message) => SceneError::Mesh {
                    path: path.to_path_buf(),
                    key: k("file"),
                    mesh,
                    message,
                },
            })?;
            let instance_name = o.instance.clone().unwrap_or_else(|| o.name.clone());
            if instance_name.trim().is_empty() {
                return Err(err(
                    k("instance"),
                    "expected a non-empty instance name".into(),
                ));
            }
            let label = match instances.iter().find(|x| x.name == instance_name) {
                Some(inst) => {
                    if inst.support != o.support {
                        return Err(err(
                            k("support"),
                            format!(
                                "instance {:?} mixes support and non-support primitives",
                                instance_name
                            ),
                        ));
                    }
                    inst.label
                }
                None => {
                    if instances.len() >= MAX_INSTANCES {
                        return Err(err(
                            k("instance"),
                            format!("more than {MAX_INSTANCES} instances"),
                        ));
                    }
                    let label = (instances.len() + 1) as u16;
                    instances.push(Instance {
                        name: instance_name,
                        label,
                        support: o.support,
                    });
                    label
                }
            };
            primitives.push(Primitive {
                name: o.name.clone(),
                label,
                surface: o.surface,
                world_from_object: o.pose.isometry(),
                shape,
            });
        }
        let name = if s.name.is_empty() {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        } else {
            s.name.clone()
        };
        Ok(Scene {
            name,
            description: s.description.clone(),
            world_from_base: s.world_from_base.isometry(),
            tessellation_tolerance_m: s.tessellation_tolerance_m,
            instances,
            primitives,
        })
    }

    /// The instance with label `label`.
    pub fn instance(&self, label: u16) -> Option<&Instance> {
        label
            .checked_sub(1)
            .and_then(|i| self.instances.get(i as usize))
    }

    /// The label of the instance named `name`.
    pub fn label_of(&self, name: &str) -> Option<u16> {
        self.instances
            .iter()
            .find(|i| i.name == name)
            .map(|i| i.label)
    }
}

fn check_pose(p: &PoseSpec, key: &str) -> Result<(), (String, String)> {
    if p.position_m
        .iter()
        .any(|v| !v.is_finite() || v.abs() > 1000.0)
    {
        return Err((
            format!("{key}.position_m"),
            format!(
                "expected finite coordinates within ±1000 m, found {:?}",
                p.position_m
            ),
        ));
    }
    if p.rpy_deg.iter().any(|v| !v.is_finite()) {
        return Err((
            format!("{key}.rpy_deg"),
            format!("expected finite angles, found {:?}", p.rpy_deg),
        ));
    }
    Ok(())
}

enum ShapeIssue {
    Key(&'static str, String),
    Mesh(PathBuf, String),
}

/// Largest edge of any primitive, metres (keeps the rasteriser's fixed point in range).
const MAX_SIZE_M: f64 = 100.0;

fn positive(key: &'static str, v: f64) -> Result<f64, ShapeIssue> {
    if v.is_finite() && v > 0.0 && v <= MAX_SIZE_M {
        Ok(v)
    } else {
        Err(ShapeIssue::Key(
            key,
            format!("expected a length in (0, {MAX_SIZE_M}] m, found {v}"),
        ))
    }
}

fn build_shape(o: &ObjectSpec, base_dir: &Path) -> Result<Shape, ShapeIssue> {
    let need = |v: Option<f64>, key: &'static str| positive(key, v.unwrap_or(f64::NAN));
    Ok(match o.shape {
        ShapeName::Plane => {
            let [x, y] = o.extent_m.unwrap_or_default();
            positive("extent_m", x)?;
            positive("extent_m", y)?;
            Shape::Plane { extent_m: [x, y] }
        }
        ShapeName::Box => {
            let size = o.size_m.unwrap_or_default();
            for v in size {
                positive("size_m", v)?;
            }
            Shape::Box { size_m: size }
        }
        ShapeName::Cylinder => {
            let radius_m = need(o.radius_m, "radius_m")?;
            let length_m = need(o.length_m, "length_m")?;
            let inner_radius_m = o.inner_radius_m.unwrap_or(0.0);
            if !(inner_radius_m.is_finite() && (0.0..radius_m).contains(&inner_radius_m)) {
                return Err(ShapeIssue::Key(
                    "inner_radius_m",
                    format!(
                        "expected 0 <= inner_radius_m < radius_m ({radius_m}), found {inner_radius_m}"
                    ),
                ));
            }
            Shape::Cylinder {
                radius_m,
                inner_radius_m,
                length_m,
            }
        }
        ShapeName::Sphere => Shape::Sphere {
            radius_m: need(o.radius_m, "radius_m")?,
        },
        ShapeName::Cone => {
            let radius_m = need(o.radius_m, "radius_m")?;
            let length_m = need(o.length_m, "length_m")?;
            let top_radius_m = o.top_radius_m.unwrap_or(0.0);
            if !(top_radius_m.is_finite() && (0.0..radius_m).contains(&top_radius_m)) {
                return Err(ShapeIssue::Key(
                    "top_radius_m",
                    format!(
                        "expected 0 <= top_radius_m < radius_m ({radius_m}), found {top_radius_m}"
                    ),
                ));
            }
            Shape::Cone {
                radius_m,
                top_radius_m,
                length_m,
            }
        }
        ShapeName::Torus => {
            let major_radius_m = need(o.major_radius_m, "major_radius_m")?;
            let minor_radius_m = need(o.minor_radius_m, "minor_radius_m")?;
            if minor_radius_m >= major_radius_m {
                return Err(ShapeIssue::Key(
                    "minor_radius_m",
                    format!(
                        "expected minor_radius_m < major_radius_m ({major_radius_m}), found {minor_radius_m}"
                    ),
                ));
            }
            Shape::Torus {
                major_radius_m,
                minor_radius_m,
            }
        }
        ShapeName::CapsuleChain => {
            let radius_m = need(o.radius_m, "radius_m")?;
            let points = o.points_m.clone().unwrap_or_default();
            if points.len() < 2 {
                return Err(ShapeIssue::Key(
                    "points_m",
                    format!("expected at least 2 points, found {}", points.len()),
                ));
            }
            if points
                .iter()
                .flatten()
                .any(|v| !v.is_finite() || v.abs() > MAX_SIZE_M)
            {
                return Err(ShapeIssue::Key(
                    "points_m",
                    format!("expected finite coordinates within ±{MAX_SIZE_M} m"),
                ));
            }
            Shape::CapsuleChain {
                radius_m,
                points_m: points,
            }
        }
        ShapeName::Heightfield => {
            let [x, y] = o.extent_m.unwrap_or_default();
            positive("extent_m", x)?;
            positive("extent_m", y)?;
            let resolution_m = o.resolution_m.unwrap_or(0.025);
            if !(resolution_m.is_finite() && resolution_m >= 0.002 && resolution_m <= x.min(y)) {
                return Err(ShapeIssue::Key(
                    "resolution_m",
                    format!(
                        "expected a grid spacing in [0.002, {}] m, found {resolution_m}",
                        x.min(y)
                    ),
                ));
            }
            let cells = (x / resolution_m).ceil() * (y / resolution_m).ceil();
            if cells > 1.0e6 {
                return Err(ShapeIssue::Key(
                    "resolution_m",
                    format!("{cells} grid cells are too many (at most 1e6)"),
                ));
            }
            if let Some(b) = &o.bumps {
                let bad_range =
                    |r: [f64; 2]| !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]);
                if bad_range(b.height_m) || b.height_m.iter().any(|h| h.abs() > 1.0) {
                    return Err(ShapeIssue::Key(
                        "bumps",
                        format!(
                            "expected height_m = [min, max] with min <= max within ±1 m, found {:?}",
                            b.height_m
                        ),
                    ));
                }
                if bad_range(b.sigma_m) || b.sigma_m[0] <= 0.0 {
                    return Err(ShapeIssue::Key(
                        "bumps",
                        format!(
                            "expected sigma_m = [min, max] with 0 < min <= max, found {:?}",
                            b.sigma_m
                        ),
                    ));
                }
                if b.count > 10_000 {
                    return Err(ShapeIssue::Key(
                        "bumps",
                        format!("expected at most 10000 bumps, found {}", b.count),
                    ));
                }
            }
            Shape::Heightfield {
                extent_m: [x, y],
                resolution_m,
                bumps: o.bumps,
            }
        }
        ShapeName::Mesh => {
            let rel = o.file.clone().unwrap_or_default();
            let file = if rel.is_absolute() {
                rel
            } else {
                base_dir.join(rel)
            };
            let scale = o.scale.unwrap_or(1.0);
            if !(scale.is_finite() && scale > 0.0) {
                return Err(ShapeIssue::Key(
                    "scale",
                    format!("expected a positive scale, found {scale}"),
                ));
            }
            let (vertices, triangles) = crate::mesh_io::load_mesh(&file, scale)
                .map_err(|m| ShapeIssue::Mesh(file.clone(), m))?;
            Shape::Mesh {
                file,
                vertices,
                triangles,
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Scene, SceneError> {
        Scene::from_toml_str(text, Path::new("scenes/t.toml"))
    }

    /// `check_err(input, key, fragment)`: the error names the file, key, expectation and line.
    fn check_err(text: &str, key: &str, fragment: &str, line: Option<usize>) {
        let e = parse(text).unwrap_err().to_string();
        assert!(e.starts_with("scenes/t.toml: "), "{e}");
        assert!(
            e.contains(&format!("key `{key}`")),
            "expected key {key} in: {e}"
        );
        assert!(e.contains(fragment), "expected {fragment:?} in: {e}");
        if let Some(line) = line {
            assert!(
                e.contains(&format!("(line {line})")),
                "expected line {line} in: {e}"
            );
        }
    }

    const OK: &str = r#"[scene]
name = "t"
world_from_base = { position_m = [0.1, 0, 0], rpy_deg = [0, 0, 90] }

[[objects]]
name = "floor"
shape = "plane"
support = true
extent_m = [4, 4]

[[objects]]
name = "left"
instance = "carrier"
shape = "box"
size_m = [0.1, 0.02, 0.05]
pose = { position_m = [0.5, 0.05, 0.025] }

[[objects]]
name = "right"
instance = "carrier"
shape = "box"
surface = "specular"
size_m = [0.1, 0.02, 0.05]
pose = { position_m = [0.5, -0.05, 0.025] }

[[objects]]
name = "pipe"
shape = "cylinder"
radius_m = 0.05
inner_radius_m = 0.04
length_m = 0.4
"#;

    #[test]
    fn parses_instances_in_order() {
        let s = parse(OK).unwrap();
        assert_eq!(s.name, "t");
        assert_eq!(s.instances.len(), 3);
        assert_eq!(s.label_of("floor"), Some(1));
        assert_eq!(s.label_of("carrier"), Some(2));
        assert_eq!(s.label_of("pipe"), Some(3));
        assert!(s.instance(1).unwrap().support);
        assert_eq!(s.primitives[1].label, s.primitives[2].label);
        assert_eq!(s.primitives[2].surface, Surface::Specular);
        assert_eq!(s.primitives[0].surface, Surface::Matte);
        let p = s.world_from_base * Point3::new(1.0, 0.0, 0.0);
        assert!((p - Point3::new(0.1, 1.0, 0.0)).norm() < 1e-12, "{p}");
        assert_eq!(
            s.primitives[3].shape,
            Shape::Cylinder {
                radius_m: 0.05,
                inner_radius_m: 0.04,
                length_m: 0.4
            }
        );
    }

    #[test]
    fn wrong_array_length_names_key_and_line() {
        check_err(
            &OK.replace(
                "size_m = [0.1, 0.02, 0.05]\npose = { position_m = [0.5, 0.05",
                "size_m = [0.1, 0.02]\npose = { position_m = [0.5, 0.05",
            ),
            "objects[1].size_m",
            "invalid length 2, expected an array of length 3",
            Some(15),
        );
    }

    #[test]
    fn unknown_and_foreign_keys() {
        check_err(
            &OK.replace("support = true", "suport = true"),
            "objects[0].suport",
            "unknown field `suport`",
            Some(8),
        );
        check_err(
            &OK.replace("length_m = 0.4", "length_m = 0.4\nsize_m = [1, 1, 1]"),
            "objects[3].size_m",
            "not a parameter of shape \"cylinder\"",
            Some(32),
        );
        check_err(
            &OK.replace("shape = \"plane\"", "shape = \"blob\""),
            "objects[0].shape",
            "unknown variant `blob`",
            Some(7),
        );
        check_err(
            &OK.replace("surface = \"specular\"", "surface = \"shiny\""),
            "objects[2].surface",
            "expected one of `matte`, `dark`, `specular`",
            Some(22),
        );
    }

    #[test]
    fn semantic_errors() {
        check_err(
            &OK.replace("inner_radius_m = 0.04", "inner_radius_m = 0.06"),
            "objects[3].inner_radius_m",
            "expected 0 <= inner_radius_m < radius_m",
            Some(30),
        );
        check_err(
            &OK.replace("radius_m = 0.05\n", ""),
            "objects[3]",
            "shape \"cylinder\" needs `radius_m`",
            None,
        );
        check_err(
            &OK.replace("name = \"right\"", "name = \"left\""),
            "objects[2].name",
            "already used by objects[1]",
            Some(19),
        );
        check_err(
            &OK.replace(
                "size_m = [0.1, 0.02, 0.05]\npose = { position_m = [0.5, -",
                "size_m = [0.1, -0.02, 0.05]\npose = { position_m = [0.5, -",
            ),
            "objects[2].size_m",
            "expected a length in (0, 100] m",
            Some(23),
        );
        check_err(
            &OK.replace("[0.5, -0.05, 0.025]", "[0.5, -0.05, nan]"),
            "objects[2].pose.position_m",
            "expected finite coordinates",
            Some(24),
        );
        check_err("[scene]\nname = \"x\"\n", "objects", "at least one", None);
        let e = parse("[scene\n").unwrap_err().to_string();
        assert!(
            e.starts_with("scenes/t.toml: ") && e.contains("line 1"),
            "{e}"
        );
    }

    #[test]
    fn shape_specific_checks() {
        let one = |body: &str| format!("[[objects]]\nname = \"a\"\n{body}\n");
        check_err(
            &one("shape = \"capsule_chain\"\nradius_m = 0.01\npoints_m = [[0, 0, 0]]"),
            "objects[0].points_m",
            "at least 2 points",
            Some(5),
        );
        check_err(
            &one("shape = \"torus\"\nmajor_radius_m = 0.02\nminor_radius_m = 0.03"),
            "objects[0].minor_radius_m",
            "minor_radius_m < major_radius_m",
            Some(5),
        );
        check_err(
            &one(
                "shape = \"heightfield\"\nextent_m = [1, 1]\nbumps = { count = 3, height_m = [0.1, 0.0], sigma_m = [0.1, 0.2] }",
            ),
            "objects[0].bumps",
            "min <= max",
            Some(5),
        );
        check_err(
            &one("shape = \"cone\"\nradius_m = 0.1\nlength_m = 0.3\ntop_radius_m = 0.2"),
            "objects[0].top_radius_m",
            "top_radius_m < radius_m",
            Some(6),
        );
        let e = parse(&one("shape = \"mesh\"\nfile = \"nope.stl\""))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("scenes/t.toml: key `objects[0].file`: cannot load mesh scenes/nope.stl"),
            "{e}"
        );
    }
}
