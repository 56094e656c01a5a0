//! Training data: random scenes ([`crate::scenes`]) seen by camera ingest's simulated D435
//! (rasteriser + noise model), the target's points as segmentation would deliver them (one
//! view, or three views concatenated as a stand-in for the fused map, spread in azimuth as the
//! operator's exploration places them: `view_spread_deg` apart), candidates from
//! grasp_detection's own sampler (`detect`), labels from the true geometry
//! ([`crate::truth`]), grasp images from [`grasp_detection::grasp_image`].
//!
//! Every scene is generated from `(seed, scene id)` alone, so the output does not depend on
//! the number of threads. Objects (not candidates) are split 70/15/15 into train, validation
//! and test; each object appears in `views_per_object` scenes (other pose, clutter, views).

use std::path::Path;

use anyhow::Context;
use camera_ingest::{CameraModel, NoiseConfig, Scene, SensorConfig, SimCamera, look_at};
use grasp_detection::candidates::detect;
use grasp_detection::cloud::voxelize;
use grasp_detection::free_space::{FreeSpaceParams, SeenSpace, ViewCamera};
use grasp_detection::grasp_image::{
    EncodeScratch, GraspImageEncoder, HandPose, IMAGE_LEN, ImageVolume,
};
use grasp_detection::grasp_set::{LabelledCandidate, SceneRecord};
use grasp_detection::hand::{DetectParams, HandGeometry};
use grasp_detection::quality::GeometricScorer;
use nalgebra::{Point3, Vector3};
use rand::seq::SliceRandom;
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scenes::{camera_eyes, random_scene};
use crate::truth::{Outcome, Truth};

/// Point quantum of stored scenes, m.
pub const QUANTUM_M: f64 = 5e-5;

/// The splits.
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// Generation settings.
#[derive(Debug, Clone)]
pub struct GenConfig {
    /// Master seed.
    pub seed: u64,
    /// Number of distinct objects.
    pub objects: usize,
    /// Scenes per object.
    pub views_per_object: usize,
    /// Candidates kept per scene (a seeded random subset when `detect` finds more).
    pub max_candidates: usize,
    /// Share of scenes made of three fused views (else one view).
    pub fused_share: f64,
    /// Azimuth between the fused views, degrees.
    pub view_spread_deg: f64,
    /// The pipeline's `[free_space]`: with `enabled`, only the hands whose fingers lie in
    /// space the views saw free are kept ([`grasp_detection::free_space`]), as the pipeline
    /// keeps them.
    pub free_space: FreeSpaceParams,
    /// Hand.
    pub hand: HandGeometry,
    /// Detection parameters, the pipeline's `[detect]` (the sampler's seed is replaced per
    /// scene); `preshape_margin` also sets how far the labelled hand opens.
    pub params: DetectParams,
    /// Worker threads.
    pub threads: usize,
}

/// One generated scene.
#[derive(Debug)]
pub struct SceneOut {
    /// Split index into [`SPLITS`].
    pub split: u8,
    /// The scene as stored (quantised), with labels.
    pub record: SceneRecord,
    /// Grasp images, `IMAGE_LEN` bytes per candidate (`round(255 · value)`).
    pub images: Vec<u8>,
    /// Counts per outcome: positive, collision, foreign, empty, friction.
    pub outcomes: [usize; 5],
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    // SplitMix64 of the combined words.
    let mut z =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Split of each object: a seeded shuffle, 70 % train, 15 % validation, 15 % test.
pub fn object_splits(seed: u64, objects: usize) -> Vec<u8> {
    let mut ids: Vec<usize> = (0..objects).collect();
    ids.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(seed, 1, 0)));
    let mut split = vec![0u8; objects];
    let n_val = (objects as f64 * 0.15).round() as usize;
    let n_test = n_val;
    for (rank, &o) in ids.iter().enumerate() {
        split[o] = if rank < n_test {
            2
        } else if rank < n_test + n_val {
            1
        } else {
            0
        };
    }
    split
}

