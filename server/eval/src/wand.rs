//! The wand calibration on the simulator: renders and tracks every camera of a scenario (the
//! `wand` built-in), feeds the camera-frame marker positions to
//! [`boothcap_geometry::wand::calibrate_wand`], and compares the poses it finds with the
//! simulator's true ones.

use boothcap_geometry::fusion::Observation;
use boothcap_geometry::math::{Isometry3, Matrix3, Point3, Vector3};
use boothcap_geometry::wand::{WandOptions, calibrate_wand};
use boothcap_protocol::Data;
use boothcap_sim::Scenario;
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
    /// The estimated `booth_from_camera` (the reference camera's true pose times the
    /// estimated `reference_from_camera`), row-major 4×4.
    pub booth_from_camera: [[f64; 4]; 4],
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
}

/// Camera-frame observations of the scenario's first marker from every camera, in true
/// (aggregator) time, through the real tracker and wire codec.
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
        for f in frames? {
            let Data::Markers(batch) = &f.data else {
                continue;
            };
            // The clock offset is known in process (live, clock sync estimates it).
            let t_ns = f.t_capture_ns - cam.clock_offset_ns;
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
                    t_ns,
                    position_m: Point3::new(x, y, z),
                    cov_m2: Matrix3::from_diagonal(&Vector3::new(sx * sx, sy * sy, sz * sz)),
                });
            }
        }
    }
    Ok(out)
}

/// Calibrates the scenario's cameras against its first camera from a simulated wand phase and
/// compares with the true poses (the gauge fixed by the reference camera's true pose).
pub fn evaluate_wand(
    scenario: &Scenario,
    start_ns: i64,
    duration_ns: i64,
) -> Result<WandReport, EvalError> {
    let observations = wand_observations(scenario, start_ns, duration_ns)?;
    let reference = scenario
        .cameras
        .first()
        .map(|c| c.name.clone())
        .unwrap_or_default();
    let cal = calibrate_wand(&observations, &WandOptions::new(&reference))?;
    let booth_from_reference = scenario.cameras[0].booth_from_camera;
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
            let est_from_true = est * truth.booth_from_camera.inverse();
            let work_volume_error_m = (path
                .iter()
                .map(|p| (est_from_true * p - p).norm_squared())
                .sum::<f64>()
                / path.len().max(1) as f64)
                .sqrt();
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
            })
        })
        .collect();
    Ok(WandReport {
        reference,
        steps: cal.steps,
        iterations: cal.iterations,
        rotation_error_deg: cameras
            .iter()
            .map(|c| c.rotation_error_deg)
            .fold(0.0, f64::max),
        translation_error_m: cameras
            .iter()
            .map(|c| c.translation_error_m)
            .fold(0.0, f64::max),
        work_volume_error_m: cameras
            .iter()
            .map(|c| c.work_volume_error_m)
            .fold(0.0, f64::max),
        cameras,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wand_scenario_calibrates_three_cameras_within_a_tenth_of_a_degree() {
        let set = boothcap_sim::builtin("wand", 3).expect("wand");
        let s = &set[0];
        let report = evaluate_wand(s, s.start_ns, s.duration_ns).expect("calibrates");
        for c in &report.cameras {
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
        assert!(report.translation_error_m < 0.003, "{report:?}");
        assert!(report.work_volume_error_m < 0.002, "{report:?}");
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
