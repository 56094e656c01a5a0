//! The learned grasp-quality classifier: a small LeNet-style CNN on grasp images
//! ([`crate::grasp_image`]), trained in `tools/grasp_learning` on simulated labels, run here
//! with a hand-written forward pass (no ML crate), and the quality-scoring switch between it
//! and the geometric `Q_GPD`.
//!
//! Network (`S = 16`, `C = 15`): `conv 3×3 C→c1` → ReLU → max-pool 2 → `conv 3×3 c1→c2` →
//! ReLU → max-pool 2 → flatten (`c2 × 2 × 2`, channel-major) → dense → ReLU → dense → 1 logit;
//! the score is `sigmoid(logit)`, the probability that the grasp holds. The layer widths come
//! from the model file.
//!
//! Model file: safetensors (8-byte little-endian header length, JSON header, raw
//! little-endian data) with `F32` tensors `conv1.weight [c1, C, 3, 3]`, `conv1.bias`,
//! `conv2.weight [c2, c1, 3, 3]`, `conv2.bias`, `fc1.weight [h, 4 c2]`, `fc1.bias`,
//! `fc2.weight [1, h]`, `fc2.bias`, and `__metadata__` with `format =
//! "rescue-grasp/grasp_cnn/v1"` and `volume` (the [`ImageVolume`] as JSON). The committed
//! model is embedded in the binary ([`EMBEDDED_MODEL`]); a config can name another file.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use serde::Deserialize;

use crate::candidates::Candidate;
use crate::grasp_image::{
    CHANNELS, EncodeScratch, GraspImageEncoder, HandPose, IMAGE_LEN, IMAGE_SIZE, ImageVolume,
};
use crate::hand::DetectParams;

/// The committed model (`models/grasp_cnn.safetensors`), built into the binary.
pub const EMBEDDED_MODEL: &[u8] = include_bytes!("../models/grasp_cnn.safetensors");

/// Format tag in the model file's metadata.
pub const MODEL_FORMAT: &str = "rescue-grasp/grasp_cnn/v1";

/// A model file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ClassifierError {
    /// The file could not be read.
    #[error("{}: cannot read the model: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The bytes are not a model of this format.
    #[error("{origin}: not a grasp CNN model: {message}")]
    Format {
        /// File name or "embedded model".
        origin: String,
        /// What is wrong.
        message: String,
    },
}

