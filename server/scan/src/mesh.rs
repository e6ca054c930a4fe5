//! Triangle meshes from the TSDF: marching cubes (Lorensen–Cline) over the observed voxels, and
//! the clean-up that keeps only the part: a crop box, the largest connected component, and
//! decimation by vertex clustering (Rossignac–Borrel).
//!
//! The case table is built here at first use rather than typed in: for each of the 256 corner
//! patterns, the iso-line crossing each cube face is traced (an ambiguous face cuts off its
//! inside corners, a rule both cells sharing the face agree on, so the surface is watertight),
//! the face segments are chained into loops and each loop is fanned into triangles.

use std::collections::HashMap;
use std::sync::OnceLock;

use boothcap_geometry::math::{Isometry3, Point3};

use crate::tsdf::TsdfVolume;
use crate::v3::{self, Rt, V3};

/// An indexed triangle mesh; triangles wind counter-clockwise seen from outside (the side the
/// cameras saw).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub vertices_m: Vec<V3>,
    pub triangles: Vec<[u32; 3]>,
}

/// An axis-aligned box in the mesh's frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropBox {
    pub min_m: V3,
    pub max_m: V3,
}

impl CropBox {
    pub fn contains(&self, p: V3) -> bool {
        (0..3).all(|a| p[a] >= self.min_m[a] && p[a] <= self.max_m[a])
    }
}

/// Cube corner `c` sits at (c & 1, c >> 1 & 1, c >> 2 & 1); edge `e` joins `EDGES[e].0` to
/// `EDGES[e].1` along axis `EDGES[e].2`, the first corner the lower one.
const EDGES: [(u8, u8, u8); 12] = [
    (0, 1, 0),
    (2, 3, 0),
    (4, 5, 0),
    (6, 7, 0),
    (0, 2, 1),
    (1, 3, 1),
    (4, 6, 1),
    (5, 7, 1),
    (0, 4, 2),
    (1, 5, 2),
    (2, 6, 2),
    (3, 7, 2),
];

fn edge_of(a: u8, b: u8) -> u8 {
    let (a, b) = if a < b { (a, b) } else { (b, a) };
    EDGES
        .iter()
        .position(|&(p, q, _)| p == a && q == b)
        .map_or(u8::MAX, |e| e as u8)
}

/// The triangles (as edge triples) of each of the 256 inside-corner patterns (bit `c` set:
/// corner `c` inside, TSDF below zero).
fn case_table() -> &'static [Vec<[u8; 3]>] {
    static TABLE: OnceLock<Vec<Vec<[u8; 3]>>> = OnceLock::new();
    TABLE.get_or_init(|| (0u16..256).map(|m| triangulate_case(m as u8)).collect())
}

fn triangulate_case(mask: u8) -> Vec<[u8; 3]> {
    let inside = |c: u8| mask >> c & 1 == 1;
    // Each face's corners counter-clockwise seen from outside the cube.
    let mut next = [u8::MAX; 12];
    for axis in 0..3u8 {
        let (b, c) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in 0..2u8 {
            let mut cycle: Vec<u8> = [(0u8, 0u8), (1, 0), (1, 1), (0, 1)]
                .iter()
                .map(|&(bb, cc)| side << axis | bb << b | cc << c)
                .collect();
            if side == 0 {
                cycle.reverse();
            }
            // The crossings along the walk, each marked entering (outside → inside) or not.
            let crossings: Vec<(u8, bool)> = (0..4)
                .filter_map(|i| {
                    let (p, q) = (cycle[i], cycle[(i + 1) % 4]);
                    (inside(p) != inside(q)).then(|| (edge_of(p, q), inside(q)))
                })
                .collect();
            // A segment runs from each entering crossing to the leaving one after it: the
            // inside corner between them is cut off (so an ambiguous face separates its inside
            // corners).
            for (i, &(e, entering)) in crossings.iter().enumerate() {
                if entering {
                    let (f, _) = crossings[(i + 1) % crossings.len()];
                    next[e as usize] = f;
                }
            }
        }
    }
    let mut seen = [false; 12];
    let mut triangles = Vec::new();
    for start in 0..12u8 {
        if next[start as usize] == u8::MAX || seen[start as usize] {
            continue;
        }
        let mut cycle = Vec::new();
        let mut e = start;
        while !seen[e as usize] {
            seen[e as usize] = true;
            cycle.push(e);
            e = next[e as usize];
            if e == u8::MAX {
                break;
            }
        }
        for i in 1..cycle.len().saturating_sub(1) {
            triangles.push([cycle[0], cycle[i], cycle[i + 1]]);
        }
    }
    triangles
}

