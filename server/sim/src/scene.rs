//! The static booth: planes (floor, walls) and boxes (the part and its stand) as analytic
//! primitives with simple materials, a directional light with ambient, and ray casting.

use boothcap_geometry::math::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::part::ScanPart;

/// Directional light plus ambient, Lambert shading: `albedo · (ambient + diffuse · max(0, n·l))`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lighting {
    pub ambient: f64,
    pub diffuse: f64,
    /// Unit direction from surfaces towards the light, booth frame.
    pub towards_light_booth: Vector3<f64>,
}

impl Lighting {
    /// Overhead booth lighting, slightly off vertical so faces are told apart.
    pub fn booth() -> Self {
        Self {
            ambient: 0.45,
            diffuse: 0.55,
            towards_light_booth: Vector3::new(0.3, -0.2, 1.0).normalize(),
        }
    }

    /// The light factor for a surface with unit normal `normal_booth`.
    pub fn shade(&self, normal_booth: &Vector3<f64>) -> f64 {
        self.ambient + self.diffuse * normal_booth.dot(&self.towards_light_booth).max(0.0)
    }

    /// The darkest and brightest light factors any surface gets.
    pub fn shade_range(&self) -> (f64, f64) {
        (self.ambient, self.ambient + self.diffuse)
    }
}

/// A surface colour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Material {
    Solid {
        rgb: [u8; 3],
    },
    /// Checker tiles of `rgb_a` and `rgb_b` of side `cell_m`, each tile's brightness jittered by
    /// up to ±`jitter` and a finer grain of ±`jitter / 2`, so the surface is not uniform.
    Checker {
        rgb_a: [u8; 3],
        rgb_b: [u8; 3],
        cell_m: f64,
        jitter: f64,
    },
}

impl Material {
    /// The albedo (0..1 per channel, before lighting) at surface coordinates `(s_m, t_m)`.
    pub fn albedo(&self, s_m: f64, t_m: f64) -> [f64; 3] {
        match self {
            Material::Solid { rgb } => rgb.map(|c| f64::from(c) / 255.0),
            Material::Checker {
                rgb_a,
                rgb_b,
                cell_m,
                jitter,
            } => {
                let cell = cell_m.max(1e-6);
                let (i, j) = ((s_m / cell).floor() as i64, (t_m / cell).floor() as i64);
                let base = if (i + j).rem_euclid(2) == 0 {
                    rgb_a
                } else {
                    rgb_b
                };
                let grain = cell / 8.0;
                let (gi, gj) = ((s_m / grain).floor() as i64, (t_m / grain).floor() as i64);
                let k =
                    1.0 + jitter * unit_hash(i, j, 0x51) + 0.5 * jitter * unit_hash(gi, gj, 0xA7);
                base.map(|c| (f64::from(c) / 255.0 * k).clamp(0.0, 1.0))
            }
        }
    }
}

/// A one-sided infinite plane, visible from the side its normal points to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenePlane {
    pub name: String,
    pub origin_m: Point3<f64>,
    /// Unit normal, booth frame, pointing into the room.
    pub normal_booth: Vector3<f64>,
    /// A unit direction in the plane, booth frame, for texture coordinates.
    pub u_axis_booth: Vector3<f64>,
    pub material: Material,
}

/// A solid box: `half_extents_m` about the origin of its own frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneBox {
    pub name: String,
    pub booth_from_box: Isometry3<f64>,
    pub half_extents_m: Vector3<f64>,
    pub material: Material,
}

/// The static part of a booth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub planes: Vec<ScenePlane>,
    pub boxes: Vec<SceneBox>,
    /// Parts to scan, with their true surfaces (none in the booth scenarios: a scan scenario
    /// opts in).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parts: Vec<ScanPart>,
    pub lighting: Lighting,
    /// Colour of rays that hit nothing (the dim ceiling void).
    pub void_rgb: [u8; 3],
}

/// The nearest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter: the hit is at `origin + t · direction` (in units of the direction's length).
    pub t: f64,
    /// Unit surface normal, booth frame, facing the ray.
    pub normal_booth: Vector3<f64>,
    /// Albedo at the hit, 0..1 per channel.
    pub albedo: [f64; 3],
}

