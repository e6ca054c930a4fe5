//! `/api/whoami`, `/api/logout`, `/api/tokens` (named tokens: list, create, revoke) and
//! `/api/audit` (`crate::access`; the login itself is `auth::login`, outside the token check).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::routing::{delete, get, post};
use axum::{Extension, Json, Router};
use serde::Deserialize;

use super::query_pairs;
use crate::AppState;
use crate::access::{self, Principal, Role};
use crate::auth;
use crate::error::{ApiError, ApiJson, ApiPath};
use crate::storage::{AuditRow, TokenRow};

pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/whoami", get(auth::whoami))
        .route("/api/logout", post(auth::logout))
        .route("/api/tokens", get(list).post(create))
        .route("/api/tokens/{name}", delete(revoke))
        .route("/api/audit", get(audit))
}

async fn list(State(state): State<AppState>) -> Result<Json<Vec<TokenRow>>, ApiError> {
    Ok(Json(state.storage.tokens().await?))
}

/// Body of `POST /api/tokens`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NewToken {
    name: String,
    role: String,
    #[serde(default)]
    nodes: Vec<String>,
}

/// `POST /api/tokens {"name","role","nodes"?}`: 201 with the token and its secret, shown once.
async fn create(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<NewToken>,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    let role = Role::parse(&body.role)?;
    let (secret, row) = access::create_token(&state.storage, &body.name, role, &body.nodes).await?;
    let mut answer =
        serde_json::to_value(row).map_err(|e| ApiError::internal(format!("token answer: {e}")))?;
    if let Some(map) = answer.as_object_mut() {
        map.insert("secret".into(), secret.into());
    }
    Ok((StatusCode::CREATED, Json(answer)))
}

/// `DELETE /api/tokens/{name}`: revokes the token and ends its dashboard logins.
async fn revoke(
    State(state): State<AppState>,
    Extension(caller): Extension<Principal>,
    ApiPath(name): ApiPath<String>,
) -> Result<StatusCode, ApiError> {
    access::revoke_token(&state.storage, &name).await?;
    state.access.logins.end_all_of(&name);
    tracing::info!("token {name:?} revoked by {:?}", caller.name);
    Ok(StatusCode::NO_CONTENT)
}

/// Most audit entries one request returns.
const MAX_AUDIT_PAGE: i64 = 1000;

/// `GET /api/audit?limit=N&before=ID`: audit entries, newest first (page on with `before`, the
/// last entry's id).
async fn audit(
    State(state): State<AppState>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<Vec<AuditRow>>, ApiError> {
    let mut limit = 200;
    let mut before = None;
    for (key, value) in query_pairs(query)? {
        let number = |v: &str| {
            v.parse::<i64>().ok().filter(|n| *n > 0).ok_or_else(|| {
                ApiError::bad_request(format!("{key} must be a positive integer, got {v:?}"))
            })
        };
        match key.as_str() {
            "limit" => limit = number(&value)?.min(MAX_AUDIT_PAGE),
            "before" => before = Some(number(&value)?),
            other => {
                return Err(ApiError::bad_request(format!(
                    "unknown parameter `{other}`; expected limit, before"
                )));
            }
        }
    }
    Ok(Json(state.storage.audit_log(limit, before).await?))
}
