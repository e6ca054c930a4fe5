//! The session service: the recording's state, and starting, stopping, finalising, re-fusing and
//! deleting sessions. The REST routes (`crate::http::sessions`), shutdown (`crate::close`) and
//! start-up (the sessions a crash interrupted) use it alike; it returns [`SessionError`], never
//! an HTTP type.

use std::time::{Duration, Instant};

use thiserror::Error;
use tokio::sync::watch;

use crate::pipeline::FusionInput;
use crate::storage::{NewSession, Session, SessionStats, SessionStatus, StorageError, WriteOp};
use crate::{AppState, live, now_ns};

/// Why a session operation failed; `crate::error` maps each to its status.
#[derive(Debug, Error)]
pub enum SessionError {
    /// No such session (404).
    #[error("no session {0}")]
    NotFound(i64),
    /// The session (or another one, on a start) is recording (409).
    #[error("session {0} is recording; stop it first")]
    Recording(i64),
    /// A field of the new session does not check (400).
    #[error("{0}")]
    Invalid(String),
    /// The calibration to re-fuse with does not exist (404).
    #[error("calibration_id: no calibration {0}")]
    NoCalibration(i64),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// The state of a recording, as ingest and fusion see it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recording {
    pub session_id: i64,
    pub start_ns: i64,
    /// Set while a stop is draining the last samples.
    pub stop_ns: Option<i64>,
}

impl Recording {
    /// Whether a sample at `t_ns` belongs to this recording.
    pub fn covers(&self, t_ns: i64) -> bool {
        t_ns >= self.start_ns && self.stop_ns.is_none_or(|s| t_ns <= s)
    }
}

/// The sessions' live state: the running recording, the lock that serialises starts, stops
/// and calibration changes, and the sessions a crash interrupted.
#[derive(Debug)]
pub struct Sessions {
    recording: watch::Sender<Option<Recording>>,
    lock: tokio::sync::Mutex<()>,
    /// Sessions a crash interrupted, found at this start-up, each covering the time up to the
    /// start-up: marker batches captured then that nodes resend are stored into them.
    backfill: Vec<Recording>,
    /// The recording session's statistics and when they were computed: a list polled by
    /// dashboards reads them from here instead of every stored sample on each request.
    recording_stats: std::sync::Mutex<Option<(i64, Instant, SessionStats)>>,
}

/// How long a recording session's statistics are served before they are computed again.
const RECORDING_STATS_TTL: Duration = Duration::from_secs(2);

impl Sessions {
    pub fn new(backfill: Vec<Recording>) -> Self {
        Self {
            recording: watch::channel(None).0,
            lock: tokio::sync::Mutex::new(()),
            backfill,
            recording_stats: std::sync::Mutex::new(None),
        }
    }

    /// The running recording, if any.
    pub fn recording(&self) -> Option<Recording> {
        *self.recording.borrow()
    }

    /// The session a marker batch captured at `t_ns` (aggregator time) belongs to, if any: the
    /// running recording, or a session a crash interrupted before this start-up.
    pub fn session_for(&self, t_ns: i64) -> Option<Recording> {
        self.recording()
            .filter(|r| r.covers(t_ns))
            .or_else(|| self.backfill.iter().find(|r| r.covers(t_ns)).copied())
    }

    /// Holds off session starts and stops (and calibration changes) while the guard lives.
    pub async fn lock(&self) -> tokio::sync::MutexGuard<'_, ()> {
        self.lock.lock().await
    }
}

/// What a new session says of itself, as given (trimmed and checked by [`start`]).
#[derive(Clone, Debug, Default)]
pub struct StartSession {
    pub name: String,
    pub operator: Option<String>,
    pub part: Option<String>,
    pub notes: Option<String>,
}

fn check_text(
    field: &str,
    value: &Option<String>,
    max: usize,
) -> Result<Option<String>, SessionError> {
    match value.as_deref().map(str::trim) {
        None | Some("") => Ok(None),
        Some(v) if v.chars().count() > max => Err(SessionError::Invalid(format!(
            "field `{field}` is longer than {max} characters"
        ))),
        Some(v) => Ok(Some(v.to_owned())),
    }
}

/// A new session's text fields, trimmed and checked: a name is required, each field has its
/// length limit, and an empty optional field counts as missing.
pub fn check_start(body: StartSession) -> Result<StartSession, SessionError> {
    let name = check_text("name", &Some(body.name), 200)?
        .ok_or_else(|| SessionError::Invalid("field `name` must not be empty".to_owned()))?;
    Ok(StartSession {
        name,
        operator: check_text("operator", &body.operator, 200)?,
        part: check_text("part", &body.part, 200)?,
        notes: check_text("notes", &body.notes, 4000)?,
    })
}

