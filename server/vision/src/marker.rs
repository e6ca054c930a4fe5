//! Marker specs and single-frame detection: HSV threshold through a per-spec lookup, connected
//! components on run-lengths, blob choice by area, roundness and distance to a prediction, and a
//! sub-pixel centroid from a soft colour membership at the blob's edge.

use std::fmt;
use std::str::FromStr;

use crate::VisionError;
use crate::hsv;
use crate::image::{PixelSource, RgbView};

/// One coloured marker ball: its HSV ranges (OpenCV convention) and physical radius.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MarkerSpec {
    pub name: String,
    /// Hue range (lo, hi), inclusive, 0–179; `lo > hi` wraps past 0 (red: `(170, 10)`).
    pub hue: (u8, u8),
    /// Saturation range (lo, hi), inclusive, 0–255.
    pub sat: (u8, u8),
    /// Value range (lo, hi), inclusive, 0–255.
    pub val: (u8, u8),
    /// Ball radius in metres, used to go from the visible surface to the ball's centre.
    pub radius_m: f64,
}

impl MarkerSpec {
    /// The radius used when a spec does not give one: the seed's 4 cm balls.
    pub const DEFAULT_RADIUS_M: f64 = 0.02;

    /// A spec with the default radius.
    pub fn new(name: impl Into<String>, hue: (u8, u8), sat: (u8, u8), val: (u8, u8)) -> Self {
        Self {
            name: name.into(),
            hue,
            sat,
            val,
            radius_m: Self::DEFAULT_RADIUS_M,
        }
    }

    /// Whether a hue (0–179) is inside the range, honouring wrap-around.
    pub fn hue_contains(&self, h: u8) -> bool {
        let (lo, hi) = self.hue;
        if lo <= hi {
            (lo..=hi).contains(&h)
        } else {
            h >= lo || h <= hi
        }
    }

    /// Whether an OpenCV HSV triple passes all three ranges.
    pub fn contains_hsv(&self, h: u8, s: u8, v: u8) -> bool {
        self.hue_contains(h)
            && (self.sat.0..=self.sat.1).contains(&s)
            && (self.val.0..=self.val.1).contains(&v)
    }
}

fn bad(field: &str, reason: impl Into<String>) -> VisionError {
    VisionError::BadSpec {
        field: field.to_string(),
        reason: reason.into(),
    }
}

fn parse_range(field: &str, text: &str, max: u8, wraps: bool) -> Result<(u8, u8), VisionError> {
    let (lo, hi) = text
        .split_once("..")
        .ok_or_else(|| bad(field, format!("expected `lo..hi`, got `{text}`")))?;
    let num = |t: &str| -> Result<u8, VisionError> {
        let t = t.trim();
        let n: u32 = t
            .parse()
            .map_err(|_| bad(field, format!("`{t}` is not a whole number in `{text}`")))?;
        u8::try_from(n)
            .ok()
            .filter(|&n| n <= max)
            .ok_or_else(|| bad(field, format!("{n} is out of range 0..={max}")))
    };
    let (lo, hi) = (num(lo)?, num(hi.strip_prefix('=').unwrap_or(hi))?);
    if lo > hi && !wraps {
        return Err(bad(
            field,
            format!("range {lo}..{hi} is empty (only hue ranges may wrap)"),
        ));
    }
    Ok((lo, hi))
}

impl FromStr for MarkerSpec {
    type Err = VisionError;

