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

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

use crate::fusion::Observation;
use crate::lens_correction::{LENS_PARAMETERS, LensCorrection};

/// The lens parameters the wand solve estimates, mapped onto [`LensCorrection`]'s six: one
/// focal scale for both axes (`a_x = a_y`; separate ones, with the pose, are a gauge of a wand
/// seen from a ring of cameras: the world stretched along a horizontal axis is undone by each
/// camera stretching the axis it sees it along), the principal point (b_x, b_y) and the depth
/// scale. Not the depth offset: it moves every point along its ray by nearly the same amount,
/// which the camera's translation along its axis does too (they differ by the offset times
/// `1/cos − 1` of the ray's angle, 0.1 mm for 5 mm); the pose takes it up.
const LENS_ESTIMATED: usize = 5;
/// `θ = M φ` for the estimated φ = [a, b_x, b_y, α].
fn lens_map() -> nalgebra::SMatrix<f64, LENS_PARAMETERS, LENS_ESTIMATED> {
    let mut m = nalgebra::SMatrix::<f64, LENS_PARAMETERS, LENS_ESTIMATED>::zeros();
    m[(0, 0)] = 1.0;
    m[(2, 0)] = 1.0;
    m[(1, 1)] = 1.0;
    m[(3, 2)] = 1.0;
    m[(4, 3)] = 1.0;
    m[(5, 4)] = 1.0;
    m
}
/// Index of the depth scale in φ (the reference's is the frame's scale: a gauge).
const LENS_DEPTH_SCALE: usize = 3;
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
    /// Estimate each camera's time offset against the reference (temporal calibration: a
    /// camera whose frames reach the host later stamps them later) jointly with the poses.
    pub estimate_time_offsets: bool,
    /// The largest time offset the initial search considers, ns (either sign).
    pub max_time_offset_ns: i64,
    /// Estimate each camera's [`LensCorrection`] (focal length and principal point in
    /// normalised coordinates, depth scale and offset) jointly with the poses. The frame's scale
    /// is a gauge the wand alone cannot fix: the reference's depth scale is held at 1, and a
    /// similarity onto a known frame (the robot's) fixes it afterwards
    /// ([`WandCalibration::scaled`]). Off by default: whoever applies the poses must then apply
    /// the corrections too.
    pub estimate_lens: bool,
}

impl WandOptions {
    pub fn new(reference: &str) -> Self {
        Self {
            reference: reference.to_owned(),
            grid_ns: 33_333_333,
            max_gap_ns: 70_000_000,
            min_shared_steps: 20,
            outlier_threshold_m: 0.02,
            max_iterations: 60,
            coverage_cells: 4,
            estimate_time_offsets: true,
            max_time_offset_ns: 150_000_000,
            estimate_lens: false,
        }
    }
}

/// One camera's calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct WandCamera {
    pub name: String,
    /// Maps points in this camera's frame into the reference camera's frame.
    pub reference_from_camera: Isometry3<f64>,
    /// This camera's timestamps minus the reference's for the same instant, ns (its extra
    /// latency): subtract it from the camera's `t_ns` to put it on the reference's time. 0 for
    /// the reference, and when time offsets are not estimated.
    pub time_offset_ns: i64,
    /// Standard deviation of `time_offset_ns` from the refinement, ns (0 when not estimated).
    pub time_offset_sigma_ns: f64,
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
    /// The correction of this camera's measured points, applied before
    /// `reference_from_camera` (the identity unless [`WandOptions::estimate_lens`]).
    pub lens: LensCorrection,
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

impl WandCalibration {
    /// The same calibration with its frame scaled by `s` (from a similarity onto a frame of
    /// known scale): each camera's translation and depth correction scale by `s`.
    pub fn scaled(&self, s: f64) -> Self {
        let mut out = self.clone();
        for c in &mut out.cameras {
            c.reference_from_camera.translation.vector *= s;
            c.lens = c.lens.scaled(s);
        }
        out
    }
}

/// A camera's measurement at one grid step, interpolated.
#[derive(Clone, Copy, Debug)]
struct Sample {
    camera: usize,
    position_m: Point3<f64>,
    cov_m2: Matrix3<f64>,
    /// The track's velocity there, camera frame, m/s (zero where it cannot be told).
    velocity_mps: Vector3<f64>,
}

/// One camera's observations in time order.
type Track<'a> = Vec<&'a Observation>;

