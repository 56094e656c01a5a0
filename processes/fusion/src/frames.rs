//! Folders of depth frames in the 7-Scenes / tsdf-fusion sample layout, read strictly.
//!
//! - `frame-XXXXXX.depth.png`: 16-bit grayscale PNG, depth in millimetres, 0 or 65535 =
//!   no measurement; every frame has the same size;
//! - `frame-XXXXXX.pose.txt`: the 4x4 camera-to-world matrix (row-major, metres), last row
//!   `0 0 0 1`, rotation orthonormal within 1e-2 (it is re-orthonormalised);
//! - `camera-intrinsics.txt`: the 3x3 matrix `fx 0 cx; 0 fy cy; 0 0 1` (in the folder or its
//!   parent).
//!
//! Frames are ordered by their number; numbers need not be contiguous, but every depth image
//! needs its pose file. Every error names the file and what was expected.

use std::io::BufReader;
use std::path::{Path, PathBuf};

use crate::math::{Pinhole, Rigid};

/// A folder that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum FramesError {
    /// The folder could not be listed or a file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// No `frame-*.depth.png` in the folder.
    #[error("{}: no frame-XXXXXX.depth.png files (expected the 7-Scenes / tsdf-fusion layout)", dir.display())]
    NoFrames {
        /// The folder.
        dir: PathBuf,
    },
    /// A depth image has no pose file.
    #[error("{}: missing (every frame-XXXXXX.depth.png needs frame-XXXXXX.pose.txt)", path.display())]
    MissingPose {
        /// The missing pose file.
        path: PathBuf,
    },
    /// No intrinsics file.
    #[error("{}: missing camera-intrinsics.txt (also looked in the parent folder)", dir.display())]
    MissingIntrinsics {
        /// The folder.
        dir: PathBuf,
    },
    /// A file holds something other than expected.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// One frame of a folder.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameFile {
    /// The frame number.
    pub number: u64,
    /// The depth image.
    pub depth_path: PathBuf,
    /// The camera-to-world pose.
    pub world_from_camera: Rigid,
}

/// A checked folder: intrinsics, image size, frames with poses.
#[derive(Debug, Clone)]
pub struct FrameFolder {
    /// The folder.
    pub dir: PathBuf,
    /// The intrinsics file used.
    pub intrinsics_path: PathBuf,
    /// Intrinsics of the depth images.
    pub intrinsics: Pinhole,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Frames by number.
    pub frames: Vec<FrameFile>,
}

fn invalid(path: &Path, message: impl Into<String>) -> FramesError {
    FramesError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn numbers(path: &Path, text: &str, expected: usize) -> Result<Vec<f64>, FramesError> {
    let mut out = Vec::with_capacity(expected);
    for (i, tok) in text.split_whitespace().enumerate() {
        let v: f64 = tok
            .parse()
            .map_err(|_| invalid(path, format!("value {} is {tok:?}, not a number", i + 1)))?;
        if !v.is_finite() {
            return Err(invalid(
                path,
                format!("value {} is {tok}, expected a finite number", i + 1),
            ));
        }
        out.push(v);
    }
    if out.len() != expected {
        return Err(invalid(
            path,
            format!("holds {} numbers, expected {expected}", out.len()),
        ));
    }
    Ok(out)
}

/// Parses a 3x3 intrinsics matrix.
pub fn parse_intrinsics(path: &Path, text: &str) -> Result<Pinhole, FramesError> {
    let m = numbers(path, text, 9)?;
    let k = Pinhole {
        fx: m[0] as f32,
        fy: m[4] as f32,
        cx: m[2] as f32,
        cy: m[5] as f32,
    };
    let zeros = [m[1], m[3], m[6], m[7]];
    if zeros.iter().any(|v| v.abs() > 1e-9) || (m[8] - 1.0).abs() > 1e-9 {
        return Err(invalid(
            path,
            format!(
                "expected fx 0 cx / 0 fy cy / 0 0 1, found {m:?} (skew and a last row other than 0 0 1 are not supported)"
            ),
        ));
    }
    if !(k.fx > 0.0 && k.fy > 0.0) {
        return Err(invalid(
            path,
            format!(
                "focal lengths must be positive, found fx {} fy {}",
                k.fx, k.fy
            ),
        ));
    }
    Ok(k)
}

/// Parses a 4x4 camera-to-world matrix.
pub fn parse_pose(path: &Path, text: &str) -> Result<Rigid, FramesError> {
    let m = numbers(path, text, 16)?;
    let last = [m[12], m[13], m[14], m[15]];
    if last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs() > 1e-6 {
        return Err(invalid(
            path,
            format!("last row is {last:?}, expected 0 0 0 1"),
        ));
    }
    let r = nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let orth = (r.transpose() * r - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if orth > 1e-2 || r.determinant() <= 0.0 {
        return Err(invalid(
            path,
            format!(
                "the rotation part is not a rotation (|RᵀR − I| = {orth:.2e}, det = {:.3})",
                r.determinant()
            ),
        ));
    }
    // Nearest rotation (polar decomposition via SVD).
    let svd = r.svd(true, true);
    let (u, vt) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let rot = u * vt;
    let iso = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(m[3], m[7], m[11]),
        nalgebra::UnitQuaternion::from_matrix(&rot),
    );
    Ok(Rigid::from_isometry(&iso))
}

fn frame_number(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("frame-")?.strip_suffix(".depth.png")?;
    (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))
        .then(|| digits.parse().ok())?
}

