//! `/api/sessions`: start, stop, list, read, delete and re-fuse sessions (`crate::sessions`),
//! their events (`crate::events`) and the fused path as CSV (streamed).

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::AppState;
use crate::error::{ApiError, ApiJson, ApiPath};
use crate::events::{self, EventBody};
use crate::sessions::{self, StartSession};
use crate::storage::{EventRow, Session};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list, start))
        .routes(routes!(get_one, delete))
        .routes(routes!(stop))
        .routes(routes!(refuse))
        .routes(routes!(list_events, post_event))
        .routes(routes!(path_csv))
}

/// Paging of `GET /api/sessions`: newest first; `before`/`after` take a session id.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct SessionsQuery {
    /// At most this many sessions (1 to 10000; all when not given).
    pub limit: Option<u32>,
    /// Only sessions with an id below this one (the next page of a newest-first list).
    pub before: Option<i64>,
    /// Only sessions with an id above this one.
    pub after: Option<i64>,
}

/// `GET /api/sessions`: every session, newest first, with its statistics.
#[utoipa::path(get, path = "/api/sessions", tag = "sessions", params(SessionsQuery),
    responses((status = 200, description = "Sessions, newest first", body = [Session])))]
async fn list(
    State(state): State<AppState>,
    query: Result<axum::extract::Query<SessionsQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Vec<Session>>, ApiError> {
    let axum::extract::Query(page) =
        query.map_err(|e| ApiError::bad_request(format!("invalid query: {}", e.body_text())))?;
    if page.limit.is_some_and(|l| !(1..=10_000).contains(&l)) {
        return Err(ApiError::bad_request(
            "query `limit` must be from 1 to 10000",
        ));
    }
    let all = sessions::list(&state).await?;
    Ok(Json(page_of(all, &page)))
}

/// The page of a newest-first list that `page` asks for.
fn page_of(all: Vec<Session>, page: &SessionsQuery) -> Vec<Session> {
    all.into_iter()
        .filter(|s| page.before.is_none_or(|b| s.id < b))
        .filter(|s| page.after.is_none_or(|a| s.id > a))
        .take(page.limit.map_or(usize::MAX, |l| l as usize))
        .collect()
}

/// Body of `POST /api/sessions`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StartBody {
    pub name: String,
    pub operator: Option<String>,
    pub part: Option<String>,
    pub notes: Option<String>,
}

impl From<StartBody> for StartSession {
    fn from(body: StartBody) -> Self {
        StartSession {
            name: body.name,
            operator: body.operator,
            part: body.part,
            notes: body.notes,
        }
    }
}

/// `POST /api/sessions`: starts recording (one session at a time).
#[utoipa::path(post, path = "/api/sessions", tag = "sessions", request_body = StartBody,
    responses((status = 201, description = "The session, recording", body = Session),
        (status = 409, description = "Another session is recording", body = super::openapi::ErrorBody)))]
async fn start(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<StartBody>,
) -> Result<(StatusCode, Json<Session>), ApiError> {
    let session = sessions::start(&state, body.into()).await?;
    Ok((StatusCode::CREATED, Json(session)))
}

/// `POST /api/sessions/{id}/stop`: stops the recording session.
#[utoipa::path(post, path = "/api/sessions/{id}/stop", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The session, stopped", body = Session)))]
async fn stop(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Session>, ApiError> {
    Ok(Json(sessions::stop(&state, id).await?))
}

/// Body of `POST /api/sessions/{id}/refuse` (optional).
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
struct RefuseBody {
    /// Fuse with this calibration's poses (and robot frame) instead of the session's own; the
    /// session then records this calibration.
    calibration_id: Option<i64>,
}

/// The calibration a refuse body names: nothing (or only white space) or a `RefuseBody`.
pub(super) fn refuse_calibration(body: &[u8]) -> Result<Option<i64>, ApiError> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(None);
    }
    let body: RefuseBody = serde_json::from_slice(body).map_err(|e| {
        ApiError::bad_request(format!(
            "body: {e} (expected nothing or {{\"calibration_id\": N}})"
        ))
    })?;
    Ok(body.calibration_id)
}

/// `POST /api/sessions/{id}/refuse`: fuses a stopped session again from its raw observations
/// (with the smoother), with the poses it was recorded with or, given `{"calibration_id": N}`,
/// with another calibration's.
#[utoipa::path(post, path = "/api/sessions/{id}/refuse", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    request_body(content = Option<RefuseBody>, description = "Optional: another calibration"),
    responses((status = 200, description = "Fused again", body = Refused)))]
async fn refuse(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    body: Bytes,
) -> Result<Json<Refused>, ApiError> {
    let session = sessions::not_recording(&state, id).await?;
    let calibration_id = refuse_calibration(&body)?;
    let (samples, calibration_id) = sessions::refuse(&state, session, calibration_id).await?;
    Ok(Json(Refused {
        id,
        samples,
        calibration_id,
    }))
}

/// What `POST /api/sessions/{id}/refuse` answers.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
struct Refused {
    id: i64,
    /// Fused samples stored now.
    samples: usize,
    /// The calibration it was fused with.
    calibration_id: Option<i64>,
}

/// `GET /api/sessions/{id}`.
#[utoipa::path(get, path = "/api/sessions/{id}", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The session", body = Session)))]
async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Session>, ApiError> {
    Ok(Json(sessions::get(&state, id).await?))
}

/// `DELETE /api/sessions/{id}`: a session that is not recording, with its data.
#[utoipa::path(delete, path = "/api/sessions/{id}", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 204, description = "Deleted")))]
async fn delete(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<StatusCode, ApiError> {
    sessions::delete(&state, id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// `GET /api/sessions/{id}/events`: the session's events in time order.
#[utoipa::path(get, path = "/api/sessions/{id}/events", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "Events in time order", body = [EventRow])))]
async fn list_events(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Vec<EventRow>>, ApiError> {
    Ok(Json(events::list(&state, id).await?))
}

/// `POST /api/sessions/{id}/events`: records an event of the session that is recording.
#[utoipa::path(post, path = "/api/sessions/{id}/events", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")), request_body = EventBody,
    responses((status = 201, description = "The event as stored", body = EventRow)))]
async fn post_event(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    ApiJson(body): ApiJson<EventBody>,
) -> Result<(StatusCode, Json<EventRow>), ApiError> {
    Ok((
        StatusCode::CREATED,
        Json(events::add(&state, id, body).await?),
    ))
}

/// `GET /api/sessions/{id}/path.csv`: the fused path, DESIGN's 13 columns.
#[utoipa::path(get, path = "/api/sessions/{id}/path.csv", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The path as CSV", content_type = "text/csv", body = String)))]
async fn path_csv(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Response, ApiError> {
    let session = sessions::get(&state, id).await?;
    let (samples, _) = crate::export::session_path(&state.storage, id).await?;
    let rows = crate::export::RowExport::path_csv(session.started_at_ns, samples);
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"session-{id}.csv\""),
            ),
        ],
        super::exports::row_body(rows),
    )
        .into_response())
}
