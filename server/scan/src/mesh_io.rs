//! Mesh writers and readers: binary STL (what slicers and CAD read), binary little-endian PLY
//! and Wavefront OBJ, chosen by the file's extension. The readers take other tools' files too:
//! STL binary or ASCII, PLY ASCII or binary (either byte order, any scalar types, other
//! elements and properties skipped), OBJ with `v`/`f` lines (polygons fanned into triangles).

use std::collections::HashMap;
use std::io::{self, Write};
use std::path::Path;

use crate::ScanError;
use crate::mesh::Mesh;
use crate::v3::V3;

/// A mesh file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    Stl,
    Ply,
    Obj,
}

impl MeshFormat {
    /// The format a path's extension names (`.stl`, `.ply`, `.obj`, any case).
    pub fn from_path(path: &Path) -> Result<Self, ScanError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "stl" => Ok(Self::Stl),
            "ply" => Ok(Self::Ply),
            "obj" => Ok(Self::Obj),
            _ => Err(ScanError::UnknownFormat(ext)),
        }
    }
}

/// Writes `mesh` in `format` (coordinates in metres, as the mesh holds them).
pub fn write_mesh(mesh: &Mesh, format: MeshFormat, out: &mut impl Write) -> io::Result<()> {
    match format {
        MeshFormat::Stl => write_stl(mesh, out),
        MeshFormat::Ply => write_ply(mesh, out),
        MeshFormat::Obj => write_obj(mesh, out),
    }
}

fn write_stl(mesh: &Mesh, out: &mut impl Write) -> io::Result<()> {
    write_stl_scaled(mesh, 1.0, "boothcap scan, binary STL, metres", out)
}

