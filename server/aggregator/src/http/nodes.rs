//! `/api/nodes`: the nodes with their state, and each node's latest preview.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::error::{ApiError, ApiPath};
use crate::registry::NodeView;
use crate::{AppState, now_ns};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(nodes))
        .routes(routes!(preview))
}

/// `GET /api/nodes`: every node seen, with its state.
#[utoipa::path(get, path = "/api/nodes", tag = "nodes",
    responses((status = 200, description = "The nodes", body = [NodeView])))]
async fn nodes(State(state): State<AppState>) -> Json<Vec<NodeView>> {
    Json(state.node_views())
}

/// `GET /api/nodes/{name}/preview.jpg`: the node's latest preview.
#[utoipa::path(get, path = "/api/nodes/{name}/preview.jpg", tag = "nodes",
    params(("name" = String, Path, description = "Node name")),
    responses((status = 200, description = "The preview", content_type = "image/jpeg", body = Vec<u8>),
        (status = 404, description = "No such node or no preview yet", body = super::openapi::ErrorBody)))]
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
