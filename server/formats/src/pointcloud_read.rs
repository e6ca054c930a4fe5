//! The reader of point cloud files: PCD (PCL's format, `DATA ascii` and `binary`) and PLY
//! (`ascii`, `binary_little_endian`, `binary_big_endian`, parsed by [`crate::ply`], the one PLY
//! parser), recognised by content, not by file name; positions in f64, and normals and colours
//! when the file has them. It reads boothcap's own exports (`cloud::write_ply`,
//! `cloud::write_pcd`) and other tools' files alike.
//!
//! Colours come from a PCD `rgb` or `rgba` field of 4 bytes (a float holding the bits of
//! `0x00RRGGBB`, PCL's packing, or an unsigned or signed integer; the alpha byte is ignored) and
//! from PLY `uchar red, green, blue` vertex properties; colours of other types are not read.
//! Points with a non-finite coordinate (the NaNs of an organised PCL cloud where depth was
//! missing) are dropped with their normal and colour, and counted. Errors name the format, the
//! header line or point, and what was wrong.

use boothcap_geometry::math::{Point3, Vector3};
use thiserror::Error;

use crate::ply::{self, PlyError, Scalar, parse_number};

/// Why a cloud file could not be read.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum CloudReadError {
    #[error("not a PCD or PLY file (it starts with {start:?})")]
    UnknownFormat { start: String },
    #[error("{format} header, line {line}: {reason}")]
    Header {
        format: &'static str,
        line: usize,
        reason: String,
    },
    #[error("{format} data, point {point}: {reason}")]
    Data {
        format: &'static str,
        point: usize,
        reason: String,
    },
}

/// A cloud as read from a file: positions (metres, in the file's frame) and, when the file has
/// `normal_x/y/z` (PCD) or `nx/ny/nz` (PLY), one normal per point; when it has colours
/// (module docs), one `[r, g, b]` per point.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    pub points_m: Vec<Point3<f64>>,
    pub normals: Option<Vec<Vector3<f64>>>,
    pub colors: Option<Vec<[u8; 3]>>,
    /// Points left out because a coordinate was NaN or infinite.
    pub dropped_non_finite: usize,
}

/// Reads a PCD or PLY file from its bytes.
pub fn read_point_cloud(bytes: &[u8]) -> Result<PointCloud, CloudReadError> {
    let start = &bytes[..bytes.len().min(16)];
    if start.starts_with(b"ply\n") || start.starts_with(b"ply\r\n") {
        read_ply(bytes)
    } else if start.starts_with(b"#")
        || start.starts_with(b"VERSION")
        || start.starts_with(b"FIELDS")
    {
        read_pcd(bytes)
    } else {
        Err(CloudReadError::UnknownFormat {
            start: String::from_utf8_lossy(start).into_owned(),
        })
    }
}

/// The scalar type of a PCD field: its `TYPE` letter and `SIZE` in bytes.
fn pcd_scalar(kind: &str, size: usize) -> Option<Scalar> {
    Some(match (kind, size) {
        ("I", 1) => Scalar::I8,
        ("U", 1) => Scalar::U8,
        ("I", 2) => Scalar::I16,
        ("U", 2) => Scalar::U16,
        ("I", 4) => Scalar::I32,
        ("U", 4) => Scalar::U32,
        ("I", 8) => Scalar::I64,
        ("U", 8) => Scalar::U64,
        ("F", 4) => Scalar::F32,
        ("F", 8) => Scalar::F64,
        _ => return None,
    })
}

/// Splits off the header: the lines up to and including the one `is_last` accepts, and the byte
/// offset where the data begins.
fn header_lines(
    bytes: &[u8],
    format: &'static str,
    is_last: impl Fn(&str) -> bool,
) -> Result<(Vec<String>, usize), CloudReadError> {
    let mut lines = Vec::new();
    let mut pos = 0;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let line = std::str::from_utf8(&bytes[pos..end]).map_err(|_| CloudReadError::Header {
            format,
            line: lines.len() + 1,
            reason: "the header is not text".to_owned(),
        })?;
        let line = line.trim_end_matches('\r').to_owned();
        pos = (end + 1).min(bytes.len());
        let last = is_last(&line);
        lines.push(line);
        if last {
            return Ok((lines, pos));
        }
        if lines.len() > 10_000 {
            break;
        }
    }
    Err(CloudReadError::Header {
        format,
        line: lines.len(),
        reason: "the header never ends (no DATA line)".to_owned(),
    })
}

