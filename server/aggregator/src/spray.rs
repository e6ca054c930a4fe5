//! Live spray state and live trigger events: every camera frame (whether it saw the trigger
//! marker) goes through `boothcap_geometry::trigger::TriggerTracker`s as it arrives, so
//! `/ws/live` says when the gun starts and stops spraying and a running session's
//! `GET /events` lists `spray_on`/`spray_off` within about half a second.
//!
//! Two trackers: one over every frame (the state `/ws/live` reports, recording or not) and one
//! per recording whose bins count from the session's start, as the final derivation at the stop
//! (`events::derive_trigger_events`) counts them, so both find the same events from the same
//! frames; the final one replaces the live ones and adds what frames that came too late for a
//! live bin change. Pure: times come in as arguments.

use boothcap_geometry::trigger::{TriggerConfig, TriggerFrame, TriggerTracker};

use crate::Recording;

/// How far behind the newest frame a time bin is closed, ns: the other cameras' frames of the
/// same moment (and network jitter) come within this.
pub const LATENESS_NS: i64 = 250_000_000;

/// The event kind of a transition.
pub fn kind(on: bool) -> &'static str {
    if on { "spray_on" } else { "spray_off" }
}

/// What one frame changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SprayOutput {
    /// Transitions of the live state `(t_ns, on)`, for `/ws/live`.
    pub changes: Vec<(i64, bool)>,
    /// Transitions of the running recording `(session_id, t_ns, on)`, to store as its events.
    pub events: Vec<(i64, i64, bool)>,
}

/// The trackers of the fusion task.
#[derive(Debug)]
pub struct LiveSpray {
    config: TriggerConfig,
    all: TriggerTracker,
    newest_ns: i64,
    /// The last transition of the live state.
    last: Option<(i64, bool)>,
    /// The running recording's id and tracker; none while nothing records or a stop drains.
    session: Option<(i64, TriggerTracker)>,
}

impl Default for LiveSpray {
    fn default() -> Self {
        Self::new(TriggerConfig::default())
    }
}

impl LiveSpray {
    pub fn new(config: TriggerConfig) -> Self {
        Self {
            config,
            all: TriggerTracker::new(config),
            newest_ns: i64::MIN,
            last: None,
            session: None,
        }
    }

    /// The live state and the time of its last change (`None` before any).
    pub fn state(&self) -> (bool, Option<i64>) {
        (self.all.is_on(), self.last.map(|(t, _)| t))
    }

    /// Takes one camera frame (aggregator time) and whether it saw the trigger marker, with the
    /// recording as it is now.
    pub fn frame(&mut self, recording: Option<Recording>, t_ns: i64, seen: bool) -> SprayOutput {
        let frame = TriggerFrame { t_ns, seen };
        self.newest_ns = self.newest_ns.max(t_ns);
        let until_ns = self.newest_ns.saturating_sub(LATENESS_NS);
        self.all.push(frame);
        let changes = self.all.advance(until_ns);
        if let Some(&last) = changes.last() {
            self.last = Some(last);
        }
        // A stopping recording's events come from the final derivation alone.
        let recording = recording.filter(|r| r.stop_ns.is_none());
        let mut events = Vec::new();
        match recording {
            None => self.session = None,
            Some(rec) => {
                let tracker = match &mut self.session {
                    Some((id, tracker)) if *id == rec.session_id => tracker,
                    other => {
                        let tracker = TriggerTracker::starting_at(self.config, rec.start_ns);
                        &mut other.insert((rec.session_id, tracker)).1
                    }
                };
                // Frames before the start are not stored, so not derived from at the stop.
                if rec.covers(t_ns) {
                    tracker.push(frame);
                }
                events = tracker
                    .advance(until_ns)
                    .into_iter()
                    .map(|(t, on)| (rec.session_id, t, on))
                    .collect();
            }
        }
        SprayOutput { changes, events }
    }
}

/// The `{"type":"spray"}` event of `/ws/live`: the debounced trigger state and when it last
/// changed (ns since the epoch, aggregator clock; `null` before any change).
pub fn spray_json(on: bool, t_ns: Option<i64>) -> String {
    serde_json::json!({"type": "spray", "on": on, "t_ns": t_ns, "source": "trigger"}).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use boothcap_geometry::trigger::trigger_events_from;

    const FRAME_NS: i64 = 33_333_333;

    #[test]
    fn a_recording_gets_live_events_that_the_final_derivation_repeats() {
        let mut spray = LiveSpray::default();
        let start = 10_000_000_000;
        let rec = Recording {
            session_id: 7,
            start_ns: start,
            stop_ns: None,
        };
        // Lit 0.5–2 s and 2.5–3 s after the start; two cameras 13 ms apart; frames before the
        // start too (the live state runs without a recording).
        let lit = |t: i64| {
            let s = (t - start) as f64 * 1e-9;
            (0.5..2.0).contains(&s) || (2.5..3.0).contains(&s)
        };
        let mut stored = Vec::new();
        let mut live = Vec::new();
        let mut changes = Vec::new();
        for k in -30..120 {
            for cam in [1, 0] {
                let t = start + k * FRAME_NS + cam * 13_000_000 + 1_000_000;
                let recording = (k >= 0).then_some(rec);
                let out = spray.frame(recording, t, lit(t));
                changes.extend(out.changes);
                live.extend(out.events);
                if recording.is_some_and(|r| r.covers(t)) {
                    stored.push(TriggerFrame {
                        t_ns: t,
                        seen: lit(t),
                    });
                }
            }
        }
        let last = (start + 119 * FRAME_NS).saturating_sub(LATENESS_NS);
        let truth = trigger_events_from(&stored, start, &TriggerConfig::default());
        assert_eq!(truth.len(), 4, "{truth:?}");
        // Every transition that held long enough before the last closed bin, and only those.
        let found: Vec<(i64, bool)> = live
            .iter()
            .map(|&(id, t, on)| {
                assert_eq!(id, 7);
                (t, on)
            })
            .collect();
        assert_eq!(found, truth[..found.len()]);
        assert!(
            found.len() >= 3 && found.iter().all(|(t, _)| *t < last),
            "{found:?}"
        );
        assert_eq!(changes.len(), found.len(), "{changes:?}");
        assert_eq!(spray.state().0, found.last().is_some_and(|e| e.1));
        // A stop: no more events for the session, the live state goes on.
        let stopping = Recording {
            stop_ns: Some(start + 120 * FRAME_NS),
            ..rec
        };
        let out = spray.frame(Some(stopping), start + 130 * FRAME_NS, false);
        assert!(out.events.is_empty());
        assert!(spray.session.is_none());
    }
}