    /// Parses `name=blue,h=100..130,s=100..255,v=80..255[,radius_m=0.02]`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (mut name, mut hue, mut sat, mut val, mut radius_m) = (None, None, None, None, None);
        for part in s.split(',') {
            let part = part.trim();
            if part.is_empty() {
                continue;
            }
            let (key, value) = part
                .split_once('=')
                .ok_or_else(|| bad(part, "expected `key=value`"))?;
            let (key, value) = (key.trim(), value.trim());
            let duplicate = match key {
                "name" => {
                    if value.is_empty() {
                        return Err(bad(key, "must not be empty"));
                    }
                    name.replace(value.to_string()).is_some()
                }
                "h" => hue.replace(parse_range(key, value, 179, true)?).is_some(),
                "s" => sat.replace(parse_range(key, value, 255, false)?).is_some(),
                "v" => val.replace(parse_range(key, value, 255, false)?).is_some(),
                "radius_m" => {
                    let r: f64 = value
                        .parse()
                        .map_err(|_| bad(key, format!("`{value}` is not a number")))?;
                    if !(r.is_finite() && r > 0.0) {
                        return Err(bad(key, format!("must be a positive length, got {value}")));
                    }
                    radius_m.replace(r).is_some()
                }
                other => {
                    return Err(bad(
                        other,
                        "unknown field (expected name, h, s, v, radius_m)",
                    ));
                }
            };
            if duplicate {
                return Err(bad(key, "given twice"));
            }
        }
        let missing = |f: &str| bad(f, "missing (name, h, s and v are required)");
        Ok(Self {
            name: name.ok_or_else(|| missing("name"))?,
            hue: hue.ok_or_else(|| missing("h"))?,
            sat: sat.ok_or_else(|| missing("s"))?,
            val: val.ok_or_else(|| missing("v"))?,
            radius_m: radius_m.unwrap_or(Self::DEFAULT_RADIUS_M),
        })
    }
}

impl fmt::Display for MarkerSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "name={},h={}..{},s={}..{},v={}..{},radius_m={}",
            self.name,
            self.hue.0,
            self.hue.1,
            self.sat.0,
            self.sat.1,
            self.val.0,
            self.val.1,
            self.radius_m
        )
    }
}

/// A spec compiled for the inner loop: for each value V the allowed range of max−min (which
/// encodes both the V range and the S range, because S is monotonic in max−min for a fixed V),
/// and a hue table. The hue is only computed for pixels that pass the cheap first test.
#[derive(Clone, Debug)]
pub struct MarkerLut {
    /// `lo | span << 16` of the allowed max−min per V; `lo = 256` marks an empty range.
    diff_range: [u32; 256],
    hue_ok: [bool; 256],
}

impl MarkerLut {
    const EMPTY: u32 = 256;

    pub fn new(spec: &MarkerSpec) -> Self {
        let mut diff_range = [Self::EMPTY; 256];
        for (v, slot) in diff_range.iter_mut().enumerate() {
            let v = v as u8;
            if !(spec.val.0..=spec.val.1).contains(&v) {
                continue;
            }
            let ok = |d: u8| (spec.sat.0..=spec.sat.1).contains(&hsv::saturation(v, d));
            if let Some(lo) = (0..=v).find(|&d| ok(d)) {
                let hi = (lo..=v).rev().find(|&d| ok(d)).unwrap_or(lo);
                *slot = u32::from(lo) | (u32::from(hi - lo) << 16);
            }
        }
        let mut hue_ok = [false; 256];
        for (h, slot) in hue_ok.iter_mut().enumerate().take(180) {
            *slot = spec.hue_contains(h as u8);
        }
        Self { diff_range, hue_ok }
    }

    /// Whether an RGB pixel is inside the spec's HSV box; bit-exact with converting to HSV
    /// first and testing the ranges.
    #[inline(always)]
    pub fn contains(&self, r: u8, g: u8, b: u8) -> bool {
        let v = r.max(g).max(b);
        let d = v - r.min(g).min(b);
        let e = self.diff_range[v as usize];
        if u32::from(d).wrapping_sub(e & 0xffff) > (e >> 16) {
            return false;
        }
        self.hue_ok[hsv::hue(r, g, b, v, d) as usize]
    }
}

/// One connected blob of threshold pixels, the detection's answer for a marker.
#[derive(Clone, Debug, PartialEq)]
pub struct Blob {
    /// Sub-pixel centroid in pixels (origin at the top-left pixel's centre).
    pub u: f64,
    pub v: f64,
    /// Pixels that passed the threshold.
    pub area_px: u32,
    /// 1 for a filled disc, lower for elongated, ragged or partly hidden blobs (aspect ratio of
    /// the second moments times how much of the moment ellipse is filled).
    pub roundness: f32,
    /// Bounding box `(x0, y0, x1, y1)`, inclusive.
    pub bbox: (u32, u32, u32, u32),
    /// The blob reaches the image border, so part of the ball may be cut off.
    pub touches_border: bool,
}

