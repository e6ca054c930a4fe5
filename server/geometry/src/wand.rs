//! Marker-wand calibration: from time-aligned observations of one marker waved through the shared
//! volume, each camera's pose relative to a reference camera, and how well it is supported.
//!
//! Three steps. (1) Each camera's track is linearly interpolated onto a common time grid, so
//! unsynchronised cameras are compared at the same instants. (2) Cameras are chained to the
//! reference by RANSAC + Umeyama on the grid steps they share (the camera sharing most steps with
//! an already solved one goes next). (3) A joint Gauss–Newton refinement over all camera poses
//! (on SE(3), the reference held fixed) and every step's consensus position minimises the
//! covariance-weighted disagreement of each camera's point with the consensus; the point blocks
//! are eliminated by a Schur complement. Weighting by covariance matters: a depth camera is
//! several times less precise along its ray than across it, so the refinement trusts each camera
//! where it is good, as triangulation does.
//!
//! Pure: observations in, poses and statistics out.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

use crate::fusion::Observation;
use crate::math::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use crate::ransac::{RansacOptions, ransac_umeyama};
use crate::rigid::RigidError;

/// Why a wand calibration failed.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum WandError {
    #[error("the reference camera {0:?} has no observations")]
    NoReference(String),
    #[error(
        "camera {camera:?} shares only {shared} time steps with the calibrated cameras (need \
         {needed}): wave the marker where it and another camera both see it"
    )]
    TooLittleOverlap {
        camera: String,
        shared: usize,
        needed: usize,
    },
    #[error("camera {camera:?}: {source}")]
    Pose {
        camera: String,
        #[source]
        source: RigidError,
    },
}

/// How the calibration runs.
#[derive(Clone, Debug)]
pub struct WandOptions {
    /// The camera whose frame the poses are given in.
    pub reference: String,
    /// Spacing of the common time grid, ns.
    pub grid_ns: i64,
    /// Largest gap between two observations of one camera that is interpolated across, ns.
    pub max_gap_ns: i64,
    /// Fewest shared steps for a camera pair to be chained.
    pub min_shared_steps: usize,
    /// RANSAC inlier threshold of the pairwise step, and the outlier gate of the refinement
    /// (distance from the consensus), metres.
    pub outlier_threshold_m: f64,
    /// Most Gauss–Newton iterations of the joint refinement.
    pub max_iterations: usize,
    /// Cells per axis of the grid over the consensus points' bounding box that `coverage` counts.
    pub coverage_cells: usize,
}

impl WandOptions {
    pub fn new(reference: &str) -> Self {
        Self {
            reference: reference.to_owned(),
            grid_ns: 33_333_333,
            max_gap_ns: 70_000_000,
            min_shared_steps: 20,
            outlier_threshold_m: 0.02,
            max_iterations: 20,
            coverage_cells: 4,
        }
    }
}

/// One camera's calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct WandCamera {
    pub name: String,
    /// Maps points in this camera's frame into the reference camera's frame.
    pub reference_from_camera: Isometry3<f64>,
    /// RMS distance of this camera's points from the consensus after refinement, metres.
    pub rms_residual_m: f64,
    /// Grid steps of this camera used in the refinement (it and at least one other camera saw
    /// the marker, and it passed the outlier gate).
    pub observations: usize,
    /// Grid steps rejected by the outlier gate.
    pub outliers: usize,
    /// Fraction of the cells of a `coverage_cells`³ grid over the bounding box of all consensus
    /// points that hold at least one of this camera's steps.
    pub coverage: f64,
    /// Standard deviations of this camera's steps along their principal axes, largest first,
    /// metres: a wand waved in a plane or along a line shows a small last value.
    pub spread_m: [f64; 3],
}

/// The result of a wand calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct WandCalibration {
    pub reference: String,
    /// Every camera with observations, the reference first.
    pub cameras: Vec<WandCamera>,
    /// Grid steps seen by two or more cameras.
    pub steps: usize,
    /// Gauss–Newton iterations run.
    pub iterations: usize,
}

