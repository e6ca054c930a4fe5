//! Rays against a triangle mesh: a bounding-volume hierarchy over the triangles (split at the
//! median centroid along the widest axis) and Möller–Trumbore tests at its leaves, in double
//! precision. What the spray's stand-off and angle to the surface are measured with.

use boothcap_geometry::math::{Point3, Vector3};

use crate::mesh::Mesh;

/// The first triangle a ray meets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshHit {
    /// Distance along the (unit) ray, metres.
    pub distance_m: f64,
    /// The hit point, the mesh's frame.
    pub point: Point3<f64>,
    /// The triangle's unit normal (from its winding: outward for boothcap's meshes).
    pub normal: Vector3<f64>,
    pub triangle: usize,
}

#[derive(Clone, Copy, Debug)]
struct Aabb {
    min: [f64; 3],
    max: [f64; 3],
}

impl Aabb {
    fn empty() -> Self {
        Self {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        }
    }

    fn grow(&mut self, p: &[f64; 3]) {
        for ((lo, hi), &c) in self.min.iter_mut().zip(&mut self.max).zip(p) {
            *lo = lo.min(c);
            *hi = hi.max(c);
        }
    }

    /// The ray's entry parameter into the box, if it enters before `t_max`.
    fn entry(&self, origin: &[f64; 3], inv_dir: &[f64; 3], t_max: f64) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, t_max);
        for a in 0..3 {
            if !inv_dir[a].is_finite() {
                // Parallel to the slab: inside it or never in the box (and no 0 × ∞).
                if origin[a] < self.min[a] || origin[a] > self.max[a] {
                    return None;
                }
                continue;
            }
            let near = (self.min[a] - origin[a]) * inv_dir[a];
            let far = (self.max[a] - origin[a]) * inv_dir[a];
            let (near, far) = if near <= far {
                (near, far)
            } else {
                (far, near)
            };
            t0 = t0.max(near);
            t1 = t1.min(far);
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: `count > 0` triangles from `first` in `order`; inner: children `first`, `first + 1`.
    first: u32,
    count: u32,
}

/// A mesh ready for ray casting.
#[derive(Clone, Debug)]
pub struct MeshRaycaster {
    corners: Vec<[[f64; 3]; 3]>,
    order: Vec<u32>,
    nodes: Vec<Node>,
}

const LEAF_SIZE: usize = 4;

impl MeshRaycaster {
    pub fn new(mesh: &Mesh) -> Self {
        let corners: Vec<[[f64; 3]; 3]> = mesh
            .triangles
            .iter()
            .map(|t| t.map(|i| mesh.vertices_m[i as usize].map(f64::from)))
            .collect();
        let centroids: Vec<[f64; 3]> = corners
            .iter()
            .map(|c| [0, 1, 2].map(|a| (c[0][a] + c[1][a] + c[2][a]) / 3.0))
            .collect();
        let mut order: Vec<u32> = (0..corners.len() as u32).collect();
        let mut nodes = vec![Node {
            bounds: Aabb::empty(),
            first: 0,
            count: 0,
        }];
        // Build iteratively: (node, range of `order`).
        let mut todo = vec![(0usize, 0usize, order.len())];
        while let Some((node, lo, hi)) = todo.pop() {
            let mut bounds = Aabb::empty();
            let mut centre_bounds = Aabb::empty();
            for &t in &order[lo..hi] {
                for c in &corners[t as usize] {
                    bounds.grow(c);
                }
                centre_bounds.grow(&centroids[t as usize]);
            }
            nodes[node].bounds = bounds;
            if hi - lo <= LEAF_SIZE {
                nodes[node].first = lo as u32;
                nodes[node].count = (hi - lo) as u32;
                continue;
            }
            let axis = (0..3)
                .max_by(|&a, &b| {
                    let wa = centre_bounds.max[a] - centre_bounds.min[a];
                    let wb = centre_bounds.max[b] - centre_bounds.min[b];
                    wa.total_cmp(&wb)
                })
                .unwrap_or(0);
            let mid = (lo + hi) / 2;
            order[lo..hi].select_nth_unstable_by(mid - lo, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
            });
            let left = nodes.len();
            nodes.push(Node {
                bounds: Aabb::empty(),
                first: 0,
                count: 0,
            });
            nodes.push(Node {
                bounds: Aabb::empty(),
                first: 0,
                count: 0,
            });
            nodes[node].first = left as u32;
            todo.push((left, lo, mid));
            todo.push((left + 1, mid, hi));
        }
        Self {
            corners,
            order,
            nodes,
        }
    }

    /// The nearest triangle along `origin + t · direction` (`direction` need not be unit),
    /// `0 < t ≤ max_distance_m`, from either side.
    pub fn cast(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        max_distance_m: f64,
    ) -> Option<MeshHit> {
        let len = direction.norm();
        if self.corners.is_empty() || len.is_nan() || len <= 0.0 {
            return None;
        }
        let d = [direction.x / len, direction.y / len, direction.z / len];
        let o = [origin.x, origin.y, origin.z];
        let inv = d.map(|c| 1.0 / c);
        let mut best: Option<(f64, usize)> = None;
        let mut stack = vec![0usize];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n];
            let limit = best.map_or(max_distance_m, |b| b.0);
            if node.bounds.entry(&o, &inv, limit).is_none() {
                continue;
            }
            if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                for &t in &self.order[range] {
                    if let Some(dist) = intersect(&self.corners[t as usize], &o, &d)
                        && dist <= limit
                        && best.is_none_or(|b| dist < b.0)
                    {
                        best = Some((dist, t as usize));
                    }
                }
            } else {
                stack.push(node.first as usize);
                stack.push(node.first as usize + 1);
            }
        }
        let (distance_m, triangle) = best?;
        let [a, b, c] = self.corners[triangle].map(Vector3::from);
        let normal = (b - a).cross(&(c - a)).normalize();
        Some(MeshHit {
            distance_m,
            point: origin + Vector3::from(d) * distance_m,
            normal,
            triangle,
        })
    }
}