/// Where a point's colour sits among its values.
#[derive(Clone, Copy, Debug)]
enum ColourSource {
    /// Three values (PLY `red`, `green`, `blue`), each 0–255.
    Channels([usize; 3]),
    /// One 4-byte value whose bits are `0x??RRGGBB` (PCD `rgb` or `rgba`), passed to
    /// `Builder::push` as `packed_bits`.
    Packed,
}

/// Where x, y, z, the normal components and the colour sit among a point's values.
struct Layout {
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
    colour: Option<ColourSource>,
}

/// Collects the finite points of a file with their normals and colours.
struct Builder {
    layout: Layout,
    points_m: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
    colours: Vec<[u8; 3]>,
    dropped_non_finite: usize,
}

impl Builder {
    /// A builder for at most `capacity` points (a header can claim any number: the caller bounds
    /// it by the data's size).
    fn new(layout: Layout, capacity: usize) -> Self {
        Self {
            points_m: Vec::with_capacity(capacity),
            normals: Vec::new(),
            colours: Vec::new(),
            dropped_non_finite: 0,
            layout,
        }
    }

    /// Adds one point from its values (`packed_bits`: the raw bits of a packed colour, else 0).
    fn push(&mut self, values: &[f64], packed_bits: u32) {
        let [x, y, z] = self.layout.xyz.map(|i| values[i]);
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            self.dropped_non_finite += 1;
            return;
        }
        self.points_m.push(Point3::new(x, y, z));
        if let Some(ni) = self.layout.normal {
            let [a, b, c] = ni.map(|i| values[i]);
            self.normals.push(Vector3::new(a, b, c));
        }
        match self.layout.colour {
            Some(ColourSource::Channels(ci)) => {
                // uchar values: 0–255 already; the clamp only guards the conversion.
                self.colours
                    .push(ci.map(|i| values[i].clamp(0.0, 255.0) as u8));
            }
            Some(ColourSource::Packed) => self.colours.push([
                (packed_bits >> 16) as u8,
                (packed_bits >> 8) as u8,
                packed_bits as u8,
            ]),
            None => {}
        }
    }

    fn finish(self) -> PointCloud {
        PointCloud {
            points_m: self.points_m,
            normals: self.layout.normal.map(|_| self.normals),
            colors: self.layout.colour.map(|_| self.colours),
            dropped_non_finite: self.dropped_non_finite,
        }
    }
}

/// Most values of one PCD field (PCL's largest descriptors have a few hundred).
const MAX_PCD_COUNT: usize = 65_536;

