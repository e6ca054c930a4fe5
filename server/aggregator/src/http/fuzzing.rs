//! Entry points for the fuzz targets in `fuzz/` (not an API for anything else): a REST body
//! decoded and checked as its route does before it touches any state, and a node's hello
//! checked as `/ws/ingest` does. No server, no storage, no clock.
//!
//! Each route's handler calls the same function this module calls, so the targets fuzz the
//! code that runs, not a copy of it.

use serde::de::DeserializeOwned;

use super::{calibrations, sessions, tools};
use crate::error::ApiError;

/// The routes [`check_body`] knows, as `"METHOD /path"`.
pub const ROUTES: &[&str] = &[
    "POST /api/login",
    "POST /api/sessions",
    "POST /api/sessions/{id}/refuse",
    "POST /api/sessions/{id}/events",
    "PUT /api/markers",
    "PUT /api/tools/{name}",
    "POST /api/tools/{name}/define",
    "POST /api/calibrations/wand/start",
    "POST /api/calibrations/robot/points",
    "POST /api/calibrations/robot/solve",
    "POST /api/calibrations/floor",
    "POST /api/calibrations/{id}/refine",
];

/// What the `ApiJson` extractor does with a body (axum's `Json`: serde_json over the bytes).
fn json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    serde_json::from_slice(bytes)
        .map_err(|e| ApiError::bad_request(format!("invalid request body: {e}")))
}

/// Decodes and checks `bytes` as the body of `route` (one of [`ROUTES`]), as far as the route
/// goes without state: for an event, the time is checked against a session that started at
/// 1.7·10¹⁸ ns and a clock 10 minutes later; a tool is named `gun`.
pub fn check_body(route: &str, bytes: &[u8]) -> Result<(), ApiError> {
    match route {
        "POST /api/login" => json::<crate::auth::LoginBody>(bytes).map(drop),
        "POST /api/sessions" => {
            let body: sessions::StartBody = json(bytes)?;
            crate::sessions::check_start(body.into())?;
            Ok(())
        }
        "POST /api/sessions/{id}/refuse" => sessions::refuse_calibration(bytes).map(drop),
        "POST /api/sessions/{id}/events" => {
            let body: crate::events::EventBody = json(bytes)?;
            crate::events::check_kind(&body)?;
            let start_ns = 1_700_000_000_000_000_000;
            crate::events::event_time(&body, start_ns, start_ns + 600_000_000_000)?;
            Ok(())
        }
        "PUT /api/markers" => {
            let body: serde_json::Value = json(bytes)?;
            crate::markers::parse_specs(&body)?;
            Ok(())
        }
        "PUT /api/tools/{name}" => tools::put_definition("gun".to_owned(), json(bytes)?).map(drop),
        "POST /api/tools/{name}/define" => tools::define_request("gun", &json(bytes)?).map(drop),
        "POST /api/calibrations/wand/start" => calibrations::wand_start_body(bytes).map(drop),
        "POST /api/calibrations/robot/points" => calibrations::robot_point_body(bytes).map(drop),
        "POST /api/calibrations/robot/solve" => calibrations::solve_force(bytes).map(drop),
        "POST /api/calibrations/floor" => calibrations::floor_request(bytes).map(drop),
        "POST /api/calibrations/{id}/refine" => calibrations::refine_body(bytes).map(drop),
        other => Err(ApiError::internal(format!(
            "no body check for route {other:?}"
        ))),
    }
}

/// Parses and checks a node's hello as `/ws/ingest` does; the error is the close reason.
pub fn check_hello(text: &str) -> Result<(), String> {
    crate::ingest::parse_hello(text)
        .map(drop)
        .map_err(|close| close.reason)
}
