//! Iterative closest point: point-to-point (Besl–McKay, each step solved by Umeyama) and
//! point-to-plane (Chen–Medioni, each step a linearised 6×6 least-squares solve) over a k-d tree,
//! with normals from a PCA of each target point's neighbours when the target has none.
//!
//! Reported figures follow Open3D's `registration_icp`, so the two can be compared one for one:
//! `fitness` is the fraction of source points with a target point within the correspondence
//! distance, `rmse_m` the RMS distance of those pairs, both at the final transform.

use thiserror::Error;

use crate::kdtree::KdTree3;
use crate::math::{
    Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use crate::rigid::umeyama;

/// Why ICP could not run.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum IcpError {
    #[error("the {0} cloud is empty")]
    Empty(&'static str),
    #[error("the {which} cloud has a non-finite coordinate at point {index}")]
    NonFinite { which: &'static str, index: usize },
    #[error(
        "point-to-plane needs one normal per target point ({normals} normals, {points} points)"
    )]
    NormalCount { normals: usize, points: usize },
    #[error("{0} must be a positive, finite number")]
    BadOption(&'static str),
    #[error(
        "only {found} source points have a target point within {max_correspondence_m} m \
         (at least 3 needed): the clouds do not overlap at the initial transform"
    )]
    TooFewCorrespondences {
        found: usize,
        max_correspondence_m: f64,
    },
}

/// The error each step minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IcpMethod {
    PointToPoint,
    PointToPlane,
}

/// How ICP iterates.
#[derive(Clone, Debug)]
pub struct IcpOptions {
    pub method: IcpMethod,
    /// Pairs farther apart than this are not correspondences, metres.
    pub max_correspondence_m: f64,
    pub max_iterations: usize,
    /// Converged when a step moves less than this: squared translation (m²) and squared
    /// rotation angle (rad²), PCL's transformation epsilon.
    pub transformation_epsilon: f64,
    /// Converged when the RMS error changes by less than this fraction in one step (Open3D's
    /// relative RMSE).
    pub relative_rmse: f64,
    /// Neighbours used for the PCA normals when the target brings none.
    pub normal_neighbours: usize,
    /// Point to plane: directions of motion the pairs constrain less than this fraction of the
    /// best-constrained direction are left where they are (degeneracy-aware ICP), so a cloud
    /// that overlaps mostly on a floor does not slide along it; 0 turns this off.
    pub degenerate_ratio: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            method: IcpMethod::PointToPoint,
            max_correspondence_m: 0.05,
            max_iterations: 50,
            transformation_epsilon: 1e-8,
            relative_rmse: 1e-6,
            normal_neighbours: 20,
            degenerate_ratio: 0.0,
        }
    }
}

/// What ICP found.
#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    /// Maps source points onto the target: `target ≈ target_from_source * source`.
    pub target_from_source: Isometry3<f64>,
    /// RMS distance of the correspondences at the final transform, metres.
    pub rmse_m: f64,
    /// Fraction of source points with a correspondence at the final transform.
    pub fitness: f64,
    /// Correspondences at the final transform.
    pub correspondences: usize,
    /// Steps taken (each one a correspondence search and a transform update).
    pub iterations: usize,
    /// True when a convergence criterion stopped it before `max_iterations`.
    pub converged: bool,
}

/// Unit normals of `points` by PCA of each point's `k` nearest neighbours (the eigenvector of the
/// smallest eigenvalue of their covariance), oriented towards `viewpoint` as PCL and Open3D do
/// for clouds from one sensor. A point whose neighbours span no plane gets the zero vector.
pub fn estimate_normals(
    points: &[Point3<f64>],
    tree: &KdTree3,
    k: usize,
    viewpoint: &Point3<f64>,
) -> Vec<Vector3<f64>> {
    points
        .iter()
        .map(|p| {
            let nb = tree.nearest_k(p, k.max(3));
            if nb.len() < 3 {
                return Vector3::zeros();
            }
            let mean = nb
                .iter()
                .map(|n| points[n.index].coords)
                .sum::<Vector3<f64>>()
                / nb.len() as f64;
            let mut cov = Matrix3::zeros();
            for n in &nb {
                let d = points[n.index].coords - mean;
                cov += d * d.transpose();
            }
            let eig = cov.symmetric_eigen();
            let (mut imin, mut imid) = (0, 1);
            for i in 0..3 {
                if eig.eigenvalues[i] < eig.eigenvalues[imin] {
                    imin = i;
                }
            }
            for i in 0..3 {
                if i != imin && (imid == imin || eig.eigenvalues[i] < eig.eigenvalues[imid]) {
                    imid = i;
                }
            }
            if eig.eigenvalues[imid] <= 1e-18 {
                return Vector3::zeros();
            }
            let n = eig.eigenvectors.column(imin).into_owned();
            if n.dot(&(viewpoint - p)) < 0.0 { -n } else { n }
        })
        .collect()
}

