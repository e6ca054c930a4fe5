//! Session events: spray on/off derived from the trigger marker when a session's samples become
//! final, and events posted during a recording (`POST /api/sessions/{id}/events`, routed in
//! `crate::http::sessions`); `GET` lists both.
//!
//! Trigger events appear while a session records (`crate::spray`, from the frames as they
//! arrive), and are derived again from the stored raw frames (whether any camera's frame detected
//! the marker named [`TRIGGER_MARKER`]) by `boothcap_geometry::trigger` when the recording stops
//! and whenever the session is fused again, replacing the earlier derived ones; posted events
//! stay as they are.

use boothcap_geometry::trigger::{TriggerConfig, TriggerFrame, trigger_events_from};
use serde::Deserialize;
use thiserror::Error;

use crate::sessions::{self, SessionError};
use crate::storage::{EventRow, SessionStatus, Storage, StorageError};
use crate::{AppState, now_ns};

/// Why an event could not be listed or added; `crate::error` maps each to its status.
#[derive(Debug, Error)]
pub enum EventError {
    /// The event does not check (400).
    #[error("{0}")]
    Invalid(String),
    /// The session does not record (409).
    #[error("session {id} is {status}: events are added during a recording")]
    NotRecording { id: i64, status: SessionStatus },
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
    // On the time fusion used: each frame's stamp less its camera's calibrated latency (the
    // session's corrections), as the live trigger trackers saw it.
    let cameras =
        crate::pipeline::session_cameras(storage.session_calibration(session_id).await?.as_deref());
    let frames: Vec<TriggerFrame> = storage
        .trigger_frames(session_id, TRIGGER_MARKER)
        .await?
        .into_iter()
        .map(|(node, f)| TriggerFrame {
            t_ns: cameras
                .get(&node)
                .map_or(f.t_ns, |(_, correction)| correction.time_ns(f.t_ns)),
            ..f
        })
        .collect();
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
#[derive(Debug, Deserialize, utoipa::ToSchema)]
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

/// The event's kind, trimmed and checked as a name.
pub fn check_kind(body: &EventBody) -> Result<&str, EventError> {
    let kind = body.kind.trim();
    boothcap_protocol::check_name("field `kind`", kind).map_err(|e| {
        EventError::Invalid(format!(
            "{e} (use spray_on, spray_off or another event name)"
        ))
    })?;
    Ok(kind)
}

/// The event's time (ns, aggregator clock) for a session that started at `start_ns`, checked to
/// lie between the start and `clock_ns`, the aggregator's clock now.
pub fn event_time(body: &EventBody, start_ns: i64, clock_ns: i64) -> Result<i64, EventError> {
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
            start_ns.saturating_add((t_s * 1e9).round() as i64)
        }
        (None, None) => clock_ns,
    };
    if t_ns < start_ns {
        return Err(EventError::Invalid(format!(
            "the event time is {:.3} s before the session started",
            // abs_diff: `start_ns - t_ns` overflows for a `t_ns` near `i64::MIN`.
            start_ns.abs_diff(t_ns) as f64 * 1e-9
        )));
    }
    if t_ns > clock_ns {
        return Err(EventError::Invalid(format!(
            "the event time is {:.3} s in the future",
            t_ns.abs_diff(clock_ns) as f64 * 1e-9
        )));
    }
    Ok(t_ns)
}

/// Records an event of the session that is recording; returns it as stored.
pub async fn add(state: &AppState, id: i64, body: EventBody) -> Result<EventRow, EventError> {
    let now = now_ns();
    let kind = check_kind(&body)?;
    let session = sessions::get(state, id).await?;
    if session.status != SessionStatus::Recording {
        return Err(EventError::NotRecording {
            id,
            status: session.status,
        });
    }
    let start = session.started_at_ns;
    let t_ns = event_time(&body, start, now)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    const START_NS: i64 = 1_700_000_000_000_000_000;
    const CLOCK_NS: i64 = START_NS + 600_000_000_000;

    fn check(t_ns: Option<i64>, t_s: Option<f64>, expected: Result<i64, &str>) {
        let body = EventBody {
            kind: "spray_on".to_owned(),
            t_ns,
            t_s,
        };
        let got = event_time(&body, START_NS, CLOCK_NS).map_err(|e| e.to_string());
        match (&got, expected) {
            (Ok(t), Ok(want)) => assert_eq!(*t, want),
            (Err(e), Err(want)) => assert!(e.contains(want), "{e:?} lacks {want:?}"),
            _ => panic!("t_ns {t_ns:?}, t_s {t_s:?}: got {got:?}, expected {expected:?}"),
        }
    }

    #[test]
    fn event_times_are_checked_against_the_session_and_the_clock() {
        check(None, None, Ok(CLOCK_NS));
        check(Some(START_NS + 5), None, Ok(START_NS + 5));
        check(None, Some(1.5), Ok(START_NS + 1_500_000_000));
        check(Some(START_NS), Some(0.0), Err("not both"));
        check(None, Some(-1.0), Err("field `t_s`"));
        check(None, Some(f64::NAN), Err("field `t_s`"));
        check(None, Some(1e300), Err("in the future"));
        check(Some(START_NS - 2_000_000_000), None, Err("2.000 s before"));
        check(Some(i64::MAX), None, Err("in the future"));
        // The fuzz target `rest_bodies` panics on this body (input `\x03{"kind": "spray_on",
        // "t_ns": -9000000000000000000}`) without the fix: the distance to the start overflowed.
        check(
            Some(-9_000_000_000_000_000_000),
            None,
            Err("before the session started"),
        );
        check(Some(i64::MIN), None, Err("10923372036.855 s before"));
    }
}
