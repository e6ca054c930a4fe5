//! The HTTP layer: one module per REST resource, each with its `routes()`, merged here with the
//! WebSocket endpoints and wrapped in the layers, outermost first: trace, security headers,
//! `Host` check, CORS, compression, body timeout and limit; then per route the token check and
//! the write guard. Handlers parse requests, call the domain services and map their errors
//! through `crate::error`; the domain never imports this module.

pub mod access;
pub mod calibrations;
pub mod exports;
pub mod fuzzing;
pub mod markers;
pub mod meshes;
pub mod nodes;
pub mod robots;
pub mod sessions;
pub mod tools;

use axum::extract::{DefaultBodyLimit, State};
use axum::routing::{get, post};
use axum::{Json, Router, middleware};
use tower_http::compression::CompressionLayer;
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::error::ApiError;
use crate::{AppState, auth, guard, ingest, live, web};

/// Largest REST request body, bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The HTTP application: REST, WebSockets, the dashboard's files, and the layers.
pub fn app(state: AppState) -> Router {
    let protected = Router::new()
        .merge(nodes::routes())
        .merge(markers::routes())
        .merge(sessions::routes())
        .merge(exports::routes())
        .merge(meshes::routes())
        .merge(robots::routes())
        .merge(calibrations::routes())
        .merge(tools::routes())
        .merge(access::routes())
        .route("/ws/ingest", get(ingest::handler))
        .route("/ws/live", get(live::handler))
        .route("/api/{*rest}", axum::routing::any(no_route))
        .route("/ws/{*rest}", axum::routing::any(no_route))
        // The token and role check runs first (route layers added later run earlier), then the
        // origin and content-type check of writes and WebSocket upgrades.
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            guard::check_write_layer,
        ))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::authorize,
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

/// An optional JSON object body (empty means `{}`) with only the `allowed` fields.
pub(crate) fn body(
    bytes: &[u8],
    allowed: &[&str],
) -> Result<serde_json::Map<String, serde_json::Value>, ApiError> {
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(serde_json::Map::new());
    }
    let value: serde_json::Value = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::bad_request(format!("invalid request body: {e}")))?;
    let serde_json::Value::Object(map) = value else {
        return Err(ApiError::bad_request(
            "invalid request body: expected a JSON object",
        ));
    };
    if let Some(k) = map.keys().find(|k| !allowed.contains(&k.as_str())) {
        return Err(ApiError::bad_request(format!(
            "unknown field `{k}`; expected one of: {}",
            allowed.join(", ")
        )));
    }
    Ok(map)
}

/// An optional string field (`null` counts as missing).
pub(crate) fn text_field(
    map: &serde_json::Map<String, serde_json::Value>,
    name: &str,
) -> Result<Option<String>, ApiError> {
    match map.get(name) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(serde_json::Value::String(s)) => Ok(Some(s.clone())),
        Some(other) => Err(ApiError::bad_request(format!(
            "field `{name}` must be a string, got {other}"
        ))),
    }
}

/// A query as its `(name, value)` pairs, a malformed one refused as `{"error": ...}`.
pub(crate) fn query_pairs(
    query: Result<
        axum::extract::Query<Vec<(String, String)>>,
        axum::extract::rejection::QueryRejection,
    >,
) -> Result<Vec<(String, String)>, ApiError> {
    query
        .map(|axum::extract::Query(q)| q)
        .map_err(|e| ApiError::bad_request(format!("invalid query: {}", e.body_text())))
}