/// Starts recording a new session with the calibration in use; refused while one records.
pub async fn start(state: &AppState, body: StartSession) -> Result<Session, SessionError> {
    let body = check_start(body)?;
    let new = NewSession {
        name: body.name,
        operator: body.operator,
        part: body.part,
        notes: body.notes,
        calibration_json: Some(calibration_json(state)),
        calibration_id: state.calibrations.active_id(),
    };
    let _guard = state.sessions.lock().await;
    if let Some(rec) = state.sessions.recording() {
        return Err(SessionError::Recording(rec.session_id));
    }
    let start_ns = now_ns();
    let session = with_stats(state, state.storage.create_session(&new, start_ns).await?).await?;
    state.sessions.recording.send_replace(Some(Recording {
        session_id: session.id,
        start_ns,
        stop_ns: None,
    }));
    state.live.event(live::session_json(state).await);
    tracing::info!("recording session {} {:?}", session.id, session.name);
    Ok(session)
}

/// The poses in use for every known node (and the robot frame, when one is calibrated), with the
/// active calibration's corrections of the nodes it places, as stored with a session.
fn calibration_json(state: &AppState) -> String {
    let poses: serde_json::Map<String, serde_json::Value> = state
        .registry
        .views(now_ns(), |n| state.pose_of(n))
        .into_iter()
        .filter_map(|n| n.booth_from_camera.map(|m| (n.name, serde_json::json!(m))))
        .collect();
    let corrections: std::collections::BTreeMap<String, _> = poses
        .keys()
        .map(|n| (n.clone(), state.correction_of(n)))
        .filter(|(_, c)| !c.is_none())
        .collect();
    let mut v = serde_json::json!({"cameras": poses});
    if !corrections.is_empty() {
        v["corrections"] = serde_json::json!(corrections);
    }
    if let Some(robot) = state.calibrations.robot_from_booth() {
        v["robot_from_booth"] = serde_json::json!(boothcap_geometry::math::to_row_major(&robot));
    }
    v.to_string()
}

/// Stops the recording (`id` must match when given): drains fusion up to the stop time, waits for
/// storage to commit, then marks the session stopped and finalises it. Returns the stopped
/// session, if any.
pub async fn stop_recording(
    state: &AppState,
    id: Option<i64>,
) -> Result<Option<Session>, SessionError> {
    let _guard = state.sessions.lock().await;
    let Some(rec) = state.sessions.recording() else {
        return Ok(None);
    };
    if id.is_some_and(|id| id != rec.session_id) {
        return Ok(None);
    }
    let stop_ns = now_ns();
    state.sessions.recording.send_modify(|r| {
        if let Some(r) = r {
            r.stop_ns = Some(stop_ns);
        }
    });
    let (done, wait) = tokio::sync::oneshot::channel();
    if state
        .fusion
        .send(FusionInput::Drain {
            until_ns: stop_ns,
            done,
        })
        .await
        .is_ok()
    {
        let _ = tokio::time::timeout(Duration::from_secs(2), wait).await;
    }
    let (done, wait) = tokio::sync::oneshot::channel();
    if state.writer.send(WriteOp::Flush(done)).await.is_ok() {
        let _ = tokio::time::timeout(Duration::from_secs(10), wait).await;
    }
    state.storage.stop_session(rec.session_id, stop_ns).await?;
    state.sessions.recording.send_replace(None);
    match finalise(state, rec.session_id).await {
        Ok(n) => tracing::info!("session {}: {n} smoothed samples", rec.session_id),
        Err(e) => tracing::error!(
            "session {}: smoothing, events or statistics failed (live samples kept): {e}",
            rec.session_id
        ),
    }
    state.live.event(live::session_json(state).await);
    tracing::info!("stopped session {}", rec.session_id);
    Ok(match state.storage.session(rec.session_id).await? {
        Some(session) => Some(with_stats(state, session).await?),
        None => None,
    })
}

/// Stops session `id` if it records; stopping a stopped session is idempotent (it is returned).
pub async fn stop(state: &AppState, id: i64) -> Result<Session, SessionError> {
    if let Some(session) = stop_recording(state, Some(id)).await? {
        return Ok(session);
    }
    get(state, id).await
}

