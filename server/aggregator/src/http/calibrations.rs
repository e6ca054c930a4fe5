//! `/api/calibrations`: the history, applying a record, wand runs, robot points and the robot
//! frame, the floor fit and ICP refinement (`crate::calibration`).

use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::{Json, Router};
use boothcap_geometry::math::Point3;
use serde::Deserialize;

use super::{body, text_field};
use crate::AppState;
use crate::calibration::robot::MAX_ROBOT_COORDINATE_M;
use crate::calibration::{self, Record, cloud, robot, wand};
use crate::error::{ApiError, ApiPath};

/// The `/api/calibrations` routes (mounted behind the token check).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/calibrations", get(list))
        .route("/api/calibrations/wand", get(wand_view))
        .route("/api/calibrations/wand/start", post(wand_start))
        .route("/api/calibrations/wand/stop", post(wand_stop))
        .route("/api/calibrations/wand/cancel", post(wand_cancel))
        .route(
            "/api/calibrations/robot/points",
            get(robot_points)
                .post(robot_point_add)
                .delete(robot_points_clear),
        )
        .route("/api/calibrations/robot/solve", post(robot_solve))
        .route("/api/calibrations/floor", post(floor))
        .route("/api/calibrations/{id}/refine", post(refine))
        .route("/api/calibrations/{id}", get(get_one))
        .route("/api/calibrations/{id}/apply", post(apply_one))
}

async fn list(State(state): State<AppState>) -> Result<Json<Vec<Record>>, ApiError> {
    Ok(Json(calibration::list(&state).await?))
}

async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Record>, ApiError> {
    Ok(Json(calibration::record(&state, id).await?))
}

async fn apply_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Record>, ApiError> {
    Ok(Json(calibration::apply(&state, id).await?))
}

async fn wand_view(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(wand::view(&state))
}

async fn wand_start(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    let (marker, reference) = wand_start_body(&bytes)?;
    let run = wand::start(&state, marker, reference)?;
    Ok((StatusCode::CREATED, Json(run)))
}

/// The marker and reference camera a wand start body names (both optional).
pub(super) fn wand_start_body(bytes: &[u8]) -> Result<(Option<String>, Option<String>), ApiError> {
    let b = body(bytes, &["marker", "reference"])?;
    Ok((text_field(&b, "marker")?, text_field(&b, "reference")?))
}

async fn wand_cancel(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(wand::cancel(&state))
}

/// Ends collection and solves; the record is stored, not applied.
async fn wand_stop(State(state): State<AppState>) -> Result<Json<Record>, ApiError> {
    Ok(Json(wand::stop(&state).await?))
}

async fn robot_points(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(robot::points(&state))
}

async fn robot_point_add(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    let (marker, robot_m) = robot_point_body(&bytes)?;
    let points = robot::add_point(&state, marker, robot_m)?;
    Ok((StatusCode::CREATED, Json(points)))
}

/// A robot point body: the marker (optional) and the coordinates in metres.
pub(super) fn robot_point_body(bytes: &[u8]) -> Result<(Option<String>, [f64; 3]), ApiError> {
    let b = body(bytes, &["robot_m", "robot_mm", "marker"])?;
    let robot_m = robot_coordinates(&b)?;
    Ok((text_field(&b, "marker")?, robot_m))
}

async fn robot_points_clear(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(robot::clear(&state))
}

/// A robot point's coordinates in metres, from `robot_m` or `robot_mm` (exactly one).
fn robot_coordinates(b: &serde_json::Map<String, serde_json::Value>) -> Result<[f64; 3], ApiError> {
    let given = |k: &str| b.get(k).filter(|v| !v.is_null());
    let (field, value, scale) = match (given("robot_m"), given("robot_mm")) {
        (Some(v), None) => ("robot_m", v, 1.0),
        (None, Some(v)) => ("robot_mm", v, 1e-3),
        (None, None) => {
            return Err(ApiError::bad_request(
                "field `robot_m` ([x, y, z] in metres) or `robot_mm` (in millimetres) is missing",
            ));
        }
        (Some(_), Some(_)) => {
            return Err(ApiError::bad_request(
                "give one of `robot_m` and `robot_mm`, not both",
            ));
        }
    };
    let unit = if scale == 1.0 {
        "metres"
    } else {
        "millimetres"
    };
    let xyz = serde_json::from_value::<[f64; 3]>(value.clone())
        .ok()
        .filter(|m| m.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            ApiError::bad_request(format!(
                "field `{field}` must be [x, y, z], three numbers in {unit}, got {value}"
            ))
        })?;
    let robot_m = xyz.map(|x| x * scale);
    if robot_m.iter().any(|x| x.abs() > MAX_ROBOT_COORDINATE_M) {
        let hint = if scale == 1.0 {
            " — that looks like millimetres: send them as `robot_mm`, or divide by 1000"
        } else {
            ""
        };
        return Err(ApiError::bad_request(format!(
            "field `{field}`: {value} is more than {MAX_ROBOT_COORDINATE_M} m from the robot's \
             base{hint}"
        )));
    }
    Ok(robot_m)
}

