//! Coloured point clouds as PLY and PCD files (binary little-endian, x y z float32 and colour),
//! the readers for them, and the per-camera palette of the cloud exports.
//!
//! PLY: `element vertex N` with `float x, y, z` and `uchar red, green, blue`, as read by plyfile,
//! Open3D, MeshLab and CloudCompare. PCD (v0.7, PCL's format): `FIELDS x y z rgb`, `SIZE 4 4 4 4`,
//! `TYPE F F F F`, `DATA binary`, with the colour packed PCL's way: the bits of `0x00RRGGBB`
//! stored as a float32. The readers take these and the common variants (ASCII data, other scalar
//! properties or fields, `rgb` or `rgba` as an unsigned integer) so files from other tools come in.

use std::io::{self, Write};

use crate::FormatError;

/// One point of a cloud: a position in metres (in the frame the file says) and a colour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColouredPoint {
    pub position_m: [f32; 3],
    pub rgb: [u8; 3],
}

/// Distinct colours for the cameras of a per-camera cloud export (Tableau 10), by camera index.
pub fn camera_colour(index: usize) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 10] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ];
    PALETTE[index % PALETTE.len()]
}

/// A header comment on one line (PLY and PCD comments end at the line's end).
fn one_line(comment: &str) -> String {
    comment
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect()
}

/// Writes a binary little-endian PLY file of `points`, with `comments` in its header.
pub fn write_ply<W: Write>(
    out: &mut W,
    points: &[ColouredPoint],
    comments: &[String],
) -> io::Result<()> {
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    for c in comments {
        header.push_str(&format!("comment {}\n", one_line(c)));
    }
    header.push_str(&format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    ));
    out.write_all(header.as_bytes())?;
    let mut body = Vec::with_capacity(points.len() * 15);
    for p in points {
        for v in p.position_m {
            body.extend_from_slice(&v.to_le_bytes());
        }
        body.extend_from_slice(&p.rgb);
    }
    out.write_all(&body)
}

/// PCL's packed colour: the bits of `0x00RRGGBB` as a float32.
pub fn pack_rgb(rgb: [u8; 3]) -> f32 {
    f32::from_bits((u32::from(rgb[0]) << 16) | (u32::from(rgb[1]) << 8) | u32::from(rgb[2]))
}

/// The colour in PCL's packed `rgb` float.
pub fn unpack_rgb(packed: f32) -> [u8; 3] {
    let bits = packed.to_bits();
    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
}

/// Writes a binary PCD v0.7 file of `points` (`FIELDS x y z rgb`), with `comments` in its header.
pub fn write_pcd<W: Write>(
    out: &mut W,
    points: &[ColouredPoint],
    comments: &[String],
) -> io::Result<()> {
    let mut header = String::from("# .PCD v0.7 - Point Cloud Data file format\n");
    for c in comments {
        header.push_str(&format!("# {}\n", one_line(c)));
    }
    header.push_str(&format!(
        "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
         WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n",
        n = points.len()
    ));
    out.write_all(header.as_bytes())?;
    let mut body = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p.position_m {
            body.extend_from_slice(&v.to_le_bytes());
        }
        body.extend_from_slice(&pack_rgb(p.rgb).to_le_bytes());
    }
    out.write_all(&body)
}

/// The type of one scalar value in a PLY property or a PCD field.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn ply(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn pcd(kind: &str, size: usize) -> Option<Self> {
        Some(match (kind, size) {
            ("I", 1) => Self::I8,
            ("U", 1) => Self::U8,
            ("I", 2) => Self::I16,
            ("U", 2) => Self::U16,
            ("I", 4) => Self::I32,
            ("U", 4) => Self::U32,
            ("F", 4) => Self::F32,
            ("F", 8) => Self::F64,
            _ => return None,
        })
    }

    /// The value at the start of `b` (little-endian) as f64, and its raw bits for packed colours.
    fn read_le(self, b: &[u8]) -> (f64, u64) {
        let mut raw = [0u8; 8];
        raw[..self.size()].copy_from_slice(&b[..self.size()]);
        let bits = u64::from_le_bytes(raw);
        let value = match self {
            Self::I8 => f64::from(raw[0] as i8),
            Self::U8 => f64::from(raw[0]),
            Self::I16 => f64::from(i16::from_le_bytes([raw[0], raw[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([raw[0], raw[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]])),
            Self::F64 => f64::from_le_bytes(raw),
        };
        (value, bits)
    }
}

/// Splits `bytes` after the header line `last` (e.g. `end_header`); returns the header lines and
/// the data.
fn split_header<'a>(
    bytes: &'a [u8],
    is_last: impl Fn(&str) -> bool,
    what: &str,
) -> Result<(Vec<String>, &'a [u8]), FormatError> {
    let mut lines = Vec::new();
    let mut pos = 0;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| FormatError::at(lines.len() + 1, format!("{what} header is not text")))?
            .trim_end_matches('\r')
            .to_owned();
        pos = (end + 1).min(bytes.len());
        let last = is_last(line.trim());
        lines.push(line);
        if last {
            return Ok((lines, &bytes[pos..]));
        }
        if lines.len() > 10_000 {
            break;
        }
    }
    Err(FormatError::Invalid(format!(
        "{what} header never ends (no end line found)"
    )))
}

