//! The REST API of DESIGN.md §7 and the router that ties every route together.

use std::time::Duration;

use axum::extract::{DefaultBodyLimit, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router, middleware};
use serde::Deserialize;
use tower_http::compression::CompressionLayer;
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::error::{ApiError, ApiJson, ApiPath};
use crate::pipeline::FusionInput;
use crate::storage::{NewSession, Session, StorageError, WriteOp};
use crate::{AppState, Recording, auth, events, export, guard, ingest, live, markers, now_ns, web};

/// Largest REST request body, bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

pub fn router(state: AppState) -> Router {
    let protected = Router::new()
        .route("/api/nodes", get(nodes))
        .route("/api/nodes/{name}/preview.jpg", get(preview))
        .route("/api/markers", get(markers::get).put(markers::put))
        .route("/api/sessions", get(list_sessions).post(start_session))
        .route(
            "/api/sessions/{id}",
            get(get_session).delete(delete_session),
        )
        .route("/api/sessions/{id}/stop", post(stop_session))
        .route("/api/sessions/{id}/refuse", post(refuse_session))
        .route(
            "/api/sessions/{id}/events",
            get(events::list).post(events::post),
        )
        .route("/api/sessions/{id}/path.csv", get(path_csv))
        .route("/api/sessions/{id}/export", get(export::export))
        .route("/api/sessions/{id}/compare", get(export::compare_sessions))
        .route(
            "/api/sessions/{id}/robot-check",
            get(crate::robot_check::robot_check),
        )
        .route("/api/robots", get(crate::robot_check::robots))
        .merge(crate::calibration::routes())
        .route("/ws/ingest", get(ingest::handler))
        .route("/ws/live", get(live::handler))
        .merge(crate::tools::routes())
        .route("/api/{*rest}", axum::routing::any(no_route))
        .route("/ws/{*rest}", axum::routing::any(no_route))
        // The token check runs first (route layers added later run earlier), then the origin
        // and content-type check of writes and WebSocket upgrades.
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            guard::check_write_layer,
        ))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::require_token,
        ));
    let login = Router::new()
        .route("/api/login", post(auth::login))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            guard::check_write_layer,
        ));
    // start() checked the origins; CORS answers preflights before the token check.
    let cors = crate::cors::layer(&state.config.cors_origins)
        .ok()
        .flatten();
    let idle = crate::serve::Limits::from_config(&state.config).idle_timeout;
    let router = Router::new()
        .route("/healthz", get(healthz))
        .merge(login)
        .merge(protected)
        .fallback(web::static_file)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        // A request body that stalls is dropped like an idle connection.
        .layer(RequestBodyTimeoutLayer::new(idle))
        .layer(CompressionLayer::new());
    let router = match cors {
        Some(cors) => router.layer(cors),
        None => router,
    };
    router
        .layer(middleware::from_fn_with_state(
            state.clone(),
            guard::check_host_layer,
        ))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            guard::security_headers,
        ))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Unknown `/api` and `/ws` paths answer in JSON (after the token check, like every API route).
async fn no_route(uri: axum::http::Uri) -> ApiError {
    ApiError::not_found(format!("no API route {}", uri.path()))
}

