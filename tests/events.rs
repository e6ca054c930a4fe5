//! End to end: a recording of the simulator's `booth` scenario (a painter's raster strokes, the
//! gun's green trigger LED lit while spraying) from two nodes over real WebSockets into a real
//! aggregator and SQLite file. Its spray events, derived from the trigger marker, match the
//! simulator's trigger schedule, appear while it records (listed by `GET /events` and told on
//! `/ws/live` as they happen) and are kept, not duplicated, by the final derivation at its stop;
//! its statistics match the painter's 0.5 m/s path; its RAPID module paints one stroke per
//! spray-on. Events posted over REST are validated, listed and exported.

mod common;

use std::time::Duration;

use boothcap_formats::rapid;
use common::{Aggregator, json, wait_nodes};
use tokio_util::sync::CancellationToken;

fn booth_node(
    name: &str,
    url: &str,
    index: usize,
    stop: &CancellationToken,
) -> tokio::task::JoinHandle<Result<(), boothcap_node::NodeError>> {
    let mut options = boothcap_node::NodeOptions::new(name, url, &format!("sim:booth:{index}"));
    options.sim_cameras = 2;
    tokio::spawn(boothcap_node::run(options, stop.clone()))
}

async fn post(
    client: &reqwest::Client,
    url: &str,
    body: serde_json::Value,
) -> (u16, serde_json::Value) {
    let r = client.post(url).json(&body).send().await.expect("POST");
    let status = r.status().as_u16();
    (status, r.json().await.expect("JSON answer"))
}

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// The `spray` messages of `/ws/live` for `listen`: `(t_ns, on)`, the first being the state on
/// connect.
async fn spray_messages(ws: String, listen: Duration) -> Vec<(Option<i64>, bool)> {
    use futures_util::StreamExt;
    let (mut socket, _) = tokio_tungstenite::connect_async(format!("{ws}/ws/live"))
        .await
        .expect("live");
    let mut out = Vec::new();
    let until = tokio::time::Instant::now() + listen;
    while let Ok(Some(Ok(msg))) = tokio::time::timeout_at(until, socket.next()).await {
        let tokio_tungstenite::tungstenite::Message::Text(text) = msg else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        let m = (v["t_ns"].as_i64(), v["on"].as_bool().unwrap_or_default());
        // A change just as it connects comes both as the state on connect and as a change.
        if v["type"] == "spray" && out.last() != Some(&m) {
            out.push(m);
        }
    }
    out
}

/// The true spray transitions `(t_ns, on)` in `[start, stop]`, and whether it sprays at `start`.
/// The simulator's trigger changes in `[start, stop]` that the debounce can find, as the lists it
/// may find: all of them, or without the ones at the edges it may or may not confirm: a spray
/// that ends within 80 ms of the start (the recording began at the end of a stroke; how much of
/// it the first bins hold depends on the frames' phase, and a run counts its last bin in full),
/// and a change within its hold of the stop.
fn truth_candidates(start_ns: i64, stop_ns: i64) -> Vec<Vec<(i64, bool)>> {
    let all = transitions(start_ns, stop_ns);
    let short_start = matches!(all[..], [(t0, true), (t1, false), ..] if t1 - t0 < 80_000_000);
    let near_stop = all
        .last()
        .is_some_and(|&(t, on)| stop_ns - t < if on { 80_000_000 } else { 120_000_000 });
    let mut out = Vec::new();
    for drop_start in [false, true] {
        for drop_stop in [false, true] {
            if (drop_start && !short_start) || (drop_stop && !near_stop) {
                continue;
            }
            let mut v = all.clone();
            if drop_stop {
                v.pop();
            }
            if drop_start {
                v.drain(..2);
            }
            out.push(v);
        }
    }
    out
}

