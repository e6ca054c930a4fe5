//! A session as one JSON document: its metadata and its samples.
//!
//! ```json
//! {"format": "boothcap-session", "version": 1, "session": {...}, "frame": "booth",
//!  "calibration_id": 3 | null, "axes": "z-up", "units": "m",
//!  "time_base": {"t_s": "session", "t_ns": "unix"}, "session_start_ns": ...,
//!  ... (the caller's context: calibration, tools, processing),
//!  "samples": [{"t_s", "t_ns", "target", "position_m": [x, y, z],
//!               "orientation_wxyz": [w, x, y, z] | null, "speed_mps", "views", "residual_m",
//!               "predicted"}],
//!  "events": [{"t_s", "t_ns", "kind", "source"}]}
//! ```

use serde::Serialize;

use crate::stamp::Stamp;
use crate::{FormatError, PathSample, SessionEvent};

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
struct TimeBases {
    t_s: crate::stamp::TimeBase,
    t_ns: crate::stamp::TimeBase,
}

#[derive(Serialize)]
struct Document<'a, M: Serialize, A: Serialize, B: Serialize> {
    format: &'static str,
    version: u32,
    session: &'a M,
    frame: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    calibration_id: Option<Option<i64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    axes: Option<crate::stamp::Axes>,
    #[serde(skip_serializing_if = "Option::is_none")]
    units: Option<crate::stamp::Units>,
    #[serde(skip_serializing_if = "Option::is_none")]
    time_base: Option<TimeBases>,
    #[serde(skip_serializing_if = "Option::is_none")]
    session_start_ns: Option<i64>,
    /// The caller's object, its keys written here (before the samples).
    #[serde(flatten)]
    context: &'a serde_json::Map<String, serde_json::Value>,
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
    write_doc(
        out,
        metadata,
        frame,
        None,
        &serde_json::Map::new(),
        t0_ns,
        samples,
        events,
    )
}

/// [`write_session_json`] with the stamp's fields (`calibration_id`, `axes`, `units`,
/// `time_base`: `t_s` from the session start, `t_ns` Unix; `session_start_ns`) and the keys of
/// `context` (what a reader needs to redo the work: the calibration, the tools, the processing
/// options) before the samples; `t_s` counts from the stamp's session start.
pub fn write_session_json_with<M: Serialize>(
    out: impl std::io::Write,
    metadata: &M,
    stamp: &Stamp,
    context: &serde_json::Map<String, serde_json::Value>,
    samples: &[PathSample],
    events: &[SessionEvent],
) -> serde_json::Result<()> {
    write_doc(
        out,
        metadata,
        stamp.frame,
        Some(stamp),
        context,
        stamp.session_start_ns,
        samples,
        events,
    )
}

