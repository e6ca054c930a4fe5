//! `/api/markers`: the marker list every node tracks (`crate::markers`).

use axum::Json;
use axum::extract::State;
use serde_json::Value;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::AppState;
use crate::error::{ApiError, ApiJson};
use crate::markers::{self, MarkersView};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(get_markers, put_markers))
}

/// `GET /api/markers`: the marker list every node tracks.
#[utoipa::path(get, path = "/api/markers", tag = "markers",
    responses((status = 200, description = "The markers", body = MarkersView)))]
async fn get_markers(State(state): State<AppState>) -> Json<MarkersView> {
    Json(markers::view(&state))
}

/// `PUT /api/markers`: body `[spec, ...]` or `{"markers": [spec, ...]}`, each spec an object
/// `{"name", "hue": [lo, hi], "sat": [lo, hi], "val": [lo, hi], "radius_m"?}` (OpenCV HSV: hue
/// 0–179 and may wrap, `lo > hi`; saturation and value 0–255) or the CLI's text form.
#[utoipa::path(put, path = "/api/markers", tag = "markers",
    request_body(content = Object, description = "`[spec, ...]` or `{\"markers\": [spec, ...]}`; a spec is `{\"name\", \"hue\": [lo, hi], \"sat\": [lo, hi], \"val\": [lo, hi], \"radius_m\"?}` (OpenCV HSV) or the CLI's text form `name:h_lo-h_hi,s_lo-s_hi,v_lo-v_hi[,radius_m]`"),
    responses((status = 200, description = "The markers now, sent to every node", body = MarkersView)))]
async fn put_markers(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<Value>,
) -> Result<Json<MarkersView>, ApiError> {
    Ok(Json(markers::put(&state, &body).await?))
}
