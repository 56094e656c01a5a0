//! Reading PCD point clouds (PCL's format): ASCII, binary and binary_compressed (LZF), any
//! field layout, v0.5 and v0.7 headers.
//!
//! Every malformed input gives a [`PcdError`] naming the file and what is wrong; nothing here
//! panics on bad data (the reader is fuzzed).

use std::path::{Path, PathBuf};

/// A PCD file that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct PcdError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

/// Storage type of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    /// Signed integer (`I`).
    Signed,
    /// Unsigned integer (`U`).
    Unsigned,
    /// IEEE float (`F`).
    Float,
}

/// One field of the header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Name (`x`, `normal_x`, `rgb`, ...).
    pub name: String,
    /// Bytes per element: 1, 2, 4 or 8.
    pub size: usize,
    /// Storage type.
    pub ty: FieldType,
    /// Elements per point.
    pub count: usize,
}

/// How the data section is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataKind {
    /// Whitespace-separated text, one point per line.
    Ascii,
    /// Packed little-endian records, point after point.
    Binary,
    /// LZF-compressed, field after field (structure of arrays).
    BinaryCompressed,
}

/// A decoded PCD file: header plus every field as `f64` per point.
#[derive(Debug, Clone)]
pub struct Pcd {
    /// Fields in header order.
    pub fields: Vec<Field>,
    /// Width (points per row; = points for unorganized clouds).
    pub width: usize,
    /// Height (rows; 1 for unorganized clouds).
    pub height: usize,
    /// Viewpoint: translation (x, y, z) then quaternion (w, x, y, z), as in the header.
    pub viewpoint: [f64; 7],
    /// Data storage.
    pub data: DataKind,
    /// Values, point-major: `values[point * stride + column]` where columns are the fields'
    /// elements in order.
    values: Vec<f64>,
    stride: usize,
}

impl Pcd {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.width * self.height
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn column(&self, name: &str) -> Option<usize> {
        let mut col = 0;
        for f in &self.fields {
            if f.name == name {
                return Some(col);
            }
            col += f.count;
        }
        None
    }

    /// Whether the cloud has field `name`.
    pub fn has_field(&self, name: &str) -> bool {
        self.column(name).is_some()
    }

    /// The first element of field `name` of every point.
    pub fn field(&self, name: &str) -> Option<impl Iterator<Item = f64> + '_> {
        let c = self.column(name)?;
        Some(self.values.chunks_exact(self.stride).map(move |p| p[c]))
    }

    /// The finite `x y z` points (NaN points of organized clouds are skipped), with their
    /// index in the cloud.
    pub fn xyz(&self) -> Option<Vec<(usize, [f64; 3])>> {
        let (cx, cy, cz) = (self.column("x")?, self.column("y")?, self.column("z")?);
        Some(
            self.values
                .chunks_exact(self.stride)
                .enumerate()
                .filter_map(|(i, p)| {
                    let q = [p[cx], p[cy], p[cz]];
                    q.iter().all(|v| v.is_finite()).then_some((i, q))
                })
                .collect(),
        )
    }

    /// The viewpoint position.
    pub fn viewpoint_position(&self) -> [f64; 3] {
        [self.viewpoint[0], self.viewpoint[1], self.viewpoint[2]]
    }
}

/// Reads a PCD file.
pub fn read_pcd(path: &Path) -> Result<Pcd, PcdError> {
    let bytes = std::fs::read(path).map_err(|e| PcdError {
        path: path.to_path_buf(),
        message: format!("cannot read: {e}"),
    })?;
    parse_pcd(&bytes).map_err(|message| PcdError {
        path: path.to_path_buf(),
        message,
    })
}

/// Largest point count accepted (a bound against absurd headers).
pub const MAX_POINTS: usize = 50_000_000;

