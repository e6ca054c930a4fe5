//! Multi-marker tracking over frames: windowed search around the prediction with full-frame
//! fallback, blobs judged by their shape and their size at their depth, robust depth from the
//! blob, surface-to-centre correction and a noise-model sigma.

use boothcap_geometry::math::{Isometry3, Matrix3, Point3, Vector3};

use crate::camera::{Distortion, Intrinsics};
use crate::image::{DepthView, PixelSource, RgbView};
use crate::marker::{Blob, MarkerLut, MarkerSpec, Offer, detect_first, mask_view};

/// Bits of [`Observation::flags`] saying how much to trust an observation.
pub mod flags {
    /// Found by the windowed search around the prediction (not the full-frame fallback).
    pub const WINDOWED: u8 = 1;
    /// The blob touches the image border, so the ball may be cut off.
    pub const BORDER: u8 = 2;
    /// The blob is not round: partly hidden behind something, smeared, or not the ball.
    pub const PARTIAL: u8 = 4;
    /// No valid depth on the ball: only (u, v) are known.
    pub const NO_DEPTH: u8 = 8;
}

/// Blobs less round than this are flagged [`flags::PARTIAL`].
pub const PARTIAL_ROUNDNESS: f32 = 0.75;

/// Blobs less round than this are not a ball: a half-hidden ball (or one cut in half by the
/// image border) is about 0.5 round, a ball smeared over its own diameter by motion blur about
/// 0.5; the look-alikes in real Kinect frames (a lit edge, speckle on a teal bin) are 0.1–0.35.
pub const MIN_ROUNDNESS: f32 = 0.4;

/// A blob is the ball only if its size fits the ball's at its depth: the radius of the blob
/// over the radius a ball of the marker's size would have in the image at the measured distance
/// (`f·r / √(d² − r²)`) lies within these. Below: a speck, or a ball more than three quarters
/// hidden (its centroid is far off the ball's centre anyway); above: a larger thing of the ball's
/// colour (a blue part or rag in the booth). Blur smears a ball by at most its diameter at the
/// speeds and exposures of DESIGN.md (1 m/s, 33 ms), about 1.45 in this ratio. A blob cut by the
/// image border is held to the upper bound only.
pub const SIZE_RATIO_RANGE: (f64, f64) = (0.5, 1.7);

/// Nearest and farthest distance of a ball whose blob has no depth: its size must fit a ball
/// somewhere between (an RGB-D camera reads nothing nearer; farther the ball is a few pixels).
/// With nothing to measure it against, such a blob must also be a whole round disc
/// ([`PARTIAL_ROUNDNESS`]) of at least [`WHOLE_DISC_MIN_RATIO`] of the farthest ball's size: a
/// ball in range without a single depth pixel is rare (a glossy ball at a grazing angle, an
/// LED), a patch of look-alike colour on something out of the depth camera's range, or a speck
/// of a few pixels, is not. 5 m is past the range of a Kinect v1 (4 m) and v2 (4.5 m).
pub const DEPTHLESS_RANGE_M: (f64, f64) = (0.3, 5.0);

/// A whole disc's radius is at least this share of the ball's image radius: the threshold loses
/// the anti-aliased rim and the darker limb of a shaded ball, not more.
pub const WHOLE_DISC_MIN_RATIO: f64 = 0.7;

/// The radius in pixels of a ball of radius `radius_m` whose centre is `distance_m` from a camera
/// of focal length `f_px`.
pub fn ball_image_radius_px(f_px: f64, radius_m: f64, distance_m: f64) -> f64 {
    let d2 = (distance_m * distance_m - radius_m * radius_m).max(1e-12);
    f_px * radius_m / d2.sqrt()
}

