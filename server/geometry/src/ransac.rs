//! RANSAC around Umeyama/Kabsch: a rigid (or similarity) transform from point pairs of which some
//! are wrong (a marker matched to a reflection, a time step where two cameras saw different
//! things), and the seeded random numbers that every RANSAC in this crate draws from.

use crate::math::Point3;
use crate::rigid::{RigidError, Similarity, umeyama};

/// A small deterministic random generator (SplitMix64): RANSAC must give the same answer on
/// every run for the same seed, and this crate takes no dependency for a dozen lines.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform index in `0..n` (`n` > 0).
    pub fn below(&mut self, n: usize) -> usize {
        // Multiply-shift: unbiased enough for sampling and free of a division.
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// `K` distinct indices in `0..n` (`n` ≥ `K`).
    pub fn distinct<const K: usize>(&mut self, n: usize) -> [usize; K] {
        let mut out = [0; K];
        let mut filled = 0;
        while filled < K {
            let i = self.below(n);
            if !out[..filled].contains(&i) {
                out[filled] = i;
                filled += 1;
            }
        }
        out
    }
}

/// How RANSAC searches.
#[derive(Clone, Debug)]
pub struct RansacOptions {
    /// A pair is an inlier when the transformed source point lies within this distance of its
    /// destination point, metres.
    pub inlier_threshold_m: f64,
    /// Upper bound on the number of minimal samples drawn.
    pub max_iterations: usize,
    /// Stop early once the chance of having missed an all-inlier sample falls below
    /// `1 − confidence`.
    pub confidence: f64,
    /// Estimate a scale as well (a similarity transform), or keep it at 1 (rigid).
    pub with_scale: bool,
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            inlier_threshold_m: 0.01,
            max_iterations: 2000,
            confidence: 0.999,
            with_scale: false,
            seed: 0x8A45_AC00,
        }
    }
}

/// The consensus RANSAC found, refitted on all its inliers.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacFit {
    /// Maps source points onto destination points: `dst ≈ transform.apply(src)`.
    pub transform: Similarity,
    /// Indices of the inlier pairs, ascending.
    pub inliers: Vec<usize>,
    /// RMS distance of the inlier pairs after the refit, metres.
    pub rmse_m: f64,
    /// Minimal samples drawn.
    pub iterations: usize,
}

fn inliers_of(
    t: &Similarity,
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    threshold_m: f64,
) -> (Vec<usize>, f64) {
    let thr2 = threshold_m * threshold_m;
    let mut inliers = Vec::new();
    // MSAC score: inliers cost their squared residual, outliers the threshold, so between two
    // samples with as many inliers the tighter one wins.
    let mut cost = 0.0;
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let r2 = (t.apply(s) - d).norm_squared();
        if r2 <= thr2 {
            inliers.push(i);
            cost += r2;
        } else {
            cost += thr2;
        }
    }
    (inliers, cost)
}

/// True when three points span too little area to fix a rotation.
fn nearly_collinear(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>, scale_m: f64) -> bool {
    let area2 = (b - a).cross(&(c - a)).norm();
    area2 <= (scale_m * scale_m) * 1e-6
}

