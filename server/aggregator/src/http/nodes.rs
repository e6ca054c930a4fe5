//! `/api/nodes`: the nodes with their state, and each node's latest preview.

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};

use crate::error::{ApiError, ApiPath};
use crate::{AppState, now_ns};

pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/nodes", get(nodes))
        .route("/api/nodes/{name}/preview.jpg", get(preview))
}

async fn nodes(State(state): State<AppState>) -> Json<Vec<crate::registry::NodeView>> {
    Json(state.node_views())
}

async fn preview(
    State(state): State<AppState>,
    ApiPath(name): ApiPath<String>,
) -> Result<Response, ApiError> {
    let jpeg = state
        .registry
        .views(now_ns(), |_| None)
        .iter()
        .any(|n| n.name == name)
        .then(|| state.registry.preview(&name))
        .flatten()
        .ok_or_else(|| ApiError::not_found(format!("no preview of node {name:?}")))?;
    Ok(([(header::CONTENT_TYPE, "image/jpeg")], jpeg).into_response())
}
