//! Comparison of two trajectories: association, alignment and error statistics.
//!
//! Association by timestamp and the statistics follow evo (`evo_ape … -a`): the trajectory with
//! fewer poses is matched pose by pose to the nearest stamp of the other within `max_dt_s`, the
//! estimate is aligned onto the reference by Umeyama, and the errors are the distances between
//! associated positions. Association by nearest point on the other path's segments is the seed's
//! point-to-segment method (002, §4.2.2) for paths recorded at different speeds; with an alignment
//! it iterates like ICP. "shift" is the seed's least-squares offset (a translation only).

use std::fmt;
use std::str::FromStr;

use serde::Serialize;
use thiserror::Error;

use crate::math::{Point3, Vector3};
use crate::rigid::{RigidError, Similarity, umeyama};

/// A timed position of a trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPosition {
    pub t_s: f64,
    pub position_m: Point3<f64>,
}

/// How the estimate is aligned onto the reference before measuring.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Align {
    #[default]
    None,
    Shift,
    Se3,
    Sim3,
}

impl FromStr for Align {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "shift" => Ok(Self::Shift),
            "se3" => Ok(Self::Se3),
            "sim3" => Ok(Self::Sim3),
            _ => Err(format!("{s:?}: expected none, shift, se3 or sim3")),
        }
    }
}

impl fmt::Display for Align {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Shift => "shift",
            Self::Se3 => "se3",
            Self::Sim3 => "sim3",
        })
    }
}

/// How poses of the two trajectories are paired.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Assoc {
    #[default]
    Time,
    Nearest,
}

impl FromStr for Assoc {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "time" => Ok(Self::Time),
            "nearest" => Ok(Self::Nearest),
            _ => Err(format!("{s:?}: expected time or nearest")),
        }
    }
}

impl fmt::Display for Assoc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Time => "time",
            Self::Nearest => "nearest",
        })
    }
}

/// Options of [`compare`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompareOptions {
    pub align: Align,
    pub assoc: Assoc,
    /// Largest time difference of an associated pair, s (evo's `--t_max_diff`).
    pub max_dt_s: f64,
}

impl Default for CompareOptions {
    fn default() -> Self {
        Self {
            align: Align::None,
            assoc: Assoc::Time,
            max_dt_s: 0.01,
        }
    }
}

/// Statistics of the translation errors, with evo_ape's definitions (std is the population std).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stats {
    pub n: usize,
    pub rmse_m: f64,
    pub mean_m: f64,
    pub median_m: f64,
    pub std_m: f64,
    pub min_m: f64,
    pub max_m: f64,
    pub sse_m2: f64,
}

impl Stats {
    /// Statistics of a non-empty list of errors.
    pub fn of(errors_m: &[f64]) -> Option<Self> {
        if errors_m.is_empty() {
            return None;
        }
        let n = errors_m.len();
        let nf = n as f64;
        let sse_m2: f64 = errors_m.iter().map(|e| e * e).sum();
        let mean_m = errors_m.iter().sum::<f64>() / nf;
        let var = errors_m.iter().map(|e| (e - mean_m).powi(2)).sum::<f64>() / nf;
        let mut sorted = errors_m.to_vec();
        sorted.sort_by(f64::total_cmp);
        let median_m = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        Some(Self {
            n,
            rmse_m: (sse_m2 / nf).sqrt(),
            mean_m,
            median_m,
            std_m: var.sqrt(),
            min_m: sorted[0],
            max_m: sorted[n - 1],
            sse_m2,
        })
    }
}

/// Why two trajectories could not be compared.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum CompareError {
    #[error("the {0} trajectory is empty")]
    Empty(&'static str),
    #[error("no poses associated within {max_dt_s} s (are the time bases the same?)")]
    NoPairs { max_dt_s: f64 },
    #[error("alignment failed: {0}")]
    Align(#[from] RigidError),
}

/// The result of [`compare`].
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    pub stats: Stats,
    /// Maps the estimate onto the reference.
    pub reference_from_estimate: Similarity,
    /// Per associated pair: (index in the estimate, error in metres).
    pub errors: Vec<(usize, f64)>,
}

