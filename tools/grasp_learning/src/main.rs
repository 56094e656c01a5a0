//! `grasp_learning`: generate simulated grasp data, train the grasp CNN, export it.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use grasp_detection::config::GraspConfig;
use grasp_detection::free_space::FreeSpaceParams;
use grasp_detection::grasp_image::{IMAGE_LEN, ImageVolume};
use grasp_detection::grasp_set::{SetHeader, write_set};
use grasp_detection::hand::DetectParams;
use grasp_learning::datagen::{self, GenConfig, QUANTUM_M, SAMPLE_META_LEN, SPLITS};
use grasp_learning::eval::{Metrics, best_threshold, metrics};
use grasp_learning::scenes::KINDS;
use grasp_learning::train::{self, Arch, TrainConfig, Weighting};
use grasp_learning::truth::LABEL_RULE;

/// Learned grasp quality for grasp_detection (issue #10).
///
/// Typical use, from the repository root (the committed model was made this way):
///
///   cargo run --release -p grasp_learning -- generate --seed 1 --objects 500 --out target/grasp_data
///
///   cargo run --release -p grasp_learning -- train --data target/grasp_data --seed 1
///
/// `generate` renders random scenes with camera ingest's simulated D435 (noise model on),
/// runs grasp_detection's candidate sampler on the target object's points, labels every
/// candidate on the true geometry and writes grasp images; the held-out test objects also go
/// to `processes/grasp_detection/models/test_set.bin` (read by the `classify` benchmark).
/// `train` trains the CNN with candle on the CPU and writes
/// `processes/grasp_detection/models/grasp_cnn.safetensors` and its manifest.
#[derive(Parser, Debug)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Generate a data set: scenes, candidates, labels, grasp images.
    ///
    /// Writes into --out: images.u8 (IMAGE_LEN bytes per sample, value = byte / 255),
    /// samples.bin (16 bytes per sample: label, split, kind, 0, scene u32, object u32,
    /// geometric q_gpd f32), dataset.json (settings, sizes, class balance, label outcomes).
    /// Splits are by object: 70 % train, 15 % validation, 15 % test.
    Generate {
        /// Seed of everything (scenes, noise, sampler, subsets, splits).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Distinct objects.
        #[arg(long, default_value_t = 1000)]
        objects: usize,
        /// Scenes per object (other pose, clutter and views).
        #[arg(long, default_value_t = 2)]
        views_per_object: usize,
        /// Candidates kept per scene (seeded subset).
        #[arg(long, default_value_t = 150)]
        max_candidates: usize,
        /// Samples of the candidate sampler per scene (the pipeline uses 500).
        #[arg(long, default_value_t = 250)]
        samples: usize,
        /// Share of scenes fused from three views, else one view. 1: the pipeline detects
        /// grasps only in a map explored from at least `min_views` (3) view poses.
        #[arg(long, default_value_t = 1.0)]
        fused_share: f64,
        /// Azimuth between the fused views, degrees. 70: the operator's next-best-view
        /// exploration of clutter-scene targets placed its oblique views 117-138 degrees
        /// apart in azimuth (`operator coverage --views 3 --candidates 10`); 40 was the old
        /// default.
        #[arg(long, default_value_t = 70.0)]
        view_spread_deg: f64,
        /// Keep the hands whose fingers reach into space no view saw free (by default they
        /// are dropped when the config's `[free_space] enabled`, as the pipeline drops them).
        #[arg(long)]
        keep_unseen: bool,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Where to write the held-out test objects' scenes.
        #[arg(long, default_value = "processes/grasp_detection/models/test_set.bin")]
        test_set: PathBuf,
        /// Do not write the test objects' scenes (a trial data set leaves the committed one).
        #[arg(long)]
        no_test_set: bool,
        /// Grasp detection's config: its `[hand]` and `[detect]` (pre-shape margin included)
        /// are the sampler's and the labelled hand's, so the data matches what the pipeline
        /// samples and executes (`--samples` replaces `num_samples`).
        #[arg(long, default_value = "config/grasp_detection.toml")]
        config: PathBuf,
    },
    /// Train the CNN on a generated data set and export it.
    ///
    /// Keeps the epoch with the best validation ROC AUC, reports test figures for the CNN and
    /// for the geometric Q_GPD on the same candidates, writes the model and a manifest.
    Train {
        /// Folder written by `generate`.
        #[arg(long)]
        data: PathBuf,
        /// Seed of the initial weights and the batch order.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Epochs.
        #[arg(long, default_value_t = 16)]
        epochs: usize,
        /// Batch size.
        #[arg(long, default_value_t = 128)]
        batch: usize,
        /// AdamW learning rate (cosine decay over the epochs).
        #[arg(long, default_value_t = 2e-3)]
        lr: f64,
        /// Loss weights: `scene` gives every training scene the same weight (its candidates
        /// share it), `candidate` every candidate.
        #[arg(long, value_enum, default_value_t = Weighting::Candidate)]
        weighting: Weighting,
        /// Start no epoch after this many minutes.
        #[arg(long, default_value_t = 25.0)]
        max_minutes: f64,
        /// Model file to write.
        #[arg(
            long,
            default_value = "processes/grasp_detection/models/grasp_cnn.safetensors"
        )]
        out: PathBuf,
        /// Manifest to write.
        #[arg(
            long,
            default_value = "processes/grasp_detection/models/grasp_cnn.manifest.json"
        )]
        manifest: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    match try_main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("grasp_learning: error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}

fn try_main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Generate {
            seed,
            objects,
            views_per_object,
            max_candidates,
            samples,
            fused_share,
            view_spread_deg,
            keep_unseen,
            threads,
            out,
            test_set,
            no_test_set,
            config,
        } => {
            if objects < 7 || views_per_object == 0 {
                bail!("need at least 7 objects and one view per object");
            }
            let grasp_config = GraspConfig::load(Some(&config))
                .with_context(|| format!("grasp detection config {}", config.display()))?;
            let hand = grasp_config.hand;
            let cfg = GenConfig {
                seed,
                objects,
                views_per_object,
                max_candidates,
                fused_share,
                view_spread_deg,
                free_space: FreeSpaceParams {
                    enabled: grasp_config.free_space.enabled && !keep_unseen,
                    ..grasp_config.free_space
                },
                hand,
                params: DetectParams {
                    num_samples: samples,
                    ..grasp_config.detect.clone()
                },
                threads,
            };
            let t0 = Instant::now();
            let scenes = datagen::generate_all(&cfg, &|d, n| {
                if d % 50 == 0 || d == n {
                    eprintln!(
                        "generate: {d}/{n} scenes, {:.0} s",
                        t0.elapsed().as_secs_f64()
                    );
                }
            })?;
            let gen_s = t0.elapsed().as_secs_f64();
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut images = std::io::BufWriter::new(
                std::fs::File::create(out.join("images.u8")).context("images.u8")?,
            );
            let mut meta = Vec::new();
            // scenes, samples, positives, scenes with candidates, scenes with a positive
            let mut per_split = [[0usize; 5]; 3];
            let mut outcomes = [0usize; 5];
            let mut per_kind = vec![[0usize; 2]; KINDS.len()];
            let mut objects_seen = [
                std::collections::BTreeSet::new(),
                Default::default(),
                Default::default(),
            ];
            for s in &scenes {
                images.write_all(&s.images)?;
                datagen::write_meta(s, &mut meta);
                let sp = s.split as usize;
                per_split[sp][0] += 1;
                per_split[sp][1] += s.record.candidates.len();
                let pos = s.record.candidates.iter().filter(|c| c.label).count();
                per_split[sp][2] += pos;
                per_split[sp][3] += usize::from(!s.record.candidates.is_empty());
                per_split[sp][4] += usize::from(pos > 0);
                objects_seen[sp].insert(s.record.object);
                per_kind[s.record.kind as usize][0] += s.record.candidates.len();
                per_kind[s.record.kind as usize][1] += pos;
                for (a, b) in outcomes.iter_mut().zip(s.outcomes) {
                    *a += b;
                }
            }
            images.flush()?;
            std::fs::write(out.join("samples.bin"), &meta)?;
            let total: usize = per_split.iter().map(|s| s[1]).sum();
            let positives: usize = per_split.iter().map(|s| s[2]).sum();
            let split_json: serde_json::Map<String, serde_json::Value> = SPLITS
                .iter()
                .enumerate()
                .map(|(i, name)| {
                    let s = per_split[i];
                    (
                        name.to_string(),
                        serde_json::json!({
                            "objects": objects_seen[i].len(),
                            "scenes": s[0],
                            "samples": s[1],
                            "positives": s[2],
                            "positive_share": s[2] as f64 / s[1].max(1) as f64,
                            "scenes_with_candidates": s[3],
                            "scenes_with_positive": s[4],
                        }),
                    )
                })
                .collect();
            let kinds_json: serde_json::Map<String, serde_json::Value> = KINDS
                .iter()
                .zip(&per_kind)
                .map(|(k, c)| {
                    (
                        k.to_string(),
                        serde_json::json!({"samples": c[0], "positives": c[1]}),
                    )
                })
                .collect();
            let summary = serde_json::json!({
                "seed": seed,
                "objects": objects,
                "views_per_object": views_per_object,
                "scenes_generated": scenes.len(),
                "scenes_requested": objects * views_per_object,
                "max_candidates": max_candidates,
                "num_samples": samples,
                "fused_share": fused_share,
                "view_spread_deg": view_spread_deg,
                "free_space": serde_json::to_value(cfg.free_space)?,
                "samples": total,
                "positives": positives,
                "positive_share": positives as f64 / total.max(1) as f64,
                "outcomes": {"positive": outcomes[0], "collision": outcomes[1], "other_object_between_fingers": outcomes[2], "empty": outcomes[3], "friction_cone": outcomes[4]},
                "splits": split_json,
                "kinds": kinds_json,
                "kind_names": KINDS,
                "image_len": IMAGE_LEN,
                "volume": ImageVolume::for_hand(&hand),
                "config": config.display().to_string(),
                "detect": cfg.params,
                "hand": hand,
                "voxel_size": cfg.params.voxel_size,
                "nn_radius": cfg.params.nn_radius,
                "label_rule": LABEL_RULE,
                "generation_s": gen_s,
                "threads": threads,
            });
            std::fs::write(
                out.join("dataset.json"),
                serde_json::to_string_pretty(&summary)?,
            )?;
            if !no_test_set {
                let header = SetHeader {
                    seed,
                    split: "test".into(),
                    quantum_m: QUANTUM_M,
                    voxel_size: cfg.params.voxel_size,
                    nn_radius: cfg.params.nn_radius,
                    volume: ImageVolume::for_hand(&hand),
                    kinds: KINDS.iter().map(|k| k.to_string()).collect(),
                    label_rule: LABEL_RULE.into(),
                };
                let test: Vec<_> = scenes
                    .iter()
                    .filter(|s| s.split == 2)
                    .map(|s| s.record.clone())
                    .collect();
                let bytes = write_set(&header, &test)?;
                std::fs::write(&test_set, &bytes)
                    .with_context(|| format!("writing {}", test_set.display()))?;
                eprintln!(
                    "generate: test set of {} scenes ({} bytes) in {}",
                    test.len(),
                    bytes.len(),
                    test_set.display()
                );
            }
            println!("{}", serde_json::to_string(&summary)?);
        }
        Command::Train {
            data,
            seed,
            epochs,
            batch,
            lr,
            weighting,
            max_minutes,
            out,
            manifest,
        } => {
            let images = std::fs::read(data.join("images.u8"))
                .with_context(|| format!("reading {}/images.u8", data.display()))?;
            let meta = std::fs::read(data.join("samples.bin"))
                .with_context(|| format!("reading {}/samples.bin", data.display()))?;
            let dataset: serde_json::Value = serde_json::from_slice(
                &std::fs::read(data.join("dataset.json")).context("dataset.json")?,
            )?;
            let n = meta.len() / SAMPLE_META_LEN;
            if images.len() != n * IMAGE_LEN {
                bail!("images.u8 holds {} bytes for {n} samples", images.len());
            }
            let mut labels = Vec::with_capacity(n);
            let mut split = Vec::with_capacity(n);
            let mut scene = Vec::with_capacity(n);
            let mut q_gpd = Vec::with_capacity(n);
            for m in meta.chunks_exact(SAMPLE_META_LEN) {
                labels.push(m[0] != 0);
                split.push(m[1]);
                scene.push(u32::from_le_bytes(m[4..8].try_into()?));
                q_gpd.push(f64::from(f32::from_le_bytes(m[12..16].try_into()?)));
            }
            let of = |s: u8| -> Vec<usize> { (0..n).filter(|&i| split[i] == s).collect() };
            let (tr, va, te) = (of(0), of(1), of(2));
            eprintln!(
                "train: {} train, {} validation, {} test samples",
                tr.len(),
                va.len(),
                te.len()
            );
            let cfg = TrainConfig {
                seed,
                epochs,
                batch,
                lr,
                weight_decay: 1e-4,
                max_minutes,
                arch: Arch::default(),
                weighting,
            };
            let samples = train::Samples {
                images: &images,
                labels: &labels,
                scene: &scene,
            };
            let t0 = Instant::now();
            let eval_val = |logits: &[f32]| {
                let s: Vec<f64> = logits.iter().map(|&l| f64::from(l)).collect();
                let m = metrics(&va, &s, &labels, &scene, 0.0);
                (m.auc, m.top1_precision)
            };
            let (weights, logs) = train::train(&cfg, &samples, &tr, &va, &eval_val, &|e| {
                eprintln!(
                    "train: epoch {:>2} loss {:.4} val AUC {:.4} val top-1 {:.3} ({:.0} s)",
                    e.epoch, e.train_loss, e.val_auc, e.val_top1, e.elapsed_s
                )
            })?;
            let train_s = t0.elapsed().as_secs_f64();
            let net = train::net_from_weights(&weights, cfg.arch)?;
            let logit_te: Vec<f64> = train::predict(&net, &images, &te)?
                .into_iter()
                .map(f64::from)
                .collect();
            let learned = metrics(&te, &logit_te, &labels, &scene, 0.0);
            let va_q: Vec<f64> = va.iter().map(|&i| q_gpd[i]).collect();
            let va_l: Vec<bool> = va.iter().map(|&i| labels[i]).collect();
            let thr = best_threshold(&va_q, &va_l);
            let te_q: Vec<f64> = te.iter().map(|&i| q_gpd[i]).collect();
            let geometric = metrics(&te, &te_q, &labels, &scene, thr);
            let show = |name: &str, m: &Metrics| {
                eprintln!(
                    "test {name:<9}: accuracy {:.3} (threshold {:.3}), top-1 precision {:.3} over {} scenes ({} with a positive), ROC AUC {:.4}",
                    m.accuracy,
                    m.threshold,
                    m.top1_precision,
                    m.scenes,
                    m.scenes_with_positive,
                    m.auc
                )
            };
            show("learned", &learned);
            show("geometric", &geometric);
            let best_epoch = logs
                .iter()
                .max_by(|a, b| a.val_auc.total_cmp(&b.val_auc))
                .map(|e| e.epoch);
            let man = serde_json::json!({
                "model": out.file_name().map(|f| f.to_string_lossy().to_string()),
                "format": grasp_detection::classifier::MODEL_FORMAT,
                "command": format!("cargo run --release -p grasp_learning -- generate --seed {} --objects {} --out {}; cargo run --release -p grasp_learning -- train --data {} --seed {seed} --epochs {epochs} --batch {batch} --lr {lr}", dataset["seed"], dataset["objects"], data.display(), data.display()),
                "data": dataset,
                "train": cfg,
                "epochs": logs,
                "best_epoch": best_epoch,
                "training_s": train_s,
                "training_threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
                "test": {"learned": learned, "geometric": geometric},
            });
            let mut extra = BTreeMap::new();
            extra.insert("data_seed".into(), dataset["seed"].to_string());
            extra.insert("train_seed".into(), seed.to_string());
            extra.insert("arch".into(), serde_json::to_string(&cfg.arch)?);
            extra.insert(
                "test_top1_precision".into(),
                format!("{:.4}", learned.top1_precision),
            );
            extra.insert("test_auc".into(), format!("{:.4}", learned.auc));
            let volume: ImageVolume =
                serde_json::from_value(dataset["volume"].clone()).context("dataset.json volume")?;
            let bytes = train::to_safetensors(&weights, &volume, &extra)?;
            std::fs::write(&out, &bytes).with_context(|| format!("writing {}", out.display()))?;
            std::fs::write(&manifest, serde_json::to_string_pretty(&man)?)
                .with_context(|| format!("writing {}", manifest.display()))?;
            eprintln!(
                "train: wrote {} ({} bytes) and {} in {train_s:.0} s",
                out.display(),
                bytes.len(),
                manifest.display()
            );
            println!(
                "{}",
                serde_json::json!({"training_s": train_s, "learned": learned, "geometric": geometric})
            );
        }
    }
    Ok(())
}
