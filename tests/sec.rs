//! Security: attacks from issue 16 replayed against a real aggregator on 127.0.0.1:0 (real
//! WebSocket, real SQLite), each asserting it now fails: forged sequence numbers, capture and
//! pong times off the clock, hostile marker names, memory held per peer, huge exports.

mod common;

use std::time::Duration;

use boothcap_protocol::{Data, MarkerBatch, MarkerSample};
use common::{Aggregator, json, start_node, wait_nodes};
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use tokio_util::sync::CancellationToken;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn now_ns() -> i64 {
    boothcap_aggregator::now_ns()
}

fn hello(node: &str, boot_id: Option<&str>) -> String {
    let boot = boot_id
        .map(|b| format!(r#","boot_id":"{b}""#))
        .unwrap_or_default();
    format!(
        r#"{{"type":"hello","protocol":"1.1","node":"{node}","camera":{{"model":"t","width":640,"height":480,"fx":525,"fy":525,"cx":319.5,"cy":239.5,"depth_registered":true}},"markers":["blue"]{boot}}}"#
    )
}

/// A hand-driven node: hello, welcome, clock sync with pongs in `clock_ns`.
struct Fake {
    ws: Ws,
    welcome: Value,
}

impl Fake {
    async fn connect(agg: &Aggregator, hello_json: &str) -> Self {
        Self::connect_to(&agg.ws(), hello_json).await
    }

    async fn connect_to(ws_base: &str, hello_json: &str) -> Self {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("{ws_base}/ws/ingest"))
            .await
            .expect("connect");
        ws.send(Message::text(hello_json.to_owned()))
            .await
            .expect("hello");
        let first = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("a welcome within 5 s")
            .expect("welcome")
            .expect("ok");
        let welcome: Value = serde_json::from_str(first.to_text().expect("text")).expect("json");
        assert_eq!(welcome["type"], "welcome", "{welcome}");
        Self { ws, welcome }
    }

    /// Answers the first ping with the node's clock `offset_ns` ahead of ours.
    async fn sync(&mut self, offset_ns: i64) {
        loop {
            let m = tokio::time::timeout(Duration::from_secs(5), self.ws.next())
                .await
                .expect("a ping within 5 s")
                .expect("open")
                .expect("ok");
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).expect("json");
                if v["type"] == "ping" {
                    let pong = serde_json::json!({"type": "pong", "id": v["id"],
                        "t_agg_ns": v["t_agg_ns"], "t_node_ns": now_ns() + offset_ns});
                    self.ws
                        .send(Message::text(pong.to_string()))
                        .await
                        .expect("pong");
                    return;
                }
            }
        }
    }

    async fn cloud(&mut self, seq: u64, points: usize) {
        let cloud = boothcap_protocol::CloudMsg::quantise(
            seq,
            now_ns(),
            0.001,
            (0..points).map(|i| {
                let f = i as f32 * 1e-4;
                ([f.sin(), f.cos(), 1.0 + f.fract()], [200, 10, 10])
            }),
        );
        let _ = self
            .ws
            .send(Message::binary(Data::Cloud(cloud).encode()))
            .await;
    }

    async fn batch(&mut self, seq: u64, t_capture_ns: i64, marker: &str) {
        let bytes = Data::Markers(MarkerBatch {
            seq,
            t_capture_ns,
            markers: vec![MarkerSample {
                name: marker.to_owned(),
                flags: 0,
                u_px: 320.0,
                v_px: 240.0,
                area_px: 50,
                position_m: [0.1, 0.2, 1.5],
                sigma_m: [0.002, 0.002, 0.004],
                t_offset_ns: 0,
            }],
        })
        .encode();
        let _ = self.ws.send(Message::binary(bytes)).await;
    }

    /// The next ack (`Ok(seq)`) or the close reason (`Err(reason)`), answering pings meanwhile.
    async fn outcome(&mut self) -> Result<u64, String> {
        loop {
            let m = tokio::time::timeout(Duration::from_secs(5), self.ws.next())
                .await
                .expect("an answer within 5 s");
            match m {
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(&t).expect("json");
                    match v["type"].as_str() {
                        Some("ack") => return Ok(v["seq"].as_u64().expect("seq")),
                        Some("ping") => {
                            let pong = serde_json::json!({"type": "pong", "id": v["id"],
                                "t_agg_ns": v["t_agg_ns"], "t_node_ns": now_ns()});
                            let _ = self.ws.send(Message::text(pong.to_string())).await;
                        }
                        _ => {}
                    }
                }
                Some(Ok(Message::Close(frame))) => {
                    return Err(frame.map(|f| f.reason.to_string()).unwrap_or_default());
                }
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(format!("error: {e}")),
                None => return Err("closed without a reason".into()),
            }
        }
    }

    /// Acks until `seq` is acknowledged (acks are cumulative), or the close reason.
    async fn acked(&mut self, seq: u64) -> Result<u64, String> {
        loop {
            let got = self.outcome().await?;
            if got >= seq {
                return Ok(got);
            }
        }
    }
}

