//! `/api/sessions/{id}/robot-check` and `/api/robots` (`crate::robot_check`).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::routing::get;
use axum::{Json, Router};
use boothcap_robot::check::CheckReport;

use super::query_pairs;
use crate::AppState;
use crate::error::{ApiError, ApiPath};
use crate::robot_check::{RobotCheckOptions, RobotsView, check_session};

pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/sessions/{id}/robot-check", get(robot_check))
        .route("/api/robots", get(robots))
}

/// `GET /api/sessions/{id}/robot-check?robot=NAME&...`
async fn robot_check(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<CheckReport>, ApiError> {
    let pairs = query_pairs(query)?;
    let options = RobotCheckOptions::parse(pairs.iter().map(|(k, v)| (k.as_str(), v.as_str())))?;
    let report = check_session(
        &state.storage,
        &state.config.robots_dir,
        state.config.robot_cell.as_ref(),
        id,
        &options,
    )
    .await?
    .ok_or_else(|| ApiError::not_found(format!("no session {id}")))?;
    Ok(Json(report))
}

/// `GET /api/robots`: what the dashboard's robot chooser offers and the live view draws.
async fn robots(State(state): State<AppState>) -> Result<Json<RobotsView>, ApiError> {
    let view = crate::robot_check::robots(
        state.config.robots_dir.clone(),
        state.config.robot_cell.clone(),
    )
    .await?;
    Ok(Json(view))
}
