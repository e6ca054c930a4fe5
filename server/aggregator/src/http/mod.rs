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
pub mod openapi;
pub mod robots;
pub mod sessions;
pub mod tools;

use axum::extract::{DefaultBodyLimit, State};
use axum::routing::get;
use axum::{Json, Router, middleware};
use serde::Serialize;
use tower_http::compression::CompressionLayer;
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::error::ApiError;
use crate::{AppState, auth, guard, ingest, live, web};

/// Largest REST request body, bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The REST routes behind the token check, each with its OpenAPI operation (`openapi`).
pub(crate) fn api_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .merge(nodes::routes())
        .merge(markers::routes())
        .merge(sessions::routes())
        .merge(exports::routes())
        .merge(meshes::routes())
        .merge(robots::routes())
        .merge(calibrations::routes())
        .merge(tools::routes())
        .merge(access::routes())
        .merge(openapi::routes())
}

/// The routes anyone may call: `/healthz` and the dashboard's login.
pub(crate) fn public_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(auth::login))
}

/// The HTTP application: REST, WebSockets, the dashboard's files, and the layers.
pub fn app(state: AppState) -> Router {
    let (api, _) = api_routes().split_for_parts();
    let protected = api
        .route("/ws/ingest", get(ingest::handler))
        .route("/ws/live", get(live::handler))
        .route("/api/{*rest}", axum::routing::any(no_route))
        .route("/ws/{*rest}", axum::routing::any(no_route))
        // Route layers added later run earlier: the token and role check first, then the
        // origin and content-type check of writes and WebSocket upgrades, then the refusal of
        // a query string the operation does not take.
        .route_layer(middleware::from_fn(openapi::check_query))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            guard::check_write_layer,
        ))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::authorize,
        ));
    let (public, _) = public_routes().split_for_parts();
    let public = public.route_layer(middleware::from_fn_with_state(
        state.clone(),
        guard::check_write_layer,
    ));
    // start() checked the origins; CORS answers preflights before the token check.
    let cors = crate::cors::layer(&state.config.cors_origins)
        .ok()
        .flatten();
    let idle = crate::serve::Limits::from_config(&state.config).idle_timeout;
    let router = Router::new()
        .merge(public)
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

/// What `/healthz` answers.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok`, or `degraded` while storage fails or the disk is nearly full.
    pub status: &'static str,
    /// `/ws/live` clients connected.
    pub live_clients: usize,
    #[serde(flatten)]
    pub view: crate::maintenance::HealthView,
}

/// `GET /healthz`: `{"status": "ok"}`, or `"degraded"` while storage fails or the disk is
/// nearly full, with the details (still 200: the process is alive and serving).
#[utoipa::path(get, path = "/healthz", tag = "meta",
    responses((status = 200, description = "Alive; ok or degraded", body = Health)))]
async fn healthz(State(state): State<AppState>) -> Json<Health> {
    Json(Health {
        status: if state.health.ok() { "ok" } else { "degraded" },
        live_clients: state
            .live
            .clients
            .load(std::sync::atomic::Ordering::Relaxed),
        view: state.health.view(),
    })
}

/// An optional JSON body: empty (or only white space) is `T::default()`, else it is decoded as
/// `T` (whose `deny_unknown_fields` refuses a field it does not name).
pub(crate) fn optional_body<T: serde::de::DeserializeOwned + Default>(
    bytes: &[u8],
) -> Result<T, ApiError> {
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(T::default());
    }
    if bytes.iter().find(|b| !b.is_ascii_whitespace()) != Some(&b'{') {
        return Err(ApiError::bad_request(
            "invalid request body: expected a JSON object",
        ));
    }
    // Decoded through serde_path_to_error (as axum's `Json` is), so an error names the field.
    let mut decoder = serde_json::Deserializer::from_slice(bytes);
    let invalid = |e: String| ApiError::bad_request(format!("invalid request body: {e}"));
    let value = serde_path_to_error::deserialize(&mut decoder).map_err(|e| {
        let path = e.path().to_string();
        invalid(if path == "." {
            e.into_inner().to_string()
        } else {
            format!("field `{path}`: {}", e.into_inner())
        })
    })?;
    decoder.end().map_err(|e| invalid(e.to_string()))?;
    Ok(value)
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
