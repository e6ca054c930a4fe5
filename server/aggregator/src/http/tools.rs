//! `/api/tools`: tools (rigid bodies) defined by hand or from the markers seen now, and pivot
//! calibration runs (`crate::tools`).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use boothcap_geometry::math::{Quaternion, UnitQuaternion, Vector3};
use boothcap_geometry::rigid_body::{
    TcpOrientation, ToolDefinition, ToolMarker, tcp_rotation_from_spray_axis,
};
use serde::Deserialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::openapi::ErrorBody;
use crate::AppState;
use crate::error::{ApiError, ApiJson, ApiPath};
use crate::tools::{self, AimSolved, PivotSolved, ToolRun, ToolView, check_tool_name, tool_view};

/// The `/api/tools` routes (merged into the protected API router).
pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list))
        .routes(routes!(put_tool, delete_tool))
        .routes(routes!(define))
        .routes(routes!(pivot_start))
        .routes(routes!(pivot_stop))
        .routes(routes!(aim_start))
        .routes(routes!(aim_stop))
}

/// The TCP orientation of a PUT or define body: `tcp_quat_wxyz` (w, x, y, z), or
/// `spray_axis_tool` (the spray direction in the tool frame; the TCP frame's z is turned onto it
/// by the smallest rotation), or `spray_axis_markers: [from, to]` (the direction from one of the
/// tool's markers to another, the gun's marker geometry), at most one; not turned when none is
/// given.
fn tcp_orientation(
    quat: Option<[f64; 4]>,
    axis: Option<[f64; 3]>,
    markers: Option<[String; 2]>,
) -> Result<TcpOrientation, ApiError> {
    let given =
        usize::from(quat.is_some()) + usize::from(axis.is_some()) + usize::from(markers.is_some());
    if given > 1 {
        return Err(ApiError::bad_request(
            "give one of tcp_quat_wxyz, spray_axis_tool and spray_axis_markers",
        ));
    }
    if let Some([from, to]) = markers {
        return Ok(TcpOrientation::MarkerAxis { from, to });
    }
    match (quat, axis) {
        (Some([w, x, y, z]), _) => {
            let n = (w * w + x * x + y * y + z * z).sqrt();
            if !n.is_finite() || n < 1e-9 {
                return Err(ApiError::bad_request(format!(
                    "tcp_quat_wxyz: {:?} is not a rotation (w, x, y, z)",
                    [w, x, y, z]
                )));
            }
            Ok(TcpOrientation::Rotation(UnitQuaternion::from_quaternion(
                Quaternion::new(w, x, y, z),
            )))
        }
        (None, Some(v)) => {
            if tcp_rotation_from_spray_axis(Vector3::from(v)).is_none() {
                return Err(ApiError::bad_request(format!(
                    "spray_axis_tool: {v:?} is not a direction (finite, not zero)"
                )));
            }
            Ok(TcpOrientation::SprayAxis(Vector3::from(v)))
        }
        (None, None) => Ok(TcpOrientation::Identity),
    }
}

fn finite3(field: &str, v: [f64; 3]) -> Result<Vector3<f64>, ApiError> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(Vector3::from(v))
    } else {
        Err(ApiError::bad_request(format!(
            "{field}: not finite numbers"
        )))
    }
}

/// `GET /api/tools`: the tools defined.
#[utoipa::path(get, path = "/api/tools", tag = "tools",
    responses((status = 200, description = "The tools", body = [ToolView])))]
async fn list(State(state): State<AppState>) -> Json<Vec<ToolView>> {
    Json(state.tools.definitions().iter().map(tool_view).collect())
}

/// One marker of a tool defined by hand.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
struct MarkerBody {
    marker: String,
    /// Where it sits in the tool frame, metres.
    tool_m: [f64; 3],
}

