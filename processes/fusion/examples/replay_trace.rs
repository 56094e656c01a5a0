//! Replays a pipeline recording's depth and label frames into a fresh in-memory map, through
//! the same pairing engine and label rule as the fusion process, and traces the map labels
//! of one region frame by frame: how an object ended up under the label it has.
//!
//!     cargo run --release -p fusion --example replay_trace -- RECORDING.mcap FUSION_TOML \
//!         XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX [EVERY]
//!
//! The region is a world-frame box (m). Per labelled frame (every EVERY-th, default 1, and
//! always when the region's majority label changes), one line: the frame, the region's
//! surface voxels by map label, and the frame's matching for the segments that touched it
//! (`s -> label`, new labels, merges). Topics `/depth`, `/labels`, `/operator_commands`
//! (areas of interest and resets), in log-time order; the log time is the engine's clock.
use anyhow::{Context, bail};
use fusion::config::FusionConfig;
use fusion::engine::{DepthInput, Engine, LabelInput};
use fusion::math::Sphere;
use fusion::tsdf::TsdfMap;
use shared_types::{DepthFrame, LabelFrame, OperatorCommand, OperatorCommandKind};
use std::collections::BTreeMap;

/// A message struct of the recording, rebuilt from its (possibly trailing-trimmed) raw bytes.
fn rebuild<T: bytemuck::Pod + bytemuck::Zeroable>(data: &[u8]) -> anyhow::Result<Box<T>> {
    let mut m: Box<T> = bytemuck::zeroed_box();
    let dst = bytemuck::bytes_of_mut(&mut *m);
    if data.len() > dst.len() {
        bail!("{} bytes for a {}-byte message", data.len(), dst.len());
    }
    dst[..data.len()].copy_from_slice(data);
    Ok(m)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        args.len() >= 4,
        "usage: replay_trace RECORDING.mcap FUSION_TOML XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX [EVERY]"
    );
    let path = std::path::Path::new(&args[2]);
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", args[2]))?;
    let config: FusionConfig = transport::config::parse_toml(&text, path)?;
    let params = config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", args[2]))?;
    let b: Vec<f32> = args[3]
        .split(',')
        .map(|v| v.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .context("region: six numbers")?;
    anyhow::ensure!(b.len() == 6, "region: six numbers, found {}", b.len());
    let every: u64 = args.get(4).map_or(Ok(1), |s| s.parse())?;
    anyhow::ensure!(every >= 1, "EVERY must be at least 1");
    let bytes = std::fs::read(&args[1]).with_context(|| format!("reading {}", args[1]))?;

    let map = TsdfMap::in_memory(params, config.tsdf.block_capacity)?;
    let mut engine = Engine::new(map, config.sync);
    let mut frame = 0u64;
    let mut last_major = 0u32;
    let trace_stats = std::env::var_os("REPLAY_STATS").is_some();
    let mut report = |map: &TsdfMap, o: fusion::engine::Outcome| {
        let seq = o.depth_sequence;
        frame += 1;
        if trace_stats {
            println!("frame {frame} {:?} {:?}", o.kind, o.stats);
        }
        let hist = region_labels(map, &b);
        let major = hist.iter().max_by_key(|e| e.1).map_or(0, |e| *e.0);
        if !frame.is_multiple_of(every) && major == last_major {
            return;
        }
        last_major = major;
        let m = map.last_matching();
        let touching: Vec<String> = m
            .assignment
            .iter()
            .filter(|(_, l)| hist.contains_key(l))
            .map(|(s, l)| format!("{s}->{l}"))
            .collect();
        println!(
            "frame {frame} depth_seq {seq}: region labels {hist:?} | matched {} | new {} | merges {:?}",
            touching.join(" "),
            m.new_labels,
            m.merges
        );
    };
    let mut depth_count = 0u64;
    for msg in mcap::MessageStream::new(&bytes)? {
        let msg = msg?;
        let now_ms = msg.log_time / 1_000_000;
        match msg.channel.topic.as_str() {
            "/depth" => {
                let f: Box<DepthFrame> = rebuild(&msg.data)?;
                depth_count += 1;
                match DepthInput::from_message(&f) {
                    Ok(input) => engine.on_depth(&input, now_ms, &mut |map, o| report(map, o)),
                    Err(e) => eprintln!("depth frame {} skipped: {e}", f.header.sequence),
                }
            }
            "/labels" => {
                let f: Box<LabelFrame> = rebuild(&msg.data)?;
                match LabelInput::from_message(&f) {
                    Ok(input) => engine.on_labels(&input, now_ms, &mut |map, o| report(map, o)),
                    Err(e) => eprintln!("label frame {} skipped: {e}", f.header.sequence),
                }
            }
            "/operator_commands" => {
                let c: Box<OperatorCommand> = rebuild(&msg.data)?;
                match c.kind() {
                    Ok(OperatorCommandKind::SetAreaOfInterest) => {
                        println!("area of interest {:?} r {}", c.aoi_center_m, c.aoi_radius_m);
                        engine.map_mut().set_area_of_interest(Some(Sphere {
                            center: c.aoi_center_m.map(|v| v as f32),
                            radius: c.aoi_radius_m as f32,
                        }));
                    }
                    Ok(OperatorCommandKind::Reset) => {
                        engine.map_mut().reset();
                        engine.clear_cache();
                    }
                    _ => {}
                }
            }
            _ => {}
        }
        engine.on_tick(now_ms, &mut |map, o| report(map, o));
    }
    engine.flush(&mut |map, o| report(map, o));
    println!(
        "{depth_count} depth frames; final region labels {:?}",
        region_labels(engine.map(), &b)
    );
    let mut segments = Vec::new();
    engine
        .map()
        .segments(&mut Default::default(), &mut segments);
    for s in &segments {
        println!(
            "segment {} voxels {} box {:.3?} .. {:.3?} centroid {:.3?}",
            s.id, s.voxel_count, s.bbox_min_m, s.bbox_max_m, s.centroid_m
        );
    }
    Ok(())
}

/// Surface voxels of the map inside the box `b`, by label.
fn region_labels(map: &TsdfMap, b: &[f32]) -> BTreeMap<u32, usize> {
    let mut hist = BTreeMap::new();
    for slot in 0..map.slot_count() {
        let block = map.block(slot);
        let c = block.block_index;
        let bb = map.block_aabb(c);
        if bb.max[0] < b[0] || bb.min[0] > b[3] || bb.max[1] < b[1] || bb.min[1] > b[4] {
            continue;
        }
        if bb.max[2] < b[2] || bb.min[2] > b[5] {
            continue;
        }
        for (i, v) in block.voxels.iter().enumerate() {
            if !map.is_surface_voxel(v) {
                continue;
            }
            let (x, y, z) = (i % 8, (i / 8) % 8, i / 64);
            let p = map.voxel_center(c, x, y, z);
            if (0..3).all(|k| p[k] >= b[k] && p[k] <= b[k + 3]) {
                *hist.entry(v.label).or_insert(0) += 1;
            }
        }
    }
    hist
}
