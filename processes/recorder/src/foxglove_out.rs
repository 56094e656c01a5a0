//! Foxglove well-known schemas derived from pipeline messages, so that a recording opens in
//! Foxglove with images, the map, the segments, the grasps and the robot in a 3D view.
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
//! | `VoxelBlockBatch` | `points` (`foxglove.PointCloud` of the whole accumulated map's surface voxels, `world`: fields `x y z` f32, `label` u32, `red green blue alpha` u8 = [`label_color`]; at most `map_cloud_hz` per second, the last one when the recording ends) |
//! | `SegmentTable` | `scene` (`foxglove.SceneUpdate`: delete all, then per segment a translucent bounding box in its label colour and a text `<id> (<n> voxels)` at the centroid, `world`) |
//! | `GraspCandidates` | `scene` (`foxglove.SceneUpdate`: delete all, then a gripper glyph per ranked candidate, the best green, the others faded); `chosen` (`foxglove.SceneUpdate`: the candidate being executed, see below) |
//! | `ProcedureState` | writes on the `chosen` channel of the grasp candidates' topic: while the phase is `executing` or `done`, the glyph of candidate `executing_rank` of the latest candidates of the selected segment, highlighted (orange, thick, a sphere at the tool centre point, a text); emitted when that changes, a delete-all when it goes away |
//! | `OperatorCommand` | none, but a `reset` forgets the map blocks older than the command and clears the segment and grasp scenes (fusion sends no message for the blocks a reset removes) |
//!
//! The map channel is the only costly one: a cloud holds every surface voxel of the map (20
//! bytes each), so it is throttled by `map_cloud_hz` (0 disables it, and the recorder then
//! keeps no map). Batches are incremental: the deriver keeps each block's surface points by
//! block index (a newer version of a block replaces it) and emits a cloud only after the last
//! batch of a frame. Grasp glyphs are drawn in `world` when the grasps' frame is the robot
//! model's root link (placed by the same `world_from_root` as the `tf` channel), else in the
//! frame the message names.

use std::any::Any;
use std::collections::{BTreeMap, HashMap};
use std::sync::OnceLock;

use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, Color, CubePrimitive, FrameTransform, FrameTransforms, KeyValuePair,
    LinePrimitive, PackedElementField, Point3, PointCloud, Quaternion, RawImage, SceneEntity,
    SceneEntityDeletion, SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3,
    line_primitive, packed_element_field::NumericType, scene_entity_deletion,
};
use shared_types::{
    BLOCK_EDGE_VOXELS, CameraIntrinsics, DepthFrame, GraspCandidate, GraspCandidates, Header,
    JointState, LabelFrame, OperatorCommand, OperatorCommandKind, Pose, ProcedurePhase,
    ProcedureState, SegmentTable, VoxelBlock, VoxelBlockBatch,
};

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
    /// Topic suffix (`image`, `tf`, `calibration`, `points`, `scene`, `chosen`).
    pub suffix: &'static str,
    /// Its schema.
    pub schema: &'static FoxSchema,
    /// Encoded protobuf.
    pub data: Vec<u8>,
    /// Index of the raw channel whose topic the derived channel belongs to (`<raw
    /// topic>/<suffix>`); `None`: the channel of the message it was derived from.
    pub channel: Option<usize>,
    /// MCAP publish time; `None`: that of the message it was derived from (for
    /// [`crate::writer::Recording::write_derived`]: its log time).
    pub publish_time_ns: Option<u64>,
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
            channel: None,
            publish_time_ns: None,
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

static POINT_CLOUD: OnceLock<FoxSchema> = OnceLock::new();
static SCENE_UPDATE: OnceLock<FoxSchema> = OnceLock::new();

/// The frame a message names, `world` when it names none.
fn frame_of(h: &Header) -> String {
    match h.frame_id.as_str() {
        "" => WORLD_FRAME.to_string(),
        f => f.to_string(),
    }
}

/// The colour of a segment label, RGBA: the same for a label everywhere (map cloud, segment
/// boxes, texts) and in every recording; hues spread by the golden ratio so that neighbouring
/// ids differ; label 0 (none) is grey.
pub fn label_color(label: u32) -> [u8; 4] {
    if label == 0 {
        return [128, 128, 128, 255];
    }
    let h = (f64::from(label) * 0.618_033_988_749_895).fract() * 6.0;
    let (s, v) = (0.7, 0.95);
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let byte = |f: f64| ((f + m) * 255.0).round() as u8;
    [byte(r), byte(g), byte(b), 255]
}

fn color(rgba: [u8; 4], alpha: f64) -> Color {
    Color {
        r: f64::from(rgba[0]) / 255.0,
        g: f64::from(rgba[1]) / 255.0,
        b: f64::from(rgba[2]) / 255.0,
        a: alpha,
    }
}