#[allow(clippy::too_many_arguments)]
fn write_doc<M: Serialize>(
    out: impl std::io::Write,
    metadata: &M,
    frame: &str,
    stamp: Option<&Stamp>,
    context: &serde_json::Map<String, serde_json::Value>,
    t0_ns: i64,
    samples: &[PathSample],
    events: &[SessionEvent],
) -> serde_json::Result<()> {
    let doc = Document {
        format: "boothcap-session",
        version: 1,
        session: metadata,
        frame,
        calibration_id: stamp.map(|s| s.calibration_id),
        axes: stamp.map(|s| s.axes),
        units: stamp.map(|s| s.units),
        time_base: stamp.map(|_| TimeBases {
            t_s: crate::stamp::TimeBase::Session,
            t_ns: crate::stamp::TimeBase::Unix,
        }),
        session_start_ns: stamp.map(|s| s.session_start_ns),
        context,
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

/// A boothcap JSON export read back: its frame, the session's start (ns since the Unix
/// epoch, when the document says it) and its samples (times `t_ns`, Unix).
#[derive(Clone, Debug, PartialEq)]
pub struct SessionDocument {
    pub frame: String,
    pub session_start_ns: Option<i64>,
    pub samples: Vec<PathSample>,
}

/// Reads a boothcap JSON export (`{"format": "boothcap-session", ...}`): the samples with their
/// `t_ns`, target, position and orientation.
pub fn read_session_json(text: &str) -> Result<SessionDocument, FormatError> {
    let doc: serde_json::Value = serde_json::from_str(text.trim_start_matches('\u{feff}'))
        .map_err(|e| FormatError::Invalid(format!("not JSON: {e}")))?;
    if doc.get("format").and_then(|f| f.as_str()) != Some("boothcap-session") {
        return Err(FormatError::Invalid(
            "not a boothcap session export (no \"format\": \"boothcap-session\")".into(),
        ));
    }
    let rows = doc
        .get("samples")
        .and_then(|s| s.as_array())
        .ok_or_else(|| FormatError::Invalid("the document has no \"samples\" array".into()))?;
    let mut samples = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let bad = |what: &str| FormatError::Invalid(format!("sample {i}: {what}"));
        let t_ns = row
            .get("t_ns")
            .and_then(|t| t.as_i64())
            .ok_or_else(|| bad("no integer t_ns"))?;
        let target = row
            .get("target")
            .and_then(|t| t.as_str())
            .ok_or_else(|| bad("no target"))?;
        let position: [f64; 3] = row
            .get("position_m")
            .and_then(|p| serde_json::from_value(p.clone()).ok())
            .ok_or_else(|| bad("position_m is not [x, y, z]"))?;
        let mut s = PathSample::at(t_ns, target, position);
        s.orientation = row
            .get("orientation_wxyz")
            .and_then(|q| serde_json::from_value(q.clone()).ok());
        samples.push(s);
    }
    Ok(SessionDocument {
        frame: doc
            .get("frame")
            .and_then(|f| f.as_str())
            .unwrap_or("booth")
            .to_owned(),
        session_start_ns: doc.get("session_start_ns").and_then(|t| t.as_i64()),
        samples,
    })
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
        let back = read_session_json(std::str::from_utf8(&bytes).expect("utf-8")).expect("reads");
        assert_eq!(back.samples[0].position_m, [0.1, 0.2, 0.3]);
        assert_eq!(back.samples[0].t_ns, 1_500_000_000);
        assert_eq!(back.session_start_ns, None);
    }

    #[test]
    fn the_stamp_and_the_context_come_before_the_samples() {
        let stamp = Stamp {
            frame: "robot",
            calibration_id: Some(2),
            axes: crate::stamp::Axes::ZUp,
            units: crate::stamp::Units::M,
            time_base: crate::stamp::TimeBase::Session,
            session_id: 3,
            session_start_ns: 1_000_000_000,
        };
        let mut context = serde_json::Map::new();
        context.insert("tools".into(), serde_json::json!([{"name": "gun"}]));
        let s = PathSample::at(1_500_000_000, "blue", [0.1, 0.2, 0.3]);
        let mut out = Vec::new();
        write_session_json_with(
            &mut out,
            &serde_json::json!({"id": 3}),
            &stamp,
            &context,
            &[s],
            &[],
        )
        .expect("json");
        let text = String::from_utf8(out).expect("utf-8");
        assert!(text.find("\"tools\"") < text.find("\"samples\""), "{text}");
        let v: serde_json::Value = serde_json::from_str(&text).expect("parses");
        assert_eq!(v["frame"], "robot");
        assert_eq!(v["calibration_id"], 2);
        assert_eq!(v["time_base"]["t_s"], "session");
        assert_eq!(v["time_base"]["t_ns"], "unix");
        assert_eq!(v["samples"][0]["t_s"], 0.5);
        assert_eq!(v["tools"][0]["name"], "gun");
        let back = read_session_json(&text).expect("reads");
        assert_eq!(
            (back.frame.as_str(), back.session_start_ns),
            ("robot", Some(1_000_000_000))
        );
        assert!(
            read_session_json("{\"samples\": []}")
                .unwrap_err()
                .to_string()
                .contains("boothcap-session")
        );
    }
}
