//! Calibrations from the cameras' clouds: the latest cloud of each camera (camera frame), the
//! booth frame from the floor plane fitted in them (`POST /api/calibrations/floor`) and ICP
//! refinement of a calibration's poses between overlapping cameras' clouds
//! (`POST /api/calibrations/{id}/refine`).
//!
//! Both produce ordinary calibration records through [`crate::calibration`]'s store and apply
//! path: a `floor` record (stored and applied, as a robot solve is) and an `icp` record (stored,
//! applied when the user says so, as a wand record is).

use std::collections::BTreeMap;
use std::sync::Mutex;

use boothcap_geometry::icp::{IcpMethod, IcpOptions, IcpTarget, estimate_normals, icp};
use boothcap_geometry::math::{
    Isometry3, Point3, RowMajor4, Vector3, from_row_major, to_row_major,
};
use boothcap_geometry::plane::{PlaneRansacOptions, f_from_booth_on_floor, fit_floor};
use boothcap_protocol::CloudMsg;
use serde::Serialize;

use super::{
    CalibrationError, NewRecord, Record, active_record, apply, refuse_while_recording, store,
};
use crate::{AppState, now_ns};

/// A camera's cloud is used only if it arrived this recently, ns (clouds come at about 1 Hz).
const MAX_CLOUD_AGE_NS: i64 = 10_000_000_000;
/// Floor fit: a point within this of the plane is on it, metres (2 cm voxels of depth noise).
const FLOOR_THRESHOLD_M: f64 = 0.015;
/// Floor fit: the fewest points the floor must hold.
const FLOOR_MIN_INLIERS: usize = 200;
/// Floor fit: planes searched one after another for the lowest one.
const FLOOR_MAX_PLANES: usize = 4;
/// Floor fit: how far the floor's normal may be from up by default, degrees (cameras tilted
/// down by up to this much still give the floor; a wall is 90° off).
const FLOOR_MAX_TILT_DEG: f64 = 45.0;
/// ICP: pairs farther apart than this are not correspondences by default, metres.
const ICP_MAX_CORRESPONDENCE_M: f64 = 0.02;
/// ICP guard: a correction larger than this is refused (ICP's start must be near already).
const ICP_MAX_ROTATION_DEG: f64 = 1.0;
const ICP_MAX_TRANSLATION_M: f64 = 0.02;
/// ICP guard: a correction smaller than both of these is within what ICP resolves on 2 cm
/// voxel clouds (on the simulator, from a pose 0.03° off it lands 0.03–0.23° and 1–6 mm off,
/// with corrections up to 0.21°), so it is refused: it would spoil a wand calibration.
const ICP_MIN_ROTATION_DEG: f64 = 0.4;
const ICP_MIN_TRANSLATION_M: f64 = 0.005;
/// ICP guard: the registration with half the correspondence distance must land this close.
const ICP_MAX_DISAGREEMENT_DEG: f64 = 0.05;
const ICP_MAX_DISAGREEMENT_M: f64 = 0.001;
/// ICP guard: the point-to-plane RMS must fall by at least this fraction.
const ICP_MIN_IMPROVEMENT: f64 = 0.05;
/// ICP: directions of motion constrained less than this fraction of the best are left alone.
const ICP_DEGENERATE_RATIO: f64 = 0.1;
/// ICP: fewest overlapping points (correspondences at the start) for a camera to be refined.
const ICP_MIN_OVERLAP: usize = 200;

/// The latest cloud of one camera, in its camera frame.
#[derive(Clone, Debug)]
struct CameraCloud {
    t_ns: i64,
    points_camera: Vec<Point3<f32>>,
}

/// The latest cloud of every camera (one per camera: bounded by the number of nodes).
#[derive(Debug, Default)]
pub struct LatestClouds {
    clouds: Mutex<BTreeMap<String, CameraCloud>>,
}