fn node<'a>(nodes: &'a Value, name: &str) -> &'a Value {
    nodes
        .as_array()
        .expect("array")
        .iter()
        .find(|n| n["name"] == name)
        .unwrap_or_else(|| panic!("no node {name} in {nodes}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_far_ahead_sequence_numbers_are_refused_per_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let t = now_ns;

    // The real run r1 of cam1 streams 1000, 1001.
    let mut real = Fake::connect(&agg, &hello("cam1", Some("r1"))).await;
    assert_eq!(real.welcome["durable_seq"], Value::Null);
    real.sync(0).await;
    real.batch(1000, t(), "blue").await;
    real.batch(1001, t(), "blue").await;
    assert_eq!(real.acked(1001).await, Ok(1001));

    // A batch of the same run at 2^63 - 1 is refused with a reason and the connection closed.
    real.batch(i64::MAX as u64, t(), "blue").await;
    let reason = real.outcome().await.expect_err("closed");
    assert!(
        reason.contains("ahead of the last accepted 1001"),
        "{reason}"
    );
    // So is "now in µs", the other forgery of the issue.
    let mut forger = Fake::connect(&agg, &hello("cam1", Some("r1"))).await;
    assert_eq!(forger.welcome["durable_seq"], 1001);
    forger.sync(0).await;
    forger.batch((t() / 1_000) as u64, t(), "blue").await;
    let reason = forger.outcome().await.expect_err("closed");
    assert!(reason.contains("more than the"), "{reason}");

    // A forger with a made-up run gets its own high-water mark, which r1 never sees.
    let mut forger = Fake::connect(&agg, &hello("cam1", Some("evil"))).await;
    forger.sync(0).await;
    forger.batch(i64::MAX as u64, t(), "blue").await;
    assert_eq!(forger.acked(i64::MAX as u64).await, Ok(i64::MAX as u64));
    drop(forger);
    // A 1.0 hello (no boot id) cannot store 2^63 - 1 either.
    let mut legacy = Fake::connect(&agg, &hello("cam1", None)).await;
    legacy.sync(0).await;
    legacy.batch(i64::MAX as u64, t(), "blue").await;
    let reason = legacy.outcome().await.expect_err("closed");
    assert!(reason.contains("past the time now in µs"), "{reason}");

    let nodes = json(&agg.url("/api/nodes")).await;
    let refused = &node(&nodes, "cam1")["refused"];
    assert_eq!(refused["seq"], 3, "{refused}");

    // The real run goes on where it was, also after an aggregator restart.
    let mut real = Fake::connect(&agg, &hello("cam1", Some("r1"))).await;
    assert_eq!(real.welcome["durable_seq"], 1001);
    real.sync(0).await;
    real.batch(1002, t(), "blue").await;
    assert_eq!(real.acked(1002).await, Ok(1002));
    drop(real);
    agg.stop().await;
    let agg = Aggregator::start(dir.path(), None).await;
    let mut real = Fake::connect(&agg, &hello("cam1", Some("r1"))).await;
    assert_eq!(real.welcome["durable_seq"], 1002);
    real.sync(0).await;
    // A node away for a while may have dropped part of its backlog: a modest jump is fine.
    real.batch(1002 + 5_000, t(), "blue").await;
    assert_eq!(real.acked(6002).await, Ok(6002));
    agg.stop().await;
}

/// Polls until cam1 shows `fps` over 10 with its frame count past `frames`.
async fn streaming_past(agg: &Aggregator, frames: u64) -> u64 {
    for _ in 0..200 {
        let nodes = json(&agg.url("/api/nodes")).await;
        let n = node(&nodes, "cam1");
        let f = n["frames"].as_u64().expect("frames");
        if n["connected"] == true && n["fps"].as_f64() > Some(10.0) && f > frames + 30 {
            return f;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!(
        "cam1 stopped streaming: {}",
        json(&agg.url("/api/nodes")).await
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_node_keeps_streaming_after_forged_batches_and_a_restart_of_both() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let stop = CancellationToken::new();
    let node_task = start_node("cam1", &agg.ws(), 0, 1, &stop);
    wait_nodes(&agg, 1).await;
    let frames = streaming_past(&agg, 0).await;

    // Forged batches under the node's name: 2^63 - 1 and "now in µs", with a made-up run and
    // without a boot id. Each forger takes the name over for a moment (tokens per node are a
    // later item); whatever happens to it, the real node must be streaming again afterwards.
    for (boot, seq) in [
        (Some("evil"), i64::MAX as u64),
        (Some("evil2"), (now_ns() / 1_000) as u64 + 1_000_000_000),
        (None, i64::MAX as u64),
    ] {
        let mut forger = Fake::connect(&agg, &hello("cam1", boot)).await;
        forger.sync(0).await;
        forger.batch(seq, now_ns(), "blue").await;
        let _ = forger.outcome().await;
    }
    let frames = streaming_past(&agg, frames).await;

    // Restart both processes' worth of state: the aggregator on the same data dir, a new node.
    stop.cancel();
    let _ = node_task.await;
    agg.stop().await;
    let agg = Aggregator::start(dir.path(), None).await;
    let stop = CancellationToken::new();
    let node_task = start_node("cam1", &agg.ws(), 0, 1, &stop);
    wait_nodes(&agg, 1).await;
    // The registry starts empty after a restart: count from zero.
    let _ = frames;
    streaming_past(&agg, 0).await;
    stop.cancel();
    let _ = node_task.await;
    agg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn capture_and_pong_times_off_the_clock_are_refused_and_counted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let mut fake = Fake::connect(&agg, &hello("cam2", Some("r1"))).await;
    fake.sync(0).await;
    fake.batch(1, now_ns(), "blue").await;
    assert_eq!(fake.acked(1).await, Ok(1));
    // 20 s and 10^6 s ahead, i64::MAX and i64::MIN: refused (acknowledged, so never resent).
    let ahead = [
        now_ns() + 20_000_000_000,
        now_ns() + 1_000_000_000_000_000,
        i64::MAX,
        i64::MIN,
    ];
    for (i, t) in ahead.iter().enumerate() {
        fake.batch(2 + i as u64, *t, "blue").await;
    }
    assert_eq!(fake.acked(5).await, Ok(5));
    let nodes = json(&agg.url("/api/nodes")).await;
    let n = node(&nodes, "cam2");
    assert_eq!(n["refused"]["time"], 4, "{n}");
    assert!(
        n["refused"]["last"]
            .as_str()
            .is_some_and(|l| l.contains("marker batch 5")),
        "{n}"
    );
    // The latency shown comes from accepted batches only (it was -3e12 ms with i64::MIN).
    assert!(
        n["latency_ms"].as_f64().is_some_and(|l| l.abs() < 1_000.0),
        "{n}"
    );
    // A batch on time still goes through.
    fake.batch(6, now_ns(), "blue").await;
    assert_eq!(fake.acked(6).await, Ok(6));

    // A pong that moves the node's clock by 20 s is refused and counted; the estimate stands.
    let offset_before = n["clock_offset_ms"].as_f64().expect("offset");
    fake.sync(20_000_000_000).await;
    fake.batch(7, now_ns(), "blue").await;
    assert_eq!(fake.acked(7).await, Ok(7));
    let nodes = json(&agg.url("/api/nodes")).await;
    let n = node(&nodes, "cam2");
    assert!(n["refused"]["pongs"].as_u64() >= Some(1), "{n}");
    let offset = n["clock_offset_ms"].as_f64().expect("offset");
    assert!(
        (offset - offset_before).abs() < 1_000.0,
        "{offset} vs {offset_before}"
    );
    assert_eq!(
        n["refused"]["time"], 4,
        "batch 7 mapped with the old estimate: {n}"
    );
    agg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn marker_names_that_would_forge_csv_cells_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    for (i, name) in [
        "=HYPERLINK(\"http://evil\")",
        "@SUM(A1)",
        "blue\n9,evil",
        "-1+2",
    ]
    .iter()
    .enumerate()
    {
        let mut fake = Fake::connect(&agg, &hello("cam3", Some(&format!("r{i}")))).await;
        fake.sync(0).await;
        fake.batch(1, now_ns(), name).await;
        let reason = fake.outcome().await.expect_err("closed");
        assert!(
            reason.contains("bad data message") && reason.contains("marker name"),
            "{name:?}: {reason}"
        );
    }
    // The same names in a hello are refused too.
    let bad = hello("cam3", None).replace(r#"["blue"]"#, r#"["@SUM(A1)"]"#);
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("{}/ws/ingest", agg.ws()))
        .await
        .expect("connect");
    ws.send(Message::text(bad)).await.expect("send");
    let reason = match ws.next().await {
        Some(Ok(Message::Close(Some(f)))) => f.reason.to_string(),
        other => panic!("expected a close, got {other:?}"),
    };
    assert!(reason.contains("may hold only letters"), "{reason}");
    // A good name still goes through.
    let mut fake = Fake::connect(&agg, &hello("cam3", Some("ok"))).await;
    fake.sync(0).await;
    fake.batch(1, now_ns(), "blue").await;
    assert_eq!(fake.acked(1).await, Ok(1));
    agg.stop().await;
}

/// An aggregator binary as a child process, so its memory can be read from /proc.
struct Child {
    child: std::process::Child,
    base: String,
    ws: String,
}

impl Child {
    async fn start(data_dir: &std::path::Path, args: &[&str]) -> Self {
        let port = common::free_port();
        let me = Self {
            child: common::spawn_aggregator(port, data_dir, args, None),
            base: format!("http://127.0.0.1:{port}"),
            ws: format!("ws://127.0.0.1:{port}"),
        };
        common::wait_healthy_at(&me.base, Duration::from_secs(20)).await;
        me
    }

    /// A `/proc/PID/status` memory figure (`VmRSS`, `VmHWM`), MB.
    fn status_mb(&self, key: &str) -> f64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .expect("/proc status");
        let kb: f64 = status
            .lines()
            .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap_or_else(|| panic!("{key} in /proc status"));
        kb / 1024.0
    }

    /// Resident memory, MB (`VmRSS`).
    fn rss_mb(&self) -> f64 {
        self.status_mb("VmRSS")
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Stated bound: none of the three attacks below may grow the aggregator's resident memory by
/// more than this over its idle size (they took it up by 780, 206 per 40 names and 290 MB).
const MEMORY_BOUND_MB: f64 = 120.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memory_stays_bounded_against_withheld_pongs_many_names_and_idle_live_clients() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Child::start(
        dir.path(),
        &[
            "--max-nodes",
            "64",
            "--forget-nodes-after-s",
            "2",
            "--max-live-clients",
            "32",
        ],
    )
    .await;
    // Half a second for the start-up to settle before the idle figure (time passing on purpose).
    tokio::time::sleep(Duration::from_millis(500)).await;
    let idle_mb = agg.rss_mb();

    // 1. A node that never answers pings sends 1.8 MB clouds: closed after 8 MiB held.
    let mut fake = Fake::connect_to(&agg.ws, &hello("hold", Some("r1"))).await;
    let mut sent = 0;
    let reason = loop {
        fake.cloud(sent, 200_000).await;
        sent += 1;
        if sent >= 350 {
            break String::new();
        }
        // Read without answering pings, just to see a close.
        if let Ok(Some(Ok(Message::Close(f)))) =
            tokio::time::timeout(Duration::from_millis(1), fake.ws.next()).await
        {
            break f.map(|f| f.reason.to_string()).unwrap_or_default();
        }
    };
    let reason = if reason.is_empty() {
        // Drain until the close arrives.
        loop {
            match tokio::time::timeout(Duration::from_secs(5), fake.ws.next()).await {
                Ok(Some(Ok(Message::Close(f)))) => {
                    break f.map(|f| f.reason.to_string()).unwrap_or_default();
                }
                Ok(Some(Ok(_))) => continue,
                other => break format!("{other:?}"),
            }
        }
    } else {
        reason
    };
    assert!(reason.contains("clock sync did not complete"), "{reason}");
    assert!(sent <= 12, "closed after {sent} messages of 1.8 MB");
    let after_pongs = agg.rss_mb();

    // 2. 1,000 names come and go, each leaving a 20,000-point cloud behind.
    let names = 1_000;
    let ws = agg.ws.clone();
    let mut tasks = Vec::new();
    for worker in 0..8 {
        let ws = ws.clone();
        tasks.push(tokio::spawn(async move {
            for k in (worker..names).step_by(8) {
                let mut fake = Fake::connect_to(&ws, &hello(&format!("n{k}"), Some("r"))).await;
                fake.sync(0).await;
                fake.cloud(1, 20_000).await;
                fake.batch(1, now_ns(), "blue").await;
                let _ = fake.acked(1).await;
                let _ = fake.ws.close(None).await;
            }
        }));
    }
    for t in tasks {
        t.await.expect("names");
    }
    let nodes = json(&format!("{}/api/nodes", agg.base)).await;
    let known = nodes.as_array().expect("array").len();
    assert!(known <= 64, "{known} names kept");
    let after_names = agg.rss_mb();
    // Forgotten after 2 s: none left within 4 s.
    let nodes_url = format!("{}/api/nodes", agg.base);
    common::wait_until(
        "every disconnected name to be forgotten (after 2 s)",
        Duration::from_secs(4),
        || async {
            let nodes = json(&nodes_url).await;
            nodes.as_array().expect("array").is_empty().then_some(())
        },
    )
    .await;

    // 3. 300 /ws/live clients that never read: 32 are served, the rest get 503.
    let mut live = Vec::new();
    let mut refused = 0;
    for _ in 0..300 {
        match tokio_tungstenite::connect_async(format!("{}/ws/live", agg.ws)).await {
            Ok((ws, _)) => live.push(ws),
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), 503);
                refused += 1;
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!((live.len(), refused), (32, 268));
    // The 32 clients that never read stay for 3 s before the figure is read (time passing on
    // purpose: what is bounded is the memory they hold while they stay).
    tokio::time::sleep(Duration::from_secs(3)).await;
    let after_live = agg.rss_mb();
    eprintln!(
        "RSS MB: idle {idle_mb:.0}, withheld pongs {after_pongs:.0}, {names} names \
         {after_names:.0}, 300 live clients {after_live:.0}"
    );
    for (what, mb) in [
        ("withheld pongs", after_pongs),
        ("names", after_names),
        ("live clients", after_live),
    ] {
        assert!(
            mb - idle_mb < MEMORY_BOUND_MB,
            "{what}: {mb:.0} MB against {idle_mb:.0} MB idle"
        );
    }
    // Still serving.
    drop(live);
    let health = json(&format!("{}/healthz", agg.base)).await;
    assert_eq!(health["status"], "ok", "{health}");
}

// ---- Item 3: Host and Origin ------------------------------------------------------------------

/// A client that sends the token (when there is one) on every request, as a signed-in operator's
/// browser sends its cookie.
fn client_with(token: Option<&str>) -> reqwest::Client {
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(t) = token {
        headers.insert(
            reqwest::header::AUTHORIZATION,
            format!("Bearer {t}").parse().expect("header"),
        );
    }
    reqwest::Client::builder()
        .default_headers(headers)
        .build()
        .expect("client")
}

/// The HTTP status of a WebSocket upgrade to `url` with these extra headers (101 when it opens).
async fn upgrade_status(url: &str, headers: &[(&str, String)]) -> u16 {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = url.into_client_request().expect("request");
    for (k, v) in headers {
        req.headers_mut().insert(
            tokio_tungstenite::tungstenite::http::HeaderName::from_bytes(k.as_bytes())
                .expect("name"),
            v.parse().expect("value"),
        );
    }
    match tokio_tungstenite::connect_async(req).await {
        Ok(_) => 101,
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => r.status().as_u16(),
        Err(e) => panic!("upgrade to {url}: {e}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_host_that_is_not_this_aggregator_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut config = boothcap_aggregator::Config::new(dir.path().to_path_buf());
    config.public_names = vec!["booth-pc".into()];
    let agg = Aggregator::start_with(config).await;
    let port = agg.addr.port();
    let c = reqwest::Client::new();
    for host in ["evil.example".to_owned(), format!("evil.example:{port}")] {
        for (method, path) in [
            ("GET", "/healthz"),
            ("GET", "/"),
            ("GET", "/api/sessions"),
            ("POST", "/api/sessions"),
        ] {
            let m = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
            let r = c
                .request(m, agg.url(path))
                .header("host", &host)
                .json(&serde_json::json!({"name": "rebound"}))
                .send()
                .await
                .expect("send");
            assert_eq!(r.status().as_u16(), 421, "{method} {path} with Host {host}");
            let body: Value = r.json().await.expect("JSON error");
            let error = body["error"].as_str().expect("error text");
            assert!(
                error.contains("evil.example") && error.contains("DNS rebinding"),
                "{error}"
            );
        }
        let ws = upgrade_status(&format!("{}/ws/live", agg.ws()), &[("host", host.clone())]).await;
        assert_eq!(ws, 421, "a WebSocket upgrade with Host {host}");
    }
    assert!(
        json(&agg.url("/api/sessions"))
            .await
            .as_array()
            .expect("list")
            .is_empty(),
        "nothing was recorded under the foreign Host"
    );
    for host in [
        format!("localhost:{port}"),
        format!("127.0.0.1:{port}"),
        format!("[::1]:{port}"),
        format!("booth-pc:{port}"),
    ] {
        let r = c
            .get(agg.url("/healthz"))
            .header("host", &host)
            .send()
            .await
            .expect("send");
        assert_eq!(r.status().as_u16(), 200, "Host {host}");
    }
    agg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_and_websockets_from_other_origins_or_without_json_are_refused() {
    for token in [None, Some("a-long-enough-token-1234")] {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut config = boothcap_aggregator::Config::new(dir.path().to_path_buf());
        config.token = token.map(str::to_owned);
        config.cors_origins = vec!["http://cell-pc.example:3000".into()];
        let agg = Aggregator::start_with(config).await;
        let port = agg.addr.port();
        let own = format!("http://127.0.0.1:{port}");
        let c = client_with(token);
        let mode = if token.is_some() {
            "token"
        } else {
            "tokenless"
        };
        // A program (no Origin) starts a recording.
        let r = c
            .post(agg.url("/api/sessions"))
            .json(&serde_json::json!({"name": "target"}))
            .send()
            .await
            .expect("start");
        assert_eq!(r.status().as_u16(), 201, "{mode}");
        let id = r.json::<Value>().await.expect("session")["id"]
            .as_i64()
            .expect("id");
        let stop = agg.url(&format!("/api/sessions/{id}/stop"));
        let recording = || async {
            c.get(agg.url(&format!("/api/sessions/{id}")))
                .send()
                .await
                .expect("GET")
                .json::<Value>()
                .await
                .expect("session")["status"]
                == "recording"
        };
        // Other origins, with the right content, are refused: another port of the same host,
        // the same port under another name, another scheme, and an opaque origin.
        for origin in [
            format!("http://127.0.0.1:{}", port + 1),
            format!("http://localhost:{port}"),
            format!("https://127.0.0.1:{port}"),
            "null".to_owned(),
        ] {
            let r = c
                .post(&stop)
                .header("origin", &origin)
                .header("x-boothcap", "1")
                .send()
                .await
                .expect("send");
            assert_eq!(r.status().as_u16(), 403, "{mode}: stop from {origin}");
            let error = r.json::<Value>().await.expect("json")["error"].to_string();
            assert!(error.contains("origin"), "{error}");
            for path in ["/ws/live", "/ws/ingest"] {
                let status = upgrade_status(
                    &format!("{}{path}", agg.ws()),
                    &[
                        ("origin", origin.clone()),
                        (
                            "authorization",
                            format!("Bearer {}", token.unwrap_or("none")),
                        ),
                    ],
                )
                .await;
                assert_eq!(status, 403, "{mode}: {path} from {origin}");
            }
        }
        // What a cross-site form or no-cors fetch can send, even from the page's own origin.
        for (ct, body, want) in [
            (Some("text/plain"), "{}", 415),
            (Some("application/x-www-form-urlencoded"), "", 415),
            (Some("multipart/form-data; boundary=x"), "--x--", 415),
            (None, "", 400),
        ] {
            let mut req = c.post(&stop).header("origin", &own).body(body);
            if let Some(ct) = ct {
                req = req.header("content-type", ct);
            }
            let r = req.send().await.expect("send");
            assert_eq!(r.status().as_u16(), want, "{mode}: stop with {ct:?}");
        }
        assert!(recording().await, "{mode}: still recording");
        assert_eq!(json_status(&c, &agg.url("/api/nodes")).await, 200);
        // The dashboard's own origin and a listed one may open the live socket.
        let auth = (
            "authorization",
            format!("Bearer {}", token.unwrap_or("none")),
        );
        for origin in [own.clone(), "http://cell-pc.example:3000".to_owned()] {
            let status = upgrade_status(
                &format!("{}/ws/live", agg.ws()),
                &[("origin", origin.clone()), auth.clone()],
            )
            .await;
            assert_eq!(status, 101, "{mode}: /ws/live from {origin}");
        }
        // And the page's own origin stops the recording (JSON-less, with the custom header).
        let r = c
            .post(&stop)
            .header("origin", &own)
            .header("x-boothcap", "1")
            .send()
            .await
            .expect("stop");
        assert_eq!(r.status().as_u16(), 200, "{mode}");
        assert!(!recording().await);
        agg.stop().await;
    }
}

async fn json_status(c: &reqwest::Client, url: &str) -> u16 {
    c.get(url).send().await.expect("GET").status().as_u16()
}

// ---- Item 4: connections ----------------------------------------------------------------------

/// Reads until the peer closes; the time it took, or None if still open after `limit`.
async fn closed_within(stream: &mut tokio::net::TcpStream, limit: Duration) -> Option<Duration> {
    use tokio::io::AsyncReadExt;
    let start = std::time::Instant::now();
    let mut buf = [0u8; 4096];
    loop {
        let left = limit.checked_sub(start.elapsed())?;
        match tokio::time::timeout(left, stream.read(&mut buf)).await {
            Err(_) => return None,
            Ok(Ok(0)) | Ok(Err(_)) => return Some(start.elapsed()),
            Ok(Ok(_)) => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_and_slow_connections_are_closed_and_healthz_answers_past_the_limit() {
    use tokio::io::AsyncWriteExt;
    let dir = tempfile::tempdir().expect("tempdir");
    let mut config = boothcap_aggregator::Config::new(dir.path().to_path_buf());
    config.header_timeout_s = 1.0;
    config.idle_timeout_s = 1.0;
    config.max_connections = 16;
    let agg = Aggregator::start_with(config).await;
    let connect = || tokio::net::TcpStream::connect(agg.addr);
    // A socket that never sends anything is closed after the header timeout.
    let mut silent = connect().await.expect("connect");
    let took = closed_within(&mut silent, Duration::from_secs(10))
        .await
        .expect("a silent socket is closed");
    assert!(took >= Duration::from_millis(800), "closed after {took:?}");
    // Headers sent a byte at a time (slowloris) are cut off at the same timeout.
    let mut slow = connect().await.expect("connect");
    let request =
        b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";
    let start = std::time::Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut cut = false;
    for b in request {
        tick.tick().await;
        if slow.write_all(&[*b]).await.is_err() {
            cut = true;
            break;
        }
    }
    let took = match cut {
        true => start.elapsed(),
        false => closed_within(&mut slow, Duration::from_secs(10))
            .await
            .expect("slow headers are cut off"),
    };
    assert!(
        took < Duration::from_secs(5),
        "slow headers cut after {took:?}"
    );
    // A keep-alive connection idle after its answer is closed too.
    let mut kept = connect().await.expect("connect");
    kept.write_all(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        .await
        .expect("request");
    closed_within(&mut kept, Duration::from_secs(10))
        .await
        .expect("an idle keep-alive connection is closed");
    // Three times the limit of idle sockets: /healthz still answers, each time on a new
    // connection (the oldest silent one makes room), and the sockets are all closed soon.
    let mut idle = Vec::new();
    for _ in 0..48 {
        idle.push(connect().await.expect("connect"));
    }
    for _ in 0..5 {
        let fresh = reqwest::Client::builder()
            .pool_max_idle_per_host(0)
            .build()
            .expect("client");
        let r = tokio::time::timeout(
            Duration::from_secs(5),
            fresh.get(agg.url("/healthz")).send(),
        )
        .await
        .expect("/healthz answers within 5 s")
        .expect("/healthz answers");
        assert_eq!(r.status().as_u16(), 200);
    }
    for (i, s) in idle.iter_mut().enumerate() {
        closed_within(s, Duration::from_secs(10))
            .await
            .unwrap_or_else(|| panic!("idle socket {i} still open"));
    }
    agg.stop().await;
}

// ---- Item 6: headers and errors ----------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_and_api_send_security_headers_and_the_page_has_no_inline_code() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let c = reqwest::Client::new();
    let page = c.get(agg.url("/")).send().await.expect("GET /");
    let h = page.headers().clone();
    let get = |name: &str| {
        h.get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or_default()
            .to_owned()
    };
    let csp = get("content-security-policy");
    assert!(csp.contains("default-src 'self'"), "{csp}");
    assert!(csp.contains("frame-ancestors 'none'"), "{csp}");
    assert!(!csp.contains("unsafe"), "{csp}");
    assert_eq!(get("x-content-type-options"), "nosniff");
    assert_eq!(get("x-frame-options"), "DENY");
    assert_eq!(get("referrer-policy"), "no-referrer");
    assert!(
        h.get("strict-transport-security").is_none(),
        "no HSTS over plain HTTP"
    );
    let html = page.text().await.expect("index.html");
    // No inline script, style attribute or event handler: the CSP would refuse them.
    for (i, tag) in html.split("<script").skip(1).enumerate() {
        let open = tag.split('>').next().unwrap_or_default();
        assert!(open.contains("src="), "inline script {i}: <script{open}>");
    }
    assert!(!html.contains(" style="), "a style attribute in index.html");
    assert!(
        !html.contains("<style"),
        "an inline style sheet in index.html"
    );
    let handler = html
        .split(|c: char| c.is_whitespace())
        .find(|w| w.starts_with("on") && w.contains('='));
    assert_eq!(handler, None, "an inline event handler in index.html");
    for path in ["/api/nodes", "/api/sessions", "/api/no/such/route"] {
        let r = c.get(agg.url(path)).send().await.expect("GET");
        assert_eq!(
            r.headers()
                .get("cache-control")
                .and_then(|v| v.to_str().ok()),
            Some("no-store"),
            "{path}"
        );
        assert_eq!(
            r.headers()
                .get("x-content-type-options")
                .and_then(|v| v.to_str().ok()),
            Some("nosniff"),
            "{path}"
        );
    }
    agg.stop().await;
}

/// Log lines, collected for the test that checks an internal error's id.
#[derive(Clone, Default)]
struct Logs(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for Logs {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().expect("logs").extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn internal_errors_carry_an_id_and_no_internal_text() {
    use sqlx::ConnectOptions;
    let logs = Logs::default();
    let writer = logs.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_max_level(tracing::Level::ERROR)
        .with_ansi(false)
        .finish();
    tracing::subscriber::set_global_default(subscriber).expect("the only subscriber here");
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    // Break the database under the running aggregator: its queries of sessions now fail.
    let mut db = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(agg.database())
        .foreign_keys(false)
        .connect()
        .await
        .expect("open the database");
    sqlx::query("DROP TABLE sessions")
        .execute(&mut db)
        .await
        .expect("drop");
    let r = reqwest::get(agg.url("/api/sessions")).await.expect("GET");
    assert_eq!(r.status().as_u16(), 500);
    let body: Value = r.json().await.expect("JSON");
    let error = body["error"].as_str().expect("error text").to_owned();
    let id = error
        .strip_prefix("internal error, id ")
        .unwrap_or_else(|| panic!("{error:?} is not 'internal error, id N'"));
    assert!(id.parse::<u64>().is_ok(), "{error}");
    assert_eq!(body.as_object().map(|o| o.len()), Some(1), "{body}");
    let text = String::from_utf8(logs.0.lock().expect("logs").clone()).expect("utf-8");
    let line = text
        .lines()
        .find(|l| l.contains(&format!("internal error, id {id}:")))
        .unwrap_or_else(|| panic!("no log line with id {id}: {text}"));
    assert!(
        line.contains("no such table"),
        "the log has the real error: {line}"
    );
    agg.stop().await;
}

// ---- Item 7: plausibility ---------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_points_have_explicit_units_and_millimetres_as_metres_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let c = reqwest::Client::new();
    let url = agg.url("/api/calibrations/robot/points");
    for (body, want, says) in [
        (
            serde_json::json!({"robot_m": [1500.0, 200.0, 300.0]}),
            400,
            "millimetres",
        ),
        (
            serde_json::json!({"robot_m": [0.2, -12.0, 0.3]}),
            400,
            "robot_mm",
        ),
        (
            serde_json::json!({"robot_mm": [1e5, 0.0, 0.0]}),
            400,
            "10 m",
        ),
        (
            serde_json::json!({"robot_m": [1.5, 0.2, 0.3], "robot_mm": [1500.0, 200.0, 300.0]}),
            400,
            "one of",
        ),
        (
            serde_json::json!({"robot_mm": [1500.0, "x", 300.0]}),
            400,
            "robot_mm",
        ),
        // Plausible in either unit: refused only because no marker is seen.
        (
            serde_json::json!({"robot_mm": [1500.0, 200.0, 300.0]}),
            422,
            "not seen",
        ),
        (
            serde_json::json!({"robot_m": [1.5, 0.2, 0.3]}),
            422,
            "not seen",
        ),
    ] {
        let r = c.post(&url).json(&body).send().await.expect("POST");
        assert_eq!(r.status().as_u16(), want, "{body}");
        let error = r.json::<Value>().await.expect("JSON")["error"].to_string();
        assert!(error.contains(says), "{body}: {error}");
    }
    agg.stop().await;
}

// ---- Exports: streamed, with a maximum row count for resampling -------------------------------

/// Stores a stopped 62 s session of two targets fused at 30 Hz in `data_dir`, as the issue's
/// session was, through the aggregator's own storage (the rows a stopped recording leaves).
/// Recording 62 s of real traffic would make this test a minute longer for the same rows.
async fn store_62_s_session(data_dir: &std::path::Path) -> i64 {
    use boothcap_geometry::fusion::FusedSample;
    use boothcap_geometry::math::{Point3, Vector3};
    let t0 = now_ns() - 120_000_000_000;
    let storage = boothcap_aggregator::Storage::open(data_dir)
        .await
        .expect("storage");
    let session = storage
        .create_session(
            &boothcap_aggregator::storage::NewSession {
                name: "62 s".into(),
                ..Default::default()
            },
            t0,
        )
        .await
        .expect("session");
    let period_ns = 33_333_333;
    let samples: Vec<FusedSample> = (0..62 * 30)
        .flat_map(|k| {
            let a = k as f64 / 30.0;
            ["blue", "gun"].map(|target| FusedSample {
                t_ns: t0 + k * period_ns,
                target: target.to_owned(),
                position_m: Point3::new(0.4 * a.cos(), 0.4 * a.sin(), 1.2),
                velocity_mps: Vector3::new(-0.4 * a.sin(), 0.4 * a.cos(), 0.0),
                orientation: None,
                views: vec!["cam0".into(), "cam1".into()],
                residual_m: 0.001,
                predicted: false,
            })
        })
        .collect();
    storage
        .replace_samples(session.id, &samples)
        .await
        .expect("samples");
    storage
        .stop_session(session.id, t0 + 62 * 30 * period_ns)
        .await
        .expect("stop");
    session.id
}

impl Child {
    /// Peak resident memory since start, MB (`VmHWM`).
    fn peak_mb(&self) -> f64 {
        self.status_mb("VmHWM")
    }
}

/// Stated bound: a legal export of 992,000 resampled rows (a 222 MB JSON document) may raise
/// the aggregator's peak resident memory by at most this over its idle size: the processed
/// samples, about 200 bytes a row, and not the text (measured +197 MB with the binary's jemalloc;
/// built whole, +521 MB under glibc).
const EXPORT_MEMORY_BOUND_MB: f64 = 350.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_resampled_exports_are_refused_and_large_ones_stream_in_bounded_memory() {
    let dir = tempfile::tempdir().expect("tempdir");
    let id = store_62_s_session(dir.path()).await;
    let c = reqwest::Client::new();

    // A legal export of 992,000 rows, downloaded while the aggregator's memory is watched.
    let agg = Child::start(dir.path(), &[]).await;
    let export = |query: &str| format!("{}/api/sessions/{id}/export?{query}", agg.base);
    // Half a second for the start-up to settle before the idle figure (time passing on purpose).
    tokio::time::sleep(Duration::from_millis(500)).await;
    let idle_mb = agg.rss_mb();
    let mut r = c
        .get(export("format=json&resample_hz=8000"))
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status().as_u16(), 200);
    let (mut bytes, mut head, mut tail) = (0usize, Vec::new(), Vec::new());
    let mut max_rss_mb: f64 = idle_mb;
    while let Some(chunk) = r.chunk().await.expect("chunk") {
        bytes += chunk.len();
        if head.len() < 64 {
            head.extend_from_slice(&chunk[..chunk.len().min(64)]);
        }
        tail = chunk[chunk.len().saturating_sub(64)..].to_vec();
        max_rss_mb = max_rss_mb.max(agg.rss_mb());
    }
    let peak_mb = agg.peak_mb();
    eprintln!(
        "export of {bytes} bytes: RSS MB idle {idle_mb:.0}, highest seen {max_rss_mb:.0}, \
         VmHWM {peak_mb:.0}"
    );
    assert!(bytes > 200_000_000, "{bytes} bytes");
    assert!(
        head.starts_with(br#"{"format":"boothcap-session","version":1,"#),
        "{}",
        String::from_utf8_lossy(&head)
    );
    assert!(tail.ends_with(b"]}"), "{}", String::from_utf8_lossy(&tail));
    assert!(
        peak_mb - idle_mb < EXPORT_MEMORY_BOUND_MB,
        "peak {peak_mb:.0} MB against {idle_mb:.0} MB idle"
    );

    // The issue's request: 2 targets × 62 s × 10 kHz, over the default 1,000,000 rows.
    let r = c
        .get(export("format=json&resample_hz=10000&max_gap_s=1000"))
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status().as_u16(), 400);
    let error = r.json::<Value>().await.expect("JSON")["error"].to_string();
    assert!(
        error.contains("1000000") && error.contains("1239") && error.contains("resample_hz"),
        "{error}"
    );
    let health = json(&format!("{}/healthz", agg.base)).await;
    assert_eq!(health["status"], "ok", "{health}");
    drop(agg);

    // The limit is the aggregator's to set.
    let agg = Child::start(dir.path(), &["--max-resampled-rows", "100000"]).await;
    let r = c
        .get(format!(
            "{}/api/sessions/{id}/export?format=csv&resample_hz=1000",
            agg.base
        ))
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status().as_u16(), 400);
    let error = r.json::<Value>().await.expect("JSON")["error"].to_string();
    assert!(
        error.contains("100000") && error.contains("1239"),
        "{error}"
    );
}
