//! Labelled grasp sets: scenes of a simulated object (its downsampled segment as the
//! pipeline saw it) with the candidates `detect` found on it, each with its geometric
//! `Q_GPD` and its ground-truth label. `tools/grasp_learning` writes them (the held-out test
//! objects are committed as `models/test_set.bin`); the `classify` benchmark reads them.
//!
//! Binary, little-endian: magic `RGGS`, `u32` version 1, `u32` length and a JSON header
//! ([`SetHeader`]), `u32` scene count, then per scene: `u32` object id, `u32` scene id, `u8`
//! object kind, `f32 × 3` viewpoint, `f32 × 3` origin, `u32` point count, points as
//! `i16 × 3` offsets from the origin in units of `header.quantum_m`, `u32` candidate count,
//! per candidate `f32 × 3` base, approach, closing (the hand axis is approach × closing),
//! `f32` width, `f32` geometric `Q_GPD`, `u8` label (1 = the grasp holds).

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::grasp_image::{HandPose, ImageVolume};

const MAGIC: &[u8; 4] = b"RGGS";
const VERSION: u32 = 1;

/// A grasp set file is malformed.
#[derive(Debug, thiserror::Error)]
#[error("grasp set: {0}")]
pub struct GraspSetError(String);

/// What a set was made with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetHeader {
    /// Seed of the data generation.
    pub seed: u64,
    /// Which split the scenes are from (`"test"`, ...).
    pub split: String,
    /// Point quantum, m.
    pub quantum_m: f64,
    /// Voxel size of the downsampling the points went through.
    pub voxel_size: f64,
    /// Normal radius (`nn_radius`) for the encoder.
    pub nn_radius: f64,
    /// The grasp-image volume.
    pub volume: ImageVolume,
    /// Object kinds by index (`kind` of a scene).
    pub kinds: Vec<String>,
    /// The labelling rule, in words.
    pub label_rule: String,
}

/// One candidate of a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelledCandidate {
    /// The hand pose.
    pub pose: HandPose,
    /// Opening between the contacts, m.
    pub width: f64,
    /// The geometric score from `detect`.
    pub q_gpd: f64,
    /// Whether the grasp holds on the true geometry.
    pub label: bool,
}

/// One scene: an object seen by the simulated camera and its candidates.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneRecord {
    /// Object instance id (splits are by object).
    pub object: u32,
    /// Scene id.
    pub scene: u32,
    /// Object kind (index into `SetHeader::kinds`).
    pub kind: u8,
    /// Where the points were seen from (normal orientation).
    pub viewpoint: Point3<f64>,
    /// The downsampled segment.
    pub points: Vec<Point3<f64>>,
    /// Candidates.
    pub candidates: Vec<LabelledCandidate>,
}

fn put_f32(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&(v as f32).to_le_bytes());
}

impl SceneRecord {
    /// Appends the binary form (points relative to their centroid, `quantum_m` units).
    pub fn write(&self, quantum_m: f64, out: &mut Vec<u8>) -> Result<(), GraspSetError> {
        out.extend_from_slice(&self.object.to_le_bytes());
        out.extend_from_slice(&self.scene.to_le_bytes());
        out.push(self.kind);
        for v in self.viewpoint.iter() {
            put_f32(out, *v);
        }
        let n = self.points.len().max(1) as f64;
        let c = self
            .points
            .iter()
            .fold(Vector3::zeros(), |a, p| a + p.coords)
            / n;
        let origin = c.map(|v| f64::from(v as f32));
        for v in origin.iter() {
            put_f32(out, *v);
        }
        out.extend_from_slice(&(self.points.len() as u32).to_le_bytes());
        for p in &self.points {
            for v in (p.coords - origin).iter() {
                let q = (v / quantum_m).round();
                if !(f64::from(i16::MIN)..=f64::from(i16::MAX)).contains(&q) {
                    return Err(GraspSetError(format!(
                        "point {p:?} is too far from the centroid for quantum {quantum_m}"
                    )));
                }
                out.extend_from_slice(&(q as i16).to_le_bytes());
            }
        }
        out.extend_from_slice(&(self.candidates.len() as u32).to_le_bytes());
        for c in &self.candidates {
            for v in [c.pose.base.coords, c.pose.approach, c.pose.closing] {
                for x in v.iter() {
                    put_f32(out, *x);
                }
            }
            put_f32(out, c.width);
            put_f32(out, c.q_gpd);
            out.push(u8::from(c.label));
        }
        Ok(())
    }

