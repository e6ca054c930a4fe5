//! `/api/tools`: tools (rigid bodies) defined by hand or from the markers seen now, and pivot
//! calibration runs (`crate::tools`).

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use boothcap_geometry::math::{Quaternion, UnitQuaternion, Vector3};
use boothcap_geometry::rigid_body::{ToolDefinition, ToolMarker, tcp_rotation_from_spray_axis};
use serde::Deserialize;
use serde_json::json;

use crate::AppState;
use crate::error::{ApiError, ApiJson, ApiPath};
use crate::tools::{self, check_tool_name, tool_json};

/// The `/api/tools` routes (merged into the protected API router).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/tools", get(list))
        .route("/api/tools/{name}", put(put_tool).delete(delete_tool))
        .route("/api/tools/{name}/define", post(define))
        .route("/api/tools/{name}/pivot/start", post(pivot_start))
        .route("/api/tools/{name}/pivot/stop", post(pivot_stop))
}

/// The TCP orientation of a PUT or define body: `tcp_quat_wxyz` (w, x, y, z), or
/// `spray_axis_tool` (the spray direction in the tool frame; the TCP frame's z is turned onto it
/// by the smallest rotation), not both; identity when neither is given.
fn tcp_rotation(
    quat: Option<[f64; 4]>,
    axis: Option<[f64; 3]>,
) -> Result<UnitQuaternion<f64>, ApiError> {
    match (quat, axis) {
        (Some(_), Some(_)) => Err(ApiError::bad_request(
            "give tcp_quat_wxyz or spray_axis_tool, not both",
        )),
        (Some([w, x, y, z]), None) => {
            let n = (w * w + x * x + y * y + z * z).sqrt();
            if !n.is_finite() || n < 1e-9 {
                return Err(ApiError::bad_request(format!(
                    "tcp_quat_wxyz: {:?} is not a rotation (w, x, y, z)",
                    [w, x, y, z]
                )));
            }
            Ok(UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
        }
        (None, Some(v)) => tcp_rotation_from_spray_axis(Vector3::from(v)).ok_or_else(|| {
            ApiError::bad_request(format!(
                "spray_axis_tool: {v:?} is not a direction (finite, not zero)"
            ))
        }),
        (None, None) => Ok(UnitQuaternion::identity()),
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

async fn list(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(json!(
        state
            .tools
            .definitions()
            .iter()
            .map(tool_json)
            .collect::<Vec<_>>()
    ))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkerBody {
    marker: String,
    tool_m: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PutBody {
    markers: Vec<MarkerBody>,
    #[serde(default)]
    tcp_tool_m: Option<[f64; 3]>,
    #[serde(default)]
    tcp_quat_wxyz: Option<[f64; 4]>,
    #[serde(default)]
    spray_axis_tool: Option<[f64; 3]>,
}

fn definition_error(e: boothcap_geometry::rigid_body::RigidBodyError) -> ApiError {
    ApiError::bad_request(e.to_string())
}

async fn put_tool(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
    ApiJson(body): ApiJson<PutBody>,
) -> Result<Json<serde_json::Value>, ApiError> {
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
    let mut tool = ToolDefinition::new(name, markers, tcp).map_err(definition_error)?;
    tool.tool_from_tcp = tcp_rotation(body.tcp_quat_wxyz, body.spray_axis_tool)?;
    Ok(Json(tools::put(&state, tool).await?))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DefineBody {
    markers: Vec<String>,
    #[serde(default)]
    tcp_tool_m: Option<[f64; 3]>,
    #[serde(default)]
    tcp_quat_wxyz: Option<[f64; 4]>,
    #[serde(default)]
    spray_axis_tool: Option<[f64; 3]>,
}

async fn define(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
    ApiJson(body): ApiJson<DefineBody>,
) -> Result<Json<serde_json::Value>, ApiError> {
    check_tool_name(&name)?;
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
    let tool_from_tcp = tcp_rotation(body.tcp_quat_wxyz, body.spray_axis_tool)?;
    let tool = tools::define(&state, name, &body.markers, tcp, tool_from_tcp).await?;
    Ok(Json(tool))
}

async fn delete_tool(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Response, ApiError> {
    tools::delete(&state, &name).await?;
    Ok(StatusCode::NO_CONTENT.into_response())
}

async fn pivot_start(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Response, ApiError> {
    let run = tools::pivot_start(&state, &name)?;
    Ok((StatusCode::CREATED, Json(run)).into_response())
}

async fn pivot_stop(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    Ok(Json(tools::pivot_stop(&state, &name).await?))
}