/// Binary STL with every coordinate multiplied by `units_per_m` (1000 for the millimetres
/// slicers read) and `header` (at most 80 bytes kept) as its header text.
pub fn write_stl_scaled(
    mesh: &Mesh,
    units_per_m: f32,
    header: &str,
    out: &mut impl Write,
) -> io::Result<()> {
    let text = header.as_bytes();
    let text = &text[..text.len().min(80)];
    let mut header = [b' '; 80];
    header[..text.len()].copy_from_slice(text);
    out.write_all(&header)?;
    let count = u32::try_from(mesh.triangles.len())
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "too many triangles for STL"))?;
    out.write_all(&count.to_le_bytes())?;
    let mut record = [0u8; 50];
    for t in &mesh.triangles {
        let n = mesh.normal(t);
        let corners = t.map(|i| mesh.vertices_m[i as usize].map(|c| c * units_per_m));
        let values = n.iter().chain(corners.iter().flatten());
        for (k, v) in values.enumerate() {
            record[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        out.write_all(&record)?;
    }
    Ok(())
}

fn write_ply(mesh: &Mesh, out: &mut impl Write) -> io::Result<()> {
    write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment boothcap scan, metres\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices_m.len(),
        mesh.triangles.len()
    )?;
    let mut buf = Vec::with_capacity(mesh.vertices_m.len() * 12 + mesh.triangles.len() * 13);
    for p in &mesh.vertices_m {
        for c in p {
            buf.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        buf.push(3);
        for &i in t {
            buf.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    out.write_all(&buf)
}

/// Binary PLY with a per-vertex scalar property `scalar_name` (float) and a colour per vertex
/// (uchar `red green blue`, what viewers show): a mesh coloured by a value such as the film's
/// thickness. `values` and `rgb` have one entry per vertex.
pub fn write_ply_scalar(
    mesh: &Mesh,
    scalar_name: &str,
    values: &[f32],
    rgb: &[[u8; 3]],
    out: &mut impl Write,
) -> io::Result<()> {
    let n = mesh.vertices_m.len();
    if values.len() != n || rgb.len() != n {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "{n} vertices but {} values and {} colours",
                values.len(),
                rgb.len()
            ),
        ));
    }
    if scalar_name.is_empty()
        || !scalar_name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_')
    {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{scalar_name:?} is not a PLY property name"),
        ));
    }
    write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment boothcap, metres\n\
         element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float {scalar_name}\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.triangles.len()
    )?;
    let mut buf = Vec::with_capacity(n * 19 + mesh.triangles.len() * 13);
    for ((p, c), v) in mesh.vertices_m.iter().zip(rgb).zip(values) {
        for x in p {
            buf.extend_from_slice(&x.to_le_bytes());
        }
        buf.extend_from_slice(c);
        buf.extend_from_slice(&v.to_le_bytes());
    }
    for t in &mesh.triangles {
        buf.push(3);
        for &i in t {
            buf.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    out.write_all(&buf)
}

fn write_obj(mesh: &Mesh, out: &mut impl Write) -> io::Result<()> {
    writeln!(out, "# boothcap scan, metres")?;
    for p in &mesh.vertices_m {
        writeln!(out, "v {} {} {}", p[0], p[1], p[2])?;
    }
    for t in &mesh.triangles {
        writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
    }
    Ok(())
}

/// Why a mesh file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MeshReadError {
    #[error("{format}: {why}")]
    Malformed { format: &'static str, why: String },
    #[error("the mesh has no triangles")]
    Empty,
}

fn malformed(format: &'static str, why: impl Into<String>) -> MeshReadError {
    MeshReadError::Malformed {
        format,
        why: why.into(),
    }
}

/// Reads a mesh in `format` from its bytes; coordinates are taken as they are (boothcap writes
/// metres; scale another tool's millimetres yourself). Triangles indexing past the vertices, or
/// a file without any, are refused.
pub fn read_mesh(bytes: &[u8], format: MeshFormat) -> Result<Mesh, MeshReadError> {
    let mesh = match format {
        MeshFormat::Stl => read_stl(bytes)?,
        MeshFormat::Ply => read_ply(bytes)?,
        MeshFormat::Obj => read_obj(bytes)?,
    };
    if mesh.triangles.is_empty() {
        return Err(MeshReadError::Empty);
    }
    let n = mesh.vertices_m.len();
    if let Some(t) = mesh
        .triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(malformed(
            "mesh",
            format!("triangle {t:?} indexes past the {n} vertices"),
        ));
    }
    if let Some(p) = mesh
        .vertices_m
        .iter()
        .find(|p| p.iter().any(|c| !c.is_finite()))
    {
        return Err(malformed("mesh", format!("vertex {p:?} is not finite")));
    }
    Ok(mesh)
}

/// Triangle soup to an indexed mesh, merging bit-identical corners (what STL gives).
struct Welder {
    index: HashMap<[u32; 3], u32>,
    mesh: Mesh,
}

impl Welder {
    fn new() -> Self {
        Self {
            index: HashMap::new(),
            mesh: Mesh::default(),
        }
    }

    fn vertex(&mut self, p: V3) -> u32 {
        let key = p.map(f32::to_bits);
        let next = self.mesh.vertices_m.len() as u32;
        *self.index.entry(key).or_insert_with(|| {
            self.mesh.vertices_m.push(p);
            next
        })
    }

    fn triangle(&mut self, corners: [V3; 3]) {
        let t = corners.map(|p| self.vertex(p));
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            self.mesh.triangles.push(t);
        }
    }
}

