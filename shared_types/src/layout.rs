//! Machine-readable layout of every message: type name, size, alignment, and per field its
//! name, offset, type and unit.
//!
//! The recorder writes these as the MCAP schema of each raw channel, so that a reader in
//! another language can decode a recording without this code. `tests/layout.rs` checks that
//! each description covers its struct exactly (no field missing, none overlapping).

use core::mem::offset_of;

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

use crate::*;

/// Layout of a `#[repr(C)]` type.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TypeLayout {
    /// Versioned type name, e.g. `rescue_grasp/DepthFrame/v1`.
    pub type_name: &'static str,
    /// `size_of`, bytes.
    pub size: usize,
    /// `align_of`, bytes.
    pub align: usize,
    /// Fields in declaration (= offset) order.
    pub fields: Vec<FieldLayout>,
}

/// One field of a [`TypeLayout`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldLayout {
    /// Field name.
    pub name: &'static str,
    /// Byte offset within the containing type.
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
    /// Unit and frame of the value (empty for dimensionless or structured fields).
    pub unit: &'static str,
    /// The field's type.
    #[serde(rename = "type")]
    pub ty: FieldType,
}

/// The type of a field.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FieldType {
    /// A little-endian scalar: `u8`, `u16`, `u32`, `u64`, `i32`, `f32`, `f64`.
    Scalar {
        /// The scalar's name.
        scalar: &'static str,
    },
    /// A fixed-length array.
    Array {
        /// Element type.
        element: Box<FieldType>,
        /// Number of elements.
        len: usize,
    },
    /// A nested struct.
    Struct {
        /// Its layout.
        layout: TypeLayout,
    },
}

/// A type that can describe its layout.
pub trait Describe {
    /// The layout.
    fn layout() -> TypeLayout;
}

/// A type that can appear as a field.
pub trait FieldKind {
    /// Its [`FieldType`].
    fn field_type() -> FieldType;
}

macro_rules! scalar {
    ($($t:ty => $n:literal),*) => {$(
        impl FieldKind for $t {
            fn field_type() -> FieldType {
                FieldType::Scalar { scalar: $n }
            }
        }
    )*};
}
scalar!(u8 => "u8", u16 => "u16", u32 => "u32", u64 => "u64", i32 => "i32", f32 => "f32", f64 => "f64");

impl<T: FieldKind, const N: usize> FieldKind for [T; N] {
    fn field_type() -> FieldType {
        FieldType::Array {
            element: Box::new(T::field_type()),
            len: N,
        }
    }
}

fn field_type_of<S, F: FieldKind>(_: fn(&S) -> &F) -> (FieldType, usize) {
    (F::field_type(), core::mem::size_of::<F>())
}

/// `describe!(Type, [field: "unit", ...])` implements [`Describe`] and [`FieldKind`].
macro_rules! describe {
    ($ty:ty, [$($field:ident : $unit:literal),* $(,)?]) => {
        impl Describe for $ty {
            fn layout() -> TypeLayout {
                TypeLayout {
                    // SAFETY: type_name only returns the static name of the type.
                    type_name: unsafe { <$ty as ZeroCopySend>::type_name() },
                    size: core::mem::size_of::<$ty>(),
                    align: core::mem::align_of::<$ty>(),
                    fields: vec![$({
                        let (ty, size) = field_type_of(|s: &$ty| &s.$field);
                        FieldLayout { name: stringify!($field), offset: offset_of!($ty, $field), size, unit: $unit, ty }
                    }),*],
                }
            }
        }
        impl FieldKind for $ty {
            fn field_type() -> FieldType {
                FieldType::Struct { layout: <$ty as Describe>::layout() }
            }
        }
    };
}

