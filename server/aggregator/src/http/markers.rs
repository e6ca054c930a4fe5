//! `/api/markers`: the marker list every node tracks (`crate::markers`).

use axum::extract::State;
use axum::routing::get;
use axum::{Json, Router};
use serde_json::Value;

use crate::AppState;
use crate::error::{ApiError, ApiJson};
use crate::markers::{self, MarkersView};

pub fn routes() -> Router<AppState> {
    Router::new().route("/api/markers", get(get_markers).put(put_markers))
}

/// `GET /api/markers`.
async fn get_markers(State(state): State<AppState>) -> Json<MarkersView> {
    Json(markers::view(&state))
}

/// `PUT /api/markers`: body `[spec, ...]` or `{"markers": [spec, ...]}`, each spec an object
/// `{"name", "hue": [lo, hi], "sat": [lo, hi], "val": [lo, hi], "radius_m"?}` (OpenCV HSV: hue
/// 0–179 and may wrap, `lo > hi`; saturation and value 0–255) or the CLI's text form.
async fn put_markers(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<Value>,
) -> Result<Json<MarkersView>, ApiError> {
    Ok(Json(markers::put(&state, &body).await?))
}
