//! The HTTP/WebSocket API's messages: JSON commands and replies, the status document, and the
//! binary encodings of depth images and meshes sent to the browser.
//!
//! | method | path | body | answer |
//! | --- | --- | --- | --- |
//! | `GET` | `/api/status` | — | [`StatusReport`] JSON |
//! | `POST` | `/api/command` | [`CommandRequest`] JSON | [`CommandReply`] JSON: 200 accepted, 409 refused, 400 malformed |
//! | `GET` | `/api/mesh?segment=N` | — | [`encode_mesh`] binary (segment 0: the area of interest) |
//! | `GET` | `/api/ws` | WebSocket upgrade | text frames `{"type":"status",...}`, binary frames [`encode_depth`] |
//!
//! Commands (`"command"` selects the variant; unknown keys are errors):
//!
//! ```json
//! {"command": "aoi", "center": [0.6, 0.0, 0.05], "radius": 0.15}
//! {"command": "select", "segment": 7}
//! {"command": "execute", "rank": 0}
//! {"command": "abort"}
//! {"command": "reset"}
//! ```

use serde::{Deserialize, Serialize};
use shared_types::map_service::MeshTriangle;

use crate::procedure::{AreaOfInterest, Command, Phase, ProcedureSnapshot};

/// Largest accepted command body, bytes.
pub const MAX_COMMAND_BYTES: usize = 4096;

/// A command as sent to `POST /api/command`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case", deny_unknown_fields)]
pub enum CommandRequest {
    /// Place the area of interest and explore it.
    Aoi {
        /// Centre, world frame, metres.
        center: [f64; 3],
        /// Radius, metres (default: `[aoi] default_radius_m`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        radius: Option<f64>,
    },
    /// Select a segment.
    Select {
        /// Map segment id.
        segment: u32,
    },
    /// Execute a ranked candidate (default the best, rank 0).
    Execute {
        /// Rank, 0 = best.
        #[serde(default)]
        rank: u32,
    },
    /// Stop the arm.
    Abort,
    /// Forget map, area and selection.
    Reset,
}

impl CommandRequest {
    /// The procedure command; `default_radius_m` fills a missing radius.
    pub fn to_command(&self, default_radius_m: f64) -> Command {
        match *self {
            CommandRequest::Aoi { center, radius } => Command::SetAreaOfInterest(AreaOfInterest {
                center_m: center,
                radius_m: radius.unwrap_or(default_radius_m),
            }),
            CommandRequest::Select { segment } => Command::Select {
                segment_id: segment,
            },
            CommandRequest::Execute { rank } => Command::Execute { rank },
            CommandRequest::Abort => Command::Abort,
            CommandRequest::Reset => Command::Reset,
        }
    }
}

/// A request body that is not a valid command.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ApiError {
    /// The body is larger than [`MAX_COMMAND_BYTES`].
    #[error("the request body has {0} bytes, more than the {MAX_COMMAND_BYTES} allowed")]
    TooLarge(usize),
    /// The body is empty.
    #[error(
        "the request body is empty: expected a JSON command such as {{\"command\": \"abort\"}}"
    )]
    Empty,
    /// Not JSON, or not a command.
    #[error("invalid command: {0}")]
    Invalid(String),
}

/// Parses a command body; errors say what was wrong and where.
pub fn parse_command(body: &[u8]) -> Result<CommandRequest, ApiError> {
    if body.len() > MAX_COMMAND_BYTES {
        return Err(ApiError::TooLarge(body.len()));
    }
    if body.iter().all(u8::is_ascii_whitespace) {
        return Err(ApiError::Empty);
    }
    let req: CommandRequest = serde_json::from_slice(body).map_err(|e| {
        let msg = e.to_string();
        let msg = if msg.contains("unknown variant") {
            format!("{msg} (commands: aoi, select, execute, abort, reset)")
        } else {
            msg
        };
        ApiError::Invalid(msg)
    })?;
    if let CommandRequest::Aoi { center, radius } = &req
        && (center.iter().any(|v| !v.is_finite()) || radius.is_some_and(|r| !r.is_finite()))
    {
        return Err(ApiError::Invalid("aoi: numbers must be finite".into()));
    }
    Ok(req)
}