#[derive(Debug, Clone)]
struct Conv {
    cout: usize,
    cin: usize,
    k: usize,
    /// `[cout][cin][k][k]`.
    w: Vec<f32>,
    b: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Dense {
    out: usize,
    inp: usize,
    /// `[out][inp]`.
    w: Vec<f32>,
    b: Vec<f32>,
}

/// Buffers of one forward pass (one per thread).
#[derive(Debug, Clone, Default)]
pub struct CnnScratch {
    a: Vec<f32>,
    b: Vec<f32>,
    image: Vec<f32>,
    encode: EncodeScratch,
}

/// The grasp CNN with its weights.
#[derive(Debug, Clone)]
pub struct GraspCnn {
    conv1: Conv,
    conv2: Conv,
    fc1: Dense,
    fc2: Dense,
    volume: ImageVolume,
    metadata: HashMap<String, String>,
}

/// Valid 3-D convolution + ReLU of `x` (`[cin][h][w]`) into `out` as `[cout][oh][w]`: rows
/// keep the input's stride `w` (the last `k - 1` columns of each row are junk), so that each
/// kernel tap is one contiguous multiply-add over the whole plane (vectorised).
fn conv_relu(x: &[f32], h: usize, w: usize, c: &Conv, out: &mut Vec<f32>) -> (usize, usize) {
    let (oh, ow) = (h + 1 - c.k, w + 1 - c.k);
    let len = (oh - 1) * w + ow;
    out.clear();
    out.resize(c.cout * oh * w, 0.0);
    for co in 0..c.cout {
        let o = &mut out[co * oh * w..co * oh * w + len];
        o.fill(c.b[co]);
        for ci in 0..c.cin {
            let plane = &x[ci * h * w..(ci + 1) * h * w];
            for ky in 0..c.k {
                for kx in 0..c.k {
                    let wv = c.w[((co * c.cin + ci) * c.k + ky) * c.k + kx];
                    let src = &plane[ky * w + kx..ky * w + kx + len];
                    for (d, s) in o.iter_mut().zip(src) {
                        *d += wv * s;
                    }
                }
            }
        }
        for v in o.iter_mut() {
            *v = v.max(0.0);
        }
    }
    (oh, ow)
}

/// 2×2 max-pool (floor) of `x` (`[c][h][stride]`, valid width `w`) into compact `[c][h/2][w/2]`.
fn max_pool2(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    stride: usize,
    out: &mut Vec<f32>,
) -> (usize, usize) {
    let (oh, ow) = (h / 2, w / 2);
    out.clear();
    out.resize(c * oh * ow, 0.0);
    for ch in 0..c {
        for y in 0..oh {
            for xx in 0..ow {
                let at = |dy: usize, dx: usize| x[(ch * h + 2 * y + dy) * stride + 2 * xx + dx];
                out[(ch * oh + y) * ow + xx] = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
            }
        }
    }
    (oh, ow)
}

fn dense(x: &[f32], d: &Dense, relu: bool, out: &mut Vec<f32>) {
    out.clear();
    out.extend((0..d.out).map(|o| {
        let row = &d.w[o * d.inp..(o + 1) * d.inp];
        let v = d.b[o] + row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>();
        if relu { v.max(0.0) } else { v }
    }));
}

/// Little-endian `F32` tensors and string metadata of a safetensors file.
type Tensors = (
    HashMap<String, (Vec<usize>, Vec<f32>)>,
    HashMap<String, String>,
);

/// Parses a safetensors file (only `F32` tensors are accepted).
pub fn parse_safetensors(bytes: &[u8]) -> Result<Tensors, String> {
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
        .ok_or("shorter than the 8-byte header length")?;
    let header = bytes
        .get(8..8usize.checked_add(n).ok_or("header length overflows")?)
        .ok_or("header runs past the end")?;
    let data = &bytes[8 + n..];
    let json: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(header).map_err(|e| format!("header JSON: {e}"))?;
    let mut tensors = HashMap::new();
    let mut meta = HashMap::new();
    for (name, v) in json {
        if name == "__metadata__" {
            for (k, s) in v.as_object().ok_or("__metadata__ is not an object")? {
                meta.insert(
                    k.clone(),
                    s.as_str().ok_or("metadata values must be strings")?.into(),
                );
            }
            continue;
        }
        #[derive(Deserialize)]
        struct Info {
            dtype: String,
            shape: Vec<usize>,
            data_offsets: [usize; 2],
        }
        let info: Info = serde_json::from_value(v).map_err(|e| format!("tensor `{name}`: {e}"))?;
        if info.dtype != "F32" {
            return Err(format!("tensor `{name}` is {}, expected F32", info.dtype));
        }
        let [a, b] = info.data_offsets;
        let raw = data
            .get(a..b)
            .ok_or_else(|| format!("tensor `{name}`: data offsets out of range"))?;
        let count: usize = info.shape.iter().product();
        if raw.len() != 4 * count {
            return Err(format!(
                "tensor `{name}`: {} bytes for shape {:?}",
                raw.len(),
                info.shape
            ));
        }
        let vals = raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        tensors.insert(name, (info.shape, vals));
    }
    Ok((tensors, meta))
}

impl GraspCnn {
    /// The committed model.
    pub fn embedded() -> Result<Self, ClassifierError> {
        Self::from_bytes(EMBEDDED_MODEL, "embedded model")
    }

