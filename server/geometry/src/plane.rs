//! Planes in 3-D: least-squares fits (PCA of the points), RANSAC fits that ignore what is not on
//! the plane (a floor under boxes and legs), and the booth frame a floor plane defines.

use thiserror::Error;

use crate::math::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use crate::ransac::SplitMix64;

/// Why a plane could not be fitted.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum PlaneError {
    #[error("need at least 3 points for a plane, got {0}")]
    TooFewPoints(usize),
    #[error("the points do not span a plane (all on one line or at one place)")]
    Degenerate,
    #[error("no plane holds {needed} or more points within the threshold (best: {best})")]
    NoConsensus { needed: usize, best: usize },
}

/// The plane `normal · p + offset_m = 0`, with a unit normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset_m: f64,
}

impl Plane {
    /// The plane through `point` with normal `normal` (normalised here).
    pub fn through(point: &Point3<f64>, normal: &Vector3<f64>) -> Option<Self> {
        let n = normal.try_normalize(f64::EPSILON)?;
        Some(Self {
            normal: n,
            offset_m: -n.dot(&point.coords),
        })
    }

    /// Signed distance of `p` from the plane, positive on the side the normal points to, metres.
    pub fn signed_distance_m(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.offset_m
    }

    /// The foot of the perpendicular from `p`.
    pub fn project(&self, p: &Point3<f64>) -> Point3<f64> {
        p - self.normal * self.signed_distance_m(p)
    }

    /// The same plane with its normal turned to point the other way.
    pub fn flipped(&self) -> Self {
        Self {
            normal: -self.normal,
            offset_m: -self.offset_m,
        }
    }
}

/// A fitted plane with the points it explains.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneFit {
    pub plane: Plane,
    /// Indices of the points within the threshold (all points for a least-squares fit).
    pub inliers: Vec<usize>,
    /// RMS distance of the inliers from the plane, metres.
    pub rmse_m: f64,
}

/// Least-squares plane (total least squares: the normal is the direction of least spread).
pub fn fit_plane(points: &[Point3<f64>]) -> Result<PlaneFit, PlaneError> {
    let (plane, rmse_m) = fit_plane_indices(points, (0..points.len()).collect::<Vec<_>>().iter())?;
    Ok(PlaneFit {
        plane,
        inliers: (0..points.len()).collect(),
        rmse_m,
    })
}

fn fit_plane_indices<'a>(
    points: &[Point3<f64>],
    indices: impl Iterator<Item = &'a usize> + Clone,
) -> Result<(Plane, f64), PlaneError> {
    let n = indices.clone().count();
    if n < 3 {
        return Err(PlaneError::TooFewPoints(n));
    }
    let mean = indices
        .clone()
        .map(|&i| points[i].coords)
        .sum::<Vector3<f64>>()
        / n as f64;
    let mut cov = Matrix3::zeros();
    for &i in indices {
        let d = points[i].coords - mean;
        cov += d * d.transpose();
    }
    cov /= n as f64;
    let eig = cov.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    // A plane needs two directions of real spread; one alone is a line.
    if eig.eigenvalues[order[1]] <= 1e-12 * eig.eigenvalues[order[2]].max(f64::MIN_POSITIVE) {
        return Err(PlaneError::Degenerate);
    }
    let normal = eig.eigenvectors.column(order[0]).into_owned();
    let plane = Plane::through(&Point3::from(mean), &normal).ok_or(PlaneError::Degenerate)?;
    Ok((plane, eig.eigenvalues[order[0]].max(0.0).sqrt()))
}

/// How a RANSAC plane fit searches.
#[derive(Clone, Debug)]
pub struct PlaneRansacOptions {
    /// A point is on the plane when it lies within this distance, metres.
    pub threshold_m: f64,
    pub max_iterations: usize,
    /// Fewest inliers a plane must have to be accepted.
    pub min_inliers: usize,
    pub seed: u64,
    /// When set, only planes whose normal lies within this angle (radians) of this direction,
    /// either way round, are hypotheses: a floor is sought near "up", not the biggest wall.
    pub normal_near: Option<(Vector3<f64>, f64)>,
}

impl Default for PlaneRansacOptions {
    fn default() -> Self {
        Self {
            threshold_m: 0.01,
            max_iterations: 500,
            min_inliers: 3,
            seed: 0x91A7_E000,
            normal_near: None,
        }
    }
}