/// Möller–Trumbore: the ray parameter of the hit with triangle `c`, if any, `t > 0`.
fn intersect(c: &[[f64; 3]; 3], o: &[f64; 3], d: &[f64; 3]) -> Option<f64> {
    let sub = |a: &[f64; 3], b: &[f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: &[f64; 3], b: &[f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let e1 = sub(&c[1], &c[0]);
    let e2 = sub(&c[2], &c[0]);
    let p = cross(d, &e2);
    let det = dot(&e1, &p);
    if det.abs() < 1e-18 {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub(o, &c[0]);
    let u = dot(&s, &p) * inv;
    if !(-1e-12..=1.0 + 1e-12).contains(&u) {
        return None;
    }
    let q = cross(&s, &e1);
    let v = dot(d, &q) * inv;
    if v < -1e-12 || u + v > 1.0 + 1e-12 {
        return None;
    }
    let t = dot(&e2, &q) * inv;
    (t > 1e-12).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit grid of `n` × `n` squares on z = 0, two triangles each, facing +z.
    fn grid(n: u32) -> Mesh {
        let mut m = Mesh::default();
        for j in 0..=n {
            for i in 0..=n {
                m.vertices_m.push([i as f32, j as f32, 0.0]);
            }
        }
        let id = |i: u32, j: u32| j * (n + 1) + i;
        for j in 0..n {
            for i in 0..n {
                m.triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                m.triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        m
    }

    #[test]
    fn rays_find_the_nearest_triangle_as_brute_force_does() {
        let mut mesh = grid(20);
        // A second sheet above the first at z = 3, facing down.
        let base = mesh.vertices_m.len() as u32;
        let top = grid(20);
        mesh.vertices_m
            .extend(top.vertices_m.iter().map(|p| [p[0], p[1], 3.0]));
        mesh.triangles.extend(
            top.triangles
                .iter()
                .map(|t| [t[0] + base, t[2] + base, t[1] + base]),
        );
        let caster = MeshRaycaster::new(&mesh);
        let o = Point3::new(7.3, 4.6, 1.0);
        let down = caster.cast(&o, &-Vector3::z(), 10.0).expect("floor");
        assert!((down.distance_m - 1.0).abs() < 1e-12);
        assert!((down.normal - Vector3::z()).norm() < 1e-12);
        let up = caster.cast(&o, &Vector3::z(), 10.0).expect("ceiling");
        assert!((up.distance_m - 2.0).abs() < 1e-12);
        assert!((up.normal + Vector3::z()).norm() < 1e-12);
        assert!(
            caster.cast(&o, &Vector3::z(), 1.5).is_none(),
            "beyond the limit"
        );
        // Slanted rays against brute force over every triangle.
        for k in 0..200 {
            let a = k as f64 * 0.37;
            let d = Vector3::new(a.cos(), a.sin(), -0.4 - (k % 7) as f64 * 0.3);
            let o = Point3::new(
                10.0 + (k % 5) as f64,
                10.0 - (k % 3) as f64,
                1.0 + (k % 2) as f64,
            );
            let fast = caster.cast(&o, &d, 100.0).map(|h| h.distance_m);
            let dn = d.normalize();
            let slow = caster
                .corners
                .iter()
                .filter_map(|c| intersect(c, &[o.x, o.y, o.z], &[dn.x, dn.y, dn.z]))
                .fold(None, |best: Option<f64>, t| {
                    Some(best.map_or(t, |b| b.min(t)))
                });
            assert_eq!(fast.is_some(), slow.is_some(), "ray {k}");
            if let (Some(f), Some(s)) = (fast, slow) {
                assert!((f - s).abs() < 1e-9, "ray {k}: {f} against {s}");
            }
        }
    }
}
