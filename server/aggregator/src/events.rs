//! Session events: spray on/off derived from the trigger marker when a session's samples become
//! final, and events posted during a recording (`POST /api/sessions/{id}/events`, routed in
//! `crate::http::sessions`); `GET` lists both.
//!
//! Trigger events appear while a session records (`crate::spray`, from the frames as they
//! arrive), and are derived again from the stored raw frames (whether any camera's frame detected
//! the marker named [`TRIGGER_MARKER`]) by `boothcap_geometry::trigger` when the recording stops
//! and whenever the session is fused again, replacing the earlier derived ones; posted events
//! stay as they are.

use boothcap_geometry::trigger::{TriggerConfig, trigger_events_from};
use serde::Deserialize;
use thiserror::Error;

use crate::sessions::{self, SessionError};
use crate::storage::{EventRow, Storage, StorageError};
use crate::{AppState, now_ns};

/// Why an event could not be listed or added; `crate::error` maps each to its status.
#[derive(Debug, Error)]
pub enum EventError {
    /// The event does not check (400).
    #[error("{0}")]
    Invalid(String),
    /// The session does not record (409).
    #[error("session {id} is {status}: events are added during a recording")]
    NotRecording { id: i64, status: String },
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// The marker whose light means "spraying" (the simulator's green LED on the gun).
pub const TRIGGER_MARKER: &str = "trigger";

/// Derives a session's spray events from its trigger-marker frames and stores them in place of
/// the derived ones before (the live ones of [`crate::spray`] too); returns how many there are.
/// Bins count from the session's start, as the live tracker's do, so the two agree on the same
/// frames; frames that came too late for the live tracker refine its events here.
pub async fn derive_trigger_events(
    storage: &Storage,
    session_id: i64,
) -> Result<usize, StorageError> {
    let Some(session) = storage.session(session_id).await? else {
        return Ok(0);
    };
    let frames = storage.trigger_frames(session_id, TRIGGER_MARKER).await?;
    let events = trigger_events_from(&frames, session.started_at_ns, &TriggerConfig::default());
    let rows: Vec<(i64, &str)> = events
        .iter()
        .map(|&(t_ns, on)| (t_ns, if on { "spray_on" } else { "spray_off" }))
        .collect();
    storage.replace_trigger_events(session_id, &rows).await?;
    Ok(rows.len())
}

/// Body of `POST /api/sessions/{id}/events`: `t_ns` is aggregator time (ns since the epoch),
/// `t_s` seconds from the session start; neither means now.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventBody {
    pub kind: String,
    pub t_ns: Option<i64>,
    pub t_s: Option<f64>,
}

/// The session's events in time order.
pub async fn list(state: &AppState, id: i64) -> Result<Vec<EventRow>, EventError> {
    let session = sessions::get(state, id).await?;
    Ok(state.storage.events(id, session.started_at_ns).await?)
}

/// Records an event of the session that is recording; returns it as stored.
pub async fn add(state: &AppState, id: i64, body: EventBody) -> Result<EventRow, EventError> {
    let now = now_ns();
    let kind = body.kind.trim();
    boothcap_protocol::check_name("field `kind`", kind).map_err(|e| {
        EventError::Invalid(format!(
            "{e} (use spray_on, spray_off or another event name)"
        ))
    })?;
    let session = sessions::get(state, id).await?;
    if session.status != "recording" {
        return Err(EventError::NotRecording {
            id,
            status: session.status,
        });
    }
    let start = session.started_at_ns;
    let t_ns = match (body.t_ns, body.t_s) {
        (Some(_), Some(_)) => {
            return Err(EventError::Invalid(
                "give field `t_ns` or field `t_s`, not both".to_owned(),
            ));
        }
        (Some(t), None) => t,
        (None, Some(t_s)) => {
            if !t_s.is_finite() || t_s < 0.0 {
                return Err(EventError::Invalid(format!(
                    "field `t_s`: {t_s} is not a number of seconds >= 0 from the session start"
                )));
            }
            start.saturating_add((t_s * 1e9).round() as i64)
        }
        (None, None) => now,
    };
    if t_ns < start {
        return Err(EventError::Invalid(format!(
            "the event time is {:.3} s before the session started",
            (start - t_ns) as f64 * 1e-9
        )));
    }
    if t_ns > now {
        return Err(EventError::Invalid(format!(
            "the event time is {:.3} s in the future",
            (t_ns - now) as f64 * 1e-9
        )));
    }
    let event_id = state.storage.add_event(id, t_ns, kind, "api").await?;
    tracing::info!(
        "session {id}: event {kind} at {:.3} s",
        (t_ns - start) as f64 * 1e-9
    );
    Ok(EventRow {
        id: event_id,
        t_ns,
        t_s: (t_ns - start) as f64 * 1e-9,
        kind: kind.to_owned(),
        source: "api".to_owned(),
    })
}