/// Blobs smaller than this are noise, never markers.
pub const MIN_AREA_PX: u32 = 3;

/// Detects one marker in an RGB frame; see [`detect_view`].
pub fn detect(
    color: RgbView,
    spec: &MarkerSpec,
    window: Option<(u32, u32, u32, u32)>,
    prediction: Option<(f64, f64)>,
) -> Option<Blob> {
    detect_view(color, &MarkerLut::new(spec), window, prediction)
}

/// Detects one marker in any colour view: thresholds the whole frame or only `window`
/// (`x0, y0, x1, y1` inclusive, clamped to the image), labels connected blobs and returns the
/// best one (largest and roundest, and nearest `prediction` when there is one). Returns `None`
/// when no blob of at least [`MIN_AREA_PX`] pixels passes.
///
/// Without a window the search is coarse to fine (see [`COARSE_STEP`]): it finds every blob
/// that covers a pixel of the coarse grid, which includes every ball of at least
/// [`MIN_FULL_FRAME_RADIUS_PX`] pixels radius; when no pixel of the grid passes, the whole frame
/// is labelled densely, so a lone blob of any size down to [`MIN_AREA_PX`] is found too. A
/// window is always searched at full resolution.
pub fn detect_view<P: PixelSource>(
    color: P,
    lut: &MarkerLut,
    window: Option<(u32, u32, u32, u32)>,
    prediction: Option<(f64, f64)>,
) -> Option<Blob> {
    detect_first(color, lut, window, prediction, Offer::Take)
}

/// What a caller of [`detect_first`] answers to a candidate blob.
#[derive(Clone, Debug, PartialEq)]
pub enum Offer<T> {
    /// This one: the search ends with it.
    Take(T),
    /// Not this one; offer the next best.
    Next,
    /// None of them: the search ends with nothing.
    Stop,
}

/// Most candidate blobs [`detect_first`] measures and offers in one search.
pub const MAX_CANDIDATES: usize = 8;

/// Like [`detect_view`], but the candidates are offered to `accept` best first (at most
/// [`MAX_CANDIDATES`], each with its sub-pixel centroid measured), and the first it takes is the
/// answer: for callers that judge a blob by more than its colour (its size at its depth).
pub fn detect_first<P: PixelSource, T>(
    color: P,
    lut: &MarkerLut,
    window: Option<(u32, u32, u32, u32)>,
    prediction: Option<(f64, f64)>,
    mut accept: impl FnMut(Blob) -> Offer<T>,
) -> Option<T> {
    let comps = match window {
        Some(_) => components(color, lut, window)?,
        None => full_frame_components(color, lut)?,
    };
    let mut scored: Vec<(&Component, f64)> = comps
        .iter()
        .filter(|c| c.area >= u64::from(MIN_AREA_PX))
        .map(|c| (c, score(c, prediction)))
        .collect();
    scored.sort_by(|a, b| b.1.total_cmp(&a.1));
    for (c, _) in scored.into_iter().take(MAX_CANDIDATES) {
        match accept(finish_blob(color, lut, c)) {
            Offer::Take(t) => return Some(t),
            Offer::Next => {}
            Offer::Stop => return None,
        }
    }
    None
}

/// All blobs of at least [`MIN_AREA_PX`] pixels, best first (by the same score as
/// [`detect_view`]), for callers that track several balls of one colour.
pub fn detect_all<P: PixelSource>(
    color: P,
    lut: &MarkerLut,
    window: Option<(u32, u32, u32, u32)>,
) -> Vec<Blob> {
    let comps = match window {
        Some(_) => components(color, lut, window),
        None => full_frame_components(color, lut),
    };
    let Some(comps) = comps else {
        return Vec::new();
    };
    let mut scored: Vec<_> = comps
        .iter()
        .filter(|c| c.area >= u64::from(MIN_AREA_PX))
        .map(|c| (c, score(c, None)))
        .collect();
    scored.sort_by(|a, b| b.1.total_cmp(&a.1));
    scored
        .into_iter()
        .map(|(c, _)| finish_blob(color, lut, c))
        .collect()
}

