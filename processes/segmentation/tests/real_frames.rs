//! The segmentation on real sensor data: the PCL grabber Kinect frames (noise, holes) and
//! the labelled OSD scenes (quality floor). The data live in `shared/data` (or
//! `$SHARED_DATA`); missing data fail these tests, they are never skipped.

use std::path::{Path, PathBuf};

use segmentation::dataset::{self, Dataset};
use segmentation::evaluation::{self, Summary};
use segmentation::{DepthImage, Intrinsics, SegmentationConfig, Segmenter};

fn shared() -> PathBuf {
    let dir = dataset::shared_data_dir();
    assert!(
        dir.is_dir(),
        "shared data not found at {} (set SHARED_DATA)",
        dir.display()
    );
    dir
}

/// The shipped parameters (`config/segmentation.toml`), which must parse.
fn shipped_config() -> SegmentationConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/segmentation.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let cfg: SegmentationConfig =
        toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    cfg.validate().unwrap();
    cfg
}

fn read_tiff_u16(path: &Path) -> (usize, usize, Vec<u16>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (w, h) = dec.dimensions().unwrap();
    match dec.read_image().unwrap() {
        tiff::decoder::DecodingResult::U16(v) => (w as usize, h as usize, v),
        other => panic!(
            "{}: not 16-bit: {:?}",
            path.display(),
            std::mem::discriminant(&other)
        ),
    }
}

/// Least-squares plane through the points of label `label`: (RMS distance, point count).
fn plane_fit_rms(labels: &[u16], label: u16, (x, y, z): (&[f32], &[f32], &[f32])) -> (f64, usize) {
    let pts: Vec<[f64; 3]> = (0..labels.len())
        .filter(|&i| labels[i] == label)
        .map(|i| [f64::from(x[i]), f64::from(y[i]), f64::from(z[i])])
        .collect();
    let n = pts.len() as f64;
    let mut c = [0.0; 3];
    for p in &pts {
        for k in 0..3 {
            c[k] += p[k] / n;
        }
    }
    let mut m = [[0.0f64; 3]; 3];
    for p in &pts {
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        for a in 0..3 {
            for b in 0..3 {
                m[a][b] += d[a] * d[b] / n;
            }
        }
    }
    // Smallest eigenvalue of the covariance = mean squared distance to the best plane
    // (inverse power iteration on m + eps*I via the adjugate, good enough for a check).
    let mut v = [0.3, 0.5, 0.8];
    let inv = invert3(m);
    for _ in 0..50 {
        let w = mul3(inv, v);
        let l = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        v = [w[0] / l, w[1] / l, w[2] / l];
    }
    let mv = mul3(m, v);
    let lambda = v[0] * mv[0] + v[1] * mv[1] + v[2] * mv[2];
    (lambda.max(0.0).sqrt(), pts.len())
}