/// The answer to a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandReply {
    /// Whether the procedure accepted it.
    pub accepted: bool,
    /// The id given to the command (the `command_id` of the published `OperatorCommand`).
    pub command_id: u64,
    /// The phase after the command.
    pub phase: Phase,
    /// What happened, or why it was refused.
    pub message: String,
}

/// An error answer (`{"error": "..."}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// What was wrong.
    pub error: String,
}

/// One segment of the map, for the UI.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentJson {
    /// Map label.
    pub id: u32,
    /// Surface voxels.
    pub voxels: u32,
    /// Box minimum, world, m.
    pub bbox_min: [f32; 3],
    /// Box maximum, world, m.
    pub bbox_max: [f32; 3],
    /// Centroid, world, m.
    pub centroid: [f32; 3],
    /// Mean label confidence.
    pub confidence: f32,
}

/// One ranked grasp, for the UI's gripper glyph.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraspJson {
    /// Rank, 0 = best.
    pub rank: u32,
    /// TCP position at the grasp, world frame (converted from the candidate's base frame), m.
    pub position: [f64; 3],
    /// TCP orientation at the grasp, quaternion x, y, z, w.
    pub orientation: [f64; 4],
    /// Approach direction, unit, world frame.
    pub approach: [f64; 3],
    /// Closing direction, unit, world frame.
    pub closing: [f64; 3],
    /// Finger opening, m.
    pub width: f64,
    /// Ranking score.
    pub score: f64,
}

/// The candidates for one segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidatesJson {
    /// The segment.
    pub segment: u32,
    /// Antipodal candidates before validation.
    pub sampled: u32,
    /// Dropped for IK, collision, limits.
    pub rejected: [u32; 3],
    /// Ranked valid grasps.
    pub grasps: Vec<GraspJson>,
}

/// One process's health.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HealthJson {
    /// Process name.
    pub name: String,
    /// `starting`, `running`, `degraded`, `faulted`, `stopping`, or `silent` (no heartbeat
    /// for longer than a second), `unknown` (never heard of).
    pub state: String,
    /// Detail text.
    pub detail: String,
    /// Milliseconds since its last heartbeat.
    pub age_ms: Option<u64>,
    /// Errors it handled.
    pub errors: u64,
    /// Samples it lost.
    pub dropped: u64,
}

/// A link's collision primitive at its current pose, for drawing the robot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkShapeJson {
    /// Link name.
    pub link: String,
    /// `box` (size = edge lengths), `cylinder` (size = radius, length, 0; axis z), `sphere`
    /// (size = radius, 0, 0), `capsule` (radius, length, 0).
    pub shape: &'static str,
    /// See `shape`, metres.
    pub size: [f64; 3],
    /// Shape frame position, world, m.
    pub position: [f64; 3],
    /// Shape frame orientation, quaternion x, y, z, w.
    pub orientation: [f64; 4],
}

/// A planned view pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewJson {
    /// Camera position, world, m.
    pub position: [f64; 3],
    /// Camera orientation (optical frame), quaternion x, y, z, w.
    pub orientation: [f64; 4],
    /// Already visited.
    pub visited: bool,
    /// Being moved to.
    pub current: bool,
}

/// What the operator process knows, as `GET /api/status` and the WebSocket's text frames
/// return it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusReport {
    /// The procedure.
    pub procedure: ProcedureSnapshot,
    /// The map's segments (latest table).
    pub segments: Vec<SegmentJson>,
    /// Candidates of the selected segment.
    pub candidates: Option<CandidatesJson>,
    /// Every process's health.
    pub health: Vec<HealthJson>,
    /// The robot's link shapes at the latest joint state.
    pub robot: Vec<LinkShapeJson>,
    /// The exploration's view poses.
    pub views: Vec<ViewJson>,
    /// Share of the area's voxels still unknown.
    pub unknown_fraction: f64,
    /// The UI's default radius and the accepted range, m.
    pub aoi_radius: [f64; 3],
    /// Latest depth frame: width, height, stamp (0: none yet).
    pub depth: [u64; 3],
    /// In simulation, the ground truth's verdict on the last executed grasp (null: none
    /// judged since the last area, selection or reset, or no simulator).
    pub grasp_verdict: Option<GraspVerdictJson>,
}