/// evo's `matching_time_indices`: for each stamp of `short`, the nearest stamp of `long` (the
/// first on ties), kept when within `max_dt_s`. Both must be sorted.
pub fn match_by_time(short: &[f64], long: &[f64], max_dt_s: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    if long.is_empty() {
        return out;
    }
    for (i, &t) in short.iter().enumerate() {
        let k = long.partition_point(|&x| x < t);
        let mut best = k.min(long.len() - 1);
        if k > 0 && (long[k - 1] - t).abs() <= (long[best] - t).abs() {
            best = k - 1;
        }
        if (long[best] - t).abs() <= max_dt_s {
            out.push((i, best));
        }
    }
    out
}

/// Pairs `(reference index, estimate index)` associated by time, the shorter trajectory driving.
fn time_pairs(
    reference: &[TimedPosition],
    estimate: &[TimedPosition],
    max_dt_s: f64,
) -> Vec<(usize, usize)> {
    let rt: Vec<f64> = reference.iter().map(|p| p.t_s).collect();
    let et: Vec<f64> = estimate.iter().map(|p| p.t_s).collect();
    if estimate.len() > reference.len() {
        match_by_time(&rt, &et, max_dt_s)
    } else {
        match_by_time(&et, &rt, max_dt_s)
            .into_iter()
            .map(|(e, r)| (r, e))
            .collect()
    }
}

fn closest_on_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> Point3<f64> {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        return *a;
    }
    let f = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
    a + ab * f
}

/// The closest point to `p` on the polyline through `line`.
pub fn closest_on_polyline(p: &Point3<f64>, line: &[Point3<f64>]) -> Option<Point3<f64>> {
    if line.len() == 1 {
        return Some(line[0]);
    }
    line.windows(2)
        .map(|w| closest_on_segment(p, &w[0], &w[1]))
        .min_by(|a, b| (a - p).norm_squared().total_cmp(&(b - p).norm_squared()))
}

fn estimate_alignment(
    align: Align,
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
) -> Result<Similarity, CompareError> {
    Ok(match align {
        Align::None => Similarity::identity(),
        Align::Shift => {
            let n = src.len().max(1) as f64;
            let offset: Vector3<f64> = src
                .iter()
                .zip(dst)
                .map(|(s, d)| d - s)
                .sum::<Vector3<f64>>()
                / n;
            Similarity {
                translation: offset,
                ..Similarity::identity()
            }
        }
        Align::Se3 => umeyama(src, dst, false)?,
        Align::Sim3 => umeyama(src, dst, true)?,
    })
}

