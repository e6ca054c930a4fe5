//! End to end over REST: `PUT /api/markers` is checked field by field, stored, and pushed to every
//! connected node and to a node that connects later; each node's tracker takes the new spec (its
//! config echo says so, and a spec that cannot see the simulator's ball stops its tracking), and
//! the list survives an aggregator restart.

mod common;

use std::time::Duration;

use common::{Aggregator, json, start_node, wait_nodes};
use serde_json::{Value, json};
use tokio_util::sync::CancellationToken;

async fn put(client: &reqwest::Client, url: &str, body: Value) -> (u16, Value) {
    let r = client.put(url).json(&body).send().await.expect("PUT");
    let status = r.status().as_u16();
    (status, r.json().await.expect("JSON answer"))
}

/// Polls until `check` holds for the answer of `GET url`, or panics after 20 s.
async fn until(url: &str, what: &str, check: impl Fn(&Value) -> bool) -> Value {
    let mut last = Value::Null;
    for _ in 0..400 {
        last = json(url).await;
        if check(&last) {
            return last;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("waited 20 s for {what}; last answer {last:#}");
}

fn node<'a>(nodes: &'a Value, name: &str) -> &'a Value {
    nodes
        .as_array()
        .and_then(|a| a.iter().find(|n| n["name"] == name))
        .unwrap_or(&Value::Null)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn marker_specs_put_over_rest_reach_every_node_tracker() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let agg = Aggregator::start(&data, None).await;
    let stop = CancellationToken::new();
    let _a = start_node("cam1", &agg.ws(), 0, 2, &stop);
    wait_nodes(&agg, 1).await;
    let client = reqwest::Client::new();
    let markers_url = agg.url("/api/markers");

    // Before any list is put, GET reports the node's own markers (from its config echo).
    let before = until(&markers_url, "cam1's config echo", |v| {
        v["nodes"][0]["markers"].is_array()
    })
    .await;
    assert_eq!(before["configured"], false, "{before:#}");
    // The simulator's own spec of its blue ball, as the node tracks it.
    let blue = before["markers"][0].clone();
    assert_eq!(blue["name"], "blue", "{before:#}");
    assert_eq!(before["nodes"][0]["markers"], json!([blue]), "{before:#}");
    let blue_text: boothcap_vision::MarkerSpec =
        serde_json::from_value(blue.clone()).expect("a marker spec");

    // Bad lists are refused with the field named, and change nothing.
    for (body, want) in [
        (json!([]), "at least one marker"),
        (
            json!([{"name": "blue", "hue": [100, 200], "sat": [0, 255], "val": [0, 255]}]),
            "markers[0].hue",
        ),
        (
            json!([{"name": "blue", "hue": [100, 130], "sat": [200, 100], "val": [0, 255]}]),
            "markers[0].sat",
        ),
        (
            json!([blue.clone(), {"name": "g", "hue": [40, 80], "sat": [0, 255], "val": [0, 255], "radius_m": 0}]),
            "markers[1].radius_m",
        ),
        (json!({"markers": "blue"}), "field `markers`"),
    ] {
        let (status, answer) = put(&client, &markers_url, body.clone()).await;
        assert_eq!(status, 400, "{body} → {answer}");
        let error = answer["error"].as_str().expect("error text");
        assert!(error.contains(want), "{body}: {error:?} should name {want}");
    }
    let r = client
        .put(&markers_url)
        .body("not json")
        .header("content-type", "application/json")
        .send()
        .await
        .expect("PUT");
    assert_eq!(r.status().as_u16(), 400);
    assert_eq!(json(&markers_url).await["configured"], false);

    // A hue range that excludes the blue ball: the node takes it, echoes it, and loses the ball.
    let blind = json!([{"name": "blue", "hue": [0, 10], "sat": [100, 255], "val": [80, 255], "radius_m": 0.02}]);
    let (status, answer) = put(&client, &markers_url, blind.clone()).await;
    assert_eq!(status, 200, "{answer}");
    assert_eq!(answer["configured"], true);
    assert_eq!(answer["markers"], blind);
    let applied = until(&markers_url, "cam1 to echo the blind spec", |v| {
        v["nodes"][0]["applied"] == true
    })
    .await;
    assert_eq!(applied["nodes"][0]["markers"], blind, "{applied:#}");
    until(&agg.url("/api/nodes"), "cam1 to lose the ball", |v| {
        node(v, "cam1")["tracking"] == false
    })
    .await;
    assert!(
        data.join("markers.json").is_file(),
        "the list is kept in the data dir"
    );

    // Back to the ball's colour, plus a second marker: tracking resumes, both are echoed.
    let two = json!({"markers": [blue_text.to_string(), "name=spare,h=40..80,s=100..255,v=80..255,radius_m=0.03"]});
    let (status, answer) = put(&client, &markers_url, two).await;
    assert_eq!(status, 200, "{answer}");
    assert_eq!(answer["markers"][0], blue);
    assert_eq!(answer["markers"][1]["name"], "spare");
    until(&agg.url("/api/nodes"), "cam1 to see the ball again", |v| {
        let n = node(v, "cam1");
        n["tracking"] == true && n["markers"] == json!(["blue", "spare"])
    })
    .await;

    // A node that connects later gets the list too.
    let _b = start_node("cam2", &agg.ws(), 1, 2, &stop);
    let later = until(&markers_url, "cam2 to take the list", |v| {
        node(&v["nodes"], "cam2")["applied"] == true
    })
    .await;
    assert_eq!(
        node(&later["nodes"], "cam2")["markers"][1]["radius_m"],
        0.03,
        "{later:#}"
    );

    // The list survives a restart of the aggregator.
    stop.cancel();
    agg.stop().await;
    let agg = Aggregator::start(&data, None).await;
    let after = json(&agg.url("/api/markers")).await;
    assert_eq!(after["configured"], true, "{after:#}");
    assert_eq!(after["markers"][1]["name"], "spare");
    agg.stop().await;
}
