//! Grasp images (GPD's encoding, ten Pas et al. 2017, in a small variant): the points of the
//! segment inside a box around the hand's closing region, in the hand frame, projected onto
//! three orthogonal planes, each projection with five channels.
//!
//! The volume (hand frame: `x` along approach from the palm's inner face, `y` along closing,
//! `z` along the hand axis): `x ∈ [0, depth)`, `y ∈ [-width/2, width/2)`,
//! `z ∈ [-height/2, height/2)`. With the default hand: depth = finger length 0.06 m, width =
//! maximum aperture 0.10 m, height = 0.06 m (three finger heights: GPD uses one; the extra
//! height shows what the palm and the finger sides will meet). Each point gets normalised
//! coordinates `u = x / depth`, `v = y / width + 1/2`, `t = z / height + 1/2` in `[0, 1)`.
//!
//! Views (`S = IMAGE_SIZE` pixels a side), channels `5 · view + k`:
//! - view 0, along the hand axis: row `u`, column `v`, depth `t`;
//! - view 1, along the approach: row `t`, column `v`, depth `u`;
//! - view 2, along the closing axis: row `u`, column `t`, depth `v`;
//!
//! and per pixel `k = 0`: occupancy `min(points / 3, 1)`; `k = 1, 2, 3`: the mean of
//! `|n · approach|`, `|n · closing|`, `|n · hand_axis|` over its points (unsigned: a single
//! view does not say inside from outside reliably); `k = 4`: the mean depth coordinate.
//! Empty pixels are 0 in every channel. Layout: channel-major, `[channel][row][column]`,
//! `f32` (the layout of a `1 × C × S × S` tensor).

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::candidates::Candidate;
use crate::cloud::{Grid, estimate_normals, voxelize};
use crate::hand::HandGeometry;

/// Pixels along each side of a view.
pub const IMAGE_SIZE: usize = 16;
/// Channels: three views times (occupancy, three normal components, depth).
pub const CHANNELS: usize = 15;
/// `f32` values in one grasp image.
pub const IMAGE_LEN: usize = CHANNELS * IMAGE_SIZE * IMAGE_SIZE;

/// The box around the closing region that a grasp image shows, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageVolume {
    /// Extent along approach, from the palm's inner face.
    pub depth: f64,
    /// Extent along closing, centred.
    pub width: f64,
    /// Extent along the hand axis, centred.
    pub height: f64,
}

impl ImageVolume {
    /// The volume for `hand`: finger length × maximum aperture × three finger heights.
    pub fn for_hand(hand: &HandGeometry) -> Self {
        Self {
            depth: hand.hand_depth,
            width: hand.max_aperture(),
            height: 3.0 * hand.hand_height,
        }
    }

    fn radius(&self) -> f64 {
        0.5 * (self.depth * self.depth + self.width * self.width + self.height * self.height).sqrt()
    }
}

/// A hand pose for encoding: the palm's inner-face centre and the unit axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose {
    /// Centre of the palm's inner face.
    pub base: Point3<f64>,
    /// Unit approach direction.
    pub approach: Vector3<f64>,
    /// Unit closing direction.
    pub closing: Vector3<f64>,
    /// Unit hand axis.
    pub hand_axis: Vector3<f64>,
}

impl Candidate {
    /// The hand pose the learned classifier sees: `base` replaced by `image_base`.
    pub fn image_pose(&self) -> HandPose {
        HandPose {
            base: self.image_base,
            ..HandPose::from(self)
        }
    }
}

impl From<&Candidate> for HandPose {
    fn from(c: &Candidate) -> Self {
        Self {
            base: c.base,
            approach: c.approach,
            closing: c.closing,
            hand_axis: c.hand_axis,
        }
    }
}

/// The downsampled segment with normals and a neighbour index, ready to encode any number of
/// hands on it.
#[derive(Debug, Clone)]
pub struct GraspImageEncoder {
    points: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
    grid: Grid,
    volume: ImageVolume,
}

/// Per-thread buffers of [`GraspImageEncoder::encode`].
#[derive(Debug, Clone, Default)]
pub struct EncodeScratch {
    near: Vec<u32>,
    counts: Vec<u16>,
}

impl GraspImageEncoder {
    /// From the raw segment: voxel-grid downsampling (as `detect` does), then
    /// [`Self::from_downsampled`].
    pub fn new(
        segment: &[Point3<f64>],
        viewpoint: &Point3<f64>,
        voxel_size: f64,
        nn_radius: f64,
        volume: ImageVolume,
    ) -> Self {
        Self::from_downsampled(voxelize(segment, voxel_size), viewpoint, nn_radius, volume)
    }

    /// From an already downsampled segment: PCA normals within `nn_radius`, oriented toward
    /// `viewpoint` (the same normals as `detect`).
    pub fn from_downsampled(
        points: Vec<Point3<f64>>,
        viewpoint: &Point3<f64>,
        nn_radius: f64,
        volume: ImageVolume,
    ) -> Self {
        let nn = Grid::new(&points, nn_radius);
        let normals = estimate_normals(&points, &nn, nn_radius, viewpoint);
        let grid = Grid::new(&points, volume.radius());
        Self {
            points,
            normals,
            grid,
            volume,
        }
    }

    /// The downsampled points.
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// The volume encoded.
    pub fn volume(&self) -> ImageVolume {
        self.volume
    }

