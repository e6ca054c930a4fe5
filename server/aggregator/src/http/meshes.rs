//! `/api/sessions/{id}/mesh`: attach the part's mesh to a session (the file as the body,
//! `Content-Type: application/octet-stream`, its format in the query) and read what it holds
//! (`crate::meshes`); the film the session's spray lays on it (`/film`, JSON); the mesh's
//! exports are `export?format=stl|gcode|film` (`super::exports`).

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::StatusCode;
use axum::routing::get;

use super::query_pairs;
use crate::AppState;
use crate::error::{ApiError, ApiPath};
use crate::meshes::{self, FilmQuery, FilmReport, MAX_MESH_BYTES, MeshInfo};

pub fn routes() -> Router<AppState> {
    Router::new()
        .route(
            "/api/sessions/{id}/mesh",
            get(info)
                .put(attach)
                .layer(DefaultBodyLimit::max(MAX_MESH_BYTES)),
        )
        .route("/api/sessions/{id}/film", get(film))
}

/// `GET /api/sessions/{id}/film?...`: the film the session's spray lays on its mesh (the
/// gun's options as `FilmQuery` names them) and the gun's stand-off and angle to the surface.
async fn film(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<FilmReport>, ApiError> {
    let pairs = query_pairs(query)?;
    if pairs.iter().any(|(k, _)| k == "format") {
        return Err(ApiError::bad_request(
            "option `format` does not apply here: the PLY is export?format=film",
        ));
    }
    let query = FilmQuery::parse(pairs.iter().map(|(k, v)| (k.as_str(), v.as_str())))?;
    meshes::film(&state.storage, id, &query)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))
}

/// `PUT /api/sessions/{id}/mesh?format=stl|ply|obj` with the file as the body: `201` with
/// what it holds (replacing a mesh the session had).
async fn attach(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
    body: Bytes,
) -> Result<(StatusCode, Json<MeshInfo>), ApiError> {
    let pairs = query_pairs(query)?;
    let mut format = None;
    for (k, v) in &pairs {
        match k.as_str() {
            "format" => format = Some(v.as_str()),
            other => {
                return Err(ApiError::bad_request(format!(
                    "unknown option `{other}`; expected: format"
                )));
            }
        }
    }
    let format = format
        .ok_or_else(|| ApiError::bad_request("option `format` is required: stl, ply or obj"))?;
    let info = meshes::attach(&state.storage, id, format, body.to_vec())
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))?;
    Ok((StatusCode::CREATED, Json(info)))
}

/// `GET /api/sessions/{id}/mesh`: what the session's mesh holds (422 without one).
async fn info(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<MeshInfo>, ApiError> {
    meshes::info(&state.storage, id)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))
}
