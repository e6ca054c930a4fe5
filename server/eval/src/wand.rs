//! The wand calibration on the simulator: renders and tracks every camera of a scenario (the
//! `wand` built-in), maps each frame's arrival stamp through the simulated clock sync, feeds the
//! camera-frame marker positions to [`boothcap_geometry::wand::calibrate_wand`] (poses and each
//! camera's time offset against the reference), then puts the cameras in the robot's frame and
//! on its clock with a robot phase: the robot carries the ball along a logged path (TCP with
//! 0.5 mm noise, stamped on the aggregator's clock) and [`boothcap_geometry::wand::align_in_time`]
//! finds the booth frame and the reference camera's absolute latency. With lens estimation on
//! (the default), the wand solve also estimates each camera's focal scale, principal point,
//! depth scale and offset ([`boothcap_geometry::lens_correction::LensCorrection`]), and the
//! robot phase, a similarity, gives the frame its scale (the wand alone cannot). Compares
//! everything with the simulator's truth, which the estimate never sees.

use boothcap_geometry::camera_correction::CameraCorrection;
use boothcap_geometry::fusion::Observation;
use boothcap_geometry::lens_correction::LensCorrection;
use boothcap_geometry::math::{Isometry3, Matrix3, Point3, Vector3};
use boothcap_geometry::wand::{WandOptions, align_in_time, calibrate_wand};
use boothcap_protocol::Data;
use boothcap_sim::{Motion, Scenario};
use serde::Serialize;

use crate::{EvalError, camera_frames};

/// One camera's calibration against the truth.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct WandCameraRow {
    pub name: String,
    pub rotation_error_deg: f64,
    /// Distance between the estimated and the true camera centre, metres.
    pub translation_error_m: f64,
    /// RMS distance, over the wand's true path, between where the estimated and the true pose
    /// put the same camera-frame point, metres: the error a marker in the work volume sees
    /// (a camera centre's error is mostly the rotation error times the 2 m lever arm).
    pub work_volume_error_m: f64,
    pub rms_residual_m: f64,
    pub observations: usize,
    pub outliers: usize,
    pub coverage: f64,
    pub spread_m: [f64; 3],
    /// The estimated `booth_from_camera` (the robot-frame calibration's
    /// `booth_from_reference` times the estimated `reference_from_camera`), row-major 4×4.
    pub booth_from_camera: [[f64; 4]; 4],
    /// Estimated device latency (exposure → host stamp), ms: the reference's from the robot
    /// phase plus this camera's offset against the reference from the wand.
    pub latency_ms: f64,
    /// Its standard deviation from the wand refinement, ms (the reference's own is in
    /// [`BoothFrameReport`]).
    pub latency_sigma_ms: f64,
    /// |estimated − simulated| latency, ms.
    pub latency_error_ms: f64,
    /// The estimated correction of this camera's points (the identity when not estimated).
    pub lens: LensCorrection,
    /// The depth scale error the correction undoes, per cent, and the simulator's.
    pub depth_scale_error_pct: f64,
    pub true_depth_scale_error_pct: f64,
}

/// The robot-frame calibration: the booth frame and the reference camera's clock.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BoothFrameReport {
    /// Robot log samples (250 Hz).
    pub robot_samples: usize,
    /// Camera observations paired with the log.
    pub inliers: usize,
    /// RMS distance of the paired observations from the robot's path after the fit, metres.
    pub rms_m: f64,
    /// The reference camera's estimated latency, ms.
    pub reference_latency_ms: f64,
    /// The wand frame's scale against the robot's (1 when lens estimation is off).
    pub scale: f64,
}

/// The result of a simulated wand calibration: per camera, and the worst camera.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct WandReport {
    pub reference: String,
    pub steps: usize,
    pub iterations: usize,
    pub cameras: Vec<WandCameraRow>,
    pub rotation_error_deg: f64,
    pub translation_error_m: f64,
    pub work_volume_error_m: f64,
    /// Worst camera's latency error, ms.
    pub latency_error_ms: f64,
    /// Worst camera's |estimated − simulated| depth scale error, per cent (0 when not
    /// estimated).
    pub depth_scale_error_pct: f64,
    pub booth_frame: BoothFrameReport,
}

