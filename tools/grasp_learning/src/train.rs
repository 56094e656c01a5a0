//! The grasp CNN in candle (CPU), its training and its export to the model file that
//! grasp_detection's hand-written forward pass reads (see `grasp_detection::classifier`).

use std::collections::BTreeMap;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{Conv2d, Conv2dConfig, Linear, Optimizer, VarBuilder, VarMap};
use grasp_detection::classifier::MODEL_FORMAT;
use grasp_detection::grasp_image::{CHANNELS, IMAGE_LEN, IMAGE_SIZE, ImageVolume};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Named weights: name → (shape, values), as in the model file.
pub type Weights = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Layer widths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Arch {
    /// Channels of the first convolution.
    pub c1: usize,
    /// Channels of the second convolution.
    pub c2: usize,
    /// Hidden units of the dense layer.
    pub hidden: usize,
}

impl Default for Arch {
    fn default() -> Self {
        Self {
            c1: 8,
            c2: 16,
            hidden: 32,
        }
    }
}

impl Arch {
    fn flat(&self) -> usize {
        let s1 = (IMAGE_SIZE - 2) / 2;
        let s2 = (s1 - 2) / 2;
        self.c2 * s2 * s2
    }
}

/// The network: conv 3×3 → ReLU → pool 2 → conv 3×3 → ReLU → pool 2 → dense → ReLU → dense.
#[derive(Debug)]
pub struct Net {
    conv1: Conv2d,
    conv2: Conv2d,
    fc1: Linear,
    fc2: Linear,
}

impl Net {
    /// Creates the layers in `vb` (names as in the model file).
    pub fn new(vb: VarBuilder, arch: Arch) -> candle_core::Result<Self> {
        let cfg = Conv2dConfig::default();
        Ok(Self {
            conv1: candle_nn::conv2d(CHANNELS, arch.c1, 3, cfg, vb.pp("conv1"))?,
            conv2: candle_nn::conv2d(arch.c1, arch.c2, 3, cfg, vb.pp("conv2"))?,
            fc1: candle_nn::linear(arch.flat(), arch.hidden, vb.pp("fc1"))?,
            fc2: candle_nn::linear(arch.hidden, 1, vb.pp("fc2"))?,
        })
    }

    /// Logits `[B, 1]` of images `[B, C, S, S]`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let x = self.conv1.forward(x)?.relu()?.max_pool2d(2)?;
        let x = self.conv2.forward(&x)?.relu()?.max_pool2d(2)?;
        let x = x.flatten_from(1)?;
        let x = self.fc1.forward(&x)?.relu()?;
        self.fc2.forward(&x)
    }
}

/// Mean binary cross-entropy of `logits` against the 0/1 `targets`, in the form that stays
/// finite for any logit: `max(x, 0) - x y + ln(1 + e^-|x|)`. (candle's
/// `binary_cross_entropy_with_logit` takes the sigmoid first and then its logarithms: once a
/// logit passes about 17 the sigmoid rounds to 1 in f32, `ln(1 - 1)` is `-inf`, `0 · -inf` is
/// NaN, and one such sample turns every weight into NaN; with 92 % positives it happened in
/// epoch 5.)
pub fn bce_with_logits(logits: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
    per_sample_bce(logits, targets)?.mean_all()
}

/// [`bce_with_logits`] weighted: `Σ w l / Σ w`.
pub fn weighted_bce_with_logits(
    logits: &Tensor,
    targets: &Tensor,
    weights: &Tensor,
) -> candle_core::Result<Tensor> {
    (per_sample_bce(logits, targets)? * weights)?.sum_all()?
        / f64::from(weights.sum_all()?.to_scalar::<f32>()?)
}

fn per_sample_bce(logits: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
    let softplus_neg_abs = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    (logits.relu()? - (logits * targets)?)? + softplus_neg_abs
}

/// How the training samples weigh in the loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    /// Every candidate the same.
    Candidate,
    /// Every scene the same: a candidate weighs `1 / (candidates in its scene)`, scaled to a
    /// mean of 1. The target metric, top-1 precision, counts scenes; a ring yields about a
    /// tenth of a can's candidates and would otherwise hardly count.
    Scene,
}

/// Loss weights of the samples `train` (indices into `scene`) under `w`, mean 1.
pub fn sample_weights(w: Weighting, train: &[usize], scene: &[u32]) -> Vec<f32> {
    match w {
        Weighting::Candidate => vec![1.0; train.len()],
        Weighting::Scene => {
            let mut count: BTreeMap<u32, usize> = BTreeMap::new();
            for &i in train {
                *count.entry(scene[i]).or_default() += 1;
            }
            let mean = train.len() as f64 / count.len().max(1) as f64;
            train
                .iter()
                .map(|&i| (mean / count[&scene[i]] as f64) as f32)
                .collect()
        }
    }
}

