//! `/api/calibrations`: the history, applying a record, wand runs, robot points and the robot
//! frame, the floor fit and ICP refinement (`crate::calibration`).

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::StatusCode;
use boothcap_geometry::math::Point3;
use serde::Deserialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::openapi::ErrorBody;
use super::optional_body;
use crate::AppState;
use crate::calibration::cloud::{FloorAnswer, Refinement};
use crate::calibration::robot::{MAX_ROBOT_COORDINATE_M, RobotPoints, RobotSolved};
use crate::calibration::wand::WandView;
use crate::calibration::{self, Record, cloud, robot, wand};
use crate::error::{ApiError, ApiPath};

/// The `/api/calibrations` routes (mounted behind the token check).
pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list))
        .routes(routes!(wand_view))
        .routes(routes!(wand_start))
        .routes(routes!(wand_stop))
        .routes(routes!(wand_cancel))
        .routes(routes!(robot_points, robot_point_add, robot_points_clear))
        .routes(routes!(robot_solve))
        .routes(routes!(floor))
        .routes(routes!(refine))
        .routes(routes!(get_one))
        .routes(routes!(apply_one))
}

/// `GET /api/calibrations`: every record, newest first.
#[utoipa::path(get, path = "/api/calibrations", tag = "calibrations",
    responses((status = 200, description = "Calibration records", body = [Record])))]
async fn list(State(state): State<AppState>) -> Result<Json<Vec<Record>>, ApiError> {
    Ok(Json(calibration::list(&state).await?))
}

/// `GET /api/calibrations/{id}`.
#[utoipa::path(get, path = "/api/calibrations/{id}", tag = "calibrations",
    params(("id" = i64, Path, description = "Calibration id")),
    responses((status = 200, description = "The record", body = Record)))]
async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Record>, ApiError> {
    Ok(Json(calibration::record(&state, id).await?))
}

/// `POST /api/calibrations/{id}/apply`: makes the record the active one (refused while a
/// session records).
#[utoipa::path(post, path = "/api/calibrations/{id}/apply", tag = "calibrations",
    params(("id" = i64, Path, description = "Calibration id")),
    responses((status = 200, description = "The record, active", body = Record),
        (status = 409, description = "A session is recording", body = ErrorBody)))]
async fn apply_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Record>, ApiError> {
    Ok(Json(calibration::apply(&state, id).await?))
}

/// `GET /api/calibrations/wand`: the current (or last) wand run.
#[utoipa::path(get, path = "/api/calibrations/wand", tag = "calibrations",
    responses((status = 200, description = "The wand run", body = WandView)))]
async fn wand_view(State(state): State<AppState>) -> Json<WandView> {
    Json(wand::view(&state))
}

/// Body of `POST /api/calibrations/wand/start` (optional).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct WandStartBody {
    /// The marker on the wand (default: the first marker of a connected node).
    marker: Option<String>,
    /// The camera whose frame is the booth's (default: chosen at the stop).
    reference: Option<String>,
}

/// `POST /api/calibrations/wand/start`: starts collecting wand observations.
#[utoipa::path(post, path = "/api/calibrations/wand/start", tag = "calibrations",
    request_body(content = Option<WandStartBody>, description = "Optional: the marker and reference camera"),
    responses((status = 201, description = "The run, collecting", body = WandView),
        (status = 409, description = "A run is collecting", body = ErrorBody)))]
async fn wand_start(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<(StatusCode, Json<WandView>), ApiError> {
    let (marker, reference) = wand_start_body(&bytes)?;
    let run = wand::start(&state, marker, reference)?;
    Ok((StatusCode::CREATED, Json(run)))
}

/// The marker and reference camera a wand start body names (both optional).
pub(super) fn wand_start_body(bytes: &[u8]) -> Result<(Option<String>, Option<String>), ApiError> {
    let b: WandStartBody = optional_body(bytes)?;
    Ok((b.marker, b.reference))
}

/// `POST /api/calibrations/wand/cancel`: drops the run (collecting or not).
#[utoipa::path(post, path = "/api/calibrations/wand/cancel", tag = "calibrations",
    responses((status = 200, description = "The idle run", body = WandView)))]
async fn wand_cancel(State(state): State<AppState>) -> Json<WandView> {
    Json(wand::cancel(&state))
}