/// Reads a PCD file (v0.5–0.7 header; `DATA ascii` or `binary`).
pub fn read_pcd(bytes: &[u8]) -> Result<PointCloud, CloudReadError> {
    const F: &str = "PCD";
    let (lines, data_start) = header_lines(bytes, F, |l| l.starts_with("DATA"))?;
    let herr = |line: usize, reason: String| CloudReadError::Header {
        format: F,
        line,
        reason,
    };
    let mut fields: Vec<String> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<String> = Vec::new();
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let mut data = "";
    for (i, line) in lines.iter().enumerate() {
        let n = i + 1;
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else { continue };
        let rest: Vec<&str> = words.collect();
        let nums = |what: &str| -> Result<Vec<usize>, CloudReadError> {
            rest.iter()
                .map(|w| {
                    w.parse::<usize>()
                        .map_err(|_| herr(n, format!("{what}: {w:?} is not a whole number")))
                })
                .collect()
        };
        let one = |what: &str| -> Result<usize, CloudReadError> {
            match nums(what)?.as_slice() {
                [v] => Ok(*v),
                _ => Err(herr(n, format!("{what} needs exactly one number"))),
            }
        };
        match key {
            k if k.starts_with('#') => {}
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => fields = rest.iter().map(|s| (*s).to_owned()).collect(),
            "SIZE" => sizes = nums("SIZE")?,
            "TYPE" => types = rest.iter().map(|s| (*s).to_owned()).collect(),
            "COUNT" => {
                let c = nums("COUNT")?;
                // A zero count would make a point of no bytes; a huge one overflows the sums.
                if let Some(bad) = c.iter().find(|c| !(1..=MAX_PCD_COUNT).contains(*c)) {
                    return Err(herr(n, format!("COUNT: {bad} is not 1 to {MAX_PCD_COUNT}")));
                }
                counts = Some(c);
            }
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                data = rest.first().copied().unwrap_or("");
            }
            other => return Err(herr(n, format!("unknown header key {other:?}"))),
        }
    }
    let data_line = lines.len();
    if fields.is_empty() {
        return Err(herr(data_line, "no FIELDS line before DATA".to_owned()));
    }
    let counts = counts.unwrap_or_else(|| vec![1; fields.len()]);
    if sizes.len() != fields.len() || types.len() != fields.len() || counts.len() != fields.len() {
        return Err(herr(
            data_line,
            format!(
                "FIELDS has {} entries but SIZE {}, TYPE {}, COUNT {}",
                fields.len(),
                sizes.len(),
                types.len(),
                counts.len()
            ),
        ));
    }
    let mut scalars = Vec::new();
    for (f, (t, s)) in fields.iter().zip(types.iter().zip(&sizes)) {
        scalars.push(
            pcd_scalar(t, *s)
                .ok_or_else(|| herr(data_line, format!("field {f}: no type {t} of size {s}")))?,
        );
    }
    // Value index of each field's first element (a field with COUNT > 1 spans several).
    let mut first_value = Vec::new();
    let mut total = 0;
    for c in &counts {
        first_value.push(total);
        total += c;
    }
    let index_of = |name: &str| {
        fields
            .iter()
            .position(|f| f == name)
            .map(|i| first_value[i])
    };
    let (Some(x), Some(y), Some(z)) = (index_of("x"), index_of("y"), index_of("z")) else {
        return Err(herr(
            data_line,
            format!("FIELDS {} lack x, y and z", fields.join(" ")),
        ));
    };
    let normal = match (
        index_of("normal_x"),
        index_of("normal_y"),
        index_of("normal_z"),
    ) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    // A packed colour: the first `rgb` or `rgba` field of 4 bytes and COUNT 1.
    let packed = ["rgb", "rgba"].iter().find_map(|name| {
        let i = fields.iter().position(|f| f == name)?;
        (sizes[i] == 4 && counts[i] == 1).then_some((first_value[i], scalars[i]))
    });
    let layout = Layout {
        xyz: [x, y, z],
        normal,
        colour: packed.map(|_| ColourSource::Packed),
    };
    let n_points = match (points, width, height) {
        (Some(p), _, _) => p,
        (None, Some(w), Some(h)) => w.saturating_mul(h),
        _ => {
            return Err(herr(
                data_line,
                "neither POINTS nor WIDTH and HEIGHT".to_owned(),
            ));
        }
    };
    if let (Some(w), Some(h)) = (width, height)
        && w.checked_mul(h) != Some(n_points)
    {
        return Err(herr(
            data_line,
            format!("WIDTH × HEIGHT = {w} × {h} but POINTS {n_points}"),
        ));
    }
    // A header can claim any number of points; every point takes at least a byte.
    let mut cloud = Builder::new(layout, n_points.min(bytes.len() - data_start));
    let derr = |point: usize, reason: String| CloudReadError::Data {
        format: F,
        point,
        reason,
    };
    let body = &bytes[data_start..];
    match data {
        "ascii" => {
            let text = std::str::from_utf8(body)
                .map_err(|_| derr(0, "ASCII data that is not text".to_owned()))?;
            let mut values = vec![0.0; total];
            let mut k = 0;
            for line in text.lines() {
                let line = line.trim();
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                if k == n_points {
                    return Err(derr(k + 1, format!("more points than POINTS {n_points}")));
                }
                let mut got = 0;
                let mut packed_bits = 0;
                for (v, (slot, word)) in values.iter_mut().zip(line.split_whitespace()).enumerate()
                {
                    *slot = parse_number(word)
                        .ok_or_else(|| derr(k + 1, format!("{word:?} is not a number")))?;
                    if let Some((pv, scalar)) = packed
                        && pv == v
                    {
                        packed_bits = packed_text_bits(word, scalar).ok_or_else(|| {
                            derr(k + 1, format!("{word:?} is not a packed colour"))
                        })?;
                    }
                    got += 1;
                }
                if got != total || line.split_whitespace().count() != total {
                    return Err(derr(
                        k + 1,
                        format!(
                            "{} values, the fields need {total}",
                            line.split_whitespace().count()
                        ),
                    ));
                }
                cloud.push(&values, packed_bits);
                k += 1;
            }
            if k != n_points {
                return Err(derr(k, format!("only {k} points, POINTS says {n_points}")));
            }
        }
        "binary" => {
            let stride: usize = scalars.iter().zip(&counts).map(|(s, c)| s.size() * c).sum();
            let need = stride.saturating_mul(n_points);
            if body.len() < need {
                return Err(derr(
                    body.len() / stride.max(1) + 1,
                    format!(
                        "the data ends after {} bytes; {n_points} points of {stride} bytes need {need}",
                        body.len()
                    ),
                ));
            }
            let mut values = vec![0.0; total];
            for p in body[..need].chunks_exact(stride) {
                let mut off = 0;
                let mut v = 0;
                let mut packed_bits = 0;
                for (s, c) in scalars.iter().zip(&counts) {
                    for _ in 0..*c {
                        let b = &p[off..off + s.size()];
                        values[v] = s.decode(b, true);
                        if let Some((pv, _)) = packed
                            && pv == v
                            && let [b0, b1, b2, b3] = *b
                        {
                            // The raw bits: a float's value would not keep a NaN's payload.
                            packed_bits = u32::from_le_bytes([b0, b1, b2, b3]);
                        }
                        off += s.size();
                        v += 1;
                    }
                }
                cloud.push(&values, packed_bits);
            }
        }
        "binary_compressed" => {
            return Err(herr(
                data_line,
                "DATA binary_compressed is not supported: save the cloud as ascii or binary \
                 (pcl_convert_pcd_ascii_binary IN OUT 1)"
                    .to_owned(),
            ));
        }
        other => {
            return Err(herr(
                data_line,
                format!("DATA {other:?}: expected ascii or binary"),
            ));
        }
    }
    Ok(cloud.finish())
}