fn check_cloud(points: &[Point3<f64>], which: &'static str) -> Result<(), IcpError> {
    if points.is_empty() {
        return Err(IcpError::Empty(which));
    }
    if let Some(index) = points
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
    {
        return Err(IcpError::NonFinite { which, index });
    }
    Ok(())
}

/// A target cloud prepared for registration: its k-d tree and (for point-to-plane) normals.
#[derive(Debug)]
pub struct IcpTarget<'a> {
    points: &'a [Point3<f64>],
    tree: KdTree3,
    normals: Option<Vec<Vector3<f64>>>,
}

impl<'a> IcpTarget<'a> {
    /// Builds the k-d tree. `normals`, when given, must hold one normal per point; without them
    /// point-to-plane estimates them (see [`estimate_normals`]) on first use.
    pub fn new(
        points: &'a [Point3<f64>],
        normals: Option<Vec<Vector3<f64>>>,
    ) -> Result<Self, IcpError> {
        check_cloud(points, "target")?;
        if let Some(n) = normals.as_ref().filter(|n| n.len() != points.len()) {
            return Err(IcpError::NormalCount {
                normals: n.len(),
                points: points.len(),
            });
        }
        Ok(Self {
            points,
            tree: KdTree3::new(points),
            normals,
        })
    }

    pub fn tree(&self) -> &KdTree3 {
        &self.tree
    }
}

/// The correspondences of the source under `target_from_source`: (source index, target index,
/// squared distance).
fn correspond(
    source: &[Point3<f64>],
    target: &IcpTarget<'_>,
    target_from_source: &Isometry3<f64>,
    max_m: f64,
) -> Vec<(usize, usize, f64)> {
    let max2 = max_m * max_m;
    source
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            let p = target_from_source * s;
            let nb = target.tree.nearest(&p)?;
            (nb.distance_sq_m2 <= max2).then_some((i, nb.index, nb.distance_sq_m2))
        })
        .collect()
}

fn rms_of(pairs: &[(usize, usize, f64)]) -> f64 {
    if pairs.is_empty() {
        return 0.0;
    }
    (pairs.iter().map(|p| p.2).sum::<f64>() / pairs.len() as f64).sqrt()
}

/// One point-to-plane step: the small motion (rotation vector ω, translation t) that minimises
/// Σ ((p + ω × p + t − q) · n)² over the pairs, with p the transformed source points.
fn point_to_plane_step(
    moved: &[Point3<f64>],
    target: &[Point3<f64>],
    normals: &[Vector3<f64>],
    pairs: &[(usize, usize, f64)],
    degenerate_ratio: f64,
) -> Option<Isometry3<f64>> {
    if degenerate_ratio > 0.0 {
        return point_to_plane_step_constrained(moved, target, normals, pairs, degenerate_ratio);
    }
    let mut jtj = Matrix6::zeros();
    let mut jtr = Vector6::zeros();
    let mut used = 0;
    for &(i, j, _) in pairs {
        let n = normals[j];
        if n.norm_squared() < 0.5 {
            continue;
        }
        let p = moved[i];
        let r = (p - target[j]).dot(&n);
        let c = p.coords.cross(&n);
        let jrow = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
        jtj += jrow * jrow.transpose();
        jtr += jrow * r;
        used += 1;
    }
    if used < 6 {
        return None;
    }
    let x = jtj.cholesky()?.solve(&(-jtr));
    let omega = Vector3::new(x[0], x[1], x[2]);
    Some(Isometry3::from_parts(
        Translation3::new(x[3], x[4], x[5]),
        UnitQuaternion::from_scaled_axis(omega),
    ))
}