/// Camera-frame observations of the scenario's first marker from every camera, through the real
/// tracker and wire codec, each stamped on arrival by its host clock and mapped to aggregator
/// time by the simulated clock sync (so they still carry each camera's device latency).
pub fn wand_observations(
    scenario: &Scenario,
    start_ns: i64,
    duration_ns: i64,
) -> Result<Vec<Observation>, EvalError> {
    let per_camera: Vec<Result<Vec<crate::CameraFrame>, EvalError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..scenario.cameras.len())
            .map(|i| scope.spawn(move || camera_frames(scenario, i, start_ns, duration_ns)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Ok(Vec::new())))
            .collect()
    });
    let tool = scenario
        .markers
        .first()
        .map(|m| m.name.clone())
        .unwrap_or_default();
    let mut out = Vec::new();
    for (i, frames) in per_camera.into_iter().enumerate() {
        let cam = &scenario.cameras[i];
        let sync = crate::timing::SyncTimeline::simulate(
            cam,
            start_ns,
            start_ns + duration_ns + 1_000_000_000,
        );
        for f in frames? {
            let Data::Markers(batch) = &f.data else {
                continue;
            };
            let Some(t_ns) = sync.map(f.t_capture_ns, f.t_arrival_ns) else {
                continue;
            };
            for m in batch
                .markers
                .iter()
                .filter(|m| m.has_position() && m.name == tool)
            {
                let [x, y, z] = m.position_m.map(f64::from);
                let [sx, sy, sz] = m.sigma_m.map(f64::from);
                out.push(Observation {
                    camera: cam.name.clone(),
                    target: m.name.clone(),
                    t_ns: m.t_seen_ns(t_ns),
                    position_m: Point3::new(x, y, z),
                    cov_m2: Matrix3::from_diagonal(&Vector3::new(sx * sx, sy * sy, sz * sz)),
                });
            }
        }
    }
    Ok(out)
}

/// Length of the robot phase, ns.
pub const ROBOT_PHASE_NS: i64 = 8_000_000_000;
/// The robot controller's TCP log: rate and noise (an industrial robot's repeatability).
const ROBOT_LOG_PERIOD_NS: i64 = 4_000_000;
const ROBOT_NOISE_M: f64 = 0.0005;

/// The robot phase before a wand phase: the wand's cameras and ball, the ball on the robot's
/// flange along the seed's box path (±0.15 × 0.12 × 0.1 m at 0.3 m/s) about the wand's centre.
pub fn robot_phase_for(wand: &Scenario) -> Scenario {
    let centre = match &wand.motion {
        Motion::Lissajous { centre_m, .. } => *centre_m,
        other => other.position_at(wand.start_ns),
    };
    // Cameras close to the work see a smaller volume (as for the wand): the path shrinks to
    // stay within a third of the distance to the nearest camera.
    let nearest_m = wand
        .cameras
        .iter()
        .map(|c| (c.booth_from_camera.translation.vector - centre.coords).norm())
        .fold(f64::INFINITY, f64::min);
    let scale = (nearest_m / 3.0 / 0.2).min(1.0);
    let mut robot = wand.clone();
    robot.name = format!("{}-robot", wand.name);
    robot.motion =
        Motion::robot_test_path(centre, Vector3::new(0.15, 0.12, 0.1) * scale, 0.3 * scale);
    robot.seed = wand.seed ^ 0x0B07;
    robot.duration_ns = ROBOT_PHASE_NS;
    robot.start_ns = wand.start_ns - ROBOT_PHASE_NS - 1_000_000_000;
    robot
}