/// Whether a blob with this observation can be the ball of radius `radius_m` (see
/// [`MIN_ROUNDNESS`], [`SIZE_RATIO_RANGE`], [`DEPTHLESS_RANGE_M`]); `distance_m` is the measured
/// centre's distance from the colour camera, `f_px` the colour camera's focal length.
fn plausible(obs: &Observation, distance_m: Option<f64>, f_px: f64, radius_m: f64) -> bool {
    if obs.roundness < MIN_ROUNDNESS {
        return false;
    }
    let cut = obs.flags & flags::BORDER != 0;
    let radius_px = (f64::from(obs.area_px) / std::f64::consts::PI).sqrt();
    let (lo, hi) = SIZE_RATIO_RANGE;
    match distance_m {
        Some(d) => {
            let ratio = radius_px / ball_image_radius_px(f_px, radius_m, d);
            ratio <= hi && (cut || ratio >= lo)
        }
        None => {
            let (near, far) = DEPTHLESS_RANGE_M;
            obs.roundness >= PARTIAL_ROUNDNESS
                && radius_px <= hi * ball_image_radius_px(f_px, radius_m, near)
                && (cut
                    || radius_px
                        >= WHOLE_DISC_MIN_RATIO * ball_image_radius_px(f_px, radius_m, far))
        }
    }
}

/// One marker found in one frame.
#[derive(Clone, Debug)]
pub struct Observation {
    /// Index into the tracker's specs.
    pub marker: usize,
    /// Sub-pixel centroid in colour pixels.
    pub u: f64,
    pub v: f64,
    pub area_px: u32,
    pub roundness: f32,
    /// Robust depth (z) of the ball's visible surface, metres.
    pub depth_m: Option<f64>,
    /// The ball's centre in the (depth) camera frame, metres.
    pub position_m: Option<Point3<f64>>,
    /// Per-axis standard deviation of `position_m` in the camera frame, from the noise model;
    /// zero when `position_m` is `None`.
    pub sigma_m: Vector3<f64>,
    /// Bits from [`flags`].
    pub flags: u8,
}

/// Where a marker was last seen, to predict where to look next.
#[derive(Clone, Copy, Debug)]
struct TrackState {
    u: f64,
    v: f64,
    du: f64,
    dv: f64,
    radius_px: f64,
}

/// A depth camera that is not registered to the colour camera (Kinect v2: 512×424 depth beside
/// a 1920×1080 colour camera, about 5 cm apart; DESIGN.md §4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthCamera {
    pub intrinsics: Intrinsics,
    /// Maps a point in the depth camera's frame to the colour camera's frame.
    pub color_from_depth: Isometry3<f64>,
}

impl DepthCamera {
    /// Kinect v2's depth camera with the design's default extrinsic: the depth camera 5.2 cm to
    /// the colour camera's left, so a depth-frame point is 5.2 cm further left in colour.
    pub fn kinect_v2() -> Self {
        Self {
            intrinsics: Intrinsics::kinect_v2_depth(),
            color_from_depth: Isometry3::translation(-0.052, 0.0, 0.0),
        }
    }
}

/// Tracks a set of markers through a stream of frames from one camera. By default its depth is
/// registered to colour (same viewpoint, same intrinsics up to resolution); with
/// [`Tracker::with_depth_camera`] depth comes from a camera of its own, and each blob's depth
/// pixels are found by mapping depth pixels into the colour image.
#[derive(Clone, Debug)]
pub struct Tracker {
    specs: Vec<MarkerSpec>,
    luts: Vec<MarkerLut>,
    intrinsics: Intrinsics,
    /// The colour camera's lens distortion (what its source reports).
    lens: Distortion,
    depth_camera: Option<DepthCamera>,
    states: Vec<Option<TrackState>>,
}

impl Tracker {
    pub fn new(specs: Vec<MarkerSpec>, intrinsics: Intrinsics) -> Self {
        let luts = specs.iter().map(MarkerLut::new).collect();
        let states = vec![None; specs.len()];
        Self {
            specs,
            luts,
            intrinsics,
            lens: Distortion::default(),
            depth_camera: None,
            states,
        }
    }

