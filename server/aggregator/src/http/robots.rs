//! `/api/sessions/{id}/robot-check` and `/api/robots` (`crate::robot_check`).

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use boothcap_robot::check::CheckReport;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::query_pairs;
use crate::AppState;
use crate::error::{ApiError, ApiPath};
use crate::robot_check::{RobotCheckOptions, RobotsView, check_session};

pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(robot_check))
        .routes(routes!(robots))
}

/// `GET /api/sessions/{id}/robot-check?robot=NAME&...`: whether the robot can follow the
/// session's path (reach, joint limits, singularities, speed), sample by sample. The query
/// options are `crate::robot_check::OPTIONS` (see the parameters).
#[utoipa::path(get, path = "/api/sessions/{id}/robot-check", tag = "robots",
    params(("id" = i64, Path, description = "Session id")),
    responses((status = 200, description = "The check, per sample and in sum", content_type = "application/json", body = Object)))]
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
#[utoipa::path(get, path = "/api/robots", tag = "robots",
    responses((status = 200, description = "The robot models and the cell", body = RobotsView)))]
async fn robots(State(state): State<AppState>) -> Result<Json<RobotsView>, ApiError> {
    let view = crate::robot_check::robots(
        state.config.robots_dir.clone(),
        state.config.robot_cell.clone(),
    )
    .await?;
    Ok(Json(view))
}