/// Every change of the simulator's trigger in `[start, stop]`, and "on" at `start` if it is.
fn transitions(start_ns: i64, stop_ns: i64) -> Vec<(i64, bool)> {
    let scenario = boothcap_sim::builtin("booth", 2).expect("booth").remove(0);
    let mut out = Vec::new();
    let mut on = scenario.trigger_on_at(start_ns);
    if on {
        out.push((start_ns, true));
    }
    let mut t = start_ns;
    while t <= stop_ns {
        let now = scenario.trigger_on_at(t);
        if now != on {
            out.push((t, now));
            on = now;
        }
        t += 1_000_000;
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn booth_recording_has_trigger_events_statistics_and_rest_events() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(&dir.path().join("data"), None).await;
    let nodes_stop = CancellationToken::new();
    let n1 = booth_node("cam0", &agg.ws(), 0, &nodes_stop);
    let n2 = booth_node("cam1", &agg.ws(), 1, &nodes_stop);
    wait_nodes(&agg, 2).await;
    common::wait_live_samples(&agg, "blue", 15, Duration::from_secs(30)).await;
    let client = reqwest::Client::new();

    // Session A: 7 s of painting, at least two strokes' ends (2.2 s strokes, 0.31 s turns).
    let (status, session) = post(
        &client,
        &agg.url("/api/sessions"),
        serde_json::json!({"name": "booth strokes"}),
    )
    .await;
    assert_eq!(status, 201, "{session}");
    let id = session["id"].as_i64().expect("id");
    let events_url = agg.url(&format!("/api/sessions/{id}/events"));

    // Bad events are refused with a clear message; the session keeps recording.
    let bad: &[(serde_json::Value, u16, &str)] = &[
        (
            serde_json::json!({"kind": ""}),
            400,
            "field `kind` must be 1 to",
        ),
        (
            serde_json::json!({"kind": "spray on!"}),
            400,
            "may hold only letters",
        ),
        (
            serde_json::json!({"kind": "spray_on", "t_ns": 1, "t_s": 0.5}),
            400,
            "not both",
        ),
        (
            serde_json::json!({"kind": "spray_on", "t_s": -1.0}),
            400,
            "field `t_s`",
        ),
        (
            serde_json::json!({"kind": "spray_on", "t_s": 1000.0}),
            400,
            "in the future",
        ),
        (
            serde_json::json!({"kind": "spray_on", "t_ns": 5}),
            400,
            "before the session started",
        ),
        (
            serde_json::json!({"kind": "spray_on", "colour": 1}),
            400,
            "unknown field",
        ),
        (serde_json::json!({"t_s": 1.0}), 400, "missing field `kind`"),
    ];
    for (body, want_status, want) in bad {
        let (status, answer) = post(&client, &events_url, body.clone()).await;
        assert_eq!(status, *want_status, "{body}: {answer}");
        let message = answer["error"].as_str().expect("error message");
        assert!(message.contains(want), "{body}: {message}");
    }
    let (status, _) = post(
        &client,
        &agg.url("/api/sessions/999/events"),
        serde_json::json!({"kind": "spray_on"}),
    )
    .await;
    assert_eq!(status, 404);
    // A named event that is not a spray event: listed and exported, no stroke.
    let (status, note) = post(
        &client,
        &events_url,
        serde_json::json!({"kind": "panel_left"}),
    )
    .await;
    assert_eq!(status, 201, "{note}");
    assert_eq!(note["source"], "api");
    assert!(note["t_s"].as_f64().expect("t_s") >= 0.0);

    // While it records, spray events from the trigger marker appear as they happen: polled
    // here, with when each was first listed; `/ws/live` says the spray state meanwhile.
    let live_task = tokio::spawn(spray_messages(agg.ws(), Duration::from_secs(7)));
    let mut live: Vec<(i64, i64, bool, i64)> = Vec::new(); // (id, t_ns, on, first listed at)
    let recording_from = std::time::Instant::now();
    while recording_from.elapsed() < Duration::from_secs(7) {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let listed = json(&events_url).await;
        let now = now_ns();
        for e in listed.as_array().expect("array") {
            let id = e["id"].as_i64().expect("id");
            if e["source"] == "trigger" && !live.iter().any(|l| l.0 == id) {
                let t_ns = e["t_ns"].as_i64().expect("t_ns");
                live.push((id, t_ns, e["kind"] == "spray_on", now));
            }
        }
    }
    let r = client
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(r.status(), 200);
    let stopped: serde_json::Value = r.json().await.expect("session");
    let start_ns = stopped["started_at_ns"].as_i64().expect("start");
    let stop_ns = stopped["stopped_at_ns"].as_i64().expect("stop");
    let spray_live = live_task.await.expect("live subscriber");
    let (status, answer) = post(
        &client,
        &events_url,
        serde_json::json!({"kind": "spray_on"}),
    )
    .await;
    assert_eq!(status, 409, "events only during a recording: {answer}");

    // Trigger events against the simulator's schedule (aggregator time is the true time here).
    let events = json(&events_url).await;
    let events = events.as_array().expect("array");
    let derived: Vec<(i64, bool)> = events
        .iter()
        .filter(|e| e["source"] == "trigger")
        .map(|e| (e["t_ns"].as_i64().expect("t_ns"), e["kind"] == "spray_on"))
        .collect();
    // The truth the derivation matches by count (the edge cases are ambiguous, see above).
    let candidates = truth_candidates(start_ns, stop_ns);
    let truth = candidates
        .iter()
        .find(|c| c.len() == derived.len())
        .unwrap_or(&candidates[candidates.len() - 1])
        .clone();
    println!(
        "derived {:?}\ntruth   {:?}",
        derived
            .iter()
            .map(|(t, on)| ((t - start_ns) as f64 * 1e-9, *on))
            .collect::<Vec<_>>(),
        truth
            .iter()
            .map(|(t, on)| ((t - start_ns) as f64 * 1e-9, *on))
            .collect::<Vec<_>>()
    );
    assert!(truth.len() >= 3, "the recording holds strokes: {truth:?}");
    assert_eq!(derived.len(), truth.len(), "one event per true transition");
    for ((t, on), (t_true, on_true)) in derived.iter().zip(&truth) {
        assert_eq!(on, on_true);
        // Within a few frames; an "on" at the very start may wait for the first frame. (Since
        // the gun carries four balls the debug-built sim nodes track twice the markers and skip
        // frames on a loaded machine: 98–119 ms were seen against under 90 before.)
        let err_ms = (t - t_true) as f64 * 1e-6;
        assert!(err_ms.abs() < 150.0, "event {err_ms:.1} ms from the truth");
    }
    // The live events were these: each one true, then the same in the final derivation (the
    // stop derives them again from every stored frame and replaces them: no duplicates).
    println!(
        "live events (t_s, on, listed after s): {:?}",
        live.iter()
            .map(|(_, t, on, seen)| ((t - start_ns) as f64 * 1e-9, *on, (seen - t) as f64 * 1e-9))
            .collect::<Vec<_>>()
    );
    assert!(
        live.len() >= 2,
        "spray events listed while recording: {live:?}"
    );
    for (k, (_, t, on, _)) in live.iter().enumerate() {
        assert_eq!(*on, k % 2 == 0, "on and off in turn: {live:?}");
        assert!(
            truth
                .iter()
                .any(|(tt, o)| o == on && (t - tt).abs() < 150_000_000),
            "live event at {t} ({on}) is not a true transition"
        );
        assert!(
            derived
                .iter()
                .any(|(d, o)| o == on && (t - d).abs() <= 34_000_000),
            "live event at {t} ({on}) not kept by the final derivation {derived:?}"
        );
    }
    // `/ws/live`: the state on connect, then each change, alternating, at true transitions.
    println!(
        "/ws/live spray messages (t_s, on): {:?}",
        spray_live
            .iter()
            .map(|(t, on)| (t.map(|t| (t - start_ns) as f64 * 1e-9), *on))
            .collect::<Vec<_>>()
    );
    assert!(spray_live.len() >= 3, "{spray_live:?}");
    for w in spray_live[1..].windows(2) {
        assert_ne!(w[0].1, w[1].1, "changes alternate: {spray_live:?}");
    }
    // (The live state follows the trigger before the recording too.)
    let all_truth = transitions(start_ns - 2_000_000_000, stop_ns);
    for (t, on) in &spray_live[1..] {
        let t = t.expect("a change has a time");
        assert!(
            all_truth
                .iter()
                .any(|(tt, o)| o == on && (t - tt).abs() < 150_000_000),
            "spray state {on} at {t}: not a true transition"
        );
    }
    assert!(
        events
            .iter()
            .any(|e| e["kind"] == "panel_left" && e["source"] == "api"),
        "{events:?}"
    );
    let times: Vec<i64> = events
        .iter()
        .map(|e| e["t_ns"].as_i64().expect("t"))
        .collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "time order");

    // Statistics against the painter's path: 0.5 m/s all along the raster.
    let s = json(&agg.url(&format!("/api/sessions/{id}"))).await;
    println!("session {s}");
    let duration_s = s["duration_s"].as_f64().expect("duration");
    assert!((duration_s - 7.0).abs() < 1.0, "{duration_s}");
    // The main target is one of the gun's balls (the one seen in the most samples).
    let gun_balls = ["blue", "magenta", "yellow"];
    assert!(
        gun_balls.contains(&s["target"].as_str().unwrap_or_default()),
        "{s}"
    );
    assert!(s["samples"].as_i64().expect("samples") as f64 > duration_s * 30.0 - 5.0);
    let tracked = s["tracked_fraction"].as_f64().expect("tracked_fraction");
    assert!((0.8..=1.0).contains(&tracked), "tracked {tracked}");
    let length_m = s["path_length_m"].as_f64().expect("path_length_m");
    assert!(
        (length_m / (0.5 * duration_s) - 1.0).abs() < 0.1,
        "path {length_m} m in {duration_s} s"
    );
    let mean = s["mean_speed_mps"].as_f64().expect("mean");
    let max = s["max_speed_mps"].as_f64().expect("max");
    assert!((mean - 0.5).abs() < 0.05, "mean speed {mean}");
    // The balls off the path also move by the wrist's turning (±12° over 13 cm).
    assert!((0.5..1.0).contains(&max), "max speed {max}");
    let listed = json(&agg.url("/api/sessions")).await;
    assert_eq!(listed[0]["path_length_m"], s["path_length_m"], "{listed}");

    // Events split the path into strokes: one paint-on per spray_on, in the RAPID module.
    let r = reqwest::get(agg.url(&format!(
        "/api/sessions/{id}/export?format=rapid&target=blue"
    )))
    .await
    .expect("GET rapid");
    assert_eq!(r.status(), 200);
    let text = r.text().await.expect("text");
    let summary = rapid::check_rapid(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    let ons = derived.iter().filter(|(_, on)| *on).count();
    assert_eq!(summary.paint_on, ons, "{summary:?}");
    assert_eq!(summary.paint_off, ons);
    // And they are in the JSON export.
    let doc = json(&agg.url(&format!("/api/sessions/{id}/export?format=json"))).await;
    assert_eq!(doc["events"].as_array().map(Vec::len), Some(events.len()));
    assert_eq!(doc["session"]["target"], s["target"]);

    // Session B: spray events posted over REST, with and without a time.
    let (status, session) = post(
        &client,
        &agg.url("/api/sessions"),
        serde_json::json!({"name": "posted events"}),
    )
    .await;
    assert_eq!(status, 201);
    let id_b = session["id"].as_i64().expect("id");
    let url_b = agg.url(&format!("/api/sessions/{id_b}/events"));
    // The events below are dated up to 0.5 s into the session: record past that first.
    let session_b = agg.url(&format!("/api/sessions/{id_b}"));
    common::wait_until(
        "session B to be 0.6 s old",
        Duration::from_secs(30),
        || async { (json(&session_b).await["duration_s"].as_f64() >= Some(0.6)).then_some(()) },
    )
    .await;
    let (status, on) = post(
        &client,
        &url_b,
        serde_json::json!({"kind": "spray_on", "t_s": 0.25}),
    )
    .await;
    assert_eq!(status, 201, "{on}");
    assert!((on["t_s"].as_f64().expect("t_s") - 0.25).abs() < 1e-9);
    let (status, off) = post(&client, &url_b, serde_json::json!({"kind": "spray_off"})).await;
    assert_eq!(status, 201, "{off}");
    let off_t_s = off["t_s"].as_f64().expect("t_s");
    assert!((0.5..3.0).contains(&off_t_s), "now is {off_t_s} s in");
    let (status, at_ns) = post(
        &client,
        &url_b,
        serde_json::json!({"kind": "gun_cleaned", "t_ns": on["t_ns"].as_i64().expect("t_ns") + 1}),
    )
    .await;
    assert_eq!(status, 201, "{at_ns}");
    let r = client
        .post(agg.url(&format!("/api/sessions/{id_b}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(r.status(), 200);
    let posted: Vec<serde_json::Value> = json(&url_b)
        .await
        .as_array()
        .expect("array")
        .iter()
        .filter(|e| e["source"] == "api")
        .cloned()
        .collect();
    let kinds: Vec<&str> = posted
        .iter()
        .map(|e| e["kind"].as_str().expect("kind"))
        .collect();
    assert_eq!(kinds, ["spray_on", "gun_cleaned", "spray_off"]);
    assert_eq!(posted[0]["id"], on["id"]);

    nodes_stop.cancel();
    let _ = n1.await;
    let _ = n2.await;
    agg.stop().await;
}
