//! Path processing of a recorded marker or tool path: outlier removal, gap bridging, smoothing,
//! simplification, resampling, derivatives and stroke segmentation.
//!
//! The seed thesis (002, §3.2.5) processed its log in this order: remove outliers by their jump,
//! bridge short gaps by spreading points evenly between the valid ends, then a moving average.
//! [`process`] keeps that order and adds the steps a robot program needs (trim, resample,
//! simplify). Every step is a pure function of a time-ordered slice of [`PathPoint`]s.

use std::ops::Range;
use std::str::FromStr;

use nalgebra::{DMatrix, DVector};

use crate::math::{Point3, UnitQuaternion, Vector3};

/// One sample of a path in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PathPoint {
    /// Time, ns (any epoch; only differences matter here).
    pub t_ns: i64,
    pub position_m: Point3<f64>,
    pub orientation: Option<UnitQuaternion<f64>>,
    /// True when the point was made by bridging a gap or resampling across missing data.
    pub bridged: bool,
    /// True on the first point after a gap that was too long to bridge: the path breaks here.
    pub gap_before: bool,
}

impl PathPoint {
    pub fn new(t_ns: i64, position_m: Point3<f64>) -> Self {
        Self {
            t_ns,
            position_m,
            orientation: None,
            bridged: false,
            gap_before: false,
        }
    }
}

fn secs(dt_ns: i64) -> f64 {
    dt_ns as f64 * 1e-9
}

/// Index ranges of the pieces of a path between marked gaps.
pub fn pieces(points: &[PathPoint]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, p) in points.iter().enumerate().skip(1) {
        if p.gap_before {
            out.push(start..i);
            start = i;
        }
    }
    if start < points.len() {
        out.push(start..points.len());
    }
    out
}

/// The seed's jump test: keeps a point only when its distance to the previous kept point is at
/// most `min_jump_m + max_speed_mps · Δt`.
///
/// Δt runs from the previous kept point, so the threshold grows while points are rejected and a
/// path that really moved on is picked up again instead of being dropped to its end.
pub fn remove_jumps(points: &[PathPoint], max_speed_mps: f64, min_jump_m: f64) -> Vec<PathPoint> {
    let mut out: Vec<PathPoint> = Vec::with_capacity(points.len());
    for p in points {
        let keep = match out.last() {
            None => true,
            Some(last) => {
                let limit = min_jump_m + max_speed_mps * secs(p.t_ns - last.t_ns).abs();
                (p.position_m - last.position_m).norm() <= limit
            }
        };
        if keep {
            out.push(p.clone());
        }
    }
    out
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// A robust outlier test (Hampel filter): a point is dropped when, on any axis, it lies more than
/// `n_sigmas` robust standard deviations (1.4826 · MAD) from the median of the `2·half_window + 1`
/// points around it. `min_dev_m` is a floor on the allowed deviation, so a path at rest (MAD 0)
/// does not lose its sensor noise.
pub fn remove_hampel(
    points: &[PathPoint],
    half_window: usize,
    n_sigmas: f64,
    min_dev_m: f64,
) -> Vec<PathPoint> {
    let n = points.len();
    let mut window = Vec::with_capacity(2 * half_window + 1);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let lo = i.saturating_sub(half_window);
        let hi = (i + half_window + 1).min(n);
        let mut outlier = false;
        for axis in 0..3 {
            window.clear();
            window.extend(points[lo..hi].iter().map(|p| p.position_m[axis]));
            let med = median(&mut window);
            for v in window.iter_mut() {
                *v = (*v - med).abs();
            }
            let mad = median(&mut window);
            let allowed = (n_sigmas * 1.4826 * mad).max(min_dev_m);
            if (points[i].position_m[axis] - med).abs() > allowed {
                outlier = true;
            }
        }
        if !outlier {
            out.push(points[i].clone());
        }
    }
    out
}

/// The typical sample period of a path: the median time step, ns (0 for fewer than two points).
pub fn typical_period_ns(points: &[PathPoint]) -> i64 {
    let mut steps: Vec<f64> = points
        .windows(2)
        .map(|w| (w[1].t_ns - w[0].t_ns) as f64)
        .filter(|d| *d > 0.0)
        .collect();
    if steps.is_empty() {
        return 0;
    }
    median(&mut steps).round() as i64
}

