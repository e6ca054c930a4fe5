//! End to end: tools (rigid bodies) over `/api/tools` against a real aggregator and SQLite file,
//! with two simulated nodes of `scenarios/pivot.toml` (a gun of three balls turned about its
//! fixed nozzle tip) over real WebSockets. Bad bodies are refused naming the field; a tool
//! defined from the balls' current fused positions gets a pose per grid tick (quaternion
//! columns in `path.csv`); its pivot calibration finds the fixed tip; tools survive a restart.

mod common;

use std::time::Duration;

use common::{Aggregator, json, parse_csv, wait_nodes};
use tokio_util::sync::CancellationToken;

fn pivot_node(
    name: &str,
    url: &str,
    index: usize,
    stop: &CancellationToken,
) -> tokio::task::JoinHandle<Result<(), boothcap_node::NodeError>> {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/pivot.toml");
    let options = boothcap_node::NodeOptions::new(name, url, &format!("sim-file:{file}:{index}"));
    tokio::spawn(boothcap_node::run(options, stop.clone()))
}

async fn send(
    client: &reqwest::Client,
    method: reqwest::Method,
    url: &str,
    body: Option<serde_json::Value>,
) -> (u16, serde_json::Value) {
    let mut r = client.request(method, url).header("x-boothcap", "1");
    if let Some(b) = body {
        r = r.json(&b);
    }
    let r = r.send().await.expect("request");
    let status = r.status().as_u16();
    let text = r.text().await.expect("body");
    let v = if text.is_empty() {
        serde_json::Value::Null
    } else {
        serde_json::from_str(&text).unwrap_or_else(|_| panic!("not JSON: {text}"))
    };
    (status, v)
}