    /// The colour camera's lens distorts with `lens`: each ball centre is put on the
    /// undistorted ray of its centroid at the depth (z) measured along the distorted one: a
    /// depth camera measures z, and over a ball's few pixels the distortion is a shift, which
    /// moves the depth pixels with it (the distance along the distorted ray is not the
    /// distance: the distorted ray has another direction).
    pub fn with_distortion(mut self, lens: Distortion) -> Self {
        self.lens = lens;
        self
    }

    /// Depth frames come from `depth_camera`, not registered to colour; positions are then in
    /// the depth camera's frame.
    pub fn with_depth_camera(mut self, depth_camera: DepthCamera) -> Self {
        self.depth_camera = Some(depth_camera);
        self
    }

    pub fn specs(&self) -> &[MarkerSpec] {
        &self.specs
    }

    /// Replaces the specs; markers whose spec is unchanged at the same index keep their track.
    pub fn set_specs(&mut self, specs: Vec<MarkerSpec>) {
        let states = specs
            .iter()
            .enumerate()
            .map(|(i, s)| {
                if self.specs.get(i) == Some(s) {
                    self.states.get(i).copied().flatten()
                } else {
                    None
                }
            })
            .collect();
        self.luts = specs.iter().map(MarkerLut::new).collect();
        self.specs = specs;
        self.states = states;
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// Forgets every track, so the next frame searches the full image.
    pub fn reset(&mut self) {
        self.states.iter_mut().for_each(|s| *s = None);
    }

    /// Finds every marker in an RGB frame; see [`Tracker::track_view`].
    pub fn track(&mut self, color: RgbView, depth: Option<DepthView>) -> Vec<Observation> {
        self.track_view(color, depth)
    }

    /// Finds every marker in a frame of any colour layout. Returns the markers found, in spec
    /// order. A marker seen in the previous frame is searched for in a window around its
    /// constant-velocity prediction first, and in the full frame if that fails. A blob is taken
    /// for the marker only if it is round enough and of the ball's size at its depth
    /// ([`MIN_ROUNDNESS`], [`SIZE_RATIO_RANGE`]); the next best blob is tried otherwise.
    pub fn track_view<P: PixelSource>(
        &mut self,
        color: P,
        depth: Option<DepthView>,
    ) -> Vec<Observation> {
        let (cw, ch) = (color.width(), color.height());
        if cw == 0 || ch == 0 || !color.is_consistent() {
            return Vec::new();
        }
        let color_k = if (self.intrinsics.width, self.intrinsics.height) == (cw, ch) {
            self.intrinsics
        } else {
            self.intrinsics.scaled(cw, ch)
        };
        let depth = depth.filter(|d| d.is_consistent() && d.width > 0 && d.height > 0);
        let mut out = Vec::new();
        for (i, lut) in self.luts.iter().enumerate() {
            let state = self.states[i];
            let prediction = state.map(|s| (s.u + s.du, s.v + s.dv));
            let radius_m = self.specs[i].radius_m;
            // Measures a candidate blob and keeps it only if it can be the ball.
            let measure = |blob: &Blob| {
                let obs = match self.depth_camera {
                    None => observe(i, blob, &color_k, depth, radius_m, (cw, ch)),
                    Some(dc) => observe_unregistered(i, blob, &color_k, depth, &dc, radius_m),
                };
                let mut obs = obs;
                if !self.lens.is_none() {
                    obs.position_m = obs.position_m.map(|p| {
                        let ray_z1 = color_k.ray_z1_distorted(&self.lens, obs.u, obs.v);
                        match self.depth_camera {
                            None => Point3::from(ray_z1 * p.z),
                            Some(dc) => {
                                let z = (dc.color_from_depth * p).z;
                                dc.color_from_depth
                                    .inverse_transform_point(&Point3::from(ray_z1 * z))
                            }
                        }
                    });
                }
                let distance_m = obs.position_m.map(|p| match self.depth_camera {
                    None => p.coords.norm(),
                    Some(dc) => (dc.color_from_depth * p).coords.norm(),
                });
                plausible(&obs, distance_m, color_k.fx, radius_m).then_some(obs)
            };
            let mut windowed = None;
            if let (Some(s), Some((pu, pv))) = (state, prediction) {
                let speed = s.du.hypot(s.dv);
                let half = (3.0 * s.radius_px + 12.0 + 2.0 * speed).max(24.0);
                let win = clamp_window(pu - half, pv - half, pu + half, pv + half, cw, ch);
                if let Some(win) = win {
                    windowed = detect_first(color, lut, Some(win), prediction, |b| {
                        if cut_by_window(&b, win, cw, ch) {
                            // Part of it lies outside the window: the full-frame search
                            // measures it whole.
                            return Offer::Stop;
                        }
                        measure(&b).map_or(Offer::Next, |obs| Offer::Take((b, obs)))
                    });
                }
            }
            let found_in_window = windowed.is_some();
            let found = match windowed {
                Some(found) => Some(found),
                None => detect_first(color, lut, None, prediction, |b| {
                    measure(&b).map_or(Offer::Next, |obs| Offer::Take((b, obs)))
                }),
            };
            let Some((blob, mut obs)) = found else {
                self.states[i] = None;
                continue;
            };
            let radius_px = (f64::from(blob.area_px) / std::f64::consts::PI).sqrt();
            self.states[i] = Some(TrackState {
                u: blob.u,
                v: blob.v,
                du: state.map_or(0.0, |s| blob.u - s.u),
                dv: state.map_or(0.0, |s| blob.v - s.v),
                radius_px,
            });
            if found_in_window {
                obs.flags |= flags::WINDOWED;
            }
            out.push(obs);
        }
        out
    }

    /// The threshold mask of marker `marker` over the whole image, for previews; empty when the
    /// index is out of range.
    pub fn mask(&self, color: RgbView, marker: usize, out: &mut Vec<bool>) {
        match self.luts.get(marker) {
            Some(lut) => mask_view(color, lut, out),
            None => out.clear(),
        }
    }
}

fn clamp_window(
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
    w: u32,
    h: u32,
) -> Option<(u32, u32, u32, u32)> {
    let (wf, hf) = (f64::from(w - 1), f64::from(h - 1));
    if !(x1 >= 0.0 && y1 >= 0.0 && x0 <= wf && y0 <= hf) {
        return None;
    }
    Some((
        x0.clamp(0.0, wf).floor() as u32,
        y0.clamp(0.0, hf).floor() as u32,
        x1.clamp(0.0, wf).ceil() as u32,
        y1.clamp(0.0, hf).ceil() as u32,
    ))
}

/// Whether the blob reaches an edge of the search window that is not the image's own edge: then
/// part of it lies outside the window and the full-frame search must measure it.
fn cut_by_window(b: &Blob, win: (u32, u32, u32, u32), w: u32, h: u32) -> bool {
    (b.bbox.0 == win.0 && win.0 > 0)
        || (b.bbox.1 == win.1 && win.1 > 0)
        || (b.bbox.2 == win.2 && win.2 + 1 < w)
        || (b.bbox.3 == win.3 && win.3 + 1 < h)
}

/// The ball's depth measured from the depth pixels behind its blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BallDepth {
    /// Median z of the visible surface pixels used, metres.
    pub surface_z_m: f64,
    /// The ball's centre on the viewing ray through the centroid, metres, camera frame.
    pub centre_m: Point3<f64>,
    /// Depth pixels that contributed.
    pub pixels: usize,
}

