//! Foxglove well-known schemas derived from pipeline messages, so that a recording opens in
//! Foxglove with images and a 3D view.
//!
//! The schemas and encoders come from the `foxglove` crate (Foxglove's own SDK, default
//! features off): its protobuf types carry the FileDescriptorSet that Foxglove expects as
//! MCAP schema data, with no `protoc` at build time.
//!
//! | pipeline message | Foxglove channels (suffix of the raw topic) |
//! | --- | --- |
//! | `DepthFrame` | `image` (`foxglove.RawImage`, `16UC1`, mm), `calibration` (`foxglove.CameraCalibration`), `tf` (`foxglove.FrameTransform` world -> camera) |
//! | `LabelFrame` | `image` (`foxglove.RawImage`, `16UC1` segment ids), `calibration` |
//! | `JointState` | `tf` (`foxglove.FrameTransforms`: `world` -> robot root, root -> every link, by forward kinematics of the robot model) |
//!
//! Map blocks, segments and grasp candidates get their `foxglove.PointCloud` /
//! `foxglove.SceneUpdate` channels when the processes producing them exist.

use std::any::Any;
use std::sync::OnceLock;

use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, FrameTransform, FrameTransforms, Quaternion, RawImage, Timestamp, Vector3,
};
use shared_types::{CameraIntrinsics, DepthFrame, Header, JointState, LabelFrame, Pose};

/// A Foxglove schema as MCAP needs it.
#[derive(Debug)]
pub struct FoxSchema {
    /// Schema name, e.g. `foxglove.RawImage`.
    pub name: String,
    /// Schema encoding (`protobuf`), also the message encoding.
    pub encoding: String,
    /// The FileDescriptorSet.
    pub data: Vec<u8>,
}

/// One derived message.
#[derive(Debug)]
pub struct FoxMessage {
    /// Topic suffix (`image`, `tf`, `calibration`).
    pub suffix: &'static str,
    /// Its schema.
    pub schema: &'static FoxSchema,
    /// Encoded protobuf.
    pub data: Vec<u8>,
}

fn schema_of<T: Encode>(cell: &'static OnceLock<FoxSchema>) -> &'static FoxSchema {
    cell.get_or_init(|| {
        let s = T::get_schema().expect("foxglove schemas are known");
        FoxSchema {
            name: s.name,
            encoding: s.encoding,
            data: s.data.into_owned(),
        }
    })
}

fn encode<T: Encode>(
    suffix: &'static str,
    schema: &'static FoxSchema,
    msg: &T,
) -> Option<FoxMessage> {
    let mut data = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    match msg.encode(&mut data) {
        Ok(()) => Some(FoxMessage {
            suffix,
            schema,
            data,
        }),
        Err(e) => {
            tracing::warn!("cannot encode {}: {e}", schema.name);
            None
        }
    }
}

static RAW_IMAGE: OnceLock<FoxSchema> = OnceLock::new();
static CALIBRATION: OnceLock<FoxSchema> = OnceLock::new();
static TRANSFORM: OnceLock<FoxSchema> = OnceLock::new();
static TRANSFORMS: OnceLock<FoxSchema> = OnceLock::new();

fn timestamp(h: &Header) -> Timestamp {
    let sec = u32::try_from(h.stamp_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new_checked(sec, (h.stamp_ns % 1_000_000_000) as u32).unwrap_or(Timestamp::MIN)
}

fn image16(h: &Header, width: u32, height: u32, pixels: &[u16]) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(h)),
        frame_id: h.frame_id.as_str().to_string(),
        width,
        height,
        encoding: "16UC1".into(),
        step: width * 2,
        data: bytemuck::cast_slice::<u16, u8>(pixels).to_vec().into(),
    }
}