impl FrameFolder {
    /// Lists and checks the folder: every pose file, the intrinsics and the size of every
    /// depth image (headers only) are read now, so that bad input fails before integrating.
    pub fn open(dir: &Path) -> Result<Self, FramesError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| FramesError::Io { path, source }
        };
        let mut numbered = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io(dir))? {
            let entry = entry.map_err(io(dir))?;
            let name = entry.file_name();
            if let Some(n) = name.to_str().and_then(frame_number) {
                numbered.push((n, entry.path()));
            }
        }
        if numbered.is_empty() {
            return Err(FramesError::NoFrames {
                dir: dir.to_path_buf(),
            });
        }
        numbered.sort();
        let intrinsics_path = [
            dir.join("camera-intrinsics.txt"),
            dir.join("../camera-intrinsics.txt"),
        ]
        .into_iter()
        .find(|p| p.is_file())
        .ok_or_else(|| FramesError::MissingIntrinsics {
            dir: dir.to_path_buf(),
        })?;
        let text = std::fs::read_to_string(&intrinsics_path).map_err(io(&intrinsics_path))?;
        let intrinsics = parse_intrinsics(&intrinsics_path, &text)?;
        let mut frames = Vec::with_capacity(numbered.len());
        let mut size: Option<(usize, usize, PathBuf)> = None;
        for (number, depth_path) in numbered {
            let name = depth_path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default();
            let pose_path = depth_path.with_file_name(name.replace(".depth.png", ".pose.txt"));
            if !pose_path.is_file() {
                return Err(FramesError::MissingPose { path: pose_path });
            }
            let text = std::fs::read_to_string(&pose_path).map_err(io(&pose_path))?;
            let world_from_camera = parse_pose(&pose_path, &text)?;
            let (w, h) = png_size(&depth_path)?;
            match &size {
                None => size = Some((w, h, depth_path.clone())),
                Some((w0, h0, first)) if (*w0, *h0) != (w, h) => {
                    return Err(invalid(
                        &depth_path,
                        format!(
                            "image is {w}x{h}, but {} is {w0}x{h0}; every frame must have the same size",
                            first.display()
                        ),
                    ));
                }
                Some(_) => {}
            }
            frames.push(FrameFile {
                number,
                depth_path,
                world_from_camera,
            });
        }
        let (width, height, _) = size.expect("at least one frame");
        if intrinsics.cx < -0.5
            || intrinsics.cx > width as f32
            || intrinsics.cy < -0.5
            || intrinsics.cy > height as f32
        {
            return Err(invalid(
                &intrinsics_path,
                format!(
                    "principal point ({}, {}) lies outside the {width}x{height} images",
                    intrinsics.cx, intrinsics.cy
                ),
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            intrinsics_path,
            intrinsics,
            width,
            height,
            frames,
        })
    }

    /// Decodes frame `i`'s depth into `out` (millimetres; 65535 becomes 0).
    pub fn read_depth(&self, i: usize, out: &mut Vec<u16>) -> Result<(), FramesError> {
        let f = &self.frames[i];
        read_png16(&f.depth_path, self.width, self.height, out)?;
        for v in out.iter_mut() {
            if *v == u16::MAX {
                *v = 0;
            }
        }
        Ok(())
    }
}

