//! Robot reference points (the marker's fused booth position with the robot's coordinates the
//! user enters) and the robot frame solved from them (Umeyama, with each point's residual).

use boothcap_geometry::math::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use boothcap_protocol::check_name;
use serde::Serialize;

use super::{CalibrationError, NewRecord, Record, apply, lock, store};
use crate::{AppState, now_ns};

/// A robot reference point takes the marker's fused position only if it is this recent, ns.
const FRESH_FUSED_NS: i64 = 500_000_000;

/// A robot reference point: the marker's fused booth position and the robot's coordinates.
#[derive(Clone, Copy, Debug, Serialize, utoipa::ToSchema)]
pub struct RobotPoint {
    pub booth_m: [f64; 3],
    pub robot_m: [f64; 3],
}

/// The robot points taken so far, as `/api/calibrations/robot/points` answers them.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct RobotPoints {
    pub points: Vec<RobotPoint>,
}

fn points_json(points: &[RobotPoint]) -> RobotPoints {
    RobotPoints {
        points: points.to_vec(),
    }
}

/// The points taken so far.
pub fn points(state: &AppState) -> RobotPoints {
    points_json(&lock(&state.calibrations.robot_points))
}

/// Takes a point: `marker`'s fused position now with the robot's coordinates `robot_m`;
/// returns all points.
pub fn add_point(
    state: &AppState,
    marker: Option<String>,
    robot_m: [f64; 3],
) -> Result<RobotPoints, CalibrationError> {
    let marker = marker.unwrap_or_else(|| "blue".to_owned());
    check_name("field `marker`", &marker).map_err(CalibrationError::Invalid)?;
    let latest = lock(&state.calibrations.latest_fused).get(&marker).copied();
    let booth = match latest {
        Some((t, p)) if now_ns() - t <= FRESH_FUSED_NS => p,
        _ => {
            return Err(CalibrationError::Unsolvable(format!(
                "the marker {marker:?} is not seen now: hold it where the cameras see it"
            )));
        }
    };
    let mut points = lock(&state.calibrations.robot_points);
    points.push(RobotPoint {
        booth_m: [booth.x, booth.y, booth.z],
        robot_m,
    });
    Ok(points_json(&points))
}

/// Farthest a robot point may lie from the robot's base, m: further is millimetres typed as
/// metres (no paint robot reaches 10 m).
pub const MAX_ROBOT_COORDINATE_M: f64 = 10.0;

/// Forgets every point; returns the (empty) points.
pub fn clear(state: &AppState) -> RobotPoints {
    let mut points = lock(&state.calibrations.robot_points);
    points.clear();
    points_json(&points)
}

/// A robot-frame fit: `robot_from_booth`, its RMS residual and each point's residual, m.
#[derive(Clone, Debug)]
pub struct RobotFit {
    pub robot_from_booth: Isometry3<f64>,
    pub rms_m: f64,
    pub residuals_m: Vec<f64>,
}

/// The RMS residual past which a robot-frame fit is refused unless forced, m.
pub const MAX_ROBOT_RMS_M: f64 = 0.005;

/// `robot_from_booth` from point pairs (Umeyama, no scale) and its residuals, or why not.
pub fn solve_robot(points: &[RobotPoint]) -> Result<RobotFit, String> {
    if points.len() < 3 {
        return Err(format!(
            "need at least 3 robot points, have {}",
            points.len()
        ));
    }
    let booth: Vec<Point3<f64>> = points.iter().map(|p| Point3::from(p.booth_m)).collect();
    let robot: Vec<Point3<f64>> = points.iter().map(|p| Point3::from(p.robot_m)).collect();
    // Non-collinear: the points' spread across their main direction must be a few millimetres.
    let mean = booth.iter().map(|p| p.coords).sum::<Vector3<f64>>() / booth.len() as f64;
    let cov = booth
        .iter()
        .map(|p| (p.coords - mean) * (p.coords - mean).transpose())
        .sum::<Matrix3<f64>>()
        / booth.len() as f64;
    let mut ev: Vec<f64> = cov.symmetric_eigen().eigenvalues.iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    if ev[1].max(0.0).sqrt() < 0.005 {
        return Err(
            "the robot points are (nearly) on one line: add one off the line they make".to_owned(),
        );
    }
    let fit =
        boothcap_geometry::rigid::umeyama(&booth, &robot, false).map_err(|e| e.to_string())?;
    let robot_from_booth = Isometry3::from_parts(
        Translation3::from(fit.translation),
        UnitQuaternion::from_rotation_matrix(&fit.rotation),
    );
    let residuals_m: Vec<f64> = booth
        .iter()
        .zip(&robot)
        .map(|(b, r)| (robot_from_booth * b - r).norm())
        .collect();
    let rms_m = (residuals_m.iter().map(|r| r * r).sum::<f64>() / residuals_m.len() as f64).sqrt();
    Ok(RobotFit {
        robot_from_booth,
        rms_m,
        residuals_m,
    })
}

