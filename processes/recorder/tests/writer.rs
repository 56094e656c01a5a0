//! The recording writer on plain data: independent readers, chunk age, rotation, repair,
//! full disk.

mod common;

use std::ops::ControlFlow;
use std::time::Duration;

use common::*;
use recorder::config::{Compression, RecorderConfig};
use recorder::writer::Recording;

#[test]
fn python_mcap_and_foxglove_read_the_recording() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let dir = Scratch::new("py");
        let cfg = RecorderConfig {
            compression,
            ..config()
        };
        let mut rec = Recording::create(&dir.0, "test", "unit", cfg, channels()).unwrap();
        write_synthetic(&mut rec, 5);
        rec.add_dropped(0, 2);
        let files = rec.finish().unwrap();
        assert_eq!(files.len(), 1);
        let out = python_check(&[
            files[0].to_str().unwrap(),
            "--expect",
            "/depth=5",
            "--expect",
            "/labels=5",
            "--expect",
            "/health/camera_ingest=5",
            "--expect",
            "/depth/image=5",
            "--expect",
            "/depth/tf=5",
            "--expect",
            "/depth/calibration=5",
            "--expect",
            "/labels/image=5",
            "--require-foxglove",
        ]);
        let last: serde_json::Value =
            serde_json::from_str(out.trim().lines().last().unwrap()).unwrap();
        assert_eq!(last["raw_decoded"], 15, "{out}");
        assert_eq!(last["images_compared"], 5, "{out}");
        let info = recorder::info::info(&files[0]).unwrap();
        assert!(info.summary_present);
        assert_eq!(
            info.message_count, 40,
            "per frame: depth + 3 Foxglove, labels + 2 Foxglove, health"
        );
        assert_eq!(info.drops["/depth"], 2, "drops written into the metadata");
        let expect = match compression {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "",
        };
        assert_eq!(info.compressions, vec![expect.to_string()]);
    }
}

#[test]
fn an_old_chunk_is_closed_and_readable_before_the_file_is_finished() {
    let dir = Scratch::new("age");
    let cfg = RecorderConfig {
        chunk_max_age_ms: 50,
        ..config()
    };
    let mut rec = Recording::create(&dir.0, "test", "unit", cfg, channels()).unwrap();
    write_synthetic(&mut rec, 1);
    let path = rec.current_file().unwrap().to_path_buf();
    let before = std::fs::read(&path).unwrap();
    let n_before = count_messages(&before);
    std::thread::sleep(Duration::from_millis(60));
    rec.tick().unwrap();
    // As if the recorder were SIGKILLed now: the file on disk is unfinished but readable.
    let snapshot = std::fs::read(&path).unwrap();
    assert_eq!(n_before, 0, "nothing readable before the chunk closed");
    assert_eq!(count_messages(&snapshot), 8);
    let end = recorder::scan::scan(&snapshot, |_, _| ControlFlow::Continue(()));
    assert!(!end.finished && end.error.is_some());
    // Repair turns the snapshot into a finished file that the independent reader accepts.
    let broken = dir.0.join("killed.mcap");
    std::fs::write(&broken, &snapshot).unwrap();
    let fixed = dir.0.join("killed.repaired.mcap");
    let report = recorder::repair::repair(&broken, &fixed, Some(mcap::Compression::Zstd)).unwrap();
    assert_eq!(report.messages, 8);
    assert_eq!(report.discarded_bytes, 0, "{report:?}");
    python_check(&[
        fixed.to_str().unwrap(),
        "--expect",
        "/depth=1",
        "--expect",
        "/depth/image=1",
    ]);
    drop(rec);
}

fn count_messages(buf: &[u8]) -> usize {
    let mut n = 0;
    recorder::scan::scan(buf, |_, r| {
        if matches!(r, mcap::records::Record::Message { .. }) {
            n += 1;
        }
        ControlFlow::Continue(())
    });
    n
}

