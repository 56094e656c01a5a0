//! The folder source on real data (OSD depth PNGs of shared/data) and on bad input.

mod common;

use camera_ingest::files::FolderSpec;
use camera_ingest::png_io::write_gray16_png;
use camera_ingest::{DepthFolder, FilesError};
use common::{shared_data, temp_dir};
use shared_types::MAX_DEPTH_PIXELS;

fn osd_spec() -> FolderSpec {
    FolderSpec {
        intrinsics_file: Some("../summary.json".into()),
        ..FolderSpec::new(shared_data().join("osd/png"), "*_depth_mm.png")
    }
}

#[test]
fn osd_frames_decode_to_the_published_statistics() {
    let folder = DepthFolder::open(&osd_spec()).unwrap();
    let names: Vec<&str> = folder.frames().iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "learn0", "learn17", "learn25", "learn33", "test0", "test16", "test24", "test31",
            "test44", "test55"
        ]
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(shared_data().join("osd/summary.json")).unwrap(),
    )
    .unwrap();
    let mut buf = vec![0u16; MAX_DEPTH_PIXELS];
    for (i, f) in folder.frames().iter().enumerate() {
        let s = &summary[f.name.as_str()];
        assert_eq!((f.width, f.height), (640, 480));
        assert_eq!(f.intrinsics.fx, s["fx"].as_f64().unwrap());
        assert_eq!(f.intrinsics.cy, s["cy"].as_f64().unwrap());
        assert!(f.world_from_camera.is_none());
        folder.read_depth_into(i, &mut buf).unwrap();
        let px = &buf[..640 * 480];
        let valid: Vec<u16> = px.iter().copied().filter(|&d| d != 0).collect();
        assert_eq!(
            valid.len() as u64,
            s["valid_depth_px"].as_u64().unwrap(),
            "{}",
            f.name
        );
        let range = [*valid.iter().min().unwrap(), *valid.iter().max().unwrap()];
        assert_eq!(
            range.map(u64::from).to_vec(),
            s["depth_mm_range"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect::<Vec<_>>(),
            "{}",
            f.name
        );
    }
    assert_eq!(folder.depth_scale_m(), 0.001);
}

#[test]
fn shipped_config_points_at_the_osd_folder() {
    let text = std::fs::read_to_string(common::config_dir().join("camera_ingest.toml")).unwrap();
    let config: camera_ingest::IngestConfig = toml::from_str(&text).unwrap();
    let spec = config.files.unwrap().folder_spec(&common::config_dir());
    let folder = DepthFolder::open(&spec).unwrap();
    assert_eq!(folder.len(), 10);
}

#[test]
fn wrong_bit_depth_names_the_file() {
    let spec = FolderSpec {
        depth_pattern: "*_rgb.png".into(),
        ..osd_spec()
    };
    let e = DepthFolder::open(&spec).unwrap_err().to_string();
    assert!(e.contains("learn0_rgb.png"), "{e}");
    assert!(
        e.contains("8-bit Rgb image, expected a 16-bit grayscale depth image"),
        "{e}"
    );
}

fn write_frame(dir: &std::path::Path, name: &str, w: u32, h: u32, value: u16) {
    write_gray16_png(&dir.join(name), w, h, &vec![value; (w * h) as usize]).unwrap();
}