    /// Reads a model file.
    pub fn load(path: &Path) -> Result<Self, ClassifierError> {
        let bytes = std::fs::read(path).map_err(|source| ClassifierError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses model bytes; `origin` names them in errors.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Self, ClassifierError> {
        let err = |message: String| ClassifierError::Format {
            origin: origin.to_string(),
            message,
        };
        let (mut t, meta) = parse_safetensors(bytes).map_err(err)?;
        if meta.get("format").map(String::as_str) != Some(MODEL_FORMAT) {
            return Err(err(format!(
                "metadata `format` is {:?}, expected {MODEL_FORMAT:?}",
                meta.get("format")
            )));
        }
        let volume: ImageVolume = serde_json::from_str(
            meta.get("volume")
                .ok_or_else(|| err("metadata has no `volume`".into()))?,
        )
        .map_err(|e| err(format!("metadata `volume`: {e}")))?;
        let mut take =
            |name: &str, rank: usize| -> Result<(Vec<usize>, Vec<f32>), ClassifierError> {
                let (shape, v) = t
                    .remove(name)
                    .ok_or_else(|| err(format!("no tensor `{name}`")))?;
                if shape.len() != rank {
                    return Err(err(format!("tensor `{name}` has shape {shape:?}")));
                }
                Ok((shape, v))
            };
        let mut conv = |name: &str, cin: usize| -> Result<Conv, ClassifierError> {
            let (s, w) = take(&format!("{name}.weight"), 4)?;
            let (sb, b) = take(&format!("{name}.bias"), 1)?;
            if s[1] != cin || s[2] != s[3] || sb[0] != s[0] {
                return Err(err(format!(
                    "`{name}`: weight {s:?}, bias {sb:?}, expected {cin} input channels"
                )));
            }
            Ok(Conv {
                cout: s[0],
                cin,
                k: s[2],
                w,
                b,
            })
        };
        let conv1 = conv("conv1", CHANNELS)?;
        let conv2 = conv("conv2", conv1.cout)?;
        let s1 = (IMAGE_SIZE + 1 - conv1.k) / 2;
        let s2 = (s1 + 1)
            .checked_sub(conv2.k)
            .ok_or_else(|| err("conv2 kernel larger than its input".into()))?
            / 2;
        let flat = conv2.cout * s2 * s2;
        let mut dense = |name: &str, inp: usize| -> Result<Dense, ClassifierError> {
            let (s, w) = take(&format!("{name}.weight"), 2)?;
            let (sb, b) = take(&format!("{name}.bias"), 1)?;
            if s[1] != inp || sb[0] != s[0] {
                return Err(err(format!(
                    "`{name}`: weight {s:?}, bias {sb:?}, expected {inp} inputs"
                )));
            }
            Ok(Dense {
                out: s[0],
                inp,
                w,
                b,
            })
        };
        let fc1 = dense("fc1", flat)?;
        let fc2 = dense("fc2", fc1.out)?;
        if fc2.out != 1 {
            return Err(err(format!("fc2 has {} outputs, expected 1", fc2.out)));
        }
        Ok(Self {
            conv1,
            conv2,
            fc1,
            fc2,
            volume,
            metadata: meta,
        })
    }

    /// The image volume the model was trained on.
    pub fn volume(&self) -> ImageVolume {
        self.volume
    }

    /// The model file's metadata (format, volume, training summary).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// The logit of one grasp image (`IMAGE_LEN` values, see [`crate::grasp_image`]).
    ///
    /// # Panics
    /// If `image.len() != IMAGE_LEN`.
    pub fn logit(&self, image: &[f32], s: &mut CnnScratch) -> f32 {
        assert_eq!(image.len(), IMAGE_LEN, "grasp image");
        let (h, w) = conv_relu(image, IMAGE_SIZE, IMAGE_SIZE, &self.conv1, &mut s.a);
        let (h2, w2) = max_pool2(&s.a, self.conv1.cout, h, w, IMAGE_SIZE, &mut s.b);
        let (h, w) = conv_relu(&s.b, h2, w2, &self.conv2, &mut s.a);
        max_pool2(&s.a, self.conv2.cout, h, w, w2, &mut s.b);
        dense(&s.b, &self.fc1, true, &mut s.a);
        dense(&s.a, &self.fc2, false, &mut s.b);
        s.b[0]
    }

    /// The probability that the grasp of `image` holds, `sigmoid(logit)`.
    pub fn probability(&self, image: &[f32], s: &mut CnnScratch) -> f32 {
        1.0 / (1.0 + (-self.logit(image, s)).exp())
    }

    /// Encodes and scores `hand` on `encoder`'s segment.
    pub fn score_hand(
        &self,
        encoder: &GraspImageEncoder,
        hand: &HandPose,
        s: &mut CnnScratch,
    ) -> f32 {
        let mut image = std::mem::take(&mut s.image);
        image.resize(IMAGE_LEN, 0.0);
        encoder.encode(hand, &mut image, &mut s.encode);
        let p = self.probability(&image, s);
        s.image = image;
        p
    }
}

/// Which grasp quality ranks the candidates (config `[scoring].scorer`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScorerKind {
    /// The geometric `Q_GPD` of [`crate::quality::GeometricScorer`].
    Geometric,
    /// The grasp CNN.
    #[default]
    Learned,
}

/// `[scoring]` of `config/grasp_detection.toml`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoringConfig {
    /// `"learned"` (default) or `"geometric"`.
    pub scorer: ScorerKind,
    /// Model file for `"learned"`, relative to the working directory (like `[robot].config`);
    /// empty (default): the committed model built into the binary.
    pub model: PathBuf,
}

/// The grasp quality in use: the candidates' `q_gpd` is either the geometric score that
/// `detect` computed or the CNN's probability.
#[derive(Debug, Clone)]
pub enum Scoring {
    /// Keep the geometric `Q_GPD`.
    Geometric,
    /// Replace it by the CNN's probability.
    Learned(Box<GraspCnn>),
}

impl Scoring {
    /// Builds the scoring of `config`, loading the model (at start, not per request).
    pub fn from_config(config: &ScoringConfig) -> Result<Self, ClassifierError> {
        Ok(match config.scorer {
            ScorerKind::Geometric => Scoring::Geometric,
            ScorerKind::Learned if config.model.as_os_str().is_empty() => {
                Scoring::Learned(Box::new(GraspCnn::embedded()?))
            }
            ScorerKind::Learned => Scoring::Learned(Box::new(GraspCnn::load(&config.model)?)),
        })
    }