/// A finished recording of 6 synthetic frames in small chunks (one message per chunk,
/// roughly) in `dir`.
fn small_chunk_file(dir: &Scratch) -> std::path::PathBuf {
    let cfg = RecorderConfig {
        chunk_size_bytes: 64 * 1024,
        ..config()
    };
    let mut rec = Recording::create(&dir.0, "test", "unit", cfg, channels()).unwrap();
    write_synthetic(&mut rec, 6);
    rec.finish().unwrap().remove(0)
}

#[test]
fn repair_keeps_every_complete_chunk_of_a_truncated_file() {
    let dir = Scratch::new("trunc");
    let full = std::fs::read(small_chunk_file(&dir)).unwrap();
    let total = count_messages(&full);
    // Cut the file in the middle of its data: a power loss mid-write.
    let cut = full.len() / 2;
    let broken = dir.0.join("cut.mcap");
    std::fs::write(&broken, &full[..cut]).unwrap();
    let err = recorder::info::info(&broken).unwrap_err().to_string();
    assert!(
        err.contains("cut.mcap") && err.contains("recorder repair"),
        "{err}"
    );
    let fixed = dir.0.join("cut.repaired.mcap");
    let report = recorder::repair::repair(&broken, &fixed, None).unwrap();
    assert!(
        report.messages > 0 && (report.messages as usize) < total,
        "{report:?}"
    );
    assert_eq!(report.valid_bytes + report.discarded_bytes, cut as u64);
    let info = recorder::info::info(&fixed).unwrap();
    assert!(info.summary_present);
    assert_eq!(info.message_count, report.messages);
    python_check(&[fixed.to_str().unwrap()]);
    // A repaired output never overwrites anything.
    assert!(recorder::repair::repair(&broken, &fixed, None).is_err());
}

#[test]
fn repair_skips_a_damaged_chunk_and_keeps_the_chunks_after_it() {
    let dir = Scratch::new("damaged");
    let mut bytes = std::fs::read(small_chunk_file(&dir)).unwrap();
    // Messages per chunk (by the chunk's offset).
    let mut per_chunk: std::collections::BTreeMap<usize, usize> = Default::default();
    recorder::scan::scan(&bytes, |at, r| {
        if let mcap::records::Record::Message { .. } = r {
            *per_chunk.entry(at).or_insert(0) += 1;
        }
        ControlFlow::Continue(())
    });
    assert!(per_chunk.len() >= 3, "{per_chunk:?}");
    let total: usize = per_chunk.values().sum();
    // Flip bytes inside the first chunk, which also holds the channel declarations: a
    // damaged disk block. The records' framing stays intact.
    let (&first, &lost) = per_chunk.iter().next().unwrap();
    let len = u64::from_le_bytes(bytes[first + 1..first + 9].try_into().unwrap()) as usize;
    for b in &mut bytes[first + 9 + len / 2..first + 9 + len / 2 + 64] {
        *b ^= 0xA5;
    }
    let broken = dir.0.join("damaged.mcap");
    std::fs::write(&broken, &bytes).unwrap();
    let err = recorder::info::info(&broken).unwrap_err().to_string();
    assert!(err.contains(&format!("byte {first}")), "{err}");
    // Replay skips the damaged chunk, says so, and plays the rest.
    let (chans, _) = recorder::replay::channels(&bytes, &broken).unwrap();
    assert!(!chans.is_empty(), "channels from the summary");
    let mut played = 0;
    let damage = recorder::replay::for_each_message(&bytes, &chans, |_| {
        played += 1;
        ControlFlow::Continue(())
    });
    assert_eq!(damage.len(), 1, "{damage:?}");
    assert!(played > 0);
    let fixed = dir.0.join("damaged.repaired.mcap");
    let report = recorder::repair::repair(&broken, &fixed, None).unwrap();
    assert_eq!(report.damaged_chunks.len(), 1, "{report:?}");
    assert!(report.damaged_chunks[0].contains(&format!("byte {first}")));
    assert_eq!(report.messages as usize, total - lost, "{report:?}");
    assert_eq!(
        report.messages_without_channel, 0,
        "declarations from the summary"
    );
    let info = recorder::info::info(&fixed).unwrap();
    assert_eq!(info.message_count, report.messages);
}