fn lerp_point(a: &PathPoint, b: &PathPoint, t_ns: i64) -> PathPoint {
    let span = (b.t_ns - a.t_ns) as f64;
    let f = if span > 0.0 {
        (t_ns - a.t_ns) as f64 / span
    } else {
        0.0
    };
    let position_m = a.position_m + (b.position_m - a.position_m) * f;
    let orientation = match (a.orientation, b.orientation) {
        (Some(qa), Some(qb)) => Some(qa.try_slerp(&qb, f, 1e-9).unwrap_or(qa)),
        (q, None) | (None, q) => q,
    };
    PathPoint {
        t_ns,
        position_m,
        orientation,
        bridged: true,
        gap_before: false,
    }
}

/// Bridges gaps of at most `max_gap_s` by linear interpolation, spreading the missing samples
/// evenly between the valid points at either end (the seed's bridging, §3.2.5); orientation is
/// slerped. A gap is a time step longer than 1.5 sample periods; longer gaps stay gaps and their
/// first point after is marked `gap_before`.
pub fn bridge_gaps(points: &[PathPoint], period_ns: i64, max_gap_s: f64) -> Vec<PathPoint> {
    let mut out = Vec::with_capacity(points.len());
    let max_gap_ns = (max_gap_s * 1e9).round() as i64;
    for (i, p) in points.iter().enumerate() {
        if i > 0 && period_ns > 0 {
            let prev = &points[i - 1];
            let dt = p.t_ns - prev.t_ns;
            if dt * 2 > period_ns * 3 {
                if dt <= max_gap_ns && !p.gap_before {
                    let steps = (dt as f64 / period_ns as f64).round() as i64;
                    for k in 1..steps {
                        out.push(lerp_point(prev, p, prev.t_ns + dt * k / steps));
                    }
                } else {
                    let mut p = p.clone();
                    p.gap_before = true;
                    out.push(p);
                    continue;
                }
            }
        }
        out.push(p.clone());
    }
    out
}

/// The seed's moving average (its eq. 23, y[i] = 1/M Σ_{j<M} x[i+j]), written to the time at
/// the window's centre so the path does not lag; near the ends of a piece the window shrinks
/// symmetrically. Orientation is left as it is. Windows never reach across a marked gap.
pub fn moving_average(points: &[PathPoint], window: usize) -> Vec<PathPoint> {
    let mut out = points.to_vec();
    if window < 2 {
        return out;
    }
    let half = window / 2;
    for piece in pieces(points) {
        for i in piece.clone() {
            let reach = half.min(i - piece.start).min(piece.end - 1 - i);
            let (lo, hi) = if window % 2 == 1 || reach < half {
                (i - reach, i + reach + 1)
            } else {
                // An even window has no centre sample: take the half-sample-later window.
                (i + 1 - half, i + half + 1)
            };
            let sum: Vector3<f64> = points[lo..hi].iter().map(|p| p.position_m.coords).sum();
            out[i].position_m = Point3::from(sum / (hi - lo) as f64);
        }
    }
    out
}

/// Savitzky–Golay smoothing: a least-squares polynomial of `order` over `window` samples (odd),
/// evaluated at each sample. Fits use the real sample times, so uneven steps are fine; near the
/// ends of a piece the window is shifted inwards (the usual "interp" edge mode).
pub fn savitzky_golay(points: &[PathPoint], window: usize, order: usize) -> Vec<PathPoint> {
    let mut out = points.to_vec();
    let window = window | 1;
    if window < 3 || order + 1 >= window {
        return out;
    }
    let half = window / 2;
    for piece in pieces(points) {
        let len = piece.len();
        if len <= order + 1 {
            continue;
        }
        let w = window.min(len);
        let deg = order.min(w - 1);
        for i in piece.clone() {
            let lo = i.saturating_sub(half).max(piece.start).min(piece.end - w);
            let hi = lo + w;
            // Times in seconds from the evaluated sample keep the normal equations well scaled.
            let a = DMatrix::from_fn(w, deg + 1, |r, c| {
                secs(points[lo + r].t_ns - points[i].t_ns).powi(c as i32)
            });
            let svd = a.svd(true, true);
            for axis in 0..3 {
                let b =
                    DVector::from_iterator(w, points[lo..hi].iter().map(|p| p.position_m[axis]));
                if let Ok(coef) = svd.solve(&b, 1e-12) {
                    out[i].position_m[axis] = coef[0];
                }
            }
        }
    }
    out
}

fn point_segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        return (p - a).norm();
    }
    let f = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
    (p - (a + ab * f)).norm()
}