/// A point-to-plane step about the pairs' centroid (so rotation and translation are on one
/// scale) that moves only along the eigenvectors of the normal matrix whose eigenvalue is at
/// least `ratio` times the largest: a direction the pairs do not constrain stays put.
fn point_to_plane_step_constrained(
    moved: &[Point3<f64>],
    target: &[Point3<f64>],
    normals: &[Vector3<f64>],
    pairs: &[(usize, usize, f64)],
    ratio: f64,
) -> Option<Isometry3<f64>> {
    let usable: Vec<&(usize, usize, f64)> = pairs
        .iter()
        .filter(|p| normals[p.1].norm_squared() >= 0.5)
        .collect();
    if usable.len() < 6 {
        return None;
    }
    let centre = usable
        .iter()
        .map(|p| moved[p.0].coords)
        .sum::<Vector3<f64>>()
        / usable.len() as f64;
    let mut jtj = Matrix6::zeros();
    let mut jtr = Vector6::zeros();
    for &&(i, j, _) in &usable {
        let n = normals[j];
        let p = moved[i];
        let r = (p - target[j]).dot(&n);
        let c = (p.coords - centre).cross(&n);
        let jrow = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
        jtj += jrow * jrow.transpose();
        jtr += jrow * r;
    }
    let eig = jtj.symmetric_eigen();
    let largest = eig.eigenvalues.max();
    if largest.is_nan() || largest <= 0.0 {
        return None;
    }
    let mut x = Vector6::zeros();
    for k in 0..6 {
        let lambda = eig.eigenvalues[k];
        if lambda >= ratio * largest {
            let v = eig.eigenvectors.column(k);
            x -= v * (v.dot(&jtr) / lambda);
        }
    }
    // p' = centre + R (p − centre) + t  ⇒  translation = centre − R centre + t.
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
    let t = Vector3::new(x[3], x[4], x[5]);
    let translation = centre - rotation * centre + t;
    Some(Isometry3::from_parts(
        Translation3::from(translation),
        rotation,
    ))
}

/// Where an ICP run is after one of its iterations (see [`icp_with_progress`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpIteration {
    /// Iterations done, from 1.
    pub iteration: usize,
    /// RMS distance of the correspondences after it, metres.
    pub rmse_m: f64,
    /// Correspondences after it.
    pub correspondences: usize,
}

/// Registers `source` onto `target`, starting from `initial` (`target_from_source`).
pub fn icp(
    source: &[Point3<f64>],
    target: &mut IcpTarget<'_>,
    initial: &Isometry3<f64>,
    options: &IcpOptions,
) -> Result<IcpResult, IcpError> {
    icp_with_progress(source, target, initial, options, &mut |_| {})
}