impl LatestClouds {
    /// Keeps `cloud` (camera frame, captured at aggregator time `t_ns`) as `node`'s latest.
    pub fn keep(&self, node: &str, t_ns: i64, cloud: &CloudMsg) {
        let points_camera = cloud
            .points
            .iter()
            .map(|p| Point3::from(cloud.position_m(p)))
            .collect();
        self.clouds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(
                node.to_owned(),
                CameraCloud {
                    t_ns,
                    points_camera,
                },
            );
    }

    /// Frees a node's cloud (the node was forgotten).
    pub fn forget(&self, node: &str) {
        self.clouds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(node);
    }

    /// The clouds of `cameras` younger than [`MAX_CLOUD_AGE_NS`] at `now`, in the camera frame.
    fn recent(
        &self,
        cameras: impl Iterator<Item = String>,
        now: i64,
    ) -> BTreeMap<String, CameraCloud> {
        let clouds = self.clouds.lock().unwrap_or_else(|e| e.into_inner());
        cameras
            .filter_map(|name| {
                let c = clouds.get(&name)?;
                (now - c.t_ns <= MAX_CLOUD_AGE_NS && !c.points_camera.is_empty())
                    .then(|| (name, c.clone()))
            })
            .collect()
    }
}

fn booth_points(cloud: &CameraCloud, booth_from_camera: &Isometry3<f64>) -> Vec<Point3<f64>> {
    cloud
        .points_camera
        .iter()
        .map(|p| booth_from_camera * p.cast::<f64>())
        .collect()
}

/// How the floor fit went, as `POST /api/calibrations/floor` answers it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct FloorFit {
    /// Cameras whose clouds were searched.
    pub cameras: Vec<String>,
    pub points: usize,
    pub inliers: usize,
    /// RMS distance of the inliers from the floor, metres.
    pub rms_residual_m: f64,
    /// Angle between the old booth frame's z and the floor's normal, degrees.
    pub tilt_corrected_deg: f64,
    /// The up direction the floor was sought around, in the old booth frame.
    pub up: [f64; 3],
    /// Height of the new origin in the old booth frame, metres (the floor was at this z).
    pub height_corrected_m: f64,
}

/// What a floor fit is asked for (`POST /api/calibrations/floor`'s body, checked).
#[derive(Clone, Debug)]
pub struct FloorRequest {
    /// The new origin, in the current booth frame.
    pub origin: Point3<f64>,
    /// A point the new x axis points toward.
    pub x_axis_toward: Option<Point3<f64>>,
    /// The up direction to seek the floor around (unit), else the cameras' mean up.
    pub up: Option<Vector3<f64>>,
    /// Most tilt of the floor from up, degrees.
    pub max_tilt_deg: Option<f64>,
}

/// What `POST /api/calibrations/floor` answers: the fit and the record it stored and applied.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct FloorAnswer {
    pub fit: FloorFit,
    pub calibration: Record,
}

/// What `POST /api/calibrations/{id}/refine` answers: each camera's refinement and the `icp`
/// record (none when no camera's correction passed the guard).
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct Refinement {
    pub reference: String,
    pub cameras: Vec<CameraRefinement>,
    pub calibration: Option<Record>,
}