/// Parses PCD bytes; the error says what is wrong.
pub fn parse_pcd(bytes: &[u8]) -> Result<Pcd, String> {
    let mut pos = 0;
    let mut fields: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<FieldType> = Vec::new();
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let mut viewpoint = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let data;
    let mut line_no = 0;
    loop {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|e| pos + e)
            .ok_or_else(|| "the header ends before its DATA line".to_string())?;
        line_no += 1;
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| format!("not a PCD file: header line {line_no} is not text"))?;
        pos = end + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        let bad = |what: &str| format!("header line {line_no} ({key}): {what}: {line:?}");
        let nums = |rest: &[&str]| -> Result<Vec<usize>, String> {
            rest.iter()
                .map(|w| {
                    w.parse::<usize>()
                        .map_err(|_| bad("expected non-negative integers"))
                })
                .collect()
        };
        match key.as_str() {
            "VERSION" => {}
            "FIELDS" | "COLUMNS" => fields = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => {
                sizes = nums(&rest)?;
                if sizes.iter().any(|s| ![1, 2, 4, 8].contains(s)) {
                    return Err(bad("sizes must be 1, 2, 4 or 8"));
                }
            }
            "TYPE" => {
                types = rest
                    .iter()
                    .map(|t| match *t {
                        "F" => Ok(FieldType::Float),
                        "I" => Ok(FieldType::Signed),
                        "U" => Ok(FieldType::Unsigned),
                        _ => Err(bad("types must be F, I or U")),
                    })
                    .collect::<Result<_, _>>()?
            }
            "COUNT" => counts = Some(nums(&rest)?),
            "WIDTH" => width = Some(*nums(&rest)?.first().ok_or_else(|| bad("missing value"))?),
            "HEIGHT" => height = Some(*nums(&rest)?.first().ok_or_else(|| bad("missing value"))?),
            "POINTS" => points = Some(*nums(&rest)?.first().ok_or_else(|| bad("missing value"))?),
            "VIEWPOINT" => {
                if rest.len() != 7 {
                    return Err(bad("expected 7 numbers"));
                }
                for (v, w) in viewpoint.iter_mut().zip(&rest) {
                    *v = w.parse().map_err(|_| bad("expected numbers"))?;
                }
            }
            "DATA" => {
                data = match rest.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => DataKind::Ascii,
                    Some("binary") => DataKind::Binary,
                    Some("binary_compressed") => DataKind::BinaryCompressed,
                    _ => return Err(bad("expected ascii, binary or binary_compressed")),
                };
                break;
            }
            _ => return Err(bad("unknown header key")),
        }
    }
    let n = fields.len();
    if n == 0 {
        return Err("the header has no FIELDS".into());
    }
    let counts = counts.unwrap_or_else(|| vec![1; n]);
    if sizes.len() != n || types.len() != n || counts.len() != n {
        return Err(format!(
            "FIELDS has {n} entries but SIZE has {}, TYPE {}, COUNT {}",
            sizes.len(),
            types.len(),
            counts.len()
        ));
    }
    if counts.iter().any(|&c| c == 0 || c > 4096) {
        return Err("COUNT values must be between 1 and 4096".into());
    }
    let fields: Vec<Field> = (0..n)
        .map(|i| Field {
            name: fields[i].clone(),
            size: sizes[i],
            ty: types[i],
            count: counts[i],
        })
        .collect();
    for f in &fields {
        if f.ty == FieldType::Float && f.size != 4 && f.size != 8 {
            return Err(format!(
                "field {}: a float must have size 4 or 8, found {}",
                f.name, f.size
            ));
        }
    }
    let width = width.ok_or("the header has no WIDTH")?;
    let height = height.unwrap_or(1);
    let total = width
        .checked_mul(height)
        .filter(|&t| t <= MAX_POINTS)
        .ok_or_else(|| {
            format!("WIDTH {width} x HEIGHT {height} exceeds the limit of {MAX_POINTS} points")
        })?;
    if let Some(p) = points
        && p != total
    {
        return Err(format!(
            "POINTS {p} does not equal WIDTH x HEIGHT = {total}"
        ));
    }
    let stride: usize = fields.iter().map(|f| f.count).sum();
    let record: usize = fields.iter().map(|f| f.size * f.count).sum();
    let body = &bytes[pos..];
    let values = match data {
        DataKind::Ascii => parse_ascii(body, total, stride)?,
        DataKind::Binary => {
            let need = record.checked_mul(total).ok_or("data size overflows")?;
            if body.len() < need {
                return Err(format!(
                    "binary data holds {} bytes, {total} points need {need}",
                    body.len()
                ));
            }
            let mut v = Vec::with_capacity(total * stride);
            for p in 0..total {
                let mut off = p * record;
                for f in &fields {
                    for _ in 0..f.count {
                        v.push(decode(&body[off..off + f.size], f));
                        off += f.size;
                    }
                }
            }
            v
        }
        DataKind::BinaryCompressed => {
            if body.len() < 8 {
                return Err("binary_compressed data lacks its size words".into());
            }
            let csize = u32::from_le_bytes(body[0..4].try_into().expect("4 bytes")) as usize;
            let usize_ = u32::from_le_bytes(body[4..8].try_into().expect("4 bytes")) as usize;
            let need = record.checked_mul(total).ok_or("data size overflows")?;
            if usize_ != need {
                return Err(format!(
                    "binary_compressed data unpacks to {usize_} bytes, {total} points need {need}"
                ));
            }
            if body.len() < 8 + csize {
                return Err(format!(
                    "binary_compressed data claims {csize} bytes, {} present",
                    body.len() - 8
                ));
            }
            let raw = lzf_decompress(&body[8..8 + csize], usize_)?;
            // Structure of arrays (as PCL writes it): field 0 of every point (all of its
            // `count` elements per point), then field 1, ...
            let mut v = vec![0.0; total * stride];
            let mut off = 0;
            let mut col = 0;
            for f in &fields {
                for p in 0..total {
                    for e in 0..f.count {
                        v[p * stride + col + e] = decode(&raw[off..off + f.size], f);
                        off += f.size;
                    }
                }
                col += f.count;
            }
            v
        }
    };
    Ok(Pcd {
        fields,
        width,
        height,
        viewpoint,
        data,
        values,
        stride,
    })
}