/// Measures a ball of radius `radius_m` whose blob is centred at (u, v) with radius
/// `radius_px`, all in the depth image's pixels.
///
/// Only depth pixels within the central 75 % of the blob's radius are used, so edge and
/// "flying" pixels that mix ball and background are left out. Each pixel's surface point `P`
/// gives its own estimate of where the centre lies on the centroid's viewing ray `d` (the
/// point at distance `radius_m` from `P`: `t = P·d + sqrt(r² − |P − (P·d)d|²)`), which is exact
/// sphere geometry wherever on the ball the pixel is; the median of those estimates is the
/// centre. This removes the front-surface bias (about 0.9·r) without assuming where on the
/// ball the pixels sit.
pub fn sample_ball(
    depth: DepthView,
    intrinsics: &Intrinsics,
    u: f64,
    v: f64,
    radius_px: f64,
    radius_m: f64,
) -> Option<BallDepth> {
    if !depth.is_consistent() || depth.width == 0 || depth.height == 0 {
        return None;
    }
    let reach = (0.75 * radius_px).max(1.0);
    let ray = intrinsics.ray(u, v);
    let r = radius_m.max(0.0);
    let perp_max2 = (0.8 * r).powi(2);
    let win = clamp_window(
        u - reach,
        v - reach,
        u + reach,
        v + reach,
        depth.width,
        depth.height,
    )?;
    let mut z = Vec::new();
    let mut t = Vec::new();
    for y in win.1..=win.3 {
        for x in win.0..=win.2 {
            let (fx, fy) = (f64::from(x), f64::from(y));
            if (fx - u).powi(2) + (fy - v).powi(2) > reach * reach {
                continue;
            }
            let Some(z_m) = depth.depth_m(x, y) else {
                continue;
            };
            let p = intrinsics.deproject(fx, fy, z_m).coords;
            let along = p.dot(&ray);
            let perp2 = (p.norm_squared() - along * along).max(0.0);
            if perp2 > perp_max2 {
                continue;
            }
            z.push(z_m);
            t.push(along + (r * r - perp2).sqrt());
        }
    }
    let surface_z_m = median(&mut z)?;
    let t_m = median(&mut t)?;
    Some(BallDepth {
        surface_z_m,
        centre_m: Point3::from(ray * t_m),
        pixels: z.len(),
    })
}