impl Scene {
    /// A booth room: a checkered floor (z = 0), four walls `half_room_m` from the origin, and a
    /// panel on a stand whose top stays below `part_top_m` so it never hides the work volume
    /// above it from cameras mounted higher.
    pub fn booth(half_room_m: f64, part_top_m: f64) -> Self {
        let wall = |name: &str, normal: Vector3<f64>, u: Vector3<f64>| ScenePlane {
            name: name.to_owned(),
            origin_m: Point3::from(-normal * half_room_m),
            normal_booth: normal,
            u_axis_booth: u,
            material: Material::Checker {
                rgb_a: [196, 190, 176],
                rgb_b: [186, 181, 168],
                cell_m: 0.5,
                jitter: 0.04,
            },
        };
        let panel_half = Vector3::new(0.45, 0.015, 0.25);
        let stand_half = Vector3::new(0.03, 0.03, (part_top_m - 2.0 * panel_half.z) / 2.0);
        let yaw = 20f64.to_radians();
        Self {
            planes: vec![
                ScenePlane {
                    name: "floor".to_owned(),
                    origin_m: Point3::origin(),
                    normal_booth: Vector3::z(),
                    u_axis_booth: Vector3::x(),
                    material: Material::Checker {
                        rgb_a: [150, 148, 142],
                        rgb_b: [104, 104, 108],
                        cell_m: 0.3,
                        jitter: 0.08,
                    },
                },
                wall("wall+x", -Vector3::x(), Vector3::y()),
                wall("wall-x", Vector3::x(), Vector3::y()),
                wall("wall+y", -Vector3::y(), Vector3::x()),
                wall("wall-y", Vector3::y(), Vector3::x()),
            ],
            boxes: vec![
                SceneBox {
                    name: "panel".to_owned(),
                    booth_from_box: Isometry3::new(
                        Vector3::new(0.0, 0.0, part_top_m - panel_half.z),
                        Vector3::z() * yaw,
                    ),
                    half_extents_m: panel_half,
                    material: Material::Solid {
                        rgb: [190, 184, 172],
                    },
                },
                SceneBox {
                    name: "stand".to_owned(),
                    booth_from_box: Isometry3::new(
                        Vector3::new(0.0, 0.0, stand_half.z),
                        Vector3::z() * yaw,
                    ),
                    half_extents_m: stand_half,
                    material: Material::Solid {
                        rgb: [128, 128, 126],
                    },
                },
            ],
            parts: Vec::new(),
            lighting: Lighting::booth(),
            void_rgb: [70, 70, 72],
        }
    }

    /// The nearest surface hit by the ray `origin_booth + t · direction_booth`, `t > 0`.
    pub fn intersect(
        &self,
        origin_booth: &Point3<f64>,
        direction_booth: &Vector3<f64>,
    ) -> Option<Hit> {
        enum Which {
            Plane(usize),
            Box(usize, Vector3<f64>, Point3<f64>),
            Part(usize, Vector3<f64>),
        }
        let mut best: Option<(f64, Which)> = None;
        for (i, plane) in self.planes.iter().enumerate() {
            let denom = plane.normal_booth.dot(direction_booth);
            if denom >= -1e-12 {
                continue;
            }
            let t = plane.normal_booth.dot(&(plane.origin_m - origin_booth)) / denom;
            if t > 1e-9 && best.as_ref().is_none_or(|(bt, _)| t < *bt) {
                best = Some((t, Which::Plane(i)));
            }
        }
        for (i, b) in self.boxes.iter().enumerate() {
            let o = b.booth_from_box.inverse_transform_point(origin_booth);
            let d = b.booth_from_box.inverse_transform_vector(direction_booth);
            if let Some((t, normal_box)) = ray_box(&o, &d, &b.half_extents_m)
                && best.as_ref().is_none_or(|(bt, _)| t < *bt)
            {
                best = Some((t, Which::Box(i, normal_box, o + d * t)));
            }
        }
        for (i, part) in self.parts.iter().enumerate() {
            if let Some((t, normal_booth)) = part.intersect(origin_booth, direction_booth)
                && best.as_ref().is_none_or(|(bt, _)| t < *bt)
            {
                best = Some((t, Which::Part(i, normal_booth)));
            }
        }
        let (t, which) = best?;
        let hit_booth = origin_booth + direction_booth * t;
        Some(match which {
            Which::Plane(i) => {
                let plane = &self.planes[i];
                let v_axis = plane.normal_booth.cross(&plane.u_axis_booth);
                let rel = hit_booth - plane.origin_m;
                Hit {
                    t,
                    normal_booth: plane.normal_booth,
                    albedo: plane
                        .material
                        .albedo(rel.dot(&plane.u_axis_booth), rel.dot(&v_axis)),
                }
            }
            Which::Box(i, normal_box, p_box) => {
                let b = &self.boxes[i];
                // Texture coordinates: the two box axes across the face that was hit.
                let (s, r) = if normal_box.x != 0.0 {
                    (p_box.y, p_box.z)
                } else if normal_box.y != 0.0 {
                    (p_box.x, p_box.z)
                } else {
                    (p_box.x, p_box.y)
                };
                Hit {
                    t,
                    normal_booth: b.booth_from_box.transform_vector(&normal_box),
                    albedo: b.material.albedo(s, r),
                }
            }
            Which::Part(i, normal_booth) => {
                let part = &self.parts[i];
                let p = part.booth_from_part.inverse_transform_point(&hit_booth);
                Hit {
                    t,
                    normal_booth,
                    albedo: part.material.albedo(p.x + p.z, p.y + p.z),
                }
            }
        })
    }