#[test]
fn rotation_by_size_names_files_in_order_and_all_are_valid() {
    let dir = Scratch::new("rot");
    let cfg = RecorderConfig {
        rotate_max_bytes: 300_000,
        chunk_size_bytes: 100_000,
        ..config()
    };
    let mut rec = Recording::create(&dir.0, "rg", "unit", cfg, channels()).unwrap();
    let mut total = 0;
    for _ in 0..6 {
        write_synthetic(&mut rec, 2);
        total += 2 * 8;
        rec.tick().unwrap();
    }
    let files = rec.finish().unwrap();
    assert!(files.len() >= 3, "{files:?}");
    let mut names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let sorted = {
        let mut s = names.clone();
        s.sort();
        s
    };
    assert_eq!(names, sorted, "lexicographic order is recording order");
    for (i, n) in names.iter_mut().enumerate() {
        assert!(
            n.starts_with("rg_") && n.ends_with(&format!("_{i:03}.mcap")),
            "{n}"
        );
    }
    let sum: u64 = files
        .iter()
        .map(|f| recorder::info::info(f).unwrap().message_count)
        .sum();
    assert_eq!(sum, total);
}

#[test]
fn a_full_disk_stops_the_recording_cleanly_and_freed_space_resumes_it() {
    let dir = Scratch::new("full");
    let mnt = dir.0.join("tmpfs");
    std::fs::create_dir_all(&mnt).unwrap();
    let status = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=256k", "tmpfs"])
        .arg(&mnt)
        .status()
        .expect("run mount");
    assert!(
        status.success(),
        "this test mounts a small tmpfs and needs root (CAP_SYS_ADMIN)"
    );
    struct Unmount(std::path::PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    let cfg = RecorderConfig {
        compression: Compression::None,
        chunk_size_bytes: 32 * 1024,
        chunk_max_age_ms: 0,
        resume_retry_ms: 1,
        ..config()
    };
    // Another writer's file takes part of the disk; freeing it lets recording resume.
    let filler = mnt.join("filler.bin");
    std::fs::write(&filler, vec![0u8; 96 * 1024]).unwrap();
    let mut rec = Recording::create(&mnt, "rg", "unit", cfg, channels()).unwrap();
    let mut failed = None;
    for seq in 0..100_000u64 {
        let mut h = shared_types::ProcessHealth::default();
        h.header.sequence = seq;
        let r = rec.write(2, seq, seq, seq, shared_types::Message::wire_bytes(&h), &[]);
        if let Err(e) = r.and_then(|()| if seq % 50 == 0 { rec.tick() } else { Ok(()) }) {
            failed = Some(e);
            break;
        }
    }
    let e = failed.expect("a 256 KiB disk fills up");
    assert!(e.is_disk_full(), "{e}");
    assert!(
        rec.stopped().unwrap().contains("disk full"),
        "{:?}",
        rec.stopped()
    );
    // Later messages are counted, not written, and never fail the caller.
    let before = rec.counts()[2].not_written;
    rec.write(2, 1, 1, 1, &[0u8; 64], &[]).unwrap();
    assert_eq!(rec.counts()[2].not_written, before + 1);
    // Still full: the resume attempt fails and leaves no file behind.
    std::thread::sleep(std::time::Duration::from_millis(3));
    rec.tick().unwrap();
    assert!(rec.stopped().is_some());
    assert_eq!(rec.resumed(), 0);
    let mcaps = |d: &std::path::Path| {
        std::fs::read_dir(d)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "mcap")
            })
            .count()
    };
    assert_eq!(mcaps(&mnt), 1, "a failed resume attempt leaves no file");
    // Space freed: the next attempt opens a new file and recording goes on.
    std::fs::remove_file(&filler).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(3));
    rec.tick().unwrap();
    assert!(rec.stopped().is_none(), "{:?}", rec.stopped());
    assert_eq!(rec.resumed(), 1);
    let written = rec.counts()[2].written;
    let mut h = shared_types::ProcessHealth::default();
    h.header.sequence = 7;
    rec.write(2, 7, 7, 7, shared_types::Message::wire_bytes(&h), &[])
        .unwrap();
    assert_eq!(rec.counts()[2].written, written + 1);
    let file = rec.files()[0].clone();
    let resumed_file = rec.files().last().unwrap().clone();
    assert_ne!(file, resumed_file);
    rec.finish().unwrap();
    assert_eq!(count_messages(&std::fs::read(&resumed_file).unwrap()), 1);
    // What reached the disk stays readable up to its last complete chunk.
    let data = std::fs::read(&file).unwrap();
    assert!(
        count_messages(&data) >= 50,
        "complete chunks survive: {}",
        count_messages(&data)
    );
}

