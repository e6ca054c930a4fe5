//! Depth maps to point clouds: deprojection (organised and unorganised), cropping to a box and
//! voxel-grid downsampling.

use boothcap_geometry::math::Point3;

use crate::camera::Intrinsics;
use crate::image::{DepthView, PixelSource, RgbView};

/// One point of a cloud, in the depth camera's frame, with the colour seen there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudPoint {
    pub position_m: Point3<f32>,
    pub rgb: [u8; 3],
}

/// Per-column and per-row factors `(u − cx)/fx` and `(v − cy)/fy`, so deprojecting a pixel costs
/// two multiplications.
fn ray_factors(depth: &DepthView, k: &Intrinsics) -> (Vec<f64>, Vec<f64>) {
    let k = if (k.width, k.height) == (depth.width, depth.height) {
        *k
    } else {
        k.scaled(depth.width, depth.height)
    };
    let xs = (0..depth.width)
        .map(|u| (f64::from(u) - k.cx) / k.fx)
        .collect();
    let ys = (0..depth.height)
        .map(|v| (f64::from(v) - k.cy) / k.fy)
        .collect();
    (xs, ys)
}

/// Deprojects every valid depth pixel (unorganised cloud, row-major order), with the colour of
/// the same pixel when `color` is given (it must be registered to depth; a colour image of
/// another size is sampled at the corresponding position). `intrinsics` are the depth camera's;
/// if they were given for another resolution they are scaled to the depth map's.
pub fn deproject(
    depth: DepthView,
    color: Option<RgbView>,
    intrinsics: &Intrinsics,
) -> Vec<CloudPoint> {
    if !depth.is_consistent() {
        return Vec::new();
    }
    let color = color.filter(|c| c.is_consistent() && c.width > 0 && c.height > 0);
    let (xs, ys) = ray_factors(&depth, intrinsics);
    let scale = f64::from(depth.metres_per_unit);
    let w = depth.width as usize;
    let col_of: Vec<u32> = match color {
        Some(c) if c.width != depth.width => (0..depth.width)
            .map(|u| ((u64::from(u) * u64::from(c.width)) / u64::from(depth.width)) as u32)
            .collect(),
        _ => (0..depth.width).collect(),
    };
    let mut out = Vec::with_capacity(depth.data.len());
    if w == 0 {
        return out;
    }
    for (v, (row, &yf)) in depth.data.chunks_exact(w).zip(&ys).enumerate() {
        let cv = color
            .map(|c| ((v as u64 * u64::from(c.height)) / u64::from(depth.height.max(1))) as u32);
        for (u, (&raw, &xf)) in row.iter().zip(&xs).enumerate() {
            if raw == 0 {
                continue;
            }
            let z = f64::from(raw) * scale;
            let rgb = match (color, cv) {
                (Some(c), Some(cv)) => {
                    let (r, g, b) = c.rgb(col_of[u], cv);
                    [r, g, b]
                }
                _ => [0, 0, 0],
            };
            out.push(CloudPoint {
                position_m: Point3::new((xf * z) as f32, (yf * z) as f32, z as f32),
                rgb,
            });
        }
    }
    out
}

/// Deprojects every pixel into an organised cloud (row-major, `width × height` points), with
/// NaN coordinates where there is no reading, as PCL's organised clouds do.
pub fn deproject_organized(depth: DepthView, intrinsics: &Intrinsics) -> Vec<Point3<f32>> {
    if !depth.is_consistent() || depth.width == 0 {
        return Vec::new();
    }
    let (xs, ys) = ray_factors(&depth, intrinsics);
    let scale = f64::from(depth.metres_per_unit);
    let nan = Point3::new(f32::NAN, f32::NAN, f32::NAN);
    let mut out = Vec::with_capacity(depth.data.len());
    for (row, &yf) in depth.data.chunks_exact(depth.width as usize).zip(&ys) {
        out.extend(row.iter().zip(&xs).map(|(&raw, &xf)| {
            if raw == 0 {
                nan
            } else {
                let z = f64::from(raw) * scale;
                Point3::new((xf * z) as f32, (yf * z) as f32, z as f32)
            }
        }));
    }
    out
}

/// Keeps the points inside the axis-aligned box `min..=max` (same frame as the points).
pub fn crop(points: &mut Vec<CloudPoint>, min: Point3<f32>, max: Point3<f32>) {
    points.retain(|p| {
        let q = &p.position_m;
        q.x >= min.x && q.x <= max.x && q.y >= min.y && q.y <= max.y && q.z >= min.z && q.z <= max.z
    });
}

/// Running sums of one voxel's points.
#[derive(Clone, Copy)]
struct Voxel {
    sum: [f64; 3],
    rgb: [u32; 3],
    n: u32,
}