/// See [`StatusReport::grasp_verdict`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GraspVerdictJson {
    /// The grasp held the object (`operator::truth`'s criterion).
    pub success: bool,
    /// The object the grasp was for (nearest to its TCP).
    pub object: String,
    /// What failed.
    pub failures: Vec<String>,
}

/// Depth image frame for the WebSocket: magic `DPT1`, u32 width, u32 height, f32 metres per
/// unit, u64 stamp ns, then `width * height` u16 depths (row-major); little endian. The
/// image is downsampled by the smallest integer factor that fits `max_width`.
pub fn encode_depth(
    pixels: &[u16],
    width: usize,
    height: usize,
    scale_m: f32,
    stamp_ns: u64,
    max_width: usize,
) -> Vec<u8> {
    let f = width.div_ceil(max_width.max(1)).max(1);
    let (w, h) = (width / f, height / f);
    let mut out = Vec::with_capacity(24 + 2 * w * h);
    out.extend_from_slice(b"DPT1");
    out.extend_from_slice(&(w as u32).to_le_bytes());
    out.extend_from_slice(&(h as u32).to_le_bytes());
    out.extend_from_slice(&scale_m.to_le_bytes());
    out.extend_from_slice(&stamp_ns.to_le_bytes());
    for y in 0..h {
        let row = &pixels[(y * f) * width..];
        for x in 0..w {
            out.extend_from_slice(&row[x * f].to_le_bytes());
        }
    }
    out
}