/// Ramer–Douglas–Peucker: the fewest points of the path such that no dropped point is farther
/// than `tolerance_m` from the simplified polyline. Each piece between gaps keeps its ends.
pub fn simplify_rdp(points: &[PathPoint], tolerance_m: f64) -> Vec<PathPoint> {
    let mut keep = vec![false; points.len()];
    for piece in pieces(points) {
        keep[piece.start] = true;
        keep[piece.end - 1] = true;
        let mut stack = vec![(piece.start, piece.end - 1)];
        while let Some((a, b)) = stack.pop() {
            if b <= a + 1 {
                continue;
            }
            let (mut far, mut far_d) = (a, -1.0);
            for k in a + 1..b {
                let d = point_segment_distance(
                    &points[k].position_m,
                    &points[a].position_m,
                    &points[b].position_m,
                );
                if d > far_d {
                    far = k;
                    far_d = d;
                }
            }
            if far_d > tolerance_m {
                keep[far] = true;
                stack.push((a, far));
                stack.push((far, b));
            }
        }
    }
    points
        .iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(p, _)| p.clone())
        .collect()
}

/// Resamples to a fixed rate on the grid `t0 + k / rate_hz`: linear in position, slerp in
/// orientation. Grid times inside a marked gap are skipped; the first sample after one keeps the
/// gap mark. A resampled point is `bridged` when either neighbour was.
pub fn resample(points: &[PathPoint], rate_hz: f64) -> Vec<PathPoint> {
    let (Some(first), Some(last)) = (points.first(), points.last()) else {
        return Vec::new();
    };
    if rate_hz.is_nan() || rate_hz <= 0.0 {
        return points.to_vec();
    }
    let period = 1e9 / rate_hz;
    // The grid's size, reserved at once: grown by doubling, a long path's copies would briefly
    // hold one and a half times the rows (allocators other than glibc's copy large blocks).
    let grid = ((last.t_ns - first.t_ns) as f64 / period).max(0.0) as usize + 1;
    let mut out = Vec::with_capacity(grid.min(1 << 26));
    let mut j = 0;
    let mut gap_pending = false;
    let mut k: i64 = 0;
    loop {
        let t = first.t_ns + (k as f64 * period).round() as i64;
        if t > last.t_ns {
            break;
        }
        k += 1;
        while j + 1 < points.len() && points[j + 1].t_ns < t {
            j += 1;
        }
        let a = &points[j];
        let b = points.get(j + 1).unwrap_or(a);
        if t == a.t_ns || b.t_ns == a.t_ns {
            let mut p = a.clone();
            p.t_ns = t;
            p.gap_before = p.gap_before && !out.is_empty() || gap_pending;
            gap_pending = false;
            out.push(p);
            continue;
        }
        if b.gap_before {
            // Inside a gap: nothing to interpolate from.
            if t == b.t_ns {
                let mut p = b.clone();
                p.gap_before = !out.is_empty();
                gap_pending = false;
                out.push(p);
            } else {
                gap_pending = true;
            }
            continue;
        }
        let mut p = lerp_point(a, b, t);
        p.bridged = a.bridged || b.bridged;
        p.gap_before = gap_pending;
        gap_pending = false;
        out.push(p);
    }
    out
}

/// Velocities by central differences (one-sided at the ends of each piece), m/s.
pub fn velocities(points: &[PathPoint]) -> Vec<Vector3<f64>> {
    let mut out = vec![Vector3::zeros(); points.len()];
    for piece in pieces(points) {
        if piece.len() < 2 {
            continue;
        }
        for i in piece.clone() {
            let a = if i > piece.start { i - 1 } else { i };
            let b = if i + 1 < piece.end { i + 1 } else { i };
            let dt = secs(points[b].t_ns - points[a].t_ns);
            if dt > 0.0 {
                out[i] = (points[b].position_m - points[a].position_m) / dt;
            }
        }
    }
    out
}

/// Speeds, m/s: the norms of [`velocities`].
pub fn speeds(points: &[PathPoint]) -> Vec<f64> {
    velocities(points).iter().map(|v| v.norm()).collect()
}

/// Summary figures of one target's path over a session.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PathStats {
    /// Samples of the target.
    pub samples: usize,
    /// Fraction of the session's duration in which some camera saw the target: its samples that
    /// were not predicted (nor bridged), times the sample period, over the duration (0 to 1).
    pub tracked_fraction: f64,
    /// Length of the path: the sum of the steps between successive samples, except across gaps
    /// longer than [`STATS_MAX_STEP_S`].
    pub path_length_m: f64,
    /// Mean and largest of the samples' speeds, m/s.
    pub mean_speed_mps: f64,
    pub max_speed_mps: f64,
}