/// The booth frame from the floor in the latest clouds of the calibrated cameras; a `floor`
/// record, stored and applied. Returns the fit and the record.
pub async fn floor(
    state: &AppState,
    request: FloorRequest,
) -> Result<FloorAnswer, CalibrationError> {
    let FloorRequest {
        origin,
        x_axis_toward: toward,
        up: up_field,
        max_tilt_deg,
    } = request;
    let max_tilt_deg = max_tilt_deg.unwrap_or(FLOOR_MAX_TILT_DEG);
    let x_hint = match toward {
        Some(p) => p - origin,
        None => Vector3::x(),
    };
    refuse_while_recording(state)?;
    let poses = state.calibrations.poses();
    if poses.is_empty() {
        return Err(CalibrationError::Unsolvable(
            "no calibrated cameras: calibrate them first (a wand run or a --calibration file)"
                .to_owned(),
        ));
    }
    let clouds = state
        .calibrations
        .clouds
        .recent(poses.keys().cloned(), now_ns());
    if clouds.is_empty() {
        return Err(CalibrationError::Unsolvable(format!(
            "no clouds yet from the calibrated cameras ({}): nodes send about one a second; \
             try again shortly",
            poses.keys().cloned().collect::<Vec<_>>().join(", ")
        )));
    }
    // Up: given, or the mean of the cameras' own up (−y: cameras stand upright), which is
    // booth z when the booth frame already has z up, and right too when the booth frame is a
    // camera's own (a wand run whose reference camera had no pose).
    let up = up_field.unwrap_or_else(|| {
        poses
            .values()
            .map(|p| p.transform_vector(&-Vector3::y()))
            .sum::<Vector3<f64>>()
            .try_normalize(1e-6)
            .unwrap_or_else(Vector3::z)
    });
    let cameras: Vec<String> = clouds.keys().cloned().collect();
    let points: Vec<Point3<f64>> = clouds
        .iter()
        .flat_map(|(name, c)| booth_points(c, &poses[name]))
        .collect();
    let n_points = points.len();
    let options = PlaneRansacOptions {
        threshold_m: FLOOR_THRESHOLD_M,
        max_iterations: 500,
        min_inliers: FLOOR_MIN_INLIERS,
        normal_near: Some((up, max_tilt_deg.to_radians())),
        ..PlaneRansacOptions::default()
    };
    let fit =
        tokio::task::spawn_blocking(move || fit_floor(&points, &up, FLOOR_MAX_PLANES, &options))
            .await
            .map_err(|e| CalibrationError::Internal(format!("floor fit panicked: {e}")))?
            .map_err(|e| {
                CalibrationError::Unsolvable(format!(
                    "no floor found in {n_points} points of {}: {e} (a floor is a plane within \
             {max_tilt_deg}° of up, [{:.3}, {:.3}, {:.3}] in the booth frame, holding \
             {FLOOR_MIN_INLIERS} points within {FLOOR_THRESHOLD_M} m)",
                    up.x,
                    up.y,
                    up.z,
                    cameras.join(", ")
                ))
            })?;
    let old_from_new =
        f_from_booth_on_floor(&fit.plane, &origin, &x_hint, &up).ok_or_else(|| {
            CalibrationError::Invalid(
                "field `x_axis_toward`: the direction from `origin` to it is (nearly) along the \
                 floor's normal"
                    .to_owned(),
            )
        })?;
    let new_from_old = old_from_new.inverse();
    let active = active_record(state).await?;
    let robot_from_booth = active
        .as_ref()
        .and_then(|a| a.robot_from_booth.as_ref())
        .and_then(from_row_major)
        .map(|r| r * old_from_new);
    let new = NewRecord {
        kind: "floor",
        reference: active.as_ref().and_then(|a| a.reference.clone()),
        cameras: active
            .as_ref()
            .map(|a| a.cameras.clone())
            .unwrap_or_default(),
        poses: poses
            .iter()
            .map(|(n, p)| (n.clone(), new_from_old * p))
            .collect(),
        robot_from_booth,
        robot_rms_m: active.as_ref().and_then(|a| a.robot_rms_m),
        corrections: active
            .as_ref()
            .map(|a| a.corrections.clone())
            .unwrap_or_default(),
    };
    let report = FloorFit {
        cameras,
        points: n_points,
        inliers: fit.inliers.len(),
        rms_residual_m: fit.rmse_m,
        tilt_corrected_deg: fit.plane.normal.angle(&Vector3::z()).to_degrees(),
        up: [up.x, up.y, up.z],
        height_corrected_m: old_from_new.translation.vector.z,
    };
    let rec = store(state, &new).await?;
    let rec = apply(state, rec.id).await?;
    tracing::info!(
        "floor frame {}: {} of {} points, rms {:.1} mm, tilt {:.3}°, height {:.1} mm",
        rec.id,
        report.inliers,
        report.points,
        report.rms_residual_m * 1e3,
        report.tilt_corrected_deg,
        report.height_corrected_m * 1e3
    );
    Ok(FloorAnswer {
        fit: report,
        calibration: rec,
    })
}