/// Consecutive points that fall into the same voxel.
struct Run {
    slot: u32,
    voxel: Voxel,
}

impl Run {
    fn new(slot: u32) -> Self {
        Self {
            slot,
            voxel: Voxel {
                sum: [0.0; 3],
                rgb: [0; 3],
                n: 0,
            },
        }
    }

    #[inline(always)]
    fn add(&mut self, p: &CloudPoint) {
        let v = &mut self.voxel;
        let q = p.position_m;
        v.sum[0] += f64::from(q.x);
        v.sum[1] += f64::from(q.y);
        v.sum[2] += f64::from(q.z);
        v.rgb[0] += u32::from(p.rgb[0]);
        v.rgb[1] += u32::from(p.rgb[1]);
        v.rgb[2] += u32::from(p.rgb[2]);
        v.n += 1;
    }

    #[inline(always)]
    fn flush(&self, voxels: &mut [Voxel]) {
        if let Some(v) = voxels.get_mut(self.slot as usize) {
            let r = &self.voxel;
            for k in 0..3 {
                v.sum[k] += r.sum[k];
                v.rgb[k] += r.rgb[k];
            }
            v.n += r.n;
        }
    }
}

/// Open-addressing map from packed voxel keys to voxel slots: the general-purpose hash maps
/// cost several times more per point than the whole deprojection. Key and slot share one entry
/// so a lookup touches one cache line.
struct VoxelMap {
    entries: Vec<(u64, u32)>,
    mask: usize,
    shift: u32,
    len: usize,
}

impl VoxelMap {
    const EMPTY: u64 = u64::MAX;

    fn with_capacity(n: usize) -> Self {
        let cap = (n * 2).next_power_of_two().max(1024);
        Self {
            entries: vec![(Self::EMPTY, 0); cap],
            mask: cap - 1,
            shift: 64 - cap.trailing_zeros(),
            len: 0,
        }
    }

    /// Fibonacci hashing: the top bits of the product mix every bit of the key.
    #[inline]
    fn hash(&self, key: u64) -> usize {
        (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> self.shift) as usize
    }

    /// The slot for `key`, inserting `next` when it is new.
    #[inline]
    fn get_or_insert(&mut self, key: u64, next: u32) -> (u32, bool) {
        if (self.len + 1) * 2 > self.entries.len() {
            self.grow();
        }
        let mut i = self.hash(key);
        loop {
            let (k, slot) = self.entries[i];
            if k == key {
                return (slot, false);
            }
            if k == Self::EMPTY {
                self.entries[i] = (key, next);
                self.len += 1;
                return (next, true);
            }
            i = (i + 1) & self.mask;
        }
    }

    fn grow(&mut self) {
        let cap = self.entries.len() * 2;
        let old = std::mem::replace(&mut self.entries, vec![(Self::EMPTY, 0); cap]);
        self.mask = cap - 1;
        self.shift = 64 - cap.trailing_zeros();
        for (k, s) in old {
            if k != Self::EMPTY {
                let mut i = self.hash(k);
                while self.entries[i].0 != Self::EMPTY {
                    i = (i + 1) & self.mask;
                }
                self.entries[i] = (k, s);
            }
        }
    }
}