/// Steps between samples further apart than this are gaps and add nothing to a path's length.
pub const STATS_MAX_STEP_S: f64 = 0.5;

/// The [`PathStats`] of a time-ordered path (`bridged` meaning predicted) with the speed of each
/// point, over a session of `duration_s`.
pub fn statistics(points: &[PathPoint], speeds_mps: &[f64], duration_s: f64) -> PathStats {
    if points.is_empty() {
        return PathStats::default();
    }
    let max_step_ns = (STATS_MAX_STEP_S * 1e9) as i64;
    let path_length_m = points
        .windows(2)
        .filter(|w| w[1].t_ns - w[0].t_ns <= max_step_ns)
        .map(|w| (w[1].position_m - w[0].position_m).norm())
        .sum();
    let tracked = points.iter().filter(|p| !p.bridged).count();
    let period_s = secs(typical_period_ns(points));
    let tracked_fraction = if duration_s > 0.0 && period_s > 0.0 {
        (tracked as f64 * period_s / duration_s).clamp(0.0, 1.0)
    } else if tracked > 0 {
        1.0
    } else {
        0.0
    };
    let speeds: Vec<f64> = speeds_mps
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let mean_speed_mps = if speeds.is_empty() {
        0.0
    } else {
        speeds.iter().sum::<f64>() / speeds.len() as f64
    };
    PathStats {
        samples: points.len(),
        tracked_fraction,
        path_length_m,
        mean_speed_mps,
        max_speed_mps: speeds.iter().copied().fold(0.0, f64::max),
    }
}

/// Accelerations by the three-point central second difference for uneven steps, m/s²
/// (the neighbour's value at the ends of each piece).
pub fn accelerations(points: &[PathPoint]) -> Vec<Vector3<f64>> {
    let mut out = vec![Vector3::zeros(); points.len()];
    for piece in pieces(points) {
        if piece.len() < 3 {
            continue;
        }
        for i in piece.start + 1..piece.end - 1 {
            let h1 = secs(points[i].t_ns - points[i - 1].t_ns);
            let h2 = secs(points[i + 1].t_ns - points[i].t_ns);
            if h1 > 0.0 && h2 > 0.0 {
                let d1 = (points[i].position_m - points[i - 1].position_m) / h1;
                let d2 = (points[i + 1].position_m - points[i].position_m) / h2;
                out[i] = (d2 - d1) * (2.0 / (h1 + h2));
            }
        }
        out[piece.start] = out[piece.start + 1];
        out[piece.end - 1] = out[piece.end - 2];
    }
    out
}

/// Strokes separated by pauses: a pause is a run of samples slower than `speed_threshold_mps`
/// lasting at least `min_pause_s`, or a marked gap. Returns the index ranges of the moving parts.
pub fn segment_by_pauses(
    points: &[PathPoint],
    speed_threshold_mps: f64,
    min_pause_s: f64,
) -> Vec<Range<usize>> {
    let speed = speeds(points);
    let min_pause_ns = (min_pause_s * 1e9).round() as i64;
    let mut strokes = Vec::new();
    for piece in pieces(points) {
        let mut i = piece.start;
        let mut stroke_start: Option<usize> = None;
        while i < piece.end {
            if speed[i] >= speed_threshold_mps {
                stroke_start.get_or_insert(i);
                i += 1;
                continue;
            }
            // A slow run: is it long enough to be a pause?
            let run_start = i;
            while i < piece.end && speed[i] < speed_threshold_mps {
                i += 1;
            }
            let run_ns = points[i - 1].t_ns - points[run_start].t_ns;
            let at_edge = run_start == piece.start || i == piece.end;
            if run_ns >= min_pause_ns || at_edge {
                if let Some(s) = stroke_start.take() {
                    strokes.push(s..run_start);
                }
            } else {
                stroke_start.get_or_insert(run_start);
            }
        }
        if let Some(s) = stroke_start {
            strokes.push(s..piece.end);
        }
    }
    strokes
}