/// What ICP did to one camera, as `POST /api/calibrations/{id}/refine` answers it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct CameraRefinement {
    pub name: String,
    /// Whether the refined pose went into the new record.
    pub accepted: bool,
    /// Why not, when it was not.
    pub refused: Option<String>,
    /// The correction ICP found: its rotation, and how far it moves the camera's cloud
    /// (centroid of the overlapping points).
    pub rotation_deg: f64,
    pub translation_m: f64,
    /// Share of the camera's points with a reference point within the correspondence distance,
    /// and the point-to-plane RMS of those pairs, before and after.
    pub fitness_before: f64,
    pub fitness: f64,
    pub rmse_before_m: f64,
    pub rmse_m: f64,
    pub iterations: usize,
    /// How far the same registration with half the correspondence distance lands from this
    /// one (rotation, and at the overlap's centroid): infinite when that one failed.
    #[serde(serialize_with = "finite_or_null")]
    #[schema(value_type = Option<f64>)]
    pub disagreement_deg: f64,
    #[serde(serialize_with = "finite_or_null")]
    #[schema(value_type = Option<f64>)]
    pub disagreement_m: f64,
    /// The pose ICP arrived at (row-major `booth_from_camera`), whether accepted or not.
    #[schema(value_type = Option<Vec<Vec<f64>>>)]
    pub refined_booth_from_camera: Option<RowMajor4>,
}

impl CameraRefinement {
    /// Nothing done yet: no correction, not accepted.
    fn new(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            accepted: false,
            refused: None,
            rotation_deg: 0.0,
            translation_m: 0.0,
            fitness_before: 0.0,
            fitness: 0.0,
            rmse_before_m: 0.0,
            rmse_m: 0.0,
            iterations: 0,
            disagreement_deg: 0.0,
            disagreement_m: 0.0,
            refined_booth_from_camera: None,
        }
    }
}

fn finite_or_null<S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    if x.is_finite() {
        s.serialize_f64(*x)
    } else {
        s.serialize_none()
    }
}

/// Point-to-plane RMS and count of the pairs within `max_m` of `source` under
/// `target_from_source` against a target with normals.
fn plane_rms(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    normals: &[Vector3<f64>],
    tree: &boothcap_geometry::kdtree::KdTree3,
    target_from_source: &Isometry3<f64>,
    max_m: f64,
) -> (f64, usize) {
    let mut sum = 0.0;
    let mut n = 0;
    for s in source {
        let p = target_from_source * s;
        let Some(nb) = tree.nearest(&p) else {
            continue;
        };
        if nb.distance_sq_m2 > max_m * max_m || normals[nb.index].norm_squared() < 0.5 {
            continue;
        }
        sum += (p - target[nb.index]).dot(&normals[nb.index]).powi(2);
        n += 1;
    }
    ((sum / n.max(1) as f64).sqrt(), n)
}