/// Full-frame searches first test one pixel in every `COARSE_STEP` rows and columns (rows and
/// columns 1, 1 + step, ...), then label at full resolution only around the hits. A disc whose
/// fully covered pixels reach `r − √2/2` from its centre always holds a grid pixel once that
/// exceeds the grid's covering radius `step/√2`, so with a step of 3 no ball of 2.83 px radius or
/// more is missed, while the coarse pass reads a third of the frame's rows and tests a ninth of
/// its pixels.
pub const COARSE_STEP: u32 = 3;

/// The smallest ball radius (pixels) the full-frame search is guaranteed to find beside other
/// blobs of its colour; see [`COARSE_STEP`]. Alone in its colour, any blob of [`MIN_AREA_PX`] is
/// found (the dense fallback of [`detect_view`]).
pub const MIN_FULL_FRAME_RADIUS_PX: f64 = 3.0;

/// Above this many candidate windows, or when they cover more than half the frame, the coarse
/// pass has not narrowed anything down and one dense pass is cheaper.
const MAX_WINDOWS: usize = 256;

/// Inclusive pixel box `(x0, y0, x1, y1)`.
type Window = (u32, u32, u32, u32);

fn overlaps(a: Window, b: Window) -> bool {
    a.0 <= b.2.saturating_add(1)
        && b.0 <= a.2.saturating_add(1)
        && a.1 <= b.3.saturating_add(1)
        && b.1 <= a.3.saturating_add(1)
}

fn union(a: Window, b: Window) -> Window {
    (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3))
}

/// Merges boxes until no two overlap or touch.
fn merge_windows(windows: &mut Vec<Window>) {
    loop {
        let mut merged: Vec<Window> = Vec::with_capacity(windows.len());
        let mut changed = false;
        for &w in windows.iter() {
            match merged.iter_mut().find(|m| overlaps(**m, w)) {
                Some(m) => {
                    *m = union(*m, w);
                    changed = true;
                }
                None => merged.push(w),
            }
        }
        *windows = merged;
        if !changed {
            return;
        }
    }
}

/// Boxes around the coarse grid's threshold hits, each grown by one grid step so it holds the
/// blob's pixels between a hit and the neighbouring misses; `None` when the hits are too many
/// or too spread out for windows to pay off.
fn coarse_windows<P: PixelSource>(color: P, lut: &MarkerLut) -> Option<Vec<Window>> {
    let (w, h) = (color.width(), color.height());
    let step = COARSE_STEP;
    let bpp = P::BYTES_PER_PIXEL;
    let row_bytes = w as usize * bpp;
    let x_first = 1.min(w - 1);
    let mut windows: Vec<Window> = Vec::new();
    let mut y = 1.min(h - 1);
    while y < h {
        let row = &color.bytes()[y as usize * row_bytes..(y as usize + 1) * row_bytes];
        let row = &row[x_first as usize * bpp..];
        let (y0, y1) = (y.saturating_sub(step), (y + step).min(h - 1));
        // Runs of consecutive grid hits on this row become one box.
        let mut run: Option<(u32, u32)> = None;
        let mut x = x_first;
        for px in row.chunks(bpp * step as usize) {
            if lut.contains(px[P::R], px[P::G], px[P::B]) {
                run = Some(run.map_or((x, x), |(s, _)| (s, x)));
            } else if let Some((s, e)) = run.take() {
                windows.push((s.saturating_sub(step), y0, (e + step).min(w - 1), y1));
            }
            x += step;
        }
        if let Some((s, e)) = run {
            windows.push((s.saturating_sub(step), y0, (e + step).min(w - 1), y1));
        }
        if windows.len() > 4 * MAX_WINDOWS {
            return None;
        }
        y += step;
    }
    merge_windows(&mut windows);
    let area: u64 = windows
        .iter()
        .map(|b| u64::from(b.2 - b.0 + 1) * u64::from(b.3 - b.1 + 1))
        .sum();
    (windows.len() <= MAX_WINDOWS && 2 * area <= u64::from(w) * u64::from(h)).then_some(windows)
}

