//! Depth frames in metres: masking of unreliable pixels (flying pixels at depth edges), the
//! edge-preserving bilateral filter, the half-resolution pyramid, and the vertex and normal maps
//! that tracking and fusion read.

use crate::camera::Pinhole;
use crate::v3::{self, V3};

/// A depth image in metres, row-major; 0 marks a pixel with no reading.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthFrame {
    pub width: usize,
    pub height: usize,
    pub depth_m: Vec<f32>,
}

impl DepthFrame {
    /// From a raw sensor image (`metres_per_unit` per count, 0 = no reading).
    pub fn from_raw(width: usize, height: usize, raw: &[u16], metres_per_unit: f32) -> Self {
        Self {
            width,
            height,
            depth_m: raw
                .iter()
                .map(|&d| f32::from(d) * metres_per_unit)
                .collect(),
        }
    }

    #[inline]
    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.depth_m[v * self.width + u]
    }

    /// The frame with readings outside `[min_m, max_m]` and at depth discontinuities removed: a
    /// pixel whose 4-neighbour differs by more than `jump_m` (or has no reading) straddles an
    /// edge, where a time-of-flight or structured-light sensor mixes foreground and background
    /// into flying pixels that belong to neither.
    pub fn masked(&self, min_m: f32, max_m: f32, jump_m: f32) -> Self {
        let (w, h) = (self.width, self.height);
        let mut out = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                let d = self.at(u, v);
                if !(d >= min_m && d <= max_m) {
                    continue;
                }
                let edge = [(0i64, -1i64), (0, 1), (-1, 0), (1, 0)]
                    .iter()
                    .any(|&(du, dv)| {
                        let (nu, nv) = (u as i64 + du, v as i64 + dv);
                        if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                            return false;
                        }
                        let n = self.at(nu as usize, nv as usize);
                        n <= 0.0 || (n - d).abs() > jump_m
                    });
                if !edge {
                    out[v * w + u] = d;
                }
            }
        }
        Self {
            width: w,
            height: h,
            depth_m: out,
        }
    }

    /// The bilateral filter of KinectFusion: each valid pixel becomes the average of the valid
    /// pixels within `radius_px`, weighted by a Gaussian of their image distance (`sigma_px`)
    /// and of their depth difference (`sigma_m`), so noise is smoothed and edges are kept.
    /// Pixels without a reading stay without one: nothing is filled in.
    pub fn bilateral(&self, radius_px: usize, sigma_px: f32, sigma_m: f32) -> Self {
        let (w, h) = (self.width, self.height);
        let r = radius_px as i64;
        let spatial: Vec<f32> = (-r..=r)
            .flat_map(|dv| (-r..=r).map(move |du| (du, dv)))
            .map(|(du, dv)| (-((du * du + dv * dv) as f32) / (2.0 * sigma_px * sigma_px)).exp())
            .collect();
        // The range kernel as a table over |Δdepth| in steps of σ/64 out to 4σ (beyond: 0),
        // so the inner loop has no exp.
        const STEPS_PER_SIGMA: f32 = 64.0;
        let range: Vec<f32> = (0..=(4.0 * STEPS_PER_SIGMA) as usize)
            .map(|k| {
                let x = k as f32 / STEPS_PER_SIGMA;
                (-0.5 * x * x).exp()
            })
            .collect();
        let to_step = STEPS_PER_SIGMA / sigma_m;
        let rows = crate::par_chunks(h, |rows| {
            let mut out = vec![0f32; rows.len() * w];
            for v in rows.clone() {
                for u in 0..w {
                    let d = self.at(u, v);
                    if d <= 0.0 {
                        continue;
                    }
                    let (mut sum, mut wsum) = (0f32, 0f32);
                    let mut k = 0;
                    for dv in -r..=r {
                        for du in -r..=r {
                            let (nu, nv) = (u as i64 + du, v as i64 + dv);
                            let s = spatial[k];
                            k += 1;
                            if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                                continue;
                            }
                            let n = self.at(nu as usize, nv as usize);
                            if n <= 0.0 {
                                continue;
                            }
                            let Some(&r) = range.get(((n - d).abs() * to_step) as usize) else {
                                continue;
                            };
                            let wt = s * r;
                            sum += wt * n;
                            wsum += wt;
                        }
                    }
                    out[(v - rows.start) * w + u] = sum / wsum;
                }
            }
            out
        });
        Self {
            width: w,
            height: h,
            depth_m: rows.concat(),
        }
    }

    /// The next pyramid level: each pixel the mean of the valid pixels of its 2×2 block within
    /// `jump_m` of the block's nearest, so a block across an edge takes the near side.
    pub fn half(&self, jump_m: f32) -> Self {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut out = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                let block = [
                    self.at(2 * u, 2 * v),
                    self.at(2 * u + 1, 2 * v),
                    self.at(2 * u, 2 * v + 1),
                    self.at(2 * u + 1, 2 * v + 1),
                ];
                let near = block
                    .iter()
                    .filter(|&&d| d > 0.0)
                    .fold(f32::INFINITY, |a, &b| a.min(b));
                if !near.is_finite() {
                    continue;
                }
                let (mut sum, mut n) = (0f32, 0f32);
                for &d in &block {
                    if d > 0.0 && d - near <= jump_m {
                        sum += d;
                        n += 1.0;
                    }
                }
                out[v * w + u] = sum / n;
            }
        }
        Self {
            width: w,
            height: h,
            depth_m: out,
        }
    }
}