/// Strokes from spray trigger events `(t_ns, on)`, in time order: each stroke holds the samples
/// from an "on" to the next "off" (or the path's end).
pub fn segment_by_events(points: &[PathPoint], events: &[(i64, bool)]) -> Vec<Range<usize>> {
    let mut strokes = Vec::new();
    let mut on_since: Option<i64> = None;
    let index_at = |t: i64| points.partition_point(|p| p.t_ns < t);
    for &(t, on) in events {
        match (on, on_since) {
            (true, None) => on_since = Some(t),
            (false, Some(start)) => {
                let range = index_at(start)..index_at(t.saturating_add(1));
                if !range.is_empty() {
                    strokes.push(range);
                }
                on_since = None;
            }
            _ => {}
        }
    }
    if let Some(start) = on_since {
        let range = index_at(start)..points.len();
        if !range.is_empty() {
            strokes.push(range);
        }
    }
    strokes
}

/// A smoothing filter named as in the export options: `none`, `ma:N`, `sg:N:P`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Smooth {
    #[default]
    None,
    MovingAverage(usize),
    SavitzkyGolay {
        window: usize,
        order: usize,
    },
}

impl FromStr for Smooth {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let num = |v: &str| {
            v.parse::<usize>()
                .map_err(|_| format!("{v:?} is not a whole number"))
        };
        match parts.as_slice() {
            ["none"] => Ok(Self::None),
            ["ma", n] => {
                let n = num(n)?;
                if !(1..=1001).contains(&n) {
                    return Err("ma:N needs 1 <= N <= 1001".into());
                }
                Ok(Self::MovingAverage(n))
            }
            ["sg", n, p] => {
                let (window, order) = (num(n)?, num(p)?);
                if window % 2 == 0 || !(3..=1001).contains(&window) || order + 1 >= window {
                    return Err("sg:N:P needs an odd N in 3..=1001 and P < N - 1".into());
                }
                Ok(Self::SavitzkyGolay { window, order })
            }
            _ => Err(format!("{s:?}: expected none, ma:N or sg:N:P")),
        }
    }
}

/// An outlier filter named as in the export options: `none`, `jump:V[:M]` (max speed m/s, jump
/// floor m), `hampel:H:K` (half window, sigmas).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Outliers {
    #[default]
    None,
    Jump {
        max_speed_mps: f64,
        min_jump_m: f64,
    },
    Hampel {
        half_window: usize,
        n_sigmas: f64,
    },
}

impl FromStr for Outliers {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let num = |v: &str| match v.parse::<f64>() {
            Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
            _ => Err(format!("{v:?} is not a non-negative number")),
        };
        match parts.as_slice() {
            ["none"] => Ok(Self::None),
            ["jump", v] => Ok(Self::Jump {
                max_speed_mps: num(v)?,
                min_jump_m: 0.01,
            }),
            ["jump", v, m] => Ok(Self::Jump {
                max_speed_mps: num(v)?,
                min_jump_m: num(m)?,
            }),
            ["hampel", h, k] => Ok(Self::Hampel {
                half_window: h
                    .parse()
                    .map_err(|_| format!("{h:?} is not a whole number"))?,
                n_sigmas: num(k)?,
            }),
            _ => Err(format!("{s:?}: expected none, jump:V[:M] or hampel:H:K")),
        }
    }
}

/// What [`process`] does to a path, in this order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ProcessOptions {
    /// Keep samples from this many seconds after `t0_ns` on.
    pub from_s: Option<f64>,
    /// Keep samples up to this many seconds after `t0_ns`.
    pub to_s: Option<f64>,
    pub outliers: Outliers,
    /// Bridge gaps up to this long (s); `None` leaves gaps unmarked and unbridged.
    pub max_gap_s: Option<f64>,
    pub smooth: Smooth,
    pub resample_hz: Option<f64>,
    /// Ramer–Douglas–Peucker tolerance, metres.
    pub simplify_m: Option<f64>,
}