/// Refines `source` (booth frame, from its starting pose) against the reference's booth-frame
/// points by point-to-plane ICP; the correction (booth frame) and the report.
fn refine_camera(
    name: &str,
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    target_normals: &[Vector3<f64>],
    max_m: f64,
) -> (Isometry3<f64>, CameraRefinement) {
    let mut report = CameraRefinement::new(name);
    let mut icp_target = match IcpTarget::new(target, Some(target_normals.to_vec())) {
        Ok(t) => t,
        Err(e) => {
            report.refused = Some(e.to_string());
            return (Isometry3::identity(), report);
        }
    };
    let (rmse_before, overlap) = plane_rms(
        source,
        target,
        target_normals,
        icp_target.tree(),
        &Isometry3::identity(),
        max_m,
    );
    report.rmse_before_m = rmse_before;
    report.fitness_before = overlap as f64 / source.len().max(1) as f64;
    if overlap < ICP_MIN_OVERLAP {
        report.refused = Some(format!(
            "only {overlap} points overlap the reference's cloud within {max_m} m (need \
             {ICP_MIN_OVERLAP})"
        ));
        return (Isometry3::identity(), report);
    }
    let options = IcpOptions {
        method: IcpMethod::PointToPlane,
        max_correspondence_m: max_m,
        max_iterations: 30,
        degenerate_ratio: ICP_DEGENERATE_RATIO,
        ..IcpOptions::default()
    };
    let result = match icp(source, &mut icp_target, &Isometry3::identity(), &options) {
        Ok(r) => r,
        Err(e) => {
            report.refused = Some(e.to_string());
            return (Isometry3::identity(), report);
        }
    };
    // The same registration with half the correspondence distance: a correction that depends
    // on the tuning is fitting the clouds' noise and edges, not the poses.
    let check = icp(
        source,
        &mut icp_target,
        &Isometry3::identity(),
        &IcpOptions {
            max_correspondence_m: max_m / 2.0,
            ..options.clone()
        },
    );
    let correction = result.target_from_source;
    let (rmse_after, pairs) = plane_rms(
        source,
        target,
        target_normals,
        icp_target.tree(),
        &correction,
        max_m,
    );
    let overlapping: Vec<&Point3<f64>> = source
        .iter()
        .filter(|s| {
            icp_target
                .tree()
                .nearest(s)
                .is_some_and(|nb| nb.distance_sq_m2 <= max_m * max_m)
        })
        .collect();
    let centroid = overlapping.iter().map(|p| p.coords).sum::<Vector3<f64>>()
        / overlapping.len().max(1) as f64;
    let centroid = Point3::from(centroid);
    report.rotation_deg = correction.rotation.angle().to_degrees();
    report.translation_m = (correction * centroid - centroid).norm();
    report.fitness = pairs as f64 / source.len().max(1) as f64;
    report.rmse_m = rmse_after;
    report.iterations = result.iterations;
    let (check_deg, check_m) = match &check {
        Ok(c) => {
            let d = c.target_from_source.inverse() * correction;
            (
                d.rotation.angle().to_degrees(),
                (c.target_from_source * centroid - correction * centroid).norm(),
            )
        }
        Err(_) => (f64::INFINITY, f64::INFINITY),
    };
    report.disagreement_deg = check_deg;
    report.disagreement_m = check_m;
    report.refused = if report.rotation_deg > ICP_MAX_ROTATION_DEG
        || report.translation_m > ICP_MAX_TRANSLATION_M
    {
        Some(format!(
            "the correction ({:.3}°, {:.1} mm) is larger than ICP is trusted with \
             ({ICP_MAX_ROTATION_DEG}°, {:.0} mm)",
            report.rotation_deg,
            report.translation_m * 1e3,
            ICP_MAX_TRANSLATION_M * 1e3
        ))
    } else if report.rotation_deg < ICP_MIN_ROTATION_DEG
        && report.translation_m < ICP_MIN_TRANSLATION_M
    {
        Some(format!(
            "the correction ({:.3}°, {:.1} mm) is within what ICP resolves on these clouds \
             ({ICP_MIN_ROTATION_DEG}°, {:.0} mm): the pose is already as good as ICP can tell",
            report.rotation_deg,
            report.translation_m * 1e3,
            ICP_MIN_TRANSLATION_M * 1e3
        ))
    } else if check_deg > ICP_MAX_DISAGREEMENT_DEG || check_m > ICP_MAX_DISAGREEMENT_M {
        Some(format!(
            "the correction is not stable: with half the correspondence distance ICP lands \
             {check_deg:.3}° and {:.1} mm away (at most {ICP_MAX_DISAGREEMENT_DEG}° and \
             {:.1} mm)",
            check_m * 1e3,
            ICP_MAX_DISAGREEMENT_M * 1e3
        ))
    } else if rmse_after > rmse_before * (1.0 - ICP_MIN_IMPROVEMENT) {
        Some(format!(
            "the point-to-plane RMS did not fall by {:.0} % ({:.2} → {:.2} mm)",
            ICP_MIN_IMPROVEMENT * 100.0,
            rmse_before * 1e3,
            rmse_after * 1e3
        ))
    } else {
        None
    };
    report.accepted = report.refused.is_none();
    (correction, report)
}