/// `POST /api/calibrations/wand/stop`: ends collection and solves; the record is stored, not
/// applied.
#[utoipa::path(post, path = "/api/calibrations/wand/stop", tag = "calibrations",
    responses((status = 200, description = "The stored record", body = Record),
        (status = 409, description = "No run is collecting", body = ErrorBody),
        (status = 422, description = "Too little to solve from", body = ErrorBody)))]
async fn wand_stop(State(state): State<AppState>) -> Result<Json<Record>, ApiError> {
    Ok(Json(wand::stop(&state).await?))
}

/// `GET /api/calibrations/robot/points`: the robot points taken so far.
#[utoipa::path(get, path = "/api/calibrations/robot/points", tag = "calibrations",
    responses((status = 200, description = "The points", body = RobotPoints)))]
async fn robot_points(State(state): State<AppState>) -> Json<RobotPoints> {
    Json(robot::points(&state))
}

/// Body of `POST /api/calibrations/robot/points`: the robot's coordinates of the marker's
/// position now, `robot_m` or `robot_mm` (exactly one).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct RobotPointBody {
    /// The marker the robot holds (default `blue`).
    marker: Option<String>,
    /// `[x, y, z]` in the robot's base frame, metres.
    #[schema(value_type = Option<[f64; 3]>)]
    robot_m: Option<serde_json::Value>,
    /// `[x, y, z]` in the robot's base frame, millimetres.
    #[schema(value_type = Option<[f64; 3]>)]
    robot_mm: Option<serde_json::Value>,
}

/// `POST /api/calibrations/robot/points`: takes a point.
#[utoipa::path(post, path = "/api/calibrations/robot/points", tag = "calibrations",
    request_body = RobotPointBody,
    responses((status = 201, description = "All points taken", body = RobotPoints),
        (status = 422, description = "The marker is not seen now", body = ErrorBody)))]
async fn robot_point_add(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<(StatusCode, Json<RobotPoints>), ApiError> {
    let (marker, robot_m) = robot_point_body(&bytes)?;
    let points = robot::add_point(&state, marker, robot_m)?;
    Ok((StatusCode::CREATED, Json(points)))
}

/// A robot point body: the marker (optional) and the coordinates in metres.
pub(super) fn robot_point_body(bytes: &[u8]) -> Result<(Option<String>, [f64; 3]), ApiError> {
    let b: RobotPointBody = optional_body(bytes)?;
    let robot_m = robot_coordinates(b.robot_m.as_ref(), b.robot_mm.as_ref())?;
    Ok((b.marker, robot_m))
}

/// `DELETE /api/calibrations/robot/points`: forgets every point.
#[utoipa::path(delete, path = "/api/calibrations/robot/points", tag = "calibrations",
    responses((status = 200, description = "No points", body = RobotPoints)))]
async fn robot_points_clear(State(state): State<AppState>) -> Json<RobotPoints> {
    Json(robot::clear(&state))
}

/// A robot point's coordinates in metres, from `robot_m` or `robot_mm` (exactly one).
fn robot_coordinates(
    robot_m: Option<&serde_json::Value>,
    robot_mm: Option<&serde_json::Value>,
) -> Result<[f64; 3], ApiError> {
    let (field, value, scale) = match (
        robot_m.filter(|v| !v.is_null()),
        robot_mm.filter(|v| !v.is_null()),
    ) {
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
#[derive(Debug, Default, Deserialize, ToSchema, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub(super) struct SolveOptions {
    /// Apply the fit even when its RMS residual is over `robot::MAX_ROBOT_RMS_M`.
    #[serde(default)]
    force: bool,
}

/// `POST /api/calibrations/robot/solve`: solves the robot frame from the points, stores it as a
/// `robot` record over the active poses and applies it.
#[utoipa::path(post, path = "/api/calibrations/robot/solve", tag = "calibrations",
    params(SolveOptions),
    request_body(content = Option<SolveOptions>, description = "Optional: `{\"force\": true}`"),
    responses((status = 200, description = "The applied record with each point's residual", body = RobotSolved),
        (status = 422, description = "Too few points, or the fit is over the limit (with `rms_m` and `residuals_m`)", body = ErrorBody)))]
async fn robot_solve(
    State(state): State<AppState>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
    bytes: Bytes,
) -> Result<Json<RobotSolved>, ApiError> {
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
    let options: SolveOptions = optional_body(bytes)?;
    Ok(options.force)
}