    /// Name for logs and reports.
    pub fn name(&self) -> &'static str {
        match self {
            Scoring::Geometric => "geometric",
            Scoring::Learned(_) => "learned",
        }
    }

    /// Re-scores `candidates` of `detect(segment, .., viewpoint, .., params, ..)` (the same
    /// segment, viewpoint and parameters) and sorts them best first. Geometric: only sorts.
    pub fn rescore(
        &self,
        segment: &[Point3<f64>],
        viewpoint: &Point3<f64>,
        params: &DetectParams,
        candidates: &mut [Candidate],
    ) {
        if let Scoring::Learned(cnn) = self
            && !candidates.is_empty()
        {
            let enc = GraspImageEncoder::new(
                segment,
                viewpoint,
                params.voxel_size,
                params.nn_radius,
                cnn.volume(),
            );
            let mut s = CnnScratch::default();
            for c in candidates.iter_mut() {
                c.q_gpd = f64::from(cnn.score_hand(&enc, &c.image_pose(), &mut s));
            }
        }
        candidates.sort_by(|x, y| y.q_gpd.total_cmp(&x.q_gpd));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_model_loads_and_scores_in_range() {
        let cnn = GraspCnn::embedded().expect("committed model");
        let mut s = CnnScratch::default();
        let zeros = vec![0.0f32; IMAGE_LEN];
        let ramp: Vec<f32> = (0..IMAGE_LEN).map(|i| (i % 7) as f32 / 7.0).collect();
        for img in [&zeros, &ramp] {
            let p = cnn.probability(img, &mut s);
            assert!((0.0..=1.0).contains(&p), "{p}");
        }
        assert!(cnn.volume().depth > 0.0);
    }

    #[test]
    fn bad_model_bytes_are_errors() {
        assert!(GraspCnn::from_bytes(b"", "x").is_err());
        assert!(GraspCnn::from_bytes(&[2, 0, 0, 0, 0, 0, 0, 0, b'{', b'}'], "x").is_err());
    }
}
