//! 16-bit depth and label PNGs, and 8-bit previews for looking at them.

use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use shared_types::{MAX_DEPTH_HEIGHT, MAX_DEPTH_WIDTH};

/// A PNG image that could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PngError {
    /// The file could not be opened or created.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a PNG the decoder can read.
    #[error("{}: not a readable PNG: {message}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// The PNG is readable but not a depth image this crate accepts.
    #[error("{}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, e.g. "8-bit RGB, expected 16-bit grayscale".
        message: String,
    },
    /// The image could not be encoded.
    #[error("{}: cannot write the PNG: {message}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
}

/// Width and height of a 16-bit grayscale PNG, checked without decoding the pixels.
///
/// Fails when the file is not a PNG, not 16-bit single-channel, or larger than a
/// `DepthFrame` holds (1280 x 720).
pub fn depth_png_size(path: &Path) -> Result<(u32, u32), PngError> {
    let file = std::fs::File::open(path).map_err(|source| PngError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    let info = decoder.read_header_info().map_err(|e| PngError::Decode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    check_depth_format(
        path,
        info.width,
        info.height,
        info.color_type,
        info.bit_depth,
    )?;
    Ok((info.width, info.height))
}

fn check_depth_format(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
) -> Result<(), PngError> {
    if color != png::ColorType::Grayscale || depth != png::BitDepth::Sixteen {
        return Err(PngError::Format {
            path: path.to_path_buf(),
            message: format!(
                "{}-bit {color:?} image, expected a 16-bit grayscale depth image",
                depth as u8
            ),
        });
    }
    if width == 0
        || height == 0
        || width as usize > MAX_DEPTH_WIDTH
        || height as usize > MAX_DEPTH_HEIGHT
    {
        return Err(PngError::Format {
            path: path.to_path_buf(),
            message: format!(
                "image size {width}x{height} outside 1x1..={MAX_DEPTH_WIDTH}x{MAX_DEPTH_HEIGHT}"
            ),
        });
    }
    Ok(())
}

/// Decodes a 16-bit grayscale PNG straight into `out` (row-major, at least `width * height`
/// entries; the rest is left alone) and returns `(width, height)`.
pub fn read_depth_png_into(path: &Path, out: &mut [u16]) -> Result<(u32, u32), PngError> {
    let file = std::fs::File::open(path).map_err(|source| PngError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let decode_err = |e: png::DecodingError| PngError::Decode {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut reader = png::Decoder::new(BufReader::new(file))
        .read_info()
        .map_err(decode_err)?;
    let (width, height, color, depth) = {
        let i = reader.info();
        (i.width, i.height, i.color_type, i.bit_depth)
    };
    check_depth_format(path, width, height, color, depth)?;
    let n = width as usize * height as usize;
    if out.len() < n {
        return Err(PngError::Format {
            path: path.to_path_buf(),
            message: format!(
                "image of {width}x{height} does not fit the buffer of {} pixels",
                out.len()
            ),
        });
    }
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut out[..n]);
    reader.next_frame(bytes).map_err(decode_err)?;
    // PNG stores 16-bit samples big-endian.
    for v in &mut out[..n] {
        *v = u16::from_be(*v);
    }
    Ok((width, height))
}

/// Reads a 16-bit grayscale PNG into a new buffer: `(width, height, pixels)`.
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>), PngError> {
    let (w, h) = depth_png_size(path)?;
    let mut buf = vec![0u16; w as usize * h as usize];
    read_depth_png_into(path, &mut buf)?;
    Ok((w, h, buf))
}

/// Writes `pixels` (row-major, `width * height`) as a 16-bit grayscale PNG.
pub fn write_gray16_png(
    path: &Path,
    width: u32,
    height: u32,
    pixels: &[u16],
) -> Result<(), PngError> {
    let bytes: Vec<u8> = pixels.iter().flat_map(|v| v.to_be_bytes()).collect();
    write_png(
        path,
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
    )
}

/// Writes 8-bit RGB pixels (`width * height * 3` bytes) as a PNG.
pub fn write_rgb8_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), PngError> {
    write_png(
        path,
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        rgb,
    )
}

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), PngError> {
    let enc_err = |e: png::EncodingError| PngError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let file = std::fs::File::create(path).map_err(|source| PngError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut enc = png::Encoder::new(BufWriter::new(file), width, height);
    enc.set_color(color);
    enc.set_depth(depth);
    let mut writer = enc.write_header().map_err(enc_err)?;
    writer.write_image_data(data).map_err(enc_err)?;
    writer.finish().map_err(enc_err)
}

/// An 8-bit RGB preview of a depth image: near = bright, far = dark, scaled between the 2nd
/// and 98th percentile of the valid depths; invalid pixels (0) are dark red.
pub fn depth_preview_rgb(depth: &[u16]) -> Vec<u8> {
    let mut valid: Vec<u16> = depth.iter().copied().filter(|&d| d != 0).collect();
    valid.sort_unstable();
    let (lo, hi) = if valid.is_empty() {
        (0.0, 1.0)
    } else {
        let at = |q: f64| f64::from(valid[((valid.len() - 1) as f64 * q) as usize]);
        let (lo, hi) = (at(0.02), at(0.98));
        (lo, if hi > lo { hi } else { lo + 1.0 })
    };
    depth
        .iter()
        .flat_map(|&d| {
            if d == 0 {
                [90, 0, 0]
            } else {
                let t = ((f64::from(d) - lo) / (hi - lo)).clamp(0.0, 1.0);
                let g = (255.0 - 215.0 * t) as u8;
                [g, g, g]
            }
        })
        .collect()
}

/// An 8-bit RGB shaded relief of a depth image (units of `depth_scale_m`) seen by `camera`:
/// surface normals from neighbouring pixels, lit from the camera, so that small bumps and
/// edges show; invalid pixels (0) are dark red.
pub fn depth_shaded_rgb(depth: &[u16], camera: &crate::CameraModel, depth_scale_m: f64) -> Vec<u8> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let point = |u: usize, v: usize| {
        let d = depth[v * w + u];
        (d != 0).then(|| camera.unproject(u as f64, v as f64, f64::from(d) * depth_scale_m))
    };
    let light = nalgebra::Vector3::new(0.3, -0.5, -1.0).normalize();
    let mut out = Vec::with_capacity(w * h * 3);
    for v in 0..h {
        for u in 0..w {
            let Some(p) = point(u, v) else {
                out.extend_from_slice(&[90, 0, 0]);
                continue;
            };
            let du = point((u + 1).min(w - 1), v).zip(point(u.saturating_sub(1), v));
            let dv = point(u, (v + 1).min(h - 1)).zip(point(u, v.saturating_sub(1)));
            let shade = match (du, dv) {
                (Some((a, b)), Some((c, d))) => {
                    let n = (c - d).cross(&(a - b)); // towards the camera
                    match n.try_normalize(1e-12) {
                        Some(n) => n.dot(&light).max(0.0),
                        None => 0.5,
                    }
                }
                _ => 0.5,
            };
            // Fade with distance a little, so that overlapping surfaces stay apart.
            let fade = (1.2 - 0.25 * p.z).clamp(0.5, 1.0);
            let g = (20.0 + 235.0 * shade * fade) as u8;
            out.extend_from_slice(&[g, g, g]);
        }
    }
    out
}

/// An 8-bit RGB preview of a label image: a distinct colour per label, black for 0.
pub fn labels_preview_rgb(labels: &[u16]) -> Vec<u8> {
    labels
        .iter()
        .flat_map(|&l| {
            if l == 0 {
                return [0, 0, 0];
            }
            // Golden-ratio hue steps give well-separated colours for small labels.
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
            let s = |c: f64| (60.0 + 195.0 * c) as u8;
            [s(r), s(g), s(b)]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_png_round_trips_and_rejects_8_bit() {
        let dir = std::env::temp_dir().join(format!("cam-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("d.png");
        let px: Vec<u16> = (0..12).map(|i| i * 5000).collect();
        write_gray16_png(&p, 4, 3, &px).unwrap();
        assert_eq!(read_depth_png(&p).unwrap(), (4, 3, px));
        let rgb = dir.join("rgb.png");
        write_rgb8_png(&rgb, 2, 2, &[0; 12]).unwrap();
        let e = read_depth_png(&rgb).unwrap_err().to_string();
        assert!(e.contains("rgb.png") && e.contains("8-bit Rgb"), "{e}");
        let mut small = [0u16; 4];
        assert!(read_depth_png_into(&p, &mut small).is_err());
    }
}