    /// The record as it reads back from a file (quantised points, `f32` poses): what the
    /// generator encodes, so that images made from a file are identical.
    pub fn roundtrip(&self, quantum_m: f64) -> Result<Self, GraspSetError> {
        let mut buf = Vec::new();
        self.write(quantum_m, &mut buf)?;
        let mut r = Reader { b: &buf, at: 0 };
        r.scene(quantum_m)
    }
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], GraspSetError> {
        let s = self
            .b
            .get(self.at..self.at + n)
            .ok_or_else(|| GraspSetError(format!("truncated at byte {}", self.at)))?;
        self.at += n;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, GraspSetError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn f32(&mut self) -> Result<f64, GraspSetError> {
        Ok(f64::from(f32::from_le_bytes(
            self.take(4)?.try_into().expect("4"),
        )))
    }
    fn i16(&mut self) -> Result<f64, GraspSetError> {
        Ok(f64::from(i16::from_le_bytes(
            self.take(2)?.try_into().expect("2"),
        )))
    }
    fn v3(&mut self) -> Result<Vector3<f64>, GraspSetError> {
        Ok(Vector3::new(self.f32()?, self.f32()?, self.f32()?))
    }
    fn scene(&mut self, quantum_m: f64) -> Result<SceneRecord, GraspSetError> {
        let object = self.u32()?;
        let scene = self.u32()?;
        let kind = self.take(1)?[0];
        let viewpoint = Point3::from(self.v3()?);
        let origin = self.v3()?;
        let n = self.u32()? as usize;
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let q = Vector3::new(self.i16()?, self.i16()?, self.i16()?);
            points.push(Point3::from(origin + q * quantum_m));
        }
        let m = self.u32()? as usize;
        let mut candidates = Vec::with_capacity(m);
        for _ in 0..m {
            let base = Point3::from(self.v3()?);
            let approach = self.v3()?;
            let closing = self.v3()?;
            let width = self.f32()?;
            let q_gpd = self.f32()?;
            let label = self.take(1)?[0] != 0;
            candidates.push(LabelledCandidate {
                pose: HandPose {
                    base,
                    approach,
                    closing,
                    hand_axis: approach.cross(&closing),
                },
                width,
                q_gpd,
                label,
            });
        }
        Ok(SceneRecord {
            object,
            scene,
            kind,
            viewpoint,
            points,
            candidates,
        })
    }
}

/// Writes a whole set.
pub fn write_set(header: &SetHeader, scenes: &[SceneRecord]) -> Result<Vec<u8>, GraspSetError> {
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    let h = serde_json::to_vec(header).map_err(|e| GraspSetError(e.to_string()))?;
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(&(scenes.len() as u32).to_le_bytes());
    for s in scenes {
        s.write(header.quantum_m, &mut out)?;
    }
    Ok(out)
}

/// Reads a whole set.
pub fn read_set(bytes: &[u8]) -> Result<(SetHeader, Vec<SceneRecord>), GraspSetError> {
    let mut r = Reader { b: bytes, at: 0 };
    if r.take(4)? != MAGIC {
        return Err(GraspSetError("not a grasp set (bad magic)".into()));
    }
    let v = r.u32()?;
    if v != VERSION {
        return Err(GraspSetError(format!("version {v}, expected {VERSION}")));
    }
    let n = r.u32()? as usize;
    let header: SetHeader =
        serde_json::from_slice(r.take(n)?).map_err(|e| GraspSetError(format!("header: {e}")))?;
    let count = r.u32()? as usize;
    let mut scenes = Vec::with_capacity(count);
    for _ in 0..count {
        scenes.push(r.scene(header.quantum_m)?);
    }
    if r.at != bytes.len() {
        return Err(GraspSetError(format!(
            "{} bytes after the last scene",
            bytes.len() - r.at
        )));
    }
    Ok((header, scenes))
}

