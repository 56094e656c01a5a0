//! Error types, one enum per operation family.
//!
//! Every variant names what failed (file, link, joint, value) so that a message read in a log
//! is enough to find the cause without a debugger.

use std::path::PathBuf;

/// Loading a URDF or querying the kinematic model failed.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF file could not be read.
    #[error("{path}: cannot read URDF: {source}")]
    Io {
        /// The file that was opened.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// urdf-rs rejected the XML.
    #[error("{source_name}: invalid URDF: {message}")]
    Parse {
        /// The file (or `<string>` with the base folder) that was parsed.
        source_name: String,
        /// urdf-rs's message.
        message: String,
    },
    /// The URDF is well-formed XML but not a valid kinematic tree.
    #[error("{source_name}: {message}")]
    Tree {
        /// The file (or `<string>`) that was parsed.
        source_name: String,
        /// What is wrong (duplicate link, cycle, several roots, ...).
        message: String,
    },
    /// A joint type this crate does not model (floating, planar, spherical).
    #[error("{source_name}: joint `{joint}` has unsupported type {joint_type}")]
    UnsupportedJoint {
        /// The file (or `<string>`) that was parsed.
        source_name: String,
        /// The joint's name.
        joint: String,
        /// The URDF type name.
        joint_type: String,
    },
    /// A value in the URDF is out of its domain (zero axis, negative mass, NaN, ...).
    #[error("{source_name}: {element} `{name}`: {message}")]
    InvalidValue {
        /// The file (or `<string>`) that was parsed.
        source_name: String,
        /// `link` or `joint`.
        element: &'static str,
        /// The element's name.
        name: String,
        /// What is wrong, with the value.
        message: String,
    },
    /// A `package://NAME/...` mesh path whose package is not in the search path.
    #[error(
        "{source_name}: link `{link}`: mesh `{uri}` needs package `{package}`, which is not in the package search path {known:?}"
    )]
    UnknownPackage {
        /// The file (or `<string>`) that was parsed.
        source_name: String,
        /// The link whose collision geometry refers to the mesh.
        link: String,
        /// The mesh URI as written in the URDF.
        uri: String,
        /// The package name that was looked up.
        package: String,
        /// The package names that were given.
        known: Vec<String>,
    },
    /// A link name that is not in the model.
    #[error("robot `{robot}` has no link `{link}`")]
    UnknownLink {
        /// The robot's name.
        robot: String,
        /// The name that was asked for.
        link: String,
    },
    /// A joint name that is not in the model.
    #[error("robot `{robot}` has no joint `{joint}`")]
    UnknownJoint {
        /// The robot's name.
        robot: String,
        /// The name that was asked for.
        joint: String,
    },
    /// A joint vector whose length differs from [`crate::Robot::dof`].
    #[error("robot `{robot}`: joint vector has {got} values, expected {expected} (dof)")]
    WrongDof {
        /// The robot's name.
        robot: String,
        /// The length that was passed.
        got: usize,
        /// The number of movable joints.
        expected: usize,
    },
    /// A joint vector with a NaN or infinite entry.
    #[error("robot `{robot}`: joint `{joint}` has non-finite value {value}")]
    NonFiniteJoint {
        /// The robot's name.
        robot: String,
        /// The joint whose value is not finite.
        joint: String,
        /// The value.
        value: f64,
    },
    /// The centre of mass of a robot whose links carry no mass.
    #[error("robot `{robot}`: total mass is {mass_kg} kg, centre of mass undefined")]
    NoMass {
        /// The robot's name.
        robot: String,
        /// The summed link masses.
        mass_kg: f64,
    },
}

/// Building or querying the collision model failed.
#[derive(Debug, thiserror::Error)]
pub enum CollisionError {
    /// A mesh file could not be read.
    #[error("link `{link}`: cannot read mesh {path}: {source}")]
    MeshIo {
        /// The link owning the collision element.
        link: String,
        /// The resolved mesh path.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A mesh file that could be read but not decoded.
    #[error("link `{link}`: mesh {path}: {message}")]
    MeshFormat {
        /// The link owning the collision element.
        link: String,
        /// The resolved mesh path.
        path: PathBuf,
        /// What is wrong (truncated STL, bad OBJ index, unsupported extension, ...).
        message: String,
    },
    /// parry refused to build a shape (degenerate hull, empty mesh).
    #[error("link `{link}` collision {index}: cannot build shape: {message}")]
    Shape {
        /// The link owning the collision element.
        link: String,
        /// The index of the `<collision>` element within the link.
        index: usize,
        /// What parry reported.
        message: String,
    },
    /// The SRDF file could not be read.
    #[error("{path}: cannot read SRDF: {source}")]
    SrdfIo {
        /// The SRDF file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The SRDF is not well-formed or has an incomplete `<disable_collisions>`.
    #[error("{source_name}: invalid SRDF: {message}")]
    SrdfParse {
        /// The SRDF file (or `<string>`).
        source_name: String,
        /// What is wrong, with the byte position where known.
        message: String,
    },
    /// The SRDF names a link the URDF does not have.
    #[error(
        "{source_name}: <disable_collisions> names link `{link}`, which robot `{robot}` does not have"
    )]
    SrdfUnknownLink {
        /// The SRDF file (or `<string>`).
        source_name: String,
        /// The unknown link name.
        link: String,
        /// The robot's name.
        robot: String,
    },
    /// The model was built for another robot than the one it is queried with.
    #[error(
        "collision model was built for robot `{built_for}`, queried with robot `{queried_with}`"
    )]
    RobotMismatch {
        /// The robot the model was built from.
        built_for: String,
        /// The robot passed to the query.
        queried_with: String,
    },
    /// A kinematic error while placing the geometry (wrong dof, unknown link).
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// parry has no algorithm for this shape pair.
    #[error("parry cannot compute {query} between `{geometry1}` and `{geometry2}`")]
    Unsupported {
        /// The query (`distance`, `contact`, `intersection`).
        query: &'static str,
        /// The first geometry's name.
        geometry1: String,
        /// The second geometry's name (or `external`).
        geometry2: String,
    },
}

/// An inverse-kinematics request was malformed (an unreachable target is not an error: it is
/// reported in [`crate::IkStats`]).
#[derive(Debug, thiserror::Error)]
pub enum IkError {
    /// The tip link does not exist, or the seed has the wrong length.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// A solver option out of its domain.
    #[error("IK option `{option}` = {value}: {expected}")]
    InvalidOption {
        /// The option's field name.
        option: &'static str,
        /// The value that was given.
        value: f64,
        /// What is expected.
        expected: &'static str,
    },
    /// The target pose has NaN or infinite entries.
    #[error("IK target for tip `{tip}` is not finite")]
    NonFiniteTarget {
        /// The tip link.
        tip: String,
    },
}

/// Loading `config/robots/*.toml` failed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A key is missing, unknown, of the wrong type or out of range.
    #[error("{path}: {}{message}", if key.is_empty() { String::new() } else { format!("key `{key}`: ") })]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key path (`hand_eye.translation_m`), empty for a syntax error.
        key: String,
        /// What was expected, with the line number where known.
        message: String,
    },
}