/// The components of the whole frame that cover a coarse grid pixel (see [`COARSE_STEP`]),
/// exactly as a dense labelling of the frame would measure them.
fn full_frame_components<P: PixelSource>(color: P, lut: &MarkerLut) -> Option<Vec<Component>> {
    if !color.is_consistent() || color.width() == 0 || color.height() == 0 {
        return None;
    }
    let (w, h) = (color.width(), color.height());
    let mut pending = match coarse_windows(color, lut) {
        // Nothing on the coarse grid: a blob too small to cover a grid pixel may still be there
        // (a far ball), and a dense pass is the only way to be sure it is not.
        Some(windows) if !windows.is_empty() => windows,
        // Too many hits to narrow anything down: one dense pass is cheaper.
        _ => return components(color, lut, None),
    };
    let mut out: Vec<Component> = Vec::new();
    while let Some(win) = pending.pop() {
        let comps = components(color, lut, Some(win))?;
        // A component that reaches a side of the window inside the image may go on beyond it:
        // grow that side (doubling, so this ends quickly) and label again.
        let (mut grow_l, mut grow_t, mut grow_r, mut grow_b) = (false, false, false, false);
        for c in &comps {
            grow_l |= c.bbox.0 == win.0 && win.0 > 0;
            grow_t |= c.bbox.1 == win.1 && win.1 > 0;
            grow_r |= c.bbox.2 == win.2 && win.2 + 1 < w;
            grow_b |= c.bbox.3 == win.3 && win.3 + 1 < h;
        }
        if grow_l || grow_t || grow_r || grow_b {
            let (bw, bh) = (win.2 - win.0 + 1, win.3 - win.1 + 1);
            let grown = (
                if grow_l {
                    win.0.saturating_sub(bw)
                } else {
                    win.0
                },
                if grow_t {
                    win.1.saturating_sub(bh)
                } else {
                    win.1
                },
                if grow_r {
                    (win.2 + bw).min(w - 1)
                } else {
                    win.2
                },
                if grow_b {
                    (win.3 + bh).min(h - 1)
                } else {
                    win.3
                },
            );
            pending.push(grown);
            continue;
        }
        // Grown windows may overlap others, so the same complete component can be found twice.
        for c in comps {
            if !out.iter().any(|o| o.bbox == c.bbox && o.area == c.area) {
                out.push(c);
            }
        }
    }
    Some(out)
}

/// Writes the threshold mask of the whole image (row-major, `true` = marker colour).
pub fn mask_view<P: PixelSource>(color: P, lut: &MarkerLut, out: &mut Vec<bool>) {
    out.clear();
    if !color.is_consistent() {
        return;
    }
    out.extend(
        color
            .bytes()
            .chunks_exact(P::BYTES_PER_PIXEL)
            .map(|px| lut.contains(px[P::R], px[P::G], px[P::B])),
    );
}

/// A horizontal run of threshold pixels, `x0..=x1` on row `y`.
#[derive(Clone, Copy)]
struct Run {
    y: u32,
    x0: u32,
    x1: u32,
}

/// Moments and extent of one connected component, accumulated from its runs.
#[derive(Clone, Copy, Debug)]
struct Component {
    area: u64,
    sx: u64,
    sy: u64,
    sxx: u64,
    syy: u64,
    sxy: u64,
    bbox: (u32, u32, u32, u32),
    image_size: (u32, u32),
}

impl Component {
    fn centroid(&self) -> (f64, f64) {
        let n = self.area as f64;
        (self.sx as f64 / n, self.sy as f64 / n)
    }

    fn radius_px(&self) -> f64 {
        (self.area as f64 / std::f64::consts::PI).sqrt()
    }