describe!(FrameId, [bytes: "UTF-8, NUL-padded"]);
describe!(Name, [bytes: "UTF-8, NUL-padded"]);
describe!(Text, [bytes: "UTF-8, NUL-padded"]);
describe!(Header, [sequence: "count, per publisher", stamp_ns: "ns since UNIX epoch, CLOCK_REALTIME", frame_id: ""]);
describe!(Pose, [translation_m: "m, parent frame", rotation_xyzw: "unit quaternion x, y, z, w"]);
describe!(CameraIntrinsics, [fx: "px", fy: "px", cx: "px", cy: "px"]);
describe!(DepthFrame, [
    header: "", world_from_camera: "world <- camera optical frame", intrinsics: "",
    width: "px", height: "px", depth_scale_m: "m per depth unit", reserved: "",
    pixels: "depth units along the optical axis, 0 = invalid, row-major, first width*height valid",
]);
describe!(LabelFrame, [
    header: "", depth_sequence: "sequence of the depth frame", world_from_camera: "world <- camera optical frame",
    intrinsics: "", width: "px", height: "px", subsample: "depth px per label px", segment_count: "count",
    labels: "segment label, 0 = none, row-major, first width*height valid",
]);
describe!(Voxel, [tsdf_m: "m, positive in front of the surface", weight: "", label: "map segment label, 0 = none", confidence: ""]);
describe!(VoxelBlock, [block_index: "block coordinates, world frame", reserved: "", voxels: "x fastest, then y, then z"]);
describe!(VoxelBlockBatch, [
    header: "", depth_sequence: "sequence of the integrated depth frame", voxel_size_m: "m", truncation_m: "m",
    batch_index: "", batch_count: "", block_count: "count", reserved: "", blocks: "first block_count valid",
]);
describe!(SegmentInfo, [id: "", voxel_count: "count", bbox_min_m: "m, world", bbox_max_m: "m, world", centroid_m: "m, world", mean_confidence: ""]);
describe!(SegmentTable, [header: "", segment_count: "count", total_segments: "count", segments: "first segment_count valid"]);
describe!(GraspCandidate, [
    base_from_grasp: "base <- tool centre point", base_from_pregrasp: "base <- tool centre point",
    approach: "unit vector, base", closing: "unit vector, base", width_m: "m", q_gpd: "[0, 1]",
    q_com: "m", q_lim: "", q_sing: "", q_grasp: "", ik_grasp: "rad or m", ik_pregrasp: "rad or m",
    rank: "0 = best", joint_count: "count",
]);
describe!(GraspCandidates, [
    header: "", segment_id: "", candidate_count: "count", sampled: "count", rejected_ik: "count",
    rejected_collision: "count", rejected_limits: "count", candidates: "first candidate_count valid, best first",
]);
describe!(JointState, [
    header: "", joint_count: "count", fault_mask: "bit i = joint i faulted", names: "",
    position: "rad or m", velocity: "rad/s or m/s", effort: "N m or N",
]);
describe!(TrajectoryPoint, [time_from_start_ns: "ns", position: "rad or m", velocity: "rad/s or m/s", acceleration: "rad/s^2 or m/s^2"]);
describe!(JointTrajectory, [header: "", trajectory_id: "", joint_count: "count", point_count: "count", points: "first point_count valid"]);
describe!(OperatorCommand, [
    header: "", command_id: "", kind: "1 aoi, 2 select, 3 execute, 4 abort, 5 reset", segment_id: "",
    aoi_center_m: "m, header.frame_id", aoi_radius_m: "m",
]);
describe!(ProcedureState, [
    header: "", phase: "1 idle, 2 exploring, 3 segmented, 4 selected, 5 candidates ready, 6 executing, 7 done, 8 failed",
    selected_segment: "map segment id, 0 none", last_command_id: "", aoi_center_m: "m, world frame",
    aoi_radius_m: "m, 0 none", views_done: "count", views_total: "count", candidate_count: "count",
    executing_rank: "0 best", unknown_fraction: "share", detail: "",
]);
describe!(ProcessHealth, [
    header: "", name: "", pid: "", state: "1 starting, 2 running, 3 degraded, 4 faulted, 5 stopping",
    uptime_ns: "ns", loop_count: "count", error_count: "count", dropped_samples: "count", detail: "",
]);
describe!(ProbeSample, [header: "", pid: "", start_count: "count", monotonic_ns: "ns, CLOCK_MONOTONIC"]);

describe!(LoggedCanFrame, [
    stamp_ns: "ns since UNIX epoch, CLOCK_REALTIME", can_id: "Linux can_id: id, EFF 1<<31, RTR 1<<30, ERR 1<<29",
    len: "bytes", flags: "bit0 TX, bit1 IGNORED, bit2 ERROR", reserved: "", data: "first len valid",
]);
describe!(CanFrameLog, [header: "", source_id: "", frame_count: "count", dropped_frames: "count, cumulative", frames: "first frame_count valid"]);

/// The layout as a JSON document (the recorder's MCAP schema data).
pub fn layout_json<T: Describe>() -> String {
    serde_json::to_string(&T::layout()).expect("layouts serialise")
}