/// Point-to-plane ICP of each camera's latest cloud against the `reference` camera's, in the
/// booth frame of record `base`'s poses, matching points within `max_m` (else the default); an
/// `icp` record with the corrections that passed the guard (stored, not applied).
pub async fn refine(
    state: &AppState,
    base: Record,
    reference: String,
    max_m: Option<f64>,
) -> Result<Refinement, CalibrationError> {
    let id = base.id;
    let max_m = max_m.unwrap_or(ICP_MAX_CORRESPONDENCE_M);
    let poses: BTreeMap<String, Isometry3<f64>> = base
        .poses
        .iter()
        .filter_map(|(n, m)| Some((n.clone(), from_row_major(m)?)))
        .collect();
    let clouds = state
        .calibrations
        .clouds
        .recent(poses.keys().cloned(), now_ns());
    let Some(reference_cloud) = clouds.get(&reference) else {
        return Err(CalibrationError::Unsolvable(format!(
            "no cloud yet from the reference camera {reference:?}: nodes send about one a \
             second; try again shortly"
        )));
    };
    if clouds.len() < 2 {
        return Err(CalibrationError::Unsolvable(format!(
            "need clouds from the reference and at least one other camera of calibration {id}; \
             have {}",
            clouds.keys().cloned().collect::<Vec<_>>().join(", ")
        )));
    }
    let target = booth_points(reference_cloud, &poses[&reference]);
    let reference_centre = Point3::from(poses[&reference].translation.vector);
    let sources: Vec<(String, Vec<Point3<f64>>)> = clouds
        .iter()
        .filter(|(n, _)| **n != reference)
        .map(|(n, c)| (n.clone(), booth_points(c, &poses[n])))
        .collect();
    let reports = tokio::task::spawn_blocking(move || {
        let tree = boothcap_geometry::kdtree::KdTree3::new(&target);
        let normals = estimate_normals(&target, &tree, 20, &reference_centre);
        sources
            .iter()
            .map(|(name, source)| refine_camera(name, source, &target, &normals, max_m))
            .collect::<Vec<_>>()
    })
    .await
    .map_err(|e| CalibrationError::Internal(format!("ICP panicked: {e}")))?;
    let mut refined = poses.clone();
    for (correction, report) in &reports {
        if report.accepted {
            refined.insert(report.name.clone(), correction * poses[&report.name]);
        }
    }
    let mut cameras: Vec<CameraRefinement> = reports
        .into_iter()
        .map(|(correction, mut r)| {
            r.refined_booth_from_camera = Some(to_row_major(&(correction * poses[&r.name])));
            r
        })
        .collect();
    // Cameras of the record that sent no recent cloud keep their pose, and are said to.
    for name in poses
        .keys()
        .filter(|n| **n != reference && !clouds.contains_key(*n))
    {
        let mut r = CameraRefinement::new(name);
        r.refused = Some(format!(
            "no cloud from {name:?} in the last {} s",
            MAX_CLOUD_AGE_NS / 1_000_000_000
        ));
        cameras.push(r);
    }
    if !cameras.iter().any(|c| c.accepted) {
        return Ok(Refinement {
            reference,
            cameras,
            calibration: None,
        });
    }
    let new = NewRecord {
        kind: "icp",
        reference: Some(reference.clone()),
        cameras: base.cameras.clone(),
        poses: refined,
        robot_from_booth: base.robot_from_booth.as_ref().and_then(from_row_major),
        robot_rms_m: base.robot_rms_m,
        corrections: base.corrections.clone(),
    };
    let rec = store(state, &new).await?;
    tracing::info!(
        "ICP refinement of calibration {id} as {}: {}",
        rec.id,
        cameras
            .iter()
            .map(|c| format!(
                "{} {} ({:.3}°, {:.2} mm, rms {:.2} → {:.2} mm)",
                c.name,
                if c.accepted { "refined" } else { "kept" },
                c.rotation_deg,
                c.translation_m * 1e3,
                c.rmse_before_m * 1e3,
                c.rmse_m * 1e3
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    Ok(Refinement {
        reference,
        cameras,
        calibration: Some(rec),
    })
}