/// [`sample_ball`] for a depth camera that is not registered to colour: measures the ball whose
/// blob is centred at colour pixel `(u, v)` with radius `radius_px`, returning its centre and
/// surface depth in the **colour** camera's frame.
///
/// The ball lies on the colour pixel's ray, which the depth camera sees as a segment of its
/// epipolar line (from 0.4 m to 5 m away). Depth pixels near that segment are deprojected, moved
/// into the colour frame and projected into the colour image; those landing within the central
/// 75 % of the blob see the ball, unless they lie behind it (background seen past the ball from
/// the depth camera's other viewpoint: more than a ball's diameter behind the nearest of them).
/// Each remaining point estimates the centre along the ray as in [`sample_ball`].
pub fn sample_ball_unregistered(
    depth: DepthView,
    depth_camera: &DepthCamera,
    color_k: &Intrinsics,
    (u, v): (f64, f64),
    radius_px: f64,
    radius_m: f64,
) -> Option<BallDepth> {
    if !depth.is_consistent() || depth.width == 0 || depth.height == 0 {
        return None;
    }
    let depth_k = if (
        depth_camera.intrinsics.width,
        depth_camera.intrinsics.height,
    ) == (depth.width, depth.height)
    {
        depth_camera.intrinsics
    } else {
        depth_camera.intrinsics.scaled(depth.width, depth.height)
    };
    let ray = color_k.ray(u, v);
    let depth_from_color = depth_camera.color_from_depth.inverse();
    let r = radius_m.max(0.0);
    let (near_m, far_m) = (0.4, 5.0);
    let ends: Option<Vec<(f64, f64)>> = [near_m, far_m]
        .iter()
        .map(|&z| {
            depth_k.project(&depth_from_color.transform_point(&Point3::from(ray * (z / ray.z))))
        })
        .collect();
    let ends = ends?;
    let reach_d = depth_k.fx * r / near_m + 2.0;
    let win = clamp_window(
        ends[0].0.min(ends[1].0) - reach_d,
        ends[0].1.min(ends[1].1) - reach_d,
        ends[0].0.max(ends[1].0) + reach_d,
        ends[0].1.max(ends[1].1) + reach_d,
        depth.width,
        depth.height,
    )?;
    let reach = (0.75 * radius_px).max(1.0);
    let perp_max2 = (0.8 * r).powi(2);
    // (distance along the ray, surface z in the colour frame, centre estimate along the ray)
    let mut hits: Vec<(f64, f64, f64)> = Vec::new();
    for y in win.1..=win.3 {
        for x in win.0..=win.2 {
            let Some(z_m) = depth.depth_m(x, y) else {
                continue;
            };
            let p_depth = depth_k.deproject(f64::from(x), f64::from(y), z_m);
            let p = depth_camera.color_from_depth.transform_point(&p_depth);
            let Some((uc, vc)) = color_k.project(&p) else {
                continue;
            };
            if (uc - u).powi(2) + (vc - v).powi(2) > reach * reach {
                continue;
            }
            let along = p.coords.dot(&ray);
            let perp2 = (p.coords.norm_squared() - along * along).max(0.0);
            if perp2 > perp_max2 {
                continue;
            }
            hits.push((along, p.z, along + (r * r - perp2).sqrt()));
        }
    }
    // The nearest tenth rather than the nearest one, so a stray flying pixel in front of the
    // ball does not cut the ball away.
    if hits.is_empty() {
        return None;
    }
    let mut along: Vec<f64> = hits.iter().map(|h| h.0).collect();
    let tenth = along.len() / 10;
    let nearest = *along.select_nth_unstable_by(tenth, f64::total_cmp).1;
    hits.retain(|h| h.0 <= nearest + 2.0 * r);
    let mut z: Vec<f64> = hits.iter().map(|h| h.1).collect();
    let mut t: Vec<f64> = hits.iter().map(|h| h.2).collect();
    let surface_z_m = median(&mut z)?;
    let t_m = median(&mut t)?;
    Some(BallDepth {
        surface_z_m,
        centre_m: Point3::from(ray * t_m),
        pixels: z.len(),
    })
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, &mut upper, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    if values.len() % 2 == 1 {
        Some(upper)
    } else {
        let lower = values[..mid]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        Some((lower + upper) / 2.0)
    }
}