/// A camera's measurement at one grid step, interpolated.
#[derive(Clone, Copy, Debug)]
struct Sample {
    camera: usize,
    position_m: Point3<f64>,
    cov_m2: Matrix3<f64>,
}

/// Linear interpolation of each camera's observations at the grid times, keyed by grid index.
fn interpolate(
    tracks: &[Vec<&Observation>],
    grid0_ns: i64,
    options: &WandOptions,
) -> BTreeMap<i64, Vec<Sample>> {
    let mut steps: BTreeMap<i64, Vec<Sample>> = BTreeMap::new();
    for (camera, track) in tracks.iter().enumerate() {
        for w in track.windows(2) {
            let (a, b) = (w[0], w[1]);
            let dt = b.t_ns - a.t_ns;
            if dt <= 0 || dt > options.max_gap_ns {
                continue;
            }
            // Grid indices k with a.t ≤ grid(k) < b.t (the last observation itself is taken by
            // the next window, or below for the very last one).
            let k0 = (a.t_ns - grid0_ns + options.grid_ns - 1).div_euclid(options.grid_ns);
            let k1 = (b.t_ns - grid0_ns - 1).div_euclid(options.grid_ns);
            for k in k0..=k1 {
                let t = grid0_ns + k * options.grid_ns;
                let f = (t - a.t_ns) as f64 / dt as f64;
                let position_m = a.position_m + (b.position_m - a.position_m) * f;
                let cov_m2 = a.cov_m2 * (1.0 - f) + b.cov_m2 * f;
                steps.entry(k).or_default().push(Sample {
                    camera,
                    position_m,
                    cov_m2,
                });
            }
        }
    }
    steps.retain(|_, s| s.len() >= 2);
    steps
}

/// Inverse of a covariance, regularised so a zero or tiny covariance cannot dominate (a floor
/// of 0.1 mm standard deviation).
fn information(cov_m2: &Matrix3<f64>) -> Matrix3<f64> {
    let c = cov_m2 + Matrix3::identity() * 1e-8;
    c.try_inverse().unwrap_or_else(|| Matrix3::identity() * 1e8)
}