/// Where x, y, z and the colour are among a point's values.
struct Layout {
    /// (name, type) of each value of a point, in order.
    values: Vec<(String, Scalar)>,
}

impl Layout {
    fn index(&self, name: &str) -> Option<usize> {
        self.values.iter().position(|(n, _)| n == name)
    }

    fn stride(&self) -> usize {
        self.values.iter().map(|(_, s)| s.size()).sum()
    }

    /// Reads `count` points: binary little-endian when `binary`, whitespace-separated text else.
    fn read(
        &self,
        data: &[u8],
        count: usize,
        binary: bool,
        what: &str,
    ) -> Result<Vec<ColouredPoint>, FormatError> {
        let xyz = ["x", "y", "z"].map(|n| self.index(n));
        let [Some(ix), Some(iy), Some(iz)] = xyz else {
            return Err(FormatError::Invalid(format!(
                "{what}: points need x, y and z values"
            )));
        };
        let channels = ["red", "green", "blue"].map(|n| self.index(n));
        let packed = self.index("rgb").or_else(|| self.index("rgba"));
        let colour = |vals: &[(f64, u64)]| -> [u8; 3] {
            if let [Some(r), Some(g), Some(b)] = channels {
                let c = |i: usize| vals[i].0.clamp(0.0, 255.0) as u8;
                return [c(r), c(g), c(b)];
            }
            if let Some(i) = packed {
                let bits = vals[i].1 as u32;
                return [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8];
            }
            [255, 255, 255]
        };
        let mut points = Vec::with_capacity(count.min(1 << 24));
        let mut vals = vec![(0.0, 0u64); self.values.len()];
        if binary {
            let stride = self.stride();
            let need = stride.checked_mul(count).ok_or_else(|| {
                FormatError::Invalid(format!("{what}: point count {count} too large"))
            })?;
            if data.len() < need {
                return Err(FormatError::Invalid(format!(
                    "{what}: {count} points need {need} data bytes, the file has {}",
                    data.len()
                )));
            }
            for chunk in data[..need].chunks_exact(stride) {
                let mut off = 0;
                for (v, (_, s)) in vals.iter_mut().zip(&self.values) {
                    *v = s.read_le(&chunk[off..]);
                    off += s.size();
                }
                points.push(ColouredPoint {
                    position_m: [vals[ix].0 as f32, vals[iy].0 as f32, vals[iz].0 as f32],
                    rgb: colour(&vals),
                });
            }
        } else {
            let text = std::str::from_utf8(data)
                .map_err(|_| FormatError::Invalid(format!("{what}: ASCII data is not text")))?;
            let mut tokens = text.split_ascii_whitespace();
            for k in 0..count {
                for (v, (name, s)) in vals.iter_mut().zip(&self.values) {
                    let token = tokens.next().ok_or_else(|| {
                        FormatError::Invalid(format!("{what}: point {k} is missing {name}"))
                    })?;
                    let value: f64 = token.parse().map_err(|_| {
                        FormatError::Invalid(format!("{what}: point {k}: {name} {token:?}"))
                    })?;
                    // A packed colour written as text is the float's value (PCL) or an integer.
                    let bits = match s {
                        Scalar::F32 => u64::from((value as f32).to_bits()),
                        _ => value as u64,
                    };
                    *v = (value, bits);
                }
                points.push(ColouredPoint {
                    position_m: [vals[ix].0 as f32, vals[iy].0 as f32, vals[iz].0 as f32],
                    rgb: colour(&vals),
                });
            }
        }
        Ok(points)
    }
}

