//! The truncated signed distance volume (Curless–Levoy, as in KinectFusion): a regular voxel
//! grid holding, for each voxel, the running weighted average of its distance to the nearest
//! observed surface (truncated to ±1 of `truncation_m`, positive in front) and the weight of
//! that average; frames are integrated from their depth and pose, and the volume is ray-cast to
//! render the model's vertex and normal maps from any pose.

use boothcap_geometry::math::Isometry3;

use crate::ScanError;
use crate::camera::Pinhole;
use crate::depth::{DepthFrame, PointMap};
use crate::v3::{self, Rt, V3};

/// Largest volume accepted, voxels (two f32 each: 1.6 GB at this size).
pub const MAX_VOXELS: usize = 200_000_000;

/// A TSDF over `dims` voxels of `voxel_m`, voxel (0, 0, 0)'s centre at `origin_world_m`.
#[derive(Clone, Debug)]
pub struct TsdfVolume {
    pub origin_world_m: V3,
    pub voxel_m: f32,
    pub dims: [usize; 3],
    pub truncation_m: f32,
    /// A voxel's weight stops growing here, so the average keeps following slow changes.
    pub max_weight: f32,
    tsdf: Vec<f32>,
    weight: Vec<f32>,
}

impl TsdfVolume {
    /// An empty (unobserved) volume; `Err` when a size is not positive or it is too large.
    pub fn new(
        origin_world_m: V3,
        voxel_m: f32,
        dims: [usize; 3],
        truncation_m: f32,
    ) -> Result<Self, ScanError> {
        if !(voxel_m.is_finite() && voxel_m > 0.0) {
            return Err(ScanError::BadOption("the voxel size"));
        }
        if !(truncation_m.is_finite() && truncation_m > 0.0) {
            return Err(ScanError::BadOption("the truncation distance"));
        }
        let voxels = dims
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .unwrap_or(usize::MAX);
        if voxels > MAX_VOXELS || dims.iter().any(|&d| d < 2) {
            return Err(ScanError::VolumeTooLarge {
                voxels,
                max: MAX_VOXELS,
            });
        }
        Ok(Self {
            origin_world_m,
            voxel_m,
            dims,
            truncation_m,
            max_weight: 128.0,
            tsdf: vec![1.0; voxels],
            weight: vec![0.0; voxels],
        })
    }

    #[inline]
    fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// The voxel's TSDF value (units of the truncation distance) and weight.
    #[inline]
    pub fn voxel(&self, x: usize, y: usize, z: usize) -> (f32, f32) {
        let i = self.index(x, y, z);
        (self.tsdf[i], self.weight[i])
    }

    /// The world position of voxel (x, y, z)'s centre.
    #[inline]
    pub fn voxel_world_m(&self, x: f32, y: f32, z: f32) -> V3 {
        v3::add(self.origin_world_m, v3::scale([x, y, z], self.voxel_m))
    }

    /// Number of voxels observed at least once.
    pub fn observed_voxels(&self) -> usize {
        self.weight.iter().filter(|&&w| w > 0.0).count()
    }

    /// Fuses one depth frame seen from `world_from_camera`: every voxel in front of a valid
    /// pixel (its projective distance `depth − z` above −truncation) takes the truncated
    /// distance into its weighted average with weight 1. Voxels that project onto a pixel
    /// without a reading are left alone: no reading says nothing of the space along its ray.
    pub fn integrate(
        &mut self,
        depth: &DepthFrame,
        camera: &Pinhole,
        world_from_camera: &Isometry3<f64>,
    ) {
        let camera_from_world = Rt::from_iso(&world_from_camera.inverse());
        let [nx, ny, nz] = self.dims;
        let slice = nx * ny;
        let threads = std::thread::available_parallelism()
            .map(|t| t.get())
            .unwrap_or(1)
            .clamp(1, 8);
        let slices_per_chunk = nz.div_ceil(threads).max(1);
        let (origin, voxel, trunc, max_w) = (
            self.origin_world_m,
            self.voxel_m,
            self.truncation_m,
            self.max_weight,
        );
        let step_x = camera_from_world.vector([voxel, 0.0, 0.0]);
        std::thread::scope(|s| {
            for (chunk, (tsdf, weight)) in self
                .tsdf
                .chunks_mut(slice * slices_per_chunk)
                .zip(self.weight.chunks_mut(slice * slices_per_chunk))
                .enumerate()
            {
                let z0 = chunk * slices_per_chunk;
                s.spawn(move || {
                    for (dz, (tsdf, weight)) in tsdf
                        .chunks_mut(slice)
                        .zip(weight.chunks_mut(slice))
                        .enumerate()
                    {
                        let z = (z0 + dz) as f32;
                        for y in 0..ny {
                            let row = y * nx;
                            let start = v3::add(origin, v3::scale([0.0, y as f32, z], voxel));
                            let mut p = camera_from_world.point(start);
                            for x in 0..nx {
                                if x > 0 {
                                    p = v3::add(p, step_x);
                                }
                                let Some(px) = camera.project(p).and_then(|uv| camera.pixel(uv))
                                else {
                                    continue;
                                };
                                let d = depth.at(px.0, px.1);
                                if d <= 0.0 {
                                    continue;
                                }
                                let sdf = d - p[2];
                                if sdf < -trunc {
                                    continue;
                                }
                                let value = (sdf / trunc).min(1.0);
                                let i = row + x;
                                let w = weight[i];
                                tsdf[i] = (tsdf[i] * w + value) / (w + 1.0);
                                weight[i] = (w + 1.0).min(max_w);
                            }
                        }
                    }
                });
            }
        });
    }