fn distance(a: &serde_json::Value, b: &serde_json::Value) -> f64 {
    (0..3)
        .map(|i| a[i].as_f64().expect("x") - b[i].as_f64().expect("x"))
        .map(|d| d * d)
        .sum::<f64>()
        .sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tools_are_defined_posed_and_pivot_calibrated_over_rest() {
    use reqwest::Method;
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let agg = Aggregator::start(&data, None).await;
    let client = reqwest::Client::new();
    let tools_url = agg.url("/api/tools");
    let gun = |rest: &str| agg.url(&format!("/api/tools/gun{rest}"));

    // Nothing defined yet; bad bodies and states are refused with the field or reason named.
    let (status, list) = send(&client, Method::GET, &tools_url, None).await;
    assert_eq!(
        (status, list.clone()),
        (200, serde_json::json!([])),
        "{list}"
    );
    let m = |name: &str, x: f64, y: f64| serde_json::json!({"marker": name, "tool_m": [x, y, 0.0]});
    let bad: Vec<(Method, String, serde_json::Value, u16, &str)> = vec![
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [m("a", 0.0, 0.0), m("b", 0.1, 0.0)]}),
            400,
            "at least 3",
        ),
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [m("a", 0.0, 0.0), m("b", 0.1, 0.0), m("c", 0.2, 0.0)]}),
            400,
            "one line",
        ),
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [m("a", 0.0, 0.0), m("a", 0.1, 0.0), m("c", 0.0, 0.1)]}),
            400,
            "twice",
        ),
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [m("a b", 0.0, 0.0), m("b", 0.1, 0.0), m("c", 0.0, 0.1)]}),
            400,
            "markers[0].marker",
        ),
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [{"marker": "a", "tool_m": [0.0, 0.0]}]}),
            400,
            "markers[0].tool_m",
        ),
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [m("a", 0.0, 0.0), m("b", 0.1, 0.0), m("c", 0.0, 0.1)], "tcp": [0, 0, 0]}),
            400,
            "unknown field",
        ),
        (
            Method::PUT,
            gun(""),
            serde_json::json!({"markers": [m("gun", 0.0, 0.0), m("b", 0.1, 0.0), m("c", 0.0, 0.1)]}),
            400,
            "must not be named like",
        ),
        (
            Method::PUT,
            agg.url("/api/tools/g%20un"),
            serde_json::json!({"markers": [m("a", 0.0, 0.0), m("b", 0.1, 0.0), m("c", 0.0, 0.1)]}),
            400,
            "tool name",
        ),
        (
            Method::POST,
            gun("/define"),
            serde_json::json!({"markers": ["blue", "magenta"]}),
            400,
            "at least 3",
        ),
        (
            Method::POST,
            gun("/define"),
            serde_json::json!({"marker": ["blue"]}),
            400,
            "markers",
        ),
        (
            Method::POST,
            gun("/pivot/start"),
            serde_json::Value::Null,
            404,
            "no tool \"gun\"",
        ),
        (
            Method::POST,
            gun("/pivot/stop"),
            serde_json::Value::Null,
            404,
            "no tool \"gun\"",
        ),
        (
            Method::DELETE,
            gun(""),
            serde_json::Value::Null,
            404,
            "no tool \"gun\"",
        ),
    ];
    for (method, url, body, want, text) in bad {
        let body = (!body.is_null()).then_some(body);
        let (status, answer) = send(&client, method.clone(), &url, body.clone()).await;
        assert_eq!(status, want, "{method} {url} {body:?}: {answer}");
        let error = answer["error"].as_str().unwrap_or_default();
        assert!(error.contains(text), "{method} {url}: {answer}");
    }
    // Markers nobody sees cannot define a tool.
    let (status, answer) = send(
        &client,
        Method::POST,
        &gun("/define"),
        Some(serde_json::json!({"markers": ["blue", "magenta", "red"]})),
    )
    .await;
    assert_eq!(status, 422, "{answer}");
    assert!(
        answer["error"].as_str().unwrap_or_default().contains("red"),
        "{answer}"
    );

    // Two cameras see the gun turning about its tip.
    let nodes_stop = CancellationToken::new();
    let n0 = pivot_node("cam0", &agg.ws(), 0, &nodes_stop);
    let n1 = pivot_node("cam1", &agg.ws(), 1, &nodes_stop);
    wait_nodes(&agg, 2).await;

    // Define it from where its balls are now (once all three are fused): the tool frame's
    // origin is their centroid.
    let defined = common::wait_until(
        "the gun's three balls to be fused",
        Duration::from_secs(30),
        || async {
            let (status, answer) = send(
                &client,
                Method::POST,
                &gun("/define"),
                Some(serde_json::json!({"markers": ["blue", "magenta", "yellow"]})),
            )
            .await;
            assert!(status == 200 || status == 422, "{status}: {answer}");
            (status == 200).then_some(answer)
        },
    )
    .await;
    println!("defined {defined}");
    assert_eq!(defined["name"], "gun", "{defined}");
    let markers = defined["markers"].as_array().expect("markers");
    assert_eq!(markers.len(), 3);
    // The balls are 12.8, 12.8 and 13.1 cm apart on the gun (scenarios/pivot.toml); one live
    // tick of a turning gun gives each ball to several millimetres.
    let p = |i: usize| &markers[i]["tool_m"];
    for (a, b, want) in [(0, 1, 0.128), (0, 2, 0.128), (1, 2, 0.1315)] {
        let d = distance(p(a), p(b));
        assert!((d - want).abs() < 0.02, "{a}-{b}: {d} m");
    }
    assert_eq!(defined["tcp_tool_m"], serde_json::json!([0.0, 0.0, 0.0]));
    assert!(defined["pivot_rms_m"].is_null());
    let (_, list) = send(&client, Method::GET, &tools_url, None).await;
    assert_eq!(list, serde_json::json!([defined.clone()]));

    // A pivot run too short to turn is refused, and ends.
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/start"), None).await;
    assert_eq!(status, 201, "{answer}");
    assert_eq!(answer["state"], "collecting");
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/start"), None).await;
    assert_eq!(status, 409, "{answer}");
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/stop"), None).await;
    assert_eq!(status, 422, "{answer}");
    assert!(
        answer["error"]
            .as_str()
            .unwrap_or_default()
            .contains("pivot"),
        "{answer}"
    );
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/stop"), None).await;
    assert_eq!(status, 409, "{answer}");

    // A recording while the user turns the gun about its tip: the tool's rows have a quaternion.
    let (status, session) = send(
        &client,
        Method::POST,
        &agg.url("/api/sessions"),
        Some(serde_json::json!({"name": "pivot"})),
    )
    .await;
    assert_eq!(status, 201, "{session}");
    let id = session["id"].as_i64().expect("id");
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/start"), None).await;
    assert_eq!(status, 201, "{answer}");
    // The pivot run collects for 5 s of the gun turning (time passing on purpose).
    tokio::time::sleep(Duration::from_secs(5)).await;
    let (status, result) = send(&client, Method::POST, &gun("/pivot/stop"), None).await;
    println!("pivot {result}");
    assert_eq!(status, 200, "{result}");
    let (status, stopped) = send(
        &client,
        Method::POST,
        &agg.url(&format!("/api/sessions/{id}/stop")),
        None,
    )
    .await;
    assert_eq!(status, 200, "{stopped}");
    nodes_stop.cancel();
    let _ = n0.await;
    let _ = n1.await;

    // The tip is held at (0, 0, 1.2) m; the TCP sits 16.1 cm from the balls' centroid. The
    // poses come from live fusion of two cameras (each ball several millimetres off live), so
    // the solve is good to about a centimetre (measured: 1.0 cm and 0.9 cm, RMS 14 mm).
    let tip = serde_json::json!([0.0, 0.0, 1.2]);
    assert!(distance(&result["pivot_booth_m"], &tip) < 0.02, "{result}");
    let tcp_from_centroid = distance(&result["tool"]["tcp_tool_m"], &serde_json::json!([0, 0, 0]));
    assert!((tcp_from_centroid - 0.1613).abs() < 0.02, "{result}");
    let rms_m = result["rms_m"].as_f64().expect("rms_m");
    assert!(rms_m < 0.03, "{result}");
    assert!(result["poses"].as_u64().expect("poses") >= 30, "{result}");
    assert_eq!(result["tool"]["pivot_rms_m"], result["rms_m"]);

    // path.csv: the tool's rows carry unit quaternions, the balls' rows none.
    let csv = reqwest::get(agg.url(&format!("/api/sessions/{id}/path.csv")))
        .await
        .expect("GET")
        .text()
        .await
        .expect("text");
    let (_, rows) = parse_csv(&csv);
    let gun_rows: Vec<&Vec<String>> = rows.iter().filter(|r| r[1] == "gun").collect();
    assert!(gun_rows.len() > 60, "{} gun rows", gun_rows.len());
    for r in &gun_rows {
        let q: Vec<f64> = r[5..9]
            .iter()
            .map(|c| c.parse().expect("quaternion cell"))
            .collect();
        let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6, "{r:?}");
    }
    assert!(
        rows.iter()
            .filter(|r| r[1] == "blue")
            .all(|r| r[5].is_empty())
    );
    // The RAPID module is of the tool (with its measured orientation) unless told otherwise.
    let rapid = reqwest::get(agg.url(&format!("/api/sessions/{id}/export?format=rapid")))
        .await
        .expect("GET")
        .text()
        .await
        .expect("text");
    boothcap_formats::rapid::check_rapid(&rapid).unwrap_or_else(|e| panic!("{e}\n{rapid}"));
    assert!(rapid.contains("gun"), "{rapid}");

    // Tools are stored: they come back after a restart; a hand definition replaces one, and
    // a delete removes it.
    agg.stop().await;
    let agg = Aggregator::start(&data, None).await;
    let (_, list) = send(&client, Method::GET, &agg.url("/api/tools"), None).await;
    assert_eq!(list[0]["tool"], serde_json::Value::Null);
    // The same tool, to the last few digits (serde_json's default float parsing may differ
    // from the printed value in the 17th significant digit).
    assert!(
        json_close(&list[0], &result["tool"]),
        "{list} vs {}",
        result["tool"]
    );
    let hand = serde_json::json!({
        "markers": [m("blue", 0.0, 0.0), m("magenta", -0.11, 0.065), m("yellow", -0.11, -0.065)],
        "tcp_tool_m": [0.08, 0.0, -0.05],
    });
    let (status, put) = send(&client, Method::PUT, &agg.url("/api/tools/gun"), Some(hand)).await;
    assert_eq!(status, 200, "{put}");
    assert_eq!(put["tcp_tool_m"], serde_json::json!([0.08, 0.0, -0.05]));
    assert!(put["pivot_rms_m"].is_null());
    let (status, _) = send(&client, Method::DELETE, &agg.url("/api/tools/gun"), None).await;
    assert_eq!(status, 204);
    let listed = json(&agg.url("/api/tools")).await;
    assert_eq!(listed, serde_json::json!([]));
    agg.stop().await;
}