/// The robot's logged TCP path (the ball's true centre plus 0.5 mm noise, seeded), in the robot
/// (booth) frame on the aggregator's clock.
fn robot_log(robot: &Scenario) -> Vec<(i64, Point3<f64>)> {
    let name = robot
        .markers
        .first()
        .map(|m| m.name.clone())
        .unwrap_or_default();
    let mut z = robot.seed;
    let mut gauss = move || {
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((x ^ (x >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + 1e-300
        };
        let (u1, u2) = (next(), next());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    (0..=robot.duration_ns / ROBOT_LOG_PERIOD_NS)
        .filter_map(|k| {
            let t = robot.start_ns + k * ROBOT_LOG_PERIOD_NS;
            let p = crate::truth_at(robot, &name, t)?;
            let e = Vector3::new(gauss(), gauss(), gauss()) * ROBOT_NOISE_M;
            Some((t, p + e))
        })
        .collect()
}

/// Calibrates the scenario's cameras from a simulated wand phase (poses and time offsets against
/// its first camera), places them in the robot's frame and clock by a robot phase, and compares
/// with the truth.
pub fn evaluate_wand(
    scenario: &Scenario,
    start_ns: i64,
    duration_ns: i64,
    estimate_lens: bool,
) -> Result<WandReport, EvalError> {
    let observations = wand_observations(scenario, start_ns, duration_ns)?;
    let reference = scenario
        .cameras
        .first()
        .map(|c| c.name.clone())
        .unwrap_or_default();
    let options = WandOptions {
        estimate_lens,
        ..WandOptions::new(&reference)
    };
    let cal = calibrate_wand(&observations, &options)?;

    // The robot phase: every camera's observations of the carried ball, on the reference's
    // time (less the camera's offset) and in its frame, against the robot's log.
    let mut wand_at = scenario.clone();
    wand_at.start_ns = start_ns;
    let robot = robot_phase_for(&wand_at);
    let log = robot_log(&robot);
    let seen = wand_observations(&robot, robot.start_ns, robot.duration_ns)?;
    let points: Vec<(i64, Point3<f64>)> = seen
        .iter()
        .filter_map(|o| {
            let c = cal.cameras.iter().find(|c| c.name == o.camera)?;
            let correction = CameraCorrection::from_wand(c);
            Some((
                correction.time_ns(o.t_ns),
                c.reference_from_camera * correction.point(&o.position_m),
            ))
        })
        .collect();
    let aligned = align_in_time(
        &points,
        &log,
        (-50_000_000, 250_000_000),
        0.01,
        estimate_lens,
    )
    .ok_or_else(|| EvalError::Uncalibrated(format!("{reference} (robot phase)")))?;
    let booth_from_reference = aligned.path_from_points;
    // The wand frame on the robot's scale.
    let cal = cal.scaled(aligned.scale);
    let path: Vec<Point3<f64>> = (0..200)
        .filter_map(|k| {
            let t = start_ns + duration_ns / 200 * k;
            crate::truth_at(scenario, &scenario.markers.first()?.name, t)
        })
        .collect();
    let cameras: Vec<WandCameraRow> = cal
        .cameras
        .iter()
        .filter_map(|c| {
            let truth = scenario.cameras.iter().find(|s| s.name == c.name)?;
            let est: Isometry3<f64> = booth_from_reference * c.reference_from_camera;
            let err = est.inverse() * truth.booth_from_camera;
            // Where the estimate puts what the camera measures of each point of the path (the
            // measurement without noise: the true point seen through the true optics and
            // decoded with the factory calibration, then corrected).
            let camera_from_booth = truth.booth_from_camera.inverse();
            let work_volume_error_m = (path
                .iter()
                .map(|p| {
                    let measured = factory_measurement(truth, &(camera_from_booth * p));
                    (est * c.lens.apply(&measured) - p).norm_squared()
                })
                .sum::<f64>()
                / path.len().max(1) as f64)
                .sqrt();
            let latency_ns = aligned.offset_ns + c.time_offset_ns;
            Some(WandCameraRow {
                name: c.name.clone(),
                rotation_error_deg: err.rotation.angle().to_degrees(),
                translation_error_m: (est.translation.vector
                    - truth.booth_from_camera.translation.vector)
                    .norm(),
                work_volume_error_m,
                rms_residual_m: c.rms_residual_m,
                observations: c.observations,
                outliers: c.outliers,
                coverage: c.coverage,
                spread_m: c.spread_m,
                booth_from_camera: boothcap_geometry::math::to_row_major(&est),
                latency_ms: latency_ns as f64 * 1e-6,
                latency_sigma_ms: c.time_offset_sigma_ns * 1e-6,
                latency_error_ms: (latency_ns - truth.latency_ns).abs() as f64 * 1e-6,
                lens: c.lens,
                depth_scale_error_pct: if estimate_lens {
                    c.lens.depth_scale_error() * 100.0
                } else {
                    0.0
                },
                true_depth_scale_error_pct: truth.optics.depth_scale_error * 100.0,
            })
        })
        .collect();
    let worst = |f: fn(&WandCameraRow) -> f64| cameras.iter().map(f).fold(0.0, f64::max);
    Ok(WandReport {
        reference,
        steps: cal.steps,
        iterations: cal.iterations,
        rotation_error_deg: worst(|c| c.rotation_error_deg),
        translation_error_m: worst(|c| c.translation_error_m),
        work_volume_error_m: worst(|c| c.work_volume_error_m),
        latency_error_ms: worst(|c| c.latency_error_ms),
        depth_scale_error_pct: if estimate_lens {
            worst(|c| (c.depth_scale_error_pct - c.true_depth_scale_error_pct).abs())
        } else {
            0.0
        },
        booth_frame: BoothFrameReport {
            robot_samples: log.len(),
            inliers: aligned.inliers,
            rms_m: aligned.rms_m,
            reference_latency_ms: aligned.offset_ns as f64 * 1e-6,
            scale: aligned.scale,
        },
        cameras,
    })
}

/// What `camera`'s pipeline measures, without noise, of a point at `p_camera` (its true camera
/// frame): the point imaged through the true intrinsics and lens, undistorted with the factory
/// lens, deprojected with the factory intrinsics at the biased depth. Scoring only.
fn factory_measurement(camera: &boothcap_sim::SimCamera, p_camera: &Point3<f64>) -> Point3<f64> {
    let optics = &camera.optics;
    let factory = camera.intrinsics;
    let true_k = optics.true_intrinsics(&factory);
    let Some((u, v)) = true_k.project_distorted(&optics.distortion, p_camera) else {
        return *p_camera;
    };
    let ray_z1 = factory.ray_z1_distorted(&optics.factory_distortion, u, v);
    // The tracker puts the centre on the undistorted ray at the depth it read.
    Point3::from(ray_z1 * optics.depth_reading_m(p_camera.z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wand_scenario_calibrates_three_cameras_within_a_tenth_of_a_degree() {
        let set = boothcap_sim::builtin("wand", 3).expect("wand");
        let s = &set[0];
        let report = evaluate_wand(s, s.start_ns, s.duration_ns, true).expect("calibrates");
        for c in &report.cameras {
            println!(
                "{}: latency {:.2} ± {:.2} ms (error {:.2} ms)",
                c.name, c.latency_ms, c.latency_sigma_ms, c.latency_error_ms
            );
            println!(
                "{}: {:.4}° {:.2} mm (work volume {:.2} mm), rms {:.2} mm, {} obs, {} outliers, \
                 coverage {:.2}, spread {:?}",
                c.name,
                c.rotation_error_deg,
                c.translation_error_m * 1e3,
                c.work_volume_error_m * 1e3,
                c.rms_residual_m * 1e3,
                c.observations,
                c.outliers,
                c.coverage,
                c.spread_m
            );
        }
        assert_eq!(report.cameras.len(), 3);
        assert!(report.rotation_error_deg < 0.1, "{report:?}");
        // Measured: worst 0.055°, camera centre 2.1 mm, 1.7 mm RMS in the work volume. The floor is
        // the tracker's, not the solver's: its centroids sit 1.3–1.7 mm towards image-up (the
        // ball is lit from above), a bias that differs between views and that no choice of
        // poses can explain away; with unbiased points the solver lands within 0.005° and
        // 0.2 mm (the geometry crate's tests).
        // The bars: worst camera within 0.1° and 2 mm in the work volume (every realism
        // factor on: intrinsics, lens, depth bias, timing), depth scale within 0.1 %. The camera
        // centre itself is not a bar: with the depth offset estimated, a camera may slide along
        // its axis against its offset at almost no cost in the work volume (ARCHITECTURE.md).
        assert!(report.work_volume_error_m < 0.002, "{report:?}");
        assert!(report.depth_scale_error_pct < 0.1, "{report:?}");
        assert!(report.translation_error_m < 0.02, "{report:?}");
        assert!(
            report.cameras.iter().all(|c| c.observations > 850),
            "{report:?}"
        );
        assert!(
            report.cameras.iter().all(|c| c.rms_residual_m < 0.002),
            "{report:?}"
        );
        assert!(
            report.cameras.iter().all(|c| c.coverage >= 0.4),
            "{report:?}"
        );
    }
}