/// The plane most points lie on: RANSAC over three-point samples, then a least-squares refit on
/// the inliers (twice: the refitted plane can gather more).
pub fn fit_plane_ransac(
    points: &[Point3<f64>],
    options: &PlaneRansacOptions,
) -> Result<PlaneFit, PlaneError> {
    let n = points.len();
    if n < 3 {
        return Err(PlaneError::TooFewPoints(n));
    }
    let inliers_of = |plane: &Plane| -> Vec<usize> {
        (0..n)
            .filter(|&i| plane.signed_distance_m(&points[i]).abs() <= options.threshold_m)
            .collect()
    };
    let near = options
        .normal_near
        .and_then(|(d, angle)| Some((d.try_normalize(f64::EPSILON)?, angle.cos())));
    let accepts = |plane: &Plane| near.is_none_or(|(d, cos)| plane.normal.dot(&d).abs() >= cos);
    let mut rng = SplitMix64::new(options.seed);
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..options.max_iterations.max(1) {
        let [a, b, c] = rng.distinct::<3>(n);
        let normal = (points[b] - points[a]).cross(&(points[c] - points[a]));
        let Some(plane) = Plane::through(&points[a], &normal) else {
            continue;
        };
        if !accepts(&plane) {
            continue;
        }
        let count = (0..n)
            .filter(|&i| plane.signed_distance_m(&points[i]).abs() <= options.threshold_m)
            .count();
        if best.is_none_or(|(_, c)| count > c) {
            best = Some((plane, count));
        }
    }
    let Some((mut plane, _)) = best else {
        return Err(PlaneError::Degenerate);
    };
    let mut inliers = inliers_of(&plane);
    let mut rmse_m = 0.0;
    for _ in 0..2 {
        if inliers.len() < options.min_inliers.max(3) {
            break;
        }
        let (p, _) = fit_plane_indices(points, inliers.iter())?;
        // Keep the RANSAC plane's orientation so repeated fits do not flip at random.
        plane = if p.normal.dot(&plane.normal) < 0.0 {
            p.flipped()
        } else {
            p
        };
        inliers = inliers_of(&plane);
        rmse_m = (inliers
            .iter()
            .map(|&i| plane.signed_distance_m(&points[i]).powi(2))
            .sum::<f64>()
            / inliers.len().max(1) as f64)
            .sqrt();
    }
    if inliers.len() < options.min_inliers.max(3) {
        return Err(PlaneError::NoConsensus {
            needed: options.min_inliers.max(3),
            best: inliers.len(),
        });
    }
    Ok(PlaneFit {
        plane,
        inliers,
        rmse_m,
    })
}

/// A floor candidate must hold at least 1 / this of the largest candidate's points.
const FLOOR_SHARE_OF_LARGEST: usize = 4;

/// The floor under `points`: of the planes within `options.normal_near` (set it to "up" and the
/// largest tilt to accept) holding `options.min_inliers` points or more and at least a quarter
/// as many as the largest of them, the lowest along `up`.
///
/// Planes are found one after the other by [`fit_plane_ransac`], each on the points the earlier
/// ones did not explain (at most `max_planes`), so a table top or a part above the floor is
/// passed over even when it is larger in the clouds. The returned inliers index `points`.
pub fn fit_floor(
    points: &[Point3<f64>],
    up: &Vector3<f64>,
    max_planes: usize,
    options: &PlaneRansacOptions,
) -> Result<PlaneFit, PlaneError> {
    let up = up
        .try_normalize(f64::EPSILON)
        .ok_or(PlaneError::Degenerate)?;
    let mut remaining: Vec<usize> = (0..points.len()).collect();
    let mut candidates: Vec<(f64, PlaneFit)> = Vec::new();
    let mut first_error = None;
    for k in 0..max_planes.max(1) {
        let subset: Vec<Point3<f64>> = remaining.iter().map(|&i| points[i]).collect();
        let fit = match fit_plane_ransac(
            &subset,
            &PlaneRansacOptions {
                seed: options.seed.wrapping_add(k as u64),
                ..options.clone()
            },
        ) {
            Ok(fit) => fit,
            Err(e) => {
                first_error.get_or_insert(e);
                break;
            }
        };
        let plane = if fit.plane.normal.dot(&up) < 0.0 {
            fit.plane.flipped()
        } else {
            fit.plane
        };
        // Height of the plane along up: a point on it is −offset·normal.
        let height_m = -plane.offset_m * plane.normal.dot(&up);
        let inliers: Vec<usize> = fit.inliers.iter().map(|&j| remaining[j]).collect();
        let explained: std::collections::BTreeSet<usize> = inliers.iter().copied().collect();
        remaining.retain(|i| !explained.contains(i));
        candidates.push((
            height_m,
            PlaneFit {
                plane,
                inliers,
                rmse_m: fit.rmse_m,
            },
        ));
        if remaining.len() < options.min_inliers.max(3) {
            break;
        }
    }
    // Large planes only: a few hundred points left over from the floor's noisy far edge can
    // line up into a "plane" below it.
    let largest = candidates
        .iter()
        .map(|(_, f)| f.inliers.len())
        .max()
        .unwrap_or(0);
    let lowest = candidates
        .into_iter()
        .filter(|(_, f)| f.inliers.len() * FLOOR_SHARE_OF_LARGEST >= largest)
        .min_by(|a, b| a.0.total_cmp(&b.0));
    match (lowest, first_error) {
        (Some((_, fit)), _) => Ok(fit),
        (None, Some(e)) => Err(e),
        (None, None) => Err(PlaneError::TooFewPoints(points.len())),
    }
}

