//! Authentication, authorization and the audit trail of `/api` and `/ws`: a bearer token (the
//! configured `--token`, admin, or a named one) or the dashboard's login cookie (a session id)
//! names a principal; its role must have what the route needs (`access::ROUTES`); failed
//! logins are counted per address and, past the limit, refused for a while; every write is
//! written to the audit log with who asked and how it ended. With no token configured and no
//! named token live, everyone is the anonymous admin (loopback only).

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Instant;

use axum::extract::{ConnectInfo, MatchedPath, Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::Deserialize;

use crate::AppState;
use crate::access::{self, Principal};
use crate::error::{ApiError, ApiJson};

/// Name of the dashboard's login cookie (a session id, never a token).
pub const COOKIE: &str = "boothcap_session";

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

/// The address a request came from (unspecified for in-process requests).
fn peer_of(req: &Request) -> IpAddr {
    req.extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip())
        .unwrap_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED))
}

fn is_write(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

fn unauthorized() -> ApiError {
    ApiError::new(
        StatusCode::UNAUTHORIZED,
        "missing or wrong token: send Authorization: Bearer <token> or log in",
    )
}

fn too_many(peer: IpAddr, wait: std::time::Duration) -> Response {
    let secs = wait.as_secs().max(1);
    let mut res = ApiError::new(
        StatusCode::TOO_MANY_REQUESTS,
        format!(
            "too many failed logins from {peer}: wait {secs} s (at most {} wrong tokens per {} s)",
            access::MAX_FAILURES,
            access::FAILURE_WINDOW.as_secs()
        ),
    )
    .into_response();
    if let Ok(v) = secs.to_string().parse() {
        res.headers_mut().insert(header::RETRY_AFTER, v);
    }
    res
}

/// Why a request's credentials name nobody.
enum Refused {
    /// None given, or a login that ended: not counted against the address.
    Missing,
    /// A wrong token: counted.
    Wrong,
}

async fn who(
    state: &AppState,
    headers: &HeaderMap,
) -> Result<Result<Principal, Refused>, ApiError> {
    let configured = state.config.token.as_deref();
    if !access::required(&state.storage, configured).await? {
        return Ok(Ok(Principal::anonymous()));
    }
    if let Some(secret) = bearer(headers) {
        return Ok(access::by_secret(&state.storage, configured, secret)
            .await?
            .ok_or(Refused::Wrong));
    }
    if let Some(id) = cookie(headers) {
        let Some(principal) = state.access.logins.get(id) else {
            return Ok(Err(Refused::Missing));
        };
        return Ok(access::still_valid(&state.storage, principal)
            .await?
            .ok_or(Refused::Missing));
    }
    Ok(Err(Refused::Missing))
}

/// Writes one audit entry; a failure to write is logged, never the request's.
async fn audit(
    state: &AppState,
    actor: &Principal,
    action: &str,
    status: StatusCode,
    peer: IpAddr,
) {
    if let Err(e) = state
        .storage
        .audit(
            crate::now_ns(),
            &actor.name,
            actor.role.as_str(),
            action,
            status.as_u16(),
            &peer.to_string(),
        )
        .await
    {
        tracing::error!("writing the audit log ({action} by {}): {e}", actor.name);
    }
}

/// Who a refused request was, for the audit log.
fn nobody() -> Principal {
    Principal {
        name: "?".into(),
        role: access::Role::Viewer,
        nodes: None,
    }
}

/// The route layer: authenticates, checks the role against `access::ROUTES`, hands the
/// principal to the handler (`Extension<Principal>`) and audits writes.
pub async fn authorize(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let peer = peer_of(&req);
    let method = req.method().clone();
    let template = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_else(|| req.uri().path().to_owned());
    let action = format!("{method} {}", req.uri().path());
    if let Some(wait) = state.access.failures.blocked(peer, Instant::now()) {
        return too_many(peer, wait);
    }
    let principal = match who(&state, req.headers()).await {
        Err(e) => return e.into_response(),
        Ok(Ok(p)) => p,
        Ok(Err(why)) => {
            if matches!(why, Refused::Wrong) {
                let n = state.access.failures.failed(peer, Instant::now());
                tracing::warn!("wrong token from {peer} ({action}); {n} in the last minute");
            }
            if is_write(&method) {
                audit(&state, &nobody(), &action, StatusCode::UNAUTHORIZED, peer).await;
            }
            return unauthorized().into_response();
        }
    };
    let need = access::need(method.as_str(), &template);
    if !principal.role.allows(need) {
        if is_write(&method) {
            audit(&state, &principal, &action, StatusCode::FORBIDDEN, peer).await;
        }
        return ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "token {:?} ({}) may not {method} {template}: that needs the {} role",
                principal.name,
                principal.role.as_str(),
                need.least_role()
            ),
        )
        .into_response();
    }
    req.extensions_mut().insert(principal.clone());
    let res = next.run(req).await;
    if is_write(&method) {
        audit(&state, &principal, &action, res.status(), peer).await;
    }
    res
}