    fn roundness(&self) -> f32 {
        let n = self.area as f64;
        let (mx, my) = self.centroid();
        // Each pixel is a unit square with variance 1/12 per axis; adding it keeps one-pixel
        // and thin blobs from looking like degenerate lines.
        let cxx = self.sxx as f64 / n - mx * mx + 1.0 / 12.0;
        let cyy = self.syy as f64 / n - my * my + 1.0 / 12.0;
        let cxy = self.sxy as f64 / n - mx * my;
        let tr = cxx + cyy;
        let det = (cxx * cyy - cxy * cxy).max(1e-12);
        let disc = ((tr * tr / 4.0) - det).max(0.0).sqrt();
        let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(1e-12));
        let aspect = (l2 / l1).sqrt();
        // A solid ellipse with these moments has area 4π·sqrt(det); rings and ragged shapes
        // have larger moments for their area.
        let fill = (n / (4.0 * std::f64::consts::PI * det.sqrt())).min(1.0);
        let r = aspect * fill;
        if r.is_finite() { r as f32 } else { 0.0 }
    }

    fn touches_border(&self) -> bool {
        let (x0, y0, x1, y1) = self.bbox;
        let (w, h) = self.image_size;
        x0 == 0 || y0 == 0 || x1 + 1 >= w || y1 + 1 >= h
    }
}