/// Seeded He-uniform weights, zero biases (candle's own initialiser is not seedable).
pub fn init_weights(varmap: &VarMap, rng: &mut ChaCha8Rng) -> candle_core::Result<()> {
    let data = varmap.data().lock().expect("varmap lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let vals: Vec<f32> = if name.ends_with("weight") {
            let fan_in: usize = dims[1..].iter().product();
            let b = (6.0 / fan_in as f64).sqrt() as f32;
            (0..n).map(|_| rng.random_range(-b..b)).collect()
        } else {
            vec![0.0; n]
        };
        var.set(&Tensor::from_vec(vals, dims, &Device::Cpu)?)?;
    }
    Ok(())
}

/// The images of `idx` as a `[B, C, S, S]` tensor (bytes / 255).
pub fn batch(images: &[u8], idx: &[usize]) -> candle_core::Result<Tensor> {
    let mut v = Vec::with_capacity(idx.len() * IMAGE_LEN);
    for &i in idx {
        v.extend(
            images[i * IMAGE_LEN..(i + 1) * IMAGE_LEN]
                .iter()
                .map(|&b| f32::from(b) / 255.0),
        );
    }
    Tensor::from_vec(
        v,
        (idx.len(), CHANNELS, IMAGE_SIZE, IMAGE_SIZE),
        &Device::Cpu,
    )
}

/// Logits of the samples `idx`.
pub fn predict(net: &Net, images: &[u8], idx: &[usize]) -> candle_core::Result<Vec<f32>> {
    let mut out = Vec::with_capacity(idx.len());
    for chunk in idx.chunks(1024) {
        let l = net.forward(&batch(images, chunk)?)?.flatten_all()?;
        out.extend(l.to_vec1::<f32>()?);
    }
    Ok(out)
}

/// Training settings.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainConfig {
    /// Seed of the initial weights and the batch order.
    pub seed: u64,
    /// Most epochs.
    pub epochs: usize,
    /// Batch size.
    pub batch: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Stop starting epochs after this many minutes.
    pub max_minutes: f64,
    /// Layer widths.
    pub arch: Arch,
    /// Loss weights of the samples.
    pub weighting: Weighting,
}

/// One epoch's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpochLog {
    /// Epoch, from 1.
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Validation ROC AUC.
    pub val_auc: f64,
    /// Validation top-1 precision.
    pub val_top1: f64,
    /// Seconds since the start of training.
    pub elapsed_s: f64,
}

/// The samples of a data set, by sample index.
#[derive(Debug, Clone, Copy)]
pub struct Samples<'a> {
    /// Grasp images, `IMAGE_LEN` bytes each.
    pub images: &'a [u8],
    /// Labels.
    pub labels: &'a [bool],
    /// Scene of each sample.
    pub scene: &'a [u32],
}

/// Trains on `train` and keeps the weights of the epoch with the best validation AUC;
/// `eval_val(logits)` gives (AUC, top-1) for the validation samples `val`.
pub fn train(
    cfg: &TrainConfig,
    data: &Samples<'_>,
    train: &[usize],
    val: &[usize],
    eval_val: &dyn Fn(&[f32]) -> (f64, f64),
    log: &dyn Fn(&EpochLog),
) -> anyhow::Result<(Weights, Vec<EpochLog>)> {
    let t0 = std::time::Instant::now();
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let net = Net::new(vb, cfg.arch)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    init_weights(&varmap, &mut rng)?;
    let mut opt = candle_nn::AdamW::new(
        varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: cfg.lr,
            weight_decay: cfg.weight_decay,
            ..Default::default()
        },
    )?;
    let Samples {
        images,
        labels,
        scene,
    } = *data;
    let w = sample_weights(cfg.weighting, train, scene);
    // Positions into `train` (and `w`), shuffled per epoch.
    let mut order: Vec<usize> = (0..train.len()).collect();
    let mut best: Option<(f64, Weights)> = None;
    let mut logs = Vec::new();
    for epoch in 1..=cfg.epochs {
        if t0.elapsed().as_secs_f64() > cfg.max_minutes * 60.0 {
            break;
        }
        // Cosine decay of the learning rate over the planned epochs.
        let frac = (epoch - 1) as f64 / cfg.epochs as f64;
        opt.set_learning_rate(cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos()));
        order.shuffle(&mut rng);
        let (mut sum, mut n) = (0.0, 0usize);
        for pos in order.chunks(cfg.batch) {
            let chunk: Vec<usize> = pos.iter().map(|&k| train[k]).collect();
            let x = batch(images, &chunk)?;
            let y: Vec<f32> = chunk
                .iter()
                .map(|&i| f32::from(u8::from(labels[i])))
                .collect();
            let y = Tensor::from_vec(y, (chunk.len(), 1), &Device::Cpu)?;
            let logits = net.forward(&x)?;
            let loss = match cfg.weighting {
                Weighting::Candidate => bce_with_logits(&logits, &y)?,
                Weighting::Scene => {
                    let wb: Vec<f32> = pos.iter().map(|&k| w[k]).collect();
                    let wb = Tensor::from_vec(wb, (chunk.len(), 1), &Device::Cpu)?;
                    weighted_bce_with_logits(&logits, &y, &wb)?
                }
            };
            opt.backward_step(&loss)?;
            sum += f64::from(loss.to_scalar::<f32>()?) * chunk.len() as f64;
            n += chunk.len();
        }
        let (val_auc, val_top1) = eval_val(&predict(&net, images, val)?);
        let e = EpochLog {
            epoch,
            train_loss: sum / n.max(1) as f64,
            val_auc,
            val_top1,
            elapsed_s: t0.elapsed().as_secs_f64(),
        };
        log(&e);
        if best.as_ref().is_none_or(|(b, _)| val_auc > *b) {
            best = Some((val_auc, snapshot(&varmap)?));
        }
        logs.push(e);
    }
    let (_, weights) = best.ok_or_else(|| anyhow::anyhow!("no epoch ran"))?;
    Ok((weights, logs))
}