    /// Sets every voxel from a signed distance function of its world position (weight 1).
    #[cfg(test)]
    pub(crate) fn fill_for_test(&mut self, f: impl Fn(V3) -> f32) {
        for z in 0..self.dims[2] {
            for y in 0..self.dims[1] {
                for x in 0..self.dims[0] {
                    let i = self.index(x, y, z);
                    self.tsdf[i] = f(self.voxel_world_m(x as f32, y as f32, z as f32));
                    self.weight[i] = 1.0;
                }
            }
        }
    }

    /// The TSDF at a world point by trilinear interpolation, if all eight voxels around it have
    /// been observed.
    #[inline]
    pub fn sample(&self, p_world_m: V3) -> Option<f32> {
        let g = v3::scale(v3::sub(p_world_m, self.origin_world_m), 1.0 / self.voxel_m);
        if !(g[0] >= 0.0 && g[1] >= 0.0 && g[2] >= 0.0) {
            return None;
        }
        // Truncation is the floor here (non-negative), without a libm call.
        let (x, y, z) = (g[0] as usize, g[1] as usize, g[2] as usize);
        if x + 1 >= self.dims[0] || y + 1 >= self.dims[1] || z + 1 >= self.dims[2] {
            return None;
        }
        let f = [g[0] - x as f32, g[1] - y as f32, g[2] - z as f32];
        let mut acc = 0f32;
        for c in 0..8 {
            let (cx, cy, cz) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
            let k = self.index(x + cx, y + cy, z + cz);
            if self.weight[k] <= 0.0 {
                return None;
            }
            let w = (if cx == 1 { f[0] } else { 1.0 - f[0] })
                * (if cy == 1 { f[1] } else { 1.0 - f[1] })
                * (if cz == 1 { f[2] } else { 1.0 - f[2] });
            acc += w * self.tsdf[k];
        }
        Some(acc)
    }

    /// The TSDF value and weight of the voxel nearest a world point, if inside the volume.
    #[inline]
    fn nearest(&self, p_world_m: V3) -> Option<(f32, f32)> {
        let g = v3::scale(v3::sub(p_world_m, self.origin_world_m), 1.0 / self.voxel_m);
        let (x, y, z) = (g[0] + 0.5, g[1] + 0.5, g[2] + 0.5);
        if !(x >= 0.0 && y >= 0.0 && z >= 0.0) {
            return None;
        }
        let (x, y, z) = (x as usize, y as usize, z as usize);
        if x >= self.dims[0] || y >= self.dims[1] || z >= self.dims[2] {
            return None;
        }
        Some(self.voxel(x, y, z))
    }

    /// The outward normal (towards free space) at a world point, from the TSDF's gradient.
    fn normal(&self, p: V3) -> Option<V3> {
        let h = self.voxel_m;
        let mut g = [0f32; 3];
        for (a, ga) in g.iter_mut().enumerate() {
            let mut lo = p;
            let mut hi = p;
            lo[a] -= h;
            hi[a] += h;
            *ga = self.sample(hi)? - self.sample(lo)?;
        }
        let n = v3::norm(g);
        (n > 0.0).then(|| v3::scale(g, 1.0 / n))
    }