fn score(c: &Component, prediction: Option<(f64, f64)>) -> f64 {
    let round = f64::from(c.roundness());
    let mut s = c.area as f64 * round * round;
    if let Some((pu, pv)) = prediction {
        let (u, v) = c.centroid();
        let d = ((u - pu).powi(2) + (v - pv).powi(2)).sqrt();
        // Within a couple of radii of the prediction a blob keeps nearly its full score; a
        // distractor ten radii away needs to be tens of times larger to win.
        let scale = 2.0 * c.radius_px() + 8.0;
        s /= 1.0 + (d / scale).powi(2);
    }
    s
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

/// Sum of k² for k in 0..=n.
fn sum_sq(n: u64) -> u64 {
    n * (n + 1) * (2 * n + 1) / 6
}

/// Thresholds the window into runs, joins 8-connected runs, and returns per-component moments.
/// `None` for an inconsistent view or an empty window.
fn components<P: PixelSource>(
    color: P,
    lut: &MarkerLut,
    window: Option<(u32, u32, u32, u32)>,
) -> Option<Vec<Component>> {
    if !color.is_consistent() || color.width() == 0 || color.height() == 0 {
        return None;
    }
    let (w, h) = (color.width(), color.height());
    let (mut x0, mut y0, mut x1, mut y1) = window.unwrap_or((0, 0, w - 1, h - 1));
    x1 = x1.min(w - 1);
    y1 = y1.min(h - 1);
    x0 = x0.min(x1);
    y0 = y0.min(y1);
    let bytes = color.bytes();
    let bpp = P::BYTES_PER_PIXEL;

    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    let mut prev_rows = 0..0;
    for y in y0..=y1 {
        let row_base = y as usize * w as usize;
        let row = &bytes[(row_base + x0 as usize) * bpp..(row_base + x1 as usize + 1) * bpp];
        let cur_start = runs.len();
        let mut start: Option<u32> = None;
        for (i, px) in row.chunks_exact(bpp).enumerate() {
            let hit = lut.contains(px[P::R], px[P::G], px[P::B]);
            match (hit, start) {
                (true, None) => start = Some(x0 + i as u32),
                (false, Some(s)) => {
                    runs.push(Run {
                        y,
                        x0: s,
                        x1: x0 + i as u32 - 1,
                    });
                    start = None;
                }
                _ => {}
            }
        }
        if let Some(s) = start {
            runs.push(Run { y, x0: s, x1 });
        }
        let cur = cur_start..runs.len();
        for k in cur.clone() {
            parent.push(k as u32);
        }
        // Join each run with the runs of the previous row it touches, diagonals included.
        let (mut i, mut j) = (prev_rows.start, cur.start);
        while i < prev_rows.end && j < cur.end {
            let (a, b) = (runs[i], runs[j]);
            if a.x1 + 1 < b.x0 {
                i += 1;
            } else if b.x1 + 1 < a.x0 {
                j += 1;
            } else {
                let (ra, rb) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                if ra != rb {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
                if a.x1 < b.x1 {
                    i += 1;
                } else {
                    j += 1;
                }
            }
        }
        prev_rows = cur;
    }

    let mut slot_of_root: Vec<u32> = vec![u32::MAX; runs.len()];
    let mut comps: Vec<Component> = Vec::new();
    for (k, run) in runs.iter().enumerate() {
        let root = find(&mut parent, k as u32) as usize;
        if slot_of_root[root] == u32::MAX {
            slot_of_root[root] = comps.len() as u32;
            comps.push(Component {
                area: 0,
                sx: 0,
                sy: 0,
                sxx: 0,
                syy: 0,
                sxy: 0,
                bbox: (run.x0, run.y, run.x1, run.y),
                image_size: (w, h),
            });
        }
        let c = &mut comps[slot_of_root[root] as usize];
        let (a, b, y) = (u64::from(run.x0), u64::from(run.x1), u64::from(run.y));
        let n = b - a + 1;
        let sx = (a + b) * n / 2;
        c.area += n;
        c.sx += sx;
        c.sy += y * n;
        c.sxx += sum_sq(b) - if a > 0 { sum_sq(a - 1) } else { 0 };
        c.syy += y * y * n;
        c.sxy += y * sx;
        c.bbox = (
            c.bbox.0.min(run.x0),
            c.bbox.1.min(run.y),
            c.bbox.2.max(run.x1),
            c.bbox.3.max(run.y),
        );
    }
    Some(comps)
}

fn finish_blob<P: PixelSource>(color: P, lut: &MarkerLut, c: &Component) -> Blob {
    let hard = c.centroid();
    let (u, v) = refine_centroid(color, lut, hard, c.radius_px()).unwrap_or(hard);
    Blob {
        u,
        v,
        area_px: u32::try_from(c.area).unwrap_or(u32::MAX),
        roundness: c.roundness(),
        bbox: c.bbox,
        touches_border: c.touches_border(),
    }
}

/// Sub-pixel centroid from a soft membership.
///
/// The hard mask's centroid moves in steps as edge pixels flip in or out; an anti-aliased
/// edge pixel instead carries a fraction of the marker's colour. Projecting a pixel's chroma
/// (its colour minus its grey level) onto the marker's mean chroma gives that fraction linearly
/// against neutral backgrounds, so edge pixels are weighted by it, interior pixels count fully,
/// and pixels further than 1.5 px outside the blob are ignored so background texture cannot pull
/// the centroid. A glossy ball's specular highlight adds white, which keeps a pixel's chroma
/// until the sensor clips: a clipped pixel (a channel at [`CLIPPED_LEVEL`] or above) inside the
/// blob's radius is the ball's highlight and counts fully, so the highlight's hole in the
/// threshold mask does not push the centroid away from the lit side. Returns `None` when the
/// marker's colour is too grey to project onto.
/// A channel this bright is clipped by the sensor (a specular highlight).
pub const CLIPPED_LEVEL: u8 = 250;

fn refine_centroid<P: PixelSource>(
    color: P,
    lut: &MarkerLut,
    hard: (f64, f64),
    radius_px: f64,
) -> Option<(f64, f64)> {
    let (w, h) = (color.width(), color.height());
    let r_core = radius_px - 1.2;
    let r_outer = radius_px + 1.5;
    let chroma = |r: u8, g: u8, b: u8| {
        let (r, g, b) = (f64::from(r), f64::from(g), f64::from(b));
        let m = (r + g + b) / 3.0;
        [r - m, g - m, b - m]
    };
    let region = |c: (f64, f64), reach: f64| {
        let x0 = (c.0 - reach).floor().max(0.0) as u32;
        let y0 = (c.1 - reach).floor().max(0.0) as u32;
        let x1 = ((c.0 + reach).ceil().max(0.0) as u32).min(w - 1);
        let y1 = ((c.1 + reach).ceil().max(0.0) as u32).min(h - 1);
        (x0, y0, x1, y1)
    };

    // The marker's own chroma, from threshold pixels well inside the blob.
    let r_mean = (radius_px - 1.5).max(radius_px * 0.5);
    let (x0, y0, x1, y1) = region(hard, r_mean);
    let mut sum = [0.0f64; 3];
    let mut n = 0u32;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d2 = (f64::from(x) - hard.0).powi(2) + (f64::from(y) - hard.1).powi(2);
            let (r, g, b) = color.rgb(x, y);
            if d2 <= r_mean * r_mean && lut.contains(r, g, b) {
                let c = chroma(r, g, b);
                sum = [sum[0] + c[0], sum[1] + c[1], sum[2] + c[2]];
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let m = [
        sum[0] / f64::from(n),
        sum[1] / f64::from(n),
        sum[2] / f64::from(n),
    ];
    let m_norm2 = m[0] * m[0] + m[1] * m[1] + m[2] * m[2];
    // Below about 10 grey levels of chroma the projection is mostly noise.
    if m_norm2 < 100.0 {
        return None;
    }

    let mut centre = hard;
    for _ in 0..2 {
        let (x0, y0, x1, y1) = region(centre, r_outer);
        let (mut sw, mut swx, mut swy) = (0.0, 0.0, 0.0);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (fx, fy) = (f64::from(x), f64::from(y));
                let d2 = (fx - centre.0).powi(2) + (fy - centre.1).powi(2);
                if d2 > r_outer * r_outer {
                    continue;
                }
                let (r, g, b) = color.rgb(x, y);
                let wgt = if r_core > 0.0 && d2 < r_core * r_core && lut.contains(r, g, b)
                    || d2 < radius_px * radius_px && r.max(g).max(b) >= CLIPPED_LEVEL
                {
                    1.0
                } else {
                    // The ball's chroma next to this edge pixel, just inside the edge on the
                    // same radius: shading darkens one side of the ball, and weighing that
                    // side's edge against the mean colour would pull the centroid towards the
                    // light.
                    let rho = d2.sqrt().max(1e-9);
                    let inner = (r_core - 0.5).max(radius_px * 0.5);
                    let (ix, iy) = (
                        (centre.0 + (fx - centre.0) / rho * inner).round(),
                        (centre.1 + (fy - centre.1) / rho * inner).round(),
                    );
                    let local = (ix >= 0.0 && iy >= 0.0 && ix < f64::from(w) && iy < f64::from(h))
                        .then(|| color.rgb(ix as u32, iy as u32))
                        .filter(|&(r, g, b)| lut.contains(r, g, b))
                        .map(|(r, g, b)| chroma(r, g, b))
                        .filter(|l| l[0] * l[0] + l[1] * l[1] + l[2] * l[2] >= 100.0)
                        .unwrap_or(m);
                    let l_norm2 = local[0] * local[0] + local[1] * local[1] + local[2] * local[2];
                    let c = chroma(r, g, b);
                    ((c[0] * local[0] + c[1] * local[1] + c[2] * local[2]) / l_norm2)
                        .clamp(0.0, 1.0)
                };
                sw += wgt;
                swx += wgt * fx;
                swy += wgt * fy;
            }
        }
        if sw.is_nan() || sw <= 0.0 {
            return None;
        }
        let next = (swx / sw, swy / sw);
        if !(next.0.is_finite() && next.1.is_finite()) {
            return None;
        }
        centre = next;
    }
    Some(centre)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lut_agrees_with_hsv_everywhere() {
        let specs = [
            MarkerSpec::new("blue", (100, 130), (100, 255), (80, 255)),
            MarkerSpec::new("red", (170, 10), (120, 255), (70, 255)),
            MarkerSpec::new("odd", (0, 179), (0, 30), (200, 220)),
        ];
        for spec in &specs {
            let lut = MarkerLut::new(spec);
            for r in (0..=255u8).step_by(3) {
                for g in (0..=255u8).step_by(5) {
                    for b in 0..=255u8 {
                        let (h, s, v) = hsv::rgb_to_hsv(r, g, b);
                        assert_eq!(
                            lut.contains(r, g, b),
                            spec.contains_hsv(h, s, v),
                            "{spec} at {r} {g} {b}"
                        );
                    }
                }
            }
        }
    }
}