fn calibration(h: &Header, width: u32, height: u32, k: &CameraIntrinsics) -> CameraCalibration {
    CameraCalibration {
        timestamp: Some(timestamp(h)),
        frame_id: h.frame_id.as_str().to_string(),
        width,
        height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

fn transform(h: &Header, parent: &str, pose: &Pose) -> FrameTransform {
    let [x, y, z] = pose.translation_m;
    let [qx, qy, qz, qw] = pose.rotation_xyzw;
    FrameTransform {
        timestamp: Some(timestamp(h)),
        parent_frame_id: parent.into(),
        child_frame_id: h.frame_id.as_str().to_string(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

/// The frame the poses of camera messages are given in.
pub const WORLD_FRAME: &str = "world";

/// Derives Foxglove messages from pipeline messages; holds the robot model for link poses.
#[derive(Debug, Default)]
pub struct Deriver {
    robot: Option<robot_model::Robot>,
    world_from_root: nalgebra::Isometry3<f64>,
}

fn pose_of(iso: &nalgebra::Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords;
    Pose {
        translation_m: [t.x, t.y, t.z],
        rotation_xyzw: [q.x, q.y, q.z, q.w],
    }
}

impl Deriver {
    /// A deriver; with a robot, joint states become link transforms (`world_from_root` places
    /// the robot's root link in the world).
    pub fn new(
        robot: Option<robot_model::Robot>,
        world_from_root: nalgebra::Isometry3<f64>,
    ) -> Self {
        Self {
            robot,
            world_from_root,
        }
    }

    /// The Foxglove messages derived from a pipeline message (none for types without a
    /// Foxglove equivalent yet).
    pub fn derive(&self, msg: &dyn Any) -> Vec<FoxMessage> {
        if let (Some(js), Some(robot)) = (msg.downcast_ref::<JointState>(), &self.robot) {
            return self.link_transforms(js, robot).into_iter().collect();
        }
        derive(msg)
    }

    fn link_transforms(&self, js: &JointState, robot: &robot_model::Robot) -> Option<FoxMessage> {
        let names = robot.joint_names();
        let mut q = vec![0.0; names.len()];
        let n = (js.joint_count as usize).min(js.names.len());
        for (i, name) in names.iter().enumerate() {
            if let Some(k) = (0..n).find(|&k| js.names[k].as_str() == *name) {
                q[i] = js.position[k];
            } else if i < n && js.names[i].as_str().is_empty() {
                q[i] = js.position[i];
            }
        }
        let poses = robot.forward_kinematics(&q).ok()?;
        let root = robot.root_link().to_string();
        let mut header = js.header;
        header.frame_id = shared_types::FrameId::truncating(&root);
        let mut transforms = vec![transform(
            &header,
            WORLD_FRAME,
            &pose_of(&self.world_from_root),
        )];
        for (link, pose) in robot.links().iter().zip(&poses) {
            if link.name == root {
                continue;
            }
            let mut h = js.header;
            h.frame_id = shared_types::FrameId::truncating(&link.name);
            transforms.push(transform(&h, &root, &pose_of(pose)));
        }
        encode(
            "tf",
            schema_of::<FrameTransforms>(&TRANSFORMS),
            &FrameTransforms { transforms },
        )
    }
}

/// The Foxglove messages derived from a camera message (no robot model needed).
pub fn derive(msg: &dyn Any) -> Vec<FoxMessage> {
    let raw = schema_of::<RawImage>(&RAW_IMAGE);
    let cal = schema_of::<CameraCalibration>(&CALIBRATION);
    let tf = schema_of::<FrameTransform>(&TRANSFORM);
    if let Some(f) = msg.downcast_ref::<DepthFrame>() {
        if f.validate().is_err() {
            return Vec::new();
        }
        return [
            encode(
                "image",
                raw,
                &image16(&f.header, f.width, f.height, f.depth()),
            ),
            encode(
                "calibration",
                cal,
                &calibration(&f.header, f.width, f.height, &f.intrinsics),
            ),
            encode(
                "tf",
                tf,
                &transform(&f.header, WORLD_FRAME, &f.world_from_camera),
            ),
        ]
        .into_iter()
        .flatten()
        .collect();
    }
    if let Some(f) = msg.downcast_ref::<LabelFrame>() {
        let n = (f.width as usize * f.height as usize).min(f.labels.len());
        if n == 0 {
            return Vec::new();
        }
        return [
            encode(
                "image",
                raw,
                &image16(&f.header, f.width, f.height, &f.labels[..n]),
            ),
            encode(
                "calibration",
                cal,
                &calibration(&f.header, f.width, f.height, &f.intrinsics),
            ),
        ]
        .into_iter()
        .flatten()
        .collect();
    }
    Vec::new()
}
