//! A session as one JSON document: its metadata and its samples.
//!
//! ```json
//! {"format": "boothcap-session", "version": 1, "session": {...}, "frame": "booth",
//!  "samples": [{"t_s", "t_ns", "target", "position_m": [x, y, z],
//!               "orientation_wxyz": [w, x, y, z] | null, "speed_mps", "views", "residual_m",
//!               "predicted"}],
//!  "events": [{"t_s", "t_ns", "kind", "source"}]}
//! ```

use serde::Serialize;

use crate::{PathSample, SessionEvent};

#[derive(Serialize)]
struct Sample<'a> {
    t_s: f64,
    t_ns: i64,
    target: &'a str,
    position_m: [f64; 3],
    orientation_wxyz: Option<[f64; 4]>,
    speed_mps: f64,
    views: &'a [String],
    residual_m: f64,
    predicted: bool,
}

#[derive(Serialize)]
struct Event<'a> {
    t_s: f64,
    t_ns: i64,
    kind: &'a str,
    source: &'a str,
}

/// Serialises an iterator's items as a JSON array without collecting them first.
struct Seq<F>(F);

impl<I, F> Serialize for Seq<F>
where
    F: Fn() -> I,
    I: Iterator,
    I::Item: Serialize,
{
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_seq((self.0)())
    }
}

#[derive(Serialize)]
struct Document<'a, M: Serialize, A: Serialize, B: Serialize> {
    format: &'static str,
    version: u32,
    session: &'a M,
    frame: &'a str,
    samples: A,
    events: B,
}

/// The document for a session's `metadata` (any serialisable value), samples and events; `t_s`
/// counts from `t0_ns`, `frame` names the frame of the positions (`booth` or `robot`).
pub fn session_json<M: Serialize>(
    metadata: &M,
    frame: &str,
    t0_ns: i64,
    samples: &[PathSample],
    events: &[SessionEvent],
) -> serde_json::Result<Vec<u8>> {
    let mut out = Vec::with_capacity(256 + samples.len() * 256);
    write_session_json(&mut out, metadata, frame, t0_ns, samples, events)?;
    Ok(out)
}

/// [`session_json`] written to `out` as it is serialised, sample by sample (the same bytes),
/// so a long session's document is never held whole.
pub fn write_session_json<M: Serialize>(
    out: impl std::io::Write,
    metadata: &M,
    frame: &str,
    t0_ns: i64,
    samples: &[PathSample],
    events: &[SessionEvent],
) -> serde_json::Result<()> {
    let doc = Document {
        format: "boothcap-session",
        version: 1,
        session: metadata,
        frame,
        samples: Seq(|| {
            samples.iter().map(move |s| Sample {
                t_s: (s.t_ns - t0_ns) as f64 * 1e-9,
                t_ns: s.t_ns,
                target: &s.target,
                position_m: s.position_m,
                orientation_wxyz: s.orientation,
                speed_mps: s.speed_mps,
                views: &s.views,
                residual_m: s.residual_m,
                predicted: s.predicted,
            })
        }),
        events: Seq(|| {
            events.iter().map(move |e| Event {
                t_s: (e.t_ns - t0_ns) as f64 * 1e-9,
                t_ns: e.t_ns,
                kind: &e.kind,
                source: &e.source,
            })
        }),
    };
    serde_json::to_writer(out, &doc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_metadata_and_samples() {
        let meta = serde_json::json!({"id": 3, "name": "door"});
        let s = PathSample::at(1_500_000_000, "blue", [0.1, 0.2, 0.3]);
        let e = SessionEvent {
            t_ns: 1_250_000_000,
            kind: "spray_on".into(),
            source: "api".into(),
        };
        let bytes = session_json(&meta, "booth", 1_000_000_000, &[s], &[e]).expect("json");
        let v: serde_json::Value = serde_json::from_slice(&bytes).expect("parses");
        assert_eq!(v["format"], "boothcap-session");
        assert_eq!(v["session"]["name"], "door");
        assert_eq!(v["samples"][0]["t_s"], 0.5);
        assert_eq!(v["samples"][0]["position_m"][2], 0.3);
        assert!(v["samples"][0]["orientation_wxyz"].is_null());
        assert_eq!(v["events"][0]["t_s"], 0.25);
        assert_eq!(v["events"][0]["kind"], "spray_on");
    }
}