/// Compares `estimate` with `reference`: associate, align, measure.
pub fn compare(
    reference: &[TimedPosition],
    estimate: &[TimedPosition],
    options: &CompareOptions,
) -> Result<Comparison, CompareError> {
    if reference.is_empty() {
        return Err(CompareError::Empty("reference"));
    }
    if estimate.is_empty() {
        return Err(CompareError::Empty("estimate"));
    }
    match options.assoc {
        Assoc::Time => {
            let pairs = time_pairs(reference, estimate, options.max_dt_s);
            if pairs.is_empty() {
                return Err(CompareError::NoPairs {
                    max_dt_s: options.max_dt_s,
                });
            }
            let src: Vec<Point3<f64>> =
                pairs.iter().map(|&(_, e)| estimate[e].position_m).collect();
            let dst: Vec<Point3<f64>> = pairs
                .iter()
                .map(|&(r, _)| reference[r].position_m)
                .collect();
            let xf = estimate_alignment(options.align, &src, &dst)?;
            let errors: Vec<(usize, f64)> = pairs
                .iter()
                .zip(src.iter().zip(&dst))
                .map(|(&(_, e), (s, d))| (e, (xf.apply(s) - d).norm()))
                .collect();
            finish(errors, xf)
        }
        Assoc::Nearest => {
            let line: Vec<Point3<f64>> = reference.iter().map(|p| p.position_m).collect();
            let src: Vec<Point3<f64>> = estimate.iter().map(|p| p.position_m).collect();
            let mut xf = Similarity::identity();
            let rounds = if options.align == Align::None { 1 } else { 30 };
            let mut last_sse = f64::INFINITY;
            for _ in 0..rounds {
                let moved: Vec<Point3<f64>> = src.iter().map(|p| xf.apply(p)).collect();
                let targets: Vec<Point3<f64>> = moved
                    .iter()
                    .map(|p| closest_on_polyline(p, &line).unwrap_or(*p))
                    .collect();
                let sse: f64 = moved
                    .iter()
                    .zip(&targets)
                    .map(|(a, b)| (a - b).norm_squared())
                    .sum();
                let converged = last_sse.is_finite() && last_sse - sse <= 1e-12 * last_sse;
                if options.align == Align::None || converged {
                    break;
                }
                last_sse = sse;
                xf = estimate_alignment(options.align, &src, &targets)?;
            }
            let errors = src
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let q = xf.apply(p);
                    let c = closest_on_polyline(&q, &line).unwrap_or(q);
                    (i, (q - c).norm())
                })
                .collect();
            finish(errors, xf)
        }
    }
}