fn read_stl(bytes: &[u8]) -> Result<Mesh, MeshReadError> {
    if bytes.len() >= 84 {
        let count = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        if count.checked_mul(50).and_then(|b| b.checked_add(84)) == Some(bytes.len()) {
            let mut w = Welder::new();
            for record in bytes[84..].chunks_exact(50) {
                let f = |k: usize| {
                    let o = 12 + 4 * k;
                    f32::from_le_bytes([record[o], record[o + 1], record[o + 2], record[o + 3]])
                };
                w.triangle([0, 1, 2].map(|c| [f(3 * c), f(3 * c + 1), f(3 * c + 2)]));
            }
            return Ok(w.mesh);
        }
    }
    let text = std::str::from_utf8(bytes)
        .map_err(|_| malformed("STL", "neither binary (size ≠ 84 + 50 × count) nor ASCII"))?;
    if !text.trim_start().starts_with("solid") {
        return Err(malformed(
            "STL",
            "neither binary (size ≠ 84 + 50 × count) nor ASCII (no `solid`)",
        ));
    }
    let mut w = Welder::new();
    let mut corners: Vec<V3> = Vec::with_capacity(3);
    for (line_no, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("vertex") => {
                let c: Vec<f32> = words.filter_map(|x| x.parse().ok()).collect();
                let &[x, y, z] = c.as_slice() else {
                    return Err(malformed(
                        "STL",
                        format!("line {}: bad vertex", line_no + 1),
                    ));
                };
                corners.push([x, y, z]);
            }
            Some("endloop") => {
                // A polygon loop of more than three corners is fanned.
                for k in 1..corners.len().saturating_sub(1) {
                    w.triangle([corners[0], corners[k], corners[k + 1]]);
                }
                corners.clear();
            }
            _ => {}
        }
    }
    Ok(w.mesh)
}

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
    fn parse(name: &str) -> Option<Self> {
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

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn read(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big_endian {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }
}

#[derive(Debug)]
struct PlyProperty {
    name: String,
    /// `Some(count type)` for a list property.
    list: Option<Scalar>,
    scalar: Scalar,
}

#[derive(Debug)]
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<PlyProperty>,
}

/// Reads one value of `ty` from a binary body (`pos` advanced) or from ASCII words.
enum PlyBody<'a> {
    Binary {
        bytes: &'a [u8],
        pos: usize,
        big_endian: bool,
    },
    Ascii(std::str::SplitAsciiWhitespace<'a>),
}

impl PlyBody<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, MeshReadError> {
        match self {
            Self::Binary {
                bytes,
                pos,
                big_endian,
            } => {
                let end = *pos + ty.size();
                let b = bytes
                    .get(*pos..end)
                    .ok_or_else(|| malformed("PLY", "the body ends before its elements do"))?;
                *pos = end;
                Ok(ty.read(b, *big_endian))
            }
            Self::Ascii(words) => words
                .next()
                .ok_or_else(|| malformed("PLY", "the body ends before its elements do"))?
                .parse()
                .map_err(|_| malformed("PLY", "a value that is not a number")),
        }
    }
}

