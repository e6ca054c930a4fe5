//! Bad input of every kind gets a clear error and leaves the aggregator serving: malformed
//! ingest messages (close reasons), bad REST bodies and paths (`{"error": ...}`), and requests
//! without the token.

mod common;

use common::Aggregator;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const HELLO: &str = r#"{"type":"hello","protocol":"1.0","node":"cam9","camera":{"model":"t","width":640,"height":480,"fx":525,"fy":525,"cx":319.5,"cy":239.5,"depth_registered":true},"markers":["blue"]}"#;

/// Opens an ingest socket, sends `messages` in order, and returns the close reason.
async fn close_reason(agg: &Aggregator, messages: Vec<Message>) -> String {
    let url = format!("{}/ws/ingest", agg.ws());
    let (mut ws, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("connect");
    for m in messages {
        // The server may close before every message is sent; later sends may fail.
        let _ = ws.send(m).await;
    }
    loop {
        match tokio::time::timeout(std::time::Duration::from_secs(5), ws.next())
            .await
            .expect("server answers within 5 s")
        {
            Some(Ok(Message::Close(Some(frame)))) => return frame.reason.to_string(),
            Some(Ok(Message::Close(None))) | None => return String::new(),
            Some(Ok(_)) => continue,
            Some(Err(e)) => return format!("error: {e}"),
        }
    }
}

fn check(reason: &str, expected: &str) {
    assert!(
        reason.contains(expected),
        "close reason {reason:?} should contain {expected:?}"
    );
}

#[tokio::test]
async fn malformed_ingest_messages_close_with_a_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let text = |s: &str| Message::text(s.to_owned());

    check(
        &close_reason(&agg, vec![text("not json")]).await,
        "invalid control message",
    );
    check(
        &close_reason(&agg, vec![Message::binary(vec![1, 2, 3])]).await,
        "expected a hello message first",
    );
    check(
        &close_reason(&agg, vec![text(&HELLO.replace("\"1.0\"", "\"2.0\""))]).await,
        "protocol version 2.0 not supported",
    );
    check(
        &close_reason(&agg, vec![text(&HELLO.replace("cam9", "cam 9"))]).await,
        "may hold only letters",
    );
    check(
        &close_reason(&agg, vec![text(&HELLO.replace("\"fx\":525", "\"fx\":-1"))]).await,
        "intrinsics",
    );
    check(
        &close_reason(&agg, vec![text(r#"{"type":"ping","id":1,"t_agg_ns":0}"#)]).await,
        "expected a hello message first",
    );
    // After a valid hello: garbage, truncated, wrong-version and unknown-kind binary data.
    let batch = boothcap_protocol::Data::Markers(boothcap_protocol::MarkerBatch {
        seq: 1,
        t_capture_ns: 0,
        markers: vec![],
    })
    .encode();
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (b"garbage!".to_vec(), "bad magic"),
        (batch[..10].to_vec(), "too short"),
        (
            {
                let mut b = batch.clone();
                b[2] = 9;
                b
            },
            "version 9 not supported",
        ),
        (
            {
                let mut b = batch.clone();
                b[3] = 77;
                b
            },
            "unknown message kind 77",
        ),
    ];
    for (bytes, expected) in cases {
        let reason = close_reason(&agg, vec![text(HELLO), Message::binary(bytes)]).await;
        check(&reason, "bad data message");
        check(&reason, expected);
    }
    check(
        &close_reason(&agg, vec![text(HELLO), text(HELLO)]).await,
        "hello sent twice",
    );
    // An oversized message is refused by the WebSocket layer without harming the server.
    let huge = vec![0u8; boothcap_protocol::MAX_MESSAGE_BYTES + 1024];
    let _ = close_reason(&agg, vec![text(HELLO), Message::binary(huge)]).await;

    // Still serving, and a well-behaved hello is welcomed.
    assert!(
        reqwest::get(agg.url("/healthz"))
            .await
            .expect("GET")
            .status()
            .is_success()
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("{}/ws/ingest", agg.ws()))
        .await
        .expect("connect");
    ws.send(text(HELLO)).await.expect("send");
    let first = ws.next().await.expect("message").expect("ok");
    assert!(first.to_text().expect("text").contains("\"welcome\""));
    agg.stop().await;
}

async fn error_of(resp: reqwest::Response, status: u16, expected: &str) {
    assert_eq!(resp.status().as_u16(), status);
    let body: serde_json::Value = resp.json().await.expect("JSON error body");
    let msg = body["error"].as_str().expect("error string");
    assert!(
        msg.contains(expected),
        "error {msg:?} should contain {expected:?}"
    );
}

#[tokio::test]
async fn bad_rest_requests_get_json_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let c = reqwest::Client::new();
    let post = |body: &'static str| {
        c.post(agg.url("/api/sessions"))
            .header("content-type", "application/json")
            .body(body)
    };
    error_of(
        post("{").send().await.expect("send"),
        400,
        "invalid request body",
    )
    .await;
    error_of(
        post(r#"{"nam":"x"}"#).send().await.expect("send"),
        400,
        "unknown field `nam`",
    )
    .await;
    error_of(
        post(r#"{"name":5}"#).send().await.expect("send"),
        400,
        "invalid type",
    )
    .await;
    error_of(
        post(r#"{"name":"  "}"#).send().await.expect("send"),
        400,
        "`name` must not be empty",
    )
    .await;
    error_of(
        c.post(agg.url("/api/sessions"))
            .body(r#"{"name":"x"}"#)
            .send()
            .await
            .expect("send"),
        415,
        "Content-Type",
    )
    .await;
    let big = format!(r#"{{"name":"x","notes":"{}"}}"#, "n".repeat(100_000));
    let resp = c
        .post(agg.url("/api/sessions"))
        .header("content-type", "application/json")
        .body(big)
        .send()
        .await
        .expect("send");
    assert_eq!(resp.status().as_u16(), 413);
    error_of(
        c.get(agg.url("/api/sessions/abc"))
            .send()
            .await
            .expect("send"),
        400,
        "invalid path",
    )
    .await;
    error_of(
        c.get(agg.url("/api/sessions/999"))
            .send()
            .await
            .expect("send"),
        404,
        "no session 999",
    )
    .await;
    error_of(
        c.get(agg.url("/api/sessions/999/path.csv"))
            .send()
            .await
            .expect("send"),
        404,
        "no session",
    )
    .await;

    // One recording at a time; a recording cannot be deleted.
    let first = post(r#"{"name":"one"}"#).send().await.expect("send");
    assert_eq!(first.status().as_u16(), 201);
    let id = first.json::<serde_json::Value>().await.expect("json")["id"]
        .as_i64()
        .expect("id");
    error_of(
        post(r#"{"name":"two"}"#).send().await.expect("send"),
        409,
        "is recording",
    )
    .await;
    error_of(
        c.delete(agg.url(&format!("/api/sessions/{id}")))
            .send()
            .await
            .expect("send"),
        409,
        "stop it first",
    )
    .await;
    let stop = c
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("send");
    assert_eq!(stop.status().as_u16(), 200);
    let del = c
        .delete(agg.url(&format!("/api/sessions/{id}")))
        .send()
        .await
        .expect("send");
    assert_eq!(del.status().as_u16(), 204);
    error_of(
        c.get(agg.url(&format!("/api/sessions/{id}")))
            .send()
            .await
            .expect("send"),
        404,
        "no session",
    )
    .await;
    // The robot-frame solve's query is strict and answers JSON errors.
    for (query, expected) in [
        ("force=maybe", "query `force` must be true or false"),
        ("forse=true", "unknown query parameter `forse`"),
    ] {
        error_of(
            c.post(agg.url(&format!("/api/calibrations/robot/solve?{query}")))
                .header("x-boothcap", "1")
                .send()
                .await
                .expect("send"),
            400,
            expected,
        )
        .await;
    }
    assert!(
        c.get(agg.url("/healthz"))
            .send()
            .await
            .expect("send")
            .status()
            .is_success()
    );
    agg.stop().await;
}

#[tokio::test]
async fn token_guards_every_api_and_ws_route() {
    const TOKEN: &str = "s3cret-bad-input-token";
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), Some(TOKEN)).await;
    let c = reqwest::Client::new();
    let routes = [
        ("GET", "/api/nodes"),
        ("GET", "/api/nodes/cam1/preview.jpg"),
        ("GET", "/api/sessions"),
        ("POST", "/api/sessions"),
        ("GET", "/api/sessions/1"),
        ("DELETE", "/api/sessions/1"),
        ("POST", "/api/sessions/1/stop"),
        ("POST", "/api/sessions/1/refuse"),
        ("GET", "/api/sessions/1/path.csv"),
        ("GET", "/ws/ingest"),
        ("GET", "/ws/live"),
        ("GET", "/api/no/such/route"),
    ];
    // Wrong tokens count against this address (10 a minute, then 429), so only the first
    // routes get one; no token, or the token without "Bearer ", on every route.
    let wrong_budget = boothcap_aggregator::access::MAX_FAILURES - 2;
    for (i, (method, path)) in routes.into_iter().enumerate() {
        let m = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
        let mut auths = vec![None, Some(TOKEN)];
        if i < wrong_budget {
            auths.push(Some("Bearer wrong"));
        }
        for auth in auths {
            let mut req = c.request(m.clone(), agg.url(path));
            if let Some(a) = auth {
                req = req.header("authorization", a);
            }
            let resp = req.send().await.expect("send");
            assert_eq!(resp.status().as_u16(), 401, "{method} {path} with {auth:?}");
        }
    }
    // The right token passes, by header or by the login cookie.
    let ok = c
        .get(agg.url("/api/nodes"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .expect("send");
    assert_eq!(ok.status().as_u16(), 200);
    error_of(
        c.post(agg.url("/api/login"))
            .json(&serde_json::json!({"token": "nope"}))
            .send()
            .await
            .expect("send"),
        401,
        "wrong token",
    )
    .await;
    let login = c
        .post(agg.url("/api/login"))
        .json(&serde_json::json!({"token": TOKEN}))
        .send()
        .await
        .expect("send");
    assert_eq!(login.status().as_u16(), 204);
    let cookie = login
        .headers()
        .get("set-cookie")
        .expect("cookie")
        .to_str()
        .expect("ascii")
        .to_owned();
    assert!(
        cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"),
        "{cookie}"
    );
    let pair = cookie.split(';').next().expect("pair").to_owned();
    let with_cookie = c
        .get(agg.url("/api/sessions"))
        .header("cookie", pair)
        .send()
        .await
        .expect("send");
    assert_eq!(with_cookie.status().as_u16(), 200);
    // A node with the token is welcomed over a real WebSocket.
    let mut req = format!("{}/ws/ingest", agg.ws())
        .into_client_request()
        .expect("request");
    req.headers_mut().insert(
        "authorization",
        format!("Bearer {TOKEN}").parse().expect("header"),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("connect with token");
    ws.send(Message::text(HELLO.to_owned()))
        .await
        .expect("send");
    let first = ws.next().await.expect("message").expect("ok");
    assert!(first.to_text().expect("text").contains("\"welcome\""));
    // Open routes stay open.
    assert!(
        c.get(agg.url("/healthz"))
            .send()
            .await
            .expect("send")
            .status()
            .is_success()
    );
    assert!(
        c.get(agg.url("/"))
            .send()
            .await
            .expect("send")
            .status()
            .is_success()
    );
    agg.stop().await;
}

#[tokio::test]
async fn refuses_non_loopback_without_token() {
    let dir = tempfile::tempdir().expect("tempdir");
    let listener = tokio::net::TcpListener::bind("0.0.0.0:0")
        .await
        .expect("bind");
    let config = boothcap_aggregator::Config::new(dir.path().to_path_buf());
    let err =
        boothcap_aggregator::run(config, listener, tokio_util::sync::CancellationToken::new())
            .await
            .expect_err("must refuse");
    assert!(err.to_string().contains("without a token"), "{err}");
}