fn finish(errors: Vec<(usize, f64)>, xf: Similarity) -> Result<Comparison, CompareError> {
    let values: Vec<f64> = errors.iter().map(|e| e.1).collect();
    let stats = Stats::of(&values).ok_or(CompareError::NoPairs { max_dt_s: 0.0 })?;
    Ok(Comparison {
        stats,
        reference_from_estimate: xf,
        errors,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::UnitQuaternion;

    fn traj(ts: &[f64], f: impl Fn(f64) -> Point3<f64>) -> Vec<TimedPosition> {
        ts.iter()
            .map(|&t| TimedPosition {
                t_s: t,
                position_m: f(t),
            })
            .collect()
    }

    fn curve(t: f64) -> Point3<f64> {
        Point3::new(t.cos(), (2.0 * t).sin(), 0.3 * t)
    }

    #[test]
    fn stats_follow_evo_definitions() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 6.0]).expect("stats");
        assert_eq!(s.n, 4);
        assert_eq!(s.mean_m, 3.0);
        assert_eq!(s.median_m, 2.5);
        assert_eq!(s.sse_m2, 50.0);
        assert!((s.rmse_m - 12.5f64.sqrt()).abs() < 1e-15);
        // Population std: sqrt(((-2)² + (-1)² + 0 + 3²) / 4).
        assert!((s.std_m - 3.5f64.sqrt()).abs() < 1e-15);
        assert_eq!((s.min_m, s.max_m), (1.0, 6.0));
        assert!(Stats::of(&[]).is_none());
    }

    #[test]
    fn time_matching_is_evos() {
        type Case<'a> = (&'a [f64], &'a [f64], f64, &'a [(usize, usize)]);
        let cases: &[Case] = &[
            (
                &[0.0, 1.0, 2.0],
                &[0.0, 0.5, 1.004, 1.996],
                0.01,
                &[(0, 0), (1, 2), (2, 3)],
            ),
            // Ties go to the earlier stamp, as numpy's argmin does.
            (&[1.0], &[0.75, 1.25], 0.5, &[(0, 0)]),
            (&[1.0, 5.0], &[0.0, 2.0], 0.01, &[]),
            (&[3.0], &[0.0, 1.0, 2.995], 0.01, &[(0, 2)]),
        ];
        for (short, long, max_dt, want) in cases {
            assert_eq!(
                match_by_time(short, long, *max_dt),
                *want,
                "{short:?} {long:?}"
            );
        }
    }

    #[test]
    fn se3_alignment_removes_a_rigid_offset() {
        let ts: Vec<f64> = (0..200).map(|i| i as f64 * 0.01).collect();
        let reference = traj(&ts, curve);
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3);
        let t = Vector3::new(0.5, -1.0, 2.0);
        let estimate: Vec<TimedPosition> = reference
            .iter()
            .step_by(2)
            .map(|p| TimedPosition {
                t_s: p.t_s,
                position_m: q * p.position_m + t,
            })
            .collect();
        let options = CompareOptions {
            align: Align::Se3,
            ..Default::default()
        };
        let c = compare(&reference, &estimate, &options).expect("compare");
        assert_eq!(c.stats.n, 100);
        assert!(c.stats.max_m < 1e-9);
        let unaligned =
            compare(&reference, &estimate, &CompareOptions::default()).expect("compare");
        assert!(unaligned.stats.min_m > 0.5);
        // A pure offset: shift recovers it, and sim3 a scale.
        let shifted: Vec<TimedPosition> = reference
            .iter()
            .map(|p| TimedPosition {
                t_s: p.t_s,
                position_m: p.position_m + t,
            })
            .collect();
        let options = CompareOptions {
            align: Align::Shift,
            ..Default::default()
        };
        let c = compare(&reference, &shifted, &options).expect("compare");
        assert!(c.stats.max_m < 1e-12);
        assert!((c.reference_from_estimate.translation + t).norm() < 1e-12);
        let scaled: Vec<TimedPosition> = reference
            .iter()
            .map(|p| TimedPosition {
                t_s: p.t_s,
                position_m: Point3::from(p.position_m.coords * 0.5),
            })
            .collect();
        let options = CompareOptions {
            align: Align::Sim3,
            ..Default::default()
        };
        let c = compare(&reference, &scaled, &options).expect("compare");
        assert!((c.reference_from_estimate.scale - 2.0).abs() < 1e-9);
    }

    #[test]
    fn point_to_segment_ignores_sampling_and_speed() {
        // The same path sampled at another rate and time base: point-to-segment sees no error
        // (up to the chord error of the reference polyline).
        let ts: Vec<f64> = (0..=400).map(|i| i as f64 * 0.005).collect();
        let reference = traj(&ts, curve);
        let ts2: Vec<f64> = (0..=130).map(|i| i as f64 * 0.0153).collect();
        let estimate: Vec<TimedPosition> = traj(&ts2, curve)
            .into_iter()
            .map(|p| TimedPosition {
                t_s: p.t_s * 3.0 + 100.0,
                ..p
            })
            .collect();
        let options = CompareOptions {
            assoc: Assoc::Nearest,
            ..Default::default()
        };
        let c = compare(&reference, &estimate, &options).expect("compare");
        assert_eq!(c.stats.n, estimate.len());
        assert!(c.stats.max_m < 1e-4, "{:?}", c.stats);
        // By time the two do not associate at all.
        assert!(matches!(
            compare(&reference, &estimate, &CompareOptions::default()),
            Err(CompareError::NoPairs { .. })
        ));
        // With an offset, the ICP-like shift alignment finds it.
        let moved: Vec<TimedPosition> = estimate
            .iter()
            .map(|p| TimedPosition {
                t_s: p.t_s,
                position_m: p.position_m + Vector3::new(0.02, -0.01, 0.005),
            })
            .collect();
        let options = CompareOptions {
            assoc: Assoc::Nearest,
            align: Align::Shift,
            ..Default::default()
        };
        let c = compare(&reference, &moved, &options).expect("compare");
        assert!(c.stats.rmse_m < 1e-3, "{:?}", c.stats);
    }

    #[test]
    fn parses_names() {
        assert_eq!("sim3".parse::<Align>(), Ok(Align::Sim3));
        assert!("affine".parse::<Align>().is_err());
        assert_eq!("nearest".parse::<Assoc>(), Ok(Assoc::Nearest));
        assert_eq!(Align::Se3.to_string(), "se3");
    }
}