fn read_ply(bytes: &[u8]) -> Result<Mesh, MeshReadError> {
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or_else(|| malformed("PLY", "no end_header"))?;
    let header = std::str::from_utf8(&bytes[..end])
        .map_err(|_| malformed("PLY", "the header is not text"))?;
    let mut body_start = end + 10;
    // The header ends with "end_header" and one line break (\n or \r\n).
    if bytes.get(body_start) == Some(&b'\r') {
        body_start += 1;
    }
    if bytes.get(body_start) == Some(&b'\n') {
        body_start += 1;
    }
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(malformed("PLY", "the file does not start with `ply`"));
    }
    let mut format = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for (k, line) in lines.enumerate() {
        let words: Vec<&str> = line.split_whitespace().collect();
        let bad = || malformed("PLY", format!("header line {}: {line:?}", k + 2));
        match words.as_slice() {
            ["format", f, _] => format = Some(f.to_string()),
            ["element", name, count] => elements.push(PlyElement {
                name: name.to_string(),
                count: count.parse().map_err(|_| bad())?,
                properties: Vec::new(),
            }),
            ["property", "list", count, ty, name] => elements
                .last_mut()
                .ok_or_else(bad)?
                .properties
                .push(PlyProperty {
                    name: name.to_string(),
                    list: Some(Scalar::parse(count).ok_or_else(bad)?),
                    scalar: Scalar::parse(ty).ok_or_else(bad)?,
                }),
            ["property", ty, name] => {
                elements
                    .last_mut()
                    .ok_or_else(bad)?
                    .properties
                    .push(PlyProperty {
                        name: name.to_string(),
                        list: None,
                        scalar: Scalar::parse(ty).ok_or_else(bad)?,
                    })
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            _ => return Err(bad()),
        }
    }
    let body = &bytes[body_start..];
    let mut reader = match format.as_deref() {
        Some("ascii") => PlyBody::Ascii(
            std::str::from_utf8(body)
                .map_err(|_| malformed("PLY", "an ASCII body that is not text"))?
                .split_ascii_whitespace(),
        ),
        Some("binary_little_endian") => PlyBody::Binary {
            bytes: body,
            pos: 0,
            big_endian: false,
        },
        Some("binary_big_endian") => PlyBody::Binary {
            bytes: body,
            pos: 0,
            big_endian: true,
        },
        other => return Err(malformed("PLY", format!("format {other:?}"))),
    };
    let mut mesh = Mesh::default();
    for element in &elements {
        let axis = |name: &str| element.properties.iter().position(|p| p.name == name);
        let xyz = [axis("x"), axis("y"), axis("z")];
        let faces = element.properties.iter().position(|p| {
            p.list.is_some() && (p.name == "vertex_indices" || p.name == "vertex_index")
        });
        let mut row = Vec::new();
        for _ in 0..element.count {
            let mut point = [0f32; 3];
            for (k, property) in element.properties.iter().enumerate() {
                match property.list {
                    Some(count_ty) => {
                        let n = reader.next(count_ty)?;
                        if !(0.0..=1e6).contains(&n) {
                            return Err(malformed("PLY", format!("a list of {n} items")));
                        }
                        row.clear();
                        for _ in 0..n as usize {
                            row.push(reader.next(property.scalar)?);
                        }
                        if element.name == "face" && faces == Some(k) {
                            for j in 1..row.len().saturating_sub(1) {
                                let t = [row[0], row[j], row[j + 1]];
                                if t.iter().any(|&i| i < 0.0 || i.fract() != 0.0) {
                                    return Err(malformed("PLY", format!("face indices {t:?}")));
                                }
                                mesh.triangles.push(t.map(|i| i as u32));
                            }
                        }
                    }
                    None => {
                        let v = reader.next(property.scalar)?;
                        if let Some(a) = xyz.iter().position(|&i| i == Some(k)) {
                            point[a] = v as f32;
                        }
                    }
                }
            }
            if element.name == "vertex" {
                if xyz.iter().any(Option::is_none) {
                    return Err(malformed("PLY", "vertices without x, y and z"));
                }
                mesh.vertices_m.push(point);
            }
        }
    }
    Ok(mesh)
}

