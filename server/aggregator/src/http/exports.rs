//! `/api/sessions/{id}/export` and `/api/sessions/{id}/compare` (`crate::export`, and
//! `crate::meshes` for the formats of a session's mesh, `stl`, `gcode` and `film`); the row formats of
//! an export are streamed.

use axum::Json;
use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use boothcap_geometry::compare::CompareOptions;
use tokio_util::io::ReaderStream;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::query_pairs;
use crate::AppState;
use crate::error::{ApiError, ApiPath};
use crate::export::{
    COMPARE_OPTIONS, CompareAnswer, ExportOptions, Prepared, Robots, RowExport, STREAM_CHUNK_BYTES,
    compare_sessions, export_session, number,
};
use crate::meshes::{self, FilmQuery, MeshExport};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(export))
        .routes(routes!(compare))
}

/// A body that writes `rows` as it is sent (chunked), holding the samples and a pipe of
/// `export::STREAM_BUFFER_BYTES`, never the whole text.
pub(super) fn row_body(rows: RowExport) -> Body {
    Body::from_stream(ReaderStream::with_capacity(
        rows.stream(),
        STREAM_CHUNK_BYTES,
    ))
}

/// `GET /api/sessions/{id}/export?format=F&...`: the session in one of DESIGN's formats (the
/// path as CSV, TUM, C3D, TRC, MCAP, JSON; robot programs for ABB, KUKA, FANUC, UR; the mesh's
/// STL, G-code and film). The query parameters are `export::EXPORT_OPTIONS` and, for
/// `format=film`, `meshes::FILM_OPTIONS`.
#[utoipa::path(get, path = "/api/sessions/{id}/export", tag = "exports",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The file, as an attachment; the path formats (csv, json, kinectlog, trc, tum) say what their numbers are in as X-Boothcap-* headers", content_type = "application/octet-stream", body = Vec<u8>,
            headers(("x-boothcap-frame" = String, description = "booth or robot"),
                ("x-boothcap-calibration" = String, description = "The calibration the session was recorded with, or none"),
                ("x-boothcap-axes" = String, description = "z-up"),
                ("x-boothcap-units" = String, description = "m or mm"),
                ("x-boothcap-time-base" = String, description = "unix, session or time-of-day"),
                ("x-boothcap-session-start-ns" = String, description = "The session's start, ns since the Unix epoch"))),
        (status = 422, description = "The session has nothing to export in this format", body = super::openapi::ErrorBody)))]
async fn export(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Response, ApiError> {
    let pairs = query_pairs(query)?;
    // The film on the session's mesh: PLY with the thickness per vertex (`crate::meshes`).
    if pairs.iter().any(|(k, v)| k == "format" && v == "film") {
        let query = FilmQuery::parse(pairs.iter().map(|(k, v)| (k.as_str(), v.as_str())))?;
        let report = meshes::film(&state.storage, id, &query)
            .await?
            .ok_or_else(|| ApiError::not_found(format!("no session {id}")))?;
        return Ok((
            [
                (header::CONTENT_TYPE, "application/x-ply".to_owned()),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"session-{id}-film.ply\""),
                ),
            ],
            report.ply,
        )
            .into_response());
    }
    // The mesh's formats (a session with a mesh attached, `crate::meshes`).
    if let Some(kind) = pairs
        .iter()
        .find(|(k, _)| k == "format")
        .and_then(|(_, v)| MeshExport::named(v))
    {
        if let Some((k, _)) = pairs.iter().find(|(k, _)| k != "format") {
            return Err(ApiError::bad_request(format!(
                "option `{k}` does not apply to format={}",
                kind.extension()
            )));
        }
        let bytes = meshes::export(&state.storage, id, kind)
            .await?
            .ok_or_else(|| ApiError::not_found(format!("no session {id}")))?;
        return Ok((
            [
                (header::CONTENT_TYPE, kind.content_type().to_owned()),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"session-{id}.{}\"", kind.extension()),
                ),
            ],
            bytes,
        )
            .into_response());
    }
    let mut options = ExportOptions::parse(pairs.iter().map(|(k, v)| (k.as_str(), v.as_str())))?;
    options.max_resampled_rows = state.config.max_resampled_rows;
    let robots = Robots {
        dir: &state.config.robots_dir,
        default_cell: state.config.robot_cell.as_ref(),
    };
    let prepared = export_session(&state.storage, id, &options, Some(robots))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))?;
    // The row formats are written as they are sent, so the text is never held whole; they say
    // what their numbers are in as `X-Boothcap-*` headers too (the CSV has no other place).
    let mut stamp_headers = axum::http::HeaderMap::new();
    let body = match prepared {
        Prepared::Whole(bytes) => Body::from(bytes),
        Prepared::Rows(rows) => {
            for (name, value) in rows.stamp().map(|s| s.headers()).into_iter().flatten() {
                if let Ok(value) = header::HeaderValue::from_str(&value) {
                    stamp_headers.insert(header::HeaderName::from_static(name), value);
                }
            }
            row_body(rows)
        }
    };
    Ok((
        stamp_headers,
        [
            (
                header::CONTENT_TYPE,
                options.format.content_type().to_owned(),
            ),
            (
                header::CONTENT_DISPOSITION,
                format!(
                    "attachment; filename=\"session-{id}.{}\"",
                    options.format.extension()
                ),
            ),
        ],
        body,
    )
        .into_response())
}

/// `GET /api/sessions/{id}/compare?reference=ID[&align=][&assoc=][&max_dt_s=][&target=]`:
/// times count from each session's start, so repeated recordings of one motion line up.
#[utoipa::path(get, path = "/api/sessions/{id}/compare", tag = "exports",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The paths' differences (APE, RPE)", content_type = "application/json", body = Object)))]
async fn compare(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<CompareAnswer>, ApiError> {
    let mut reference = None;
    let mut options = CompareOptions::default();
    let mut target = None;
    for (name, value) in query_pairs(query)? {
        let bad = |why: String| ApiError::bad_request(format!("option `{name}`: {why}"));
        match name.as_str() {
            "reference" => {
                reference = Some(
                    value
                        .parse::<i64>()
                        .map_err(|_| bad(format!("{value:?} is not a session id")))?,
                )
            }
            "align" => options.align = value.parse().map_err(bad)?,
            "assoc" => options.assoc = value.parse().map_err(bad)?,
            "max_dt_s" => options.max_dt_s = number(&name, &value, 0.0).map_err(ApiError::from)?,
            "target" => target = Some(value),
            _ => {
                return Err(ApiError::bad_request(format!(
                    "unknown option `{name}`; options are {}",
                    COMPARE_OPTIONS.join(", ")
                )));
            }
        }
    }
    let reference =
        reference.ok_or_else(|| ApiError::bad_request("option `reference` is required"))?;
    let answer =
        compare_sessions(&state.storage, id, reference, &options, target.as_deref()).await?;
    Ok(Json(answer))
}
