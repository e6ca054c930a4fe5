//! Request guards against other web sites and DNS rebinding: the `Host` a request names must be
//! this aggregator (loopback, its listen address or a `--public-name`); a browser's writes and
//! WebSocket upgrades must come from the dashboard's own origin or a `--cors-origin`; and every
//! write carries JSON (or the `X-Boothcap` header), so none is a "simple" cross-site request.
//!
//! Why the `Host` check stops DNS rebinding: a hostile page at `evil.example` that rebinds its
//! name to this host's address makes requests the browser treats as same-origin, but they still
//! say `Host: evil.example`, which is none of the names allowed here. When the aggregator listens
//! on an unspecified address (`0.0.0.0`, `::`), any IP-literal `Host` is accepted (a node on the
//! LAN dials `192.168.x.y:8080`); a name must be loopback's or listed with `--public-name`.

use std::net::{IpAddr, SocketAddr};

use axum::extract::{Request, State};
use axum::http::{HeaderMap, Method, StatusCode, Uri, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::AppState;
use crate::error::ApiError;

/// The header a bodiless `POST` carries to show it is not a cross-site form or beacon.
pub const CUSTOM_HEADER: &str = "x-boothcap";

/// Checks one `--public-name`: a DNS name or an IP address, without scheme or port.
pub fn parse_public_name(text: &str) -> Result<String, String> {
    let name = text.trim().trim_end_matches('.').to_ascii_lowercase();
    let why =
        |w: &str| format!("public name {text:?}: {w} (expected e.g. booth-pc or booth.example)");
    if name.is_empty() {
        return Err(why("empty"));
    }
    if name.parse::<IpAddr>().is_ok() {
        return Ok(name);
    }
    if name.len() > 253
        || !name.split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && label
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-')
        })
    {
        return Err(why(
            "a host name is dot-separated labels of letters, digits and '-', with no scheme or port",
        ));
    }
    Ok(name)
}

/// A host and port as a request names them: `host`, `host:port`, `[v6]:port`.
fn split_host(authority: &str) -> Option<(String, Option<u16>)> {
    let authority: axum::http::uri::Authority = authority.parse().ok()?;
    if authority.as_str().contains('@') {
        return None;
    }
    let host = authority
        .host()
        .trim_start_matches('[')
        .trim_end_matches(']')
        .trim_end_matches('.')
        .to_ascii_lowercase();
    Some((host, authority.port_u16()))
}

/// Whether a request naming `host` is meant for this aggregator, or why not.
pub fn check_host(
    host: &str,
    listen: Option<SocketAddr>,
    public_names: &[String],
) -> Result<(), String> {
    let Some((name, _port)) = split_host(host) else {
        return Err(format!("Host {host:?} is not a host name or address"));
    };
    let ip = name.parse::<IpAddr>().ok();
    if name == "localhost" || ip.is_some_and(|ip| ip.is_loopback()) {
        return Ok(());
    }
    if public_names.contains(&name) {
        return Ok(());
    }
    if let (Some(ip), Some(listen)) = (ip, listen)
        && (listen.ip().is_unspecified() || listen.ip() == ip)
    {
        return Ok(());
    }
    Err(format!(
        "Host {host:?} is not this aggregator: use its address, localhost, or a name given with \
         --public-name (this check stops DNS rebinding)"
    ))
}

/// The host a request is addressed to: the absolute URI's authority, else the `Host` header.
fn request_host<'a>(uri: &'a Uri, headers: &'a HeaderMap) -> Option<&'a str> {
    uri.authority()
        .map(|a| a.as_str())
        .or_else(|| headers.get(header::HOST)?.to_str().ok())
}

/// Refuses requests whose `Host` is not this aggregator's (421, JSON error).
pub async fn check_host_layer(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let verdict = match request_host(req.uri(), req.headers()) {
        None => Err(ApiError::bad_request(
            "the request names no Host: send a Host header",
        )),
        Some(host) => check_host(host, state.config.listen_addr, &state.config.public_names)
            .map_err(|why| ApiError::new(StatusCode::MISDIRECTED_REQUEST, why)),
    };
    match verdict {
        Ok(()) => next.run(req).await,
        Err(e) => {
            tracing::debug!("refused: {e}");
            e.into_response()
        }
    }
}

/// An origin as (scheme, host, port), ports filled in from the scheme.
fn origin_parts(origin: &str) -> Option<(String, String, u16)> {
    let (scheme, rest) = origin.split_once("://")?;
    let scheme = scheme.to_ascii_lowercase();
    let default = match scheme.as_str() {
        "http" => 80,
        "https" => 443,
        _ => return None,
    };
    let rest = rest.strip_suffix('/').unwrap_or(rest);
    if rest.contains('/') {
        return None;
    }
    let (host, port) = split_host(rest)?;
    Some((scheme, host, port.unwrap_or(default)))
}