/// Generates scene `scene` (of object `scene / views_per_object`); `None` when the camera saw
/// too little of the object for `detect`.
pub fn generate_scene(cfg: &GenConfig, scene: u32, split: u8) -> anyhow::Result<Option<SceneOut>> {
    let object = scene / cfg.views_per_object as u32;
    let mut orng = ChaCha8Rng::seed_from_u64(mix(cfg.seed, 2, u64::from(object)));
    let mut rng = ChaCha8Rng::seed_from_u64(mix(cfg.seed, 3, u64::from(scene)));
    let spec = random_scene(&mut orng, &mut rng, &format!("gen{scene}"));
    let sc = Scene::from_toml_str(&spec.toml, Path::new("generated.toml"))
        .with_context(|| format!("scene {scene}:\n{}", spec.toml))?;
    let target = sc
        .instances
        .iter()
        .find(|i| i.name == spec.target_instance)
        .context("target instance")?
        .label;
    let camera = CameraModel::D435_SIM_640X480;
    let noise = NoiseConfig {
        seed: mix(cfg.seed, 4, u64::from(scene)),
        ..NoiseConfig::default()
    };
    let prof = std::env::var_os("GRASP_LEARNING_PROFILE").is_some();
    let t_start = std::time::Instant::now();
    let mut sim = SimCamera::new(&sc, camera, noise, SensorConfig::default())?;
    let views = if rng.random_bool(cfg.fused_share) {
        3
    } else {
        1
    };
    let eyes = camera_eyes(&mut rng, &spec.target_centre, views, cfg.view_spread_deg);
    let mut depth = vec![0u16; camera.pixel_count()];
    let mut labels = vec![0u16; camera.pixel_count()];
    let mut segment = Vec::new();
    let mut others = Vec::new();
    let crop = spec.target_radius + 0.15;
    let mut cameras = Vec::with_capacity(eyes.len());
    for (k, eye) in eyes.iter().enumerate() {
        let pose = look_at(eye, &spec.target_centre, &Vector3::z()).context("camera pose")?;
        cameras.push(ViewCamera {
            world_from_camera: pose,
            intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
            size: [camera.width, camera.height],
        });
        sim.capture(&pose, k as u64, &mut depth, &mut labels)?;
        // Every second pixel in each direction: 1.6 mm spacing at 0.5 m, below the 3 mm voxels
        // that `detect` downsamples to.
        for v in (0..camera.height as usize).step_by(2) {
            for u in (0..camera.width as usize).step_by(2) {
                let i = v * camera.width as usize + u;
                if depth[i] == 0 {
                    continue;
                }
                let z = f64::from(depth[i]) * 0.001;
                let p = pose * camera.unproject(u as f64, v as f64, z);
                if labels[i] == target {
                    segment.push(p);
                } else if (p.xy() - spec.target_centre.xy()).norm() < crop {
                    others.push(p);
                }
            }
        }
    }
    let t_render = t_start.elapsed().as_secs_f64();
    let viewpoint =
        Point3::from(eyes.iter().fold(Vector3::zeros(), |a, e| a + e.coords) / eyes.len() as f64);
    let params = DetectParams {
        seed: mix(cfg.seed, 5, u64::from(scene)),
        ..cfg.params.clone()
    };
    let scorer = GeometricScorer {
        friction_cone_deg: params.friction_cone_deg,
        min_viable: params.min_viable,
    };
    let Ok((mut cands, stats)) = detect(&segment, &others, &viewpoint, &cfg.hand, &params, &scorer)
    else {
        return Ok(None);
    };
    if cfg.free_space.enabled {
        let mut all = segment.clone();
        all.extend_from_slice(&others);
        let seen = SeenSpace::new(&cameras, &all, cfg.free_space);
        let before = cands.len();
        cands.retain(|c| {
            let opening = cfg
                .hand
                .approach_opening(c.width, cfg.params.preshape_margin);
            seen.hand_seen_free(&cfg.hand, &HandPose::from(c), opening)
        });
        if prof {
            eprintln!(
                "scene {scene}: {} of {before} hands in seen-free space",
                cands.len()
            );
        }
        if cands.is_empty() {
            return Ok(None);
        }
    }
    if prof {
        eprintln!("scene {scene}: {stats:?}");
    }
    if cands.len() > cfg.max_candidates {
        let keep = sample(&mut rng, cands.len(), cfg.max_candidates).into_vec();
        let mut keep_sorted = keep;
        keep_sorted.sort_unstable();
        cands = keep_sorted.into_iter().map(|i| cands[i].clone()).collect();
    }
    let record = SceneRecord {
        object,
        scene,
        kind: spec.target_kind,
        viewpoint,
        points: voxelize(&segment, params.voxel_size),
        candidates: cands
            .iter()
            // The stored pose is the one the classifier encodes (`image_base`); the label
            // judges the hand where it closes (`base`), below.
            .map(|c| LabelledCandidate {
                pose: c.image_pose(),
                width: c.width,
                q_gpd: c.q_gpd,
                label: false,
            })
            .collect(),
    };
    let t_detect = t_start.elapsed().as_secs_f64();
    let mut record = record.roundtrip(QUANTUM_M)?;
    let mut trng = ChaCha8Rng::seed_from_u64(mix(cfg.seed, 6, u64::from(scene)));
    let truth = Truth::new(&sc, &mut trng);
    let mut near = Vec::new();
    let mut outcomes = [0usize; 5];
    for (c, d) in record.candidates.iter_mut().zip(&cands) {
        let opening = cfg
            .hand
            .approach_opening(c.width, cfg.params.preshape_margin);
        let closes_at = HandPose {
            base: c.pose.base + (d.base - d.image_base),
            ..c.pose
        };
        let o = truth.label(
            &cfg.hand,
            &closes_at,
            opening,
            target,
            cfg.params.friction_cone_deg,
            &mut near,
        );
        outcomes[o as usize] += 1;
        c.label = o == Outcome::Positive;
    }
    let t_label = t_start.elapsed().as_secs_f64();
    let enc = GraspImageEncoder::from_downsampled(
        record.points.clone(),
        &record.viewpoint,
        params.nn_radius,
        ImageVolume::for_hand(&cfg.hand),
    );
    let mut images = Vec::with_capacity(record.candidates.len() * IMAGE_LEN);
    let mut img = vec![0.0f32; IMAGE_LEN];
    let mut scratch = EncodeScratch::default();
    for c in &record.candidates {
        enc.encode(&c.pose, &mut img, &mut scratch);
        images.extend(
            img.iter()
                .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8),
        );
    }
    if prof {
        eprintln!(
            "scene {scene} ({}, split {split}): {} views, {} segment points, {} candidates (positive, collision, foreign, empty, friction: {outcomes:?}), {} truth points; render {:.3} s, detect {:.3} s, label {:.3} s, encode {:.3} s",
            crate::scenes::KINDS[spec.target_kind as usize],
            views,
            segment.len(),
            record.candidates.len(),
            truth.len(),
            t_render,
            t_detect - t_render,
            t_label - t_detect,
            t_start.elapsed().as_secs_f64() - t_label
        );
    }
    Ok(Some(SceneOut {
        split,
        record,
        images,
        outcomes,
    }))
}