/// The booth frame a floor defines: z along the floor's normal (turned towards `up_hint`), the
/// origin at `origin`'s foot on the floor, x along `x_hint` projected onto the floor.
///
/// The floor plane, the origin and the hints are given in some frame F (a camera's, typically);
/// the result is `f_from_booth`, so `booth_from_f = result.inverse()`. Returns `None` when
/// `x_hint` is (nearly) along the normal.
pub fn f_from_booth_on_floor(
    floor: &Plane,
    origin: &Point3<f64>,
    x_hint: &Vector3<f64>,
    up_hint: &Vector3<f64>,
) -> Option<Isometry3<f64>> {
    let z = if floor.normal.dot(up_hint) < 0.0 {
        -floor.normal
    } else {
        floor.normal
    };
    let x = (x_hint - z * z.dot(x_hint)).try_normalize(1e-9)?;
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let o = floor.project(origin);
    Some(Isometry3::from_parts(
        Translation3::from(o.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    /// Points on the plane through `c` with unit normal `n`, with Gaussian noise of `sigma_m`
    /// along the normal.
    fn noisy_plane(
        c: Point3<f64>,
        n: Vector3<f64>,
        count: usize,
        sigma_m: f64,
    ) -> Vec<Point3<f64>> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let normal = Normal::new(0.0, sigma_m).expect("sigma");
        let u = n.cross(&Vector3::x()).normalize();
        let v = n.cross(&u);
        (0..count)
            .map(|_| {
                c + u * rng.random_range(-1.0..1.0)
                    + v * rng.random_range(-1.0..1.0)
                    + n * normal.sample(&mut rng)
            })
            .collect()
    }

    #[test]
    fn least_squares_fit_recovers_the_plane_and_its_noise() {
        let n = Vector3::new(0.1, -0.3, 1.0).normalize();
        let c = Point3::new(0.2, 0.5, 1.5);
        let pts = noisy_plane(c, n, 2000, 0.002);
        let fit = fit_plane(&pts).expect("fit");
        assert!(fit.plane.normal.dot(&n).abs() > (0.05f64).to_radians().cos());
        assert!(fit.plane.signed_distance_m(&c).abs() < 2e-4);
        assert!((fit.rmse_m - 0.002).abs() < 2e-4, "{}", fit.rmse_m);
        assert_eq!(fit.inliers.len(), 2000);
    }

    #[test]
    fn ransac_fit_finds_the_floor_under_clutter() {
        // A floor at z = 0 (1000 points) and a box and random clutter above it (800 points).
        let mut pts = noisy_plane(Point3::origin(), Vector3::z(), 1000, 0.003);
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for _ in 0..800 {
            pts.push(Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.05..1.0),
            ));
        }
        let options = PlaneRansacOptions {
            threshold_m: 0.01,
            min_inliers: 500,
            ..PlaneRansacOptions::default()
        };
        let fit = fit_plane_ransac(&pts, &options).expect("floor");
        assert!(fit.plane.normal.z.abs() > (0.5f64).to_radians().cos());
        assert!(fit.plane.offset_m.abs() < 0.001);
        assert!(fit.inliers.iter().filter(|&&i| i < 1000).count() >= 990);
        assert!(fit.inliers.iter().filter(|&&i| i >= 1000).count() < 20);
        // Least squares over everything is pulled off by the clutter.
        let plain = fit_plane(&pts).expect("fit");
        assert!(plain.plane.offset_m.abs() > 0.05 || plain.plane.normal.z.abs() < 0.99);
        // Asking for more inliers than the floor has fails with the count it found.
        let err = fit_plane_ransac(
            &pts,
            &PlaneRansacOptions {
                min_inliers: 1500,
                ..options
            },
        )
        .expect_err("too few");
        assert!(
            matches!(err, PlaneError::NoConsensus { needed: 1500, .. }),
            "{err}"
        );
    }

    #[test]
    fn floor_is_the_lowest_plane_near_up_not_the_largest() {
        // The floor (1000 points), a larger table top 0.7 m above it (1500) and a still larger
        // wall (2000), seen in a frame tilted 4° from the booth's; "up" is the tilted frame's z.
        let mut pts = noisy_plane(Point3::origin(), Vector3::z(), 1000, 0.003);
        pts.extend(noisy_plane(
            Point3::new(0.0, 0.0, 0.7),
            Vector3::z(),
            1500,
            0.003,
        ));
        pts.extend(noisy_plane(
            Point3::new(2.0, 0.0, 1.0),
            Vector3::x(),
            2000,
            0.003,
        ));
        let tilted_from_booth = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.05),
            UnitQuaternion::from_euler_angles(4f64.to_radians(), 0.0, 0.0),
        );
        let pts: Vec<Point3<f64>> = pts.iter().map(|p| tilted_from_booth * p).collect();
        let options = PlaneRansacOptions {
            threshold_m: 0.01,
            min_inliers: 500,
            normal_near: Some((Vector3::z(), 20f64.to_radians())),
            ..PlaneRansacOptions::default()
        };
        let fit = fit_floor(&pts, &Vector3::z(), 4, &options).expect("floor");
        let floor_normal = tilted_from_booth.transform_vector(&Vector3::z());
        assert!(fit.plane.normal.dot(&floor_normal) > (0.2f64).to_radians().cos());
        assert!(fit.inliers.iter().filter(|&&i| i < 1000).count() >= 990);
        assert!(fit.inliers.iter().filter(|&&i| i >= 1000).count() < 20);
        // The largest plane near up is the table; RANSAC alone finds it.
        let table = fit_plane_ransac(&pts, &options).expect("table");
        assert!(table.inliers.iter().filter(|&&i| i >= 1000).count() > 1400);
        // Nothing near up when only the wall is there.
        let wall: Vec<Point3<f64>> = pts[2500..].to_vec();
        assert!(fit_floor(&wall, &Vector3::z(), 4, &options).is_err());
    }

    #[test]
    fn degenerate_input_is_an_error() {
        let p = Point3::new(1.0, 2.0, 3.0);
        assert_eq!(fit_plane(&[p, p]), Err(PlaneError::TooFewPoints(2)));
        let line: Vec<Point3<f64>> = (0..10)
            .map(|i| Point3::new(f64::from(i), 0.0, 0.0))
            .collect();
        assert_eq!(fit_plane(&line), Err(PlaneError::Degenerate));
    }

    #[test]
    fn booth_frame_from_a_tilted_floor_seen_by_a_camera() {
        // A camera 2 m above the floor looking down 30° from horizontal: in its frame (y down),
        // the floor's normal is "up", i.e. −y tilted.
        let booth_from_camera_true = crate::math::look_at(
            &Point3::new(0.0, -2.0, 2.0),
            &Point3::new(0.0, 1.4641, 0.0),
            &Vector3::z(),
        );
        let camera_from_booth = booth_from_camera_true.inverse();
        let floor_pts: Vec<Point3<f64>> = noisy_plane(Point3::origin(), Vector3::z(), 500, 1e-9)
            .iter()
            .map(|p| camera_from_booth * p)
            .collect();
        let fit = fit_plane(&floor_pts).expect("fit");
        let up_in_camera = camera_from_booth.transform_vector(&Vector3::z());
        let x_in_camera = camera_from_booth.transform_vector(&Vector3::x());
        let origin_in_camera = camera_from_booth * Point3::new(0.0, 0.0, 0.3);
        let camera_from_floor =
            f_from_booth_on_floor(&fit.plane, &origin_in_camera, &x_in_camera, &up_in_camera)
                .expect("frame");
        let booth_from_camera = camera_from_floor.inverse();
        let err = booth_from_camera * booth_from_camera_true.inverse();
        assert!(err.rotation.angle() < 1e-6);
        assert!(err.translation.vector.norm() < 1e-6);
    }
}