#[test]
fn joint_states_become_link_transforms_with_the_robot_model() {
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/robots/rescue_arm.toml");
    let (robot, rc) = robot_model::load_robot_config(&cfg, &[]).unwrap();
    let home = rc.home_configuration(&robot).unwrap();
    let names: Vec<String> = robot.joint_names().iter().map(|s| s.to_string()).collect();
    let expected_links = robot.links().len();
    let mut deriver =
        recorder::foxglove_out::Deriver::new(Some(robot), nalgebra::Isometry3::identity());
    let dir = Scratch::new("tf");
    let chans = vec![channel::<shared_types::JointState>("joint_states")];
    let mut rec = Recording::create(&dir.0, "test", "unit", config(), chans).unwrap();
    for seq in 0..3u64 {
        let mut js: shared_types::JointState = bytemuck::Zeroable::zeroed();
        js.header.sequence = seq;
        js.header.stamp_ns = 1_765_000_000_000_000_000 + seq;
        js.joint_count = names.len() as u32;
        for (i, n) in names.iter().enumerate() {
            js.names[i] = shared_types::Name::new(n).unwrap();
            js.position[i] = home[i] + 0.01 * seq as f64;
        }
        let fox = deriver.derive(0, js.header.stamp_ns, &js);
        assert_eq!(fox.len(), 1);
        // world -> root, then root -> every other link.
        let decoded: foxglove::messages::FrameTransforms =
            prost::Message::decode(&fox[0].data[..]).unwrap();
        assert_eq!(decoded.transforms.len(), expected_links);
        let wire = shared_types::Message::wire_bytes(&js);
        rec.write(0, js.header.stamp_ns, js.header.stamp_ns, seq, wire, &fox)
            .unwrap();
    }
    let file = rec.finish().unwrap().remove(0);
    let f = file.to_str().unwrap();
    python_check(&[
        f,
        "--expect",
        "/joint_states=3",
        "--expect",
        "/joint_states/tf=3",
        "--require-foxglove",
    ]);
}

/// A tilted plane (z = 0.1 m + 0.05 x) through the blocks `x in xs, y in 0..3, z in 1..5`
/// (4 cm blocks of 5 mm voxels): TSDF = the signed distance along z, weight 1 where observed,
/// labels 1 and 2 on two patches, 0 elsewhere.
fn plane_blocks(xs: std::ops::Range<i32>, weight: f32) -> Vec<shared_types::VoxelBlock> {
    let vs = 0.005f32;
    let mut out = Vec::new();
    for bx in xs {
        for by in 0..3 {
            for bz in 1..5 {
                let mut b: shared_types::VoxelBlock = bytemuck::Zeroable::zeroed();
                b.block_index = [bx, by, bz];
                for (i, v) in b.voxels.iter_mut().enumerate() {
                    let c = |k: i32, l: usize| (k as f32 * 8.0 + l as f32 + 0.5) * vs;
                    let (x, y, z) = (c(bx, i % 8), c(by, i / 8 % 8), c(bz, i / 64));
                    let d = 0.1 + 0.05 * x - z;
                    if d.abs() < 0.02 {
                        v.tsdf_m = -d;
                        v.weight = weight;
                        v.label = if x < 0.06 && y < 0.06 {
                            1
                        } else if x > 0.1 {
                            2
                        } else {
                            0
                        };
                    }
                }
                out.push(b);
            }
        }
    }
    out
}