fn fox_pose(position: [f64; 3]) -> foxglove::messages::Pose {
    foxglove::messages::Pose {
        position: Some(Vector3 {
            x: position[0],
            y: position[1],
            z: position[2],
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn delete_all(stamp: Timestamp) -> SceneEntityDeletion {
    SceneEntityDeletion {
        timestamp: Some(stamp),
        r#type: scene_entity_deletion::Type::All as i32,
        id: String::new(),
    }
}

fn key_value(key: &str, value: impl ToString) -> KeyValuePair {
    KeyValuePair {
        key: key.into(),
        value: value.to_string(),
    }
}

/// Bytes per point of the map cloud: `x y z` f32, `label` u32, `red green blue alpha` u8.
pub const MAP_POINT_STRIDE: usize = 20;

fn map_cloud_fields() -> Vec<PackedElementField> {
    let f = |name: &str, offset: u32, ty: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    };
    vec![
        f("x", 0, NumericType::Float32),
        f("y", 4, NumericType::Float32),
        f("z", 8, NumericType::Float32),
        f("label", 12, NumericType::Uint32),
        f("red", 16, NumericType::Uint8),
        f("green", 17, NumericType::Uint8),
        f("blue", 18, NumericType::Uint8),
        f("alpha", 19, NumericType::Uint8),
    ]
}

/// Whether a voxel is on the surface: observed, and its TSDF within half a voxel of the zero
/// crossing.
pub fn is_surface_voxel(v: &shared_types::Voxel, voxel_size_m: f32) -> bool {
    v.weight > 0.0 && v.tsdf_m.is_finite() && v.tsdf_m.abs() <= 0.5 * voxel_size_m
}

/// The surface voxels of a block as packed map-cloud points (voxel centres, world frame).
fn surface_points(block: &VoxelBlock, voxel_size_m: f32, out: &mut Vec<u8>) {
    const E: usize = BLOCK_EDGE_VOXELS;
    for (i, v) in block.voxels.iter().enumerate() {
        if !is_surface_voxel(v, voxel_size_m) {
            continue;
        }
        let local = [i % E, i / E % E, i / (E * E)];
        for (b, l) in block.block_index.iter().zip(local) {
            let c = (f64::from(*b) * E as f64 + l as f64 + 0.5) * f64::from(voxel_size_m);
            out.extend_from_slice(&(c as f32).to_le_bytes());
        }
        out.extend_from_slice(&v.label.to_le_bytes());
        out.extend_from_slice(&label_color(v.label));
    }
}

/// One block of the accumulated map: its surface points and the stamp of the batch that
/// brought this version.
#[derive(Debug)]
struct MapBlock {
    stamp_ns: u64,
    points: Vec<u8>,
}

/// The map of one `VoxelBlockBatch` topic, accumulated from its incremental batches.
#[derive(Debug, Default)]
struct MapState {
    voxel_size_m: f32,
    /// By block index; ordered, so that a cloud lists its points in the same order every time.
    blocks: BTreeMap<[i32; 3], MapBlock>,
    /// Header of the latest batch (stamp and frame of the next cloud).
    header: Header,
    /// Changed since the last cloud.
    dirty: bool,
    /// More batches of the latest frame are to come.
    frame_open: bool,
    /// Log time of the last cloud.
    last_cloud_ns: Option<u64>,
}

impl MapState {
    fn apply(&mut self, b: &VoxelBlockBatch) {
        if b.voxel_size_m != self.voxel_size_m {
            // Another map (fusion restarted with other parameters): nothing of the old one
            // fits the new grid.
            self.blocks.clear();
            self.voxel_size_m = b.voxel_size_m;
        }
        for block in b.valid_blocks() {
            let mut points = Vec::new();
            surface_points(block, b.voxel_size_m, &mut points);
            if points.is_empty() {
                self.blocks.remove(&block.block_index);
            } else {
                self.blocks.insert(
                    block.block_index,
                    MapBlock {
                        stamp_ns: b.header.stamp_ns,
                        points,
                    },
                );
            }
        }
        self.header = b.header;
        self.dirty = true;
        self.frame_open = b.batch_index.saturating_add(1) < b.batch_count;
    }

    fn point_count(&self) -> usize {
        self.blocks
            .values()
            .map(|b| b.points.len() / MAP_POINT_STRIDE)
            .sum()
    }

    fn due(&self, now_ns: u64, interval_ns: u64) -> bool {
        self.dirty
            && !self.frame_open
            && self
                .last_cloud_ns
                .is_none_or(|t| now_ns < t || now_ns - t >= interval_ns)
    }

    fn cloud(&mut self, channel: usize, now_ns: u64) -> Option<FoxMessage> {
        let mut data = Vec::with_capacity(self.point_count() * MAP_POINT_STRIDE);
        for b in self.blocks.values() {
            data.extend_from_slice(&b.points);
        }
        self.dirty = false;
        self.last_cloud_ns = Some(now_ns);
        let cloud = PointCloud {
            timestamp: Some(timestamp(&self.header)),
            frame_id: frame_of(&self.header),
            pose: Some(fox_pose([0.0; 3])),
            point_stride: MAP_POINT_STRIDE as u32,
            fields: map_cloud_fields(),
            data: data.into(),
        };
        let mut m = encode("points", schema_of::<PointCloud>(&POINT_CLOUD), &cloud)?;
        m.channel = Some(channel);
        m.publish_time_ns = Some(self.header.stamp_ns);
        Some(m)
    }
}

/// The latest candidates of one segment.
#[derive(Debug)]
struct Candidates {
    channel: usize,
    header: Header,
    ranked: Vec<GraspCandidate>,
}

/// What the `chosen` channel shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Chosen {
    channel: usize,
    segment: u32,
    rank: u32,
    candidates_sequence: u64,
    candidates_stamp_ns: u64,
}

/// Segments whose latest candidates are kept for the `chosen` channel.
const KEPT_CANDIDATE_SETS: usize = 64;

/// Derives Foxglove messages from pipeline messages. Holds the robot model for link poses and
/// the state that incremental or related messages need: the accumulated map, the latest
/// grasp candidates per segment, what the `chosen` channel shows, and the latest scene of
/// each scene channel (repeated at the start of a new file).
#[derive(Debug)]
pub struct Deriver {
    robot: Option<robot_model::Robot>,
    world_from_root: nalgebra::Isometry3<f64>,
    /// Minimum log-time distance of two map clouds; `None`: no map cloud.
    map_cloud_interval_ns: Option<u64>,
    maps: BTreeMap<usize, MapState>,
    candidates: HashMap<u32, Candidates>,
    chosen: Option<Chosen>,
    scenes: BTreeMap<(usize, &'static str), (Vec<u8>, u64)>,
}

impl Default for Deriver {
    fn default() -> Self {
        Self::new(None, nalgebra::Isometry3::identity())
    }
}

fn pose_of(iso: &nalgebra::Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords;
    Pose {
        translation_m: [t.x, t.y, t.z],
        rotation_xyzw: [q.x, q.y, q.z, q.w],
    }
}

/// Gripper glyph line colours: the best candidate, the others, the chosen one.
const BEST_GREEN: [u8; 4] = [51, 221, 102, 255];
const OTHER_GREY: [u8; 4] = [136, 153, 170, 255];
const CHOSEN_ORANGE: [u8; 4] = [255, 120, 0, 255];

/// Finger length of the glyph, metres (as the operator UI draws it), and the approach stem
/// behind the palm.
const FINGER_M: f64 = 0.05;
const STEM_M: f64 = 0.06;

/// The segments of a gripper glyph (pairs of points, a `LINE_LIST`), in the candidates' frame
/// or, with `to_world`, in the world: GPD's hand frame with `approach` the direction the hand
/// moves in and `closing` the one the fingers close along. Two fingers at `±width/2` along
/// `closing` around the tool centre point, `FINGER_M` long along `approach`; the palm joining
/// their back ends; the approach line `STEM_M` back from the palm's middle.
pub fn gripper_glyph(
    g: &GraspCandidate,
    to_world: Option<&nalgebra::Isometry3<f64>>,
) -> Vec<[f64; 3]> {
    use nalgebra::{Point3 as P, Quaternion as Q, UnitQuaternion, Vector3 as V};
    let [qx, qy, qz, qw] = g.base_from_grasp.rotation_xyzw;
    let rot = UnitQuaternion::from_quaternion(Q::new(qw, qx, qy, qz));
    let unit_or = |v: [f64; 3], axis: V<f64>| {
        let v = V::from(v);
        if v.norm() > 0.5 && v.iter().all(|x| x.is_finite()) {
            v.normalize()
        } else {
            rot * axis
        }
    };
    let a = unit_or(g.approach, V::z());
    let c = unit_or(g.closing, V::y());
    let t = V::from(g.base_from_grasp.translation_m);
    let half = 0.5 * g.width_m.max(0.01);
    let back = t - a * (FINGER_M / 2.0);
    let points = [
        t + c * half - a * (FINGER_M / 2.0),
        t + c * half + a * (FINGER_M / 2.0),
        t - c * half - a * (FINGER_M / 2.0),
        t - c * half + a * (FINGER_M / 2.0),
        back - c * half,
        back + c * half,
        back,
        back - a * STEM_M,
    ];
    points
        .iter()
        .map(|p| {
            let p = to_world.map_or(P::from(*p), |iso| iso * P::from(*p));
            [p.x, p.y, p.z]
        })
        .collect()
}

fn glyph_lines(points: &[[f64; 3]], rgba: [u8; 4], alpha: f64, thickness: f64) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineList as i32,
        pose: Some(fox_pose([0.0; 3])),
        thickness,
        scale_invariant: false,
        points: points
            .iter()
            .map(|p| Point3 {
                x: p[0],
                y: p[1],
                z: p[2],
            })
            .collect(),
        color: Some(color(rgba, alpha)),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

impl Deriver {
    /// A deriver; with a robot, joint states become link transforms (`world_from_root` places
    /// the robot's root link in the world). Map clouds at most once a second (see
    /// [`Deriver::with_map_cloud_hz`]).
    pub fn new(
        robot: Option<robot_model::Robot>,
        world_from_root: nalgebra::Isometry3<f64>,
    ) -> Self {
        Self {
            robot,
            world_from_root,
            map_cloud_interval_ns: Some(1_000_000_000),
            maps: BTreeMap::new(),
            candidates: HashMap::new(),
            chosen: None,
            scenes: BTreeMap::new(),
        }
    }

    /// At most `hz` map clouds per second (by log time); 0 (or negative, NaN) disables them
    /// and the map is not kept; infinity: one after every frame.
    pub fn with_map_cloud_hz(mut self, hz: f64) -> Self {
        self.map_cloud_interval_ns = if hz > 0.0 {
            Some((1e9 / hz) as u64)
        } else {
            None
        };
        if self.map_cloud_interval_ns.is_none() {
            self.maps.clear();
        }
        self
    }

    /// The Foxglove messages derived from a pipeline message received on raw channel
    /// `channel` at `log_time_ns` (none for types without a Foxglove equivalent). Map
    /// batches, grasp candidates, procedure states and reset commands update the deriver's
    /// state.
    pub fn derive(&mut self, channel: usize, log_time_ns: u64, msg: &dyn Any) -> Vec<FoxMessage> {
        if let Some(js) = msg.downcast_ref::<JointState>() {
            return match &self.robot {
                Some(robot) => self.link_transforms(js, robot).into_iter().collect(),
                None => Vec::new(),
            };
        }
        if let Some(b) = msg.downcast_ref::<VoxelBlockBatch>() {
            return self
                .map_batch(channel, log_time_ns, b)
                .into_iter()
                .collect();
        }
        if let Some(t) = msg.downcast_ref::<SegmentTable>() {
            return self.segments(channel, t).into_iter().collect();
        }
        if let Some(c) = msg.downcast_ref::<GraspCandidates>() {
            return self.grasps(channel, c).into_iter().collect();
        }
        if let Some(p) = msg.downcast_ref::<ProcedureState>() {
            return self.procedure(p).into_iter().collect();
        }
        if let Some(c) = msg.downcast_ref::<OperatorCommand>() {
            return self.command(c);
        }
        derive(msg)
    }

    /// Time-driven work, `now_ns` the log time: the map cloud of a map that changed after the
    /// last cloud and has not changed since (the throttle held it back). Call on the
    /// recorder's tick.
    pub fn tick(&mut self, now_ns: u64) -> Vec<FoxMessage> {
        let Some(interval) = self.map_cloud_interval_ns else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for (&channel, m) in &mut self.maps {
            if m.due(now_ns, interval) {
                out.extend(m.cloud(channel, now_ns));
            }
        }
        out
    }

    /// At the end of the recording: a last cloud of every map that changed since its last
    /// cloud, so that the file ends with the whole map.
    pub fn finish(&mut self, now_ns: u64) -> Vec<FoxMessage> {
        let mut out = Vec::new();
        for (&channel, m) in &mut self.maps {
            if m.dirty {
                out.extend(m.cloud(channel, now_ns));
            }
        }
        out
    }

    /// For the start of a new file (rotation, resumed after a full disk): the current map
    /// clouds and the latest message of each scene channel, so that every file opens with the
    /// map, the segments and the grasps visible.
    pub fn current_state(&mut self, now_ns: u64) -> Vec<FoxMessage> {
        let mut out = Vec::new();
        for (&channel, m) in &mut self.maps {
            if m.dirty || m.last_cloud_ns.is_some() {
                out.extend(m.cloud(channel, now_ns));
            }
        }
        let schema = schema_of::<SceneUpdate>(&SCENE_UPDATE);
        for (&(channel, suffix), (data, publish)) in &self.scenes {
            out.push(FoxMessage {
                suffix,
                schema,
                data: data.clone(),
                channel: Some(channel),
                publish_time_ns: Some(*publish),
            });
        }
        out
    }

    fn map_batch(
        &mut self,
        channel: usize,
        log_time_ns: u64,
        b: &VoxelBlockBatch,
    ) -> Option<FoxMessage> {
        let interval = self.map_cloud_interval_ns?;
        if !(b.voxel_size_m.is_finite() && b.voxel_size_m > 0.0) {
            tracing::debug!(
                voxel_size_m = b.voxel_size_m,
                "map batch without a voxel size ignored"
            );
            return None;
        }
        let m = self.maps.entry(channel).or_default();
        m.apply(b);
        if m.due(log_time_ns, interval) {
            m.cloud(channel, log_time_ns)
        } else {
            None
        }
    }

    fn scene(
        &mut self,
        channel: usize,
        suffix: &'static str,
        publish_ns: u64,
        update: &SceneUpdate,
        keep: bool,
    ) -> Option<FoxMessage> {
        let mut m = encode(suffix, schema_of::<SceneUpdate>(&SCENE_UPDATE), update)?;
        m.channel = Some(channel);
        if keep {
            self.scenes
                .insert((channel, suffix), (m.data.clone(), publish_ns));
        } else {
            self.scenes.remove(&(channel, suffix));
        }
        Some(m)
    }

    fn segments(&mut self, channel: usize, t: &SegmentTable) -> Option<FoxMessage> {
        let stamp = timestamp(&t.header);
        let frame = frame_of(&t.header);
        let entities = t
            .entries()
            .iter()
            .map(|s| {
                let rgba = label_color(s.id);
                let lo = s.bbox_min_m.map(f64::from);
                let hi = s.bbox_max_m.map(f64::from);
                let centre = [0, 1, 2].map(|i| 0.5 * (lo[i] + hi[i]));
                let size = [0, 1, 2].map(|i| (hi[i] - lo[i]).max(0.001));
                SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: frame.clone(),
                    id: format!("segment/{}", s.id),
                    metadata: vec![
                        key_value("id", s.id),
                        key_value("voxel_count", s.voxel_count),
                        key_value("mean_confidence", s.mean_confidence),
                    ],
                    cubes: vec![CubePrimitive {
                        pose: Some(fox_pose(centre)),
                        size: Some(Vector3 {
                            x: size[0],
                            y: size[1],
                            z: size[2],
                        }),
                        color: Some(color(rgba, 0.3)),
                    }],
                    texts: vec![TextPrimitive {
                        pose: Some(fox_pose(s.centroid_m.map(f64::from))),
                        billboard: true,
                        font_size: 14.0,
                        scale_invariant: true,
                        color: Some(color(rgba, 1.0)),
                        text: format!("{} ({} voxels)", s.id, s.voxel_count),
                    }],
                    ..Default::default()
                }
            })
            .collect();
        let update = SceneUpdate {
            deletions: vec![delete_all(stamp)],
            entities,
        };
        self.scene(channel, "scene", t.header.stamp_ns, &update, true)
    }

    /// Where grasp glyphs are drawn: `world` (with the transform) when the candidates' frame
    /// is the robot model's root link, else the frame the message names.
    fn grasp_frame(&self, h: &Header) -> (String, Option<nalgebra::Isometry3<f64>>) {
        let frame = h.frame_id.as_str();
        match &self.robot {
            Some(robot) if frame.is_empty() || frame == robot.root_link() => {
                (WORLD_FRAME.to_string(), Some(self.world_from_root))
            }
            _ => (frame_of(h), None),
        }
    }

    fn grasps(&mut self, channel: usize, c: &GraspCandidates) -> Option<FoxMessage> {
        let stamp = timestamp(&c.header);
        let (frame, to_world) = self.grasp_frame(&c.header);
        let entities = c
            .ranked()
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let best = i == 0;
                let points = gripper_glyph(g, to_world.as_ref());
                let lines = if best {
                    glyph_lines(&points, BEST_GREEN, 1.0, 0.004)
                } else {
                    glyph_lines(&points, OTHER_GREY, 0.45, 0.002)
                };
                SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: frame.clone(),
                    id: format!("grasp/{i}"),
                    metadata: vec![
                        key_value("segment", c.segment_id),
                        key_value("rank", g.rank),
                        key_value("q_grasp", g.q_grasp),
                        key_value("width_m", g.width_m),
                    ],
                    lines: vec![lines],
                    ..Default::default()
                }
            })
            .collect();
        // Kept for the `chosen` channel (superseded answers for older selections included:
        // the procedure names the segment).
        if self.candidates.len() >= KEPT_CANDIDATE_SETS
            && !self.candidates.contains_key(&c.segment_id)
        {
            let oldest = self
                .candidates
                .iter()
                .min_by_key(|(_, v)| v.header.stamp_ns)
                .map(|(k, _)| *k);
            if let Some(k) = oldest {
                self.candidates.remove(&k);
            }
        }
        self.candidates.insert(
            c.segment_id,
            Candidates {
                channel,
                header: c.header,
                ranked: c.ranked().to_vec(),
            },
        );
        let update = SceneUpdate {
            deletions: vec![delete_all(stamp)],
            entities,
        };
        self.scene(channel, "scene", c.header.stamp_ns, &update, true)
    }

    fn procedure(&mut self, p: &ProcedureState) -> Option<FoxMessage> {
        let executing = matches!(
            p.phase(),
            Ok(ProcedurePhase::Executing | ProcedurePhase::Done)
        );
        let candidates = self
            .candidates
            .get(&p.selected_segment)
            .filter(|_| executing);
        let grasp = candidates.and_then(|c| c.ranked.get(p.executing_rank as usize));
        let now = match (candidates, grasp) {
            (Some(c), Some(_)) => Some(Chosen {
                channel: c.channel,
                segment: p.selected_segment,
                rank: p.executing_rank,
                candidates_sequence: c.header.sequence,
                candidates_stamp_ns: c.header.stamp_ns,
            }),
            _ => None,
        };
        if now == self.chosen {
            return None;
        }
        let before = std::mem::replace(&mut self.chosen, now);
        let stamp = timestamp(&p.header);
        let (Some(c), Some(g), Some(chosen)) = (candidates, grasp, now) else {
            // Nothing chosen any more (aborted, reset, a new selection): clear the channel.
            let update = SceneUpdate {
                deletions: vec![delete_all(stamp)],
                entities: Vec::new(),
            };
            return self.scene(before?.channel, "chosen", p.header.stamp_ns, &update, false);
        };
        let (frame, to_world) = self.grasp_frame(&c.header);
        let points = gripper_glyph(g, to_world.as_ref());
        // The tool centre point: the middle of the four finger ends.
        let tcp = [0, 1, 2].map(|k| points[..4].iter().map(|p| p[k]).sum::<f64>() / 4.0);
        let phase = p.phase().map(|p| p.name()).unwrap_or("?");
        let entity = SceneEntity {
            timestamp: Some(stamp),
            frame_id: frame,
            id: "chosen".into(),
            metadata: vec![
                key_value("segment", chosen.segment),
                key_value("rank", chosen.rank),
                key_value("phase", phase),
                key_value("q_grasp", g.q_grasp),
                key_value("width_m", g.width_m),
            ],
            lines: vec![glyph_lines(&points, CHOSEN_ORANGE, 1.0, 0.008)],
            spheres: vec![SpherePrimitive {
                pose: Some(fox_pose(tcp)),
                size: Some(Vector3 {
                    x: 0.015,
                    y: 0.015,
                    z: 0.015,
                }),
                color: Some(color(CHOSEN_ORANGE, 1.0)),
            }],
            texts: vec![TextPrimitive {
                pose: Some(fox_pose(points[7])),
                billboard: true,
                font_size: 16.0,
                scale_invariant: true,
                color: Some(color(CHOSEN_ORANGE, 1.0)),
                text: format!(
                    "chosen: rank {} of segment {} ({phase})",
                    chosen.rank, chosen.segment
                ),
            }],
            ..Default::default()
        };
        let update = SceneUpdate {
            deletions: vec![delete_all(stamp)],
            entities: vec![entity],
        };
        self.scene(chosen.channel, "chosen", p.header.stamp_ns, &update, true)
    }

    /// A reset forgets the map: fusion empties it and then only sends the blocks that frames
    /// after the reset change, so the recorder drops every block older than the command and
    /// clears the segment and grasp scenes (new ones follow with the next frames).
    fn command(&mut self, c: &OperatorCommand) -> Vec<FoxMessage> {
        if c.kind() != Ok(OperatorCommandKind::Reset) {
            return Vec::new();
        }
        let t = c.header.stamp_ns;
        for m in self.maps.values_mut() {
            let before = m.blocks.len();
            m.blocks.retain(|_, b| b.stamp_ns >= t);
            m.dirty |= m.blocks.len() != before;
        }
        self.candidates.clear();
        let stamp = timestamp(&c.header);
        let cleared: Vec<_> = std::mem::take(&mut self.scenes).into_keys().collect();
        let schema = schema_of::<SceneUpdate>(&SCENE_UPDATE);
        cleared
            .into_iter()
            .filter_map(|(channel, suffix)| {
                let update = SceneUpdate {
                    deletions: vec![delete_all(stamp)],
                    entities: Vec::new(),
                };
                let mut m = encode(suffix, schema, &update)?;
                m.channel = Some(channel);
                Some(m)
            })
            .collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::messages::{PointCloud, SceneUpdate};
    use shared_types::{FrameId, ProcedurePhase, SegmentInfo, Voxel};

    const VS: f32 = 0.005;
    const MS: u64 = 1_000_000;

    fn block(index: [i32; 3], voxel: impl Fn(usize, usize, usize) -> Option<Voxel>) -> VoxelBlock {
        let mut b: VoxelBlock = bytemuck::Zeroable::zeroed();
        b.block_index = index;
        for (i, v) in b.voxels.iter_mut().enumerate() {
            if let Some(x) = voxel(i % 8, i / 8 % 8, i / 64) {
                *v = x;
            }
        }
        b
    }

    fn voxel(tsdf_m: f32, weight: f32, label: u32) -> Option<Voxel> {
        Some(Voxel {
            tsdf_m,
            weight,
            label,
            confidence: 1.0,
        })
    }

    /// 64 voxels on the zero crossing (label 5), 64 within half a voxel (label 6), and some
    /// that are not surface: beyond half a voxel, unobserved, NaN.
    fn block_a() -> VoxelBlock {
        block([0, 0, 0], |_, _, z| match z {
            3 => voxel(0.0, 2.0, 5),
            4 => voxel(0.45 * VS, 1.0, 6),
            5 => voxel(0.6 * VS, 3.0, 6),
            2 => voxel(0.0, 0.0, 5),
            1 => voxel(f32::NAN, 1.0, 5),
            _ => voxel(0.02, 1.0, 0),
        })
    }

    /// 10 surface voxels behind the surface, unlabelled.
    fn block_b() -> VoxelBlock {
        block([-1, 2, 0], |x, y, z| {
            (y == 0 && z == 7 && x < 8 || y == 1 && z == 7 && x < 2).then_some(Voxel {
                tsdf_m: -0.2 * VS,
                weight: 1.0,
                label: 0,
                confidence: 0.0,
            })
        })
    }

    fn batch(stamp_ns: u64, index: u32, count: u32, blocks: &[VoxelBlock]) -> Box<VoxelBlockBatch> {
        let mut b: Box<VoxelBlockBatch> = bytemuck::zeroed_box();
        b.header.stamp_ns = stamp_ns;
        b.header.frame_id = FrameId::new("world").unwrap();
        b.voxel_size_m = VS;
        b.truncation_m = 4.0 * VS;
        b.batch_index = index;
        b.batch_count = count;
        b.block_count = blocks.len() as u32;
        b.blocks[..blocks.len()].copy_from_slice(blocks);
        b
    }

    fn cloud(m: &FoxMessage) -> PointCloud {
        assert_eq!(m.suffix, "points");
        assert_eq!(m.schema.name, "foxglove.PointCloud");
        prost::Message::decode(&m.data[..]).unwrap()
    }

    fn scene(m: &FoxMessage) -> SceneUpdate {
        assert_eq!(m.schema.name, "foxglove.SceneUpdate");
        prost::Message::decode(&m.data[..]).unwrap()
    }

    /// (x, y, z, label, rgba) of every point.
    fn points(c: &PointCloud) -> Vec<([f32; 3], u32, [u8; 4])> {
        assert_eq!(c.point_stride as usize, MAP_POINT_STRIDE);
        assert_eq!(c.data.len() % MAP_POINT_STRIDE, 0);
        let names: Vec<_> = c
            .fields
            .iter()
            .map(|f| (f.name.as_str(), f.offset))
            .collect();
        assert_eq!(
            names,
            [
                ("x", 0),
                ("y", 4),
                ("z", 8),
                ("label", 12),
                ("red", 16),
                ("green", 17),
                ("blue", 18),
                ("alpha", 19)
            ]
        );
        c.data
            .chunks_exact(MAP_POINT_STRIDE)
            .map(|p| {
                let f = |o: usize| f32::from_le_bytes(p[o..o + 4].try_into().unwrap());
                (
                    [f(0), f(4), f(8)],
                    u32::from_le_bytes(p[12..16].try_into().unwrap()),
                    p[16..20].try_into().unwrap(),
                )
            })
            .collect()
    }

    fn every_frame() -> Deriver {
        Deriver::default().with_map_cloud_hz(f64::INFINITY)
    }

    #[test]
    fn the_map_cloud_holds_every_surface_voxel_of_the_accumulated_blocks() {
        let mut d = every_frame();
        let out = d.derive(3, 0, &*batch(10, 0, 1, &[block_a(), block_b()]));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].channel, Some(3));
        assert_eq!(out[0].publish_time_ns, Some(10));
        let c = cloud(&out[0]);
        assert_eq!(c.frame_id, "world");
        let pts = points(&c);
        assert_eq!(pts.len(), 64 + 64 + 10);
        assert_eq!(pts.iter().filter(|p| p.1 == 5).count(), 64);
        assert_eq!(pts.iter().filter(|p| p.1 == 6).count(), 64);
        // Voxel centres in the world: block (-1, 2, 0), voxel (1, 1, 7).
        let want = [(-8.0 + 1.5) * VS, (16.0 + 1.5) * VS, 7.5 * VS];
        assert!(
            pts.iter()
                .any(|(p, l, _)| *l == 0 && (0..3).all(|k| (p[k] - want[k]).abs() < 1e-6)),
            "{want:?}"
        );
        for (p, l, rgba) in &pts {
            assert_eq!(*rgba, label_color(*l));
            if *l == 5 {
                assert!((p[2] - 3.5 * VS).abs() < 1e-6);
            }
        }
        // A newer version of block a replaces it: one surface layer left.
        let a2 = block([0, 0, 0], |_, _, z| {
            (z == 6).then(|| voxel(0.0, 1.0, 9)).flatten()
        });
        let out = d.derive(3, 1, &*batch(20, 0, 1, &[a2]));
        let pts = points(&cloud(&out[0]));
        assert_eq!(pts.len(), 64 + 10);
        assert_eq!(pts.iter().filter(|p| p.1 == 9).count(), 64);
        // A block with no surface left drops out; another block is added beside.
        let empty = block([0, 0, 0], |_, _, _| voxel(0.02, 1.0, 0));
        let far = block([5, 5, 5], |x, y, z| {
            (x == y && y == z).then(|| voxel(0.0, 1.0, 2)).flatten()
        });
        let out = d.derive(3, 2, &*batch(30, 0, 1, &[empty, far]));
        assert_eq!(points(&cloud(&out[0])).len(), 10 + 8);
        // Another map topic is its own map.
        let out = d.derive(4, 3, &*batch(30, 0, 1, &[block_b()]));
        assert_eq!(out[0].channel, Some(4));
        assert_eq!(points(&cloud(&out[0])).len(), 10);
    }

    #[test]
    fn label_colours_are_stable_distinct_and_grey_for_no_label() {
        assert_eq!(label_color(0), [128, 128, 128, 255]);
        assert_eq!(label_color(7), label_color(7));
        // Pinned: a recording made today colours a segment as one made later does.
        assert_eq!(label_color(1), [73, 122, 242, 255]);
        let colours: std::collections::HashSet<_> = (1..=32).map(label_color).collect();
        assert_eq!(colours.len(), 32);
        for l in 1..=1000 {
            let c = label_color(l);
            assert_eq!(c[3], 255);
            assert_ne!(c, label_color(0));
        }
    }

    #[test]
    fn map_clouds_are_throttled_by_log_time_and_the_last_change_is_not_lost() {
        let mut d = Deriver::default().with_map_cloud_hz(2.0);
        let mut clouds = Vec::new();
        for i in 0..=20u64 {
            let out = d.derive(0, i * 100 * MS, &*batch(i, 0, 1, &[block_a()]));
            assert!(out.len() <= 1);
            if !out.is_empty() {
                clouds.push(i * 100);
            }
            assert!(d.tick(i * 100 * MS + 1).is_empty(), "held back until due");
        }
        assert_eq!(clouds, [0, 500, 1000, 1500, 2000]);
        // Nothing changed: no cloud on the tick, none at the end.
        assert!(d.tick(3000 * MS).is_empty());
        // A change the throttle holds back comes with the first tick that is due.
        assert!(
            d.derive(0, 2100 * MS, &*batch(21, 0, 1, &[block_b()]))
                .is_empty()
        );
        assert!(d.tick(2300 * MS).is_empty());
        let late = d.tick(2600 * MS);
        assert_eq!(late.len(), 1);
        assert_eq!(points(&cloud(&late[0])).len(), 128 + 10);
        assert!(d.tick(5000 * MS).is_empty());
        assert!(
            d.finish(5000 * MS).is_empty(),
            "nothing new since the last cloud"
        );
        // A frame in several batches: no cloud between them.
        assert!(
            d.derive(0, 6000 * MS, &*batch(60, 0, 2, &[block_a()]))
                .is_empty()
        );
        assert!(d.tick(6000 * MS).is_empty());
        assert_eq!(
            d.derive(0, 6001 * MS, &*batch(60, 1, 2, &[block_b()]))
                .len(),
            1
        );
        // The last change before the end always comes out.
        assert!(
            d.derive(0, 6100 * MS, &*batch(61, 0, 1, &[block_a()]))
                .is_empty()
        );
        let last = d.finish(6101 * MS);
        assert_eq!(last.len(), 1);
        assert_eq!(last[0].publish_time_ns, Some(61));
        // 0 disables the cloud altogether.
        let mut off = Deriver::default().with_map_cloud_hz(0.0);
        assert!(off.derive(0, 0, &*batch(1, 0, 1, &[block_a()])).is_empty());
        assert!(off.tick(10_000 * MS).is_empty() && off.finish(10_000 * MS).is_empty());
    }

    #[test]
    fn a_reset_forgets_the_blocks_before_it_and_clears_the_scenes() {
        let mut d = every_frame();
        d.derive(0, 0, &*batch(100, 0, 1, &[block_a()]));
        d.derive(0, 1, &*batch(200, 0, 1, &[block_b()]));
        d.derive(1, 2, &*segment_table(150, &[segment(5)]));
        let mut reset: OperatorCommand = bytemuck::Zeroable::zeroed();
        reset.header.stamp_ns = 150;
        reset.kind = OperatorCommandKind::Reset as u32;
        let cleared = d.derive(2, 3, &reset);
        assert_eq!(cleared.len(), 1, "the segment scene is cleared");
        assert_eq!(cleared[0].channel, Some(1));
        let s = scene(&cleared[0]);
        assert_eq!(s.deletions.len(), 1);
        assert!(s.entities.is_empty());
        let out = d.tick(10);
        assert_eq!(
            points(&cloud(&out[0])).len(),
            10,
            "only the block after the reset"
        );
        // Other commands change nothing.
        let mut select = reset;
        select.kind = OperatorCommandKind::SelectSegment as u32;
        assert!(d.derive(2, 4, &select).is_empty());
        assert!(d.tick(20).is_empty());
    }

    fn segment(id: u32) -> SegmentInfo {
        let o = id as f32 * 0.1;
        SegmentInfo {
            id,
            voxel_count: 100 + id,
            bbox_min_m: [o, 0.0, 0.0],
            bbox_max_m: [o + 0.04, 0.02, 0.06],
            centroid_m: [o + 0.02, 0.01, 0.03],
            mean_confidence: 3.0,
        }
    }

    fn segment_table(stamp_ns: u64, segments: &[SegmentInfo]) -> Box<SegmentTable> {
        let mut t: Box<SegmentTable> = bytemuck::zeroed_box();
        t.header.stamp_ns = stamp_ns;
        t.header.frame_id = FrameId::new("world").unwrap();
        t.segment_count = segments.len() as u32;
        t.total_segments = segments.len() as u32;
        t.segments[..segments.len()].copy_from_slice(segments);
        t
    }

    #[test]
    fn the_segment_scene_deletes_everything_then_draws_a_box_and_a_text_per_segment() {
        let mut d = Deriver::default();
        let segs = [segment(3), segment(4), segment(11)];
        let out = d.derive(7, 0, &*segment_table(5, &segs));
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].suffix, out[0].channel), ("scene", Some(7)));
        let s = scene(&out[0]);
        assert_eq!(s.deletions.len(), 1);
        assert_eq!(
            s.deletions[0].r#type,
            scene_entity_deletion::Type::All as i32
        );
        assert_eq!(s.entities.len(), 3);
        for (e, info) in s.entities.iter().zip(&segs) {
            assert_eq!(e.id, format!("segment/{}", info.id));
            assert_eq!(e.frame_id, "world");
            assert_eq!((e.cubes.len(), e.texts.len()), (1, 1));
            let cube = &e.cubes[0];
            let p = cube.pose.unwrap().position.unwrap();
            assert!((p.x - f64::from(info.bbox_min_m[0] + 0.02)).abs() < 1e-6);
            assert!((cube.size.unwrap().z - 0.06).abs() < 1e-6);
            let c = cube.color.unwrap();
            let want = label_color(info.id);
            assert!((c.r * 255.0 - f64::from(want[0])).abs() < 1e-9);
            assert!((c.g * 255.0 - f64::from(want[1])).abs() < 1e-9);
            assert!(c.a > 0.0 && c.a < 1.0, "translucent");
            let t = &e.texts[0];
            assert_eq!(t.text, format!("{} ({} voxels)", info.id, info.voxel_count));
            let at = t.pose.unwrap().position.unwrap();
            assert!((at.z - f64::from(info.centroid_m[2])).abs() < 1e-6);
        }
        let out = d.derive(7, 1, &*segment_table(6, &[]));
        let s = scene(&out[0]);
        assert_eq!((s.deletions.len(), s.entities.len()), (1, 0));
    }

    fn candidate(rank: u32, x: f64) -> GraspCandidate {
        GraspCandidate {
            base_from_grasp: Pose {
                translation_m: [x, 0.0, 0.2],
                rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
            approach: [0.0, 0.0, 1.0],
            closing: [0.0, 1.0, 0.0],
            width_m: 0.04,
            q_grasp: 1.0 - 0.1 * f64::from(rank),
            rank,
            ..Default::default()
        }
    }

    fn candidates(segment: u32, sequence: u64, n: u32) -> Box<GraspCandidates> {
        let mut c: Box<GraspCandidates> = bytemuck::zeroed_box();
        c.header.sequence = sequence;
        c.header.stamp_ns = 1000 + sequence;
        c.header.frame_id = FrameId::new("base_link").unwrap();
        c.segment_id = segment;
        c.candidate_count = n;
        for i in 0..n {
            c.candidates[i as usize] = candidate(i, 0.5 + 0.1 * f64::from(i));
        }
        c
    }

    fn state(phase: ProcedurePhase, segment: u32, rank: u32, stamp_ns: u64) -> ProcedureState {
        ProcedureState {
            phase: phase as u32,
            selected_segment: segment,
            executing_rank: rank,
            header: Header {
                stamp_ns,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn line_points(e: &SceneEntity) -> Vec<[f64; 3]> {
        assert_eq!(e.lines.len(), 1);
        e.lines[0].points.iter().map(|p| [p.x, p.y, p.z]).collect()
    }

    #[test]
    fn grasp_glyphs_follow_the_hand_frame_best_green_others_faded() {
        let g = candidate(0, 0.5);
        let pts = gripper_glyph(&g, None);
        assert_eq!(pts.len(), 8, "two fingers, the palm, the approach line");
        let near = |a: [f64; 3], b: [f64; 3]| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-12);
        // Fingers at ±width/2 along closing (y), 5 cm along approach (z) around the TCP.
        assert!(near(pts[0], [0.5, 0.02, 0.175]) && near(pts[1], [0.5, 0.02, 0.225]));
        assert!(near(pts[2], [0.5, -0.02, 0.175]) && near(pts[3], [0.5, -0.02, 0.225]));
        // The approach line goes back from the palm, against the approach direction.
        assert!(near(pts[6], [0.5, 0.0, 0.175]) && near(pts[7], [0.5, 0.0, 0.115]));
        // Without approach/closing vectors, the pose's rotation gives them (z, y).
        let mut r = g;
        r.approach = [0.0; 3];
        r.closing = [0.0; 3];
        // 90 degrees about x: z -> -y, y -> z.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        r.base_from_grasp.rotation_xyzw = [h, 0.0, 0.0, h];
        let pts = gripper_glyph(&r, None);
        assert!(near(pts[0], [0.5, 0.025, 0.22]), "{:?}", pts[0]);
        // Into the world by the robot's placement.
        let iso = nalgebra::Isometry3::translation(1.0, 2.0, 3.0);
        assert!(near(gripper_glyph(&g, Some(&iso))[0], [1.5, 2.02, 3.175]));

        let mut d = Deriver::default();
        let out = d.derive(2, 0, &*candidates(4, 1, 3));
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].suffix, out[0].channel), ("scene", Some(2)));
        let s = scene(&out[0]);
        assert_eq!(
            s.deletions.iter().map(|x| x.r#type).collect::<Vec<_>>(),
            [scene_entity_deletion::Type::All as i32]
        );
        assert_eq!(s.entities.len(), 3);
        for (i, e) in s.entities.iter().enumerate() {
            assert_eq!(
                e.frame_id, "base_link",
                "no robot model: the message's frame"
            );
            assert_eq!(
                line_points(e),
                gripper_glyph(&candidate(i as u32, 0.5 + 0.1 * i as f64), None)
            );
            let c = e.lines[0].color.unwrap();
            if i == 0 {
                assert_eq!((c.r, c.g, c.b, c.a), (0.2, 221.0 / 255.0, 0.4, 1.0));
            } else {
                assert!(c.a < 0.5 && c.g < 0.7, "faded: {c:?}");
            }
        }
        let none = d.derive(2, 1, &*candidates(4, 2, 0));
        let s = scene(&none[0]);
        assert_eq!((s.deletions.len(), s.entities.len()), (1, 0));
    }

    #[test]
    fn the_chosen_grasp_is_the_executed_rank_of_the_selected_segment_once_per_change() {
        let mut d = Deriver::default();
        let mut other = candidates(9, 1, 2);
        other.candidates[1].base_from_grasp.translation_m[1] = 0.3;
        d.derive(2, 0, &*other);
        d.derive(2, 0, &*candidates(4, 2, 3));
        let mut chosen = Vec::new();
        fn feed_into(chosen: &mut Vec<SceneUpdate>, d: &mut Deriver, p: ProcedureState) {
            let out = d.derive(5, p.header.stamp_ns, &p);
            assert!(out.len() <= 1);
            for m in &out {
                assert_eq!(
                    (m.suffix, m.channel),
                    ("chosen", Some(2)),
                    "under the candidates' topic"
                );
            }
            chosen.extend(out.iter().map(scene));
        }
        macro_rules! feed {
            ($d:expr, $p:expr) => {
                feed_into(&mut chosen, $d, $p)
            };
        }
        use ProcedurePhase::*;
        for t in 0..3 {
            feed!(&mut d, state(CandidatesReady, 4, 0, t));
        }
        assert!(chosen.is_empty(), "nothing chosen before execution");
        // Executing rank 1, re-published every second and on change, then done.
        for t in 3..6 {
            feed!(&mut d, state(Executing, 4, 1, t));
        }
        feed!(&mut d, state(Done, 4, 1, 6));
        assert_eq!(chosen.len(), 1, "once per change");
        let e = &chosen[0].entities;
        assert_eq!(chosen[0].deletions.len(), 1);
        assert_eq!(e.len(), 1);
        assert_eq!(line_points(&e[0]), gripper_glyph(&candidate(1, 0.6), None));
        assert!(
            e[0].lines[0].thickness > 0.004,
            "highlighted: thicker than the best"
        );
        assert_eq!((e[0].spheres.len(), e[0].texts.len()), (1, 1));
        assert!(e[0].texts[0].text.contains("rank 1"));
        // A refused plan falls back to rank 2: a new chosen grasp.
        feed!(&mut d, state(Executing, 4, 2, 7));
        assert_eq!(chosen.len(), 2);
        assert_eq!(
            line_points(&chosen[1].entities[0]),
            gripper_glyph(&candidate(2, 0.7), None)
        );
        // Another segment's candidates are never taken for the selected one.
        feed!(&mut d, state(Executing, 9, 1, 8));
        assert_eq!(
            line_points(&chosen[2].entities[0]),
            gripper_glyph(&other.candidates[1], None)
        );
        // Back to idle: the channel is cleared once.
        feed!(&mut d, state(Idle, 0, 0, 9));
        feed!(&mut d, state(Idle, 0, 0, 10));
        assert_eq!(chosen.len(), 4);
        assert_eq!(
            (chosen[3].deletions.len(), chosen[3].entities.len()),
            (1, 0)
        );
        // A rank the candidates do not have, or a segment without candidates: nothing.
        feed!(&mut d, state(Executing, 4, 3, 11));
        feed!(&mut d, state(Executing, 5, 0, 12));
        assert_eq!(chosen.len(), 4);
    }

    #[test]
    fn a_new_file_gets_the_current_map_and_scenes() {
        let mut d = every_frame();
        assert!(d.current_state(0).is_empty());
        d.derive(0, 0, &*batch(1, 0, 1, &[block_a()]));
        d.derive(1, 0, &*segment_table(1, &[segment(5)]));
        d.derive(2, 0, &*candidates(5, 1, 2));
        d.derive(3, 0, &state(ProcedurePhase::Executing, 5, 0, 2));
        let out = d.current_state(10);
        let kinds: Vec<_> = out.iter().map(|m| (m.channel, m.suffix)).collect();
        assert_eq!(
            kinds,
            [
                (Some(0), "points"),
                (Some(1), "scene"),
                (Some(2), "chosen"),
                (Some(2), "scene")
            ]
        );
        assert_eq!(points(&cloud(&out[0])).len(), 128);
        assert_eq!(scene(&out[3]).entities.len(), 2);
    }
}
