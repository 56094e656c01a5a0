//! Labelled depth images in the layout of the OSD export (`shared/data/osd`), and 16-bit PNG
//! input/output.
//!
//! A dataset folder holds `summary.json` (per scene: `width`, `height`, `fx`, `fy`, `cx`,
//! `cy`; other keys are ignored) and `png/<scene>_depth_mm.png` (uint16 millimetres, 0 =
//! invalid) with `png/<scene>_label_objects.png` (uint16: 0 invalid, 1 table, 2.. objects).

use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use shared_types::{MAX_DEPTH_HEIGHT, MAX_DEPTH_WIDTH};

use crate::Intrinsics;

/// A dataset, image or label file that cannot be used; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The dataset folder does not exist or is not a folder.
    #[error("{}: not a dataset folder (expected summary.json and png/ inside)", path.display())]
    NotAFolder {
        /// The path given.
        path: PathBuf,
    },
    /// A file could not be opened or read.
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// `summary.json` is not what is expected.
    #[error("{}: {message}", path.display())]
    Summary {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A PNG could not be decoded, or is not 16-bit greyscale.
    #[error("{}: {message}", path.display())]
    Png {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An image does not have the size `summary.json` gives for its scene.
    #[error("{}: image is {width}x{height}, summary.json gives {expected_width}x{expected_height}", path.display())]
    Size {
        /// The file.
        path: PathBuf,
        /// Its width.
        width: usize,
        /// Its height.
        height: usize,
        /// Width from the summary.
        expected_width: usize,
        /// Height from the summary.
        expected_height: usize,
    },
    /// A PNG could not be written.
    #[error("{}: cannot write: {message}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}

/// One scene's entry of `summary.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
struct SummaryEntry {
    width: usize,
    height: usize,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

/// What `summary.json` says about one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneInfo {
    /// Scene name (file name prefix).
    pub name: String,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Depth camera intrinsics.
    pub intrinsics: Intrinsics,
}

/// One loaded scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Its summary entry.
    pub info: SceneInfo,
    /// Depth, millimetres, row-major, 0 = invalid.
    pub depth_mm: Vec<u16>,
    /// Ground-truth labels: 0 invalid, 1 table, 2.. objects.
    pub truth: Vec<u16>,
}

/// A dataset folder with its scene list (sorted by name).
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder.
    pub dir: PathBuf,
    /// The scenes of `summary.json`.
    pub scenes: Vec<SceneInfo>,
}

impl Dataset {
    /// Opens `dir` and reads its `summary.json`.
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        if !dir.is_dir() {
            return Err(DatasetError::NotAFolder {
                path: dir.to_path_buf(),
            });
        }
        let path = dir.join("summary.json");
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Read {
            path: path.clone(),
            source,
        })?;
        let entries: BTreeMap<String, SummaryEntry> =
            serde_json::from_str(&text).map_err(|e| DatasetError::Summary {
                path: path.clone(),
                message: format!(
                    "expected an object of scenes with width, height, fx, fy, cx, cy: {e}"
                ),
            })?;
        if entries.is_empty() {
            return Err(DatasetError::Summary {
                path,
                message: "lists no scene".into(),
            });
        }
        let mut scenes = Vec::with_capacity(entries.len());
        for (name, e) in entries {
            let intrinsics = Intrinsics {
                fx: e.fx,
                fy: e.fy,
                cx: e.cx,
                cy: e.cy,
            };
            let sane = e.width > 0
                && e.height > 0
                && [e.fx, e.fy].iter().all(|f| f.is_finite() && *f > 0.0)
                && e.cx.is_finite()
                && e.cy.is_finite();
            if !sane || name.contains(['/', '\\']) {
                return Err(DatasetError::Summary {
                    path,
                    message: format!(
                        "scene {name:?}: expected a plain name, a positive size and focal \
                         lengths, found {e:?}"
                    ),
                });
            }
            scenes.push(SceneInfo {
                name,
                width: e.width,
                height: e.height,
                intrinsics,
            });
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            scenes,
        })
    }

    /// The depth image path of scene `name`.
    pub fn depth_path(&self, name: &str) -> PathBuf {
        self.dir.join("png").join(format!("{name}_depth_mm.png"))
    }

    /// The object label image path of scene `name`.
    pub fn truth_path(&self, name: &str) -> PathBuf {
        self.dir
            .join("png")
            .join(format!("{name}_label_objects.png"))
    }

    /// Loads a scene's depth and labels, checking both against the summary's size.
    pub fn load(&self, info: &SceneInfo) -> Result<Scene, DatasetError> {
        let load = |path: PathBuf| -> Result<Vec<u16>, DatasetError> {
            let img = read_png_u16(&path)?;
            if (img.width, img.height) != (info.width, info.height) {
                return Err(DatasetError::Size {
                    path,
                    width: img.width,
                    height: img.height,
                    expected_width: info.width,
                    expected_height: info.height,
                });
            }
            Ok(img.data)
        };
        Ok(Scene {
            info: info.clone(),
            depth_mm: load(self.depth_path(&info.name))?,
            truth: load(self.truth_path(&info.name))?,
        })
    }
}