/// Replaces the points in each cube of side `voxel_m` by their centroid with their mean colour,
/// in order of each voxel's first point. Non-finite points are dropped; a voxel size that is not
/// positive and finite returns the finite points unchanged.
pub fn voxel_downsample(points: &[CloudPoint], voxel_m: f32) -> Vec<CloudPoint> {
    let finite = |p: &CloudPoint| {
        p.position_m.x.is_finite() && p.position_m.y.is_finite() && p.position_m.z.is_finite()
    };
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return points.iter().copied().filter(finite).collect();
    }
    let inv = 1.0 / f64::from(voxel_m);
    // 21 bits per axis: ±2^20 voxels, ±21 km at 2 cm, far beyond any booth.
    const BIAS: f64 = (1u64 << 20) as f64;
    const LIMIT: f64 = ((1u64 << 21) - 1) as f64;
    // Voxels are grouped in blocks of 4×4×4, found through a hash map by block key; a scan's
    // consecutive points mostly stay inside one block, so the (cache-missing) hash lookup is
    // paid about once per block visit instead of once per voxel.
    const NO_VOXEL: u32 = u32::MAX;
    let mut map = VoxelMap::with_capacity(points.len() / 64);
    let mut blocks: Vec<[u32; 64]> = Vec::new();
    let mut voxels: Vec<Voxel> = Vec::with_capacity(points.len() / 4);
    let mut last_block = (u64::MAX, 0u32);
    let mut run = Run::new(NO_VOXEL);
    for p in points.iter().filter(|p| finite(p)) {
        let q = p.position_m;
        // After the bias the value is positive, so truncation is floor (and cheaper than it).
        let cell = |c: f32| (f64::from(c) * inv + BIAS).clamp(0.0, LIMIT) as u64;
        let (cx, cy, cz) = (cell(q.x), cell(q.y), cell(q.z));
        let block_key = (cx >> 2) | ((cy >> 2) << 21) | ((cz >> 2) << 42);
        let block = if block_key == last_block.0 {
            last_block.1
        } else {
            let (b, new) = map.get_or_insert(block_key, blocks.len() as u32);
            if new {
                blocks.push([NO_VOXEL; 64]);
            }
            last_block = (block_key, b);
            b
        };
        let local = ((cx & 3) | ((cy & 3) << 2) | ((cz & 3) << 4)) as usize;
        let entry = &mut blocks[block as usize][local];
        if *entry == NO_VOXEL {
            *entry = voxels.len() as u32;
            voxels.push(Voxel {
                sum: [0.0; 3],
                rgb: [0; 3],
                n: 0,
            });
        }
        let slot = *entry;
        // Points arrive in runs within one voxel; summing a run in registers and adding it once
        // avoids a load-add-store chain through memory per point.
        if slot != run.slot {
            run.flush(&mut voxels);
            run = Run::new(slot);
        }
        run.add(p);
    }
    run.flush(&mut voxels);
    voxels
        .iter()
        .map(|v| {
            let n = f64::from(v.n);
            let c = |s: u32| ((s + v.n / 2) / v.n) as u8;
            CloudPoint {
                position_m: Point3::new(
                    (v.sum[0] / n) as f32,
                    (v.sum[1] / n) as f32,
                    (v.sum[2] / n) as f32,
                ),
                rgb: [c(v.rgb[0]), c(v.rgb[1]), c(v.rgb[2])],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::DepthImage;

    fn pt(x: f32, y: f32, z: f32, rgb: [u8; 3]) -> CloudPoint {
        CloudPoint {
            position_m: Point3::new(x, y, z),
            rgb,
        }
    }

    #[test]
    fn deprojects_valid_pixels_only() {
        let mut depth = DepthImage::new(4, 3, 0.001);
        depth.data[5] = 2000; // (u 1, v 1)
        let k = Intrinsics {
            width: 4,
            height: 3,
            fx: 2.0,
            fy: 2.0,
            cx: 1.5,
            cy: 1.0,
        };
        let cloud = deproject(depth.view(), None, &k);
        assert_eq!(cloud.len(), 1);
        assert_eq!(cloud[0].position_m, Point3::new(-0.5, 0.0, 2.0));
        let organised = deproject_organized(depth.view(), &k);
        assert_eq!(organised.len(), 12);
        assert_eq!(organised.iter().filter(|p| p.z.is_finite()).count(), 1);
        assert_eq!(organised[5], cloud[0].position_m);
    }

    #[test]
    fn crop_keeps_the_box() {
        let mut pts = vec![pt(0.0, 0.0, 1.0, [0; 3]), pt(0.0, 0.0, 3.0, [0; 3])];
        crop(
            &mut pts,
            Point3::new(-1.0, -1.0, 0.5),
            Point3::new(1.0, 1.0, 2.0),
        );
        assert_eq!(pts.len(), 1);
        assert_eq!(pts[0].position_m.z, 1.0);
    }

    #[test]
    fn voxels_average_position_and_colour() {
        let pts = vec![
            pt(0.001, 0.001, 0.001, [10, 0, 0]),
            pt(0.009, 0.009, 0.009, [20, 0, 0]),
            pt(0.011, 0.0, 0.0, [0, 0, 255]),
            pt(-0.001, 0.0, 0.0, [0, 255, 0]),
            pt(f32::NAN, 0.0, 0.0, [0, 0, 0]),
        ];
        let down = voxel_downsample(&pts, 0.01);
        assert_eq!(down.len(), 3);
        assert!((down[0].position_m.x - 0.005).abs() < 1e-7);
        assert_eq!(down[0].rgb, [15, 0, 0]);
        assert_eq!(down[1].rgb, [0, 0, 255]);
        assert_eq!(down[2].rgb, [0, 255, 0]);
        assert_eq!(voxel_downsample(&pts, 0.0).len(), 4);
    }

    #[test]
    fn voxel_map_grows_past_its_first_capacity() {
        let pts: Vec<CloudPoint> = (0..5000)
            .map(|i| pt(i as f32 * 0.1, 0.0, 1.0, [1, 2, 3]))
            .collect();
        let down = voxel_downsample(&pts, 0.05);
        assert_eq!(down.len(), 5000);
        assert!(
            down.iter()
                .zip(&pts)
                .all(|(a, b)| (a.position_m - b.position_m).norm() < 1e-6)
        );
    }
}