fn decode(b: &[u8], f: &Field) -> f64 {
    match (f.ty, f.size) {
        (FieldType::Float, 4) => f32::from_le_bytes(b.try_into().expect("4")) as f64,
        (FieldType::Float, _) => f64::from_le_bytes(b.try_into().expect("8")),
        (FieldType::Unsigned, 1) => b[0] as f64,
        (FieldType::Unsigned, 2) => u16::from_le_bytes(b.try_into().expect("2")) as f64,
        (FieldType::Unsigned, 4) => u32::from_le_bytes(b.try_into().expect("4")) as f64,
        (FieldType::Unsigned, _) => u64::from_le_bytes(b.try_into().expect("8")) as f64,
        (FieldType::Signed, 1) => b[0] as i8 as f64,
        (FieldType::Signed, 2) => i16::from_le_bytes(b.try_into().expect("2")) as f64,
        (FieldType::Signed, 4) => i32::from_le_bytes(b.try_into().expect("4")) as f64,
        (FieldType::Signed, _) => i64::from_le_bytes(b.try_into().expect("8")) as f64,
    }
}

fn parse_ascii(body: &[u8], total: usize, stride: usize) -> Result<Vec<f64>, String> {
    let text = std::str::from_utf8(body).map_err(|_| "ascii data is not text".to_string())?;
    // Reserve no more than the text can hold (a value takes at least a character and a
    // separator): the header alone must not make us allocate (fuzzing found WIDTH x COUNT
    // asking for terabytes).
    let mut v = Vec::with_capacity(total.saturating_mul(stride).min(body.len() / 2 + 1));
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    for p in 0..total {
        let line = lines
            .next()
            .ok_or_else(|| format!("ascii data ends after {p} of {total} points"))?;
        let before = v.len();
        for w in line.split_whitespace() {
            let x: f64 = match w {
                "nan" | "NaN" | "-nan" => f64::NAN,
                _ => w
                    .parse()
                    .map_err(|_| format!("point {p}: {w:?} is not a number"))?,
            };
            v.push(x);
        }
        if v.len() - before != stride {
            return Err(format!(
                "point {p} has {} values, the fields need {stride}",
                v.len() - before
            ));
        }
    }
    Ok(v)
}

/// The largest ratio of output to input bytes of an LZF stream.
const LZF_MAX_EXPANSION: usize = 88;