/// Generates every scene on `cfg.threads` threads; returns them in scene order.
pub fn generate_all(
    cfg: &GenConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> anyhow::Result<Vec<SceneOut>> {
    let splits = object_splits(cfg.seed, cfg.objects);
    let total = cfg.objects * cfg.views_per_object;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let threads = cfg.threads.max(1);
    let results: Vec<anyhow::Result<Vec<(u32, SceneOut)>>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (splits, done) = (&splits, &done);
                s.spawn(move || -> anyhow::Result<Vec<(u32, SceneOut)>> {
                    let mut out = Vec::new();
                    for scene in (t..total).step_by(threads) {
                        let split = splits[scene / cfg.views_per_object];
                        if let Some(o) = generate_scene(cfg, scene as u32, split)? {
                            out.push((scene as u32, o));
                        }
                        let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                        progress(d, total);
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("generator thread panicked"))
            .collect()
    });
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    all.sort_by_key(|(s, _)| *s);
    Ok(all.into_iter().map(|(_, o)| o).collect())
}

/// Fixed-size record of one sample in `samples.bin`: label, split, kind, 1 spare byte,
/// scene `u32`, object `u32`, geometric `Q_GPD` `f32` (little-endian).
pub const SAMPLE_META_LEN: usize = 16;

/// Appends the sample metadata of `s` to `out`.
pub fn write_meta(s: &SceneOut, out: &mut Vec<u8>) {
    for c in &s.record.candidates {
        out.extend_from_slice(&[u8::from(c.label), s.split, s.record.kind, 0]);
        out.extend_from_slice(&s.record.scene.to_le_bytes());
        out.extend_from_slice(&s.record.object.to_le_bytes());
        out.extend_from_slice(&(c.q_gpd as f32).to_le_bytes());
    }
}