/// The track at `t_ns` by a local quadratic fit to the three observations either side (when
/// they are all within `max_gap_ns` of one another, and of `t_ns`), with the covariance of the
/// fitted point and the fitted velocity (m/s).
///
/// Not a linear interpolation between the two neighbours: that halves the noise midway between
/// frames, so a joint solve over time offsets would favour offsets that land the grid there
/// (by up to half a frame). The fit's noise barely depends on where `t_ns` falls.
fn sample_at(
    track: &Track,
    t_ns: i64,
    max_gap_ns: i64,
    outlier_m: f64,
) -> Option<(Point3<f64>, Matrix3<f64>, Vector3<f64>)> {
    const SIDE: usize = 3;
    let i = track.partition_point(|o| o.t_ns <= t_ns);
    if i < SIDE || i + SIDE > track.len() {
        return None;
    }
    let window = &track[i - SIDE..i + SIDE];
    if window
        .windows(2)
        .any(|w| w[1].t_ns - w[0].t_ns > max_gap_ns)
    {
        return None;
    }
    // Least squares p(τ) = a + bτ + cτ², τ in seconds from t_ns; a gross outlier (a
    // reflection taken for the ball) is dropped and the rest refitted, twice at most.
    let mut keep = [true; 2 * SIDE];
    for _ in 0..3 {
        let mut ata = Matrix3::zeros();
        let mut atp = Matrix3::zeros(); // Σ φ_k p_kᵀ
        let mut cov = Matrix3::zeros();
        let mut count = 0;
        for (o, _) in window.iter().zip(&keep).filter(|(_, k)| **k) {
            let tau = (o.t_ns - t_ns) as f64 * 1e-9;
            let phi = Vector3::new(1.0, tau, tau * tau);
            ata += phi * phi.transpose();
            atp += phi * o.position_m.coords.transpose();
            cov += o.cov_m2;
            count += 1;
        }
        let inv = ata.try_inverse()?;
        let coef = inv * atp; // rows: a, b, c
        let at = |tau: f64| coef.transpose() * Vector3::new(1.0, tau, tau * tau);
        let worst = window
            .iter()
            .enumerate()
            .filter(|(k, _)| keep[*k])
            .map(|(k, o)| {
                let tau = (o.t_ns - t_ns) as f64 * 1e-9;
                (k, (o.position_m.coords - at(tau)).norm())
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match worst {
            Some((k, d)) if d > outlier_m => {
                keep[k] = false;
                if count <= 4 {
                    return None;
                }
            }
            _ => {
                // Var(a) = (AᵀA)⁻¹₀₀ σ², the window's mean covariance as σ².
                let cov_m2 = cov / f64::from(count) * inv[(0, 0)];
                return Some((
                    Point3::from(coef.row(0).transpose()),
                    cov_m2,
                    coef.row(1).transpose(),
                ));
            }
        }
    }
    None
}

/// Every camera's track at the grid times, each camera shifted by its time offset (camera `c`
/// is read at `t + time_offsets_ns[c]`); only steps that two or more cameras saw.
fn grid_samples(
    tracks: &[Track],
    time_offsets_ns: &[i64],
    grid: (i64, i64),
    options: &WandOptions,
) -> Vec<Vec<Sample>> {
    let (grid0_ns, steps) = grid;
    (0..steps)
        .filter_map(|k| {
            let t = grid0_ns + k * options.grid_ns;
            let st: Vec<Sample> = tracks
                .iter()
                .enumerate()
                .filter_map(|(camera, track)| {
                    let tc = t + time_offsets_ns[camera];
                    let (position_m, cov_m2, velocity_mps) =
                        sample_at(track, tc, options.max_gap_ns, options.outlier_threshold_m)?;
                    Some(Sample {
                        camera,
                        position_m,
                        cov_m2,
                        velocity_mps,
                    })
                })
                .collect();
            (st.len() >= 2).then_some(st)
        })
        .collect()
}

/// Pairs of positions of camera `c` and solved camera `s` at the steps both saw.
fn pairs(steps: &[Vec<Sample>], c: usize, s: usize) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for st in steps {
        let pc = st.iter().find(|x| x.camera == c);
        let ps = st.iter().find(|x| x.camera == s);
        if let (Some(pc), Some(ps)) = (pc, ps) {
            src.push(pc.position_m);
            dst.push(ps.position_m);
        }
    }
    (src, dst)
}

/// The median distance after a plain Umeyama fit of `src` onto `dst` (a robust score of how
/// well two tracks agree at a trial time offset).
fn median_fit_residual(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Option<f64> {
    let fit = crate::rigid::umeyama(src, dst, false).ok()?;
    let mut d: Vec<f64> = src
        .iter()
        .zip(dst)
        .map(|(a, b)| (fit.apply(a) - b).norm())
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied()
}

/// Inverse of a covariance, regularised so a zero or tiny covariance cannot dominate (a floor
/// of 0.1 mm standard deviation).
fn information(cov_m2: &Matrix3<f64>) -> Matrix3<f64> {
    let c = cov_m2 + Matrix3::identity() * 1e-8;
    c.try_inverse().unwrap_or_else(|| Matrix3::identity() * 1e8)
}

/// Parameters per camera: rotation (3), translation (3), time offset (1, s), lens correction
/// (6, [`LensCorrection`] order). The reference's pose, time offset and depth scale are gauges
/// and held fixed.
const P: usize = 7 + LENS_ESTIMATED;
/// Index of the first lens parameter in a camera's block.
const LENS: usize = 7;
type MatP = nalgebra::SMatrix<f64, P, P>;
type MatPx3 = nalgebra::SMatrix<f64, P, 3>;
type VecP = nalgebra::SVector<f64, P>;

/// Prior standard deviations of the lens parameters about the identity: the spread of real
/// devices' errors (focal ±1 %, principal point ±5 px at f ≈ 500, depth scale ±0.5 %, offset
/// ±5 mm, as uniform spreads: σ = half-width/√3). Well-seen parameters are the data's; the
/// prior holds the weakly seen ones (two cameras see the focal scale and principal point
/// hardly at all) where a factory calibration would be.
const LENS_PRIOR_SIGMA: [f64; LENS_ESTIMATED] = [0.0058, 0.0055, 0.0055, 0.0029, 0.0029];

/// One sample's contribution to the normal equations of its camera: the camera index, the P×P
/// block JᵀWJ, the P×3 coupling with the step's point (−JᵀW) and the gradient JᵀWr.
type CameraBlock = (usize, MatP, MatPx3, VecP);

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
    let mut tracks: Vec<Track> = Vec::new();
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
    let last_ns = observations.iter().map(|o| o.t_ns).max().unwrap_or(0);
    let grid = (grid0_ns, (last_ns - grid0_ns) / options.grid_ns.max(1) + 1);
    let n = names.len();
    let mut offsets_ns = vec![0i64; n];
    let steps = grid_samples(&tracks, &offsets_ns, grid, options);

    // (2) Chain the cameras to the reference by pairwise RANSAC + Umeyama, each camera at the
    // time offset against its partner that makes their tracks agree best.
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
        if options.estimate_time_offsets {
            offsets_ns[c] = search_time_offset(&tracks, &offsets_ns, grid, options, c, s);
        }
        let steps = grid_samples(&tracks, &offsets_ns, grid, options);
        let (src, dst) = pairs(&steps, c, s);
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

    // (3) Joint Gauss–Newton over poses and time offsets with the consensus points eliminated.
    let gate2 = options.outlier_threshold_m.powi(2);
    let map = lens_map();
    let mut lens = vec![LensCorrection::IDENTITY; n];
    // A sample in the reference frame with its information there.
    type State<'a> = (&'a [Isometry3<f64>], &'a [LensCorrection]);
    let place = |(poses, lens): State, x: &Sample| -> (Point3<f64>, Matrix3<f64>) {
        let r = poses[x.camera].rotation.to_rotation_matrix();
        let cov = lens[x.camera].apply_cov(&x.position_m, &x.cov_m2);
        (
            poses[x.camera] * lens[x.camera].apply(&x.position_m),
            information(&(r.matrix() * cov * r.matrix().transpose())),
        )
    };
    let consensus = |state: State, st: &[Sample], used: &[bool]| -> Option<Point3<f64>> {
        let mut info = Matrix3::zeros();
        let mut rhs = Vector3::zeros();
        for (x, _) in st.iter().zip(used).filter(|(_, u)| **u) {
            let (q, w) = place(state, x);
            info += w;
            rhs += w * q.coords;
        }
        info.try_inverse().map(|i| Point3::from(i * rhs))
    };
    let gate = |state: State, steps: &[Vec<Sample>]| -> Vec<Vec<bool>> {
        // Gate against the consensus of the current poses, dropping the worst sample of a step
        // until the rest agree: one gross outlier pulls the consensus of all and would
        // otherwise take the whole step with it.
        steps
            .iter()
            .map(|st| {
                let mut u = vec![true; st.len()];
                while u.iter().filter(|x| **x).count() >= 2 {
                    let Some(x) = consensus(state, st, &u) else {
                        break;
                    };
                    let worst = st
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| u[*k])
                        .map(|(k, s)| (k, (place(state, s).0 - x).norm_squared()))
                        .max_by(|a, b| a.1.total_cmp(&b.1));
                    match worst {
                        Some((k, r2)) if r2 > gate2 => u[k] = false,
                        _ => break,
                    }
                }
                if u.iter().filter(|x| **x).count() < 2 {
                    u.iter_mut().for_each(|x| *x = false);
                }
                u
            })
            .collect()
    };
    // The reduced normal equations at the current state, and χ² with its sample count.
    let normal_equations = |state: State,
                            steps: &[Vec<Sample>],
                            used: &[Vec<bool>]|
     -> (DMatrix<f64>, DVector<f64>, f64, usize) {
        let (poses, lens) = state;
        let dim = P * n;
        let mut s_mat = DMatrix::<f64>::zeros(dim, dim);
        let mut s_rhs = DVector::<f64>::zeros(dim);
        let (mut chi2, mut count) = (0.0, 0usize);
        for (st, u) in steps.iter().zip(used) {
            let Some(x) = consensus(state, st, u) else {
                continue;
            };
            // Per sample: residual r = T_c L_c(p(t + δ_c)) − X, Jacobians J_c = [−[q]×, I,
            // R v, R ∂L/∂θ] (left perturbation; v the track's velocity, L the lens
            // correction), J_X = −I; weight W.
            let mut d = Matrix3::zeros();
            let mut bx = Vector3::zeros();
            let mut blocks: Vec<CameraBlock> = Vec::new();
            for (s, _) in st.iter().zip(u).filter(|(_, u)| **u) {
                let pose = &poses[s.camera];
                let r_m = pose.rotation.to_rotation_matrix();
                let (q, w) = place(state, s);
                let r = q - x;
                chi2 += r.dot(&(w * r));
                count += 1;
                d += w;
                bx += -(w * r);
                let mut j = nalgebra::SMatrix::<f64, 3, P>::zeros();
                if s.camera != 0 {
                    j.fixed_view_mut::<3, 3>(0, 0)
                        .copy_from(&(-skew(&q.coords)));
                    j.fixed_view_mut::<3, 3>(0, 3)
                        .copy_from(&Matrix3::identity());
                    if options.estimate_time_offsets {
                        j.fixed_view_mut::<3, 1>(0, 6)
                            .copy_from(&(r_m.matrix() * s.velocity_mps));
                    }
                }
                if options.estimate_lens {
                    let mut jl =
                        r_m.matrix() * lens[s.camera].parameter_jacobian(&s.position_m) * map;
                    if s.camera == 0 {
                        // The reference's depth scale is the frame's scale: a gauge.
                        jl.column_mut(LENS_DEPTH_SCALE).fill(0.0);
                    }
                    j.fixed_view_mut::<3, LENS_ESTIMATED>(0, LENS)
                        .copy_from(&jl);
                }
                if s.camera == 0 && !options.estimate_lens {
                    continue;
                }
                let jtw = j.transpose() * w;
                blocks.push((s.camera, jtw * j, -jtw, jtw * r));
            }
            let Some(d_inv) = d.try_inverse() else {
                continue;
            };
            // Schur complement: S = A − B D⁻¹ Bᵀ, rhs = −b_c + B D⁻¹ b_x.
            for (ci, a, b, bc) in &blocks {
                let oi = P * ci;
                let mut v = s_mat.view_mut((oi, oi), (P, P));
                v += a;
                let mut r = s_rhs.rows_mut(oi, P);
                r += -bc + b * d_inv * bx;
                for (cj, _, bj, _) in &blocks {
                    let oj = P * cj;
                    let mut v = s_mat.view_mut((oi, oj), (P, P));
                    v -= b * d_inv * bj.transpose();
                }
            }
        }
        // Parameters without a Jacobian column (the reference's gauges, and whatever is not
        // estimated) are pinned so the system stays positive definite; the lens parameters get
        // their prior.
        for (c, lens_c) in lens.iter().enumerate() {
            for k in 0..P {
                let o = P * c + k;
                let pinned = (c == 0 && (k < LENS || k == LENS + LENS_DEPTH_SCALE))
                    || (k == 6 && !options.estimate_time_offsets)
                    || (k >= LENS && !options.estimate_lens);
                if pinned {
                    s_mat[(o, o)] = 1.0;
                    s_rhs[o] = 0.0;
                } else if k >= LENS {
                    let w = LENS_PRIOR_SIGMA[k - LENS].powi(-2);
                    let phi = |l: &LensCorrection| {
                        let t = l.to_array();
                        [t[0], t[1], t[3], t[4], t[5]]
                    };
                    let deviation =
                        phi(lens_c)[k - LENS] - phi(&LensCorrection::IDENTITY)[k - LENS];
                    s_mat[(o, o)] += w;
                    s_rhs[o] -= w * deviation;
                }
            }
        }
        (s_mat, s_rhs, chi2, count)
    };
    let mut iterations = 0;
    drop(steps);
    for it in 0..options.max_iterations {
        let steps = grid_samples(&tracks, &offsets_ns, grid, options);
        let used = gate((&poses, &lens), &steps);
        if n < 2 {
            break;
        }
        iterations = it + 1;
        let (s_mat, s_rhs, _, _) = normal_equations((&poses, &lens), &steps, &used);
        let Some(delta) = s_mat.cholesky().map(|c| c.solve(&s_rhs)) else {
            break;
        };
        let mut largest: f64 = 0.0;
        for (c, l) in lens.iter_mut().enumerate() {
            let dlt = map * delta.fixed_rows::<LENS_ESTIMATED>(P * c + LENS);
            largest = largest.max(dlt.amax());
            *l = l.plus(dlt.as_slice());
        }
        for (c, pose) in poses.iter_mut().enumerate().skip(1) {
            let dlt = delta.rows(P * c, P);
            let omega = Vector3::new(dlt[0], dlt[1], dlt[2]);
            let v = Vector3::new(dlt[3], dlt[4], dlt[5]);
            // A time step is bounded: far from the optimum the linearisation in time holds
            // over a few milliseconds only.
            let dt_ns = (dlt[6] * 1e9).clamp(-10e6, 10e6);
            offsets_ns[c] += dt_ns.round() as i64;
            largest = largest
                .max(omega.norm())
                .max(v.norm())
                .max(dt_ns.abs() * 1e-9);
            let step = Isometry3::from_parts(
                Translation3::from(v),
                UnitQuaternion::from_scaled_axis(omega),
            );
            *pose = step * *pose;
        }
        // Time offsets move in whole nanoseconds; poses below 1e-10.
        if largest < 1e-8 {
            break;
        }
    }
    let steps = grid_samples(&tracks, &offsets_ns, grid, options);
    let used = gate((&poses, &lens), &steps);
    // The offsets' uncertainty: the inverse of the reduced normal matrix, scaled by the
    // residual variance per degree of freedom (the tracker's σ need not be calibrated).
    let mut sigmas_ns = vec![0.0; n];
    if options.estimate_time_offsets && n >= 2 {
        let (s_mat, _, chi2, count) = normal_equations((&poses, &lens), &steps, &used);
        let dof = (3 * count)
            .saturating_sub(3 * steps.len() + P * (n - 1))
            .max(1);
        if let Some(inv) = s_mat.try_inverse() {
            for (c, sigma) in sigmas_ns.iter_mut().enumerate().skip(1) {
                let o = P * c + 6;
                *sigma = (inv[(o, o)].max(0.0) * chi2 / dof as f64).sqrt() * 1e9;
            }
        }
    }

    // Statistics per camera, at the final poses.
    let mut all_points: Vec<Point3<f64>> = Vec::new();
    let mut per_camera: Vec<(Vec<Point3<f64>>, f64, usize)> = vec![(Vec::new(), 0.0, 0); n];
    for (st, u) in steps.iter().zip(&used) {
        let Some(x) = consensus((&poses, &lens), st, u) else {
            for s in st {
                per_camera[s.camera].2 += 1;
            }
            continue;
        };
        all_points.push(x);
        for (s, ok) in st.iter().zip(u) {
            if *ok {
                per_camera[s.camera].0.push(x);
                per_camera[s.camera].1 += (place((&poses, &lens), s).0 - x).norm_squared();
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
        .zip(offsets_ns.iter().zip(&sigmas_ns))
        .zip(&lens)
        .map(
            |((((name, pose), (pts, sum2, outliers)), (offset, sigma)), lens)| {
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
                    time_offset_ns: *offset,
                    time_offset_sigma_ns: *sigma,
                    rms_residual_m: if pts.is_empty() {
                        0.0
                    } else {
                        (sum2 / m).sqrt()
                    },
                    observations: pts.len(),
                    outliers,
                    coverage: occupied.iter().filter(|o| **o).count() as f64
                        / occupied.len() as f64,
                    spread_m: [ev[0], ev[1], ev[2]],
                    lens: *lens,
                }
            },
        )
        .collect();
    Ok(WandCalibration {
        reference: options.reference.clone(),
        cameras,
        steps: steps.len(),
        iterations,
    })
}

/// The time offset of camera `c` against solved camera `s` whose tracks agree best: a coarse
/// scan over ±`max_time_offset_ns` in 4 ms steps, then 0.5 ms steps about the best (the joint
/// refinement takes it the rest of the way).
fn search_time_offset(
    tracks: &[Track],
    offsets_ns: &[i64],
    grid: (i64, i64),
    options: &WandOptions,
    c: usize,
    s: usize,
) -> i64 {
    let score = |offset_ns: i64| -> f64 {
        let mut trial = offsets_ns.to_vec();
        trial[c] = offset_ns;
        let steps = grid_samples(tracks, &trial, grid, options);
        let (src, dst) = pairs(&steps, c, s);
        if src.len() < options.min_shared_steps.max(3) {
            return f64::INFINITY;
        }
        median_fit_residual(&src, &dst).unwrap_or(f64::INFINITY)
    };
    let scan = |centre: i64, half: i64, step: i64| -> i64 {
        let mut best = (f64::INFINITY, centre);
        let mut t = centre - half;
        while t <= centre + half {
            let sc = score(t);
            if sc < best.0 {
                best = (sc, t);
            }
            t += step;
        }
        best.1
    };
    let base = offsets_ns[s];
    let coarse = scan(base, options.max_time_offset_ns, 4_000_000);
    scan(coarse, 4_000_000, 500_000)
}

/// The result of [`align_in_time`].
#[derive(Clone, Debug, PartialEq)]
pub struct TimeAlignment {
    /// How much later the points are stamped than the path for the same instant, ns.
    pub offset_ns: i64,
    /// Maps the points' frame, scaled by `scale`, into the path's frame: a point `p` is at
    /// `path_from_points · (scale · p)`.
    pub path_from_points: Isometry3<f64>,
    /// The points' frame's scale against the path's (1 unless fitted).
    pub scale: f64,
    /// RMS distance of the inlier pairs after the fit, metres.
    pub rms_m: f64,
    /// Pairs used (points with a path position at their time, within the inlier gate).
    pub inliers: usize,
}

/// Finds the time offset and rigid transform that put timed `points` (one frame, one clock)
/// onto a timed reference `path` (another frame, the reference clock): a scan over
/// `[lo_ns, hi_ns]` in 2 ms steps by the median residual of a plain Umeyama fit, a finer scan
/// in 0.25 ms steps about the best, a parabola through the RMS² of the inliers there, and a
/// final fit on the inliers (within `inlier_m`). `path` must be sorted by time. Used to put the
/// cameras on a robot's clock and frame, from a ball the robot carries along a logged path.
/// With `with_scale`, the final fit is a similarity (a frame whose scale is a gauge, as a wand
/// calibration's that estimated its cameras' depth scales, gets the robot's).
pub fn align_in_time(
    points: &[(i64, Point3<f64>)],
    path: &[(i64, Point3<f64>)],
    (lo_ns, hi_ns): (i64, i64),
    inlier_m: f64,
    with_scale: bool,
) -> Option<TimeAlignment> {
    let path_at = |t: i64| -> Option<Point3<f64>> {
        let i = path.partition_point(|(tp, _)| *tp <= t);
        let (ta, a) = path.get(i.checked_sub(1)?)?;
        let (tb, b) = path.get(i)?;
        let f = (t - ta) as f64 / (tb - ta).max(1) as f64;
        Some(a + (b - a) * f)
    };
    let pairs_at = |offset_ns: i64| -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
        points
            .iter()
            .filter_map(|(t, p)| Some((*p, path_at(t - offset_ns)?)))
            .unzip()
    };
    // The inlier RMS after a fit restricted to the inliers of a first fit, and that fit.
    let fit_at = |offset_ns: i64| -> Option<(f64, Isometry3<f64>, f64, usize)> {
        let (src, dst) = pairs_at(offset_ns);
        let first = crate::rigid::umeyama(&src, &dst, false).ok()?;
        let keep: Vec<usize> = (0..src.len())
            .filter(|&i| (first.apply(&src[i]) - dst[i]).norm() < inlier_m)
            .collect();
        let (s2, d2): (Vec<Point3<f64>>, Vec<Point3<f64>>) =
            keep.iter().map(|&i| (src[i], dst[i])).unzip();
        let fit = crate::rigid::umeyama(&s2, &d2, with_scale).ok()?;
        let sum2: f64 = s2
            .iter()
            .zip(&d2)
            .map(|(a, b)| (fit.apply(a) - b).norm_squared())
            .sum();
        let iso = Isometry3::from_parts(
            Translation3::from(fit.translation),
            UnitQuaternion::from_rotation_matrix(&fit.rotation),
        );
        Some((
            (sum2 / s2.len().max(1) as f64).sqrt(),
            iso,
            fit.scale,
            s2.len(),
        ))
    };
    let mut coarse = (f64::INFINITY, lo_ns);
    let mut t = lo_ns;
    while t <= hi_ns {
        let (src, dst) = pairs_at(t);
        if src.len() >= 10
            && let Some(m) = median_fit_residual(&src, &dst)
            && m < coarse.0
        {
            coarse = (m, t);
        }
        t += 2_000_000;
    }
    if !coarse.0.is_finite() {
        return None;
    }
    let fine: Vec<(i64, f64)> = (-12..=12)
        .filter_map(|k| {
            let t = coarse.1 + k * 250_000;
            fit_at(t).map(|(rms, _, _, _)| (t, rms * rms))
        })
        .collect();
    let best = fine.iter().min_by(|a, b| a.1.total_cmp(&b.1))?.0;
    // A parabola through the best and its neighbours.
    let value = |t: i64| fine.iter().find(|(x, _)| *x == t).map(|(_, v)| *v);
    let offset_ns = match (value(best - 250_000), value(best), value(best + 250_000)) {
        (Some(a), Some(b), Some(c)) if a + c - 2.0 * b > 0.0 => {
            best + ((a - c) / (2.0 * (a + c - 2.0 * b)) * 250_000.0).round() as i64
        }
        _ => best,
    };
    let (rms_m, path_from_points, scale, inliers) = fit_at(offset_ns)?;
    Some(TimeAlignment {
        offset_ns,
        path_from_points,
        scale,
        rms_m,
        inliers,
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
            // The outliers are dropped inside each grid step's local fit (so few steps are
            // gated as a whole); the residual is near the noise.
            assert!(c.outliers <= 80, "{c:?}");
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
    fn time_offsets_are_recovered_jointly_with_the_poses() {
        // Temporal calibration: cameras whose frames reach the host 37, −21 and 64 ms later
        // than the reference's stamp the same instant that much later. A known latency on
        // synthetic data, with Kinect-like noise and outliers.
        let truth = ring(4);
        let latency_ns = [0i64, 37_000_000, -21_000_000, 64_000_000];
        let mut obs = simulate(&truth, 0.001, 0.004, 0.03);
        for o in &mut obs {
            let c: usize = o.camera[3..].parse().expect("camN");
            o.t_ns += latency_ns[c];
        }
        let cal = calibrate_wand(&obs, &WandOptions::new("cam0")).expect("calibrates");
        for (c, (rot_deg, trans_m)) in cal.cameras.iter().zip(errors(&cal, &truth)) {
            let i: usize = c.name[3..].parse().expect("camN");
            let err_ms = (c.time_offset_ns - latency_ns[i]) as f64 * 1e-6;
            println!(
                "{}: offset error {err_ms:.3} ms, σ {:.3} ms",
                c.name,
                c.time_offset_sigma_ns * 1e-6
            );
            // The bar: each camera's latency within 2 ms.
            assert!(err_ms.abs() < 2.0, "{}: {err_ms} ms", c.name);
            assert!(
                rot_deg < 0.1 && trans_m < 0.002,
                "{}: {rot_deg}° {trans_m} m",
                c.name
            );
            if i > 0 {
                // An uncertainty is reported. It is optimistic (neighbouring grid steps share
                // observations through the local fits, which the covariance ignores), so it is
                // not asserted to bound the error.
                assert!(c.time_offset_sigma_ns > 0.0, "{c:?}");
            }
        }
        // Without temporal calibration the same data give worse poses and no offsets.
        let plain = calibrate_wand(
            &obs,
            &WandOptions {
                estimate_time_offsets: false,
                ..WandOptions::new("cam0")
            },
        )
        .expect("calibrates");
        assert!(plain.cameras.iter().all(|c| c.time_offset_ns == 0));
        let worst = |e: &[(f64, f64)]| e.iter().map(|x| x.1).fold(0.0, f64::max);
        assert!(worst(&errors(&plain, &truth)) > worst(&errors(&cal, &truth)));
    }

    /// The point a camera whose measurements `truth` corrects reports for a true point.
    fn measured_by(truth: &LensCorrection, p: &Point3<f64>) -> Point3<f64> {
        let z = (p.z - truth.depth_offset_m) / truth.depth_scale;
        let xn = (p.x / p.z - truth.b_x) / truth.a_x;
        let yn = (p.y / p.z - truth.b_y) / truth.a_y;
        Point3::new(xn * z, yn * z, z)
    }

    #[test]
    fn lens_and_depth_errors_are_estimated_with_the_poses() {
        // Four cameras whose factory calibration is off as real devices' are: focal ±1 % (square
        // pixels: the same for both axes), principal point ±5 px (f 525), depth scale ±0.5 %,
        // offset ±5 mm. The reference's depth
        // scale is the frame's scale (a gauge, fixed by a robot frame later), so it is exact.
        let truth = ring(4);
        let errors_true = [
            (0.008, 4.0, 0.008, -3.0, 0.0, 0.004),
            (-0.009, -5.0, -0.009, 2.0, 0.0045, -0.005),
            (0.004, 3.0, 0.004, -4.5, -0.004, 0.003),
            (-0.006, -2.0, -0.006, 5.0, 0.003, -0.002),
        ];
        let lens_true: Vec<LensCorrection> = errors_true
            .iter()
            .map(|&(fx, cx, fy, cy, s, o)| {
                let (f_x, f_y) = (525.0 * (1.0 + fx), 525.0 * (1.0 + fy));
                LensCorrection {
                    a_x: 525.0 / f_x,
                    b_x: -cx / f_x,
                    a_y: 525.0 / f_y,
                    b_y: -cy / f_y,
                    depth_scale: 1.0 / (1.0 + s),
                    depth_offset_m: -o / (1.0 + s),
                }
            })
            .collect();
        // The tracker's noise on a ball at 2 m (0.5 mm across the ray, 2 mm along it; at twice
        // that, the pessimistic noise of the tests above, the same solve lands within 3 mm).
        let mut obs = simulate(&truth, 0.0005, 0.002, 0.03);
        for o in &mut obs {
            let c: usize = o.camera[3..].parse().expect("camN");
            o.position_m = measured_by(&lens_true[c], &o.position_m);
        }
        let options = WandOptions {
            estimate_lens: true,
            ..WandOptions::new("cam0")
        };
        let cal = calibrate_wand(&obs, &options).expect("calibrates");
        let plain = calibrate_wand(&obs, &WandOptions::new("cam0")).expect("calibrates");
        // The RMS over a path through the work volume of each camera's point against the truth,
        // through the estimated pose and correction; the worst camera's (as `eval` reports it).
        let volume_error = |cal: &WandCalibration| -> f64 {
            let mut worst: f64 = 0.0;
            for c in &cal.cameras {
                let i: usize = c.name[3..].parse().expect("camN");
                let mut sum2 = 0.0;
                for k in 0..200 {
                    let t = k as f64 * 0.15;
                    let p_booth = Point3::new(
                        0.4 * (0.42 * t).sin(),
                        0.4 * (0.58 * t + 0.5).sin(),
                        1.2 + 0.35 * (0.74 * t).sin(),
                    );
                    let measured = measured_by(&lens_true[i], &(truth[i].inverse() * p_booth));
                    let est = truth[0] * c.reference_from_camera * c.lens.apply(&measured);
                    sum2 += (est - p_booth).norm_squared();
                }
                worst = worst.max((sum2 / 200.0).sqrt());
            }
            worst
        };
        let (with, without) = (volume_error(&cal), volume_error(&plain));
        println!(
            "worst work-volume error {:.2} mm with lens estimation, {:.2} mm without",
            with * 1e3,
            without * 1e3
        );
        assert!(with < 0.002, "{with} m");
        assert!(without > 2.0 * with, "{without} m vs {with} m");
        for c in &cal.cameras {
            let i: usize = c.name[3..].parse().expect("camN");
            let scale_error = c.lens.depth_scale_error() - lens_true[i].depth_scale_error();
            // The bar: depth scale within 0.1 %.
            assert!(scale_error.abs() < 0.001, "{}: {scale_error}", c.name);
        }
        // Off, nothing is estimated.
        assert!(plain.cameras.iter().all(|c| c.lens.is_identity()));
    }

    #[test]
    fn a_timed_path_gives_the_time_offset_and_the_frame() {
        // A ball on a robot: the path logged at 250 Hz in the robot's frame; a camera sees it
        // 47.3 ms late, 30 fps, 1 mm noise, in its own frame.
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let noise = Normal::new(0.0, 0.001).expect("sigma");
        let at = |t_s: f64| {
            Point3::new(
                0.3 * (1.1 * t_s).sin(),
                0.2 * (0.7 * t_s + 0.3).sin(),
                1.0 + 0.15 * (1.9 * t_s).sin(),
            )
        };
        let path: Vec<(i64, Point3<f64>)> = (0..2500)
            .map(|k| (k * 4_000_000, at(k as f64 * 0.004)))
            .collect();
        let camera_from_robot = ring(3)[1].inverse();
        let points: Vec<(i64, Point3<f64>)> = (0..290)
            .map(|k| {
                let t = 100_000_000 + k * 33_333_333;
                let p = camera_from_robot * at(t as f64 * 1e-9)
                    + Vector3::new(noise.sample(&mut rng), noise.sample(&mut rng), 0.0);
                (t + 47_300_000, p)
            })
            .collect();
        let a = align_in_time(&points, &path, (0, 200_000_000), 0.01, false).expect("aligned");
        assert_eq!(a.scale, 1.0);
        assert!((a.offset_ns - 47_300_000).abs() < 1_000_000, "{a:?}");
        let err = a.path_from_points * camera_from_robot;
        assert!(err.rotation.angle().to_degrees() < 0.1, "{err:?}");
        assert!(err.translation.vector.norm() < 0.002, "{err:?}");
        assert!(a.inliers > 250 && a.rms_m < 0.002, "{a:?}");
        // Points in a frame 0.4 % too large (a depth-scale gauge): the similarity finds it.
        let scaled: Vec<(i64, Point3<f64>)> = points.iter().map(|(t, p)| (*t, p * 1.004)).collect();
        let a = align_in_time(&scaled, &path, (0, 200_000_000), 0.01, true).expect("aligned");
        assert!((a.scale * 1.004 - 1.0).abs() < 2e-4, "{a:?}");
        let err = a.path_from_points * camera_from_robot;
        assert!(err.translation.vector.norm() < 0.002, "{err:?}");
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