/// One sample's contribution to the normal equations of its camera: the camera index, the 6×6
/// block JᵀWJ, the 6×3 coupling with the step's point (−JᵀW) and the gradient JᵀWr.
type CameraBlock = (
    usize,
    nalgebra::Matrix6<f64>,
    nalgebra::Matrix6x3<f64>,
    nalgebra::Vector6<f64>,
);

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Calibrates every camera in `observations` against `options.reference`.
///
/// Each observation's `position_m` and `cov_m2` are in its own camera's frame (not the booth
/// frame, unlike the fuser's input), its `t_ns` in the common (aggregator) time base; `target` is
/// ignored, so pass only the wand marker's observations.
pub fn calibrate_wand(
    observations: &[Observation],
    options: &WandOptions,
) -> Result<WandCalibration, WandError> {
    let mut names: Vec<String> = Vec::new();
    let mut tracks: Vec<Vec<&Observation>> = Vec::new();
    for o in observations {
        let i = match names.iter().position(|n| *n == o.camera) {
            Some(i) => i,
            None => {
                names.push(o.camera.clone());
                tracks.push(Vec::new());
                names.len() - 1
            }
        };
        tracks[i].push(o);
    }
    let Some(reference) = names.iter().position(|n| *n == options.reference) else {
        return Err(WandError::NoReference(options.reference.clone()));
    };
    // The reference first, the rest in order of appearance.
    names.swap(0, reference);
    tracks.swap(0, reference);
    for t in &mut tracks {
        t.sort_by_key(|o| o.t_ns);
    }
    let grid0_ns = observations.iter().map(|o| o.t_ns).min().unwrap_or(0);
    let steps: Vec<Vec<Sample>> = interpolate(&tracks, grid0_ns, options)
        .into_values()
        .collect();
    let n = names.len();

    // (2) Chain the cameras to the reference by pairwise RANSAC + Umeyama.
    let mut poses: Vec<Option<Isometry3<f64>>> = vec![None; n];
    poses[0] = Some(Isometry3::identity());
    for _ in 1..n {
        let mut best: Option<(usize, usize, usize)> = None; // (shared, unsolved, solved)
        for c in (0..n).filter(|&c| poses[c].is_none()) {
            for s in (0..n).filter(|&s| poses[s].is_some()) {
                let shared = steps
                    .iter()
                    .filter(|st| {
                        st.iter().any(|x| x.camera == c) && st.iter().any(|x| x.camera == s)
                    })
                    .count();
                if best.is_none_or(|b| shared > b.0) {
                    best = Some((shared, c, s));
                }
            }
        }
        let Some((shared, c, s)) = best else { break };
        if shared < options.min_shared_steps.max(3) {
            return Err(WandError::TooLittleOverlap {
                camera: names[c].clone(),
                shared,
                needed: options.min_shared_steps.max(3),
            });
        }
        let (mut src, mut dst) = (Vec::new(), Vec::new());
        for st in &steps {
            let pc = st.iter().find(|x| x.camera == c);
            let ps = st.iter().find(|x| x.camera == s);
            if let (Some(pc), Some(ps)) = (pc, ps) {
                src.push(pc.position_m);
                dst.push(ps.position_m);
            }
        }
        let ransac = RansacOptions {
            inlier_threshold_m: options.outlier_threshold_m,
            ..RansacOptions::default()
        };
        let fit = ransac_umeyama(&src, &dst, &ransac).map_err(|source| WandError::Pose {
            camera: names[c].clone(),
            source,
        })?;
        let s_from_c = Isometry3::from_parts(
            Translation3::from(fit.transform.translation),
            UnitQuaternion::from_rotation_matrix(&fit.transform.rotation),
        );
        let ref_from_s = poses[s].unwrap_or_else(Isometry3::identity);
        poses[c] = Some(ref_from_s * s_from_c);
    }
    let mut poses: Vec<Isometry3<f64>> = poses
        .into_iter()
        .map(|p| p.unwrap_or_else(Isometry3::identity))
        .collect();

    // (3) Joint Gauss–Newton with the consensus points eliminated.
    let gate2 = options.outlier_threshold_m.powi(2);
    let consensus =
        |poses: &[Isometry3<f64>], st: &[Sample], used: &[bool]| -> Option<Point3<f64>> {
            let mut info = Matrix3::zeros();
            let mut rhs = Vector3::zeros();
            for (x, _) in st.iter().zip(used).filter(|(_, u)| **u) {
                let r = poses[x.camera].rotation.to_rotation_matrix();
                let w = information(&(r.matrix() * x.cov_m2 * r.matrix().transpose()));
                info += w;
                rhs += w * (poses[x.camera] * x.position_m).coords;
            }
            info.try_inverse().map(|i| Point3::from(i * rhs))
        };
    let mut used: Vec<Vec<bool>> = steps.iter().map(|st| vec![true; st.len()]).collect();
    let dim = 6 * (n - 1);
    let mut iterations = 0;
    for it in 0..options.max_iterations {
        // Gate against the consensus of the current poses, dropping the worst sample of a step
        // until the rest agree: one gross outlier pulls the consensus of all and would
        // otherwise take the whole step with it.
        for (st, u) in steps.iter().zip(used.iter_mut()) {
            u.iter_mut().for_each(|x| *x = true);
            while u.iter().filter(|x| **x).count() >= 2 {
                let Some(x) = consensus(&poses, st, u) else {
                    break;
                };
                let worst = st
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| u[*k])
                    .map(|(k, s)| (k, (poses[s.camera] * s.position_m - x).norm_squared()))
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                match worst {
                    Some((k, r2)) if r2 > gate2 => u[k] = false,
                    _ => break,
                }
            }
            if u.iter().filter(|x| **x).count() < 2 {
                u.iter_mut().for_each(|x| *x = false);
            }
        }
        if dim == 0 {
            break;
        }
        iterations = it + 1;
        let mut s_mat = DMatrix::<f64>::zeros(dim, dim);
        let mut s_rhs = DVector::<f64>::zeros(dim);
        for (st, u) in steps.iter().zip(&used) {
            let Some(x) = consensus(&poses, st, u) else {
                continue;
            };
            // Per sample: residual r = T_c p − X, Jacobians J_c = [−[q]×, I] (left
            // perturbation), J_X = −I; weight W.
            let mut d = Matrix3::zeros();
            let mut bx = Vector3::zeros();
            let mut blocks: Vec<CameraBlock> = Vec::new();
            for (s, _) in st.iter().zip(u).filter(|(_, u)| **u) {
                let pose = &poses[s.camera];
                let r_m = pose.rotation.to_rotation_matrix();
                let w = information(&(r_m.matrix() * s.cov_m2 * r_m.matrix().transpose()));
                let q = pose * s.position_m;
                let r = q - x;
                d += w;
                bx += -(w * r);
                if s.camera == 0 {
                    continue;
                }
                let mut j = nalgebra::Matrix3x6::zeros();
                j.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-skew(&q.coords)));
                j.fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&Matrix3::identity());
                let jtw = j.transpose() * w;
                blocks.push((s.camera, jtw * j, -jtw, jtw * r));
            }
            let Some(d_inv) = d.try_inverse() else {
                continue;
            };
            // Schur complement: S = A − B D⁻¹ Bᵀ, rhs = −b_c + B D⁻¹ b_x.
            for (ci, a, b, bc) in &blocks {
                let oi = 6 * (ci - 1);
                let mut v = s_mat.view_mut((oi, oi), (6, 6));
                v += a;
                let mut r = s_rhs.rows_mut(oi, 6);
                r += -bc + b * d_inv * bx;
                for (cj, _, bj, _) in &blocks {
                    let oj = 6 * (cj - 1);
                    let mut v = s_mat.view_mut((oi, oj), (6, 6));
                    v -= b * d_inv * bj.transpose();
                }
            }
        }
        let Some(delta) = s_mat.cholesky().map(|c| c.solve(&s_rhs)) else {
            break;
        };
        let mut largest: f64 = 0.0;
        for (c, pose) in poses.iter_mut().enumerate().skip(1) {
            let dlt = delta.rows(6 * (c - 1), 6);
            let omega = Vector3::new(dlt[0], dlt[1], dlt[2]);
            let v = Vector3::new(dlt[3], dlt[4], dlt[5]);
            largest = largest.max(omega.norm()).max(v.norm());
            let step = Isometry3::from_parts(
                Translation3::from(v),
                UnitQuaternion::from_scaled_axis(omega),
            );
            *pose = step * *pose;
        }
        if largest < 1e-10 {
            break;
        }
    }

    // Statistics per camera, at the final poses.
    let mut all_points: Vec<Point3<f64>> = Vec::new();
    let mut per_camera: Vec<(Vec<Point3<f64>>, f64, usize)> = vec![(Vec::new(), 0.0, 0); n];
    for (st, u) in steps.iter().zip(&used) {
        let Some(x) = consensus(&poses, st, u) else {
            for s in st {
                per_camera[s.camera].2 += 1;
            }
            continue;
        };
        all_points.push(x);
        for (s, ok) in st.iter().zip(u) {
            if *ok {
                per_camera[s.camera].0.push(x);
                per_camera[s.camera].1 += (poses[s.camera] * s.position_m - x).norm_squared();
            } else {
                per_camera[s.camera].2 += 1;
            }
        }
    }
    let (lo, hi) = all_points.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)),
    );
    let cells = options.coverage_cells.max(1);
    let cell_of = |p: &Point3<f64>| -> usize {
        let mut idx = 0;
        for a in 0..3 {
            let span = (hi[a] - lo[a]).max(1e-9);
            let k = (((p[a] - lo[a]) / span) * cells as f64).floor() as usize;
            idx = idx * cells + k.min(cells - 1);
        }
        idx
    };
    let cameras = names
        .into_iter()
        .zip(poses)
        .zip(per_camera)
        .map(|((name, pose), (pts, sum2, outliers))| {
            let mut occupied = vec![false; cells * cells * cells];
            for p in &pts {
                occupied[cell_of(p)] = true;
            }
            let m = pts.len().max(1) as f64;
            let mean = pts.iter().map(|p| p.coords).sum::<Vector3<f64>>() / m;
            let cov = pts
                .iter()
                .map(|p| (p.coords - mean) * (p.coords - mean).transpose())
                .sum::<Matrix3<f64>>()
                / m;
            let mut ev: Vec<f64> = cov
                .symmetric_eigen()
                .eigenvalues
                .iter()
                .map(|e| e.max(0.0).sqrt())
                .collect();
            ev.sort_by(|a, b| b.total_cmp(a));
            WandCamera {
                name,
                reference_from_camera: pose,
                rms_residual_m: if pts.is_empty() {
                    0.0
                } else {
                    (sum2 / m).sqrt()
                },
                observations: pts.len(),
                outliers,
                coverage: occupied.iter().filter(|o| **o).count() as f64 / occupied.len() as f64,
                spread_m: [ev[0], ev[1], ev[2]],
            }
        })
        .collect();
    Ok(WandCalibration {
        reference: options.reference.clone(),
        cameras,
        steps: steps.len(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::look_at;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    /// Three cameras on a ring looking at a wand moving through a 0.8 m box, each at its own
    /// 30 fps clock phase, with Kinect-like noise (σ 1 mm across the ray, 4 mm along it) and 3 %
    /// of observations replaced by gross outliers (a reflection mistaken for the marker).
    fn simulate(
        booth_from_camera: &[Isometry3<f64>],
        sigma_lateral_m: f64,
        sigma_depth_m: f64,
        outlier_fraction: f64,
    ) -> Vec<Observation> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(42);
        let lateral = Normal::new(0.0, sigma_lateral_m).expect("sigma");
        let depth = Normal::new(0.0, sigma_depth_m).expect("sigma");
        let wand = |t_s: f64| {
            Point3::new(
                0.4 * (2.0 * 0.21 * t_s).sin(),
                0.4 * (2.0 * 0.29 * t_s + 0.5).sin(),
                1.2 + 0.35 * (2.0 * 0.37 * t_s).sin(),
            )
        };
        let mut out = Vec::new();
        for (c, pose) in booth_from_camera.iter().enumerate() {
            let phase_ns = 7_000_000 * c as i64;
            for f in 0..900 {
                let t_ns = 1_000_000_000 + phase_ns + f * 33_333_333;
                let p_camera = pose.inverse() * wand(t_ns as f64 * 1e-9);
                let noisy = if rng.random::<f64>() < outlier_fraction {
                    p_camera + Vector3::new(0.3, -0.2, 0.5)
                } else {
                    // Depth noise along the ray (≈ camera z for points near the axis).
                    let ray = p_camera.coords.normalize();
                    let e = Vector3::new(lateral.sample(&mut rng), lateral.sample(&mut rng), 0.0);
                    p_camera + e + ray * depth.sample(&mut rng)
                };
                let ray = p_camera.coords.normalize();
                let cov = Matrix3::identity() * sigma_lateral_m.powi(2)
                    + ray * ray.transpose() * (sigma_depth_m.powi(2) - sigma_lateral_m.powi(2));
                out.push(Observation {
                    camera: format!("cam{c}"),
                    target: "wand".to_owned(),
                    t_ns,
                    position_m: noisy,
                    cov_m2: cov,
                });
            }
        }
        out
    }

    fn ring(n: usize) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64 + 0.5;
                look_at(
                    &Point3::new(2.0 * a.cos(), 2.0 * a.sin(), 1.8),
                    &Point3::new(0.0, 0.0, 1.2),
                    &Vector3::z(),
                )
            })
            .collect()
    }

    fn errors(cal: &WandCalibration, truth: &[Isometry3<f64>]) -> Vec<(f64, f64)> {
        cal.cameras
            .iter()
            .map(|c| {
                let i: usize = c.name[3..].parse().expect("camN");
                let est = truth[0] * c.reference_from_camera;
                let err = est.inverse() * truth[i];
                (
                    err.rotation.angle().to_degrees(),
                    err.translation.vector.norm(),
                )
            })
            .collect()
    }

    #[test]
    fn noiseless_observations_give_the_exact_poses() {
        let truth = ring(3);
        let obs = simulate(&truth, 1e-12, 1e-12, 0.0);
        let cal = calibrate_wand(&obs, &WandOptions::new("cam0")).expect("calibrates");
        assert_eq!(cal.cameras[0].name, "cam0");
        assert_eq!(cal.cameras.len(), 3);
        for (rot_deg, trans_m) in errors(&cal, &truth) {
            // Interpolation across 33 ms of a curved path is the only error left.
            assert!(rot_deg < 0.005 && trans_m < 2e-4, "{rot_deg}° {trans_m} m");
        }
    }

    #[test]
    fn noisy_observations_with_outliers_land_within_a_tenth_of_a_degree_and_2_mm() {
        let truth = ring(4);
        let obs = simulate(&truth, 0.001, 0.004, 0.03);
        let cal = calibrate_wand(&obs, &WandOptions::new("cam0")).expect("calibrates");
        assert!(cal.iterations >= 1);
        let errs = errors(&cal, &truth);
        for (c, (rot_deg, trans_m)) in cal.cameras.iter().zip(&errs) {
            assert!(
                *rot_deg < 0.1 && *trans_m < 0.002,
                "{}: {rot_deg}° {trans_m} m",
                c.name
            );
            // The outliers were found: 3 % of 900 observations, each spoiling the two grid steps
            // interpolated from it (up to about 54), and not many more; the residual is near the noise.
            assert!(c.outliers >= 10 && c.outliers <= 80, "{c:?}");
            assert!(
                c.rms_residual_m > 0.0005 && c.rms_residual_m < 0.005,
                "{c:?}"
            );
            assert!(c.observations > 800, "{c:?}");
            assert!(c.coverage > 0.3, "{c:?}");
            assert!(c.spread_m[2] > 0.1, "{c:?}");
        }
        // The joint refinement beats the pairwise start: with refinement off the worst
        // translation error is larger.
        let pairwise = calibrate_wand(
            &obs,
            &WandOptions {
                max_iterations: 0,
                ..WandOptions::new("cam0")
            },
        )
        .expect("calibrates");
        let worst = |e: &[(f64, f64)]| e.iter().map(|x| x.1).fold(0.0, f64::max);
        assert!(
            worst(&errs) < worst(&errors(&pairwise, &truth)),
            "{errs:?} vs {:?}",
            errors(&pairwise, &truth)
        );
    }

    #[test]
    fn a_camera_that_never_sees_the_wand_with_the_others_is_named() {
        let truth = ring(3);
        let mut obs = simulate(&truth, 0.001, 0.002, 0.0);
        // cam2 only reports after everyone else has stopped.
        for o in obs.iter_mut().filter(|o| o.camera == "cam2") {
            o.t_ns += 100_000_000_000;
        }
        let err = calibrate_wand(&obs, &WandOptions::new("cam0")).expect_err("no overlap");
        assert!(
            matches!(&err, WandError::TooLittleOverlap { camera, shared: 0, .. } if camera == "cam2"),
            "{err}"
        );
        assert_eq!(
            calibrate_wand(&obs, &WandOptions::new("camX")).expect_err("no ref"),
            WandError::NoReference("camX".to_owned())
        );
    }
}
