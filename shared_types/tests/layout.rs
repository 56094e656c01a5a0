//! Pins the shared-memory layout of every message: size, alignment, field offsets, type name.
//!
//! These numbers are the contract with other processes and languages (the Python mirror in
//! `libs/transport/tests/python/depth_frame_mirror.py` uses the same offsets). A failure here
//! means the layout changed: bump the type's version in its `type_name` and update the
//! mirror, never just the numbers.

use core::mem::{align_of, offset_of, size_of};
use iceoryx2::prelude::ZeroCopySend;
use shared_types::*;

/// `check!(Type, size, align, "type name", [field => offset, ...])`
macro_rules! check {
    ($ty:ty, $size:expr, $align:expr, $name:literal, [$($field:ident => $off:expr),* $(,)?]) => {{
        assert_eq!(size_of::<$ty>(), $size, "size of {}", stringify!($ty));
        assert_eq!(align_of::<$ty>(), $align, "alignment of {}", stringify!($ty));
        assert_eq!(unsafe { <$ty as ZeroCopySend>::type_name() }, $name, "type name of {}", stringify!($ty));
        $(assert_eq!(offset_of!($ty, $field), $off, "offset of {}.{}", stringify!($ty), stringify!($field));)*
    }};
}

/// Messages must also agree between [`Message::TYPE_NAME`] and iceoryx2's type name.
fn message_name<T: Message>() {
    assert_eq!(T::TYPE_NAME, unsafe { <T as ZeroCopySend>::type_name() });
    assert!(T::TYPE_NAME.starts_with("rescue_grasp/") && T::TYPE_NAME.contains("/v"));
}

#[test]
fn building_blocks() {
    check!(FrameId, 32, 1, "rescue_grasp/FrameId/v1", [bytes => 0]);
    check!(Name, 32, 1, "rescue_grasp/Name/v1", [bytes => 0]);
    check!(Text, 128, 1, "rescue_grasp/Text/v1", [bytes => 0]);
    check!(Header, 48, 8, "rescue_grasp/Header/v1", [sequence => 0, stamp_ns => 8, frame_id => 16]);
    check!(Pose, 56, 8, "rescue_grasp/Pose/v1", [translation_m => 0, rotation_xyzw => 24]);
    check!(CameraIntrinsics, 32, 8, "rescue_grasp/CameraIntrinsics/v1", [fx => 0, fy => 8, cx => 16, cy => 24]);
}

#[test]
fn depth_frame() {
    check!(DepthFrame, 1_843_352, 8, "rescue_grasp/DepthFrame/v1", [
        header => 0, world_from_camera => 48, intrinsics => 104, width => 136, height => 140,
        depth_scale_m => 144, reserved => 148, pixels => 152,
    ]);
    assert_eq!(MAX_DEPTH_PIXELS, 1280 * 720);
    message_name::<DepthFrame>();
}

#[test]
fn label_frame() {
    check!(LabelFrame, 1_843_360, 8, "rescue_grasp/LabelFrame/v1", [
        header => 0, depth_sequence => 48, world_from_camera => 56, intrinsics => 112,
        width => 144, height => 148, subsample => 152, segment_count => 156, labels => 160,
    ]);
    message_name::<LabelFrame>();
}

#[test]
fn voxel_block_batch() {
    check!(Voxel, 16, 4, "rescue_grasp/Voxel/v1", [tsdf_m => 0, weight => 4, label => 8, confidence => 12]);
    check!(VoxelBlock, 8208, 4, "rescue_grasp/VoxelBlock/v1", [block_index => 0, reserved => 12, voxels => 16]);
    check!(VoxelBlockBatch, 1_050_704, 8, "rescue_grasp/VoxelBlockBatch/v1", [
        header => 0, depth_sequence => 48, voxel_size_m => 56, truncation_m => 60,
        batch_index => 64, batch_count => 68, block_count => 72, reserved => 76, blocks => 80,
    ]);
    assert_eq!(VOXELS_PER_BLOCK, 512);
    message_name::<VoxelBlockBatch>();
}