/// `{"status": "ok"}`, or `"degraded"` while storage fails or the disk is nearly full, with
/// the details (still 200: the process is alive and serving).
async fn healthz(State(state): State<AppState>) -> Json<serde_json::Value> {
    let view = state.health.view();
    let status = if state.health.ok() { "ok" } else { "degraded" };
    let live_clients = state
        .live
        .clients
        .load(std::sync::atomic::Ordering::Relaxed);
    let mut body = serde_json::json!({"status": status, "live_clients": live_clients});
    if let (Some(map), Ok(serde_json::Value::Object(extra))) =
        (body.as_object_mut(), serde_json::to_value(view))
    {
        map.extend(extra);
    }
    Json(body)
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

async fn list_sessions(State(state): State<AppState>) -> Result<Json<Vec<Session>>, ApiError> {
    Ok(Json(state.storage.sessions().await?))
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

fn check_text(field: &str, value: &Option<String>, max: usize) -> Result<Option<String>, ApiError> {
    match value.as_deref().map(str::trim) {
        None | Some("") => Ok(None),
        Some(v) if v.chars().count() > max => Err(ApiError::bad_request(format!(
            "field `{field}` is longer than {max} characters"
        ))),
        Some(v) => Ok(Some(v.to_owned())),
    }
}

async fn start_session(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<StartBody>,
) -> Result<(StatusCode, Json<Session>), ApiError> {
    let name = check_text("name", &Some(body.name), 200)?
        .ok_or_else(|| ApiError::bad_request("field `name` must not be empty"))?;
    let new = NewSession {
        name,
        operator: check_text("operator", &body.operator, 200)?,
        part: check_text("part", &body.part, 200)?,
        notes: check_text("notes", &body.notes, 4000)?,
        calibration_json: Some(calibration_json(&state)),
        calibration_id: state.calibrations.active_id(),
    };
    let _guard = state.session_lock.lock().await;
    if let Some(rec) = *state.recording.borrow() {
        return Err(ApiError::conflict(format!(
            "session {} is recording; stop it first",
            rec.session_id
        )));
    }
    let start_ns = now_ns();
    let session = state.storage.create_session(&new, start_ns).await?;
    state.recording.send_replace(Some(Recording {
        session_id: session.id,
        start_ns,
        stop_ns: None,
    }));
    state.live.event(live::session_json(&state).await);
    tracing::info!("recording session {} {:?}", session.id, session.name);
    Ok((StatusCode::CREATED, Json(session)))
}

/// The poses in use for every known node (and the robot frame, when one is calibrated), as
/// stored with a session.
fn calibration_json(state: &AppState) -> String {
    let poses: serde_json::Map<String, serde_json::Value> = state
        .registry
        .views(now_ns(), |n| state.pose_of(n))
        .into_iter()
        .filter_map(|n| n.booth_from_camera.map(|m| (n.name, serde_json::json!(m))))
        .collect();
    let mut v = serde_json::json!({"cameras": poses});
    if let Some(robot) = state.calibrations.robot_from_booth() {
        v["robot_from_booth"] = serde_json::json!(boothcap_geometry::math::to_row_major(&robot));
    }
    v.to_string()
}

/// Stops the recording (`id` must match when given): drains fusion up to the stop time, waits for
/// storage to commit, then marks the session stopped. Returns the stopped session, if any.
pub async fn stop_recording(
    state: &AppState,
    id: Option<i64>,
) -> Result<Option<Session>, ApiError> {
    let _guard = state.session_lock.lock().await;
    let Some(rec) = *state.recording.borrow() else {
        return Ok(None);
    };
    if id.is_some_and(|id| id != rec.session_id) {
        return Ok(None);
    }
    let stop_ns = now_ns();
    state.recording.send_modify(|r| {
        if let Some(r) = r {
            r.stop_ns = Some(stop_ns);
        }
    });
    let (done, wait) = tokio::sync::oneshot::channel();
    if state
        .fusion
        .send(FusionInput::Drain {
            until_ns: stop_ns,
            done,
        })
        .await
        .is_ok()
    {
        let _ = tokio::time::timeout(Duration::from_secs(2), wait).await;
    }
    let (done, wait) = tokio::sync::oneshot::channel();
    if state.writer.send(WriteOp::Flush(done)).await.is_ok() {
        let _ = tokio::time::timeout(Duration::from_secs(10), wait).await;
    }
    state.storage.stop_session(rec.session_id, stop_ns).await?;
    state.recording.send_replace(None);
    match finalise(state, rec.session_id).await {
        Ok(n) => tracing::info!("session {}: {n} smoothed samples", rec.session_id),
        Err(e) => tracing::error!(
            "session {}: smoothing, events or statistics failed (live samples kept): {e}",
            rec.session_id
        ),
    }
    state.live.event(live::session_json(state).await);
    tracing::info!("stopped session {}", rec.session_id);
    Ok(state.storage.session(rec.session_id).await?)
}

async fn stop_session(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Session>, ApiError> {
    if let Some(session) = stop_recording(&state, Some(id)).await? {
        return Ok(Json(session));
    }
    match state.storage.session(id).await? {
        None => Err(ApiError::not_found(format!("no session {id}"))),
        // Stopping a stopped session is idempotent.
        Some(s) => Ok(Json(s)),
    }
}

/// Makes a stopped session's derived data final: the smoothed path (every sample uses the
/// observations after it too), spray events from the trigger marker, and the statistics of the
/// new path. Returns the number of smoothed samples (0 when the live ones were kept).
pub async fn finalise(state: &AppState, id: i64) -> Result<usize, StorageError> {
    let samples = crate::pipeline::refuse(state, id).await?;
    if samples == 0 {
        // The live samples stay: packed into blocks for fast exports, as smoothed ones are
        // (without them exports read the rows: slower, the same bytes).
        if let Err(e) = state.storage.pack_samples(id).await {
            tracing::warn!("session {id}: packing its samples failed ({e}); exports read rows");
        }
    }
    events::derive_trigger_events(&state.storage, id).await?;
    if let Some(session) = state.storage.session(id).await? {
        // Computed again and overwritten, so no read racing the re-fuse leaves stale figures.
        let stats = state.storage.compute_stats(id, session.duration_s).await?;
        state.storage.store_stats(id, &stats, true).await?;
    }
    Ok(samples)
}

/// Body of `POST /api/sessions/{id}/refuse` (optional).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RefuseBody {
    /// Fuse with this calibration's poses (and robot frame) instead of the session's own; the
    /// session then records this calibration.
    calibration_id: Option<i64>,
}

/// `POST /api/sessions/{id}/refuse`: fuses a stopped session again from its raw observations
/// (with the smoother), with the poses it was recorded with or, given `{"calibration_id": N}`,
/// with another calibration's.
async fn refuse_session(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    body: axum::body::Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let session = session_or_404(&state, id).await?;
    if session.status == "recording" {
        return Err(ApiError::conflict(format!(
            "session {id} is recording; stop it first"
        )));
    }
    let body: Option<RefuseBody> = if body.iter().all(u8::is_ascii_whitespace) {
        None
    } else {
        Some(serde_json::from_slice(&body).map_err(|e| {
            ApiError::bad_request(format!(
                "body: {e} (expected nothing or {{\"calibration_id\": N}})"
            ))
        })?)
    };
    let mut calibration_id = session.calibration_id;
    if let Some(cid) = body.and_then(|b| b.calibration_id) {
        let row =
            state.storage.calibration(cid).await?.ok_or_else(|| {
                ApiError::not_found(format!("calibration_id: no calibration {cid}"))
            })?;
        state
            .storage
            .set_session_calibration(id, cid, &row.body)
            .await?;
        calibration_id = Some(cid);
    }
    let samples = finalise(&state, id).await?;
    Ok(Json(serde_json::json!({
        "id": id,
        "samples": samples,
        "calibration_id": calibration_id,
    })))
}

async fn get_session(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Session>, ApiError> {
    session_or_404(&state, id).await.map(Json)
}

/// The session `id`, or a 404 naming it.
pub async fn session_or_404(state: &AppState, id: i64) -> Result<Session, ApiError> {
    state
        .storage
        .session(id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no session {id}")))
}

async fn delete_session(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<StatusCode, ApiError> {
    let session = session_or_404(&state, id).await?;
    if session.status == "recording" {
        return Err(ApiError::conflict(format!(
            "session {id} is recording; stop it first"
        )));
    }
    state.storage.delete_session(id).await?;
    Ok(StatusCode::NO_CONTENT)
}

async fn path_csv(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Response, ApiError> {
    let session = session_or_404(&state, id).await?;
    let (samples, _) = crate::export::session_path(&state.storage, id).await?;
    let mut out = Vec::with_capacity(64 + samples.len() * 96);
    boothcap_formats::csv::write_path_csv(&mut out, session.started_at_ns, &samples)
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"session-{id}.csv\""),
            ),
        ],
        out,
    )
        .into_response())
}