    /// The distance from `p_booth` to the nearest true surface of the scene (planes, boxes and
    /// parts), metres: ground truth for scoring a reconstruction, never an input to one.
    pub fn distance_to_surface_m(&self, p_booth: &Point3<f64>) -> f64 {
        let planes = self
            .planes
            .iter()
            .map(|pl| pl.normal_booth.dot(&(p_booth - pl.origin_m)).abs());
        let boxes = self.boxes.iter().map(|b| {
            let p = b.booth_from_box.inverse_transform_point(p_booth);
            let q = p.coords.abs() - b.half_extents_m;
            let outside = q.map(|c| c.max(0.0)).norm();
            let inside = q.max().min(0.0);
            (outside + inside).abs()
        });
        let parts = self
            .parts
            .iter()
            .map(|part| part.distance_to_surface_m(p_booth));
        planes
            .chain(boxes)
            .chain(parts)
            .fold(f64::INFINITY, f64::min)
    }
}

/// Slab test from outside a box: the entry parameter and the entered face's outward normal.
fn ray_box(o: &Point3<f64>, d: &Vector3<f64>, half: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut near_axis = 0;
    for axis in 0..3 {
        if d[axis].abs() < 1e-15 {
            if o[axis].abs() > half[axis] {
                return None;
            }
            continue;
        }
        let t0 = (-half[axis] - o[axis]) / d[axis];
        let t1 = (half[axis] - o[axis]) / d[axis];
        let (lo, hi) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        if lo > t_near {
            t_near = lo;
            near_axis = axis;
        }
        t_far = t_far.min(hi);
    }
    if t_near > t_far || t_near <= 1e-9 {
        return None;
    }
    let mut normal = Vector3::zeros();
    normal[near_axis] = -d[near_axis].signum();
    Some((t_near, normal))
}

/// Ray–sphere front surface: the smallest `t > 0` with `|o + t·d − c| = r`.
pub fn ray_sphere(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    centre: &Point3<f64>,
    radius_m: f64,
) -> Option<f64> {
    let oc = o - centre;
    let a = d.norm_squared();
    let half_b = oc.dot(d);
    let c = oc.norm_squared() - radius_m * radius_m;
    let disc = half_b * half_b - a * c;
    if disc < 0.0 || a <= 0.0 {
        return None;
    }
    let t = (-half_b - disc.sqrt()) / a;
    (t > 1e-9).then_some(t)
}

/// A capsule: the points within `radius_m` of the segment `a_m`–`b_m` (a limb or torso of the
/// painter's body).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Capsule {
    pub a_m: Point3<f64>,
    pub b_m: Point3<f64>,
    pub radius_m: f64,
}