/// Options of `POST /api/calibrations/robot/solve` (query or JSON body).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SolveOptions {
    /// Apply the fit even when its RMS residual is over `robot::MAX_ROBOT_RMS_M`.
    #[serde(default)]
    force: bool,
}

async fn robot_solve(
    State(state): State<AppState>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
    bytes: Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let mut force_query = false;
    for (key, value) in super::query_pairs(query)? {
        if key != "force" {
            return Err(ApiError::bad_request(format!(
                "unknown query parameter `{key}`; expected force"
            )));
        }
        force_query = match value.as_str() {
            "false" | "0" => false,
            "true" | "1" => true,
            other => {
                return Err(ApiError::bad_request(format!(
                    "query `force` must be true or false, got {other:?}"
                )));
            }
        };
    }
    let force = force_query || solve_force(&bytes)?;
    Ok(Json(robot::solve_and_apply(&state, force).await?))
}

/// Whether a solve body (nothing, or `SolveOptions`) asks to force the fit.
pub(super) fn solve_force(bytes: &[u8]) -> Result<bool, ApiError> {
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(false);
    }
    let options: SolveOptions = serde_json::from_slice(bytes).map_err(|e| {
        ApiError::bad_request(format!(
            "body: {e} (expected nothing or {{\"force\": true}})"
        ))
    })?;
    Ok(options.force)
}

/// An optional `[x, y, z]` field in metres.
fn point_field(
    map: &serde_json::Map<String, serde_json::Value>,
    name: &str,
) -> Result<Option<Point3<f64>>, ApiError> {
    match map.get(name) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => serde_json::from_value::<[f64; 3]>(v.clone())
            .ok()
            .filter(|p| p.iter().all(|x| x.is_finite() && x.abs() <= 1000.0))
            .map(|p| Some(Point3::from(p)))
            .ok_or_else(|| {
                ApiError::bad_request(format!(
                    "field `{name}` must be [x, y, z], three numbers in metres within ±1000, got {v}"
                ))
            }),
    }
}

/// An optional number field within `range`.
fn number_field(
    map: &serde_json::Map<String, serde_json::Value>,
    name: &str,
    range: std::ops::RangeInclusive<f64>,
) -> Result<Option<f64>, ApiError> {
    match map.get(name) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => v
            .as_f64()
            .filter(|x| range.contains(x))
            .map(Some)
            .ok_or_else(|| {
                ApiError::bad_request(format!(
                    "field `{name}` must be a number from {} to {}, got {v}",
                    range.start(),
                    range.end()
                ))
            }),
    }
}

/// `POST /api/calibrations/floor`: the booth frame from the floor in the latest clouds of the
/// calibrated cameras; a `floor` record, stored and applied.
async fn floor(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let request = floor_request(&bytes)?;
    Ok(Json(cloud::floor(&state, request).await?))
}

/// A floor body checked: the origin (default the booth's), the x axis's aim, the up direction
/// and the tilt limit.
pub(super) fn floor_request(bytes: &[u8]) -> Result<cloud::FloorRequest, ApiError> {
    let b = body(bytes, &["origin", "x_axis_toward", "up", "max_tilt_deg"])?;
    let origin = point_field(&b, "origin")?.unwrap_or_else(Point3::origin);
    let x_axis_toward = point_field(&b, "x_axis_toward")?;
    let up = match point_field(&b, "up")? {
        Some(u) => Some(u.coords.try_normalize(1e-9).ok_or_else(|| {
            ApiError::bad_request("field `up` must be a direction, not [0, 0, 0]")
        })?),
        None => None,
    };
    let max_tilt_deg = number_field(&b, "max_tilt_deg", 0.1..=60.0)?;
    Ok(cloud::FloorRequest {
        origin,
        x_axis_toward,
        up,
        max_tilt_deg,
    })
}

/// `POST /api/calibrations/{id}/refine`: point-to-plane ICP of each camera's latest cloud
/// against the reference camera's, in the booth frame of record `id`'s poses; an `icp` record
/// with the corrections that passed the guard (stored, not applied).
async fn refine(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    bytes: Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let (reference, max_m) = refine_body(&bytes)?;
    let base = calibration::record(&state, id).await?;
    let reference = match reference {
        None => base
            .reference
            .clone()
            .or_else(|| base.poses.keys().next().cloned()),
        Some(r) => {
            if !base.poses.contains_key(&r) {
                return Err(ApiError::bad_request(format!(
                    "field `reference`: calibration {id} has no pose for {r:?}"
                )));
            }
            Some(r)
        }
    }
    .ok_or_else(|| ApiError::unprocessable(format!("calibration {id} has no camera poses")))?;
    Ok(Json(cloud::refine(&state, base, reference, max_m).await?))
}

/// A refine body checked: the reference camera (optional; checked against the record's poses by
/// the route) and the largest correspondence distance, metres.
pub(super) fn refine_body(bytes: &[u8]) -> Result<(Option<String>, Option<f64>), ApiError> {
    let b = body(bytes, &["reference", "max_correspondence_m"])?;
    Ok((
        text_field(&b, "reference")?,
        number_field(&b, "max_correspondence_m", 0.002..=0.1)?,
    ))
}