fn mul3(m: [[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

fn invert3(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let c = |a: usize, b: usize, d: usize, e: usize| m[a][b] * m[d][e] - m[a][e] * m[d][b];
    let adj = [
        [c(1, 1, 2, 2), -c(0, 1, 2, 2), c(0, 1, 1, 2)],
        [-c(1, 0, 2, 2), c(0, 0, 2, 2), -c(0, 0, 1, 2)],
        [c(1, 0, 2, 1), -c(0, 0, 2, 1), c(0, 0, 1, 1)],
    ];
    adj.map(|r| r.map(|v| v / det))
}

#[test]
fn kinect_grabber_frames_segment_sanely() {
    let dir = shared().join("pcl/grabber_sequences/tiff");
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with("_depth.tiff"))
        .collect();
    frames.sort();
    assert_eq!(
        frames.len(),
        3,
        "expected 3 depth TIFFs in {}",
        dir.display()
    );
    // Intrinsics of the recording (pclzf/*.xml).
    let k = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 320.0,
        cy: 240.0,
    };
    let mut seg = Segmenter::new(shipped_config()).unwrap();
    let mut previous: Option<Vec<u16>> = None;
    for path in &frames {
        let (w, h, depth) = read_tiff_u16(path);
        assert_eq!((w, h), (640, 480), "{}", path.display());
        let holes = depth.iter().filter(|&&d| d == 0).count();
        assert!(
            holes > 1000,
            "{}: a real frame has holes, found {holes}",
            path.display()
        );
        let img = DepthImage {
            depth: &depth,
            width: w,
            height: h,
            depth_scale_m: 0.001,
            intrinsics: k,
        };
        let mut labels = vec![0u16; 320 * 240];
        let stats = seg.segment(&img, &mut labels).unwrap();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            (3..=150).contains(&stats.segment_count),
            "{name}: {} segments",
            stats.segment_count
        );
        // Labels are exactly 1..=segment_count.
        let max = *labels.iter().max().unwrap();
        assert_eq!(u32::from(max), stats.segment_count, "{name}");
        // The biggest segment is a plane (floor, wall or table): RMS distance below 1.5 cm
        // (Kinect noise at 2-3 m is about 1 cm).
        let mut sizes = vec![0usize; max as usize + 1];
        for &l in &labels {
            sizes[l as usize] += 1;
        }
        let (big, &big_size) = sizes
            .iter()
            .enumerate()
            .skip(1)
            .max_by_key(|(_, s)| **s)
            .unwrap();
        assert!(
            big_size > 320 * 240 / 10,
            "{name}: biggest segment {big_size} px"
        );
        let (rms, n) = plane_fit_rms(&labels, big as u16, seg.points());
        println!(
            "{name}: {} segments, biggest {big_size} px with plane rms {rms:.4} m, {holes} holes",
            stats.segment_count
        );
        assert!(
            rms < 0.015,
            "{name}: biggest segment ({n} px) is not planar: rms {rms:.4} m"
        );
        // Where the depth is measured, most pixels are segmented.
        let measured = (0..labels.len())
            .filter(|&i| seg.points().2[i] > 0.0)
            .count();
        let labelled = labels.iter().filter(|&&l| l != 0).count();
        assert!(
            labelled as f64 >= 0.8 * measured as f64,
            "{name}: {labelled} of {measured} pixels with depth labelled"
        );
        // Consecutive frames of a static scene give a similar number of segments.
        if let Some(prev) = &previous {
            let prev_count = u32::from(*prev.iter().max().unwrap());
            assert!(
                prev_count.abs_diff(stats.segment_count)
                    <= prev_count.max(stats.segment_count) / 2 + 2,
                "{name}: {} segments after {prev_count}",
                stats.segment_count
            );
        }
        previous = Some(labels);
    }
}

#[test]
fn osd_scenes_meet_the_quality_floor() {
    let ds = Dataset::open(&shared().join("osd")).unwrap();
    assert!(ds.scenes.len() >= 10, "{} scenes", ds.scenes.len());
    let mut seg = Segmenter::new(shipped_config()).unwrap();
    let rows: Vec<_> = ds
        .scenes
        .iter()
        .map(|info| evaluation::run_scene(&mut seg, &ds.load(info).unwrap()).unwrap())
        .collect();
    let sum = Summary::of(&rows);
    println!("{}", sum.to_json_line());
    assert!(sum.mean_object_iou >= 0.85, "{}", sum.to_json_line());
    // 0.953 without the merge across occluders (the table cut into pieces by objects).
    assert!(sum.table_iou >= 0.97, "{}", sum.to_json_line());
    assert!(sum.undersegmented <= 1, "{}", sum.to_json_line());
    // Every scene's table is found (the biggest, simplest surface).
    for r in &rows {
        assert!(
            r.metrics.table_iou.unwrap() > 0.5,
            "{}: {:?}",
            r.name,
            r.metrics
        );
    }
}