impl Capsule {
    /// The front surface along `o + t·d` (`d` a unit vector): `t > 0` and the outward unit normal
    /// there. A ray starting inside the capsule gets `None`.
    pub fn intersect_unit_ray(
        &self,
        o: &Point3<f64>,
        d: &Vector3<f64>,
    ) -> Option<(f64, Vector3<f64>)> {
        let r = self.radius_m;
        let ba = self.b_m - self.a_m;
        let oa = o - self.a_m;
        let baba = ba.norm_squared();
        let bard = ba.dot(d);
        let baoa = ba.dot(&oa);
        let rdoa = d.dot(&oa);
        let oaoa = oa.norm_squared();
        if oa.norm_squared() <= r * r || (o - self.b_m).norm_squared() <= r * r {
            return None;
        }
        // The infinite cylinder first (after Íñigo Quílez's capsule intersection), then the caps.
        let qa = baba - bard * bard;
        if qa > 1e-12 * baba.max(1e-30) {
            let qb = baba * rdoa - baoa * bard;
            let qc = baba * oaoa - baoa * baoa - r * r * baba;
            let h = qb * qb - qa * qc;
            if h < 0.0 {
                return None;
            }
            let t = (-qb - h.sqrt()) / qa;
            let y = baoa + t * bard;
            if y > 0.0 && y < baba {
                if t <= 1e-9 {
                    return None;
                }
                let p = o + d * t;
                let axis_point = self.a_m + ba * (y / baba);
                return Some((t, (p - axis_point) / r));
            }
        }
        // A cap: the sphere at the end the ray meets first.
        let ta = ray_sphere(o, d, &self.a_m, r);
        let tb = ray_sphere(o, d, &self.b_m, r);
        let (t, centre) = match (ta, tb) {
            (Some(ta), Some(tb)) if tb < ta => (tb, self.b_m),
            (Some(ta), _) => (ta, self.a_m),
            (None, Some(tb)) => (tb, self.b_m),
            (None, None) => return None,
        };
        let p = o + d * t;
        Some((t, (p - centre) / r))
    }
}

/// A deterministic hash of integer coordinates to `[-1, 1)`.
fn unit_hash(i: i64, j: i64, salt: u64) -> f64 {
    let h = crate::noise::mix64(
        (i as u64).wrapping_mul(0x9E37_79B9) ^ (j as u64).rotate_left(32) ^ salt,
    );
    (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_floor_walls_and_part() {
        let scene = Scene::booth(2.8, 0.75);
        let down = scene
            .intersect(&Point3::new(1.0, 1.0, 2.0), &-Vector3::z())
            .expect("floor");
        assert!((down.t - 2.0).abs() < 1e-12);
        assert_eq!(down.normal_booth, Vector3::z());
        let side = scene
            .intersect(&Point3::new(0.0, 1.0, 2.0), &Vector3::x())
            .expect("wall");
        assert!((side.t - 2.8).abs() < 1e-12);
        assert_eq!(side.normal_booth, -Vector3::x());
        let part = scene
            .intersect(&Point3::new(0.0, 0.0, 2.0), &-Vector3::z())
            .expect("panel top");
        assert!((part.t - 1.25).abs() < 1e-12);
        assert!((part.normal_booth - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn capsule_front_surface_body_and_caps() {
        let cap = Capsule {
            a_m: Point3::new(0.0, -0.5, 2.0),
            b_m: Point3::new(0.0, 0.5, 2.0),
            radius_m: 0.1,
        };
        let o = Point3::origin();
        let (t, n) = cap.intersect_unit_ray(&o, &Vector3::z()).expect("body");
        assert!((t - 1.9).abs() < 1e-12);
        assert!((n + Vector3::z()).norm() < 1e-12);
        // Past the segment's end, within the radius: the cap.
        let d = Vector3::new(0.0, 0.55, 2.0).normalize();
        let (t, n) = cap.intersect_unit_ray(&o, &d).expect("cap");
        let p = o + d * t;
        assert!(((p - cap.b_m).norm() - 0.1).abs() < 1e-9);
        assert!((n.norm() - 1.0).abs() < 1e-9);
        // Beside it and behind the camera: no hit.
        let side = Vector3::new(0.2, 0.0, 2.0).normalize();
        assert!(cap.intersect_unit_ray(&o, &side).is_none());
        assert!(cap.intersect_unit_ray(&o, &-Vector3::z()).is_none());
        // A ray along the axis hits the near cap.
        let along = Capsule {
            a_m: Point3::new(0.0, 0.0, 2.0),
            b_m: Point3::new(0.0, 0.0, 3.0),
            radius_m: 0.1,
        };
        let (t, _) = along.intersect_unit_ray(&o, &Vector3::z()).expect("cap");
        assert!((t - 1.9).abs() < 1e-12);
    }

    #[test]
    fn sphere_front_surface() {
        let t = ray_sphere(
            &Point3::origin(),
            &Vector3::z(),
            &Point3::new(0.0, 0.0, 2.0),
            0.02,
        );
        assert!((t.expect("hit") - 1.98).abs() < 1e-12);
        assert!(
            ray_sphere(
                &Point3::origin(),
                &Vector3::x(),
                &Point3::new(0.0, 0.0, 2.0),
                0.02
            )
            .is_none()
        );
    }
}