    /// Renders the model seen from `world_from_camera` through `camera`: per pixel, the first
    /// zero crossing (front to back) of the TSDF along its ray, and the normal there, in the
    /// world frame. Rays march in steps no longer than the distance the TSDF promises.
    pub fn raycast(
        &self,
        camera: &Pinhole,
        world_from_camera: &Isometry3<f64>,
        min_depth_m: f32,
        max_depth_m: f32,
    ) -> PointMap {
        let world = Rt::from_iso(world_from_camera);
        let eye = world.point([0.0; 3]);
        let lo = self.origin_world_m;
        let hi = self.voxel_world_m(
            (self.dims[0] - 1) as f32,
            (self.dims[1] - 1) as f32,
            (self.dims[2] - 1) as f32,
        );
        let (w, h) = (camera.width, camera.height);
        let trunc = self.truncation_m;
        let rows = crate::par_chunks(h, |rows| {
            let nan = [f32::NAN; 3];
            let mut points = vec![nan; rows.len() * w];
            let mut normals = vec![nan; rows.len() * w];
            for v in rows.clone() {
                for u in 0..w {
                    let ray_camera = camera.deproject(u, v, 1.0);
                    let dir = world.vector(v3::scale(ray_camera, 1.0 / v3::norm(ray_camera)));
                    // The ray's span inside the volume's box (slab test).
                    let (mut t0, mut t1) = (min_depth_m, max_depth_m * v3::norm(ray_camera));
                    for a in 0..3 {
                        if dir[a].abs() < 1e-9 {
                            if eye[a] < lo[a] || eye[a] > hi[a] {
                                t1 = -1.0;
                            }
                            continue;
                        }
                        let (ta, tb) = ((lo[a] - eye[a]) / dir[a], (hi[a] - eye[a]) / dir[a]);
                        t0 = t0.max(ta.min(tb));
                        t1 = t1.min(ta.max(tb));
                    }
                    if t0 >= t1 {
                        continue;
                    }
                    let mut t = t0;
                    let mut prev: Option<(f32, f32)> = None;
                    while t < t1 {
                        let p = v3::add(eye, v3::scale(dir, t));
                        // Far from any surface (the nearest voxel unobserved or truncated),
                        // the nearest voxel says enough: skip the trilinear sample.
                        match self.nearest(p) {
                            None => {
                                prev = None;
                                t += 0.5 * trunc;
                                continue;
                            }
                            Some((f, w)) if w <= 0.0 || f >= 0.999 => {
                                if w > 0.0 {
                                    prev = Some((t, f));
                                } else {
                                    prev = None;
                                }
                                t += if w > 0.0 { 0.8 * trunc } else { 0.5 * trunc };
                                continue;
                            }
                            Some(_) => {}
                        }
                        let value = self.sample(p);
                        if let Some(f) = value {
                            if let Some((tp, fp)) = prev {
                                if fp > 0.0 && f <= 0.0 {
                                    let ts = tp + (t - tp) * fp / (fp - f);
                                    let hit = v3::add(eye, v3::scale(dir, ts));
                                    if let Some(n) = self.normal(hit) {
                                        let i = (v - rows.start) * w + u;
                                        points[i] = hit;
                                        normals[i] = n;
                                    }
                                    break;
                                }
                                if fp < 0.0 && f > 0.0 {
                                    // Behind a surface, coming out of its back: seen from inside.
                                    break;
                                }
                            }
                            prev = Some((t, f));
                        } else {
                            prev = None;
                        }
                        let step = match value {
                            Some(f) if f > 0.0 => (0.8 * f * trunc).max(self.voxel_m * 0.5),
                            Some(_) => self.voxel_m * 0.5,
                            None => 0.5 * trunc,
                        };
                        t += step;
                    }
                }
            }
            (points, normals)
        });
        let mut points_m = Vec::with_capacity(w * h);
        let mut normals = Vec::with_capacity(w * h);
        for (p, n) in rows {
            points_m.extend(p);
            normals.extend(n);
        }
        PointMap {
            width: w,
            height: h,
            points_m,
            normals,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use boothcap_geometry::math::Vector3;

    fn camera() -> Pinhole {
        Pinhole {
            width: 80,
            height: 60,
            fx: 70.0,
            fy: 70.0,
            cx: 39.5,
            cy: 29.5,
        }
    }

    #[test]
    fn a_wall_integrates_to_its_distance_and_ray_casts_back() {
        let k = camera();
        // A wall at z = 1 m in front of the camera, with holes (no reading) in one corner.
        let mut d = vec![1.0f32; k.width * k.height];
        for v in 0..15 {
            for u in 0..20 {
                d[v * k.width + u] = 0.0;
            }
        }
        let depth = DepthFrame {
            width: k.width,
            height: k.height,
            depth_m: d,
        };
        let mut vol = TsdfVolume::new([-0.3, -0.3, 0.7], 0.01, [61, 61, 61], 0.04).expect("volume");
        let pose = Isometry3::identity();
        vol.integrate(&depth, &k, &pose);
        vol.integrate(&depth, &k, &pose);
        // In front of the wall by 2 cm: +0.5; behind by 2 cm: −0.5; past the truncation
        // behind it: unobserved.
        let at = |z: f32| vol.sample([0.005, 0.005, z]);
        assert!((at(0.98).expect("front") - 0.5).abs() < 1e-3);
        assert!((at(1.02).expect("behind") + 0.5).abs() < 1e-3);
        assert!(at(1.2).is_none());
        // Behind the holes nothing was seen: unobserved, not free space.
        assert!(vol.sample([-0.28, -0.28, 0.8]).is_none());
        // A camera moved sideways sees the wall at 1 m with normals towards it.
        let moved = Isometry3::new(Vector3::new(0.05, 0.0, 0.1), Vector3::zeros());
        let map = vol.raycast(&k, &moved, 0.2, 3.0);
        let i = 30 * k.width + 40;
        assert!(map.valid(i));
        assert!(
            (map.points_m[i][2] - 1.0).abs() < 1e-3,
            "{:?}",
            map.points_m[i]
        );
        assert!(v3::norm(v3::sub(map.normals[i], [0.0, 0.0, -1.0])) < 1e-3);
    }

    #[test]
    fn sizes_are_checked() {
        assert!(TsdfVolume::new([0.0; 3], 0.0, [10; 3], 0.01).is_err());
        assert!(TsdfVolume::new([0.0; 3], 0.01, [10; 3], -1.0).is_err());
        assert!(TsdfVolume::new([0.0; 3], 0.01, [100_000; 3], 0.04).is_err());
    }
}
