//! Rigid and similarity transforms between corresponding point sets (Umeyama 1991).
//!
//! The same estimator serves camera calibration (marker-wand correspondences) and trajectory
//! alignment (evo's `-a` and `-as`): it follows evo's `umeyama_alignment` step for step so that
//! comparisons reproduce evo's numbers.

use thiserror::Error;

use crate::math::{Matrix3, Point3, Rotation3, Vector3};

/// Why a transform could not be estimated.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum RigidError {
    #[error("need at least {need} point pairs, got {got}")]
    TooFewPoints { need: usize, got: usize },
    #[error("the two point sets differ in length ({0} vs {1})")]
    LengthMismatch(usize, usize),
    #[error("the source points are all at one place (or on one line)")]
    Degenerate,
    #[error(
        "no transform is shared by three or more point pairs (best consensus: {inliers} pairs)"
    )]
    NoConsensus { inliers: usize },
}

/// A similarity transform `dst ≈ scale · rotation · src + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    pub scale: f64,
}

impl Similarity {
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords * self.scale + self.translation)
    }
}

/// Least-squares rotation, translation and (with `with_scale`) scale mapping `src` onto `dst`.
pub fn umeyama(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    with_scale: bool,
) -> Result<Similarity, RigidError> {
    if src.len() != dst.len() {
        return Err(RigidError::LengthMismatch(src.len(), dst.len()));
    }
    let n = src.len();
    if n < 3 {
        return Err(RigidError::TooFewPoints { need: 3, got: n });
    }
    let nf = n as f64;
    let mean_src: Vector3<f64> = src.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nf;
    let mean_dst: Vector3<f64> = dst.iter().map(|p| p.coords).sum::<Vector3<f64>>() / nf;
    let mut sigma_src = 0.0;
    let mut cov = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        let xs = s.coords - mean_src;
        let xd = d.coords - mean_dst;
        sigma_src += xs.norm_squared();
        cov += xd * xs.transpose();
    }
    sigma_src /= nf;
    cov /= nf;
    if sigma_src <= f64::EPSILON {
        return Err(RigidError::Degenerate);
    }
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(RigidError::Degenerate);
    };
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    // nalgebra sorts singular values in descending order, as numpy does, so the sign fix lands
    // on the smallest one.
    let r = u * s * v_t;
    let scale = if with_scale {
        (Matrix3::from_diagonal(&svd.singular_values) * s).trace() / sigma_src
    } else {
        1.0
    };
    let translation = mean_dst - r * mean_src * scale;
    Ok(Similarity {
        rotation: Rotation3::from_matrix_unchecked(r),
        translation,
        scale,
    })
}

/// Weighted least-squares rotation and translation mapping `src` onto `dst`: minimises
/// `Σ wᵢ ‖R·srcᵢ + t − dstᵢ‖²` (Umeyama's rigid case with weights, no scale). Weights must be
/// finite and non-negative with at least three positive.
pub fn umeyama_weighted(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: &[f64],
) -> Result<Similarity, RigidError> {
    if src.len() != dst.len() || src.len() != weights.len() {
        return Err(RigidError::LengthMismatch(
            src.len(),
            dst.len().min(weights.len()),
        ));
    }
    let used = weights
        .iter()
        .filter(|w| **w > 0.0 && w.is_finite())
        .count();
    if used < 3 {
        return Err(RigidError::TooFewPoints { need: 3, got: used });
    }
    let w: Vec<f64> = weights
        .iter()
        .map(|w| if w.is_finite() { w.max(0.0) } else { 0.0 })
        .collect();
    let total: f64 = w.iter().sum();
    let mean_src: Vector3<f64> = src
        .iter()
        .zip(&w)
        .map(|(p, w)| p.coords * *w)
        .sum::<Vector3<f64>>()
        / total;
    let mean_dst: Vector3<f64> = dst
        .iter()
        .zip(&w)
        .map(|(p, w)| p.coords * *w)
        .sum::<Vector3<f64>>()
        / total;
    let mut spread = 0.0;
    let mut cov = Matrix3::zeros();
    for ((s, d), w) in src.iter().zip(dst).zip(&w) {
        let xs = s.coords - mean_src;
        let xd = d.coords - mean_dst;
        spread += w * xs.norm_squared();
        cov += xd * xs.transpose() * *w;
    }
    if spread / total <= f64::EPSILON {
        return Err(RigidError::Degenerate);
    }
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(RigidError::Degenerate);
    };
    // Points on one line leave the rotation about that line free.
    if svd.singular_values[1] <= 1e-12 * svd.singular_values[0].max(f64::MIN_POSITIVE) {
        return Err(RigidError::Degenerate);
    }
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * v_t;
    Ok(Similarity {
        rotation: Rotation3::from_matrix_unchecked(r),
        translation: mean_dst - r * mean_src,
        scale: 1.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::UnitQuaternion;
    use nalgebra::Quaternion;

    fn bunny() -> Vec<Point3<f64>> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/data/registration/bun0.pcd"
        );
        let text = std::fs::read_to_string(path).expect("bun0.pcd from ../shared/data");
        let data = text.split("DATA ascii").nth(1).expect("ascii PCD");
        data.lines()
            .filter_map(|l| {
                let v: Vec<f64> = l
                    .split_whitespace()
                    .take(3)
                    .map(|c| c.parse().expect("number"))
                    .collect();
                (v.len() == 3).then(|| Point3::new(v[0], v[1], v[2]))
            })
            .collect()
    }

    #[test]
    fn recovers_pcl_svd_test_transform_on_the_bunny() {
        let src = bunny();
        assert_eq!(src.len(), 397);
        let q = UnitQuaternion::from_quaternion(Quaternion::new(0.9, 0.1, -0.25, 0.15));
        let t = Vector3::new(0.5, -2.0, 1.0);
        let dst: Vec<Point3<f64>> = src.iter().map(|p| q * p + t).collect();
        let est = umeyama(&src, &dst, false).expect("estimate");
        let q_est = UnitQuaternion::from_rotation_matrix(&est.rotation);
        assert!(q_est.angle_to(&q) < 1e-6, "{q_est} vs {q}");
        assert!((est.translation - t).norm() < 1e-6);
        assert_eq!(est.scale, 1.0);
        for c in [q.w - q_est.w, q.i - q_est.i, q.j - q_est.j, q.k - q_est.k] {
            assert!(c.abs() < 1e-6);
        }
    }

    #[test]
    fn recovers_scale_and_handles_reflection_risk() {
        let src = bunny();
        let q = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.5);
        let t = Vector3::new(-0.1, 0.2, 3.0);
        let dst: Vec<Point3<f64>> = src.iter().map(|p| q * p * 2.5 + t).collect();
        let est = umeyama(&src, &dst, true).expect("estimate");
        assert!((est.scale - 2.5).abs() < 1e-9);
        for (s, d) in src.iter().zip(&dst) {
            assert!((est.apply(s) - d).norm() < 1e-9);
        }
        assert!((est.rotation.matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_input() {
        let p = Point3::new(1.0, 2.0, 3.0);
        assert_eq!(
            umeyama(&[p, p], &[p, p], false),
            Err(RigidError::TooFewPoints { need: 3, got: 2 })
        );
        assert_eq!(
            umeyama(&[p, p, p], &[p, p, p], false),
            Err(RigidError::Degenerate)
        );
        assert_eq!(
            umeyama(&[p, p, p], &[p, p], false),
            Err(RigidError::LengthMismatch(3, 2))
        );
    }
}