#[test]
fn segment_table() {
    check!(SegmentInfo, 48, 4, "rescue_grasp/SegmentInfo/v1", [
        id => 0, voxel_count => 4, bbox_min_m => 8, bbox_max_m => 20, centroid_m => 32,
        mean_confidence => 44,
    ]);
    check!(SegmentTable, 49_208, 8, "rescue_grasp/SegmentTable/v1", [
        header => 0, segment_count => 48, total_segments => 52, segments => 56,
    ]);
    message_name::<SegmentTable>();
}

#[test]
fn grasp_candidates() {
    check!(GraspCandidate, 344, 8, "rescue_grasp/GraspCandidate/v1", [
        base_from_grasp => 0, base_from_pregrasp => 56, approach => 112, closing => 136,
        width_m => 160, q_gpd => 168, q_com => 176, q_lim => 184, q_sing => 192, q_grasp => 200,
        ik_grasp => 208, ik_pregrasp => 272, rank => 336, joint_count => 340,
    ]);
    check!(GraspCandidates, 22_088, 8, "rescue_grasp/GraspCandidates/v1", [
        header => 0, segment_id => 48, candidate_count => 52, sampled => 56, rejected_ik => 60,
        rejected_collision => 64, rejected_limits => 68, candidates => 72,
    ]);
    message_name::<GraspCandidates>();
}

#[test]
fn joint_state_and_trajectory() {
    check!(JointState, 504, 8, "rescue_grasp/JointState/v1", [
        header => 0, joint_count => 48, fault_mask => 52, names => 56, position => 312,
        velocity => 376, effort => 440,
    ]);
    check!(TrajectoryPoint, 200, 8, "rescue_grasp/TrajectoryPoint/v1", [
        time_from_start_ns => 0, position => 8, velocity => 72, acceleration => 136,
    ]);
    check!(JointTrajectory, 409_664, 8, "rescue_grasp/JointTrajectory/v1", [
        header => 0, trajectory_id => 48, joint_count => 56, point_count => 60, points => 64,
    ]);
    message_name::<JointState>();
    message_name::<JointTrajectory>();
}

#[test]
fn operator_health_probe() {
    check!(OperatorCommand, 96, 8, "rescue_grasp/OperatorCommand/v1", [
        header => 0, command_id => 48, kind => 56, segment_id => 60, aoi_center_m => 64,
        aoi_radius_m => 88,
    ]);
    check!(ProcessHealth, 248, 8, "rescue_grasp/ProcessHealth/v1", [
        header => 0, name => 48, pid => 80, state => 84, uptime_ns => 88, loop_count => 96,
        error_count => 104, dropped_samples => 112, detail => 120,
    ]);
    check!(ProbeSample, 64, 8, "rescue_grasp/ProbeSample/v1", [
        header => 0, pid => 48, start_count => 52, monotonic_ns => 56,
    ]);
    message_name::<OperatorCommand>();
    message_name::<ProcessHealth>();
    message_name::<ProbeSample>();
}

#[test]
fn can_frames() {
    check!(LoggedCanFrame, 24, 8, "rescue_grasp/LoggedCanFrame/v1", [
        stamp_ns => 0, can_id => 8, len => 12, flags => 13, reserved => 14, data => 16,
    ]);
    check!(CanFrameLog, 1600, 8, "rescue_grasp/CanFrames/v1", [
        header => 0, source_id => 48, frame_count => 56, dropped_frames => 60, frames => 64,
    ]);
    message_name::<CanFrameLog>();
}

#[test]
fn map_service_payloads() {
    use shared_types::map_service::*;
    check!(PointsRequest, 16, 4, "rescue_grasp/PointsRequest/v1", [
        segment_id => 0, flags => 4, scene_radius_m => 8, reserved => 12,
    ]);
    check!(MeshRequest, 16, 4, "rescue_grasp/MeshRequest/v1", [
        segment_id => 0, flags => 4, reserved => 8,
    ]);
    check!(BlocksRequest, 16, 4, "rescue_grasp/BlocksRequest/v1", [
        first_block => 0, max_blocks => 4, reserved => 8,
    ]);
    check!(SurfacePoint, 32, 4, "rescue_grasp/SurfacePoint/v1", [
        position_m => 0, normal => 12, label => 24, confidence => 28,
    ]);
    check!(MeshTriangle, 80, 4, "rescue_grasp/MeshTriangle/v1", [
        positions_m => 0, normals => 36, label => 72, reserved => 76,
    ]);
    check!(MapResponseHeader, 64, 8, "rescue_grasp/MapResponseHeader/v1", [
        status => 0, segment_id => 4, item_count => 8, extra_count => 12,
        frames_integrated => 16, label_frames => 24, map_generation => 32, map_checksum => 40,
        block_count => 48, segment_count => 52, voxel_size_m => 56, truncation_m => 60,
    ]);
}

