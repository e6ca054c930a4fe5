//! End to end: tools (rigid bodies) over `/api/tools` against a real aggregator and SQLite file,
//! with two simulated nodes of `scenarios/pivot.toml` (a gun of three balls turned about its
//! fixed nozzle tip) over real WebSockets. Bad bodies are refused naming the field; a tool
//! defined from the balls' current fused positions gets a pose per grid tick (quaternion
//! columns in `path.csv`); its pivot calibration finds the fixed tip; tools survive a restart.

mod common;

use std::time::Duration;

use common::{Aggregator, json, parse_csv, wait_nodes};
use tokio_util::sync::CancellationToken;

/// A simulated node of `scenarios/{scenario}.toml`'s camera `index`.
fn scenario_node(
    scenario: &str,
    name: &str,
    url: &str,
    index: usize,
    stop: &CancellationToken,
) -> tokio::task::JoinHandle<Result<(), boothcap_node::NodeError>> {
    let file = format!("{}/scenarios/{scenario}.toml", env!("CARGO_MANIFEST_DIR"));
    let options = boothcap_node::NodeOptions::new(name, url, &format!("sim-file:{file}:{index}"));
    tokio::spawn(boothcap_node::run(options, stop.clone()))
}

/// Defines tool `gun` from its three balls' fused positions, once all three are fused.
async fn define_gun(client: &reqwest::Client, define_url: &str) -> serde_json::Value {
    common::wait_until(
        "the gun's three balls to be fused",
        Duration::from_secs(30),
        || async {
            let (status, answer) = send(
                client,
                reqwest::Method::POST,
                define_url,
                Some(serde_json::json!({"markers": ["blue", "magenta", "yellow"]})),
            )
            .await;
            assert!(status == 200 || status == 422, "{status}: {answer}");
            (status == 200).then_some(answer)
        },
    )
    .await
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
    let n0 = scenario_node("pivot", "cam0", &agg.ws(), 0, &nodes_stop);
    let n1 = scenario_node("pivot", "cam1", &agg.ws(), 1, &nodes_stop);
    wait_nodes(&agg, 2).await;

    // Define it from where its balls are now (once all three are fused): the tool frame's
    // origin is their centroid.
    let defined = define_gun(&client, &gun("/define")).await;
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

/// The tool's full TCP frame: a spray axis entered over REST (as a direction, or by two of the
/// gun's markers) turns the TCP frame (z onto the axis), is answered as `tcp_quat_wxyz` and
/// `spray_axis_tool`, survives a restart (stored in its own column), and bad axes are refused
/// naming the field.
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
            "give one of",
        ),
        (
            serde_json::json!({"markers": markers, "spray_axis_tool": [1.0, 0.0, 0.0], "spray_axis_markers": ["magenta", "blue"]}),
            "give one of",
        ),
        (
            serde_json::json!({"markers": markers, "spray_axis_markers": ["red", "blue"]}),
            "no marker \"red\"; its markers are blue, magenta, yellow",
        ),
        (
            serde_json::json!({"markers": markers, "spray_axis_markers": ["blue", "blue"]}),
            "the same marker",
        ),
        (
            serde_json::json!({"markers": markers, "spray_axis_markers": ["blue"]}),
            "spray_axis_markers",
        ),
    ] {
        let (status, e) = send(&client, Method::PUT, &agg.url("/api/tools/gun"), Some(body)).await;
        assert_eq!(status, 400, "{e}");
        assert!(e["error"].as_str().unwrap_or("").contains(want), "{e}");
    }
    // The spray axis by the gun's marker geometry: from magenta towards blue (two markers on the
    // nozzle's axis), on a second tool.
    let (status, by_markers) = send(
        &client,
        Method::PUT,
        &agg.url("/api/tools/nozzle"),
        Some(serde_json::json!({"markers": markers, "spray_axis_markers": ["magenta", "blue"]})),
    )
    .await;
    assert_eq!(status, 200, "{by_markers}");
    let n = (0.11f64 * 0.11 + 0.065 * 0.065).sqrt();
    let axis: Vec<f64> = by_markers["spray_axis_tool"]
        .as_array()
        .expect("axis")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    for (got, want) in axis.iter().zip([0.11 / n, -0.065 / n, 0.0]) {
        assert!((got - want).abs() < 1e-12, "{by_markers}");
    }
    agg.stop().await;
    let agg = Aggregator::start(&data, None).await;
    let listed = json(&agg.url("/api/tools")).await;
    let named = |name: &str| {
        listed
            .as_array()
            .and_then(|l| l.iter().find(|t| t["name"] == name))
            .cloned()
            .unwrap_or_else(|| panic!("{name} not in {listed}"))
    };
    assert!(json_close(&named("gun"), &put), "{listed} vs {put}");
    assert!(
        json_close(&named("nozzle"), &by_markers),
        "{listed} vs {by_markers}"
    );
    agg.stop().await;
}