/// Whether a browser's `Origin` is the dashboard's own (same scheme, host and port as the
/// request's `Host`) or one listed with `--cors-origin`.
pub fn origin_allowed(origin: &str, host: Option<&str>, tls: bool, cors: &[String]) -> bool {
    let Some(given) = origin_parts(origin) else {
        return false;
    };
    let scheme = if tls { "https" } else { "http" };
    let own = host.and_then(split_host).map(|(h, p)| {
        (
            scheme.to_owned(),
            h,
            p.unwrap_or(if tls { 443 } else { 80 }),
        )
    });
    own.as_ref() == Some(&given)
        || cors
            .iter()
            .filter_map(|c| origin_parts(c))
            .any(|c| c == given)
}

fn is_json(headers: &HeaderMap) -> Option<bool> {
    let ct = headers.get(header::CONTENT_TYPE)?;
    let essence = ct
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    Some(essence == "application/json")
}

fn is_octet_stream(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|v| v.trim().eq_ignore_ascii_case("application/octet-stream"))
}

fn has_body(headers: &HeaderMap) -> bool {
    headers.contains_key(header::TRANSFER_ENCODING)
        || headers
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.trim() != "0")
}

/// Why a request may not proceed: a foreign origin on a write or WebSocket upgrade, or a write
/// a cross-site page could send without asking (form, beacon, `text/plain` fetch).
pub fn check_write(
    method: &Method,
    headers: &HeaderMap,
    host: Option<&str>,
    tls: bool,
    cors: &[String],
) -> Result<(), ApiError> {
    let write = !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
    let upgrade = headers.contains_key(header::UPGRADE);
    if !write && !upgrade {
        return Ok(());
    }
    // Browsers always send Origin on writes and WebSocket upgrades; programs (curl, nodes,
    // REST clients) send none and are not confused deputies.
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("?");
        if !origin_allowed(origin, host, tls, cors) {
            return Err(ApiError::new(
                StatusCode::FORBIDDEN,
                format!(
                    "origin {origin:?} may not change anything here or open a WebSocket: only \
                     the dashboard's own origin and --cors-origin ones may"
                ),
            ));
        }
    }
    if !write {
        return Ok(());
    }
    match is_json(headers) {
        Some(true) => Ok(()),
        // A file upload (a session's mesh): PUT is never "simple", so a browser asks first
        // (CORS preflight) whatever the content type; handlers that read JSON refuse it.
        Some(false) if *method == Method::PUT && is_octet_stream(headers) => Ok(()),
        Some(false) => Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!(
                "a request body must be JSON: send Content-Type: application/json (got {:?})",
                headers
                    .get(header::CONTENT_TYPE)
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("?")
            ),
        )),
        None if has_body(headers) => Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "a request body must be JSON: send Content-Type: application/json",
        )),
        // PUT, PATCH and DELETE are never "simple": a browser asks (CORS preflight) first.
        None if *method != Method::POST || headers.contains_key(CUSTOM_HEADER) => Ok(()),
        None => Err(ApiError::bad_request(
            "a POST without a body must carry the header `X-Boothcap: 1` (or Content-Type: \
             application/json), so that no other web site's page can send it",
        )),
    }
}