/// An optional `[x, y, z]` field in metres.
fn point_field(
    value: Option<&serde_json::Value>,
    name: &str,
) -> Result<Option<Point3<f64>>, ApiError> {
    match value {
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
    value: Option<&serde_json::Value>,
    name: &str,
    range: std::ops::RangeInclusive<f64>,
) -> Result<Option<f64>, ApiError> {
    match value {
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

/// Body of `POST /api/calibrations/floor` (optional).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct FloorBody {
    /// The new origin on the floor, `[x, y, z]` in the current booth frame, metres (default the
    /// current origin, dropped onto the floor).
    #[schema(value_type = Option<[f64; 3]>)]
    origin: Option<serde_json::Value>,
    /// A point the new x axis points toward, metres (default: the current x axis).
    #[schema(value_type = Option<[f64; 3]>)]
    x_axis_toward: Option<serde_json::Value>,
    /// The up direction the floor is sought around (default the current z).
    #[schema(value_type = Option<[f64; 3]>)]
    up: Option<serde_json::Value>,
    /// Largest tilt of the floor from `up` accepted, degrees (0.1 to 60).
    #[schema(value_type = Option<f64>)]
    max_tilt_deg: Option<serde_json::Value>,
}

/// `POST /api/calibrations/floor`: the booth frame from the floor in the latest clouds of the
/// calibrated cameras; a `floor` record, stored and applied.
#[utoipa::path(post, path = "/api/calibrations/floor", tag = "calibrations",
    request_body(content = Option<FloorBody>, description = "Optional: origin, x axis, up, tilt limit"),
    responses((status = 200, description = "The fit and the applied record", body = FloorAnswer),
        (status = 422, description = "No floor found in the clouds", body = ErrorBody)))]
async fn floor(State(state): State<AppState>, bytes: Bytes) -> Result<Json<FloorAnswer>, ApiError> {
    let request = floor_request(&bytes)?;
    Ok(Json(cloud::floor(&state, request).await?))
}

/// A floor body checked: the origin (default the booth's), the x axis's aim, the up direction
/// and the tilt limit.
pub(super) fn floor_request(bytes: &[u8]) -> Result<cloud::FloorRequest, ApiError> {
    let b: FloorBody = optional_body(bytes)?;
    let origin = point_field(b.origin.as_ref(), "origin")?.unwrap_or_else(Point3::origin);
    let x_axis_toward = point_field(b.x_axis_toward.as_ref(), "x_axis_toward")?;
    let up = match point_field(b.up.as_ref(), "up")? {
        Some(u) => Some(u.coords.try_normalize(1e-9).ok_or_else(|| {
            ApiError::bad_request("field `up` must be a direction, not [0, 0, 0]")
        })?),
        None => None,
    };
    let max_tilt_deg = number_field(b.max_tilt_deg.as_ref(), "max_tilt_deg", 0.1..=60.0)?;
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
#[utoipa::path(post, path = "/api/calibrations/{id}/refine", tag = "calibrations",
    params(("id" = i64, Path, description = "Calibration id")),
    request_body(content = Option<RefineBody>, description = "Optional: reference camera, correspondence distance"),
    responses((status = 200, description = "Each camera's refinement and the new record", body = Refinement),
        (status = 422, description = "Too few clouds", body = ErrorBody)))]
async fn refine(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    bytes: Bytes,
) -> Result<Json<Refinement>, ApiError> {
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

/// Body of `POST /api/calibrations/{id}/refine` (optional).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct RefineBody {
    /// The camera the others are registered to (default the record's reference).
    reference: Option<String>,
    /// Largest distance of a matched pair, metres (0.002 to 0.1).
    #[schema(value_type = Option<f64>)]
    max_correspondence_m: Option<serde_json::Value>,
}

/// A refine body checked: the reference camera (optional; checked against the record's poses by
/// the route) and the largest correspondence distance, metres.
pub(super) fn refine_body(bytes: &[u8]) -> Result<(Option<String>, Option<f64>), ApiError> {
    let b: RefineBody = optional_body(bytes)?;
    Ok((
        b.reference,
        number_field(
            b.max_correspondence_m.as_ref(),
            "max_correspondence_m",
            0.002..=0.1,
        )?,
    ))
}
