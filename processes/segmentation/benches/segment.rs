//! Per-frame time of the segmentation on the real OSD frames, one thread, with the PCL
//! peer (region growing, Rabbani et al.) timed on the same frames when it is built.
//!
//! `cargo bench -p segmentation --bench segment`
//!
//! - Data: `$SHARED_DATA/osd` (default `<repo>/../shared/data/osd`); missing data is an
//!   error, not a skip.
//! - Parameters: `config/segmentation.toml` of the repository (what ships), else defaults.
//! - Per frame: 3 warm-up runs, then `RG_BENCH_REPEAT` (default 30) timed runs of
//!   preprocessing (subsample, inpaint, back-project, normals) and of segmentation (edge
//!   map, components, border assignment, merge) separately; the per-frame medians, then the
//!   median over frames are reported.
//! - PCL peer: `benches/pcl_peer/build/pcl_peer` (built by `benches/pcl_peer/build.sh`;
//!   override with `PCL_PEER`), run as a subprocess on the same dataset; its last stdout
//!   line is JSON with the median per-frame times; its label images are scored with the
//!   same metrics as `segmentation eval`.
//!
//! Output: a table, then as the last stdout line one JSON object
//! `{"preprocess_ms":..,"segment_ms":..,"total_ms":..,"pcl_region_growing_ms":..}` (`null`
//! for PCL when the peer is not built).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use segmentation::dataset::{self, Dataset};
use segmentation::{DepthImage, SegmentationConfig, Segmenter, evaluation, metrics};

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty(), "median of nothing");
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// CPU time of this thread, milliseconds.
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

fn config(manifest: &Path) -> SegmentationConfig {
    let path = manifest.join("../../config/segmentation.toml");
    match std::fs::read_to_string(&path) {
        Ok(text) => transport::config::parse_toml(&text, &path).unwrap_or_else(|e| panic!("{e}")),
        Err(_) => {
            eprintln!("{} not found: default parameters", path.display());
            SegmentationConfig::default()
        }
    }
}

/// Scores the peer's `<scene>_segments.png` files; returns the object-weighted mean IoU
/// and the over-/under-segmentation counts.
fn score(ds: &Dataset, out: &Path) -> Result<(f64, u32, u32, usize), String> {
    let (mut sum, mut objects, mut over, mut under) = (0.0, 0usize, 0, 0);
    for info in &ds.scenes {
        let scene = ds.load(info).map_err(|e| e.to_string())?;
        let seg = dataset::read_png_u16(&out.join(format!("{}_segments.png", info.name)))
            .map_err(|e| e.to_string())?;
        if seg.data.len() != scene.truth.len() {
            return Err(format!("{}: wrong size", info.name));
        }
        let m = metrics::evaluate(&scene.truth, &seg.data);
        sum += m.object_iou.iter().map(|o| o.1).sum::<f64>();
        objects += m.object_iou.len();
        over += m.oversegmented;
        under += m.undersegmented;
    }
    Ok((sum / objects.max(1) as f64, over, under, objects))
}