/// The variables' current values by name.
pub fn snapshot(varmap: &VarMap) -> candle_core::Result<Weights> {
    let data = varmap.data().lock().expect("varmap lock");
    let mut out = BTreeMap::new();
    for (name, var) in data.iter() {
        let t: &Var = var;
        out.insert(
            name.clone(),
            (t.dims().to_vec(), t.flatten_all()?.to_vec1::<f32>()?),
        );
    }
    Ok(out)
}

/// A network with the given weights (for evaluation and the parity test).
pub fn net_from_weights(weights: &Weights, arch: Arch) -> candle_core::Result<Net> {
    let mut map = std::collections::HashMap::new();
    for (name, (dims, vals)) in weights {
        map.insert(
            name.clone(),
            Tensor::from_vec(vals.clone(), dims.clone(), &Device::Cpu)?,
        );
    }
    Net::new(
        VarBuilder::from_tensors(map, DType::F32, &Device::Cpu),
        arch,
    )
}

/// The model file: safetensors with `F32` tensors and string metadata (`format`, `volume`
/// and whatever `extra` holds).
pub fn to_safetensors(
    weights: &Weights,
    volume: &ImageVolume,
    extra: &BTreeMap<String, String>,
) -> anyhow::Result<Vec<u8>> {
    let mut header = serde_json::Map::new();
    let mut meta = serde_json::Map::new();
    meta.insert("format".into(), MODEL_FORMAT.into());
    meta.insert("volume".into(), serde_json::to_string(volume)?.into());
    for (k, v) in extra {
        meta.insert(k.clone(), v.clone().into());
    }
    header.insert("__metadata__".into(), meta.into());
    let mut data = Vec::new();
    for (name, (dims, vals)) in weights {
        let start = data.len();
        for v in vals {
            data.extend_from_slice(&v.to_le_bytes());
        }
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": "F32", "shape": dims, "data_offsets": [start, data.len()]}),
        );
    }
    let mut h = serde_json::to_vec(&serde_json::Value::Object(header))?;
    while h.len() % 8 != 0 {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + data.len());
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(&data);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loss_matches_the_definition_and_stays_finite_for_saturated_logits() {
        let t = |v: &[f32]| Tensor::from_slice(v, v.len(), &Device::Cpu).unwrap();
        let loss = |x: &[f32], y: &[f32]| {
            bce_with_logits(&t(x), &t(y))
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        let (x, y) = ([-2.0f32, 0.5, 3.0], [0.0f32, 1.0, 1.0]);
        let want = x
            .iter()
            .zip(&y)
            .map(|(&x, &y)| {
                let s = 1.0 / (1.0 + (-f64::from(x)).exp());
                -(f64::from(y) * s.ln() + (1.0 - f64::from(y)) * (1.0 - s).ln())
            })
            .sum::<f64>()
            / 3.0;
        assert!((f64::from(loss(&x, &y)) - want).abs() < 1e-6);
        // A confident right answer costs nothing, a confident wrong one its margin.
        assert!(loss(&[100.0], &[1.0]).abs() < 1e-6);
        assert!((loss(&[100.0], &[0.0]) - 100.0).abs() < 1e-3);
        assert!((loss(&[-100.0], &[1.0]) - 100.0).abs() < 1e-3);
        let naive =
            candle_nn::loss::binary_cross_entropy_with_logit(&t(&[100.0]), &t(&[1.0])).unwrap();
        assert!(
            naive.to_scalar::<f32>().unwrap().is_nan(),
            "candle's form is NaN here"
        );
    }
}