/// [`icp`], telling `progress` after each iteration (a command line shows it: a large cloud
/// takes seconds per iteration).
pub fn icp_with_progress(
    source: &[Point3<f64>],
    target: &mut IcpTarget<'_>,
    initial: &Isometry3<f64>,
    options: &IcpOptions,
    progress: &mut dyn FnMut(IcpIteration),
) -> Result<IcpResult, IcpError> {
    check_cloud(source, "source")?;
    if !(options.max_correspondence_m.is_finite() && options.max_correspondence_m > 0.0) {
        return Err(IcpError::BadOption("the maximum correspondence distance"));
    }
    if options.method == IcpMethod::PointToPlane && target.normals.is_none() {
        let k = options.normal_neighbours;
        // Viewpoint at the origin: the sensor's position for a cloud in its camera frame.
        target.normals = Some(estimate_normals(
            target.points,
            &target.tree,
            k,
            &Point3::origin(),
        ));
    }
    let max_m = options.max_correspondence_m;
    let mut target_from_source = *initial;
    let mut pairs = correspond(source, target, &target_from_source, max_m);
    let mut prev_rmse = rms_of(&pairs);
    let mut iterations = 0;
    let mut converged = false;
    let mut moved: Vec<Point3<f64>> = Vec::with_capacity(source.len());
    while iterations < options.max_iterations {
        if pairs.len() < 3 {
            return Err(IcpError::TooFewCorrespondences {
                found: pairs.len(),
                max_correspondence_m: max_m,
            });
        }
        iterations += 1;
        moved.clear();
        moved.extend(source.iter().map(|s| target_from_source * s));
        let step = match options.method {
            IcpMethod::PointToPoint => {
                let s: Vec<Point3<f64>> = pairs.iter().map(|p| moved[p.0]).collect();
                let d: Vec<Point3<f64>> = pairs.iter().map(|p| target.points[p.1]).collect();
                umeyama(&s, &d, false).ok().map(|t| {
                    Isometry3::from_parts(
                        Translation3::from(t.translation),
                        UnitQuaternion::from_rotation_matrix(&t.rotation),
                    )
                })
            }
            IcpMethod::PointToPlane => {
                let normals = target.normals.as_deref().unwrap_or_default();
                point_to_plane_step(
                    &moved,
                    target.points,
                    normals,
                    &pairs,
                    options.degenerate_ratio,
                )
            }
        };
        // A step that cannot be solved (all pairs on one line, normals missing) ends the
        // iteration where it is: the current transform is the best there is.
        let Some(step) = step else {
            break;
        };
        target_from_source = step * target_from_source;
        pairs = correspond(source, target, &target_from_source, max_m);
        let rmse = rms_of(&pairs);
        progress(IcpIteration {
            iteration: iterations,
            rmse_m: rmse,
            correspondences: pairs.len(),
        });
        let small_step = step.translation.vector.norm_squared() <= options.transformation_epsilon
            && step.rotation.angle().powi(2) <= options.transformation_epsilon;
        let flat =
            prev_rmse > 0.0 && ((prev_rmse - rmse).abs() / prev_rmse) < options.relative_rmse;
        prev_rmse = rmse;
        if small_step || flat {
            converged = true;
            break;
        }
    }
    if pairs.is_empty() {
        return Err(IcpError::TooFewCorrespondences {
            found: 0,
            max_correspondence_m: max_m,
        });
    }
    Ok(IcpResult {
        target_from_source,
        rmse_m: rms_of(&pairs),
        fitness: pairs.len() as f64 / source.len() as f64,
        correspondences: pairs.len(),
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bumpy surface patch (a height field with curvature in both directions, so ICP is
    /// well constrained), sampled at `n`² points scattered at random (a regular grid would let
    /// point-to-point ICP lock onto a grid shift).
    fn surface(n: usize) -> Vec<Point3<f64>> {
        let mut rng = crate::ransac::SplitMix64::new(n as u64);
        let mut unit = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (0..n * n)
            .map(|_| {
                let x = unit() - 0.5;
                let y = unit() - 0.5;
                let z = 1.5 + 0.1 * (4.0 * x).sin() * (3.0 * y).cos() + 0.05 * x * x;
                Point3::new(x, y, z)
            })
            .collect()
    }

    fn check_recovers(method: IcpMethod) {
        let target_pts = surface(60);
        let true_target_from_source = Isometry3::new(
            Vector3::new(0.03, -0.02, 0.015),
            Vector3::new(0.02, -0.03, 0.05),
        );
        // Source = the target seen from the other frame, so target_from_source maps it back.
        let source: Vec<Point3<f64>> = target_pts
            .iter()
            .map(|p| true_target_from_source.inverse() * p)
            .collect();
        let mut target = IcpTarget::new(&target_pts, None).expect("target");
        let options = IcpOptions {
            method,
            max_correspondence_m: 0.1,
            max_iterations: 100,
            ..IcpOptions::default()
        };
        let r = icp(&source, &mut target, &Isometry3::identity(), &options).expect("icp");
        let err = r.target_from_source * true_target_from_source.inverse();
        assert!(
            err.rotation.angle().to_degrees() < 0.01,
            "{method:?}: {r:?}"
        );
        assert!(err.translation.vector.norm() < 1e-4, "{method:?}: {r:?}");
        assert!(r.rmse_m < 1e-4, "{method:?}: {r:?}");
        assert!(r.fitness > 0.99, "{method:?}: {r:?}");
        assert!(r.converged, "{method:?}: {r:?}");
    }

    #[test]
    fn point_to_point_recovers_a_known_transform() {
        check_recovers(IcpMethod::PointToPoint);
    }

    #[test]
    fn point_to_plane_recovers_a_known_transform_in_fewer_steps() {
        check_recovers(IcpMethod::PointToPlane);
        let target_pts = surface(60);
        let t = Isometry3::new(
            Vector3::new(0.03, -0.02, 0.015),
            Vector3::new(0.02, -0.03, 0.05),
        );
        let source: Vec<Point3<f64>> = target_pts.iter().map(|p| t.inverse() * p).collect();
        let run = |method| {
            let mut target = IcpTarget::new(&target_pts, None).expect("target");
            let options = IcpOptions {
                method,
                max_correspondence_m: 0.1,
                max_iterations: 100,
                ..IcpOptions::default()
            };
            icp(&source, &mut target, &Isometry3::identity(), &options).expect("icp")
        };
        let p2p = run(IcpMethod::PointToPoint);
        let p2l = run(IcpMethod::PointToPlane);
        assert!(p2l.iterations < p2p.iterations, "{p2l:?} vs {p2p:?}");
    }

    #[test]
    fn degeneracy_aware_point_to_plane_does_not_slide_along_a_plane() {
        // A flat floor patch: tilt and height are constrained, sliding and yaw are not.
        let mut rng = crate::ransac::SplitMix64::new(3);
        let mut unit = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let target_pts: Vec<Point3<f64>> = (0..3000)
            .map(|_| Point3::new(2.0 * unit() - 1.0, 2.0 * unit() - 1.0, 0.0))
            .collect();
        // The source: the floor seen 5 mm high and tilted 0.2° (plus an in-plane shift of
        // 4 mm and a yaw that nothing can observe).
        let t = Isometry3::new(
            Vector3::new(0.004, 0.0, 0.005),
            Vector3::new(0.2f64.to_radians(), 0.0, 0.01),
        );
        let source: Vec<Point3<f64>> = target_pts.iter().map(|p| t * p).collect();
        let mut target =
            IcpTarget::new(&target_pts, Some(vec![Vector3::z(); target_pts.len()])).expect("t");
        let options = IcpOptions {
            method: IcpMethod::PointToPlane,
            max_correspondence_m: 0.05,
            degenerate_ratio: 1e-3,
            ..IcpOptions::default()
        };
        let r = icp(&source, &mut target, &Isometry3::identity(), &options).expect("icp");
        // The floor is put back on z = 0 ...
        for p in &source {
            assert!((r.target_from_source * p).z.abs() < 1e-6, "{r:?}");
        }
        // ... and nothing moved along it: the source's centroid keeps its x, y.
        let c = source.iter().map(|p| p.coords).sum::<Vector3<f64>>() / source.len() as f64;
        let moved = r.target_from_source * Point3::from(c);
        assert!(
            (moved.x - c.x).abs() < 1e-4 && (moved.y - c.y).abs() < 1e-4,
            "{r:?}"
        );
        let yaw = r.target_from_source.rotation.euler_angles().2;
        assert!(yaw.abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn partial_overlap_lowers_fitness_not_accuracy() {
        let target_pts = surface(60);
        let t = Isometry3::new(
            Vector3::new(0.01, 0.02, -0.01),
            Vector3::new(0.0, 0.02, -0.02),
        );
        // The source sees only the left two thirds of the patch.
        let source: Vec<Point3<f64>> = target_pts
            .iter()
            .filter(|p| p.x < 0.17)
            .map(|p| t.inverse() * p)
            .collect();
        let mut target = IcpTarget::new(&target_pts, None).expect("target");
        let options = IcpOptions {
            method: IcpMethod::PointToPlane,
            max_correspondence_m: 0.05,
            ..IcpOptions::default()
        };
        let r = icp(&source, &mut target, &Isometry3::identity(), &options).expect("icp");
        let err = r.target_from_source * t.inverse();
        assert!(err.translation.vector.norm() < 1e-4, "{r:?}");
        assert!(r.fitness > 0.99, "every source point has a partner: {r:?}");
        // Registering the other way round, only two thirds of the source find partners.
        let mut back_target = IcpTarget::new(&source, None).expect("target");
        let back = icp(&target_pts, &mut back_target, &t.inverse(), &options).expect("icp");
        assert!(back.fitness > 0.6 && back.fitness < 0.72, "{back:?}");
    }

    #[test]
    fn pca_normals_are_the_surface_normals() {
        let plane: Vec<Point3<f64>> = (0..400)
            .map(|k| Point3::new(f64::from(k % 20) * 0.01, f64::from(k / 20) * 0.01, 2.0))
            .collect();
        let tree = KdTree3::new(&plane);
        let normals = estimate_normals(&plane, &tree, 10, &Point3::origin());
        // Facing the viewpoint at the origin: −z.
        assert!(
            normals
                .iter()
                .all(|n| (n - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9)
        );
    }

    #[test]
    fn bad_input_is_named() {
        let pts = surface(5);
        let mut target = IcpTarget::new(&pts, None).expect("target");
        let o = IcpOptions::default();
        assert_eq!(
            icp(&[], &mut target, &Isometry3::identity(), &o),
            Err(IcpError::Empty("source"))
        );
        let nan = [Point3::new(0.0, f64::NAN, 1.0)];
        assert_eq!(
            icp(&nan, &mut target, &Isometry3::identity(), &o),
            Err(IcpError::NonFinite {
                which: "source",
                index: 0
            })
        );
        let far: Vec<Point3<f64>> = pts
            .iter()
            .map(|p| p + Vector3::new(5.0, 0.0, 0.0))
            .collect();
        assert!(matches!(
            icp(&far, &mut target, &Isometry3::identity(), &o),
            Err(IcpError::TooFewCorrespondences { found: 0, .. })
        ));
        assert!(matches!(
            IcpTarget::new(&pts, Some(vec![Vector3::z()])),
            Err(IcpError::NormalCount {
                normals: 1,
                points: 25
            })
        ));
        assert_eq!(
            IcpTarget::new(&[], None).err(),
            Some(IcpError::Empty("target"))
        );
    }
}