/// LZF decompression (the format PCL's binary_compressed uses). `expected` is the exact output
/// size; any inconsistency is an error.
pub fn lzf_decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, String> {
    // No LZF stream expands more than 88 times (a 3-byte back reference copies at most 264
    // bytes): a larger claimed size is an error, not an allocation.
    if expected > input.len().saturating_mul(LZF_MAX_EXPANSION) {
        return Err(format!(
            "LZF data of {} bytes cannot unpack to the {expected} bytes the header says",
            input.len()
        ));
    }
    let mut out = Vec::with_capacity(expected);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            if i + len > input.len() || out.len() + len > expected {
                return Err(format!("LZF literal run at input byte {} overruns", i - 1));
            }
            out.extend_from_slice(&input[i..i + len]);
            i += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input
                    .get(i)
                    .ok_or("LZF stream truncated in a back reference")?
                    as usize;
                i += 1;
            }
            let low = *input
                .get(i)
                .ok_or("LZF stream truncated in a back reference")? as usize;
            i += 1;
            let back = ((ctrl & 0x1f) << 8) + low + 1;
            let len = len + 2;
            if back > out.len() || out.len() + len > expected {
                return Err(format!(
                    "LZF back reference at input byte {} points outside the output",
                    i - 2
                ));
            }
            let start = out.len() - back;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != expected {
        return Err(format!(
            "LZF data unpacks to {} bytes, the header says {expected}",
            out.len()
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_with_viewpoint_and_nan() {
        let text = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 1 2 3 1 0 0 0\nPOINTS 3\nDATA ascii\n0 0 1\nnan nan nan\n1 2 3.5\n";
        let p = parse_pcd(text).unwrap();
        assert_eq!(p.len(), 3);
        assert_eq!(p.viewpoint_position(), [1.0, 2.0, 3.0]);
        assert_eq!(
            p.xyz().unwrap(),
            vec![(0, [0.0, 0.0, 1.0]), (2, [1.0, 2.0, 3.5])]
        );
    }

    #[test]
    fn binary_mixed_types() {
        let mut b =
            b"FIELDS x y z label\nSIZE 4 4 4 2\nTYPE F F F U\nWIDTH 2\nHEIGHT 1\nDATA binary\n"
                .to_vec();
        for (x, l) in [(1.5f32, 7u16), (-2.0, 9)] {
            for v in [x, 0.0, 1.0] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&l.to_le_bytes());
        }
        let p = parse_pcd(&b).unwrap();
        assert_eq!(
            p.field("label").unwrap().collect::<Vec<_>>(),
            vec![7.0, 9.0]
        );
        assert_eq!(p.field("x").unwrap().collect::<Vec<_>>(), vec![1.5, -2.0]);
    }

    #[test]
    fn lzf_literals_and_back_references() {
        // "abcabcabcX": literal "abc", back reference len 6 distance 3, literal "X".
        let input = [2, b'a', b'b', b'c', (4 << 5), 2, 0, b'X'];
        assert_eq!(lzf_decompress(&input, 10).unwrap(), b"abcabcabcX");
        assert!(lzf_decompress(&input, 9).is_err());
        assert!(
            lzf_decompress(&[(1 << 5), 5], 3)
                .unwrap_err()
                .contains("outside")
        );
        assert!(
            lzf_decompress(&[5, b'a'], 6)
                .unwrap_err()
                .contains("overruns")
        );
    }

    #[test]
    fn bad_headers_are_errors() {
        for (text, msg) in [
            (&b"FIELDS x\nSIZE 4\nTYPE F\nWIDTH 1\n"[..], "DATA"),
            (
                b"FIELDS x y\nSIZE 4\nTYPE F\nWIDTH 1\nDATA ascii\n",
                "SIZE has 1",
            ),
            (
                b"FIELDS x\nSIZE 3\nTYPE F\nWIDTH 1\nDATA ascii\n",
                "sizes must be",
            ),
            (
                b"FIELDS x\nSIZE 4\nTYPE F\nWIDTH 2\nPOINTS 3\nDATA ascii\n",
                "POINTS 3",
            ),
            (
                b"FIELDS x\nSIZE 4\nTYPE F\nWIDTH 2\nDATA ascii\n1\n",
                "ends after 1",
            ),
            (
                b"FIELDS x\nSIZE 4\nTYPE F\nWIDTH 99999999999\nDATA binary\n",
                "exceeds",
            ),
            (
                b"FIELDS x\nSIZE 4\nTYPE F\nWIDTH 4\nDATA binary\n\0\0",
                "binary data holds 2",
            ),
        ] {
            let e = parse_pcd(text).unwrap_err();
            assert!(e.contains(msg), "{e:?} should mention {msg:?}");
        }
    }

    /// Fuzz regression: a header of 50M points with COUNT 4096 made the ASCII reader reserve
    /// 4.9 TB up front (allocation failure, abort) before reading a single value.
    #[test]
    fn fuzz_ascii_header_does_not_reserve_terabytes() {
        let text = b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 4096 4096 4096\nWIDTH 50000000\nDATA ascii\n1 2 3\n";
        let e = parse_pcd(text).unwrap_err();
        assert!(e.contains("point 0 has 3 values"), "{e}");
    }

    /// Fuzz regression: binary_compressed sizes up to 4 GiB were reserved before the stream
    /// was checked; a stream cannot expand more than 88 times.
    #[test]
    fn fuzz_lzf_claimed_size_is_bounded_by_the_input() {
        let e = lzf_decompress(&[0, 7], 1 << 31).unwrap_err();
        assert!(e.contains("cannot unpack"), "{e}");
        let mut b =
            b"FIELDS x\nSIZE 8\nTYPE F\nCOUNT 4096\nWIDTH 65536\nDATA binary_compressed\n".to_vec();
        b.extend_from_slice(&2u32.to_le_bytes());
        b.extend_from_slice(&(1u32 << 31).to_le_bytes());
        b.extend_from_slice(&[0, 7]);
        let e = parse_pcd(&b).unwrap_err();
        assert!(e.contains("cannot unpack"), "{e}");
        // The largest expansion a real stream has still decodes.
        assert_eq!(
            lzf_decompress(&[0, 7, 0xE0, 255, 0], 265).unwrap(),
            vec![7; 265]
        );
    }
}