/// Body of `PUT /api/tools/{name}`: the markers in the tool frame, the TCP, and at most one of
/// `tcp_quat_wxyz`, `spray_axis_tool`, `spray_axis_markers` for the TCP's orientation.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct PutBody {
    markers: Vec<MarkerBody>,
    #[serde(default)]
    tcp_tool_m: Option<[f64; 3]>,
    #[serde(default)]
    tcp_quat_wxyz: Option<[f64; 4]>,
    #[serde(default)]
    spray_axis_tool: Option<[f64; 3]>,
    #[serde(default)]
    spray_axis_markers: Option<[String; 2]>,
}

fn definition_error(e: boothcap_geometry::rigid_body::RigidBodyError) -> ApiError {
    ApiError::bad_request(e.to_string())
}

/// `PUT /api/tools/{name}`: defines (or replaces) a tool by hand.
#[utoipa::path(put, path = "/api/tools/{name}", tag = "tools",
    params(("name" = String, Path, description = "Tool name")), request_body = PutBody,
    responses((status = 200, description = "The tool as stored", body = ToolView)))]
async fn put_tool(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
    ApiJson(body): ApiJson<PutBody>,
) -> Result<Json<ToolView>, ApiError> {
    let tool = put_definition(name, body)?;
    Ok(Json(tools::put(&state, tool).await?))
}

/// The tool a PUT body defines, checked.
pub(super) fn put_definition(name: String, body: PutBody) -> Result<ToolDefinition, ApiError> {
    check_tool_name(&name)?;
    let mut markers = Vec::new();
    for (i, m) in body.markers.into_iter().enumerate() {
        let tool_m = finite3(&format!("markers[{i}].tool_m"), m.tool_m)?;
        boothcap_protocol::check_name(&format!("markers[{i}].marker"), &m.marker)
            .map_err(ApiError::bad_request)?;
        markers.push(ToolMarker {
            marker: m.marker,
            tool_m: tool_m.into(),
        });
    }
    let tcp = match body.tcp_tool_m {
        Some(v) => finite3("tcp_tool_m", v)?,
        None => Vector3::zeros(),
    };
    let orientation = tcp_orientation(
        body.tcp_quat_wxyz,
        body.spray_axis_tool,
        body.spray_axis_markers,
    )?;
    ToolDefinition::new(name, markers, tcp)
        .and_then(|tool| tool.with_tcp_orientation(&orientation))
        .map_err(definition_error)
}

/// Body of `POST /api/tools/{name}/define`: the tool's markers (seen together now), the TCP
/// and at most one orientation field, as `PutBody`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(super) struct DefineBody {
    markers: Vec<String>,
    #[serde(default)]
    tcp_tool_m: Option<[f64; 3]>,
    #[serde(default)]
    tcp_quat_wxyz: Option<[f64; 4]>,
    #[serde(default)]
    spray_axis_tool: Option<[f64; 3]>,
    #[serde(default)]
    spray_axis_markers: Option<[String; 2]>,
}

/// `POST /api/tools/{name}/define`: defines a tool from where its markers are seen now.
#[utoipa::path(post, path = "/api/tools/{name}/define", tag = "tools",
    params(("name" = String, Path, description = "Tool name")), request_body = DefineBody,
    responses((status = 200, description = "The tool as stored", body = ToolView),
        (status = 422, description = "Its markers are not seen together now", body = ErrorBody)))]
async fn define(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
    ApiJson(body): ApiJson<DefineBody>,
) -> Result<Json<ToolView>, ApiError> {
    let (tcp, orientation) = define_request(&name, &body)?;
    let tool = tools::define(&state, name, &body.markers, tcp, &orientation).await?;
    Ok(Json(tool))
}