/// Whether two JSON values are equal, numbers within a relative 1e-12.
fn json_close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (
                x.as_f64().unwrap_or(f64::NAN),
                y.as_f64().unwrap_or(f64::NAN),
            );
            (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1e-300)
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| json_close(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| json_close(v, w)))
        }
        _ => a == b,
    }
}

/// The tool's full TCP frame: a spray axis entered over REST turns the TCP frame (z onto the
/// axis), is answered as `tcp_quat_wxyz` and `spray_axis_tool`, survives a restart (stored in
/// its own column), and bad axes are refused naming the field.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tool_keeps_its_spray_axis() {
    use reqwest::Method;
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let agg = Aggregator::start(&data, None).await;
    let client = reqwest::Client::new();
    let m = |name: &str, x: f64, y: f64| serde_json::json!({"marker": name, "tool_m": [x, y, 0.0]});
    let markers = serde_json::json!([
        m("blue", 0.0, 0.0),
        m("magenta", -0.11, 0.065),
        m("yellow", -0.11, -0.065)
    ]);
    // No spray axis: the tool frame's z, identity.
    let (status, plain) = send(
        &client,
        Method::PUT,
        &agg.url("/api/tools/gun"),
        Some(serde_json::json!({"markers": markers, "tcp_tool_m": [0.08, 0.0, -0.05]})),
    )
    .await;
    assert_eq!(status, 200, "{plain}");
    assert_eq!(
        plain["tcp_quat_wxyz"],
        serde_json::json!([1.0, 0.0, 0.0, 0.0])
    );
    assert_eq!(plain["spray_axis_tool"], serde_json::json!([0.0, 0.0, 1.0]));
    // The nozzle sprays along the tool frame's x: a quarter turn about y.
    let (status, put) = send(
        &client,
        Method::PUT,
        &agg.url("/api/tools/gun"),
        Some(serde_json::json!({"markers": markers, "tcp_tool_m": [0.08, 0.0, -0.05], "spray_axis_tool": [2.0, 0.0, 0.0]})),
    )
    .await;
    assert_eq!(status, 200, "{put}");
    let q: Vec<f64> = put["tcp_quat_wxyz"]
        .as_array()
        .expect("quat")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    for (got, want) in q.iter().zip([h, 0.0, h, 0.0]) {
        assert!((got - want).abs() < 1e-12, "{put}");
    }
    let axis: Vec<f64> = put["spray_axis_tool"]
        .as_array()
        .expect("axis")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    for (got, want) in axis.iter().zip([1.0, 0.0, 0.0]) {
        assert!((got - want).abs() < 1e-12, "{put}");
    }
    for (body, want) in [
        (
            serde_json::json!({"markers": markers, "spray_axis_tool": [0.0, 0.0, 0.0]}),
            "spray_axis_tool",
        ),
        (
            serde_json::json!({"markers": markers, "tcp_quat_wxyz": [0.0, 0.0, 0.0, 0.0]}),
            "tcp_quat_wxyz",
        ),
        (
            serde_json::json!({"markers": markers, "tcp_quat_wxyz": [1.0, 0.0, 0.0, 0.0], "spray_axis_tool": [1.0, 0.0, 0.0]}),
            "not both",
        ),
    ] {
        let (status, e) = send(&client, Method::PUT, &agg.url("/api/tools/gun"), Some(body)).await;
        assert_eq!(status, 400, "{e}");
        assert!(e["error"].as_str().unwrap_or("").contains(want), "{e}");
    }
    agg.stop().await;
    let agg = Aggregator::start(&data, None).await;
    let listed = json(&agg.url("/api/tools")).await;
    assert!(json_close(&listed[0], &put), "{listed} vs {put}");
    agg.stop().await;
}
