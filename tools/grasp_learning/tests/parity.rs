//! The hand-written forward pass of grasp_detection gives candle's output on the committed
//! model, for fixed random images and for real grasp images of the committed test set.

use std::collections::BTreeMap;

use candle_core::Device;
use grasp_detection::classifier::{CnnScratch, EMBEDDED_MODEL, GraspCnn};
use grasp_detection::grasp_image::{EncodeScratch, GraspImageEncoder, IMAGE_LEN};
use grasp_detection::grasp_set::read_set;
use grasp_learning::train::{Arch, batch, net_from_weights};
use rand::{Rng, SeedableRng};

#[test]
fn rust_inference_matches_candle() {
    let tensors = candle_core::safetensors::load_buffer(EMBEDDED_MODEL, &Device::Cpu).unwrap();
    let mut weights = BTreeMap::new();
    for (name, t) in &tensors {
        weights.insert(
            name.clone(),
            (
                t.dims().to_vec(),
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            ),
        );
    }
    let arch = Arch {
        c1: weights["conv1.weight"].0[0],
        c2: weights["conv2.weight"].0[0],
        hidden: weights["fc1.weight"].0[0],
    };
    let net = net_from_weights(&weights, arch).unwrap();
    let cnn = GraspCnn::embedded().unwrap();

    // 16 random images, then 16 real ones from the first test scene.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut bytes: Vec<u8> = (0..16 * IMAGE_LEN).map(|_| rng.random()).collect();
    let set = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../processes/grasp_detection/models/test_set.bin"
    ))
    .unwrap();
    let (header, scenes) = read_set(&set).unwrap();
    let s = &scenes[0];
    let enc = GraspImageEncoder::from_downsampled(
        s.points.clone(),
        &s.viewpoint,
        header.nn_radius,
        cnn.volume(),
    );
    let mut img = vec![0.0f32; IMAGE_LEN];
    let mut es = EncodeScratch::default();
    for c in s.candidates.iter().take(16) {
        enc.encode(&c.pose, &mut img, &mut es);
        bytes.extend(img.iter().map(|&v| (v * 255.0).round() as u8));
    }
    let n = bytes.len() / IMAGE_LEN;
    let idx: Vec<usize> = (0..n).collect();
    let x = batch(&bytes, &idx).unwrap();
    let candle_out = net
        .forward(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let mut scratch = CnnScratch::default();
    for (i, want) in candle_out.iter().enumerate() {
        let image: Vec<f32> = bytes[i * IMAGE_LEN..(i + 1) * IMAGE_LEN]
            .iter()
            .map(|&b| f32::from(b) / 255.0)
            .collect();
        let got = cnn.logit(&image, &mut scratch);
        assert!(
            (got - want).abs() <= 1e-4 * want.abs().max(1.0),
            "image {i}: rust {got} vs candle {want}"
        );
    }
}
