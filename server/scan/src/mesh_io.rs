//! Mesh writers and readers: binary STL (what slicers and CAD read), binary little-endian PLY
//! and Wavefront OBJ, chosen by the file's extension. The readers take other tools' files too:
//! STL binary or ASCII, PLY ASCII or binary (either byte order, any scalar types, other
//! elements and properties skipped; parsed by `boothcap_formats::ply`, the workspace's one PLY
//! parser, which the point cloud reader also uses), OBJ with `v`/`f` lines (polygons fanned
//! into triangles).

use std::collections::HashMap;
use std::io::{self, Write};
use std::path::Path;

use boothcap_formats::ply::{self, PlyError};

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

/// Reads a PLY mesh through `boothcap_formats::ply`: the first `vertex` element's x, y, z and
/// the first `face` element's `vertex_indices` (or `vertex_index`) lists, each polygon fanned into
/// triangles; other elements and properties are walked over (those after both not read). A face
/// corner must be a whole number that indexes one of the header's vertices.
fn read_ply(bytes: &[u8]) -> Result<Mesh, MeshReadError> {
    let bad = |e: PlyError| malformed("PLY", e.to_string());
    let file = ply::parse(bytes).map_err(bad)?;
    let header = |line: usize, reason: &str| {
        bad(PlyError::Header {
            line,
            reason: reason.to_owned(),
        })
    };
    // Without a vertex element the mesh has no vertices: `read_mesh` refuses it as empty, or
    // its faces as indexing past them.
    let vertices = match file.element("vertex") {
        Some(vi) => {
            let v = &file.elements[vi];
            let (Some((x, _)), Some((y, _)), Some((z, _))) =
                (v.scalar("x"), v.scalar("y"), v.scalar("z"))
            else {
                return Err(header(v.line, "the vertex element lacks x, y and z"));
            };
            Some((vi, [x, y, z]))
        }
        None => None,
    };
    // The face element and its corner list, when the file has both.
    let faces = file.element("face").and_then(|fi| {
        let list = file.elements[fi].list(&["vertex_indices", "vertex_index"])?;
        Some((fi, list))
    });
    let n_vertices = vertices.map_or(0, |(vi, _)| file.elements[vi].count);
    let mut mesh = Mesh {
        vertices_m: Vec::with_capacity(vertices.map_or(0, |(vi, _)| file.capacity(vi))),
        triangles: Vec::with_capacity(faces.map_or(0, |(fi, _)| file.capacity(fi))),
    };
    let mut corners = Vec::new();
    // The elements up to the last one needed; the rest is not read.
    let needed = [vertices.map(|v| v.0), faces.map(|f| f.0)]
        .into_iter()
        .flatten()
        .max()
        .map_or(0, |last| last + 1);
    file.walk_first(needed, |item| {
        if let Some((vi, xyz)) = vertices
            && item.element == vi
        {
            mesh.vertices_m.push(xyz.map(|p| item.scalar(p) as f32));
        } else if let Some((fi, list)) = faces
            && item.element == fi
        {
            corners.clear();
            for &i in item.list(list) {
                if !(i >= 0.0 && i.fract() == 0.0) {
                    return Err(format!("vertex index {i} is negative or not whole"));
                }
                if i >= n_vertices as f64 {
                    return Err(format!(
                        "vertex index {i} is past the {n_vertices} vertices (they count from 0)"
                    ));
                }
                corners.push(i as u32);
            }
            for k in 1..corners.len().saturating_sub(1) {
                mesh.triangles
                    .push([corners[0], corners[k], corners[k + 1]]);
            }
        }
        Ok(())
    })
    .map_err(bad)?;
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

    /// A big-endian mesh as other tools write one: an element before the vertices, properties
    /// around x, y, z (colours split, a double, a list), a face element with more than the
    /// corners, and an element after it.
    fn big_endian_mesh() -> Vec<u8> {
        let mut b = b"ply\nformat binary_big_endian 1.0\ncomment from another tool\n\
            obj_info scanner v2\nelement camera 1\nproperty float focal\n\
            property list uchar float distortion\nelement vertex 5\nproperty uchar red\n\
            property float x\nproperty double y\nproperty float z\n\
            property list uchar short tags\nproperty uchar green\nproperty uchar blue\n\
            element face 2\nproperty uchar flags\nproperty list uchar uint vertex_indices\n\
            property float area\nelement edge 1\nproperty int a\nproperty int b\nend_header\n"
            .to_vec();
        b.extend_from_slice(&525.0f32.to_be_bytes());
        b.push(2);
        for k in [0.25f32, -0.125] {
            b.extend_from_slice(&k.to_be_bytes());
        }
        for (i, p) in [
            [0.0f32, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.5],
            [0.0, 1.0, 0.0],
            [2.0, 0.5, -0.25],
        ]
        .iter()
        .enumerate()
        {
            b.push(10 * i as u8);
            b.extend_from_slice(&p[0].to_be_bytes());
            b.extend_from_slice(&f64::from(p[1]).to_be_bytes());
            b.extend_from_slice(&p[2].to_be_bytes());
            b.push(i as u8 % 2);
            if i % 2 == 1 {
                b.extend_from_slice(&(-7i16).to_be_bytes());
            }
            b.extend_from_slice(&[20 + i as u8, 30 + i as u8]);
        }
        for corners in [&[0u32, 1, 2, 3][..], &[1, 4, 2]] {
            b.push(0x80);
            b.push(corners.len() as u8);
            for c in corners {
                b.extend_from_slice(&c.to_be_bytes());
            }
            b.extend_from_slice(&1.5f32.to_be_bytes());
        }
        for v in [0i32, 4] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        b
    }

    #[test]
    fn one_big_endian_ply_gives_the_mesh_its_triangles_and_the_cloud_its_points() {
        let bytes = big_endian_mesh();
        let m = read_mesh(&bytes, MeshFormat::Ply).expect("mesh");
        let vertices = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.5],
            [0.0, 1.0, 0.0],
            [2.0, 0.5, -0.25],
        ];
        assert_eq!(m.vertices_m, vertices);
        // The quad fanned from its first corner, then the triangle.
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [1, 4, 2]]);
        // The same bytes through the point cloud reader: the vertices and their colours.
        let c = boothcap_formats::pointcloud_read::read_ply(&bytes).expect("cloud");
        let points: Vec<V3> = c
            .points_m
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        assert_eq!(points, vertices);
        assert_eq!(
            c.colors,
            Some(vec![
                [0, 20, 30],
                [10, 21, 31],
                [20, 22, 32],
                [30, 23, 33],
                [40, 24, 34]
            ])
        );
        assert_eq!((c.normals, c.dropped_non_finite), (None, 0));
    }

    #[test]
    fn an_ascii_quad_is_fanned_and_faces_may_come_first() {
        // CRLF line ends, comments, the `vertex_index` name, a char count, faces before the
        // vertices they index (checked against the header's vertex count).
        let ply = "ply\r\nformat ascii 1.0\r\ncomment quad\r\nelement face 1\r\n\
                   property list char int vertex_index\r\nproperty uchar tag\r\n\
                   element vertex 4\r\nproperty float x\r\nproperty float y\r\n\
                   property float z\r\nproperty float confidence\r\nend_header\r\n\
                   4 3 2 1 0 7\r\n0 0 0 1\r\n1 0 0 1\r\n\r\n1 1 0 1\r\n0 1 0 0.5\r\n";
        let m = read_mesh(ply.as_bytes(), MeshFormat::Ply).expect("quad");
        assert_eq!(m.triangles, vec![[3, 2, 1], [3, 1, 0]]);
        assert_eq!(
            m.vertices_m,
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0]
            ]
        );
    }

    #[test]
    fn broken_plys_are_refused_with_the_item_and_the_reason() {
        let err = |bytes: &[u8]| {
            read_mesh(bytes, MeshFormat::Ply)
                .expect_err("refused")
                .to_string()
        };
        // A truncated binary body: the last face is cut short. The cloud reader, which needs
        // only the vertices, still reads it.
        let mut bytes = Vec::new();
        write_mesh(&tetra(), MeshFormat::Ply, &mut bytes).expect("write");
        let cut = &bytes[..bytes.len() - 3];
        let body = 4 * 12 + 4 * 13 - 3;
        assert_eq!(
            err(cut),
            format!(
                "PLY: data, face 4: the binary data ends after {body} bytes, in property \
                 vertex_indices (the header claims 4 face items)"
            )
        );
        let c = boothcap_formats::pointcloud_read::read_ply(cut).expect("the vertices");
        assert_eq!(c.points_m.len(), 4);
        // A header claiming 4 billion vertices of a 24-byte body: an error at the third, not
        // an allocation of 48 GB (which would abort the test).
        let mut huge = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\n\
            property float x\nproperty float y\nproperty float z\nelement face 4000000000\n\
            property list uchar int vertex_indices\nend_header\n"
            .to_vec();
        for v in [0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0] {
            huge.extend_from_slice(&v.to_le_bytes());
        }
        let reason = "the binary data ends after 24 bytes, in property x (the header claims \
                      4000000000 vertex items)";
        assert_eq!(err(&huge), format!("PLY: data, vertex 3: {reason}"));
        let cloud = boothcap_formats::pointcloud_read::read_ply(&huge).expect_err("cloud");
        assert_eq!(cloud.to_string(), format!("PLY data, point 3: {reason}"));
        // Face corners past the vertices, negative or fractional.
        let face = |corners: &str| {
            format!(
                "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                 property float z\nelement face 2\nproperty list uchar int vertex_indices\n\
                 end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n{corners}\n"
            )
        };
        assert_eq!(
            err(face("3 0 1 3").as_bytes()),
            "PLY: data, face 2: vertex index 3 is past the 3 vertices (they count from 0)"
        );
        assert_eq!(
            err(face("3 0 -1 2").as_bytes()),
            "PLY: data, face 2: vertex index -1 is negative or not whole"
        );
        assert_eq!(
            err(face("3 0 1.5 2").as_bytes()),
            "PLY: data, face 2: vertex index 1.5 is negative or not whole"
        );
        // Header faults name the line.
        assert_eq!(
            err(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n"),
            "PLY: header, line 3: the vertex element lacks x, y and z"
        );
        // No vertices: faces index past them; no faces either is an empty mesh.
        assert_eq!(
            err(
                b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n\
                  end_header\n3 0 1 2\n"
            ),
            "PLY: data, face 1: vertex index 0 is past the 0 vertices (they count from 0)"
        );
        assert!(matches!(
            read_mesh(b"ply\nformat ascii 1.0\nend_header\n", MeshFormat::Ply),
            Err(MeshReadError::Empty)
        ));
        assert_eq!(
            err(
                b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty quad x\n\
                  end_header\n"
            ),
            "PLY: header, line 4: unknown property type \"quad\""
        );
        // A vertex list of an absurd length.
        let mut list = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n\
            property float x\nproperty float y\nproperty float z\nelement face 1\n\
            property list int int vertex_indices\nend_header\n"
            .to_vec();
        list.extend_from_slice(&[0; 12]);
        list.extend_from_slice(&i32::MAX.to_le_bytes());
        assert_eq!(
            err(&list),
            "PLY: data, face 1: list vertex_indices: a list of 2147483647 items (at most 1000000)"
        );
    }
}