/// The bits of a packed colour written as text: an integer is the bits themselves (PCL writes a
/// float `rgb` field so in ASCII, since an opaque colour's float is a NaN), else a float `rgb`'s
/// value is parsed and its bits taken.
fn packed_text_bits(word: &str, scalar: Scalar) -> Option<u32> {
    if let Ok(bits) = word.parse::<u32>() {
        return Some(bits);
    }
    match scalar {
        Scalar::I32 => word.parse::<i32>().ok().map(|v| v as u32),
        Scalar::F32 => word.parse::<f32>().ok().map(f32::to_bits),
        _ => None,
    }
}

/// Reads a PLY file's `vertex` element (ascii, binary_little_endian or binary_big_endian)
/// through [`crate::ply`]; the elements before it are walked over, those after it not read.
/// A data error in an element before the vertices is reported at point 0 with that element's
/// name and item.
pub fn read_ply(bytes: &[u8]) -> Result<PointCloud, CloudReadError> {
    const F: &str = "PLY";
    let herr = |line: usize, reason: String| CloudReadError::Header {
        format: F,
        line,
        reason,
    };
    let file = ply::parse(bytes).map_err(|e| from_ply(e, ""))?;
    let Some(vi) = file.element("vertex") else {
        return Err(herr(file.header_lines, "no vertex element".to_owned()));
    };
    let vertex = &file.elements[vi];
    let scalar_index = |names: &[&str]| names.iter().find_map(|n| vertex.scalar(n)).map(|s| s.0);
    let (Some(x), Some(y), Some(z)) = (
        scalar_index(&["x"]),
        scalar_index(&["y"]),
        scalar_index(&["z"]),
    ) else {
        return Err(herr(
            vertex.line,
            "the vertex element lacks x, y and z".to_owned(),
        ));
    };
    let normal = match (
        scalar_index(&["nx", "normal_x"]),
        scalar_index(&["ny", "normal_y"]),
        scalar_index(&["nz", "normal_z"]),
    ) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let uchar_index = |name: &str| match vertex.scalar(name) {
        Some((i, Scalar::U8)) => Some(i),
        _ => None,
    };
    let colour = match (
        uchar_index("red"),
        uchar_index("green"),
        uchar_index("blue"),
    ) {
        (Some(r), Some(g), Some(b)) => Some(ColourSource::Channels([r, g, b])),
        _ => None,
    };
    let layout = Layout {
        xyz: [x, y, z],
        normal,
        colour,
    };
    let mut cloud = Builder::new(layout, file.capacity(vi));
    let mut values = Vec::with_capacity(vertex.properties.len());
    file.walk_first(vi + 1, |item| {
        if item.element == vi {
            values.clear();
            values.extend((0..vertex.properties.len()).map(|p| item.scalar(p)));
            cloud.push(&values, 0);
        }
        Ok(())
    })
    .map_err(|e| from_ply(e, &vertex.name))?;
    Ok(cloud.finish())
}

