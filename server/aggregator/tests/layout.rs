//! The aggregator's layout rules (ARCHITECTURE.md, "Invariants"), checked on its sources: the
//! domain modules import no axum type, and nothing outside the HTTP layer imports it back, so
//! there is no import cycle through the router.

use std::path::{Path, PathBuf};

/// Modules that speak HTTP: the routes, the error mapping, and the server's layers and
/// listeners. `ingest.rs` and `live.rs` are the two WebSocket endpoints: their socket loops
/// read and write axum's `WebSocket` messages.
const HTTP_LAYER: &[&str] = &[
    "http/",
    "error.rs",
    "serve.rs",
    "guard.rs",
    "auth.rs",
    "cors.rs",
    "web.rs",
    "tls.rs",
    "ingest.rs",
    "live.rs",
];

/// The router's paths (as `use` would name them): only `src/http/` itself may import them, so
/// no module the router imports imports it back.
const ROUTER_PATHS: &[&str] = &["crate::http", "crate::api", "super::http"];

/// The HTTP error type's path: only the HTTP layer may import it (the domain returns its own
/// error enums, which `error.rs` maps).
const ERROR_PATH: &str = "crate::error";

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .expect("read src")
        .map(|e| e.expect("entry").path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The file's code lines (comments dropped), numbered from 1.
fn code_lines(path: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(path).expect("read source");
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim().to_owned()))
        .filter(|(_, l)| !l.starts_with("//"))
        .collect()
}

/// Every source file of the crate as (path relative to `src/`, file).
fn files() -> Vec<(String, PathBuf)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut paths = Vec::new();
    sources(&src, &mut paths);
    assert!(
        paths.len() > 20,
        "found only {} files in {}",
        paths.len(),
        src.display()
    );
    paths
        .into_iter()
        .map(|p| {
            let rel = p
                .strip_prefix(&src)
                .expect("under src")
                .to_string_lossy()
                .replace('\\', "/");
            (rel, p)
        })
        .collect()
}

fn in_http_layer(rel: &str) -> bool {
    HTTP_LAYER.iter().any(|m| {
        if m.ends_with('/') {
            rel.starts_with(m)
        } else {
            rel == *m
        }
    })
}

#[test]
fn domain_modules_import_no_axum_type() {
    let mut found = Vec::new();
    for (rel, path) in files().iter().filter(|(rel, _)| !in_http_layer(rel)) {
        for (n, line) in code_lines(path) {
            if line.contains("axum::") || line.contains("use axum") || line.contains("tower_http") {
                found.push(format!("src/{rel}:{n}: {line}"));
            }
        }
    }
    assert!(
        found.is_empty(),
        "domain modules must not use axum (move the HTTP part into src/http/):\n{}",
        found.join("\n")
    );
}

#[test]
fn nothing_imports_the_router_back_and_the_domain_not_the_http_error() {
    let mut found = Vec::new();
    for (rel, path) in files() {
        if rel.starts_with("http/") {
            continue;
        }
        for (n, line) in code_lines(&path) {
            let router = ROUTER_PATHS.iter().any(|p| line.contains(p));
            let error = !in_http_layer(&rel) && line.contains(ERROR_PATH);
            if router || error {
                found.push(format!("src/{rel}:{n}: {line}"));
            }
        }
    }
    assert!(
        found.is_empty(),
        "only src/http/ may import the router, and only the HTTP layer the HTTP error type (an \
         import cycle through the router otherwise):\n{}",
        found.join("\n")
    );
}

#[test]
fn the_checks_see_what_they_look_for() {
    // The rules above pass vacuously if the scan misses files: the HTTP layer must show up
    // importing axum, and a domain service must be among the files.
    let files = files();
    assert!(files.iter().any(|(rel, _)| rel == "sessions.rs"));
    assert!(files.iter().any(|(rel, _)| rel == "calibration/mod.rs"));
    let http_uses_axum = files
        .iter()
        .filter(|(rel, _)| rel.starts_with("http/"))
        .any(|(_, p)| code_lines(p).iter().any(|(_, l)| l.starts_with("use axum")));
    assert!(
        http_uses_axum,
        "no file under src/http/ imports axum: is the scan right?"
    );
}
