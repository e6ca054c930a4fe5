//! `/api/whoami`, `/api/logout`, `/api/tokens` (named tokens: list, create, revoke) and
//! `/api/audit` (`crate::access`; the login itself is `auth::login`, outside the token check).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::query_pairs;
use crate::AppState;
use crate::access::{self, Principal, Role};
use crate::auth;
use crate::error::{ApiError, ApiJson, ApiPath};
use crate::storage::{AuditRow, TokenRow};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(auth::whoami))
        .routes(routes!(auth::logout))
        .routes(routes!(list, create))
        .routes(routes!(revoke))
        .routes(routes!(audit))
}

/// `GET /api/tokens`: the named tokens (never their secrets).
#[utoipa::path(get, path = "/api/tokens", tag = "access",
    responses((status = 200, description = "The tokens", body = [TokenRow])))]
async fn list(State(state): State<AppState>) -> Result<Json<Vec<TokenRow>>, ApiError> {
    Ok(Json(state.storage.tokens().await?))
}

/// Body of `POST /api/tokens`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
struct NewToken {
    name: String,
    /// `viewer`, `operator`, `admin` or `node`.
    role: String,
    /// For a `node` token: the node names it may stream as.
    #[serde(default)]
    nodes: Vec<String>,
}

/// What `POST /api/tokens` answers: the token and its secret (shown this once).
#[derive(Debug, Serialize, utoipa::ToSchema)]
struct CreatedToken {
    #[serde(flatten)]
    token: TokenRow,
    secret: String,
}

/// `POST /api/tokens {"name","role","nodes"?}`: 201 with the token and its secret, shown once.
#[utoipa::path(post, path = "/api/tokens", tag = "access", request_body = NewToken,
    responses((status = 201, description = "The token and its secret", body = CreatedToken),
        (status = 409, description = "A token of that name exists", body = super::openapi::ErrorBody)))]
async fn create(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<NewToken>,
) -> Result<(StatusCode, Json<CreatedToken>), ApiError> {
    let role = Role::parse(&body.role)?;
    let (secret, token) =
        access::create_token(&state.storage, &body.name, role, &body.nodes).await?;
    Ok((StatusCode::CREATED, Json(CreatedToken { token, secret })))
}

/// `DELETE /api/tokens/{name}`: revokes the token and ends its dashboard logins.
#[utoipa::path(delete, path = "/api/tokens/{name}", tag = "access",
    params(("name" = String, Path, description = "Token name")),
    responses((status = 204, description = "Revoked")))]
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
#[utoipa::path(get, path = "/api/audit", tag = "access",
    params(("limit" = Option<i64>, Query, description = "At most this many entries (default 200, at most 1000)"),
        ("before" = Option<i64>, Query, description = "Only entries with an id below this one")),
    responses((status = 200, description = "Audit entries, newest first", body = [AuditRow])))]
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