/// Reads the vertices of a PLY file (binary little-endian or ASCII).
pub fn read_ply(bytes: &[u8]) -> Result<Vec<ColouredPoint>, FormatError> {
    if !bytes.starts_with(b"ply") {
        return Err(FormatError::Invalid(
            "not a PLY file: no `ply` magic".into(),
        ));
    }
    let (lines, data) = split_header(bytes, |l| l == "end_header", "PLY")?;
    let mut binary = None;
    let mut count = None;
    let mut in_vertex = false;
    let mut before_vertex = 0usize;
    let mut layout = Layout { values: Vec::new() };
    for (i, line) in lines.iter().enumerate() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", "ascii", _] => binary = Some(false),
            ["format", other, _] => {
                return Err(FormatError::at(
                    i + 1,
                    format!("PLY format {other} is not supported; use binary_little_endian"),
                ));
            }
            ["element", name, n] => {
                if count.is_some() {
                    in_vertex = false;
                    continue;
                }
                let n: usize = n
                    .parse()
                    .map_err(|_| FormatError::at(i + 1, format!("bad element count {n:?}")))?;
                if *name == "vertex" {
                    count = Some(n);
                    in_vertex = true;
                } else {
                    // Elements before the vertices would have to be skipped record by record.
                    before_vertex += n;
                }
            }
            ["property", "list", ..] if in_vertex => {
                return Err(FormatError::at(i + 1, "list properties of vertices"));
            }
            ["property", ty, name] if in_vertex => {
                let s = Scalar::ply(ty)
                    .ok_or_else(|| FormatError::at(i + 1, format!("unknown PLY type {ty:?}")))?;
                layout.values.push(((*name).to_owned(), s));
            }
            _ => {}
        }
    }
    let binary = binary.ok_or_else(|| FormatError::Invalid("PLY header has no format".into()))?;
    let count =
        count.ok_or_else(|| FormatError::Invalid("PLY file has no vertex element".into()))?;
    if before_vertex > 0 {
        return Err(FormatError::Invalid(
            "PLY elements before the vertices are not supported".into(),
        ));
    }
    layout.read(data, count, binary, "PLY")
}

