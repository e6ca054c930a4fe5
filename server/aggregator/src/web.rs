//! The dashboard's static files: embedded in the binary, or served from `--web-dir` for editing.

use axum::extract::State;
use axum::http::{StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use rust_embed::Embed;

use crate::AppState;

#[derive(Embed)]
#[folder = "../../web/"]
struct Assets;

fn file_response(path: &str, bytes: Vec<u8>) -> Response {
    let mime = mime_guess::from_path(path).first_or_octet_stream();
    (
        [
            (header::CONTENT_TYPE, mime.as_ref().to_owned()),
            (header::CACHE_CONTROL, "no-cache".to_owned()),
        ],
        bytes,
    )
        .into_response()
}

pub async fn static_file(State(state): State<AppState>, uri: Uri) -> Response {
    let mut path = uri.path().trim_start_matches('/').to_owned();
    if path.is_empty() || path.ends_with('/') {
        path.push_str("index.html");
    }
    if path.split('/').any(|p| p == ".." || p.starts_with('.')) {
        return (StatusCode::NOT_FOUND, "not found").into_response();
    }
    if let Some(dir) = &state.config.web_dir {
        return match tokio::fs::read(dir.join(&path)).await {
            Ok(bytes) => file_response(&path, bytes),
            Err(_) => (StatusCode::NOT_FOUND, "not found").into_response(),
        };
    }
    match Assets::get(&path) {
        Some(file) => file_response(&path, file.data.into_owned()),
        None => (StatusCode::NOT_FOUND, "not found").into_response(),
    }
}
