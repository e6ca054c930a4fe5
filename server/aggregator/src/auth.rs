//! Token authentication for `/api` and `/ws`: a bearer header or the dashboard's login cookie,
//! compared in constant time. Without a configured token everything is open (loopback only).

use axum::extract::{Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use subtle::ConstantTimeEq;

use crate::AppState;
use crate::error::{ApiError, ApiJson};

/// Name of the dashboard's login cookie.
pub const COOKIE: &str = "boothcap_token";

fn bearer(headers: &HeaderMap) -> Option<&str> {
    headers
        .get(header::AUTHORIZATION)?
        .to_str()
        .ok()?
        .strip_prefix("Bearer ")
}

fn cookie(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v)
}

fn matches(given: &str, token: &str) -> bool {
    given.as_bytes().ct_eq(token.as_bytes()).into()
}

/// Whether a request's headers carry the token.
pub fn authorized(headers: &HeaderMap, token: Option<&str>) -> bool {
    let Some(token) = token else { return true };
    bearer(headers).is_some_and(|t| matches(t, token))
        || cookie(headers).is_some_and(|t| matches(t, token))
}

pub async fn require_token(State(state): State<AppState>, req: Request, next: Next) -> Response {
    if authorized(req.headers(), state.config.token.as_deref()) {
        next.run(req).await
    } else {
        ApiError::new(
            StatusCode::UNAUTHORIZED,
            "missing or wrong token: send Authorization: Bearer <token> or log in",
        )
        .into_response()
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoginBody {
    pub token: String,
}

/// `POST /api/login`: sets an HttpOnly, SameSite cookie holding the token.
pub async fn login(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<LoginBody>,
) -> Result<Response, ApiError> {
    let Some(token) = state.config.token.as_deref() else {
        return Ok(StatusCode::NO_CONTENT.into_response());
    };
    if !matches(&body.token, token) {
        return Err(ApiError::new(StatusCode::UNAUTHORIZED, "wrong token"));
    }
    // Under TLS the browser must never send it over plain HTTP.
    let secure = if state.config.tls.is_some() {
        "; Secure"
    } else {
        ""
    };
    let cookie = format!("{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/{secure}");
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, cookie)]).into_response())
}