#[test]
fn enums_reject_unknown_values() {
    let mut cmd = OperatorCommand {
        kind: 2,
        ..Default::default()
    };
    assert_eq!(cmd.kind(), Ok(OperatorCommandKind::SelectSegment));
    cmd.kind = 99;
    let err = cmd.kind().unwrap_err();
    assert_eq!((err.field, err.value), ("OperatorCommand.kind", 99));
    let mut h = ProcessHealth {
        state: HealthState::Faulted as u32,
        ..Default::default()
    };
    assert_eq!(h.state(), Ok(HealthState::Faulted));
    h.state = 0;
    assert!(h.state().is_err());
}

#[test]
fn depth_frame_validation_and_views() {
    let mut f: Box<DepthFrame> = bytemuck::zeroed_box();
    assert!(f.validate().is_err(), "zero size must be rejected");
    f.width = 640;
    f.height = 480;
    f.depth_scale_m = 0.001;
    f.validate().unwrap();
    assert_eq!(f.depth().len(), 640 * 480);
    f.depth_mut()[5] = 1234;
    assert_eq!(f.pixels[5], 1234);
    f.width = 1281;
    assert!(f.validate().unwrap_err().contains("width 1281"));
    f.width = 640;
    f.depth_scale_m = f32::NAN;
    assert!(f.validate().is_err());
}

/// Every layout description covers its struct exactly: fields in offset order, contiguous,
/// no padding, sizes adding up. A field missing from a `describe!` list fails here.
fn check_description(layout: &shared_types::layout::TypeLayout) {
    use shared_types::layout::FieldType;
    let mut end = 0;
    for f in &layout.fields {
        assert_eq!(
            f.offset, end,
            "{}: field {} does not start where the previous ended",
            layout.type_name, f.name
        );
        end = f.offset + f.size;
        if let FieldType::Struct { layout: inner } = &f.ty {
            assert_eq!(inner.size, f.size);
            check_description(inner);
        }
    }
    assert_eq!(
        end, layout.size,
        "{}: fields do not cover the struct",
        layout.type_name
    );
}

struct CheckDescription;
impl MessageVisitor for CheckDescription {
    type Output = (String, usize);
    fn visit<T: Message + shared_types::layout::Describe>(self) -> Self::Output {
        let layout = T::layout();
        assert_eq!(layout.type_name, T::TYPE_NAME);
        check_description(&layout);
        (layout.type_name.to_string(), layout.size)
    }
}

#[test]
fn layout_descriptions_cover_every_message_exactly() {
    for name in MESSAGE_TYPE_NAMES {
        let (got, size) = visit_message_type(name, CheckDescription).expect("registered");
        assert_eq!(&got, name);
        assert!(size > 0);
    }
    assert!(visit_message_type("rescue_grasp/Nope/v1", CheckDescription).is_none());
    let json = shared_types::layout::layout_json::<DepthFrame>();
    assert!(json.contains(r#""name":"pixels","offset":152"#), "{json}");
}

#[test]
fn wire_len_stops_after_the_valid_prefix() {
    let mut f: Box<DepthFrame> = bytemuck::zeroed_box();
    f.width = 640;
    f.height = 480;
    assert_eq!(f.wire_len(), 152 + 2 * 640 * 480);
    f.width = 5000; // nonsense from a foreign writer: clamped to the capacity
    assert_eq!(f.wire_len(), size_of::<DepthFrame>());
    let mut t: Box<SegmentTable> = bytemuck::zeroed_box();
    t.segment_count = 3;
    assert_eq!(t.wire_len(), 56 + 3 * 48);
    let h = ProcessHealth::default();
    assert_eq!(h.wire_len(), size_of::<ProcessHealth>());
    assert_eq!(h.wire_bytes().len(), 248);
}