/// A PLY parser's error as the cloud reader's: a data error of the `vertices` element at its
/// point, one of another element at point 0.
fn from_ply(e: PlyError, vertices: &str) -> CloudReadError {
    const F: &str = "PLY";
    match e {
        PlyError::Header { line, reason } => CloudReadError::Header {
            format: F,
            line,
            reason,
        },
        PlyError::Data {
            element,
            item,
            reason,
        } if element == vertices => CloudReadError::Data {
            format: F,
            point: item,
            reason,
        },
        PlyError::Data {
            element,
            item,
            reason,
        } => CloudReadError::Data {
            format: F,
            point: 0,
            reason: format!("before the vertices, {element} {item}: {reason}"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared(path: &str) -> Vec<u8> {
        let p = format!("{}/../../../shared/data/{path}", env!("CARGO_MANIFEST_DIR"));
        std::fs::read(&p).unwrap_or_else(|e| panic!("{p}: {e}"))
    }

    #[test]
    fn reads_pcl_bunny_ascii_pcd_with_normals() {
        let c = read_point_cloud(&shared("registration/bun0.pcd")).expect("bun0");
        assert_eq!(c.points_m.len(), 397);
        assert_eq!(c.dropped_non_finite, 0);
        let first = c.points_m[0];
        assert!((first - Point3::new(0.0054215998, 0.11349, 0.040748999)).norm() < 1e-12);
        let n = c.normals.as_ref().expect("normals");
        assert_eq!(n.len(), 397);
        assert!((n[0] - Vector3::new(-0.16884723, -0.45159745, -0.87609947)).norm() < 1e-12);
        assert_eq!(c.colors, None, "the bunny has no colour field");
        let c4 = read_point_cloud(&shared("registration/bun4.pcd")).expect("bun4");
        assert_eq!(c4.points_m.len(), 361);
        assert_eq!(c4.normals, None, "bun4 is x y z only");
        assert_eq!(c4.colors, None);
    }

    #[test]
    fn reads_pcl_organised_binary_pcd_and_drops_its_nans() {
        let c = read_point_cloud(&shared(
            "pcl-kinect-v1/frame_20121214T142255.814212_cloud.pcd",
        ))
        .expect("binary PCD");
        assert_eq!(c.points_m.len() + c.dropped_non_finite, 640 * 480);
        // 88.4 % of the depth pixels are valid (data/README.md).
        let valid = c.points_m.len() as f64 / (640.0 * 480.0);
        assert!((valid - 0.884).abs() < 0.001, "{valid}");
        assert!(c.normals.is_none());
        assert!(c.points_m.iter().all(|p| p.z > 0.3 && p.z < 10.0));
    }

    #[test]
    fn pcl_kinect_cloud_colours_and_depths_are_the_tiffs() {
        let stem = "pcl-kinect-v1/frame_20121214T142255.814212";
        let c = read_point_cloud(&shared(&format!("{stem}_cloud.pcd"))).expect("binary PCD");
        let tiff = |name: &str| {
            image::load_from_memory_with_format(
                &shared(&format!("{stem}_{name}.tiff")),
                image::ImageFormat::Tiff,
            )
            .unwrap_or_else(|e| panic!("{name} tiff: {e}"))
        };
        let rgb = tiff("rgb").into_rgb8();
        let depth = match tiff("depth") {
            image::DynamicImage::ImageLuma16(d) => d,
            other => panic!("depth is {:?}, not 16-bit", other.color()),
        };
        assert_eq!((rgb.width(), rgb.height()), (640, 480));
        assert_eq!((depth.width(), depth.height()), (640, 480));
        let colours = c.colors.as_ref().expect("the rgba field is read");
        assert_eq!(colours.len(), c.points_m.len());
        // The cloud is organised, row-major; its finite points are the pixels with a depth
        // (data/README.md), so the kept points are those pixels in order.
        let valid: Vec<(u32, u32)> = depth
            .enumerate_pixels()
            .filter(|(_, _, d)| d.0[0] > 0)
            .map(|(u, v, _)| (u, v))
            .collect();
        assert_eq!(valid.len(), c.points_m.len());
        let mut worst_z_m = 0.0f64;
        for ((&(u, v), p), colour) in valid.iter().zip(&c.points_m).zip(colours) {
            assert_eq!(*colour, rgb.get_pixel(u, v).0, "colour at pixel ({u}, {v})");
            let z_m = f64::from(depth.get_pixel(u, v).0[0]) * 0.001;
            worst_z_m = worst_z_m.max((p.z - z_m).abs());
        }
        assert!(worst_z_m < 1e-6, "worst depth difference {worst_z_m} m");
        // Not all one colour: the scene has a floor, a laptop and a box.
        let mut distinct = colours.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert!(distinct.len() > 1000, "{} distinct colours", distinct.len());
        println!(
            "{} points ({} NaN dropped), colours identical to the TIFF's ({} distinct), worst \
             depth difference {worst_z_m:.1e} m",
            c.points_m.len(),
            c.dropped_non_finite,
            distinct.len()
        );
    }

    fn ply_header(format: &str, n: usize, extra: &str) -> String {
        format!(
            "ply\nformat {format} 1.0\ncomment made by a test\nelement vertex {n}\n\
             property float x\nproperty float y\nproperty float z\n\
             property float nx\nproperty float ny\nproperty float nz\nproperty uchar red\n\
             {extra}end_header\n"
        )
    }

    #[test]
    fn reads_ply_ascii_and_binary_alike() {
        let pts = [[0.5f32, -1.25, 2.0], [1.0, 2.0, 3.0], [f32::NAN, 0.0, 1.0]];
        let mut ascii = ply_header(
            "ascii",
            3,
            "element face 1\nproperty list uchar int vertex_indices\n",
        );
        for p in &pts {
            ascii.push_str(&format!("{} {} {} 0 0 1 200\n", p[0], p[1], p[2]));
        }
        ascii.push_str("3 0 1 2\n");
        let mut le = ply_header("binary_little_endian", 3, "").into_bytes();
        let mut be = ply_header("binary_big_endian", 3, "").into_bytes();
        for p in &pts {
            for v in p.iter().chain(&[0.0, 0.0, 1.0]) {
                le.extend_from_slice(&v.to_le_bytes());
                be.extend_from_slice(&v.to_be_bytes());
            }
            le.push(200);
            be.push(200);
        }
        for bytes in [ascii.into_bytes(), le, be] {
            let c = read_point_cloud(&bytes).expect("ply");
            assert_eq!(
                c.points_m,
                vec![Point3::new(0.5, -1.25, 2.0), Point3::new(1.0, 2.0, 3.0)]
            );
            assert_eq!(c.normals, Some(vec![Vector3::z(), Vector3::z()]));
            assert_eq!(c.dropped_non_finite, 1);
            // `red` without `green` and `blue` is no colour.
            assert_eq!(c.colors, None);
        }
    }

    #[test]
    fn reads_ply_colours_of_ascii_and_binary_files_with_other_elements() {
        // Other tools' layout: doubles, a lone nx (no normal), colours, faces after the vertices.
        let ply = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n\
            property double z\nproperty float nx\nproperty uchar red\nproperty uchar green\n\
            property uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
            1 2 3 0.5 10 20 30\nnan 0 0 0.5 1 1 1\n4 5 6 0.5 40 50 60\n3 0 1 2\n";
        let c = read_point_cloud(ply).expect("ascii ply");
        assert_eq!(
            c.points_m,
            vec![Point3::new(1.0, 2.0, 3.0), Point3::new(4.0, 5.0, 6.0)]
        );
        assert_eq!(c.colors, Some(vec![[10, 20, 30], [40, 50, 60]]));
        assert_eq!(c.normals, None);
        assert_eq!(c.dropped_non_finite, 1);
        // Big-endian binary, colours before the position, an element before the vertices.
        let mut be = b"ply\nformat binary_big_endian 1.0\nelement camera 1\nproperty float f\n\
            element vertex 2\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
            property float x\nproperty float y\nproperty float z\nend_header\n"
            .to_vec();
        be.extend_from_slice(&525.0f32.to_be_bytes());
        for (rgb, p) in [
            ([255u8, 0, 7], [0.25f32, 0.5, 0.75]),
            ([1, 2, 3], [-1.0, -2.0, -3.0]),
        ] {
            be.extend_from_slice(&rgb);
            for v in p {
                be.extend_from_slice(&v.to_be_bytes());
            }
        }
        let c = read_point_cloud(&be).expect("big-endian ply");
        assert_eq!(
            c.points_m,
            vec![Point3::new(0.25, 0.5, 0.75), Point3::new(-1.0, -2.0, -3.0)]
        );
        assert_eq!(c.colors, Some(vec![[255, 0, 7], [1, 2, 3]]));
        // Float colour channels are not read as colours; the points still are.
        let float_rgb =
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nproperty float red\nproperty float green\nproperty float blue\n\
            end_header\n1 2 3 0.5 0.5 0.5\n";
        let c = read_point_cloud(float_rgb).expect("float colours");
        assert_eq!(c.points_m.len(), 1);
        assert_eq!(c.colors, None);
    }

    #[test]
    fn reads_pcd_packed_colours_as_float_or_integer_in_ascii_and_binary() {
        // 0x01020304 as rgba U: alpha 1, colour (2, 3, 4).
        let pcd = b"VERSION .7\nFIELDS x y z rgba\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n\
            WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0.1 0.2 0.3 16909060\n";
        let c = read_point_cloud(pcd).expect("ascii rgba");
        assert_eq!(c.colors, Some(vec![[2, 3, 4]]));
        assert!((c.points_m[0].z - 0.3).abs() < 1e-12);
        // A float rgb in ASCII: PCL writes the bits as an integer (opaque colours are NaNs as
        // floats); older writers its value, here the denormal 0x00102030.
        let denormal = f32::from_bits(0x0010_2030);
        let text = format!(
            "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
             WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 {}\n4 5 6 {denormal:e}\n",
            0xff80_40c0u32
        );
        let c = read_point_cloud(text.as_bytes()).expect("ascii rgb");
        assert_eq!(c.colors, Some(vec![[0x80, 0x40, 0xc0], [0x10, 0x20, 0x30]]));
        // Binary: an opaque colour (its float a NaN) keeps its bits; a NaN point drops its colour.
        let mut b = b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
            WIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA binary\n"
            .to_vec();
        for (p, bits) in [
            ([0.5f32, 0.5, 1.0], 0xff01_0203u32),
            ([f32::NAN, f32::NAN, f32::NAN], 0xff99_9999),
            ([1.5, -0.5, 2.0], 0xfffe_fdfc),
        ] {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&bits.to_le_bytes());
        }
        let c = read_point_cloud(&b).expect("binary rgb");
        assert_eq!(c.colors, Some(vec![[1, 2, 3], [0xfe, 0xfd, 0xfc]]));
        assert_eq!(c.points_m.len(), 2);
        assert_eq!(c.dropped_non_finite, 1);
        // A packed colour that is not a number is named.
        let bad = b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nPOINTS 1\n\
            DATA ascii\n1 2 3 0.5\n";
        let err = read_point_cloud(bad)
            .expect_err("float in a U field")
            .to_string();
        assert!(
            err.contains("point 1: \"0.5\" is not a packed colour"),
            "{err}"
        );
    }

    #[test]
    fn reads_binary_pcd_with_double_and_multi_count_fields() {
        let mut b = b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z hist\nSIZE 8 8 8 2\nTYPE F F F U\n\
COUNT 1 1 1 3\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n"
            .to_vec();
        for p in [[1.0f64, 2.0, 3.0], [-4.0, 5.5, 6.25]] {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            for h in [7u16, 8, 9] {
                b.extend_from_slice(&h.to_le_bytes());
            }
        }
        let c = read_point_cloud(&b).expect("pcd");
        assert_eq!(
            c.points_m,
            vec![Point3::new(1.0, 2.0, 3.0), Point3::new(-4.0, 5.5, 6.25)]
        );
        // One byte short: the error says so.
        let err = read_point_cloud(&b[..b.len() - 1]).expect_err("short");
        assert!(err.to_string().contains("the data ends after"), "{err}");
    }

    #[test]
    fn bad_files_get_errors_that_name_the_problem() {
        let check = |bytes: &[u8], expect: &str| {
            let err = read_point_cloud(bytes).expect_err("bad").to_string();
            assert!(err.contains(expect), "{err:?} lacks {expect:?}");
        };
        check(b"hello world", "not a PCD or PLY file");
        check(
            b"VERSION 0.7\nFIELDS a b\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n",
            "lack x, y and z",
        );
        check(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\nDATA ascii\n1 2 3\n",
            "only 1 points, POINTS says 2",
        );
        check(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 two 3\n",
            "PCD data, point 1: \"two\" is not a number",
        );
        check(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA binary_compressed\n",
            "binary_compressed is not supported",
        );
        check(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n",
            "SIZE 2",
        );
        check(b"VERSION 0.7\nFIELDS x y z\n", "never ends");
        // Found by the fuzz target `formats_cloud`: COUNT 0 everywhere made a point of no
        // bytes, and `chunks_exact(0)` panicked.
        check(
            b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 8 4 4 4\nTYPE F F F F\nCOUNT 0  0 0 0\n\
              POINTS 2\nDATA binary\n\xcd\xcc\xcc=\xcd\xccL>\x00\x00\x80?\n\n",
            "PCD header, line 5: COUNT: 0 is not 1 to 65536",
        );
        check(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 18446744073709551615\n\
              POINTS 1\nDATA ascii\n1 2 3\n",
            "COUNT: 18446744073709551615 is not 1 to 65536",
        );
        // A header that claims far more points than the file holds is refused, not allocated.
        check(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 18446744073709551615\nDATA binary\n",
            "the data ends after 0 bytes",
        );
        check(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n", "only 1 vertex rows");
        check(b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n\x00\x00", "binary data ends after 2 bytes");
        check(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
            "unknown property type \"quad\"",
        );
        check(
            b"ply\nformat ascii 1.0\nelement face 1\nend_header\n",
            "no vertex element",
        );
        check(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
            "the vertex element lacks x, y and z",
        );
        check(
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
              property float y\nproperty float z\nend_header\n\0\0\0\0",
            "binary data ends after 4 bytes",
        );
        check(
            b"ply\nformat ascii 1.0\nelement vertex 1\n",
            "the header never ends",
        );
    }

    #[test]
    fn ply_counts_beyond_the_file_are_errors_not_allocations() {
        // 4 billion vertices claimed in a file of two: the third is missing (a buffer reserved
        // for the claim, 96 GB, would abort the test).
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 4000000000\n\
            property float x\nproperty float y\nproperty float z\nend_header\n"
            .to_vec();
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        let err = read_point_cloud(&b).expect_err("truncated");
        assert_eq!(
            err,
            CloudReadError::Data {
                format: "PLY",
                point: 3,
                reason: "the binary data ends after 24 bytes, in property x (the header claims \
                         4000000000 vertex items)"
                    .to_owned(),
            }
        );
        // An element before the vertices claiming more than the file holds is named with its
        // item, at point 0 (before any point).
        let mut c = b"ply\nformat binary_little_endian 1.0\nelement camera 4000000000\n\
            property double f\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nend_header\n"
            .to_vec();
        c.extend_from_slice(&525.0f64.to_le_bytes());
        let err = read_point_cloud(&c).expect_err("truncated").to_string();
        assert_eq!(
            err,
            "PLY data, point 0: before the vertices, camera 2: the binary data ends after 8 \
             bytes, in property f (the header claims 4000000000 camera items)"
        );
    }
}