/// ROC AUC of `scores` against `labels` (Mann–Whitney U; tied scores count one half); `None`
/// when either class is empty.
pub fn roc_auc(scores: &[f64], labels: &[bool]) -> Option<f64> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    let (mut rank_sum, mut pos) = (0.0f64, 0usize);
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && scores[idx[j + 1]] == scores[idx[i]] {
            j += 1;
        }
        // Ranks i+1..=j+1 share their mean.
        let mean_rank = (i + j + 2) as f64 / 2.0;
        for &k in &idx[i..=j] {
            if labels[k] {
                rank_sum += mean_rank;
                pos += 1;
            }
        }
        i = j + 1;
    }
    let neg = scores.len() - pos;
    if pos == 0 || neg == 0 {
        return None;
    }
    let (p, n) = (pos as f64, neg as f64);
    Some((rank_sum - p * (p + 1.0) / 2.0) / (p * n))
}

/// Whether the best-scored candidate of a scene is positive, as a probability: with several
/// candidates tied at the top score, the share of positives among them (a random pick).
/// `None` for a scene without candidates.
pub fn top1_hit(scores: &[f64], labels: &[bool]) -> Option<f64> {
    let best = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let tied: Vec<bool> = scores
        .iter()
        .zip(labels)
        .filter(|(s, _)| **s == best)
        .map(|(_, l)| *l)
        .collect();
    (!tied.is_empty()).then(|| tied.iter().filter(|&&l| l).count() as f64 / tied.len() as f64)
}

#[cfg(test)]
mod tests {
    #[test]
    fn auc_and_top1_by_hand() {
        let s = [0.1, 0.4, 0.35, 0.8];
        let l = [false, false, true, true];
        assert!((roc_auc(&s, &l).unwrap() - 0.75).abs() < 1e-12);
        assert_eq!(roc_auc(&[0.5, 0.5], &[true, false]), Some(0.5));
        assert_eq!(roc_auc(&[0.5], &[true]), None);
        assert_eq!(top1_hit(&s, &l), Some(1.0));
        assert_eq!(top1_hit(&[0.9, 0.9, 0.1], &[true, false, true]), Some(0.5));
        assert_eq!(top1_hit(&[], &[]), None);
    }

    use super::*;

    #[test]
    fn a_set_reads_back() {
        let rec = SceneRecord {
            object: 3,
            scene: 7,
            kind: 2,
            viewpoint: Point3::new(0.1, 0.2, 0.9),
            points: vec![Point3::new(0.5, 0.1, 0.02), Point3::new(0.51, 0.1, 0.03)],
            candidates: vec![LabelledCandidate {
                pose: HandPose {
                    base: Point3::new(0.5, 0.1, 0.1),
                    approach: -Vector3::z(),
                    closing: Vector3::x(),
                    hand_axis: -Vector3::z().cross(&Vector3::x()),
                },
                width: 0.03,
                q_gpd: 0.7,
                label: true,
            }],
        };
        let header = SetHeader {
            seed: 1,
            split: "test".into(),
            quantum_m: 5e-5,
            voxel_size: 0.003,
            nn_radius: 0.01,
            volume: ImageVolume {
                depth: 0.06,
                width: 0.1,
                height: 0.06,
            },
            kinds: vec!["box".into()],
            label_rule: "test".into(),
        };
        let bytes = write_set(&header, std::slice::from_ref(&rec)).unwrap();
        let (h, s) = read_set(&bytes).unwrap();
        assert_eq!(h, header);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0], rec.roundtrip(5e-5).unwrap());
        assert!((s[0].points[1] - rec.points[1]).norm() < 5e-5);
        assert!(s[0].candidates[0].label);
        assert!(read_set(&bytes[..bytes.len() - 1]).is_err());
    }
}
