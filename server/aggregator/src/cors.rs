//! CORS, closed by default: without `--cors-origin` the aggregator sends no CORS headers, so
//! browsers keep other sites' pages from reading the API; with it, exactly the listed origins
//! may call the API with the methods and headers it uses.

use axum::http::{HeaderValue, Method, Uri, header};
use tower_http::cors::{AllowOrigin, CorsLayer};

/// Checks one `--cors-origin` value: `http://` or `https://`, a host, an optional port, and
/// nothing else (a browser's `Origin` header has no path, so one with a path would never match).
pub fn parse_origin(text: &str) -> Result<HeaderValue, String> {
    let why = |w: &str| format!("CORS origin {text:?}: {w} (expected e.g. https://host:8443)");
    let uri: Uri = text.parse().map_err(|e| why(&format!("not a URL: {e}")))?;
    match uri.scheme_str() {
        Some("http" | "https") => {}
        _ => return Err(why("the scheme must be http or https")),
    }
    let Some(authority) = uri.authority() else {
        return Err(why("no host"));
    };
    if authority.host().is_empty() || authority.as_str().contains('@') {
        return Err(why("the host must be a plain host name or address"));
    }
    // `Uri` reports a path of "/" both for "http://h" and "http://h/".
    if !uri.path().is_empty() && (uri.path() != "/" || text.ends_with('/')) || uri.query().is_some()
    {
        return Err(why("an origin has no path, query or trailing slash"));
    }
    HeaderValue::from_str(text).map_err(|e| why(&e.to_string()))
}

/// The CORS layer for `origins`, or `None` when none is listed (CORS closed).
pub fn layer(origins: &[String]) -> Result<Option<CorsLayer>, String> {
    if origins.is_empty() {
        return Ok(None);
    }
    let origins = origins
        .iter()
        .map(|o| parse_origin(o))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Some(
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST, Method::PUT, Method::DELETE])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE]),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origins_are_checked() {
        let check = |text: &str, ok: bool| {
            assert_eq!(
                parse_origin(text).is_ok(),
                ok,
                "{text}: {:?}",
                parse_origin(text)
            );
        };
        check("https://booth.example:8443", true);
        check("http://localhost:3000", true);
        check("http://10.0.0.5", true);
        check("http://localhost:3000/", false);
        check("https://booth.example/app", false);
        check("ftp://booth.example", false);
        check("booth.example", false);
        check("*", false);
        check("http://user@host", false);
        check("http://host?x=1", false);
    }
}