#[test]
fn bad_folders_give_errors_that_name_the_file() {
    let k = Some(shared_types::CameraIntrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 10.0,
        cy: 5.0,
    });
    // Too large for a DepthFrame.
    let dir = temp_dir("big");
    write_frame(&dir, "a.png", 1300, 4, 1000);
    let e = DepthFolder::open(&FolderSpec {
        intrinsics: k,
        ..FolderSpec::new(&dir, "*.png")
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("a.png") && e.contains("1300x4 outside 1x1..=1280x720"),
        "{e}"
    );

    // Not a PNG at all.
    let dir = temp_dir("garbage");
    std::fs::write(dir.join("b.png"), b"definitely not a png").unwrap();
    let e = DepthFolder::open(&FolderSpec {
        intrinsics: k,
        ..FolderSpec::new(&dir, "*.png")
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("b.png: not a readable PNG"), "{e}");

    // No intrinsics anywhere.
    let dir = temp_dir("nok");
    write_frame(&dir, "c.png", 8, 4, 1000);
    let e = DepthFolder::open(&FolderSpec::new(&dir, "*.png")).unwrap_err();
    assert!(matches!(e, FilesError::MissingIntrinsics { .. }), "{e}");
    assert!(e.to_string().contains(&dir.display().to_string()), "{e}");

    // A JSON summary without an entry for the frame.
    std::fs::write(
        dir.join("k.json"),
        r#"{"other": {"fx": 1, "fy": 1, "cx": 0, "cy": 0}}"#,
    )
    .unwrap();
    let e = DepthFolder::open(&FolderSpec {
        intrinsics_file: Some("k.json".into()),
        ..FolderSpec::new(&dir, "*.png")
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("k.json: no entry for frame \"c.png\""), "{e}");

    // A broken 3x3 intrinsics file.
    std::fs::write(dir.join("camera-intrinsics.txt"), "525 0 320\n0 525\n").unwrap();
    let e = DepthFolder::open(&FolderSpec::new(&dir, "*.png"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("camera-intrinsics.txt: expected 9 numbers, found 5"),
        "{e}"
    );

    // Nothing matches, or the pattern is malformed.
    let e = DepthFolder::open(&FolderSpec {
        intrinsics: k,
        ..FolderSpec::new(&dir, "*.depth.png")
    })
    .unwrap_err();
    assert!(matches!(e, FilesError::NoFrames { .. }), "{e}");
    let e = DepthFolder::open(&FolderSpec {
        intrinsics: k,
        ..FolderSpec::new(&dir, "frame.png")
    })
    .unwrap_err();
    assert!(matches!(e, FilesError::Pattern { .. }), "{e}");
    let e = DepthFolder::open(&FolderSpec {
        intrinsics: k,
        ..FolderSpec::new(dir.join("missing"), "*.png")
    })
    .unwrap_err();
    assert!(e.to_string().contains("cannot list the folder"), "{e}");
}

#[test]
fn seven_scenes_folder_with_poses_and_invalid_values() {
    let dir = temp_dir("seven");
    std::fs::write(
        dir.join("camera-intrinsics.txt"),
        "585 0 320\n0 585 240\n0 0 1\n",
    )
    .unwrap();
    let mut px = vec![1234u16; 640 * 480];
    px[7] = u16::MAX;
    for i in [0, 1, 10] {
        write_gray16_png(&dir.join(format!("frame-{i:06}.depth.png")), 640, 480, &px).unwrap();
        let x = i as f64 * 0.1;
        std::fs::write(
            dir.join(format!("frame-{i:06}.pose.txt")),
            format!("0 -1 0 {x}\n1 0 0 0.5\n0 0 1 1.25\n0 0 0 1\n"),
        )
        .unwrap();
    }
    let folder = DepthFolder::open(&FolderSpec::seven_scenes(&dir)).unwrap();
    assert_eq!(folder.len(), 3);
    let f = &folder.frames()[2];
    assert_eq!(f.name, "000010");
    assert_eq!(
        (f.intrinsics.fx, f.intrinsics.cx, f.intrinsics.cy),
        (585.0, 320.0, 240.0)
    );
    let pose = f.world_from_camera.unwrap();
    assert!((pose.translation.vector - nalgebra::Vector3::new(1.0, 0.5, 1.25)).norm() < 1e-12);
    let x_axis = pose.rotation * nalgebra::Vector3::x();
    assert!((x_axis - nalgebra::Vector3::y()).norm() < 1e-12);
    let mut buf = vec![0u16; MAX_DEPTH_PIXELS];
    folder.read_depth_into(2, &mut buf).unwrap();
    assert_eq!(buf[7], 0, "65535 means no measurement in 7-Scenes");
    assert_eq!(buf[8], 1234);

    // A pose file that is not rigid names the file.
    std::fs::write(
        dir.join("frame-000001.pose.txt"),
        "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    let e = DepthFolder::open(&FolderSpec::seven_scenes(&dir))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("frame-000001.pose.txt: the rotation part is not a rotation"),
        "{e}"
    );
    std::fs::remove_file(dir.join("frame-000001.pose.txt")).unwrap();
    let e = DepthFolder::open(&FolderSpec::seven_scenes(&dir))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("frame-000001.pose.txt: cannot read the pose file"),
        "{e}"
    );
}