/// A define body checked (with the tool's name): the TCP position and orientation it gives.
pub(super) fn define_request(
    name: &str,
    body: &DefineBody,
) -> Result<(Vector3<f64>, TcpOrientation), ApiError> {
    check_tool_name(name)?;
    for (i, m) in body.markers.iter().enumerate() {
        boothcap_protocol::check_name(&format!("markers[{i}]"), m)
            .map_err(ApiError::bad_request)?;
        if body.markers[..i].contains(m) {
            return Err(ApiError::bad_request(format!(
                "markers: {m:?} is listed twice"
            )));
        }
    }
    if body.markers.len() < boothcap_geometry::rigid_body::MIN_MARKERS {
        return Err(ApiError::bad_request(format!(
            "markers: a tool needs at least {} markers, got {}",
            boothcap_geometry::rigid_body::MIN_MARKERS,
            body.markers.len()
        )));
    }
    let tcp = match body.tcp_tool_m {
        Some(v) => finite3("tcp_tool_m", v)?,
        None => Vector3::zeros(),
    };
    let orientation = tcp_orientation(
        body.tcp_quat_wxyz,
        body.spray_axis_tool,
        body.spray_axis_markers.clone(),
    )?;
    Ok((tcp, orientation))
}

/// `DELETE /api/tools/{name}`: the tool and its calibration run.
#[utoipa::path(delete, path = "/api/tools/{name}", tag = "tools",
    params(("name" = String, Path, description = "Tool name")),
    responses((status = 204, description = "Deleted")))]
async fn delete_tool(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<StatusCode, ApiError> {
    tools::delete(&state, &name).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// `POST /api/tools/{name}/pivot/start`: starts collecting the tool's poses while its TCP
/// stays on one point.
#[utoipa::path(post, path = "/api/tools/{name}/pivot/start", tag = "tools",
    params(("name" = String, Path, description = "Tool name")),
    responses((status = 201, description = "The run, collecting", body = ToolRun),
        (status = 409, description = "A run is collecting", body = ErrorBody)))]
async fn pivot_start(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<(StatusCode, Json<ToolRun>), ApiError> {
    let run = tools::run_start(&state, &name, tools::RunKind::Pivot)?;
    Ok((StatusCode::CREATED, Json(run)))
}

/// `POST /api/tools/{name}/aim/start`: starts collecting the tool's poses while the gun aims
/// at one point from different places.
#[utoipa::path(post, path = "/api/tools/{name}/aim/start", tag = "tools",
    params(("name" = String, Path, description = "Tool name")),
    responses((status = 201, description = "The run, collecting", body = ToolRun),
        (status = 409, description = "A run is collecting", body = ErrorBody)))]
async fn aim_start(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<(StatusCode, Json<ToolRun>), ApiError> {
    let run = tools::run_start(&state, &name, tools::RunKind::Aim)?;
    Ok((StatusCode::CREATED, Json(run)))
}

/// `POST /api/tools/{name}/aim/stop`: solves the spray axis; the tool is stored with it.
#[utoipa::path(post, path = "/api/tools/{name}/aim/stop", tag = "tools",
    params(("name" = String, Path, description = "Tool name")),
    responses((status = 200, description = "The tool and the solve", body = AimSolved),
        (status = 409, description = "No aim run of this tool", body = ErrorBody),
        (status = 422, description = "Too little to solve from", body = ErrorBody)))]
async fn aim_stop(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Json<AimSolved>, ApiError> {
    Ok(Json(tools::aim_stop(&state, &name).await?))
}

/// `POST /api/tools/{name}/pivot/stop`: solves the TCP; the tool is stored with it.
#[utoipa::path(post, path = "/api/tools/{name}/pivot/stop", tag = "tools",
    params(("name" = String, Path, description = "Tool name")),
    responses((status = 200, description = "The tool and the solve", body = PivotSolved),
        (status = 409, description = "No pivot run of this tool", body = ErrorBody),
        (status = 422, description = "Too little to solve from", body = ErrorBody)))]
async fn pivot_stop(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Json<PivotSolved>, ApiError> {
    Ok(Json(tools::pivot_stop(&state, &name).await?))
}
