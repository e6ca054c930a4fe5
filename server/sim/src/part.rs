//! A part to scan with known geometry: a solid block with a rectangular pocket open on its top
//! face, as the cameras see it (ray casting, exact) and as it is (its true surface as
//! rectangles, for the distance of a reconstructed mesh to the truth).

use boothcap_geometry::math::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::scene::Material;

/// A block of `half_extents_m` about its own origin with a pocket cut into its top (+z) face:
/// the pocket is `pocket_half_m` (x, y) about `pocket_centre_xy_m` and `pocket_depth_m` deep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanPart {
    pub name: String,
    pub booth_from_part: Isometry3<f64>,
    pub half_extents_m: Vector3<f64>,
    pub pocket_centre_xy_m: [f64; 2],
    pub pocket_half_m: [f64; 2],
    pub pocket_depth_m: f64,
    pub material: Material,
}

/// A flat piece of the true surface: the points `centre + a·u + b·v` with `|a| ≤ 1`, `|b| ≤ 1`
/// (`u`, `v` orthogonal half-axes, metres), part frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rectangle {
    pub centre_m: Point3<f64>,
    pub half_u_m: Vector3<f64>,
    pub half_v_m: Vector3<f64>,
}

impl Rectangle {
    /// The distance from `p_m` to the nearest point of the rectangle, metres.
    pub fn distance_m(&self, p_m: &Point3<f64>) -> f64 {
        let d = p_m - self.centre_m;
        let (lu, lv) = (self.half_u_m.norm(), self.half_v_m.norm());
        let (u, v) = (self.half_u_m / lu, self.half_v_m / lv);
        let a = d.dot(&u).clamp(-lu, lu);
        let b = d.dot(&v).clamp(-lv, lv);
        (d - u * a - v * b).norm()
    }
}

/// A ray's interval through a box (about the origin, `half`) with the normals of the faces it
/// enters and leaves by (outward).
struct Slab {
    t_in: f64,
    t_out: f64,
    normal_in: Vector3<f64>,
    normal_out: Vector3<f64>,
}

