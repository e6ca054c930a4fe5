//! Depth maps to point clouds: deprojection (organised and unorganised), normals of organised
//! clouds, cropping to a box and voxel-grid downsampling.

use boothcap_geometry::math::{Point3, Vector3};

use crate::camera::Intrinsics;
use crate::image::{DepthView, PixelSource, RgbView};

/// One point of a cloud, in the depth camera's frame, with the colour seen there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudPoint {
    pub position_m: Point3<f32>,
    pub rgb: [u8; 3],
}

/// Per-column and per-row offsets `u − cx` and `v − cy` and the inverse focal lengths, so
/// deprojecting a pixel costs four multiplications, in single precision and in PCL's order
/// (`x = (u − cx) · z · (1/fx)`), which makes its clouds of Kinect frames bit for bit ours.
struct Rays {
    xs: Vec<f32>,
    ys: Vec<f32>,
    inv_fx: f32,
    inv_fy: f32,
}

impl Rays {
    fn new(depth: &DepthView, k: &Intrinsics) -> Self {
        let k = if (k.width, k.height) == (depth.width, depth.height) {
            *k
        } else {
            k.scaled(depth.width, depth.height)
        };
        Self {
            xs: (0..depth.width)
                .map(|u| (f64::from(u) - k.cx) as f32)
                .collect(),
            ys: (0..depth.height)
                .map(|v| (f64::from(v) - k.cy) as f32)
                .collect(),
            inv_fx: (1.0 / k.fx) as f32,
            inv_fy: (1.0 / k.fy) as f32,
        }
    }

    /// The point at column offset `xo`, row offset `yo` and depth `z`.
    #[inline(always)]
    fn point(&self, xo: f32, yo: f32, z: f32) -> (f32, f32, f32) {
        (xo * z * self.inv_fx, yo * z * self.inv_fy, z)
    }
}