/// Applies [`check_write`] to a request.
pub async fn check_write_layer(
    State(state): State<AppState>,
    req: Request,
    next: Next,
) -> Response {
    let verdict = check_write(
        req.method(),
        req.headers(),
        request_host(req.uri(), req.headers()),
        state.config.tls.is_some(),
        &state.config.cors_origins,
    );
    match verdict {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

/// The dashboard's Content-Security-Policy: its own scripts, styles and sockets only (no
/// inline script or style), preview JPEGs as `blob:` URLs, never inside another site's frame.
pub const CSP: &str = "default-src 'self'; img-src 'self' blob: data:; object-src 'none'; \
                       base-uri 'none'; form-action 'self'; frame-ancestors 'none'";

/// Adds the security headers to every answer: CSP, `nosniff`, no framing, no referrer, HSTS
/// under TLS, and `Cache-Control: no-store` on the API (sessions and exports stay out of
/// shared caches and the browser's disk).
pub async fn security_headers(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let api = req.uri().path().starts_with("/api");
    let mut res = next.run(req).await;
    let h = res.headers_mut();
    let set = |h: &mut HeaderMap, name: header::HeaderName, value: &'static str| {
        h.insert(name, header::HeaderValue::from_static(value));
    };
    set(h, header::CONTENT_SECURITY_POLICY, CSP);
    set(h, header::X_CONTENT_TYPE_OPTIONS, "nosniff");
    set(h, header::X_FRAME_OPTIONS, "DENY");
    set(h, header::REFERRER_POLICY, "no-referrer");
    if api {
        set(h, header::CACHE_CONTROL, "no-store");
    }
    if state.config.tls.is_some() {
        set(h, header::STRICT_TRANSPORT_SECURITY, "max-age=31536000");
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_are_checked() {
        let lan: SocketAddr = "0.0.0.0:8080".parse().expect("addr");
        let one: SocketAddr = "192.168.1.10:8080".parse().expect("addr");
        let names = vec!["booth-pc".to_owned()];
        let check = |host: &str, listen: Option<SocketAddr>, ok: bool| {
            let got = check_host(host, listen, &names);
            assert_eq!(got.is_ok(), ok, "{host} on {listen:?}: {got:?}");
        };
        check("127.0.0.1:8080", None, true);
        check("localhost", None, true);
        check("LOCALHOST:1", None, true);
        check("[::1]:8080", None, true);
        check("booth-pc:8080", None, true);
        check("Booth-PC", Some(lan), true);
        check("evil.example", None, false);
        check("evil.example:8080", Some(lan), false);
        check("192.168.1.10:8080", Some(lan), true);
        check("[fe80::1]:8080", Some(lan), true);
        check("192.168.1.10:8080", Some(one), true);
        check("192.168.1.11:8080", Some(one), false);
        check("192.168.1.10", None, false);
        check("localhost.evil.example", None, false);
        check("user@127.0.0.1", None, false);
        check("", None, false);
    }

    #[test]
    fn origins_are_compared_by_scheme_host_and_port() {
        let cors = vec!["https://cell-pc.example".to_owned()];
        let check = |origin: &str, host: Option<&str>, tls: bool, ok: bool| {
            assert_eq!(
                origin_allowed(origin, host, tls, &cors),
                ok,
                "{origin} for {host:?}"
            );
        };
        check("http://127.0.0.1:8080", Some("127.0.0.1:8080"), false, true);
        check(
            "http://127.0.0.1:8081",
            Some("127.0.0.1:8080"),
            false,
            false,
        );
        check(
            "http://localhost:8080",
            Some("127.0.0.1:8080"),
            false,
            false,
        );
        check(
            "https://127.0.0.1:8080",
            Some("127.0.0.1:8080"),
            false,
            false,
        );
        check("https://localhost:8443", Some("localhost:8443"), true, true);
        check("http://booth:80", Some("booth"), false, true);
        check(
            "https://cell-pc.example:443",
            Some("127.0.0.1:1"),
            false,
            true,
        );
        check("null", Some("127.0.0.1:8080"), false, false);
        check("http://127.0.0.1:8080", None, false, false);
    }

    #[test]
    fn writes_need_json_or_the_custom_header() {
        let check = |method: Method, headers: &[(&str, &str)], want: Option<u16>| {
            let mut map = HeaderMap::new();
            for (k, v) in headers {
                map.insert(
                    axum::http::HeaderName::from_bytes(k.as_bytes()).expect("name"),
                    v.parse().expect("value"),
                );
            }
            let got = check_write(&method, &map, Some("127.0.0.1:8080"), false, &[]);
            assert_eq!(
                got.as_ref().err().map(|e| e.status.as_u16()),
                want,
                "{method} {headers:?}: {got:?}"
            );
        };
        check(Method::GET, &[], None);
        check(Method::GET, &[("origin", "http://evil.example")], None);
        check(
            Method::GET,
            &[("upgrade", "websocket"), ("origin", "http://evil.example")],
            Some(403),
        );
        check(
            Method::GET,
            &[
                ("upgrade", "websocket"),
                ("origin", "http://127.0.0.1:8080"),
            ],
            None,
        );
        check(Method::GET, &[("upgrade", "websocket")], None);
        let json = ("content-type", "application/json; charset=utf-8");
        check(Method::POST, &[json, ("content-length", "2")], None);
        check(
            Method::POST,
            &[json, ("origin", "http://127.0.0.1:9999")],
            Some(403),
        );
        check(
            Method::POST,
            &[("content-type", "text/plain"), ("content-length", "2")],
            Some(415),
        );
        check(
            Method::POST,
            &[("content-type", "application/x-www-form-urlencoded")],
            Some(415),
        );
        check(Method::POST, &[("content-length", "5")], Some(415));
        check(Method::POST, &[], Some(400));
        check(Method::POST, &[("content-length", "0")], Some(400));
        check(Method::POST, &[("x-boothcap", "1")], None);
        check(Method::DELETE, &[], None);
        check(Method::PUT, &[("content-length", "3")], Some(415));
        // A file upload by PUT (always preflighted by a browser); never by POST.
        let octet = ("content-type", "application/octet-stream");
        check(Method::PUT, &[octet, ("content-length", "3")], None);
        check(Method::POST, &[octet, ("content-length", "3")], Some(415));
    }

    #[test]
    fn public_names_are_checked() {
        assert_eq!(parse_public_name("Booth-PC.").as_deref(), Ok("booth-pc"));
        assert!(parse_public_name("10.0.0.5").is_ok());
        assert!(parse_public_name("booth:8080").is_err());
        assert!(parse_public_name("http://booth").is_err());
        assert!(parse_public_name("").is_err());
    }
}
