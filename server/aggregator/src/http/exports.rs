//! `/api/sessions/{id}/export` and `/api/sessions/{id}/compare` (`crate::export`).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use boothcap_geometry::compare::CompareOptions;

use super::query_pairs;
use crate::AppState;
use crate::error::{ApiError, ApiPath};
use crate::export::{
    CompareAnswer, ExportOptions, Robots, compare_sessions, export_session, number,
};

pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/sessions/{id}/export", get(export))
        .route("/api/sessions/{id}/compare", get(compare))
}

/// `GET /api/sessions/{id}/export?format=F&...`
async fn export(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Response, ApiError> {
    let pairs = query_pairs(query)?;
    let options = ExportOptions::parse(pairs.iter().map(|(k, v)| (k.as_str(), v.as_str())))?;
    let robots = Robots {
        dir: &state.config.robots_dir,
        default_cell: state.config.robot_cell.as_ref(),
    };
    let body = export_session(&state.storage, id, &options, Some(robots))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))?;
    Ok((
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
                    "unknown option `{name}`; options are reference, align, assoc, max_dt_s, target"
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