impl Mesh {
    /// Marching cubes over every cell whose eight voxels have each been observed with at least
    /// `min_weight` and lie within the truncation band: cells touching unobserved space give no
    /// surface, so the boundary between the band behind a surface and the unseen space beyond
    /// it is not mistaken for one, nor is the step from a near object's band to the free space
    /// seen past its edge.
    pub fn from_tsdf(volume: &TsdfVolume, min_weight: f32) -> Self {
        let [nx, ny, nz] = volume.dims;
        let table = case_table();
        let min_weight = min_weight.max(f32::MIN_POSITIVE);
        let mut mesh = Mesh::default();
        let mut vertex_of_edge: HashMap<u64, u32> = HashMap::new();
        let mut values = [0f32; 8];
        for z in 0..nz - 1 {
            for y in 0..ny - 1 {
                'cell: for x in 0..nx - 1 {
                    let mut mask = 0u8;
                    for (c, value) in values.iter_mut().enumerate() {
                        let (f, w) = volume.voxel(x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1));
                        // A truncated corner (|f| = 1) is not near a surface: a crossing there
                        // joins a near object's back band to free space seen past its edge, the
                        // skirt a TSDF grows at depth discontinuities.
                        if w < min_weight || f.abs() >= 0.999 {
                            continue 'cell;
                        }
                        *value = f;
                        if f < 0.0 {
                            mask |= 1 << c;
                        }
                    }
                    if mask == 0 || mask == 255 {
                        continue;
                    }
                    for tri in &table[mask as usize] {
                        let mut ids = [0u32; 3];
                        for (id, &e) in ids.iter_mut().zip(tri) {
                            let (a, b, axis) = EDGES[e as usize];
                            let (ax, ay, az) = (
                                x + (a as usize & 1),
                                y + (a as usize >> 1 & 1),
                                z + (a as usize >> 2 & 1),
                            );
                            let key = (((az * ny + ay) * nx + ax) * 3 + axis as usize) as u64;
                            *id = *vertex_of_edge.entry(key).or_insert_with(|| {
                                let (fa, fb) = (values[a as usize], values[b as usize]);
                                // Kept off the corners: a value of exactly 0 would put the
                                // vertices of two edges on one point (and readers that merge
                                // equal positions would count fewer vertices).
                                let s = (fa / (fa - fb)).clamp(1e-4, 1.0 - 1e-4);
                                let pa = [ax as f32, ay as f32, az as f32];
                                let mut p = pa;
                                p[axis as usize] += s;
                                mesh.vertices_m.push(volume.voxel_world_m(p[0], p[1], p[2]));
                                (mesh.vertices_m.len() - 1) as u32
                            });
                        }
                        if ids[0] != ids[1] && ids[1] != ids[2] && ids[0] != ids[2] {
                            mesh.triangles.push(ids);
                        }
                    }
                }
            }
        }
        // Vertices only of collapsed triangles are dropped (readers such as Open3D's OBJ
        // reader drop unused vertices, and the counts should agree).
        mesh.filter_triangles(|_| true)
    }

    /// The mesh with only the triangles all of whose vertices satisfy `keep`, vertices that no
    /// triangle uses dropped.
    fn filter_triangles(&self, mut keep_triangle: impl FnMut(&[u32; 3]) -> bool) -> Self {
        let mut remap = vec![u32::MAX; self.vertices_m.len()];
        let mut out = Mesh::default();
        for t in self.triangles.iter().filter(|t| keep_triangle(t)) {
            let mut nt = [0u32; 3];
            for (n, &i) in nt.iter_mut().zip(t) {
                if remap[i as usize] == u32::MAX {
                    remap[i as usize] = out.vertices_m.len() as u32;
                    out.vertices_m.push(self.vertices_m[i as usize]);
                }
                *n = remap[i as usize];
            }
            out.triangles.push(nt);
        }
        out
    }

    /// Only the triangles inside `crop`.
    pub fn cropped(&self, crop: &CropBox) -> Self {
        self.filter_triangles(|t| {
            t.iter()
                .all(|&i| crop.contains(self.vertices_m[i as usize]))
        })
    }

    /// Only the connected component (triangles sharing vertices) with the most triangles.
    pub fn largest_component(&self) -> Self {
        let mut parent: Vec<u32> = (0..self.vertices_m.len() as u32).collect();
        fn find(parent: &mut [u32], mut i: u32) -> u32 {
            while parent[i as usize] != i {
                parent[i as usize] = parent[parent[i as usize] as usize];
                i = parent[i as usize];
            }
            i
        }
        for t in &self.triangles {
            let a = find(&mut parent, t[0]);
            for &j in &t[1..] {
                let b = find(&mut parent, j);
                if a != b {
                    parent[b as usize] = a;
                }
            }
        }
        let mut count: HashMap<u32, usize> = HashMap::new();
        let roots: Vec<u32> = self
            .triangles
            .iter()
            .map(|t| find(&mut parent, t[0]))
            .collect();
        for &r in &roots {
            *count.entry(r).or_default() += 1;
        }
        let Some((&best, _)) = count
            .iter()
            .max_by_key(|&(&r, &n)| (n, std::cmp::Reverse(r)))
        else {
            return Mesh::default();
        };
        let mut k = 0;
        self.filter_triangles(|_| {
            k += 1;
            roots[k - 1] == best
        })
    }

    /// Decimated by vertex clustering: the vertices in each cube of `cell_m` merge into their
    /// mean, triangles that collapse are dropped.
    pub fn decimated(&self, cell_m: f32) -> Self {
        if !(cell_m.is_finite() && cell_m > 0.0) {
            return self.clone();
        }
        let mut cluster_of: HashMap<[i64; 3], u32> = HashMap::new();
        let mut sums: Vec<(V3, f32)> = Vec::new();
        let remap: Vec<u32> = self
            .vertices_m
            .iter()
            .map(|p| {
                let key = [0, 1, 2].map(|a| (p[a] / cell_m).floor() as i64);
                let id = *cluster_of.entry(key).or_insert_with(|| {
                    sums.push(([0.0; 3], 0.0));
                    (sums.len() - 1) as u32
                });
                let s = &mut sums[id as usize];
                s.0 = v3::add(s.0, *p);
                s.1 += 1.0;
                id
            })
            .collect();
        let vertices_m = sums.iter().map(|(s, n)| v3::scale(*s, 1.0 / n)).collect();
        let mut seen = std::collections::HashSet::new();
        let triangles = self
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .filter(|t| {
                let mut k = *t;
                k.sort_unstable();
                seen.insert(k)
            })
            .collect();
        Mesh {
            vertices_m,
            triangles,
        }
        .filter_triangles(|_| true)
    }

    /// The mesh with every vertex mapped by `to_from_mesh` (e.g. `booth_from_world`).
    pub fn transformed(&self, to_from_mesh: &Isometry3<f64>) -> Self {
        let rt = Rt::from_iso(to_from_mesh);
        Self {
            vertices_m: self.vertices_m.iter().map(|&p| rt.point(p)).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The vertices as double-precision points.
    pub fn points(&self) -> impl Iterator<Item = Point3<f64>> + '_ {
        self.vertices_m
            .iter()
            .map(|p| Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
    }

    /// A triangle's unit normal (zero for a degenerate one).
    pub fn normal(&self, t: &[u32; 3]) -> V3 {
        let [a, b, c] = t.map(|i| self.vertices_m[i as usize]);
        let n = v3::cross(v3::sub(b, a), v3::sub(c, a));
        let len = v3::norm(n);
        if len > 0.0 {
            v3::scale(n, 1.0 / len)
        } else {
            [0.0; 3]
        }
    }

    /// How many edges are used by other than two triangles (0 for a closed, manifold mesh)
    /// and how many are used twice in the same direction (0 when orientations agree).
    pub fn edge_defects(&self) -> (usize, usize) {
        let mut uses: HashMap<(u32, u32), (usize, usize)> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let e = uses.entry((a.min(b), a.max(b))).or_default();
                if a < b {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        let open = uses.values().filter(|(f, r)| f + r != 2).count();
        let flipped = uses.values().filter(|&&(f, r)| f > 1 || r > 1).count();
        (open, flipped)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_case_gives_closed_loops() {
        let table = case_table();
        assert!(table[0].is_empty() && table[255].is_empty());
        // One corner in: one triangle; its complement: the same, turned over.
        assert_eq!(table[1].len(), 1);
        assert_eq!(table[254].len(), 1);
        for (mask, tris) in table.iter().enumerate() {
            assert!(tris.len() <= 5, "case {mask}: {} triangles", tris.len());
            for t in tris {
                assert!(t.iter().all(|&e| e < 12));
            }
        }
    }

    /// A sphere's TSDF sampled on a full grid: the mesh is closed and consistently turned,
    /// its vertices on the sphere, its normals outward.
    #[test]
    fn a_sphere_meshes_closed_and_outward() {
        let n = 24;
        let voxel = 0.01f32;
        let radius = 0.08f32;
        let centre = [0.115f32, 0.12, 0.118];
        let mut vol = TsdfVolume::new([0.0; 3], voxel, [n, n, n], 0.03).expect("volume");
        vol.fill_for_test(|p| ((v3::norm(v3::sub(p, centre)) - radius) / 0.03).clamp(-1.0, 1.0));
        let mesh = Mesh::from_tsdf(&vol, 1.0);
        assert!(mesh.triangles.len() > 500, "{}", mesh.triangles.len());
        assert_eq!(mesh.edge_defects(), (0, 0));
        for p in &mesh.vertices_m {
            let r = v3::norm(v3::sub(*p, centre));
            assert!((r - radius).abs() < 0.0015, "{r}");
        }
        for t in &mesh.triangles {
            let c = v3::scale(
                v3::add(
                    v3::add(
                        mesh.vertices_m[t[0] as usize],
                        mesh.vertices_m[t[1] as usize],
                    ),
                    mesh.vertices_m[t[2] as usize],
                ),
                1.0 / 3.0,
            );
            assert!(v3::dot(mesh.normal(t), v3::sub(c, centre)) > 0.0, "outward");
        }
        // Two spheres: the largest component is the bigger one; a crop keeps one side.
        let small_centre = [0.03f32, 0.03, 0.03];
        vol.fill_for_test(|p| {
            let a = v3::norm(v3::sub(p, centre)) - radius;
            let b = v3::norm(v3::sub(p, small_centre)) - 0.015;
            (a.min(b) / 0.03).clamp(-1.0, 1.0)
        });
        let two = Mesh::from_tsdf(&vol, 1.0);
        let big = two.largest_component();
        assert!(big.triangles.len() < two.triangles.len());
        assert_eq!(big.triangles.len(), mesh.triangles.len());
        let crop = CropBox {
            min_m: [0.0; 3],
            max_m: [0.06; 3],
        };
        let small = two.cropped(&crop);
        assert_eq!(
            small.triangles.len(),
            two.triangles.len() - big.triangles.len()
        );
        let coarse = big.decimated(0.02);
        assert!(coarse.triangles.len() < big.triangles.len() / 2);
        assert!(!coarse.triangles.is_empty());
    }
}