/// Makes a stopped session's derived data final: the smoothed path (every sample uses the
/// observations after it too), spray events from the trigger marker, and the statistics of the
/// new path. Returns the number of smoothed samples (0 when the live ones were kept).
pub async fn finalise(state: &AppState, id: i64) -> Result<usize, StorageError> {
    let samples = crate::pipeline::refuse(state, id).await?;
    if samples == 0 {
        // The live samples stay: packed into blocks for fast exports, as smoothed ones are
        // (without them exports read the rows: slower, the same bytes).
        if let Err(e) = state.storage.pack_samples(id).await {
            tracing::warn!("session {id}: packing its samples failed ({e}); exports read rows");
        }
    }
    crate::events::derive_trigger_events(&state.storage, id).await?;
    if let Some(session) = state.storage.session(id).await? {
        // Computed again and overwritten, so no read racing the re-fuse leaves stale figures.
        let stats = compute_stats(state, id, session.duration_s).await?;
        state.storage.store_stats(id, &stats, true).await?;
    }
    Ok(samples)
}

/// The session `id` if it can be fused again: it exists and does not record.
pub async fn not_recording(state: &AppState, id: i64) -> Result<Session, SessionError> {
    let session = get(state, id).await?;
    if session.status == SessionStatus::Recording {
        return Err(SessionError::Recording(id));
    }
    Ok(session)
}

/// Fuses a stopped session (from [`not_recording`]) again from its raw observations (with the
/// smoother), with the poses it was recorded with or, given `calibration_id`, with that
/// calibration's (the session then records it). Returns the number of samples and the
/// calibration the session now records.
pub async fn refuse(
    state: &AppState,
    session: Session,
    calibration_id: Option<i64>,
) -> Result<(usize, Option<i64>), SessionError> {
    let id = session.id;
    let mut recorded_with = session.calibration_id;
    if let Some(cid) = calibration_id {
        let row = state
            .storage
            .calibration(cid)
            .await?
            .ok_or(SessionError::NoCalibration(cid))?;
        state
            .storage
            .set_session_calibration(id, cid, &row.body)
            .await?;
        recorded_with = Some(cid);
    }
    let samples = finalise(state, id).await?;
    Ok((samples, recorded_with))
}

/// The session `id` with its statistics.
pub async fn get(state: &AppState, id: i64) -> Result<Session, SessionError> {
    let session = state
        .storage
        .session(id)
        .await?
        .ok_or(SessionError::NotFound(id))?;
    Ok(with_stats(state, session).await?)
}

/// All sessions with their statistics, newest first.
pub async fn list(state: &AppState) -> Result<Vec<Session>, SessionError> {
    let sessions = state.storage.sessions().await?;
    let mut out = Vec::with_capacity(sessions.len());
    for session in sessions {
        out.push(with_stats(state, session).await?);
    }
    Ok(out)
}

/// The recording session with its statistics, if one records.
pub async fn recording_session(state: &AppState) -> Result<Option<Session>, StorageError> {
    match state.storage.recording_session().await? {
        Some(session) => Ok(Some(with_stats(state, session).await?)),
        None => Ok(None),
    }
}

/// The statistics of a session's stored samples over `duration_s`.
async fn compute_stats(
    state: &AppState,
    id: i64,
    duration_s: f64,
) -> Result<SessionStats, StorageError> {
    let tracks = state.storage.target_tracks(id).await?;
    Ok(crate::stats::session_stats(&tracks, duration_s))
}

/// Fills in a session's statistics: the stored ones, or computed from its samples (and stored
/// once the session no longer records, since its samples are then final).
async fn with_stats(state: &AppState, mut session: Session) -> Result<Session, StorageError> {
    if session.stats_cached {
        return Ok(session);
    }
    let cache = &state.sessions.recording_stats;
    if session.status == SessionStatus::Recording {
        let cached = cache.lock().ok().and_then(|c| {
            c.as_ref()
                .filter(|(id, at, _)| *id == session.id && at.elapsed() < RECORDING_STATS_TTL)
                .map(|(_, _, stats)| stats.clone())
        });
        session.stats = match cached {
            Some(stats) => stats,
            None => {
                let stats = compute_stats(state, session.id, session.duration_s).await?;
                if let Ok(mut c) = cache.lock() {
                    *c = Some((session.id, Instant::now(), stats.clone()));
                }
                stats
            }
        };
        return Ok(session);
    }
    session.stats = compute_stats(state, session.id, session.duration_s).await?;
    state
        .storage
        .store_stats(session.id, &session.stats, false)
        .await?;
    session.stats_cached = true;
    Ok(session)
}

/// Deletes a session that is not recording.
pub async fn delete(state: &AppState, id: i64) -> Result<(), SessionError> {
    not_recording(state, id).await?;
    state.storage.delete_session(id).await?;
    Ok(())
}