/// The aim step: two cameras see the gun of `scenarios/aim.toml` kept aimed at (0, 0, 1.2) m
/// with its nozzle 14° below the markers' x axis; with the TCP entered (as from the gun's
/// drawing: the scenario's, carried into the frame `…/define` makes from the live balls), the
/// aim run finds the spray axis and the aimed-at point.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_aim_run_finds_the_spray_axis() {
    use boothcap_geometry::math::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
    use reqwest::Method;
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(&dir.path().join("data"), None).await;
    let client = reqwest::Client::new();
    let gun = |rest: &str| agg.url(&format!("/api/tools/gun{rest}"));
    let stop = CancellationToken::new();
    let nodes: Vec<_> = (0..2)
        .map(|i| scenario_node("aim", &format!("cam{i}"), &agg.ws(), i, &stop))
        .collect();
    wait_nodes(&agg, 2).await;
    let defined = define_gun(&client, &gun("/define")).await;
    // The scenario's tool frame onto the defined one, by the three balls.
    let scenario_m = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(-0.11, 0.065, -0.01),
        Point3::new(-0.11, -0.065, 0.01),
    ];
    let markers = defined["markers"].as_array().expect("markers");
    let defined_m: Vec<Point3<f64>> = markers
        .iter()
        .map(|m| {
            let v: [f64; 3] = serde_json::from_value(m["tool_m"].clone()).expect("tool_m");
            Point3::from(v)
        })
        .collect();
    let t = boothcap_geometry::rigid::umeyama(&scenario_m, &defined_m, false).expect("fit");
    let defined_from_scenario = Isometry3::from_parts(
        Translation3::from(t.translation),
        UnitQuaternion::from_rotation_matrix(&t.rotation),
    );
    let tcp = defined_from_scenario * Point3::new(0.08, 0.0, -0.05);
    let true_axis = defined_from_scenario.rotation * Vector3::new(0.97, 0.0, -0.24).normalize();
    let (status, tool) = send(
        &client,
        Method::PUT,
        &gun(""),
        Some(serde_json::json!({
            "markers": defined["markers"],
            "tcp_tool_m": [tcp.x, tcp.y, tcp.z],
        })),
    )
    .await;
    assert_eq!(status, 200, "{tool}");
    // Refusals: no run to stop; one run at a time, named.
    let (status, answer) = send(&client, Method::POST, &gun("/aim/stop"), None).await;
    assert_eq!(status, 409, "{answer}");
    let (status, answer) = send(&client, Method::POST, &gun("/aim/start"), None).await;
    assert_eq!(
        (status, &answer["kind"]),
        (201, &serde_json::json!("aim")),
        "{answer}"
    );
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/start"), None).await;
    assert_eq!(status, 409, "{answer}");
    assert!(
        answer["error"]
            .as_str()
            .unwrap_or_default()
            .contains("an aim calibration"),
        "{answer}"
    );
    let (status, answer) = send(&client, Method::POST, &gun("/pivot/stop"), None).await;
    assert_eq!(status, 409, "the aim run is no pivot run: {answer}");
    // The aim run collects for 6 s of the gun moving (time passing on purpose).
    tokio::time::sleep(Duration::from_secs(6)).await;
    let (status, result) = send(&client, Method::POST, &gun("/aim/stop"), None).await;
    println!("aim {result}");
    assert_eq!(status, 200, "{result}");
    stop.cancel();
    for n in nodes {
        let _ = n.await;
    }
    let axis: [f64; 3] = serde_json::from_value(result["spray_axis_tool"].clone()).expect("axis");
    let axis = Vector3::from(axis);
    let error_deg = axis.angle(&true_axis).to_degrees();
    let target = distance(
        &result["target_booth_m"],
        &serde_json::json!([0.0, 0.0, 1.2]),
    );
    println!(
        "spray axis {error_deg:.2}° off the truth; aimed-at point {:.1} mm off",
        target * 1e3
    );
    // Measured over 14 runs: 0.12–0.64° and 0.1–3.9 mm (about 178 poses, bad ones trimmed;
    // untrimmed, 0.16–1.58°).
    assert!(error_deg < 1.0, "{error_deg}°: {result}");
    assert!(target < 0.01, "{target} m: {result}");
    let stand_off: [f64; 2] = serde_json::from_value(result["stand_off_m"].clone()).expect("range");
    assert!(stand_off[0] > 0.22 && stand_off[1] < 0.38, "{result}");
    // The tool now carries it: its TCP frame's z is the axis found.
    let stored: [f64; 3] =
        serde_json::from_value(result["tool"]["spray_axis_tool"].clone()).expect("stored");
    assert!((Vector3::from(stored) - axis).norm() < 1e-9, "{result}");
    agg.stop().await;
}