/// Trims, removes outliers, bridges gaps, smooths, resamples and simplifies, in that order.
/// `t0_ns` is the origin of `from_s` and `to_s` (the session start).
pub fn process(points: &[PathPoint], t0_ns: i64, options: &ProcessOptions) -> Vec<PathPoint> {
    let from = options.from_s.map(|s| t0_ns + (s * 1e9).round() as i64);
    let to = options.to_s.map(|s| t0_ns + (s * 1e9).round() as i64);
    let mut path: Vec<PathPoint> = points
        .iter()
        .filter(|p| from.is_none_or(|f| p.t_ns >= f) && to.is_none_or(|t| p.t_ns <= t))
        .cloned()
        .collect();
    let period_ns = typical_period_ns(&path);
    path = match options.outliers {
        Outliers::None => path,
        Outliers::Jump {
            max_speed_mps,
            min_jump_m,
        } => remove_jumps(&path, max_speed_mps, min_jump_m),
        Outliers::Hampel {
            half_window,
            n_sigmas,
        } => remove_hampel(&path, half_window, n_sigmas, 1e-3),
    };
    if let Some(max_gap_s) = options.max_gap_s {
        path = bridge_gaps(&path, period_ns, max_gap_s);
    }
    path = match options.smooth {
        Smooth::None => path,
        Smooth::MovingAverage(n) => moving_average(&path, n),
        Smooth::SavitzkyGolay { window, order } => savitzky_golay(&path, window, order),
    };
    if let Some(hz) = options.resample_hz {
        path = resample(&path, hz);
    }
    if let Some(tol) = options.simplify_m {
        path = simplify_rdp(&path, tol);
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// Points on the x axis: (t_ms, x_m).
    fn line(samples: &[(i64, f64)]) -> Vec<PathPoint> {
        samples
            .iter()
            .map(|&(t, x)| PathPoint::new(t * MS, Point3::new(x, 0.0, 0.0)))
            .collect()
    }

    fn xs(points: &[PathPoint]) -> Vec<(i64, f64)> {
        points
            .iter()
            .map(|p| (p.t_ns / MS, (p.position_m.x * 1e9).round() / 1e9))
            .collect()
    }

    fn check(got: &[PathPoint], expected: &[(i64, f64)]) {
        assert_eq!(xs(got), expected, "got {:?}", xs(got));
    }

    #[test]
    fn jump_test_drops_spikes_and_reacquires() {
        // 100 ms steps, 1 m/s allowed + 1 cm: a 0.5 m spike goes, the path after it stays.
        let input = line(&[(0, 0.0), (100, 0.05), (200, 0.55), (300, 0.15), (400, 0.2)]);
        check(
            &remove_jumps(&input, 1.0, 0.01),
            &[(0, 0.0), (100, 0.05), (300, 0.15), (400, 0.2)],
        );
        // A real step of 0.3 m is accepted once the allowance (growing with Δt) reaches it.
        let input = line(&[(0, 0.0), (100, 0.3), (200, 0.3), (300, 0.3)]);
        check(&remove_jumps(&input, 1.0, 0.01), &[(0, 0.0), (300, 0.3)]);
    }

    #[test]
    fn hampel_drops_isolated_outliers_only() {
        let mut samples: Vec<(i64, f64)> = (0..11).map(|i| (i * 33, i as f64 * 0.01)).collect();
        samples[5].1 = 0.5;
        let got = remove_hampel(&line(&samples), 3, 3.0, 0.001);
        let expected: Vec<(i64, f64)> =
            samples.iter().copied().filter(|&(t, _)| t != 165).collect();
        check(&got, &expected);
    }

    #[test]
    fn bridges_short_gaps_and_marks_long_ones() {
        let input = line(&[(0, 0.0), (100, 0.1), (400, 0.4), (500, 0.5), (1500, 1.5)]);
        let got = bridge_gaps(&input, 100 * MS, 0.5);
        check(
            &got,
            &[
                (0, 0.0),
                (100, 0.1),
                (200, 0.2),
                (300, 0.3),
                (400, 0.4),
                (500, 0.5),
                (1500, 1.5),
            ],
        );
        let bridged: Vec<bool> = got.iter().map(|p| p.bridged).collect();
        assert_eq!(bridged, [false, false, true, true, false, false, false]);
        let gaps: Vec<bool> = got.iter().map(|p| p.gap_before).collect();
        assert_eq!(gaps, [false, false, false, false, false, false, true]);
    }

    #[test]
    fn moving_average_is_the_seeds_formula_centred() {
        let input = line(&[(0, 0.0), (1, 1.0), (2, 5.0), (3, 3.0), (4, 4.0)]);
        // Odd window 3: y[i] = mean(x[i-1..=i+1]), shrinking at the ends.
        check(
            &moving_average(&input, 3),
            &[(0, 0.0), (1, 2.0), (2, 3.0), (3, 4.0), (4, 4.0)],
        );
        // The seed's eq. 23 with M = 3 at i = 0 is mean(x[0..3]) = 2, which is our sample 1.
        let seed: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| input[i + j].position_m.x).sum::<f64>() / 3.0)
            .collect();
        let ours = moving_average(&input, 3);
        for (i, y) in seed.iter().enumerate() {
            assert!((ours[i + 1].position_m.x - y).abs() < 1e-12);
        }
    }

    #[test]
    fn moving_average_does_not_cross_gaps() {
        let mut input = line(&[(0, 0.0), (1, 0.0), (2, 9.0), (3, 9.0)]);
        input[2].gap_before = true;
        check(
            &moving_average(&input, 3),
            &[(0, 0.0), (1, 0.0), (2, 9.0), (3, 9.0)],
        );
    }

    #[test]
    fn savitzky_golay_matches_the_classic_coefficients() {
        // Window 5, order 2 on even steps: (-3, 12, 17, 12, -3) / 35.
        let x = [1.0, 4.0, 2.0, 8.0, 5.0, 7.0, 3.0];
        let input = line(
            &x.iter()
                .enumerate()
                .map(|(i, &v)| (i as i64 * 10, v))
                .collect::<Vec<_>>(),
        );
        let got = savitzky_golay(&input, 5, 2);
        for i in 2..5 {
            let want = (-3.0 * x[i - 2] + 12.0 * x[i - 1] + 17.0 * x[i] + 12.0 * x[i + 1]
                - 3.0 * x[i + 2])
                / 35.0;
            assert!((got[i].position_m.x - want).abs() < 1e-9, "{i}");
        }
        // A quadratic passes unchanged, edges included, even with uneven steps.
        let times = [0, 7, 20, 31, 40, 55, 61, 80];
        let quad: Vec<(i64, f64)> = times
            .iter()
            .map(|&t| {
                let s = t as f64 * 1e-3;
                (t, 1.0 + 2.0 * s - 30.0 * s * s)
            })
            .collect();
        let got = savitzky_golay(&line(&quad), 5, 2);
        for (p, (_, x)) in got.iter().zip(&quad) {
            assert!((p.position_m.x - x).abs() < 1e-9);
        }
    }

    #[test]
    fn rdp_keeps_corners_within_tolerance() {
        let pts: Vec<PathPoint> = [(0.0, 0.0), (1.0, 0.001), (2.0, 0.0), (2.0, 1.0), (2.0, 2.0)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| PathPoint::new(i as i64 * MS, Point3::new(x, y, 0.0)))
            .collect();
        let kept: Vec<i64> = simplify_rdp(&pts, 0.01)
            .iter()
            .map(|p| p.t_ns / MS)
            .collect();
        assert_eq!(kept, [0, 2, 4]);
        let kept: Vec<i64> = simplify_rdp(&pts, 0.0001)
            .iter()
            .map(|p| p.t_ns / MS)
            .collect();
        assert_eq!(kept, [0, 1, 2, 4]);
    }

    #[test]
    fn resamples_linearly_and_slerps() {
        let mut input = line(&[(0, 0.0), (100, 1.0), (300, 2.0)]);
        input[0].orientation = Some(UnitQuaternion::identity());
        input[1].orientation = Some(UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0));
        input[2].orientation = input[1].orientation;
        let got = resample(&input, 20.0);
        check(
            &got,
            &[
                (0, 0.0),
                (50, 0.5),
                (100, 1.0),
                (150, 1.25),
                (200, 1.5),
                (250, 1.75),
                (300, 2.0),
            ],
        );
        let yaw = got[1].orientation.expect("orientation").euler_angles().2;
        assert!((yaw - 0.5).abs() < 1e-12);
    }

    #[test]
    fn resample_skips_marked_gaps() {
        let mut input = line(&[(0, 0.0), (100, 1.0), (500, 5.0), (600, 6.0)]);
        input[2].gap_before = true;
        let got = resample(&input, 10.0);
        check(&got, &[(0, 0.0), (100, 1.0), (500, 5.0), (600, 6.0)]);
        assert!(got[2].gap_before && !got[1].gap_before && !got[3].gap_before);
    }

    #[test]
    fn derivatives_by_central_differences() {
        // x = t² on uneven steps: v = 2t exactly, a = 2.
        let times = [0.0, 0.1, 0.3, 0.4, 0.7];
        let input: Vec<PathPoint> = times
            .iter()
            .map(|&t: &f64| PathPoint::new((t * 1e9).round() as i64, Point3::new(t * t, 0.0, 0.0)))
            .collect();
        let a = accelerations(&input);
        for v in &a {
            assert!((v.x - 2.0).abs() < 1e-6, "{v}");
        }
        let v = velocities(&input);
        // The central difference over uneven steps is exact for t² at the midpoint of its span.
        assert!((v[1].x - 0.3).abs() < 1e-9);
        assert!((v[2].x - 0.5).abs() < 1e-9);
        assert_eq!(speeds(&input).len(), 5);
    }

    #[test]
    fn segments_by_pauses_and_events() {
        // Move 1 m/s for 0.5 s, rest 0.5 s, move again 0.3 s; 100 ms steps.
        let mut x = 0.0;
        let mut samples = Vec::new();
        for i in 0..14 {
            samples.push((i * 100, x));
            x += match i {
                0..=4 => 0.1,
                5..=9 => 0.0,
                _ => 0.1,
            };
        }
        let input = line(&samples);
        let strokes = segment_by_pauses(&input, 0.05, 0.3);
        assert_eq!(strokes, [0..6, 10..14]);
        // A short dip below threshold does not split a stroke.
        assert_eq!(segment_by_pauses(&input, 0.05, 0.6), vec![0..14]);

        let events = [(150 * MS, true), (450 * MS, false), (1000 * MS, true)];
        assert_eq!(segment_by_events(&input, &events), [2..5, 10..14]);
    }

    #[test]
    fn parses_option_specs() {
        let cases: &[(&str, Result<Smooth, ()>)] = &[
            ("none", Ok(Smooth::None)),
            ("ma:5", Ok(Smooth::MovingAverage(5))),
            (
                "sg:7:2",
                Ok(Smooth::SavitzkyGolay {
                    window: 7,
                    order: 2,
                }),
            ),
            ("sg:6:2", Err(())),
            ("sg:5:4", Err(())),
            ("ma:0", Err(())),
            ("ma", Err(())),
            ("gauss:3", Err(())),
        ];
        for (text, want) in cases {
            assert_eq!(text.parse::<Smooth>().map_err(|_| ()), *want, "{text}");
        }
        assert_eq!(
            "jump:2".parse::<Outliers>(),
            Ok(Outliers::Jump {
                max_speed_mps: 2.0,
                min_jump_m: 0.01
            })
        );
        assert!("hampel:3".parse::<Outliers>().is_err());
    }

    #[test]
    fn process_trims_bridges_and_simplifies() {
        let input = line(&[
            (0, 0.0),
            (100, 0.1),
            (200, 0.2),
            (500, 0.5),
            (600, 0.6),
            (700, 0.7),
        ]);
        let options = ProcessOptions {
            from_s: Some(0.1),
            to_s: Some(0.6),
            max_gap_s: Some(0.5),
            simplify_m: Some(1e-6),
            ..Default::default()
        };
        check(&process(&input, 0, &options), &[(100, 0.1), (600, 0.6)]);
        let options = ProcessOptions {
            max_gap_s: Some(0.5),
            resample_hz: Some(5.0),
            ..Default::default()
        };
        check(
            &process(&input, 0, &options),
            &[(0, 0.0), (200, 0.2), (400, 0.4), (600, 0.6)],
        );
    }

    #[test]
    fn statistics_of_a_path_with_a_gap_and_predictions() {
        // 0.5 m/s along x at 30 Hz for 2 s, a 1 s gap, then 1 s more; 10 predicted samples.
        let mut points = Vec::new();
        for k in 0..90 {
            if (60..90).contains(&k) {
                continue;
            }
            let t_s = k as f64 / 30.0;
            let mut p =
                PathPoint::new((t_s * 1e9).round() as i64, Point3::new(0.5 * t_s, 0.0, 1.0));
            p.bridged = (20..30).contains(&k);
            points.push(p);
        }
        for k in 90..120 {
            let t_s = k as f64 / 30.0;
            points.push(PathPoint::new(
                (t_s * 1e9).round() as i64,
                Point3::new(0.5 * t_s, 0.0, 1.0),
            ));
        }
        let speeds = vec![0.5; points.len()];
        let s = statistics(&points, &speeds, 4.0);
        assert_eq!(s.samples, 90);
        // 59 steps then 29 steps of 1/60 m; the 1 s gap adds nothing.
        assert!((s.path_length_m - 88.0 / 60.0).abs() < 1e-9, "{s:?}");
        assert!(
            (s.tracked_fraction - 80.0 / 30.0 / 4.0).abs() < 1e-3,
            "{s:?}"
        );
        assert!((s.mean_speed_mps - 0.5).abs() < 1e-12 && (s.max_speed_mps - 0.5).abs() < 1e-12);
        assert_eq!(statistics(&[], &[], 1.0), PathStats::default());
    }
}