/// Kinect v2 axial noise of one depth pixel at `z_m` (Fankhauser et al. 2015, frontal
/// incidence), metres.
pub fn axial_sigma_m(z_m: f64) -> f64 {
    (1.5 - 0.5 * z_m + 0.3 * z_m * z_m) * 1e-3
}

/// How much averaging `pixels` depth pixels reduces noise. Depth noise over a ball is mostly
/// shared by its pixels (the sensor's own spatial filtering and per-frame offsets), so the gain
/// grows only as n^0.09: 1.25 at 12 pixels (a ball at 4 m), 1.5 at 90 (1.5 m), 1.75 at 540
/// (0.6 m). Fitted to the spread of the measured centre on the simulator, whose noise follows
/// the seed's measurements; `sqrt(n)` would claim 2–5 times too small a σ.
fn averaging_gain(pixels: usize) -> f64 {
    (pixels.max(1) as f64).powf(0.09).clamp(1.0, 2.0)
}

fn observe(
    marker: usize,
    blob: &Blob,
    color_k: &Intrinsics,
    depth: Option<DepthView>,
    radius_m: f64,
    (cw, ch): (u32, u32),
) -> Observation {
    let radius_px = (f64::from(blob.area_px) / std::f64::consts::PI).sqrt();
    let measured = depth.and_then(|d| {
        // Registered depth may come at another resolution than colour; map pixel centres.
        let (sx, sy) = (
            f64::from(d.width) / f64::from(cw),
            f64::from(d.height) / f64::from(ch),
        );
        let depth_k = if (d.width, d.height) == (cw, ch) {
            *color_k
        } else {
            color_k.scaled(d.width, d.height)
        };
        let (ud, vd) = ((blob.u + 0.5) * sx - 0.5, (blob.v + 0.5) * sy - 0.5);
        sample_ball(d, &depth_k, ud, vd, radius_px * sx.min(sy), radius_m)
            .map(|m| (m, sigma_m(&m, blob, &depth_k)))
    });
    observation(marker, blob, measured)
}