/// What `POST /api/calibrations/robot/solve` answers: the applied record and each point's
/// residual, metres.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct RobotSolved {
    #[serde(flatten)]
    pub record: Record,
    pub residuals_m: Vec<f64>,
}

/// Solves the robot frame from the points taken, stores it as a `robot` record over the active
/// poses and applies it; a fit over [`MAX_ROBOT_RMS_M`] is refused unless `force`. Returns the
/// applied record with each point's residual (`residuals_m`).
pub async fn solve_and_apply(
    state: &AppState,
    force: bool,
) -> Result<RobotSolved, CalibrationError> {
    let points = lock(&state.calibrations.robot_points).clone();
    let fit = solve_robot(&points).map_err(CalibrationError::Unsolvable)?;
    let (robot_from_booth, rms) = (fit.robot_from_booth, fit.rms_m);
    if rms > MAX_ROBOT_RMS_M && !force {
        return Err(CalibrationError::RobotFitRefused {
            message: format!(
                "the robot points fit with an RMS residual of {:.1} mm, over {:.0} mm: check the \
                 worst points (residuals per point in `residuals_m`; millimetres typed as \
                 metres?), re-take them, or apply anyway with ?force=true",
                rms * 1e3,
                MAX_ROBOT_RMS_M * 1e3
            ),
            rms_m: rms,
            residuals_m: fit.residuals_m,
        });
    }
    super::refuse_while_recording(state)?;
    let active = super::active_record(state).await?;
    let new = NewRecord {
        kind: "robot",
        reference: active.as_ref().and_then(|a| a.reference.clone()),
        cameras: active
            .as_ref()
            .map(|a| a.cameras.clone())
            .unwrap_or_default(),
        poses: state.calibrations.poses(),
        robot_from_booth: Some(robot_from_booth),
        robot_rms_m: Some(rms),
        corrections: state.calibrations.corrections(),
    };
    let rec = store(state, &new).await?;
    tracing::info!(
        "robot frame from {} points: rms {:.2} mm{}",
        points.len(),
        rms * 1e3,
        if rms > MAX_ROBOT_RMS_M {
            " (forced)"
        } else {
            ""
        }
    );
    let record = apply(state, rec.id).await?;
    Ok(RobotSolved {
        record,
        residuals_m: fit.residuals_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_frame_from_points_recovers_a_known_transform_and_refuses_a_line() {
        let robot_from_booth = Isometry3::from_parts(
            Translation3::new(1.5, -0.3, 0.8),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0),
        );
        let booth = [
            [0.0, 0.0, 1.0],
            [0.5, 0.0, 1.2],
            [0.0, 0.4, 1.1],
            [0.3, 0.3, 1.6],
        ];
        let points: Vec<RobotPoint> = booth
            .iter()
            .map(|b| RobotPoint {
                booth_m: *b,
                robot_m: (robot_from_booth * Point3::from(*b)).coords.into(),
            })
            .collect();
        let fit = solve_robot(&points).expect("solves");
        let (est, rms) = (fit.robot_from_booth, fit.rms_m);
        assert_eq!(fit.residuals_m.len(), points.len());
        assert!(rms < 1e-9);
        let err = est.inverse() * robot_from_booth;
        assert!(err.translation.vector.norm() < 1e-9 && err.rotation.angle() < 1e-9);
        assert!(
            solve_robot(&points[..2])
                .unwrap_err()
                .contains("at least 3")
        );
        let line: Vec<RobotPoint> = (0..4)
            .map(|k| RobotPoint {
                booth_m: [0.1 * k as f64, 0.0, 1.0],
                robot_m: [0.0, 0.1 * k as f64, 0.0],
            })
            .collect();
        assert!(solve_robot(&line).unwrap_err().contains("one line"));
    }
}