/// Per-pixel points and unit normals in one frame (camera or world); a pixel without either
/// has `NaN` in its point's first coordinate.
#[derive(Clone, Debug)]
pub struct PointMap {
    pub width: usize,
    pub height: usize,
    pub points_m: Vec<V3>,
    pub normals: Vec<V3>,
}

impl PointMap {
    #[inline]
    pub fn valid(&self, i: usize) -> bool {
        !self.points_m[i][0].is_nan()
    }

    /// The camera-frame vertex map of `depth` with normals from the cross product of the
    /// neighbouring vertices (central differences), turned to face the camera; pixels at an
    /// edge (a neighbour missing or more than `jump_m` away in depth) get no normal and are
    /// left out.
    pub fn from_depth(depth: &DepthFrame, camera: &Pinhole, jump_m: f32) -> Self {
        let (w, h) = (depth.width, depth.height);
        let nan = [f32::NAN; 3];
        let mut points_m = vec![nan; w * h];
        let mut normals = vec![nan; w * h];
        for v in 1..h.saturating_sub(1) {
            for u in 1..w.saturating_sub(1) {
                let d = depth.at(u, v);
                if d <= 0.0 {
                    continue;
                }
                let (l, r, t, b) = (
                    depth.at(u - 1, v),
                    depth.at(u + 1, v),
                    depth.at(u, v - 1),
                    depth.at(u, v + 1),
                );
                if [l, r, t, b]
                    .iter()
                    .any(|&n| n <= 0.0 || (n - d).abs() > jump_m)
                {
                    continue;
                }
                let dx = v3::sub(camera.deproject(u + 1, v, r), camera.deproject(u - 1, v, l));
                let dy = v3::sub(camera.deproject(u, v + 1, b), camera.deproject(u, v - 1, t));
                let n = v3::cross(dy, dx);
                let len = v3::norm(n);
                if len <= 0.0 || !len.is_finite() {
                    continue;
                }
                let p = camera.deproject(u, v, d);
                let mut n = v3::scale(n, 1.0 / len);
                if v3::dot(n, p) > 0.0 {
                    n = v3::scale(n, -1.0);
                }
                points_m[v * w + u] = p;
                normals[v * w + u] = n;
            }
        }
        Self {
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

    fn camera(w: usize, h: usize) -> Pinhole {
        Pinhole {
            width: w,
            height: h,
            fx: 100.0,
            fy: 100.0,
            cx: (w as f64 - 1.0) / 2.0,
            cy: (h as f64 - 1.0) / 2.0,
        }
    }

    #[test]
    fn bilateral_smooths_noise_keeps_steps_and_fills_nothing() {
        let (w, h) = (40, 30);
        let mut d = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                // A step from 1.0 m to 1.2 m at u = 20, with ±2 mm checkerboard noise, and a hole.
                let base = if u < 20 { 1.0 } else { 1.2 };
                let noise = if (u + v) % 2 == 0 { 0.002 } else { -0.002 };
                d[v * w + u] = if (10..13).contains(&u) && (10..13).contains(&v) {
                    0.0
                } else {
                    base + noise
                };
            }
        }
        let f = DepthFrame {
            width: w,
            height: h,
            depth_m: d,
        }
        .bilateral(3, 2.0, 0.01);
        assert_eq!(f.at(11, 11), 0.0, "a hole stays a hole");
        assert!((f.at(5, 20) - 1.0).abs() < 0.0006, "{}", f.at(5, 20));
        assert!(
            (f.at(19, 20) - 1.0).abs() < 0.001,
            "the step is kept: {}",
            f.at(19, 20)
        );
        assert!((f.at(20, 20) - 1.2).abs() < 0.001, "{}", f.at(20, 20));
    }

    #[test]
    fn a_plane_gives_its_normal_and_edges_are_masked() {
        let (w, h) = (32, 24);
        let k = camera(w, h);
        // The plane z = 1 + 0.5·x (camera frame), sampled exactly: along each pixel's ray,
        // z = 1 / (1 − 0.5·(u − cx)/fx).
        let mut d = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                let a = (u as f64 - k.cx) / k.fx;
                d[v * w + u] = (1.0 / (1.0 - 0.5 * a)) as f32;
            }
        }
        d[5 * w + 5] = 3.0;
        let f = DepthFrame {
            width: w,
            height: h,
            depth_m: d,
        };
        let masked = f.masked(0.3, 5.0, 0.05);
        assert_eq!(masked.at(5, 5), 0.0, "a flying pixel is dropped");
        assert_eq!(masked.at(5, 4), 0.0, "and so are its neighbours");
        assert!(masked.at(10, 10) > 0.0);
        let map = PointMap::from_depth(&masked, &k, 0.05);
        let expected = {
            let n = [0.5f32, 0.0, -1.0];
            v3::scale(n, 1.0 / v3::norm(n))
        };
        let i = 12 * w + 16;
        assert!(map.valid(i));
        assert!(
            v3::norm(v3::sub(map.normals[i], expected)) < 1e-3,
            "{:?}",
            map.normals[i]
        );
        assert!(!map.valid(5 * w + 6), "no normal next to a dropped pixel");
        let half = masked.half(0.05);
        assert_eq!((half.width, half.height), (16, 12));
        assert!(half.at(8, 6) > 0.0);
    }
}