/// [`observe`] for a depth camera of its own: the ball is measured in the colour camera's frame
/// (along the colour pixel's ray) and reported in the depth camera's.
fn observe_unregistered(
    marker: usize,
    blob: &Blob,
    color_k: &Intrinsics,
    depth: Option<DepthView>,
    depth_camera: &DepthCamera,
    radius_m: f64,
) -> Observation {
    let radius_px = (f64::from(blob.area_px) / std::f64::consts::PI).sqrt();
    let measured = depth.and_then(|d| {
        let m = sample_ball_unregistered(
            d,
            depth_camera,
            color_k,
            (blob.u, blob.v),
            radius_px,
            radius_m,
        )?;
        // The noise model in the colour frame, turned into the depth frame's axes.
        let sigma_color = sigma_m(&m, blob, color_k);
        let r = depth_camera
            .color_from_depth
            .rotation
            .inverse()
            .to_rotation_matrix();
        let cov = r.matrix()
            * Matrix3::from_diagonal(&sigma_color.component_mul(&sigma_color))
            * r.matrix().transpose();
        let centre_m = depth_camera
            .color_from_depth
            .inverse_transform_point(&m.centre_m);
        let sigma = Vector3::new(cov[(0, 0)], cov[(1, 1)], cov[(2, 2)]).map(f64::sqrt);
        Some((BallDepth { centre_m, ..m }, sigma))
    });
    observation(marker, blob, measured)
}

/// Per-axis sigma of a measured ball centre in the frame of the camera with intrinsics `k`,
/// from the noise model (axial from depth, lateral from the centroid's pixel error).
fn sigma_m(m: &BallDepth, blob: &Blob, k: &Intrinsics) -> Vector3<f64> {
    let c = m.centre_m;
    let sigma_axial = axial_sigma_m(m.surface_z_m) / averaging_gain(m.pixels);
    // Centroid noise of a blob shrinks with its size, but what is left (shading, the edge
    // against the background, partial cover) does not: 0.15 px is the systematic floor measured
    // on the simulator (0.2–0.3 mm at 1.5 m, 1 mm at 3–4 m). Claiming less makes two cameras'
    // honest disagreement look like outliers to the fuser.
    let sigma_px = (0.5 / f64::from(blob.area_px).sqrt()).clamp(0.15, 0.5);
    let lateral = |f: f64, coord: f64| {
        let from_pixels = sigma_px * c.z / f;
        let from_depth = coord / c.z * sigma_axial;
        from_pixels.hypot(from_depth)
    };
    Vector3::new(lateral(k.fx, c.x), lateral(k.fy, c.y), sigma_axial)
}

/// The observation of a blob, with its measured ball and sigma when depth was found.
fn observation(
    marker: usize,
    blob: &Blob,
    measured: Option<(BallDepth, Vector3<f64>)>,
) -> Observation {
    let mut flags = 0;
    if blob.touches_border {
        flags |= flags::BORDER;
    }
    if blob.roundness < PARTIAL_ROUNDNESS {
        flags |= flags::PARTIAL;
    }
    let (depth_m, position_m, sigma_m) = match measured {
        Some((m, sigma)) => (Some(m.surface_z_m), Some(m.centre_m), sigma),
        None => {
            flags |= flags::NO_DEPTH;
            (None, None, Vector3::zeros())
        }
    };
    Observation {
        marker,
        u: blob.u,
        v: blob.v,
        area_px: blob.area_px,
        roundness: blob.roundness,
        depth_m,
        position_m,
        sigma_m,
        flags,
    }
}
