//! `/api/sessions`: start, stop, list, read, delete and re-fuse sessions (`crate::sessions`),
//! their events (`crate::events`) and the fused path as CSV (streamed).

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;

use crate::AppState;
use crate::error::{ApiError, ApiJson, ApiPath};
use crate::events::{self, EventBody};
use crate::sessions::{self, StartSession};
use crate::storage::{EventRow, Session};

pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/sessions", get(list).post(start))
        .route("/api/sessions/{id}", get(get_one).delete(delete))
        .route("/api/sessions/{id}/stop", post(stop))
        .route("/api/sessions/{id}/refuse", post(refuse))
        .route(
            "/api/sessions/{id}/events",
            get(list_events).post(post_event),
        )
        .route("/api/sessions/{id}/path.csv", get(path_csv))
}

async fn list(State(state): State<AppState>) -> Result<Json<Vec<Session>>, ApiError> {
    Ok(Json(sessions::list(&state).await?))
}

/// Body of `POST /api/sessions`.
#[derive(Debug, Deserialize)]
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

async fn start(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<StartBody>,
) -> Result<(StatusCode, Json<Session>), ApiError> {
    let session = sessions::start(&state, body.into()).await?;
    Ok((StatusCode::CREATED, Json(session)))
}

async fn stop(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Session>, ApiError> {
    Ok(Json(sessions::stop(&state, id).await?))
}

/// Body of `POST /api/sessions/{id}/refuse` (optional).
#[derive(Debug, Deserialize)]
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
async fn refuse(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    body: Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let session = sessions::not_recording(&state, id).await?;
    let calibration_id = refuse_calibration(&body)?;
    let (samples, calibration_id) = sessions::refuse(&state, session, calibration_id).await?;
    Ok(Json(serde_json::json!({
        "id": id,
        "samples": samples,
        "calibration_id": calibration_id,
    })))
}

async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Session>, ApiError> {
    Ok(Json(sessions::get(&state, id).await?))
}

async fn delete(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<StatusCode, ApiError> {
    sessions::delete(&state, id).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// `GET /api/sessions/{id}/events`: the session's events in time order.
async fn list_events(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Vec<EventRow>>, ApiError> {
    Ok(Json(events::list(&state, id).await?))
}

/// `POST /api/sessions/{id}/events`: records an event of the session that is recording.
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
