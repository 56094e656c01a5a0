//! The learned grasp-quality CNN against the geometric `Q_GPD` on the held-out test objects
//! (`models/test_set.bin`, written by `grasp_learning generate`; labels from the true
//! geometry), and its inference time per candidate on one core.
//!
//! Per scene: the encoder is built once (normals of the downsampled segment: the shared part
//! of a request, reported separately), then every candidate is encoded into a grasp image and
//! classified by the committed model (`models/grasp_cnn.safetensors`). Per-candidate time =
//! encoding + forward pass, median of 5 passes over the whole test set, one thread.
//!
//! `cargo bench -p grasp_detection --bench classify`; last line JSON
//! `{"per_candidate_ms","forward_ms","top1_precision","geometric_top1_precision","auc",...}`.

use std::time::Instant;

use grasp_detection::classifier::{CnnScratch, GraspCnn};
use grasp_detection::grasp_image::{EncodeScratch, GraspImageEncoder, HandPose, IMAGE_LEN};
use grasp_detection::grasp_set::{read_set, roc_auc, top1_hit};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/test_set.bin");
    let bytes = std::fs::read(path).expect("models/test_set.bin");
    let (header, scenes) = read_set(&bytes).expect("test set");
    let cnn = GraspCnn::embedded().expect("committed model");
    let n_cands: usize = scenes.iter().map(|s| s.candidates.len()).sum();
    eprintln!(
        "classify: {} test scenes (seed {}), {} candidates, {:.1} % positive",
        scenes.len(),
        header.seed,
        n_cands,
        100.0
            * scenes
                .iter()
                .flat_map(|s| &s.candidates)
                .filter(|c| c.label)
                .count() as f64
            / n_cands.max(1) as f64
    );
    let encoders: Vec<GraspImageEncoder> = {
        let t = Instant::now();
        let e: Vec<_> = scenes
            .iter()
            .map(|s| {
                GraspImageEncoder::from_downsampled(
                    s.points.clone(),
                    &s.viewpoint,
                    header.nn_radius,
                    cnn.volume(),
                )
            })
            .collect();
        eprintln!(
            "classify: per-scene preparation (normals, index) {:.2} ms per scene",
            t.elapsed().as_secs_f64() * 1e3 / scenes.len().max(1) as f64
        );
        e
    };
    let mut scratch = CnnScratch::default();
    let mut scores: Vec<Vec<f64>> = Vec::new();
    let mut per_pass = Vec::new();
    for pass in 0..5 {
        let t = Instant::now();
        let s: Vec<Vec<f64>> = scenes
            .iter()
            .zip(&encoders)
            .map(|(s, e)| {
                s.candidates
                    .iter()
                    .map(|c| f64::from(cnn.score_hand(e, &c.pose, &mut scratch)))
                    .collect()
            })
            .collect();
        let ms = t.elapsed().as_secs_f64() * 1e3 / n_cands.max(1) as f64;
        eprintln!("classify: pass {pass}: {ms:.4} ms per candidate (encode + CNN)");
        per_pass.push(ms);
        scores = s;
    }
    // The forward pass alone, on the first scene's images.
    let forward_ms = {
        let mut imgs = Vec::new();
        let mut es = EncodeScratch::default();
        for (s, e) in scenes.iter().zip(&encoders).take(10) {
            for c in &s.candidates {
                let mut img = vec![0.0f32; IMAGE_LEN];
                e.encode(&HandPose { ..c.pose }, &mut img, &mut es);
                imgs.push(img);
            }
        }
        let t = Instant::now();
        let mut acc = 0.0f32;
        for _ in 0..5 {
            for img in &imgs {
                acc += cnn.logit(img, &mut scratch);
            }
        }
        std::hint::black_box(acc);
        t.elapsed().as_secs_f64() * 1e3 / (5 * imgs.len()).max(1) as f64
    };
    let per_candidate_ms = median(per_pass);

    let (mut all_s, mut all_q, mut all_l) = (Vec::new(), Vec::new(), Vec::new());
    let (mut hit_l, mut hit_g, mut counted, mut with_pos) = (0.0, 0.0, 0usize, 0usize);
    let (mut hit_lp, mut hit_gp) = (0.0, 0.0);
    let mut per_kind = vec![[0.0f64; 3]; header.kinds.len()];
    let mut correct = 0usize;
    // Scenes whose best candidate the model calls positive (score >= 0.5): how many, and how
    // many of those best candidates are true positives.
    let (mut confident, mut confident_hit) = (0usize, 0.0);
    for (s, sc) in scenes.iter().zip(&scores) {
        let q: Vec<f64> = s.candidates.iter().map(|c| c.q_gpd).collect();
        let l: Vec<bool> = s.candidates.iter().map(|c| c.label).collect();
        if let (Some(a), Some(b)) = (top1_hit(sc, &l), top1_hit(&q, &l)) {
            hit_l += a;
            hit_g += b;
            counted += 1;
            if l.iter().any(|&x| x) {
                with_pos += 1;
                hit_lp += a;
                hit_gp += b;
            }
            if sc.iter().copied().fold(f64::NEG_INFINITY, f64::max) >= 0.5 {
                confident += 1;
                confident_hit += a;
            }
            let k = &mut per_kind[s.kind as usize];
            k[0] += 1.0;
            k[1] += a;
            k[2] += b;
        }
        correct += sc
            .iter()
            .zip(&l)
            .filter(|(p, y)| (**p >= 0.5) == **y)
            .count();
        all_s.extend_from_slice(sc);
        all_q.extend(q);
        all_l.extend(l);
    }
    let top1 = hit_l / counted.max(1) as f64;
    let gtop1 = hit_g / counted.max(1) as f64;
    let top1p = hit_lp / with_pos.max(1) as f64;
    let gtop1p = hit_gp / with_pos.max(1) as f64;
    let auc = roc_auc(&all_s, &all_l).unwrap_or(f64::NAN);
    let gauc = roc_auc(&all_q, &all_l).unwrap_or(f64::NAN);
    let accuracy = correct as f64 / all_l.len().max(1) as f64;
    println!(
        "{:<12} {:>7} {:>10} {:>10}",
        "kind", "scenes", "learned", "geometric"
    );
    for (name, k) in header.kinds.iter().zip(&per_kind) {
        if k[0] > 0.0 {
            println!(
                "{name:<12} {:>7} {:>10.3} {:>10.3}",
                k[0],
                k[1] / k[0],
                k[2] / k[0]
            );
        }
    }
    println!(
        "test objects: {counted} scenes ({with_pos} with a positive candidate), {} candidates",
        all_l.len()
    );
    println!(
        "top-1 precision: learned {top1:.3}, geometric {gtop1:.3} (target >= 0.95 and above geometric)"
    );
    let confident_top1 = confident_hit / confident.max(1) as f64;
    println!(
        "top-1 precision where the best candidate scores >= 0.5: {confident_top1:.3} ({confident} of {counted} scenes)"
    );
    println!(
        "ROC AUC: learned {auc:.4}, geometric {gauc:.4}; learned accuracy at 0.5: {accuracy:.3}"
    );
    println!(
        "inference: {per_candidate_ms:.4} ms per candidate (encode + CNN; CNN alone {forward_ms:.4} ms), one thread (target <= 0.2 ms)"
    );
    println!(
        "{{\"per_candidate_ms\":{per_candidate_ms:.4},\"forward_ms\":{forward_ms:.4},\"top1_precision\":{top1:.4},\"geometric_top1_precision\":{gtop1:.4},\"top1_precision_scenes_with_positive\":{top1p:.4},\"geometric_top1_precision_scenes_with_positive\":{gtop1p:.4},\"auc\":{auc:.4},\"geometric_auc\":{gauc:.4},\"accuracy\":{accuracy:.4},\"scenes\":{counted},\"candidates\":{}}}",
        all_l.len()
    );
}