fn main() {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let osd = dataset::shared_data_dir().join("osd");
    let ds = Dataset::open(&osd).unwrap_or_else(|e| {
        panic!("the benchmark needs the OSD data (set SHARED_DATA or check out shared/): {e}")
    });
    let repeat: usize = std::env::var("RG_BENCH_REPEAT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30)
        .max(1);
    let cfg = config(manifest);
    let mut seg = Segmenter::new(cfg).unwrap_or_else(|e| panic!("config: {e}"));
    println!(
        "{:<10} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "scene", "pre_ms", "seg_ms", "total_ms", "cpu_ms", "segments"
    );
    let (mut pre_all, mut seg_all, mut tot_all) = (Vec::new(), Vec::new(), Vec::new());
    let mut stages = [0.0f64; 9];
    let mut cpu_all = Vec::new();
    let mut runs = 0usize;
    for info in &ds.scenes {
        let scene = ds.load(info).unwrap_or_else(|e| panic!("{e}"));
        let img = DepthImage {
            depth: &scene.depth_mm,
            width: info.width,
            height: info.height,
            depth_scale_m: 0.001,
            intrinsics: info.intrinsics,
        };
        let (lw, lh) = seg.label_size(info.width, info.height);
        let mut labels = vec![0u16; lw * lh];
        for _ in 0..3 {
            seg.segment(&img, &mut labels).unwrap();
        }
        let (mut pre, mut sg, mut tot, mut cpu) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut segments = 0;
        for _ in 0..repeat {
            let c0 = thread_cpu_ms();
            let t0 = Instant::now();
            seg.preprocess(&img).unwrap();
            let t1 = Instant::now();
            segments = seg.segment_preprocessed(&mut labels).unwrap().segment_count;
            let t2 = Instant::now();
            cpu.push(thread_cpu_ms() - c0);
            pre.push((t1 - t0).as_secs_f64() * 1e3);
            sg.push((t2 - t1).as_secs_f64() * 1e3);
            tot.push((t2 - t0).as_secs_f64() * 1e3);
            let st = seg.stage_times();
            for (acc, v) in stages.iter_mut().zip([
                st.subsample_ms,
                st.inpaint_ms,
                st.back_project_ms,
                st.normals_ms,
                st.edges_ms,
                st.components_ms,
                st.assign_ms,
                st.merge_ms,
                st.output_ms,
            ]) {
                *acc += v;
            }
            runs += 1;
        }
        let (p, s, t, c) = (median(pre), median(sg), median(tot), median(cpu));
        println!(
            "{:<10} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8}",
            info.name, p, s, t, c, segments
        );
        cpu_all.push(c);
        pre_all.push(p);
        seg_all.push(s);
        tot_all.push(t);
    }
    let names = [
        "subsample",
        "inpaint",
        "back-project",
        "normals",
        "edge map",
        "components",
        "border assignment",
        "merge",
        "output",
    ];
    println!("mean time per step over all runs:");
    for (n, v) in names.iter().zip(stages) {
        println!("  {n:<18} {:>7.3} ms", v / runs as f64);
    }
    let (pre, sg, tot) = (median(pre_all), median(seg_all), median(tot_all));
    let cpu = median(cpu_all);
    println!(
        "median over {} frames: preprocess {pre:.3} ms, segment {sg:.3} ms, total {tot:.3} ms \
         (wall clock); total {cpu:.3} ms thread CPU time",
        ds.scenes.len()
    );

    let peer = std::env::var_os("PCL_PEER")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest.join("benches/pcl_peer/build/pcl_peer"));
    let mut pcl_rg = serde_json::Value::Null;
    let mut pcl_org = serde_json::Value::Null;
    if peer.is_file() {
        let out = std::env::temp_dir().join(format!("seg-bench-pcl-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        for (method, slot) in [("rg", &mut pcl_rg), ("organized", &mut pcl_org)] {
            println!("PCL peer ({method}): {}", peer.display());
            let res = Command::new(&peer)
                .arg("--dataset")
                .arg(&osd)
                .arg("--out")
                .arg(&out)
                .args(["--method", method])
                .output();
            match res {
                Ok(o) if o.status.success() => {
                    let stdout = String::from_utf8_lossy(&o.stdout);
                    for line in stdout.lines() {
                        println!("  | {line}");
                    }
                    let parsed: Option<serde_json::Value> = stdout
                        .lines()
                        .last()
                        .and_then(|l| serde_json::from_str(l).ok());
                    let key = if method == "rg" {
                        "pcl_region_growing_ms"
                    } else {
                        "pcl_organized_ms"
                    };
                    match parsed.as_ref().and_then(|v| v.get(key)) {
                        Some(v) => *slot = v.clone(),
                        None => eprintln!("PCL peer: no `{key}` in its last line"),
                    }
                    match score(&ds, &out) {
                        Ok((iou, over, under, n)) => println!(
                            "  PCL {method}: mean object IoU {iou:.3} over {n} objects, \
                             oversegmented {over}, undersegmented {under}"
                        ),
                        Err(e) => eprintln!("PCL peer output not scored: {e}"),
                    }
                }
                Ok(o) => eprintln!(
                    "PCL peer failed ({}): {}",
                    o.status,
                    String::from_utf8_lossy(&o.stderr)
                ),
                Err(e) => eprintln!("PCL peer cannot be started: {e}"),
            }
        }
        let _ = std::fs::remove_dir_all(&out);
    } else {
        println!(
            "PCL peer not built ({} missing; run benches/pcl_peer/build.sh)",
            peer.display()
        );
    }
    let r3 = |x: f64| (x * 1000.0).round() / 1000.0;
    println!(
        "{}",
        evaluation::json_line(&[
            ("preprocess_ms", r3(pre).into()),
            ("segment_ms", r3(sg).into()),
            ("total_ms", r3(tot).into()),
            ("pcl_region_growing_ms", pcl_rg),
            ("total_cpu_ms", r3(cpu).into()),
            ("pcl_organized_ms", pcl_org),
            ("frames", ds.scenes.len().into()),
        ])
    );
}