#[test]
fn map_segments_grasps_and_the_chosen_grasp_decode_with_foxglove_classes() {
    use shared_types::{
        GraspCandidates, ProcedurePhase, ProcedureState, SegmentInfo, SegmentTable, VoxelBlockBatch,
    };
    let dir = Scratch::new("scene");
    let chans = vec![
        channel::<VoxelBlockBatch>("map_blocks"),
        channel::<SegmentTable>("segments"),
        channel::<GraspCandidates>("grasp_candidates"),
        channel::<ProcedureState>("procedure_state"),
    ];
    let mut rec = Recording::create(&dir.0, "test", "unit", config(), chans).unwrap();
    let mut deriver = recorder::foxglove_out::Deriver::new(None, nalgebra::Isometry3::identity())
        .with_map_cloud_hz(1.0);
    let t0 = 1_765_000_000_000_000_000u64;
    let ms = 1_000_000u64;
    let mut seq = [0u64; 4];
    // Writes like the recorder's drain: derive, then the raw bytes with the derived messages;
    // the MCAP sequence is the header's.
    fn write(
        rec: &mut Recording,
        d: &mut recorder::foxglove_out::Deriver,
        i: usize,
        t: u64,
        msg: &(impl shared_types::Message + 'static),
    ) {
        let fox = d.derive(i, t, msg);
        let h = *msg.header();
        rec.write(i, t, h.stamp_ns, h.sequence, msg.wire_bytes(), &fox)
            .unwrap();
    }
    // The map as the independent reader must find it at the end, by block index.
    let mut map: std::collections::BTreeMap<[i32; 3], usize> = Default::default();
    // Six frames 300 ms apart: every frame brings a new column of blocks and re-sends the
    // previous one with more weight; frame 2 comes in two batches. At 1 Hz: clouds after
    // frames 0 and 4 (1.2 s), and the last one when the recording ends.
    for frame in 0..6u64 {
        let t = t0 + frame * 300 * ms;
        let x = frame as i32;
        let mut blocks = plane_blocks(x..x + 1, 1.0);
        if frame > 0 {
            blocks.extend(plane_blocks(x - 1..x, 2.0));
        }
        let parts: Vec<_> = if frame == 2 {
            let (a, b) = blocks.split_at(5);
            vec![a.to_vec(), b.to_vec()]
        } else {
            vec![blocks]
        };
        for (k, part) in parts.iter().enumerate() {
            let mut b: Box<VoxelBlockBatch> = bytemuck::zeroed_box();
            b.header.stamp_ns = t;
            b.header.sequence = seq[0];
            b.header.frame_id = shared_types::FrameId::new("world").unwrap();
            b.voxel_size_m = 0.005;
            b.truncation_m = 0.02;
            b.batch_index = k as u32;
            b.batch_count = parts.len() as u32;
            b.block_count = part.len() as u32;
            b.blocks[..part.len()].copy_from_slice(part);
            for blk in part {
                let n = blk
                    .voxels
                    .iter()
                    .filter(|v| v.weight > 0.0 && v.tsdf_m.abs() <= 0.0025)
                    .count();
                map.insert(blk.block_index, n);
            }
            write(&mut rec, &mut deriver, 0, t + k as u64, &*b);
            seq[0] += 1;
        }
        assert!(
            rec.write_derived(t + 5 * ms, &deriver.tick(t + 5 * ms))
                .is_ok()
        );
    }
    let surface: usize = map.values().sum();
    assert!(surface > 1000, "{surface}");
    // Two segment tables: 3 then 4 segments.
    for (k, n) in [(0u64, 3u32), (1, 4)] {
        let mut s: Box<SegmentTable> = bytemuck::zeroed_box();
        let t = t0 + (400 + 600 * k) * ms;
        s.header.stamp_ns = t;
        s.header.sequence = seq[1];
        s.header.frame_id = shared_types::FrameId::new("world").unwrap();
        s.segment_count = n;
        s.total_segments = n;
        for i in 0..n as usize {
            let o = 0.04 * i as f32;
            s.segments[i] = SegmentInfo {
                id: i as u32 + 1,
                voxel_count: 50 * (i as u32 + 1),
                bbox_min_m: [o, 0.0, 0.1],
                bbox_max_m: [o + 0.03, 0.05, 0.12],
                centroid_m: [o + 0.015, 0.025, 0.11],
                mean_confidence: 2.0,
            };
        }
        write(&mut rec, &mut deriver, 1, t, &*s);
        seq[1] += 1;
    }
    // Five ranked candidates for segment 2.
    let mut c: Box<GraspCandidates> = bytemuck::zeroed_box();
    let tc = t0 + 1900 * ms;
    c.header.stamp_ns = tc;
    c.header.frame_id = shared_types::FrameId::new("base_link").unwrap();
    c.segment_id = 2;
    c.candidate_count = 5;
    for i in 0..5usize {
        let g = &mut c.candidates[i];
        g.base_from_grasp.translation_m = [0.4 + 0.01 * i as f64, 0.0, 0.12];
        g.base_from_grasp.rotation_xyzw = [0.0, 0.0, 0.0, 1.0];
        g.approach = [0.0, 0.0, -1.0];
        g.closing = [0.0, 1.0, 0.0];
        g.width_m = 0.03;
        g.rank = i as u32;
    }
    write(&mut rec, &mut deriver, 2, tc, &*c);
    // The procedure: candidates ready, executing rank 0 (three times, as at 1 Hz), done,
    // then a new execution falling back to rank 1: two chosen grasps.
    let phases = [
        (ProcedurePhase::CandidatesReady, 0),
        (ProcedurePhase::Executing, 0),
        (ProcedurePhase::Executing, 0),
        (ProcedurePhase::Executing, 0),
        (ProcedurePhase::Done, 0),
        (ProcedurePhase::Executing, 1),
    ];
    for (k, (phase, rank)) in phases.into_iter().enumerate() {
        let t = t0 + (2000 + 200 * k as u64) * ms;
        let p = ProcedureState {
            header: shared_types::Header {
                stamp_ns: t,
                sequence: seq[3],
                frame_id: shared_types::FrameId::new("world").unwrap(),
            },
            phase: phase as u32,
            selected_segment: 2,
            executing_rank: rank,
            ..Default::default()
        };
        write(&mut rec, &mut deriver, 3, t, &p);
        seq[3] += 1;
    }
    let end = t0 + 4000 * ms;
    rec.write_derived(end, &deriver.finish(end)).unwrap();
    let file = rec.finish().unwrap().remove(0);
    let out = python_check(&[
        file.to_str().unwrap(),
        "--expect",
        "/map_blocks=7",
        "--expect",
        "/map_blocks/points=3",
        "--expect",
        "/segments/scene=2",
        "--expect",
        "/grasp_candidates/scene=1",
        "--expect",
        "/grasp_candidates/chosen=2",
        "--expect",
        "/procedure_state=6",
        "--require-foxglove",
        "--check-map",
    ]);
    let last: serde_json::Value = serde_json::from_str(out.trim().lines().last().unwrap()).unwrap();
    assert_eq!(last["map_points"]["/map_blocks"], surface, "{out}");
    let clouds = last["clouds"]["/map_blocks/points"].as_array().unwrap();
    assert_eq!(clouds.last().unwrap(), surface, "{out}");
    assert!(
        clouds[0].as_u64().unwrap() < clouds[1].as_u64().unwrap(),
        "the map grows: {out}"
    );
    let entities = &last["scene_entities"];
    assert_eq!(
        entities["/segments/scene"],
        serde_json::json!([3, 4]),
        "{out}"
    );
    assert_eq!(
        entities["/grasp_candidates/scene"],
        serde_json::json!([5]),
        "{out}"
    );
    assert_eq!(
        entities["/grasp_candidates/chosen"],
        serde_json::json!([1, 1]),
        "{out}"
    );
}