/// Mesh answer of `GET /api/mesh`: u32 triangle count `n`, u32 fusion status, u64 map
/// generation, then `9 n` f32 positions (world, m), `9 n` f32 normals, `n` u32 labels;
/// little endian (each array 4-byte aligned, so the browser reads typed arrays in place).
pub fn encode_mesh(triangles: &[MeshTriangle], status: u32, generation: u64) -> Vec<u8> {
    let n = triangles.len();
    let mut out = Vec::with_capacity(16 + n * (18 * 4 + 4));
    out.extend_from_slice(&(n as u32).to_le_bytes());
    out.extend_from_slice(&status.to_le_bytes());
    out.extend_from_slice(&generation.to_le_bytes());
    for t in triangles {
        for v in &t.positions_m {
            for c in v {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    for t in triangles {
        for v in &t.normals {
            for c in v {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    for t in triangles {
        out.extend_from_slice(&t.label.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_command() {
        assert_eq!(
            parse_command(br#"{"command":"aoi","center":[0.6,0,0.05],"radius":0.2}"#).unwrap(),
            CommandRequest::Aoi {
                center: [0.6, 0.0, 0.05],
                radius: Some(0.2)
            }
        );
        assert_eq!(
            parse_command(br#"{"command":"aoi","center":[1,2,3]}"#)
                .unwrap()
                .to_command(0.15),
            Command::SetAreaOfInterest(AreaOfInterest {
                center_m: [1.0, 2.0, 3.0],
                radius_m: 0.15
            })
        );
        assert_eq!(
            parse_command(br#"{"command":"select","segment":7}"#).unwrap(),
            CommandRequest::Select { segment: 7 }
        );
        assert_eq!(
            parse_command(br#"{"command":"execute"}"#).unwrap(),
            CommandRequest::Execute { rank: 0 }
        );
        assert_eq!(
            parse_command(br#"{"command":"execute","rank":2}"#)
                .unwrap()
                .to_command(0.1),
            Command::Execute { rank: 2 }
        );
        assert_eq!(
            parse_command(br#" {"command":"abort"} "#).unwrap(),
            CommandRequest::Abort
        );
        assert_eq!(
            parse_command(br#"{"command":"reset"}"#).unwrap(),
            CommandRequest::Reset
        );
    }

    #[test]
    fn round_trips_through_json() {
        for c in [
            CommandRequest::Aoi {
                center: [0.1, 0.2, 0.3],
                radius: None,
            },
            CommandRequest::Select { segment: 3 },
            CommandRequest::Execute { rank: 1 },
            CommandRequest::Abort,
        ] {
            let s = serde_json::to_vec(&c).unwrap();
            assert_eq!(parse_command(&s).unwrap(), c);
        }
    }

    #[test]
    fn rejects_bad_input_with_clear_errors() {
        let err = |b: &[u8]| parse_command(b).unwrap_err().to_string();
        assert!(err(b"").contains("empty"));
        assert!(err(b"  \n").contains("empty"));
        assert!(err(b"not json").contains("invalid command"));
        let e = err(br#"{"command":"fly"}"#);
        assert!(
            e.contains("unknown variant") && e.contains("commands: aoi, select"),
            "{e}"
        );
        let e = err(br#"{"segment":3}"#);
        assert!(e.contains("command"), "{e}");
        let e = err(br#"{"command":"select"}"#);
        assert!(e.contains("segment"), "{e}");
        let e = err(br#"{"command":"select","segment":-1}"#);
        assert!(e.contains("invalid value") || e.contains("-1"), "{e}");
        let e = err(br#"{"command":"select","segment":3,"extra":1}"#);
        assert!(e.contains("unknown field"), "{e}");
        let e = err(br#"{"command":"aoi","center":[1,2]}"#);
        assert!(e.contains("length 3") || e.contains("3 elements"), "{e}");
        let e = err(br#"{"command":"aoi","center":[1,2,"x"]}"#);
        assert!(e.contains("invalid type"), "{e}");
        let big = vec![b' '; MAX_COMMAND_BYTES + 1];
        assert!(matches!(parse_command(&big), Err(ApiError::TooLarge(_))));
    }

    #[test]
    fn depth_encoding_downsamples() {
        let (w, h) = (8usize, 4usize);
        let px: Vec<u16> = (0..(w * h) as u16).collect();
        let b = encode_depth(&px, w, h, 0.001, 42, 4);
        assert_eq!(&b[..4], b"DPT1");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 4);
        assert_eq!(u32::from_le_bytes(b[8..12].try_into().unwrap()), 2);
        assert_eq!(f32::from_le_bytes(b[12..16].try_into().unwrap()), 0.001);
        assert_eq!(u64::from_le_bytes(b[16..24].try_into().unwrap()), 42);
        let vals: Vec<u16> = b[24..]
            .chunks(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(vals, vec![0, 2, 4, 6, 16, 18, 20, 22]);
        // Small enough: unchanged.
        let b = encode_depth(&px, w, h, 0.001, 0, 320);
        assert_eq!(b.len(), 24 + 2 * w * h);
    }

    #[test]
    fn mesh_encoding_layout() {
        let t = MeshTriangle {
            positions_m: [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]],
            normals: [[0.0, 0.0, 1.0]; 3],
            label: 5,
            reserved: 0,
        };
        let b = encode_mesh(&[t, t], 0, 9);
        assert_eq!(b.len(), 16 + 2 * (18 * 4 + 4));
        assert_eq!(u32::from_le_bytes(b[0..4].try_into().unwrap()), 2);
        assert_eq!(u64::from_le_bytes(b[8..16].try_into().unwrap()), 9);
        assert_eq!(f32::from_le_bytes(b[16..20].try_into().unwrap()), 1.0);
        let labels = 16 + 2 * 18 * 4;
        assert_eq!(
            u32::from_le_bytes(b[labels..labels + 4].try_into().unwrap()),
            5
        );
    }
}