    /// Writes the grasp image of `hand` into `out` (`IMAGE_LEN` values); returns the number
    /// of points inside the volume.
    ///
    /// # Panics
    /// If `out.len() != IMAGE_LEN`.
    pub fn encode(&self, hand: &HandPose, out: &mut [f32], scratch: &mut EncodeScratch) -> usize {
        assert_eq!(out.len(), IMAGE_LEN, "grasp image buffer");
        const S: usize = IMAGE_SIZE;
        const PLANE: usize = S * S;
        out.fill(0.0);
        let vol = self.volume;
        let centre = hand.base + hand.approach * (0.5 * vol.depth);
        scratch.near.clear();
        self.grid
            .within(&self.points, &centre, vol.radius(), &mut scratch.near);
        scratch.counts.clear();
        scratch.counts.resize(3 * PLANE, 0);
        let (inv_d, inv_w, inv_h) = (1.0 / vol.depth, 1.0 / vol.width, 1.0 / vol.height);
        let mut inside = 0;
        for &i in &scratch.near {
            let d = self.points[i as usize] - hand.base;
            let u = d.dot(&hand.approach) * inv_d;
            let v = d.dot(&hand.closing) * inv_w + 0.5;
            let t = d.dot(&hand.hand_axis) * inv_h + 0.5;
            if !((0.0..1.0).contains(&u) && (0.0..1.0).contains(&v) && (0.0..1.0).contains(&t)) {
                continue;
            }
            inside += 1;
            let n = self.normals[i as usize];
            let nn = [
                n.dot(&hand.approach).abs() as f32,
                n.dot(&hand.closing).abs() as f32,
                n.dot(&hand.hand_axis).abs() as f32,
            ];
            let (iu, iv, it) = (
                (u * S as f64) as usize,
                (v * S as f64) as usize,
                (t * S as f64) as usize,
            );
            let views = [(iu * S + iv, t), (it * S + iv, u), (iu * S + it, v)];
            for (view, (pix, depth)) in views.into_iter().enumerate() {
                scratch.counts[view * PLANE + pix] += 1;
                let c0 = view * 5 * PLANE + pix;
                out[c0 + PLANE] += nn[0];
                out[c0 + 2 * PLANE] += nn[1];
                out[c0 + 3 * PLANE] += nn[2];
                out[c0 + 4 * PLANE] += depth as f32;
            }
        }
        for view in 0..3 {
            for pix in 0..PLANE {
                let n = scratch.counts[view * PLANE + pix];
                if n == 0 {
                    continue;
                }
                let c0 = view * 5 * PLANE + pix;
                let inv = 1.0 / f32::from(n);
                out[c0] = (f32::from(n) / 3.0).min(1.0);
                for k in 1..5 {
                    out[c0 + k * PLANE] *= inv;
                }
            }
        }
        inside
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plate_between_the_fingers_fills_the_expected_pixels() {
        // A plate in the plane y = 0 (hand frame = world frame here), 4 cm deep from the palm
        // face, normals along y: it lies at v = 0.5 and spans u in [0.1, 0.75].
        let mut pts = Vec::new();
        for i in 0..40 {
            for k in 0..20 {
                pts.push(Point3::new(
                    0.006 + i as f64 * 0.001,
                    0.0,
                    -0.01 + k as f64 * 0.001,
                ));
            }
        }
        let vol = ImageVolume {
            depth: 0.06,
            width: 0.1,
            height: 0.06,
        };
        let enc = GraspImageEncoder::from_downsampled(
            pts.clone(),
            &Point3::new(0.0, 1.0, 0.0),
            0.004,
            vol,
        );
        let hand = HandPose {
            base: Point3::origin(),
            approach: Vector3::x(),
            closing: Vector3::y(),
            hand_axis: Vector3::z(),
        };
        let mut img = vec![0.0f32; IMAGE_LEN];
        let n = enc.encode(&hand, &mut img, &mut EncodeScratch::default());
        assert_eq!(n, pts.len());
        const P: usize = IMAGE_SIZE * IMAGE_SIZE;
        // View 0 (along z): column v = 8, rows u = 1..=12 occupied; closing normals = 1.
        for row in 0..IMAGE_SIZE {
            for col in 0..IMAGE_SIZE {
                let occ = img[row * IMAGE_SIZE + col];
                let expect = col == 8 && (1..=12).contains(&row);
                assert_eq!(occ > 0.0, expect, "row {row} col {col}");
                if expect {
                    assert!((img[2 * P + row * IMAGE_SIZE + col] - 1.0).abs() < 1e-5);
                    assert!(img[P + row * IMAGE_SIZE + col] < 1e-3);
                }
            }
        }
        // View 2 (along y): depth channel is v = 0.5 wherever occupied.
        let occupied: Vec<usize> = (0..P).filter(|&p| img[10 * P + p] > 0.0).collect();
        assert!(!occupied.is_empty());
        assert!(
            occupied
                .iter()
                .all(|&p| (img[14 * P + p] - 0.5).abs() < 1e-6)
        );
        // A hand moved away sees nothing.
        let away = HandPose {
            base: Point3::new(1.0, 0.0, 0.0),
            ..hand
        };
        assert_eq!(
            enc.encode(&away, &mut img, &mut EncodeScratch::default()),
            0
        );
        assert!(img.iter().all(|&x| x == 0.0));
    }
}
