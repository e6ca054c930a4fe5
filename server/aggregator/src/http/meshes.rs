//! `/api/sessions/{id}/mesh`: attach the part's mesh to a session (the file as the body,
//! `Content-Type: application/octet-stream`, its format in the query) and read what it holds
//! (`crate::meshes`); the film the session's spray lays on it (`/film`, JSON); the mesh's
//! exports are `export?format=stl|gcode|film` (`super::exports`).

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::StatusCode;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::query_pairs;
use crate::AppState;
use crate::error::{ApiError, ApiPath};
use crate::meshes::{self, FilmQuery, FilmReport, MAX_MESH_BYTES, MeshInfo};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(info, attach))
        .layer(DefaultBodyLimit::max(MAX_MESH_BYTES))
        .merge(OpenApiRouter::new().routes(routes!(film)))
}

/// `GET /api/sessions/{id}/film?...`: the film the session's spray lays on its mesh (the
/// gun's options as `FilmQuery` names them) and the gun's stand-off and angle to the surface.
/// The query parameters are `meshes::FILM_OPTIONS`.
#[utoipa::path(get, path = "/api/sessions/{id}/film", tag = "meshes",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The film and the gun's stand-off", content_type = "application/json", body = Object),
        (status = 422, description = "The session has no mesh", body = super::openapi::ErrorBody)))]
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
#[utoipa::path(put, path = "/api/sessions/{id}/mesh", tag = "meshes",
    params(("id" = i64, Path, description = "Session id"),
        ("format" = String, Query, description = "The file's format: stl, ply or obj")),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "The mesh file (metres, the session's frame)"),
    responses((status = 201, description = "What the mesh holds", body = MeshInfo)))]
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
#[utoipa::path(get, path = "/api/sessions/{id}/mesh", tag = "meshes",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "What the mesh holds", body = MeshInfo),
        (status = 422, description = "The session has no mesh", body = super::openapi::ErrorBody)))]
async fn info(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<MeshInfo>, ApiError> {
    meshes::info(&state.storage, id)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))
}