/// A decoded 16-bit greyscale image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageU16 {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Values, row-major.
    pub data: Vec<u16>,
}

/// Reads a 16-bit greyscale PNG.
pub fn read_png_u16(path: &Path) -> Result<ImageU16, DatasetError> {
    let png_err = |message: String| DatasetError::Png {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|source| DatasetError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let decoder = png::Decoder::new(BufReader::new(file));
    let mut reader = decoder
        .read_info()
        .map_err(|e| png_err(format!("not a readable PNG: {e}")))?;
    let (color, depth) = reader.output_color_type();
    if color != png::ColorType::Grayscale || depth != png::BitDepth::Sixteen {
        return Err(png_err(format!(
            "expected a 16-bit greyscale PNG, found {color:?} with {depth:?} bits"
        )));
    }
    // The header alone must not decide the allocation (fuzzing: a 60000x60000 header of a
    // 69-byte file asked for 7.2 GB); images are at most a depth frame's capacity.
    let (w, h) = (reader.info().width, reader.info().height);
    if w as usize > MAX_DEPTH_WIDTH || h as usize > MAX_DEPTH_HEIGHT {
        return Err(png_err(format!(
            "image size {w}x{h} exceeds the largest depth image ({MAX_DEPTH_WIDTH}x{MAX_DEPTH_HEIGHT})"
        )));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| png_err("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| png_err(format!("cannot decode: {e}")))?;
    let (width, height) = (info.width as usize, info.height as usize);
    let data = buf[..info.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect::<Vec<_>>();
    if data.len() != width * height {
        return Err(png_err(format!(
            "decoded {} values for a {width}x{height} image",
            data.len()
        )));
    }
    Ok(ImageU16 {
        width,
        height,
        data,
    })
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    bytes: &[u8],
) -> Result<(), DatasetError> {
    let err = |message: String| DatasetError::Write {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::create(path).map_err(|e| err(e.to_string()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    enc.set_color(color);
    enc.set_depth(depth);
    let mut writer = enc.write_header().map_err(|e| err(e.to_string()))?;
    writer
        .write_image_data(bytes)
        .map_err(|e| err(e.to_string()))?;
    writer.finish().map_err(|e| err(e.to_string()))
}

/// Writes a 16-bit greyscale PNG.
pub fn write_png_u16(
    path: &Path,
    width: usize,
    height: usize,
    data: &[u16],
) -> Result<(), DatasetError> {
    assert_eq!(data.len(), width * height, "image buffer size");
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    write_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
    )
}

/// Writes a label image as a false-colour RGB PNG (label 0 black), for looking at results.
pub fn write_png_labels_rgb(
    path: &Path,
    width: usize,
    height: usize,
    labels: &[u16],
) -> Result<(), DatasetError> {
    assert_eq!(labels.len(), width * height, "image buffer size");
    let bytes: Vec<u8> = labels
        .iter()
        .flat_map(|&l| {
            if l == 0 {
                [0, 0, 0]
            } else {
                // Golden-ratio hue walk: neighbouring ids get distinct colours.
                let h = (f64::from(l) * 0.618_033_988_75).fract() * 6.0;
                let x = 1.0 - (h % 2.0 - 1.0).abs();
                let (r, g, b) = match h as u32 {
                    0 => (1.0, x, 0.0),
                    1 => (x, 1.0, 0.0),
                    2 => (0.0, 1.0, x),
                    3 => (0.0, x, 1.0),
                    4 => (x, 0.0, 1.0),
                    _ => (1.0, 0.0, x),
                };
                let c = |v: f64| (55.0 + 200.0 * v) as u8;
                [c(r), c(g), c(b)]
            }
        })
        .collect();
    write_png(
        path,
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &bytes,
    )
}

/// The shared data folder: `$SHARED_DATA`, else `<manifest>/../../../shared/data` for this
/// crate's manifest folder.
pub fn shared_data_dir() -> PathBuf {
    std::env::var_os("SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../../shared/data")
                .to_path_buf()
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("seg-dataset-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("png")).unwrap();
        d
    }

    const SUMMARY: &str =
        r#"{"a": {"width": 4, "height": 3, "fx": 5.0, "fy": 5.0, "cx": 1.5, "cy": 1.0, "x": 1}}"#;

    #[test]
    fn png_round_trip_and_scene_loading() {
        let d = temp_dir("ok");
        std::fs::write(d.join("summary.json"), SUMMARY).unwrap();
        let depth: Vec<u16> = (0..12).map(|i| 1000 + i * 300).collect();
        let truth: Vec<u16> = (0..12).map(|i| i % 3).collect();
        write_png_u16(&d.join("png/a_depth_mm.png"), 4, 3, &depth).unwrap();
        write_png_u16(&d.join("png/a_label_objects.png"), 4, 3, &truth).unwrap();
        let ds = Dataset::open(&d).unwrap();
        assert_eq!(ds.scenes.len(), 1);
        assert_eq!(ds.scenes[0].intrinsics.cx, 1.5);
        let s = ds.load(&ds.scenes[0]).unwrap();
        assert_eq!(s.depth_mm, depth);
        assert_eq!(s.truth, truth);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn errors_name_the_file() {
        let d = temp_dir("bad");
        let e = Dataset::open(&d.join("nope")).unwrap_err().to_string();
        assert!(
            e.contains("nope") && e.contains("not a dataset folder"),
            "{e}"
        );
        let e = Dataset::open(&d).unwrap_err().to_string();
        assert!(
            e.contains("summary.json") && e.contains("cannot read"),
            "{e}"
        );
        std::fs::write(d.join("summary.json"), "{\"a\": {\"width\": 4}}").unwrap();
        let e = Dataset::open(&d).unwrap_err().to_string();
        assert!(
            e.contains("summary.json") && e.contains("missing field"),
            "{e}"
        );
        std::fs::write(d.join("summary.json"), SUMMARY).unwrap();
        let ds = Dataset::open(&d).unwrap();
        let e = ds.load(&ds.scenes[0]).unwrap_err().to_string();
        assert!(
            e.contains("a_depth_mm.png") && e.contains("cannot read"),
            "{e}"
        );
        // Wrong size.
        write_png_u16(&d.join("png/a_depth_mm.png"), 2, 2, &[1, 2, 3, 4]).unwrap();
        let e = ds.load(&ds.scenes[0]).unwrap_err().to_string();
        assert!(
            e.contains("a_depth_mm.png") && e.contains("2x2, summary.json gives 4x3"),
            "{e}"
        );
        // Wrong format: 8-bit RGB.
        write_png_labels_rgb(&d.join("png/a_depth_mm.png"), 4, 3, &[1; 12]).unwrap();
        let e = ds.load(&ds.scenes[0]).unwrap_err().to_string();
        assert!(e.contains("expected a 16-bit greyscale PNG"), "{e}");
        // Not a PNG at all.
        std::fs::write(d.join("png/a_depth_mm.png"), b"hello").unwrap();
        let e = ds.load(&ds.scenes[0]).unwrap_err().to_string();
        assert!(
            e.contains("a_depth_mm.png") && e.contains("not a readable PNG"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// The fuzz regression input: a valid PNG header of a 16-bit greyscale image of
    /// 60000x60000 with almost no pixel data (the header alone asks for gigabytes).
    const HUGE_HEADER_PNG: &[u8] =
        include_bytes!("../../../fuzz/regressions/depth_png/gray16-60000x60000-header.png");

    #[test]
    fn fuzz_huge_png_header_is_rejected_before_allocating() {
        let d = temp_dir("huge");
        let path = d.join("png/huge.png");
        std::fs::write(&path, HUGE_HEADER_PNG).unwrap();
        let e = read_png_u16(&path).unwrap_err().to_string();
        assert!(e.contains("60000x60000") && e.contains("exceeds"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