/// Reads the points of a PCD file (`DATA binary` or `ascii`).
pub fn read_pcd(bytes: &[u8]) -> Result<Vec<ColouredPoint>, FormatError> {
    let (lines, data) = split_header(bytes, |l| l.starts_with("DATA"), "PCD")?;
    let mut fields: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<String> = Vec::new();
    let mut counts: Vec<usize> = Vec::new();
    let mut points = None;
    let mut width_height = (None, None);
    let mut binary = false;
    for (i, line) in lines.iter().enumerate() {
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else { continue };
        let rest: Vec<&str> = words.collect();
        let numbers = |what: &str| -> Result<Vec<usize>, FormatError> {
            rest.iter()
                .map(|w| {
                    w.parse()
                        .map_err(|_| FormatError::at(i + 1, format!("bad {what} {w:?}")))
                })
                .collect()
        };
        match key {
            "FIELDS" => fields = rest.iter().map(|s| (*s).to_owned()).collect(),
            "SIZE" => sizes = numbers("SIZE")?,
            "TYPE" => types = rest.iter().map(|s| (*s).to_owned()).collect(),
            "COUNT" => counts = numbers("COUNT")?,
            "WIDTH" => width_height.0 = numbers("WIDTH")?.first().copied(),
            "HEIGHT" => width_height.1 = numbers("HEIGHT")?.first().copied(),
            "POINTS" => points = numbers("POINTS")?.first().copied(),
            "DATA" => match rest.first().copied() {
                Some("binary") => binary = true,
                Some("ascii") => binary = false,
                other => {
                    return Err(FormatError::at(
                        i + 1,
                        format!("PCD DATA {other:?} is not supported; use binary or ascii"),
                    ));
                }
            },
            _ => {}
        }
    }
    if fields.is_empty() || sizes.len() != fields.len() || types.len() != fields.len() {
        return Err(FormatError::Invalid(
            "PCD header needs FIELDS, SIZE and TYPE of the same length".into(),
        ));
    }
    if counts.is_empty() {
        counts = vec![1; fields.len()];
    }
    if counts.len() != fields.len() {
        return Err(FormatError::Invalid(
            "PCD COUNT has another length than FIELDS".into(),
        ));
    }
    let mut layout = Layout { values: Vec::new() };
    for (((name, size), ty), count) in fields.iter().zip(&sizes).zip(&types).zip(&counts) {
        let s = Scalar::pcd(ty, *size).ok_or_else(|| {
            FormatError::Invalid(format!("PCD field {name}: TYPE {ty} SIZE {size} unknown"))
        })?;
        for k in 0..*count {
            let n = if k == 0 {
                name.clone()
            } else {
                format!("{name}#{k}")
            };
            layout.values.push((n, s));
        }
    }
    let count = match (points, width_height) {
        (Some(p), _) => p,
        (None, (Some(w), Some(h))) => w * h,
        _ => return Err(FormatError::Invalid("PCD header has no POINTS".into())),
    };
    layout.read(data, count, binary, "PCD")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<ColouredPoint> {
        (0..50)
            .map(|i| ColouredPoint {
                position_m: [i as f32 * 0.01, -0.5 + i as f32 * 1e-3, 1.25],
                rgb: [i as u8 * 5, 255 - i as u8, 7],
            })
            .collect()
    }

    #[test]
    fn ply_round_trips_and_has_the_documented_header() {
        let mut out = Vec::new();
        write_ply(&mut out, &cloud(), &["session 3\nsecond line".into()]).expect("writes");
        let text = String::from_utf8_lossy(&out[..300]);
        assert!(text.starts_with(
            "ply\nformat binary_little_endian 1.0\ncomment session 3 second line\n\
             element vertex 50\nproperty float x\n"
        ));
        let header_len = text.find("end_header\n").expect("end") + "end_header\n".len();
        assert_eq!(out.len(), header_len + 50 * 15);
        assert_eq!(read_ply(&out).expect("reads"), cloud());
    }

    #[test]
    fn pcd_round_trips_with_pcl_packed_colour() {
        let mut out = Vec::new();
        write_pcd(&mut out, &cloud(), &["boothcap".into()]).expect("writes");
        let text = String::from_utf8_lossy(&out[..400]);
        assert!(text.contains("FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"));
        assert!(
            text.contains("WIDTH 50\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 50\nDATA binary\n")
        );
        assert_eq!(read_pcd(&out).expect("reads"), cloud());
        // PCL's packing: 0x00RRGGBB as the float's bits.
        assert_eq!(pack_rgb([1, 2, 3]).to_bits(), 0x0001_0203);
        assert_eq!(unpack_rgb(pack_rgb([200, 100, 50])), [200, 100, 50]);
    }

    #[test]
    fn reads_ascii_variants_of_other_tools() {
        let ply = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
            property double z\nproperty float nx\nproperty uchar red\nproperty uchar green\n\
            property uchar blue\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n\
            1 2 3 0.5 10 20 30\n4 5 6 0.5 40 50 60\n";
        let p = read_ply(ply).expect("ascii ply");
        assert_eq!(p[1].position_m, [4.0, 5.0, 6.0]);
        assert_eq!(p[1].rgb, [40, 50, 60]);
        let pcd = b"VERSION .7\nFIELDS x y z rgba\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n\
            WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0.1 0.2 0.3 16909060\n";
        let p = read_pcd(pcd).expect("ascii pcd");
        assert_eq!(p[0].rgb, [2, 3, 4]);
        assert!((p[0].position_m[2] - 0.3).abs() < 1e-7);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let cases: &[(&[u8], &str)] = &[
            (b"hello", "no `ply` magic"),
            (
                b"ply\nformat binary_big_endian 1.0\nend_header\n",
                "binary_big_endian",
            ),
            (
                b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                  property float y\nproperty float z\nend_header\n\0\0\0\0",
                "3 points need 36 data bytes",
            ),
            (b"ply\nformat ascii 1.0\nelement vertex 1\n", "never ends"),
            (
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
                "need x, y and z",
            ),
        ];
        for (bytes, want) in cases {
            let e = read_ply(bytes).expect_err(want).to_string();
            assert!(e.contains(want), "{e} / {want}");
        }
        let e = read_pcd(b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nDATA binary\n")
            .expect_err("sizes")
            .to_string();
        assert!(e.contains("same length"), "{e}");
        let e =
            read_pcd(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\nDATA binary_compressed\n")
                .expect_err("compressed")
                .to_string();
        assert!(e.contains("binary_compressed"), "{e}");
    }
}