fn read_obj(bytes: &[u8]) -> Result<Mesh, MeshReadError> {
    let text = std::str::from_utf8(bytes).map_err(|_| malformed("OBJ", "not text"))?;
    let mut mesh = Mesh::default();
    for (line_no, line) in text.lines().enumerate() {
        let bad = |why: &str| malformed("OBJ", format!("line {}: {why}", line_no + 1));
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let c: Vec<f32> = words
                    .take(3)
                    .map(|x| {
                        x.parse()
                            .map_err(|_| bad("a coordinate that is not a number"))
                    })
                    .collect::<Result<_, _>>()?;
                let &[x, y, z] = c.as_slice() else {
                    return Err(bad("a vertex needs three coordinates"));
                };
                mesh.vertices_m.push([x, y, z]);
            }
            Some("f") => {
                let n = mesh.vertices_m.len() as i64;
                let corners: Vec<u32> = words
                    .map(|w| {
                        // `i`, `i/t`, `i/t/n` or `i//n`; negative indices count from the end.
                        let i: i64 = w
                            .split('/')
                            .next()
                            .and_then(|i| i.parse().ok())
                            .ok_or_else(|| bad("a face corner that is not an index"))?;
                        let i = if i < 0 { n + i } else { i - 1 };
                        u32::try_from(i).map_err(|_| bad("a face index out of range"))
                    })
                    .collect::<Result<_, _>>()?;
                for k in 1..corners.len().saturating_sub(1) {
                    mesh.triangles
                        .push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        Mesh {
            vertices_m: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn each_format_has_its_layout() {
        let m = tetra();
        let mut stl = Vec::new();
        write_mesh(&m, MeshFormat::Stl, &mut stl).expect("stl");
        assert_eq!(stl.len(), 84 + 4 * 50);
        assert_eq!(u32::from_le_bytes([stl[80], stl[81], stl[82], stl[83]]), 4);
        // The first facet's normal: (0, 0, −1).
        let nz = f32::from_le_bytes([stl[92], stl[93], stl[94], stl[95]]);
        assert_eq!(nz, -1.0);
        let mut ply = Vec::new();
        write_mesh(&m, MeshFormat::Ply, &mut ply).expect("ply");
        let text = String::from_utf8_lossy(&ply);
        let header_end = text.find("end_header\n").expect("header") + "end_header\n".len();
        assert_eq!(ply.len() - header_end, 4 * 12 + 4 * 13);
        let mut obj = Vec::new();
        write_mesh(&m, MeshFormat::Obj, &mut obj).expect("obj");
        let obj = String::from_utf8(obj).expect("utf8");
        assert_eq!(obj.lines().filter(|l| l.starts_with("v ")).count(), 4);
        assert!(obj.contains("\nf 1 3 2\n"));
        assert_eq!(
            MeshFormat::from_path(Path::new("a/part.STL")).expect("stl"),
            MeshFormat::Stl
        );
        assert!(MeshFormat::from_path(Path::new("part.step")).is_err());
    }

    #[test]
    fn every_format_reads_back_what_was_written() {
        let m = tetra();
        for format in [MeshFormat::Stl, MeshFormat::Ply, MeshFormat::Obj] {
            let mut bytes = Vec::new();
            write_mesh(&m, format, &mut bytes).expect("write");
            let back = read_mesh(&bytes, format).expect("read");
            assert_eq!(back.triangles.len(), 4, "{format:?}");
            assert_eq!(back.vertices_m.len(), 4, "{format:?}");
            // Same triangles, corner for corner (STL re-numbers its welded vertices).
            let corners = |mesh: &Mesh| -> Vec<[V3; 3]> {
                mesh.triangles
                    .iter()
                    .map(|t| t.map(|i| mesh.vertices_m[i as usize]))
                    .collect()
            };
            assert_eq!(corners(&back), corners(&m), "{format:?}");
        }
        // Other tools' forms: ASCII STL, ASCII PLY with a quad and an extra property, OBJ
        // with slashes, a quad and negative indices.
        let ascii_stl = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n\
                         vertex 0 1 0\nendloop\nendfacet\nendsolid t\n";
        let s = read_mesh(ascii_stl.as_bytes(), MeshFormat::Stl).expect("ascii stl");
        assert_eq!((s.vertices_m.len(), s.triangles.len()), (3, 1));
        let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n\
                   property double z\nproperty uchar red\nelement face 1\n\
                   property list uchar uint vertex_indices\nend_header\n\
                   0 0 0 9\n1 0 0 9\n1 1 0 9\n0 1 0 9\n4 0 1 2 3\n";
        let p = read_mesh(ply.as_bytes(), MeshFormat::Ply).expect("ascii ply");
        assert_eq!(p.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(p.vertices_m[2], [1.0, 1.0, 0.0]);
        let obj =
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\nf -4 -3 -2\n";
        let o = read_mesh(obj.as_bytes(), MeshFormat::Obj).expect("obj");
        assert_eq!(o.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2]]);
        // Refusals name the problem.
        let err = read_mesh(b"solid x\nendsolid x\n", MeshFormat::Stl).expect_err("empty");
        assert!(matches!(err, MeshReadError::Empty));
        let err = read_mesh(b"v 0 0 0\nf 1 2 3\n", MeshFormat::Obj).expect_err("range");
        assert!(err.to_string().contains("indexes past"), "{err}");
        let err = read_mesh(b"garbage", MeshFormat::Stl).expect_err("garbage");
        assert!(err.to_string().starts_with("STL:"), "{err}");
    }
}