fn slab(o: &Point3<f64>, d: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> Option<Slab> {
    let mut s = Slab {
        t_in: f64::NEG_INFINITY,
        t_out: f64::INFINITY,
        normal_in: Vector3::zeros(),
        normal_out: Vector3::zeros(),
    };
    for axis in 0..3 {
        if d[axis].abs() < 1e-15 {
            if o[axis] < lo[axis] || o[axis] > hi[axis] {
                return None;
            }
            continue;
        }
        let t0 = (lo[axis] - o[axis]) / d[axis];
        let t1 = (hi[axis] - o[axis]) / d[axis];
        let (near, far) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        if near > s.t_in {
            s.t_in = near;
            s.normal_in = Vector3::zeros();
            s.normal_in[axis] = -d[axis].signum();
        }
        if far < s.t_out {
            s.t_out = far;
            s.normal_out = Vector3::zeros();
            s.normal_out[axis] = d[axis].signum();
        }
    }
    (s.t_in <= s.t_out).then_some(s)
}

impl ScanPart {
    /// The booth's scan part: a 0.40 × 0.30 × 0.12 m block with a 0.18 × 0.12 m pocket 5 cm
    /// deep off its centre, its bottom face at `bottom_z_m`, turned by `yaw_rad` about z.
    pub fn pocket_block(centre_xy_m: [f64; 2], bottom_z_m: f64, yaw_rad: f64) -> Self {
        let half = Vector3::new(0.20, 0.15, 0.06);
        Self {
            name: "part".to_owned(),
            booth_from_part: Isometry3::new(
                Vector3::new(centre_xy_m[0], centre_xy_m[1], bottom_z_m + half.z),
                Vector3::z() * yaw_rad,
            ),
            half_extents_m: half,
            pocket_centre_xy_m: [0.04, -0.01],
            pocket_half_m: [0.09, 0.06],
            pocket_depth_m: 0.05,
            material: Material::Solid {
                rgb: [176, 182, 190],
            },
        }
    }

    /// The pocket as a box, part frame (min and max corners); it reaches past the top face so
    /// that the block minus this box is the part.
    fn pocket_box(&self) -> (Vector3<f64>, Vector3<f64>) {
        let [cx, cy] = self.pocket_centre_xy_m;
        let [hx, hy] = self.pocket_half_m;
        let top = self.half_extents_m.z;
        (
            Vector3::new(cx - hx, cy - hy, top - self.pocket_depth_m),
            Vector3::new(cx + hx, cy + hy, top + self.pocket_depth_m.max(0.01)),
        )
    }

    /// The first surface along `origin_booth + t · direction_booth`, `t > 0`: the ray parameter
    /// and the outward unit normal there (booth frame). A ray starting inside gets `None`.
    pub fn intersect(
        &self,
        origin_booth: &Point3<f64>,
        direction_booth: &Vector3<f64>,
    ) -> Option<(f64, Vector3<f64>)> {
        let o = self.booth_from_part.inverse_transform_point(origin_booth);
        let d = self
            .booth_from_part
            .inverse_transform_vector(direction_booth);
        let half = self.half_extents_m;
        let block = slab(&o, &d, &-half, &half)?;
        if block.t_in <= 1e-9 {
            return None;
        }
        let (lo, hi) = self.pocket_box();
        let pocket = slab(&o, &d, &lo, &hi);
        let (t, normal_part) = match pocket {
            // The block's entry point is in the pocket's air: the surface is where the ray
            // leaves the pocket, if it does so inside the block.
            Some(p) if p.t_in <= block.t_in && block.t_in <= p.t_out => {
                if p.t_out < block.t_out {
                    (p.t_out, -p.normal_out)
                } else {
                    return None;
                }
            }
            _ => (block.t_in, block.normal_in),
        };
        Some((t, self.booth_from_part.transform_vector(&normal_part)))
    }

    /// Whether `p_booth` is inside the material.
    pub fn contains(&self, p_booth: &Point3<f64>) -> bool {
        let p = self.booth_from_part.inverse_transform_point(p_booth);
        let half = self.half_extents_m;
        let (lo, hi) = self.pocket_box();
        let in_block = (0..3).all(|a| p[a].abs() <= half[a]);
        let in_pocket = (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
        in_block && !in_pocket
    }

    /// The true surface as rectangles, part frame: the block's five faces other than the top,
    /// the top around the pocket's opening (four pieces), the pocket's four walls and its floor.
    pub fn surface_part(&self) -> Vec<Rectangle> {
        let h = self.half_extents_m;
        let x = Vector3::x();
        let y = Vector3::y();
        let z = Vector3::z();
        let rect = |c: Point3<f64>, u: Vector3<f64>, v: Vector3<f64>| Rectangle {
            centre_m: c,
            half_u_m: u,
            half_v_m: v,
        };
        let mut out = vec![
            rect(Point3::new(0.0, 0.0, -h.z), x * h.x, y * h.y),
            rect(Point3::new(h.x, 0.0, 0.0), y * h.y, z * h.z),
            rect(Point3::new(-h.x, 0.0, 0.0), y * h.y, z * h.z),
            rect(Point3::new(0.0, h.y, 0.0), x * h.x, z * h.z),
            rect(Point3::new(0.0, -h.y, 0.0), x * h.x, z * h.z),
        ];
        let (lo, hi) = self.pocket_box();
        let top = h.z;
        // The top face minus the opening: full-width strips before and after it in y, and the
        // two pieces beside it in x.
        let strip = |y0: f64, y1: f64, x0: f64, x1: f64| {
            rect(
                Point3::new((x0 + x1) / 2.0, (y0 + y1) / 2.0, top),
                x * ((x1 - x0) / 2.0),
                y * ((y1 - y0) / 2.0),
            )
        };
        out.push(strip(-h.y, lo.y, -h.x, h.x));
        out.push(strip(hi.y, h.y, -h.x, h.x));
        out.push(strip(lo.y, hi.y, -h.x, lo.x));
        out.push(strip(lo.y, hi.y, hi.x, h.x));
        // The pocket: floor and walls.
        let floor_z = lo.z;
        let (cx, cy) = ((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0);
        let (hx, hy) = ((hi.x - lo.x) / 2.0, (hi.y - lo.y) / 2.0);
        let hz = (top - floor_z) / 2.0;
        let mid_z = (top + floor_z) / 2.0;
        out.push(rect(Point3::new(cx, cy, floor_z), x * hx, y * hy));
        out.push(rect(Point3::new(lo.x, cy, mid_z), y * hy, z * hz));
        out.push(rect(Point3::new(hi.x, cy, mid_z), y * hy, z * hz));
        out.push(rect(Point3::new(cx, lo.y, mid_z), x * hx, z * hz));
        out.push(rect(Point3::new(cx, hi.y, mid_z), x * hx, z * hz));
        out
    }

    /// The distance from `p_booth` to the part's true surface, metres.
    pub fn distance_to_surface_m(&self, p_booth: &Point3<f64>) -> f64 {
        let p = self.booth_from_part.inverse_transform_point(p_booth);
        self.surface_part()
            .iter()
            .map(|r| r.distance_m(&p))
            .fold(f64::INFINITY, f64::min)
    }

    /// The part's bounding box in the booth frame (min, max corners).
    pub fn bounds_booth_m(&self) -> (Point3<f64>, Point3<f64>) {
        let h = self.half_extents_m;
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for i in 0..8 {
            let c = Point3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            );
            let p = self.booth_from_part * c;
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        (lo, hi)
    }
}

/// A closed triangle mesh of the part's true surface: vertices (metres) and counter-clockwise
/// (seen from outside) triangles indexing them. No T-junctions, every edge shared by two
/// triangles, so slicers and mesh tools take it as it is.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceMesh {
    pub vertices_m: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

impl ScanPart {
    /// The true surface as a closed mesh in the booth frame: the top as the eight cells of a
    /// 3 × 3 grid around the pocket's opening, the pocket's floor and four walls, the four sides
    /// (each a polygon with the opening's corners on its top edge, fanned) and the bottom.
    pub fn surface_mesh_booth(&self) -> SurfaceMesh {
        let h = self.half_extents_m;
        let (lo, hi) = self.pocket_box();
        let (top, floor) = (h.z, lo.z);
        let xs = [-h.x, lo.x, hi.x, h.x];
        let ys = [-h.y, lo.y, hi.y, h.y];
        let p = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
        // Each polygon with its outward normal (part frame); the winding is fixed from it.
        let mut polygons: Vec<(Vec<Point3<f64>>, Vector3<f64>)> = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                if i == 1 && j == 1 {
                    continue;
                }
                let (x0, x1, y0, y1) = (xs[i], xs[i + 1], ys[j], ys[j + 1]);
                polygons.push((
                    vec![
                        p(x0, y0, top),
                        p(x1, y0, top),
                        p(x1, y1, top),
                        p(x0, y1, top),
                    ],
                    Vector3::z(),
                ));
            }
        }
        let (x0, x1, y0, y1) = (lo.x, hi.x, lo.y, hi.y);
        polygons.push((
            vec![
                p(x0, y0, floor),
                p(x1, y0, floor),
                p(x1, y1, floor),
                p(x0, y1, floor),
            ],
            Vector3::z(),
        ));
        // The pocket's walls face into the pocket.
        polygons.push((
            vec![
                p(x0, y0, floor),
                p(x0, y1, floor),
                p(x0, y1, top),
                p(x0, y0, top),
            ],
            Vector3::x(),
        ));
        polygons.push((
            vec![
                p(x1, y0, floor),
                p(x1, y1, floor),
                p(x1, y1, top),
                p(x1, y0, top),
            ],
            -Vector3::x(),
        ));
        polygons.push((
            vec![
                p(x0, y0, floor),
                p(x1, y0, floor),
                p(x1, y0, top),
                p(x0, y0, top),
            ],
            Vector3::y(),
        ));
        polygons.push((
            vec![
                p(x0, y1, floor),
                p(x1, y1, floor),
                p(x1, y1, top),
                p(x0, y1, top),
            ],
            -Vector3::y(),
        ));
        // The sides: the top edge carries the grid's two inner corners.
        for sy in [-1.0, 1.0] {
            let y = sy * h.y;
            polygons.push((
                vec![
                    p(-h.x, y, -h.z),
                    p(h.x, y, -h.z),
                    p(h.x, y, top),
                    p(xs[2], y, top),
                    p(xs[1], y, top),
                    p(-h.x, y, top),
                ],
                Vector3::y() * sy,
            ));
        }
        for sx in [-1.0, 1.0] {
            let x = sx * h.x;
            polygons.push((
                vec![
                    p(x, -h.y, -h.z),
                    p(x, h.y, -h.z),
                    p(x, h.y, top),
                    p(x, ys[2], top),
                    p(x, ys[1], top),
                    p(x, -h.y, top),
                ],
                Vector3::x() * sx,
            ));
        }
        polygons.push((
            vec![
                p(-h.x, -h.y, -h.z),
                p(h.x, -h.y, -h.z),
                p(h.x, h.y, -h.z),
                p(-h.x, h.y, -h.z),
            ],
            -Vector3::z(),
        ));
        let mut mesh = SurfaceMesh {
            vertices_m: Vec::new(),
            triangles: Vec::new(),
        };
        let mut index: std::collections::HashMap<[i64; 3], u32> = std::collections::HashMap::new();
        for (mut corners, outward) in polygons {
            // Newell's normal of the polygon as listed; reversed when it points inwards.
            let mut n = Vector3::zeros();
            for k in 0..corners.len() {
                let (a, b) = (corners[k], corners[(k + 1) % corners.len()]);
                n += a.coords.cross(&b.coords);
            }
            if n.dot(&outward) < 0.0 {
                corners.reverse();
                // Keep the fan's apex on a corner with no collinear neighbours across it.
                corners.rotate_right(1);
            }
            let ids: Vec<u32> = corners
                .iter()
                .map(|c| {
                    // Shared corners are the same numbers; a micrometre grid merges them.
                    let key = [c.x, c.y, c.z].map(|v| (v * 1e6).round() as i64);
                    let next = mesh.vertices_m.len() as u32;
                    *index.entry(key).or_insert_with(|| {
                        mesh.vertices_m.push(self.booth_from_part * c);
                        next
                    })
                })
                .collect();
            for k in 1..ids.len() - 1 {
                mesh.triangles.push([ids[0], ids[k], ids[k + 1]]);
            }
        }
        mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part() -> ScanPart {
        ScanPart::pocket_block([0.0, 0.0], 0.8, 0.0)
    }

    #[test]
    fn rays_meet_the_top_the_pocket_floor_and_its_walls() {
        let p = part();
        let top_z = 0.8 + 0.12;
        // Straight down beside the pocket: the top face.
        let (t, n) = p
            .intersect(&Point3::new(-0.15, 0.0, 2.0), &-Vector3::z())
            .expect("top");
        assert!((t - (2.0 - top_z)).abs() < 1e-12);
        assert!((n - Vector3::z()).norm() < 1e-12);
        // Straight down into the pocket: its floor, 5 cm lower.
        let (t, n) = p
            .intersect(&Point3::new(0.04, -0.01, 2.0), &-Vector3::z())
            .expect("pocket floor");
        assert!((t - (2.0 - top_z + 0.05)).abs() < 1e-12);
        assert!((n - Vector3::z()).norm() < 1e-12);
        // Slanted into the pocket towards +x: the far wall (x = 0.13), facing -x.
        let o = Point3::new(0.0, -0.01, top_z + 0.01);
        let d = Vector3::new(1.0, 0.0, -0.3);
        let (t, n) = p.intersect(&o, &d).expect("wall");
        let hit = o + d * t;
        assert!((hit.x - 0.13).abs() < 1e-12, "{hit:?}");
        assert!(hit.z < top_z && hit.z > top_z - 0.05);
        assert!((n + Vector3::x()).norm() < 1e-12);
        // From the side: the block's side face.
        let (t, n) = p
            .intersect(&Point3::new(-1.0, 0.0, 0.85), &Vector3::x())
            .expect("side");
        assert!((t - 0.8).abs() < 1e-12);
        assert!((n + Vector3::x()).norm() < 1e-12);
        // Past it: nothing.
        assert!(
            p.intersect(&Point3::new(-1.0, 0.5, 0.85), &Vector3::x())
                .is_none()
        );
    }

    #[test]
    fn every_hit_is_on_the_true_surface_and_the_surface_bounds_the_material() {
        let p = ScanPart::pocket_block([0.1, -0.2], 0.75, 0.4);
        let (lo, hi) = p.bounds_booth_m();
        let centre = Point3::from((lo.coords + hi.coords) / 2.0);
        let mut hits = 0;
        for i in 0..40 {
            for j in 0..40 {
                let eye = centre + Vector3::new(0.9, -0.6, 0.8);
                let target = Point3::new(
                    lo.x + (hi.x - lo.x) * i as f64 / 39.0,
                    lo.y + (hi.y - lo.y) * j as f64 / 39.0,
                    centre.z,
                );
                let d = (target - eye).normalize();
                if let Some((t, n)) = p.intersect(&eye, &d) {
                    hits += 1;
                    let hit = eye + d * t;
                    assert!(p.distance_to_surface_m(&hit) < 1e-9);
                    assert!(n.dot(&d) < 0.0, "the normal faces the ray");
                    assert!(p.contains(&(hit - n * 1e-4)));
                    assert!(!p.contains(&(hit + n * 1e-4)));
                }
            }
        }
        assert!(hits > 400, "{hits}");
    }

    #[test]
    fn the_surface_mesh_is_closed_outward_and_on_the_true_surface() {
        let p = ScanPart::pocket_block([0.1, -0.2], 0.75, 0.4);
        let mesh = p.surface_mesh_booth();
        // Every edge is used by exactly two triangles, once in each direction.
        let mut uses: std::collections::HashMap<(u32, u32), i32> = std::collections::HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *uses.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
            }
        }
        assert!(uses.values().all(|&u| u == 0));
        let mut counts: std::collections::HashMap<(u32, u32), i32> =
            std::collections::HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *counts.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        assert!(counts.values().all(|&c| c == 2));
        // The enclosed volume (divergence theorem) is the block's less the pocket's: positive
        // only if the triangles face out.
        let volume: f64 = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| mesh.vertices_m[i as usize].coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum();
        let expected = 0.40 * 0.30 * 0.12 - 0.18 * 0.12 * 0.05;
        assert!(
            (volume - expected).abs() < 1e-9,
            "{volume} against {expected}"
        );
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.vertices_m[i as usize]);
            let centroid = Point3::from((a.coords + b.coords + c.coords) / 3.0);
            assert!(p.distance_to_surface_m(&centroid) < 1e-9);
        }
    }
}