/// The colour column sampled for each depth column (nearest below, as integer scaling gives).
fn color_columns(depth: &DepthView, color: Option<RgbView>) -> Vec<u32> {
    match color {
        Some(c) if c.width != depth.width => (0..depth.width)
            .map(|u| ((u64::from(u) * u64::from(c.width)) / u64::from(depth.width)) as u32)
            .collect(),
        _ => (0..depth.width).collect(),
    }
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
    let rays = Rays::new(&depth, intrinsics);
    let scale = depth.metres_per_unit;
    let w = depth.width as usize;
    let col_of = color_columns(&depth, color);
    let mut out = Vec::with_capacity(depth.data.len());
    if w == 0 {
        return out;
    }
    for (v, (row, &yf)) in depth.data.chunks_exact(w).zip(&rays.ys).enumerate() {
        let cv = color
            .map(|c| ((v as u64 * u64::from(c.height)) / u64::from(depth.height.max(1))) as u32);
        for (u, (&raw, &xf)) in row.iter().zip(&rays.xs).enumerate() {
            if raw == 0 {
                continue;
            }
            let z = f32::from(raw) * scale;
            let rgb = match (color, cv) {
                (Some(c), Some(cv)) => {
                    let (r, g, b) = c.rgb(col_of[u], cv);
                    [r, g, b]
                }
                _ => [0, 0, 0],
            };
            out.push(CloudPoint {
                position_m: {
                    let (x, y, z) = rays.point(xf, yf, z);
                    Point3::new(x, y, z)
                },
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
    let rays = Rays::new(&depth, intrinsics);
    let scale = depth.metres_per_unit;
    let nan = Point3::new(f32::NAN, f32::NAN, f32::NAN);
    let mut out = Vec::with_capacity(depth.data.len());
    for (row, &yf) in depth.data.chunks_exact(depth.width as usize).zip(&rays.ys) {
        out.extend(row.iter().zip(&rays.xs).map(|(&raw, &xf)| {
            if raw == 0 {
                nan
            } else {
                let (x, y, z) = rays.point(xf, yf, f32::from(raw) * scale);
                Point3::new(x, y, z)
            }
        }));
    }
    out
}

/// Unit surface normals of an organised cloud (row-major, `width` points a row, NaN where there
/// is no point, as [`deproject_organized`] gives), from central differences: the cross product
/// of the horizontal and vertical neighbours' differences, turned towards the camera. NaN where
/// a neighbour is missing, at the image border, or across a depth edge (neighbours more than
/// `max_jump` of the point's depth apart along z, e.g. 0.05 for 5 %), where a difference would
/// span two surfaces. One pass of a few operations a pixel: about as cheap as deprojection.
pub fn organized_normals(points: &[Point3<f32>], width: usize, max_jump: f32) -> Vec<Vector3<f32>> {
    let nan = Vector3::new(f32::NAN, f32::NAN, f32::NAN);
    let mut out = vec![nan; points.len()];
    if width < 3 || !points.len().is_multiple_of(width) {
        return out;
    }
    let height = points.len() / width;
    for v in 1..height.saturating_sub(1) {
        for u in 1..width - 1 {
            let i = v * width + u;
            let p = points[i];
            let (l, r, t, b) = (
                points[i - 1],
                points[i + 1],
                points[i - width],
                points[i + width],
            );
            let limit = max_jump * p.z;
            let close = |q: &Point3<f32>| (q.z - p.z).abs() <= limit;
            // NaN fails every comparison, so a missing point or neighbour is not close.
            if !(p.z > 0.0 && close(&l) && close(&r) && close(&t) && close(&b)) {
                continue;
            }
            let n = (r - l).cross(&(b - t));
            let len = n.norm();
            if len > 0.0 && len.is_finite() {
                // Seen from the camera at the origin, a surface faces it: n · p < 0.
                let n = n / len;
                out[i] = if n.dot(&p.coords) > 0.0 { -n } else { n };
            }
        }
    }
    out
}
/// Puts cloud points deprojected through a pinhole (the pixel's distorted normalised
/// coordinate times the depth) on the lens's undistorted rays at the same depth, so the cloud of
/// a distorted camera is straight (a floor flat). Done on the voxels' centroids: the distortion
/// varies little across a voxel (a 2 cm voxel at 2 m spans 0.01 in normalised coordinates).
pub fn undistort_points(points: &mut [CloudPoint], lens: &crate::camera::Distortion) {
    if lens.is_none() {
        return;
    }
    for p in points.iter_mut() {
        let q = &mut p.position_m;
        if !(q.z.is_finite() && q.z > 0.0) {
            continue;
        }
        let z = f64::from(q.z);
        let (x, y) = lens.undistort(f64::from(q.x) / z, f64::from(q.y) / z);
        q.x = (x * z) as f32;
        q.y = (y * z) as f32;
    }
}

/// Keeps the points inside the axis-aligned box `min..=max` (same frame as the points).
pub fn crop(points: &mut Vec<CloudPoint>, min: Point3<f32>, max: Point3<f32>) {
    points.retain(|p| {
        let q = &p.position_m;
        q.x >= min.x && q.x <= max.x && q.y >= min.y && q.y <= max.y && q.z >= min.z && q.z <= max.z
    });
}

/// Running sums of one voxel's points.
#[derive(Clone, Copy, Debug)]
struct Voxel {
    sum: [f64; 3],
    rgb: [u32; 3],
    n: u32,
}

impl Voxel {
    const EMPTY: Self = Self {
        sum: [0.0; 3],
        rgb: [0; 3],
        n: 0,
    };

    /// The mean position and rounded mean colour; a voxel always holds at least one point.
    fn centroid(&self) -> CloudPoint {
        let n = f64::from(self.n.max(1));
        let c = |s: u32| ((s + self.n / 2) / self.n.max(1)) as u8;
        CloudPoint {
            position_m: Point3::new(
                (self.sum[0] / n) as f32,
                (self.sum[1] / n) as f32,
                (self.sum[2] / n) as f32,
            ),
            rgb: [c(self.rgb[0]), c(self.rgb[1]), c(self.rgb[2])],
        }
    }
}

/// 21 bits per axis: ±2^20 voxels, ±21 km at 2 cm, far beyond any booth.
const CELL_BIAS: i32 = 1 << 20;
const CELL_LIMIT: u64 = (1 << 21) - 1;

/// `floor(a)` for `|a| < 2^22` without a float-to-int conversion instruction, so loops using it
/// vectorise: adding 1.5·2^23 rounds `a` to an integer held in the low mantissa bits, and one is
/// taken off when that rounded up. Other inputs give unspecified values (never a panic).
#[inline(always)]
fn floor_small(a: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    let t = a + MAGIC;
    (t.to_bits() as i32)
        .wrapping_sub(MAGIC.to_bits() as i32)
        .wrapping_sub(i32::from(t - MAGIC > a))
}

/// The biased voxel coordinate of one axis, `floor(c / voxel) + 2^20` clamped to 21 bits (NaN
/// to 0), in single precision like the points themselves.
#[inline(always)]
fn voxel_cell(c: f32, inv_voxel: f32) -> u64 {
    let a = c * inv_voxel;
    if a.abs() < CELL_BIAS as f32 {
        (floor_small(a) + CELL_BIAS) as u64
    } else if a > 0.0 {
        CELL_LIMIT
    } else {
        0
    }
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
            voxel: Voxel::EMPTY,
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
    let inv = 1.0 / voxel_m;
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
        let cell = |c: f32| voxel_cell(c, inv);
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
            voxels.push(Voxel::EMPTY);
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
    voxels.iter().map(Voxel::centroid).collect()
}

/// The cloud step of a capture node in one pass over the depth map: deproject, crop to a box and
/// voxel-downsample, with the same result as [`deproject`], [`crop`] and [`voxel_downsample`]
/// in a row (the same voxels, centroids, colours and order), several times faster.
///
/// Voxels are found through a dense index over the crop box's cells instead of a hash map; the
/// index is kept between frames and only its used cells are cleared, so a builder should live as
/// long as the camera. The index holds 4 bytes per cell of the box, rounded up to whole blocks
/// (a 4 m cube at 2 cm is 13 M cells, 52 MB of address space, of which only the pages near the
/// scene's surfaces are ever touched); boxes of more than [`CloudBuilder::MAX_CELLS`] cells take
/// the three-step path. Pixels are summed into their voxels without a branch on the data (see
/// [`CloudBuilder::build`]), so the voxel store holds a slot per pixel of the largest depth map
/// seen (40 bytes each, 8.7 MB for 512×424).
#[derive(Debug, Default)]
pub struct CloudBuilder {
    /// Per cell of the box: 1 + the voxel's slot, 0 for an empty cell. All zero between calls.
    index: Vec<u32>,
    /// Slot 0 collects the pixels without a point in the box; slots 1.. are the voxels in
    /// order of their first point. All empty between calls.
    voxels: Vec<Voxel>,
    /// The index entry of each slot, to clear exactly the used part of `index` afterwards.
    entries: Vec<u32>,
    /// One row's index entries, between the two passes over it.
    row_entries: Vec<u32>,
    row_x: Vec<f32>,
    row_y: Vec<f32>,
    row_z: Vec<f32>,
}

/// Where the cells of the crop box lie in the dense index: in blocks of 4×4×4 cells (256
/// bytes), so the cells a surface passes through share cache lines and pages instead of lying a
/// row or a plane apart. The blocks along x and z are rounded up to powers of two, so an entry
/// is found with shifts alone, which vectorise (SSE2 has no 32-bit multiply).
#[derive(Clone, Copy, Debug)]
struct BoxIndex {
    /// log2 of the blocks along x, and along x and z together.
    shift_x: u32,
    shift_xz: u32,
    /// The entry that pixels without a point in the box go to (one past the box's cells).
    outside: u32,
}

impl BoxIndex {
    /// The index entry of a cell, given relative to the box's first cell.
    #[inline(always)]
    fn entry(&self, ix: u32, iy: u32, iz: u32) -> u32 {
        let block = (iy >> 2) << self.shift_xz | (iz >> 2) << self.shift_x | (ix >> 2);
        (block << 6) | ((iy & 3) << 4) | ((iz & 3) << 2) | (ix & 3)
    }
}

impl CloudBuilder {
    /// The largest crop box, in cells, that gets a dense index (256 MB of address space, only
    /// touched where the scene has surfaces): the whole Kinect v2 frustum to 4.5 m at 2 cm.
    pub const MAX_CELLS: usize = 1 << 26;

    pub fn new() -> Self {
        Self::default()
    }

    /// Deprojects `depth` (with `color` registered to it, as in [`deproject`]), keeps the points
    /// inside `min..=max` and returns one point per occupied cube of side `voxel_m`.
    pub fn build(
        &mut self,
        depth: DepthView,
        color: Option<RgbView>,
        intrinsics: &Intrinsics,
        min: Point3<f32>,
        max: Point3<f32>,
        voxel_m: f32,
    ) -> Vec<CloudPoint> {
        let three_step = |depth, color| {
            let mut points = deproject(depth, color, intrinsics);
            crop(&mut points, min, max);
            voxel_downsample(&points, voxel_m)
        };
        if !depth.is_consistent() || depth.width == 0 {
            return Vec::new();
        }
        let box_ok = [min.x, min.y, min.z, max.x, max.y, max.z]
            .iter()
            .all(|c| c.is_finite())
            && min.x <= max.x
            && min.y <= max.y
            && min.z <= max.z;
        if !(voxel_m.is_finite() && voxel_m > 0.0 && box_ok) {
            return three_step(depth, color);
        }
        let inv = 1.0 / voxel_m;
        let cell = |c: f32| voxel_cell(c, inv);
        // The dense path computes cells without clamping, so the box must lie inside the
        // clamped cells' range, where both ways agree.
        let unclamped = |c: f32| (c * inv).abs() < CELL_BIAS as f32;
        if ![min.x, min.y, min.z, max.x, max.y, max.z]
            .into_iter()
            .all(unclamped)
        {
            return three_step(depth, color);
        }
        let base = [cell(min.x), cell(min.y), cell(min.z)];
        let base_rel = base.map(|b| b as i32 - CELL_BIAS);
        let blocks = |lo: u64, hi: u64| (hi - lo) / 4 + 1;
        let n = [
            blocks(base[0], cell(max.x)).next_power_of_two(),
            blocks(base[1], cell(max.y)),
            blocks(base[2], cell(max.z)).next_power_of_two(),
        ];
        let cells = n[0]
            .checked_mul(n[1])
            .and_then(|c| c.checked_mul(n[2]))
            .and_then(|c| c.checked_mul(64));
        let Some(cells) = cells.filter(|&c| c <= Self::MAX_CELLS as u64) else {
            return three_step(depth, color);
        };
        let at = BoxIndex {
            shift_x: n[0].trailing_zeros(),
            shift_xz: n[0].trailing_zeros() + n[2].trailing_zeros(),
            outside: cells as u32,
        };
        let outside = at.outside as usize;
        if self.index.len() <= outside {
            // Zeroed memory comes from the OS untouched, so a big index costs only the pages
            // the scene actually reaches.
            self.index = vec![0; outside + 1];
        }
        // Every pixel may start a voxel, plus the slot of the pixels outside the box.
        let slots = depth.data.len() + 1;
        if self.voxels.len() < slots {
            self.voxels.resize(slots, Voxel::EMPTY);
            self.entries.resize(slots, 0);
        }
        self.index[outside] = 1;
        self.entries[0] = at.outside;

        let color = color.filter(|c| c.is_consistent() && c.width > 0 && c.height > 0);
        let rays = Rays::new(&depth, intrinsics);
        let scale = depth.metres_per_unit;
        let w = depth.width as usize;
        let col_of = color_columns(&depth, color);
        self.row_x.resize(w, 0.0);
        self.row_y.resize(w, 0.0);
        self.row_z.resize(w, 0.0);
        self.row_entries.resize(w, at.outside);
        let mut used = 1;
        for (v, (row, &yf)) in depth.data.chunks_exact(w).zip(&rays.ys).enumerate() {
            // First the whole row without branches, which the compiler turns into vector code:
            // each pixel's point and its index entry, or the outside entry outside the box or
            // without a reading.
            let (px, py, pz) = (&mut self.row_x, &mut self.row_y, &mut self.row_z);
            for (((((x, y), z), entry), &raw), &xf) in px
                .iter_mut()
                .zip(py.iter_mut())
                .zip(pz.iter_mut())
                .zip(self.row_entries.iter_mut())
                .zip(row)
                .zip(&rays.xs)
            {
                let zm = f32::from(raw) * scale;
                (*x, *y, *z) = rays.point(xf, yf, zm);
                let inside = (raw != 0)
                    & (*x >= min.x)
                    & (*x <= max.x)
                    & (*y >= min.y)
                    & (*y <= max.y)
                    & (*z >= min.z)
                    & (*z <= max.z);
                // Inside the box every cell coordinate lies in base..base + n, because the
                // cell function is monotonic; outside it the entry is not used.
                let rel = |c: f32, base: i32| floor_small(c * inv).wrapping_sub(base) as u32;
                let e = at.entry(
                    rel(*x, base_rel[0]),
                    rel(*y, base_rel[1]),
                    rel(*z, base_rel[2]),
                );
                *entry = if inside { e } else { at.outside };
            }
            used = match color {
                Some(c) => {
                    let cv = ((v as u64 * u64::from(c.height)) / u64::from(depth.height)) as u32;
                    self.accumulate_row(used, |u| {
                        let (r, g, b) = c.rgb(col_of[u], cv);
                        [r, g, b]
                    })
                }
                None => self.accumulate_row(used, |_| [0; 3]),
            };
        }
        let cloud = self.voxels[1..used].iter().map(Voxel::centroid).collect();
        for (&e, voxel) in self.entries[..used].iter().zip(&mut self.voxels) {
            if let Some(entry) = self.index.get_mut(e as usize) {
                *entry = 0;
            }
            *voxel = Voxel::EMPTY;
        }
        cloud
    }

    /// Adds one row's points to their voxels, the first `used` slots being taken; returns the
    /// slots taken after it.
    ///
    /// Without a branch on the data: a pixel outside the box goes to slot 0, and a new voxel is
    /// taken by a conditional move rather than a jump. Slots change every two pixels or so on
    /// slanted surfaces and about one point in four starts a voxel, so branches there
    /// mispredict often, and measured slower.
    #[inline(always)]
    fn accumulate_row(&mut self, mut used: usize, rgb_of: impl Fn(usize) -> [u8; 3]) -> usize {
        let points = self.row_x.iter().zip(&self.row_y).zip(&self.row_z);
        for (u, (&e, ((&x, &y), &z))) in self.row_entries.iter().zip(points).enumerate() {
            let Some(entry) = self.index.get_mut(e as usize) else {
                continue;
            };
            let fresh = *entry == 0;
            let slot = if fresh { used } else { *entry as usize - 1 };
            *entry = slot as u32 + 1;
            used += usize::from(fresh);
            if let (Some(vx), Some(owner)) = (self.voxels.get_mut(slot), self.entries.get_mut(slot))
            {
                *owner = e;
                vx.sum[0] += f64::from(x);
                vx.sum[1] += f64::from(y);
                vx.sum[2] += f64::from(z);
                let rgb = rgb_of(u);
                vx.rgb[0] += u32::from(rgb[0]);
                vx.rgb[1] += u32::from(rgb[1]);
                vx.rgb[2] += u32::from(rgb[2]);
                vx.n += 1;
            }
        }
        used
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::DepthImage;

    #[test]
    fn a_distorted_cameras_plane_is_flat_once_undistorted() {
        // A plane 2 m away, tilted, seen through a Kinect-class lens: deprojected through a
        // pinhole it bends; on the undistorted rays it is the plane again.
        let lens = crate::camera::Distortion {
            k1: 0.09,
            k2: -0.27,
            p1: 0.0002,
            p2: -0.0002,
            k3: 0.09,
        };
        let (n, d) = (Vector3::new(0.0f64, -0.3, -1.0).normalize(), 2.0f64);
        let mut points = Vec::new();
        let mut truth = Vec::new();
        for i in 0..21 {
            for j in 0..21 {
                let (x, y) = (-0.6 + 0.06 * f64::from(i), -0.45 + 0.045 * f64::from(j));
                // The true point on the plane along the ray (x, y, 1).
                let t = -d / (n.x * x + n.y * y + n.z);
                let p = Point3::new(x * t, y * t, t);
                truth.push(p);
                let (xd, yd) = lens.distort(x, y);
                points.push(CloudPoint {
                    position_m: Point3::new((xd * t) as f32, (yd * t) as f32, t as f32),
                    rgb: [0; 3],
                });
            }
        }
        let off = |pts: &[CloudPoint]| {
            pts.iter()
                .map(|p| {
                    let q = p.position_m.cast::<f64>();
                    (n.dot(&q.coords) + d).abs()
                })
                .fold(0.0, f64::max)
        };
        assert!(
            off(&points) > 0.004,
            "the pinhole cloud bends: {}",
            off(&points)
        );
        undistort_points(&mut points, &lens);
        assert!(off(&points) < 1e-5, "flat again: {}", off(&points));
        for (p, t) in points.iter().zip(&truth) {
            assert!((p.position_m.cast::<f64>() - t).norm() < 1e-5);
        }
    }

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
    fn normals_of_a_tilted_plane_face_the_camera() {
        // The plane z = 2 + 0.5 x, seen by a 40×30 camera; a step (a second surface) on the
        // right and one missing pixel.
        let k = Intrinsics {
            width: 40,
            height: 30,
            fx: 40.0,
            fy: 40.0,
            cx: 19.5,
            cy: 14.5,
        };
        let mut depth = DepthImage::new(k.width, k.height, 0.001);
        for v in 0..k.height {
            for u in 0..k.width {
                let xf = (f64::from(u) - k.cx) / k.fx;
                let z = if u >= 30 { 3.0 } else { 2.0 / (1.0 - 0.5 * xf) };
                depth.data[(v * k.width + u) as usize] = (z * 1000.0).round() as u16;
            }
        }
        depth.data[(10 * k.width + 10) as usize] = 0;
        let cloud = deproject_organized(depth.view(), &k);
        let normals = organized_normals(&cloud, k.width as usize, 0.05);
        assert_eq!(normals.len(), cloud.len());
        let expected = Vector3::new(0.5f32, 0.0, -1.0).normalize();
        let at = |u: u32, v: u32| normals[(v * k.width + u) as usize];
        for (u, v) in [(5, 5), (20, 20), (25, 3)] {
            let n = at(u, v);
            assert!((n - expected).norm() < 0.02, "({u}, {v}): {n:?}");
        }
        // Missing point, its neighbours, the depth edge and the border have no normal.
        for (u, v) in [
            (10, 10),
            (11, 10),
            (10, 9),
            (29, 12),
            (30, 12),
            (0, 5),
            (5, 0),
        ] {
            assert!(at(u, v).x.is_nan(), "({u}, {v})");
        }
        // The second surface (z = 3, facing the camera) beyond the edge.
        assert!((at(35, 15) - Vector3::new(0.0, 0.0, -1.0)).norm() < 0.01);
        assert!(
            organized_normals(&cloud, 7, 0.05)
                .iter()
                .all(|n| n.x.is_nan())
        );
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
    fn one_pass_builder_equals_deproject_crop_downsample() {
        let k = Intrinsics::kinect_v2_depth().scaled(128, 106);
        let mut depth = DepthImage::new(k.width, k.height, 0.001);
        let mut state = 99u32;
        for d in depth.data.iter_mut() {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            // Holes, points in front of and behind the box, and a noisy surface inside it.
            *d = match state >> 28 {
                0 => 0,
                1 => 300,
                2 => 6000,
                _ => 1200 + (state >> 20) as u16 % 1500,
            };
        }
        let mut color = crate::image::ColorImage::new(256, 212);
        for (i, c) in color.data.iter_mut().enumerate() {
            *c = (i * 7 % 251) as u8;
        }
        let (min, max) = (Point3::new(-0.7, -0.5, 0.5), Point3::new(0.6, 0.5, 2.4));
        let mut builder = CloudBuilder::new();
        for (voxel_m, rgb) in [(0.02, None), (0.05, Some(color.view())), (0.0, None)] {
            let mut expected = deproject(depth.view(), rgb, &k);
            crop(&mut expected, min, max);
            let expected = voxel_downsample(&expected, voxel_m);
            // Twice, so the second run starts from the index the first one cleared.
            for _ in 0..2 {
                let got = builder.build(depth.view(), rgb, &k, min, max, voxel_m);
                assert_eq!(got, expected, "voxel {voxel_m}");
            }
        }
        assert!(builder.index.iter().all(|&e| e == 0));
        // A box too large for the dense index takes the three-step path with the same answer.
        let (far_min, far_max) = (Point3::new(-1e4, -1e4, 0.0), Point3::new(1e4, 1e4, 1e4));
        let mut expected = deproject(depth.view(), None, &k);
        crop(&mut expected, far_min, far_max);
        let expected = voxel_downsample(&expected, 0.02);
        let got = builder.build(depth.view(), None, &k, far_min, far_max, 0.02);
        assert_eq!(got, expected);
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