/// Robust Umeyama: the transform mapping `src[i]` onto `dst[i]` that most pairs agree with.
///
/// Draws minimal samples of three pairs (skipping nearly collinear ones), scores each candidate
/// by MSAC, refits the best on its inliers twice (the inlier set can grow after a refit), and
/// fails with [`RigidError::NoConsensus`] when fewer than three pairs agree.
pub fn ransac_umeyama(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    options: &RansacOptions,
) -> Result<RansacFit, RigidError> {
    if src.len() != dst.len() {
        return Err(RigidError::LengthMismatch(src.len(), dst.len()));
    }
    let n = src.len();
    if n < 3 {
        return Err(RigidError::TooFewPoints { need: 3, got: n });
    }
    let extent_m = {
        let mean = src
            .iter()
            .map(|p| p.coords)
            .sum::<crate::math::Vector3<f64>>()
            / n as f64;
        (src.iter()
            .map(|p| (p.coords - mean).norm_squared())
            .sum::<f64>()
            / n as f64)
            .sqrt()
    };
    if extent_m <= f64::EPSILON {
        return Err(RigidError::Degenerate);
    }
    let mut rng = SplitMix64::new(options.seed);
    let mut best: Option<(Vec<usize>, f64)> = None;
    let mut needed = options.max_iterations.max(1);
    let mut iterations = 0;
    let mut degenerate_draws = 0;
    while iterations < needed && degenerate_draws < 10 * options.max_iterations.max(1) {
        let [a, b, c] = rng.distinct::<3>(n);
        if nearly_collinear(&src[a], &src[b], &src[c], extent_m)
            || nearly_collinear(&dst[a], &dst[b], &dst[c], extent_m)
        {
            degenerate_draws += 1;
            continue;
        }
        iterations += 1;
        let Ok(t) = umeyama(
            &[src[a], src[b], src[c]],
            &[dst[a], dst[b], dst[c]],
            options.with_scale,
        ) else {
            continue;
        };
        let (inliers, cost) = inliers_of(&t, src, dst, options.inlier_threshold_m);
        let better = match &best {
            None => true,
            Some((_, best_cost)) => cost < *best_cost,
        };
        if better {
            let w = inliers.len() as f64 / n as f64;
            best = Some((inliers, cost));
            // The standard adaptive bound on the samples still needed.
            let p_fail = 1.0 - w.powi(3);
            if p_fail <= f64::EPSILON {
                needed = iterations;
            } else {
                let k = (1.0 - options.confidence).ln() / p_fail.ln();
                if k.is_finite() {
                    needed = needed.min((k.ceil() as usize).max(1));
                }
            }
        }
    }
    let Some((mut inliers, _)) = best else {
        return Err(RigidError::Degenerate);
    };
    let mut transform = None;
    for _ in 0..2 {
        if inliers.len() < 3 {
            break;
        }
        let s: Vec<Point3<f64>> = inliers.iter().map(|&i| src[i]).collect();
        let d: Vec<Point3<f64>> = inliers.iter().map(|&i| dst[i]).collect();
        let t = umeyama(&s, &d, options.with_scale)?;
        inliers = inliers_of(&t, src, dst, options.inlier_threshold_m).0;
        transform = Some(t);
    }
    let (Some(transform), true) = (transform, inliers.len() >= 3) else {
        return Err(RigidError::NoConsensus {
            inliers: inliers.len(),
        });
    };
    let rmse_m = (inliers
        .iter()
        .map(|&i| (transform.apply(&src[i]) - dst[i]).norm_squared())
        .sum::<f64>()
        / inliers.len() as f64)
        .sqrt();
    Ok(RansacFit {
        transform,
        inliers,
        rmse_m,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{UnitQuaternion, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(0.5..2.5),
                )
            })
            .collect()
    }

    /// `dst = scale · R · src + t` with Gaussian noise, and a fraction of pairs replaced by
    /// points anywhere in the room.
    fn corrupt(
        src: &[Point3<f64>],
        q: UnitQuaternion<f64>,
        t: Vector3<f64>,
        scale: f64,
        noise_m: f64,
        outlier_fraction: f64,
    ) -> (Vec<Point3<f64>>, Vec<bool>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let normal = Normal::new(0.0, noise_m.max(1e-300)).expect("sigma");
        let mut is_outlier = Vec::new();
        let dst = src
            .iter()
            .map(|p| {
                if rng.random::<f64>() < outlier_fraction {
                    is_outlier.push(true);
                    Point3::new(
                        rng.random_range(-3.0..3.0),
                        rng.random_range(-3.0..3.0),
                        rng.random_range(-3.0..3.0),
                    )
                } else {
                    is_outlier.push(false);
                    let noise = Vector3::from_fn(|_, _| normal.sample(&mut rng));
                    Point3::from(q * p.coords * scale + t + noise)
                }
            })
            .collect();
        (dst, is_outlier)
    }

    #[test]
    fn recovers_a_rigid_transform_through_forty_percent_outliers() {
        let src = cloud(200, 1);
        let q = UnitQuaternion::from_euler_angles(0.4, -0.7, 2.0);
        let t = Vector3::new(0.3, -1.2, 0.8);
        let (dst, is_outlier) = corrupt(&src, q, t, 1.0, 0.002, 0.4);
        let options = RansacOptions {
            inlier_threshold_m: 0.01,
            ..RansacOptions::default()
        };
        let fit = ransac_umeyama(&src, &dst, &options).expect("fit");
        let q_est = UnitQuaternion::from_rotation_matrix(&fit.transform.rotation);
        assert!(q_est.angle_to(&q).to_degrees() < 0.2, "{q_est} vs {q}");
        assert!((fit.transform.translation - t).norm() < 0.003);
        // Every inlier it keeps is a true inlier, and it keeps nearly all of them.
        let true_inliers = is_outlier.iter().filter(|o| !**o).count();
        assert!(fit.inliers.iter().all(|&i| !is_outlier[i]));
        assert!(fit.inliers.len() as f64 >= 0.97 * true_inliers as f64);
        assert!(fit.rmse_m < 0.006, "{}", fit.rmse_m);
        // Plain Umeyama on the same pairs is far off: the outliers matter.
        let plain = umeyama(&src, &dst, false).expect("plain");
        assert!((plain.translation - t).norm() > 0.05);
        // Deterministic for a seed.
        assert_eq!(ransac_umeyama(&src, &dst, &options).expect("again"), fit);
    }

    #[test]
    fn recovers_scale_when_asked() {
        let src = cloud(100, 2);
        let q = UnitQuaternion::from_euler_angles(-0.2, 0.1, -1.0);
        let t = Vector3::new(-0.5, 0.0, 0.25);
        let (dst, _) = corrupt(&src, q, t, 1.7, 0.0, 0.3);
        let options = RansacOptions {
            with_scale: true,
            inlier_threshold_m: 1e-6,
            ..RansacOptions::default()
        };
        let fit = ransac_umeyama(&src, &dst, &options).expect("fit");
        assert!((fit.transform.scale - 1.7).abs() < 1e-9);
        assert!((fit.transform.translation - t).norm() < 1e-9);
        assert!(fit.rmse_m < 1e-9);
        // Without scale no rigid transform explains the pairs at that threshold.
        let rigid = ransac_umeyama(
            &src,
            &dst,
            &RansacOptions {
                with_scale: false,
                ..options
            },
        );
        assert!(
            matches!(rigid, Err(RigidError::NoConsensus { .. })),
            "{rigid:?}"
        );
    }

    #[test]
    fn rejects_bad_input() {
        let p = Point3::new(0.0, 0.0, 1.0);
        let o = RansacOptions::default();
        assert_eq!(
            ransac_umeyama(&[p, p], &[p, p], &o),
            Err(RigidError::TooFewPoints { need: 3, got: 2 })
        );
        assert_eq!(
            ransac_umeyama(&[p, p, p], &[p], &o),
            Err(RigidError::LengthMismatch(3, 1))
        );
        assert_eq!(
            ransac_umeyama(&[p; 5], &[p; 5], &o),
            Err(RigidError::Degenerate)
        );
        // Collinear points fix no rotation.
        let line: Vec<Point3<f64>> = (0..10)
            .map(|i| Point3::new(f64::from(i), 0.0, 0.0))
            .collect();
        assert_eq!(
            ransac_umeyama(&line, &line, &o),
            Err(RigidError::Degenerate)
        );
    }

    #[test]
    fn splitmix_draws_distinct_indices_in_range() {
        let mut rng = SplitMix64::new(3);
        for _ in 0..1000 {
            let [a, b, c] = rng.distinct::<3>(4);
            assert!(a < 4 && b < 4 && c < 4);
            assert!(a != b && b != c && a != c);
        }
    }
}