fn decoder(path: &Path) -> Result<png::Decoder<BufReader<std::fs::File>>, FramesError> {
    let f = std::fs::File::open(path).map_err(|source| FramesError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(png::Decoder::new(BufReader::new(f)))
}

fn check_format(
    path: &Path,
    color: png::ColorType,
    depth: png::BitDepth,
) -> Result<(), FramesError> {
    if color != png::ColorType::Grayscale || depth != png::BitDepth::Sixteen {
        return Err(invalid(
            path,
            format!(
                "{}-bit {color:?} PNG, expected a 16-bit grayscale depth image (millimetres)",
                depth as u8
            ),
        ));
    }
    Ok(())
}

fn png_size(path: &Path) -> Result<(usize, usize), FramesError> {
    let mut d = decoder(path)?;
    let info = d
        .read_header_info()
        .map_err(|e| invalid(path, format!("not a readable PNG: {e}")))?;
    check_format(path, info.color_type, info.bit_depth)?;
    if info.width == 0 || info.height == 0 {
        return Err(invalid(path, "empty image"));
    }
    // Bounds the decode buffer `read_png16` allocates from the header (fuzzing: a
    // 60000x60000 header of a 69-byte file asked for 7.2 GB).
    let (max_w, max_h) = (
        shared_types::MAX_DEPTH_WIDTH,
        shared_types::MAX_DEPTH_HEIGHT,
    );
    if info.width as usize > max_w || info.height as usize > max_h {
        return Err(invalid(
            path,
            format!(
                "image is {}x{}, larger than a depth frame ({max_w}x{max_h})",
                info.width, info.height
            ),
        ));
    }
    Ok((info.width as usize, info.height as usize))
}

fn read_png16(
    path: &Path,
    width: usize,
    height: usize,
    out: &mut Vec<u16>,
) -> Result<(), FramesError> {
    let mut reader = decoder(path)?
        .read_info()
        .map_err(|e| invalid(path, format!("not a readable PNG: {e}")))?;
    let (w, h, color, depth) = {
        let i = reader.info();
        (
            i.width as usize,
            i.height as usize,
            i.color_type,
            i.bit_depth,
        )
    };
    check_format(path, color, depth)?;
    if (w, h) != (width, height) {
        return Err(invalid(
            path,
            format!("image is {w}x{h}, expected {width}x{height}"),
        ));
    }
    out.resize(w * h, 0);
    reader
        .next_frame(bytemuck::cast_slice_mut(out.as_mut_slice()))
        .map_err(|e| invalid(path, format!("cannot decode: {e}")))?;
    for v in out.iter_mut() {
        *v = u16::from_be(*v);
    }
    Ok(())
}

/// Writes a 16-bit grayscale PNG (tests, benchmarks, the Open3D peer's input).
pub fn write_png16(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[u16],
) -> Result<(), FramesError> {
    let err = |m: String| invalid(path, m);
    let f = std::fs::File::create(path).map_err(|source| FramesError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), width as u32, height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(|e| err(e.to_string()))?;
    let bytes: Vec<u8> = pixels.iter().flat_map(|v| v.to_be_bytes()).collect();
    w.write_image_data(&bytes).map_err(|e| err(e.to_string()))?;
    w.finish().map_err(|e| err(e.to_string()))
}

/// Writes a folder in the layout this module reads: `camera-intrinsics.txt`, and per frame
/// `frame-XXXXXX.depth.png` (millimetres) and `frame-XXXXXX.pose.txt`.
pub fn write_frame(
    dir: &Path,
    number: usize,
    width: usize,
    height: usize,
    depth_mm: &[u16],
    world_from_camera: &Rigid,
) -> Result<(), FramesError> {
    write_png16(
        &dir.join(format!("frame-{number:06}.depth.png")),
        width,
        height,
        depth_mm,
    )?;
    let r = &world_from_camera.rotation;
    let t = world_from_camera.translation;
    let text = format!(
        "{:.9e} {:.9e} {:.9e} {:.9e}\n{:.9e} {:.9e} {:.9e} {:.9e}\n{:.9e} {:.9e} {:.9e} {:.9e}\n0 0 0 1\n",
        r[0][0],
        r[0][1],
        r[0][2],
        t[0],
        r[1][0],
        r[1][1],
        r[1][2],
        t[1],
        r[2][0],
        r[2][1],
        r[2][2],
        t[2]
    );
    let path = dir.join(format!("frame-{number:06}.pose.txt"));
    std::fs::write(&path, text).map_err(|source| FramesError::Io { path, source })
}

/// Writes `camera-intrinsics.txt` into `dir`.
pub fn write_intrinsics(dir: &Path, k: &Pinhole) -> Result<(), FramesError> {
    let path = dir.join("camera-intrinsics.txt");
    let text = format!("{} 0 {}\n0 {} {}\n0 0 1\n", k.fx, k.cx, k.fy, k.cy);
    std::fs::write(&path, text).map_err(|source| FramesError::Io { path, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fusion-frames-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn reads_a_folder_and_names_bad_files() {
        let dir = temp_dir("ok");
        let k = Pinhole {
            fx: 585.0,
            fy: 585.0,
            cx: 3.5,
            cy: 2.5,
        };
        write_intrinsics(&dir, &k).unwrap();
        let depth: Vec<u16> = (0..48)
            .map(|i| if i == 5 { u16::MAX } else { 1000 + i })
            .collect();
        let mut pose = Rigid::IDENTITY;
        pose.translation = [0.1, 0.2, 0.3];
        write_frame(&dir, 10, 8, 6, &depth, &pose).unwrap();
        write_frame(&dir, 2, 8, 6, &depth, &Rigid::IDENTITY).unwrap();
        let f = FrameFolder::open(&dir).unwrap();
        assert_eq!(f.frames.len(), 2);
        assert_eq!(f.frames[0].number, 2);
        assert_eq!((f.width, f.height), (8, 6));
        assert_eq!(f.intrinsics, k);
        assert!((f.frames[1].world_from_camera.translation[2] - 0.3).abs() < 1e-6);
        let mut buf = Vec::new();
        f.read_depth(1, &mut buf).unwrap();
        assert_eq!(buf[5], 0, "65535 is no measurement");
        assert_eq!(buf[6], 1006);

        // A frame of another size is named.
        write_frame(&dir, 11, 4, 6, &depth[..24], &Rigid::IDENTITY).unwrap();
        let e = FrameFolder::open(&dir).unwrap_err().to_string();
        assert!(
            e.contains("frame-000011.depth.png") && e.contains("4x6"),
            "{e}"
        );
        std::fs::remove_file(dir.join("frame-000011.depth.png")).unwrap();
        // A missing pose is named.
        std::fs::remove_file(dir.join("frame-000010.pose.txt")).unwrap();
        let e = FrameFolder::open(&dir).unwrap_err().to_string();
        assert!(
            e.contains("frame-000010.pose.txt") && e.contains("missing"),
            "{e}"
        );
        // A bad pose is named with the reason.
        std::fs::write(
            dir.join("frame-000010.pose.txt"),
            "1 0 0 0\n0 1 0 0\n0 0 1 0\n",
        )
        .unwrap();
        let e = FrameFolder::open(&dir).unwrap_err().to_string();
        assert!(e.contains("holds 12 numbers, expected 16"), "{e}");
        std::fs::write(
            dir.join("frame-000010.pose.txt"),
            "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1",
        )
        .unwrap();
        let e = FrameFolder::open(&dir).unwrap_err().to_string();
        assert!(e.contains("not a rotation"), "{e}");
        // Bad intrinsics.
        std::fs::write(
            dir.join("camera-intrinsics.txt"),
            "585 0 320 0 585 240 0 0 2",
        )
        .unwrap();
        let e = FrameFolder::open(&dir).unwrap_err().to_string();
        assert!(e.contains("camera-intrinsics.txt"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
        let empty = temp_dir("empty");
        assert!(matches!(
            FrameFolder::open(&empty),
            Err(FramesError::NoFrames { .. })
        ));
        let _ = std::fs::remove_dir_all(&empty);
    }

    /// The fuzz regression input: a valid PNG header of a 16-bit greyscale image of
    /// 60000x60000 with almost no pixel data (the header alone asks for gigabytes).
    const HUGE_HEADER_PNG: &[u8] =
        include_bytes!("../../../fuzz/regressions/depth_png/gray16-60000x60000-header.png");

    #[test]
    fn fuzz_huge_png_header_is_rejected_before_allocating() {
        let dir = temp_dir("huge");
        write_intrinsics(
            &dir,
            &Pinhole {
                fx: 525.0,
                fy: 525.0,
                cx: 2.0,
                cy: 2.0,
            },
        )
        .unwrap();
        write_frame(&dir, 0, 4, 4, &[1000; 16], &Rigid::IDENTITY).unwrap();
        std::fs::write(dir.join("frame-000000.depth.png"), HUGE_HEADER_PNG).unwrap();
        let e = FrameFolder::open(&dir).unwrap_err().to_string();
        assert!(
            e.contains("60000x60000") && e.contains("larger than"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