/// Body of `POST /api/login`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LoginBody {
    /// A token (the `--token`, or a named token's secret).
    pub token: String,
}

fn set_cookie(state: &AppState, value: &str, max_age_s: u64) -> String {
    // Under TLS the browser must never send it over plain HTTP.
    let secure = if state.config.tls.is_some() {
        "; Secure"
    } else {
        ""
    };
    format!("{COOKIE}={value}; HttpOnly; SameSite=Strict; Path=/; Max-Age={max_age_s}{secure}")
}

/// `POST /api/login {"token"}`: starts a dashboard login and sets its session id as an
/// HttpOnly, SameSite cookie. Wrong tokens count against the address (then 429).
/// `POST /api/login {"token"}`: the dashboard's login; sets the session cookie (HttpOnly,
/// SameSite=Strict). Repeated failures from one address are slowed down.
#[utoipa::path(post, path = "/api/login", tag = "access", request_body = LoginBody,
    responses((status = 204, description = "Logged in (the cookie is set), or no token is needed"),
        (status = 401, description = "Not a valid token", body = crate::error::ErrorBody),
        (status = 429, description = "Too many failures from this address; wait", body = crate::error::ErrorBody)))]
pub async fn login(
    State(state): State<AppState>,
    connect: Option<Extension<ConnectInfo<SocketAddr>>>,
    ApiJson(body): ApiJson<LoginBody>,
) -> Result<Response, ApiError> {
    let peer = connect
        .map(|c| c.0.0.ip())
        .unwrap_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED));
    let configured = state.config.token.as_deref();
    if !access::required(&state.storage, configured).await? {
        return Ok(StatusCode::NO_CONTENT.into_response());
    }
    if let Some(wait) = state.access.failures.blocked(peer, Instant::now()) {
        return Ok(too_many(peer, wait));
    }
    let Some(principal) = access::by_secret(&state.storage, configured, &body.token).await? else {
        let n = state.access.failures.failed(peer, Instant::now());
        tracing::warn!("failed login from {peer}; {n} in the last minute");
        audit(
            &state,
            &nobody(),
            "POST /api/login",
            StatusCode::UNAUTHORIZED,
            peer,
        )
        .await;
        return Err(ApiError::new(StatusCode::UNAUTHORIZED, "wrong token"));
    };
    if principal.role == access::Role::Node {
        audit(
            &state,
            &principal,
            "POST /api/login",
            StatusCode::FORBIDDEN,
            peer,
        )
        .await;
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "token {:?} is a node token: it streams, it does not sign in",
                principal.name
            ),
        ));
    }
    audit(
        &state,
        &principal,
        "POST /api/login",
        StatusCode::NO_CONTENT,
        peer,
    )
    .await;
    let id = state.access.logins.start(principal);
    let cookie = set_cookie(&state, &id, access::LOGIN_TTL.as_secs());
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, cookie)]).into_response())
}

/// `POST /api/logout`: ends this dashboard login and clears its cookie.
#[utoipa::path(post, path = "/api/logout", tag = "access",
    responses((status = 204, description = "Logged out (the cookie is cleared)")))]
pub async fn logout(State(state): State<AppState>, headers: HeaderMap) -> Response {
    if let Some(id) = cookie(&headers) {
        state.access.logins.end(id);
    }
    let cookie = set_cookie(&state, "", 0);
    (StatusCode::NO_CONTENT, [(header::SET_COOKIE, cookie)]).into_response()
}

/// What `GET /api/whoami` answers.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct WhoAmI {
    #[serde(flatten)]
    pub principal: Principal,
    /// Whether the aggregator asks for tokens at all.
    pub tokens_required: bool,
}

/// `GET /api/whoami`: the caller's token name, role and node names, and whether tokens are
/// required at all.
#[utoipa::path(get, path = "/api/whoami", tag = "access",
    responses((status = 200, description = "Who is asking", body = WhoAmI)))]
pub async fn whoami(
    State(state): State<AppState>,
    Extension(principal): Extension<Principal>,
) -> Result<Json<WhoAmI>, ApiError> {
    let tokens_required = access::required(&state.storage, state.config.token.as_deref()).await?;
    Ok(Json(WhoAmI {
        principal,
        tokens_required,
    }))
}
