//! Storage faults injected under a recording: a full disk (the database capped with
//! `PRAGMA max_page_count` on the writer's connections) and a busy database (a second
//! connection holding `BEGIN EXCLUSIVE` longer than the busy timeout). Each must show on
//! `/healthz`, stop acknowledgements while commits fail, and after it clears every marker batch
//! the node produced must be stored exactly once (compared by sequence number).

mod common;

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use boothcap_loadtest::{SyntheticNode, SyntheticOptions};
use sqlx::Connection;
use tokio_util::sync::CancellationToken;

async fn healthz(addr: SocketAddr) -> serde_json::Value {
    reqwest::get(format!("http://{addr}/healthz"))
        .await
        .expect("GET /healthz")
        .json()
        .await
        .expect("json")
}

/// Polls `/healthz` until `pred` holds (at most 60 s: busy faults take the 5 s busy timeout).
async fn wait_health(
    addr: SocketAddr,
    what: &str,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    for _ in 0..1200 {
        let h = healthz(addr).await;
        if pred(&h) {
            return h;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("/healthz never showed {what}: {}", healthz(addr).await);
}

/// Waits until the node has produced `more` batches beyond what it had.
async fn wait_produced(node: &SyntheticNode, more: usize) {
    let target = node.produced().len() + more;
    for _ in 0..1200 {
        if node.produced().len() >= target {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("the node stopped producing");
}

/// Waits until the node's acknowledgements reach the last batch produced so far.
async fn wait_acked_up_to_date(node: &SyntheticNode) {
    let last = node.produced().last().map(|(s, _)| *s).expect("produced");
    for _ in 0..1200 {
        if node.stats().acked_seq.is_some_and(|a| a >= last) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("acknowledgements never caught up with seq {last}");
}

/// While a fault is on (and visible), acknowledgements stand still although batches are
/// produced: two readings a second of production apart, taken after the fault showed (so an
/// acknowledgement already on its way has arrived), are equal and behind production.
async fn assert_acks_stalled(node: &SyntheticNode, fault: &str) {
    wait_produced(node, 30).await;
    let before = node.stats().acked_seq;
    wait_produced(node, 30).await;
    let after = node.stats().acked_seq;
    assert_eq!(
        before, after,
        "{fault}: no acknowledgement while commits fail"
    );
    let last = node.produced().last().map(|(s, _)| *s).expect("produced");
    assert!(
        after.is_none_or(|a| a < last),
        "{fault}: batches wait unacknowledged in the node's backlog"
    );
}

async fn stored_seqs(data_dir: &Path, session: i64, node: &str) -> Vec<u64> {
    let storage = boothcap_aggregator::Storage::open(data_dir)
        .await
        .expect("open storage");
    storage
        .frames(session, node)
        .await
        .expect("frames")
        .into_iter()
        .map(|(s, _)| s)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn disk_full_and_busy_database_are_reported_and_lose_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data_dir = dir.path().to_path_buf();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    let shutdown = CancellationToken::new();
    let server = boothcap_aggregator::Server::bind(
        boothcap_aggregator::Config::new(data_dir.clone()),
        listener,
        shutdown.clone(),
    )
    .await
    .expect("aggregator starts");
    let state = server.state().clone();
    let serving = tokio::spawn(server.serve());
    wait_health(addr, "ok", |h| h["status"] == "ok").await;

    let stop = CancellationToken::new();
    let node = SyntheticNode::start(
        SyntheticOptions::new("faulty-disk", &format!("ws://{addr}"), 0, 1),
        stop.clone(),
    );
    common::wait_nodes_named(
        &format!("http://{addr}"),
        &["faulty-disk"],
        Duration::from_secs(30),
    )
    .await;
    let session: serde_json::Value = reqwest::Client::new()
        .post(format!("http://{addr}/api/sessions"))
        .json(&serde_json::json!({"name": "storage faults"}))
        .send()
        .await
        .expect("start")
        .json()
        .await
        .expect("json");
    let id = session["id"].as_i64().expect("session id");
    // A margin, not a wait for a condition: the first batch's capture time, mapped by the
    // node's estimated clock offset (a few ms off), must fall after the session's start.
    tokio::time::sleep(Duration::from_millis(50)).await;
    node.begin();
    wait_produced(&node, 30).await;
    wait_acked_up_to_date(&node).await;

    // 1. The disk is full: no page may be added to the database.
    state
        .storage
        .limit_pages_for_tests(Some(0))
        .await
        .expect("cap the database");
    let h = wait_health(addr, "a disk-full storage error", |h| {
        h["storage_error"]
            .as_str()
            .is_some_and(|e| e.contains("full"))
    })
    .await;
    assert_eq!(h["status"], "degraded", "{h}");
    assert_acks_stalled(&node, "disk full").await;
    state
        .storage
        .limit_pages_for_tests(None)
        .await
        .expect("lift the cap");
    wait_health(addr, "the disk-full error cleared", |h| {
        h["storage_error"].is_null() && h["status"] == "ok"
    })
    .await;
    wait_acked_up_to_date(&node).await;

    // 2. Another process holds the database's write lock for longer than the busy timeout.
    let url = format!("sqlite://{}", data_dir.join("boothcap.sqlite").display());
    let mut other = sqlx::SqliteConnection::connect(&url)
        .await
        .expect("second connection");
    sqlx::query("BEGIN EXCLUSIVE")
        .execute(&mut other)
        .await
        .expect("take the write lock");
    let h = wait_health(addr, "a busy-database storage error", |h| {
        h["storage_error"]
            .as_str()
            .is_some_and(|e| e.contains("locked") || e.contains("busy"))
    })
    .await;
    assert_eq!(h["status"], "degraded", "{h}");
    assert_acks_stalled(&node, "database busy").await;
    sqlx::query("COMMIT")
        .execute(&mut other)
        .await
        .expect("release the lock");
    other.close().await.expect("close");
    wait_health(addr, "the busy error cleared", |h| {
        h["storage_error"].is_null() && h["status"] == "ok"
    })
    .await;
    assert_eq!(
        healthz(addr).await["storage_rejected_ops"],
        0,
        "nothing was skipped"
    );

    // Drain, stop, and compare what was produced with what was stored.
    node.end_capture();
    let produced = tokio::time::timeout(Duration::from_secs(60), node.join())
        .await
        .expect("the node drains within 60 s");
    let stopped = reqwest::Client::new()
        .post(format!("http://{addr}/api/sessions/{id}/stop"))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stopped.status(), 200);
    stop.cancel();
    drop(state);
    shutdown.cancel();
    tokio::time::timeout(Duration::from_secs(10), serving)
        .await
        .expect("aggregator stops")
        .expect("joins")
        .expect("ran cleanly");
    let sent: Vec<u64> = produced.iter().map(|(s, _)| *s).collect();
    assert!(sent.len() > 120, "produced {}", sent.len());
    assert_eq!(
        stored_seqs(&data_dir, id, "faulty-disk").await,
        sent,
        "every batch produced is stored exactly once"
    );
}
