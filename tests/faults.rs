//! Fault tests: a proxy that delays traffic and cuts connections, the aggregator killed with
//! SIGKILL and restarted mid-recording, a node killed and restarted from its on-disk backlog.
//! In each, the stored frames are compared with what the nodes produced, sequence number by
//! sequence number. Ceilings are generous: this runs on a loaded 2-core machine.

mod common;

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use boothcap_loadtest::{SyntheticNode, SyntheticOptions, now_ns};
use common::{
    Aggregator, free_port, spawn_aggregator, stored_frames, terminate, wait_healthy_at,
    wait_nodes_named, wait_until,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::CancellationToken;

/// A TCP proxy that can delay every chunk, hold all traffic, and cut every connection (dropping
/// whatever it holds).
struct Proxy {
    addr: SocketAddr,
    state: Arc<ProxyState>,
}

struct ProxyState {
    target: SocketAddr,
    max_delay_ms: Mutex<u64>,
    held: tokio::sync::watch::Sender<bool>,
    generation: Mutex<CancellationToken>,
}

impl Proxy {
    async fn start(target: SocketAddr) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind proxy");
        let addr = listener.local_addr().expect("addr");
        let state = Arc::new(ProxyState {
            target,
            max_delay_ms: Mutex::new(0),
            held: tokio::sync::watch::channel(false).0,
            generation: Mutex::new(CancellationToken::new()),
        });
        let s = state.clone();
        tokio::spawn(async move {
            let mut seed = 0x9e37_79b9_7f4a_7c15u64;
            while let Ok((client, _)) = listener.accept().await {
                let Ok(server) = TcpStream::connect(s.target).await else {
                    continue;
                };
                let cut = s.generation.lock().expect("lock").clone();
                let (cr, cw) = client.into_split();
                let (sr, sw) = server.into_split();
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                tokio::spawn(pump(cr, sw, s.clone(), cut.clone(), seed));
                tokio::spawn(pump(sr, cw, s.clone(), cut, seed ^ 0xabcdef));
            }
        });
        Self { addr, state }
    }

    fn ws(&self) -> String {
        format!("ws://{}", self.addr)
    }

    fn delay_up_to(&self, ms: u64) {
        *self.state.max_delay_ms.lock().expect("lock") = ms;
    }

    /// Stops forwarding (data waits in the proxy) or resumes.
    fn hold(&self, held: bool) {
        self.state.held.send_replace(held);
    }

    /// Closes every open connection; what the proxy held for them is lost.
    fn cut(&self) {
        let mut g = self.state.generation.lock().expect("lock");
        g.cancel();
        *g = CancellationToken::new();
    }
}

async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    state: Arc<ProxyState>,
    cut: CancellationToken,
    mut seed: u64,
) {
    let mut buf = vec![0u8; 16 * 1024];
    let mut held = state.held.subscribe();
    loop {
        let n = tokio::select! {
            _ = cut.cancelled() => return,
            r = from.read(&mut buf) => match r {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            },
        };
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let max = *state.max_delay_ms.lock().expect("lock");
        let delay = if max == 0 { 0 } else { seed % (max + 1) };
        tokio::select! {
            _ = cut.cancelled() => return,
            _ = async {
                if delay > 0 {
                    tokio::time::sleep(Duration::from_millis(delay)).await;
                }
                let _ = held.wait_for(|h| !*h).await;
            } => {}
        }
        tokio::select! {
            _ = cut.cancelled() => return,
            r = to.write_all(&buf[..n]) => if r.is_err() { return },
        }
    }
}

async fn post(url: &str) -> serde_json::Value {
    let resp = reqwest::Client::new()
        .post(url)
        .json(&serde_json::json!({"name": "fault test"}))
        .send()
        .await
        .expect("POST");
    assert!(resp.status().is_success(), "POST {url}: {}", resp.status());
    resp.json().await.expect("json")
}

/// How long nodes get to connect and sync their clocks (a loaded 2-core machine).
const CONNECT: Duration = Duration::from_secs(30);

async fn wait_connected(base: &str, names: &[&str]) {
    wait_nodes_named(base, names, CONNECT).await;
}

/// Every node's batches up to `upto` (the last of them by capture order, as a node sends in seq
/// order) have been acknowledged, so they are stored; panics after `timeout`.
async fn wait_acked(
    nodes: &[SyntheticNode],
    upto: impl Fn(&SyntheticNode) -> Option<u64>,
    what: &str,
) {
    wait_until(what, Duration::from_secs(60), || async {
        nodes
            .iter()
            .all(|n| match (upto(n), n.stats().acked_seq) {
                (Some(want), Some(acked)) => acked >= want,
                _ => false,
            })
            .then_some(())
    })
    .await
}

async fn stored(data_dir: &Path, session: i64, node: &str) -> Vec<(u64, i64)> {
    let storage = boothcap_aggregator::Storage::open(data_dir)
        .await
        .expect("open storage");
    storage.frames(session, node).await.expect("frames")
}

fn seqs(v: &[(u64, i64)]) -> Vec<u64> {
    v.iter().map(|(s, _)| *s).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_proxy_that_delays_and_cuts_loses_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let proxy = Proxy::start(agg.addr).await;
    proxy.delay_up_to(25);
    let stop = CancellationToken::new();
    let names = ["px1", "px2", "px3"];
    let nodes: Vec<SyntheticNode> = names
        .iter()
        .enumerate()
        .map(|(i, n)| {
            SyntheticNode::start(SyntheticOptions::new(n, &proxy.ws(), i, 3), stop.clone())
        })
        .collect();
    wait_connected(&format!("http://{}", agg.addr), &names).await;
    let session = post(&agg.url("/api/sessions")).await;
    let id = session["id"].as_i64().expect("id");
    // A margin, not a wait for a condition: the first batch's capture time, mapped to the
    // aggregator's clock by an estimated offset (a few ms off), must fall after the start.
    tokio::time::sleep(Duration::from_millis(50)).await;
    for n in &nodes {
        n.begin();
    }
    // Cut every connection five times while traffic is delayed, once after holding it for 2 s.
    // These sleeps are the traffic between the faults (time passing on purpose); what is
    // asserted below is waited for by `join`, which ends once everything is acknowledged.
    for round in 0..5 {
        tokio::time::sleep(Duration::from_millis(1500)).await;
        if round == 2 {
            proxy.hold(true);
            tokio::time::sleep(Duration::from_secs(2)).await;
        }
        proxy.cut();
        proxy.hold(false);
    }
    // A second of traffic after the last cut, on purpose.
    tokio::time::sleep(Duration::from_secs(1)).await;
    proxy.delay_up_to(0);
    let mut produced = Vec::new();
    for n in nodes {
        n.end_capture();
        let name = n.name.clone();
        let connects = n.stats().connects;
        let p = tokio::time::timeout(Duration::from_secs(60), n.join())
            .await
            .expect("node drains within 60 s");
        produced.push((name, p, connects));
    }
    let stopped = reqwest::Client::new()
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stopped.status(), 200);
    for (name, p, connects) in &produced {
        assert!(
            *connects >= 5,
            "{name}: {connects} connects, the cuts reconnect"
        );
        assert!(p.len() > 150, "{name} produced {} batches", p.len());
        let got = stored(dir.path(), id, name).await;
        assert_eq!(
            seqs(&got),
            seqs(p),
            "{name}: stored frames equal produced ones, by seq"
        );
    }
    stop.cancel();
    agg.stop().await;
}

/// SIGTERM, then SIGKILL after 10 s.
fn stop_child(child: &mut Child) {
    terminate(child, Duration::from_secs(10));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn aggregator_killed_mid_recording_loses_nothing_acknowledged() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data_dir = dir.path().join("data");
    let log = dir.path().join("aggregator.log");
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = spawn_aggregator(port, &data_dir, &[], Some(&log));
    wait_healthy_at(&base, Duration::from_secs(20)).await;

    let stop = CancellationToken::new();
    let names = ["k1", "k2", "k3"];
    let nodes: Vec<SyntheticNode> = names
        .iter()
        .enumerate()
        .map(|(i, n)| {
            SyntheticNode::start(
                SyntheticOptions::new(n, &format!("ws://127.0.0.1:{port}"), i, 3),
                stop.clone(),
            )
        })
        .collect();
    wait_connected(&base, &names).await;
    let s1 = post(&format!("{base}/api/sessions")).await;
    let id1 = s1["id"].as_i64().expect("id");
    // A margin for the clock offset's estimate, as above.
    tokio::time::sleep(Duration::from_millis(50)).await;
    for n in &nodes {
        n.begin();
    }
    // About 3 s of recording (90 batches at 30 Hz), acknowledged, before the kill.
    wait_acked(
        &nodes,
        |n| n.produced().get(89).map(|(seq, _)| *seq),
        "every node's first 90 batches to be acknowledged",
    )
    .await;

    let acked_at_kill: Vec<Option<u64>> = nodes.iter().map(|n| n.stats().acked_seq).collect();
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");
    let killed_ns = now_ns();
    // The nodes keep capturing while the aggregator is down: 2 s of downtime, on purpose.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut child = spawn_aggregator(port, &data_dir, &[], Some(&log));
    wait_healthy_at(&base, Duration::from_secs(20)).await;
    let restarted_ns = now_ns();
    let session: serde_json::Value = reqwest::get(format!("{base}/api/sessions/{id1}"))
        .await
        .expect("GET")
        .json()
        .await
        .expect("json");
    assert_eq!(session["status"], "interrupted", "{session}");

    // Let the nodes reconnect and resend all they captured before the restart, then record a
    // second session.
    wait_connected(&base, &names).await;
    wait_acked(
        &nodes,
        |n| {
            n.produced()
                .iter()
                .take_while(|(_, t)| *t < restarted_ns)
                .last()
                .map(|(seq, _)| *seq)
        },
        "every node to resend what it captured while the aggregator was down",
    )
    .await;
    let s2 = post(&format!("{base}/api/sessions")).await;
    let id2 = s2["id"].as_i64().expect("id");
    let start2_ns = s2["started_at_ns"].as_i64().expect("start");
    // 2 s of the second session, on purpose.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut produced = Vec::new();
    for n in nodes {
        n.end_capture();
        let name = n.name.clone();
        let p = tokio::time::timeout(Duration::from_secs(60), n.join())
            .await
            .expect("node drains within 60 s");
        produced.push((name, p));
    }
    let stopped = reqwest::Client::new()
        .post(format!("{base}/api/sessions/{id2}/stop"))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stopped.status(), 200);
    stop_child(&mut child);

    for ((name, p), acked) in produced.iter().zip(acked_at_kill) {
        let got1 = stored(&data_dir, id1, name).await;
        let got2 = stored(&data_dir, id2, name).await;
        let acked = acked.expect("acknowledgements before the kill");
        // Nothing acknowledged is missing.
        let in1: BTreeSet<u64> = seqs(&got1).into_iter().collect();
        for (seq, _) in p.iter().filter(|(s, _)| *s <= acked) {
            assert!(in1.contains(seq), "{name}: acknowledged seq {seq} missing");
        }
        // The interrupted session holds exactly what was captured before the restart: a prefix
        // of what the node produced, filled in by its resend through the downtime.
        assert_eq!(
            seqs(&got1),
            seqs(&p[..got1.len()]),
            "{name}: session 1 is a prefix"
        );
        let last1 = got1.last().expect("frames in session 1").1;
        assert!(
            last1 >= killed_ns + 1_000_000_000 && last1 <= restarted_ns + 100_000_000,
            "{name}: session 1 runs through the downtime: last frame {:.2} s after the kill",
            (last1 - killed_ns) as f64 * 1e-9
        );
        // The second session is a suffix from its start to the node's last batch.
        assert_eq!(
            seqs(&got2),
            seqs(&p[p.len() - got2.len()..]),
            "{name}: session 2 is a suffix"
        );
        let first2 = got2.first().expect("frames in session 2").1;
        assert!(
            (first2 - start2_ns).abs() < 200_000_000,
            "{name}: session 2 starts at its start"
        );
        // Between them only what was captured while no session recorded.
        for (seq, t) in &p[got1.len()..p.len() - got2.len()] {
            assert!(
                *t >= restarted_ns - 1_000_000_000 && *t <= start2_ns + 200_000_000,
                "{name}: seq {seq} at {t} lost"
            );
        }
    }
    stop.cancel();
}

fn spawn_node(aggregator: &str, backlog: &Path, log: &Path) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .expect("log file");
    Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args([
            "node",
            "--aggregator",
            aggregator,
            "--name",
            "cam1",
            "--source",
            "sim:0",
            "--sim-cameras",
            "1",
        ])
        .arg("--backlog-dir")
        .arg(backlog)
        .env_remove("BOOTHCAP_TOKEN")
        .env_remove("BOOTHCAP_CONFIG")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("spawn node")
}

/// Runs of consecutive sequence numbers: `(first, last)` each.
fn runs(seqs: &[u64]) -> Vec<(u64, u64)> {
    let mut out: Vec<(u64, u64)> = Vec::new();
    for &s in seqs {
        match out.last_mut() {
            Some((_, last)) if s == *last + 1 => *last = s,
            _ => out.push((s, s)),
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn node_killed_mid_recording_resends_its_disk_backlog() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(&dir.path().join("data"), None).await;
    let proxy = Proxy::start(agg.addr).await;
    let backlog = dir.path().join("backlog");
    let log = dir.path().join("node.log");
    let session = post(&agg.url("/api/sessions")).await;
    let id = session["id"].as_i64().expect("id");

    let mut node = spawn_node(&proxy.ws(), &backlog, &log);
    wait_connected(&format!("http://{}", agg.addr), &["cam1"]).await;
    // 2 s of capture stored (acknowledged) before the hold.
    let database = agg.database();
    wait_until("2 s of the node's frames to be stored", CONNECT, || async {
        let got = stored_frames(&database, id, "cam1").await;
        let span = got.last()?.1 - got.first()?.1;
        (span >= 2_000_000_000).then_some(())
    })
    .await;
    // Hold the node's traffic so nothing more is acknowledged, then kill it after 2 s of
    // capture that only its disk backlog keeps (time passing on purpose).
    proxy.hold(true);
    let held_ns = now_ns();
    tokio::time::sleep(Duration::from_secs(2)).await;
    node.kill().expect("SIGKILL");
    node.wait().expect("reaped");
    let killed_ns = now_ns();
    proxy.cut();
    proxy.hold(false);

    let mut node = spawn_node(&proxy.ws(), &backlog, &log);
    // The restarted node resends its disk backlog before anything live (it sends in seq order),
    // so a stored frame captured a second after the kill means the backlog is in.
    wait_until(
        "the restarted node's backlog and a second of live frames to be stored",
        Duration::from_secs(60),
        || async {
            let got = stored_frames(&database, id, "cam1").await;
            (got.last()?.1 >= killed_ns + 1_000_000_000).then_some(())
        },
    )
    .await;
    stop_child(&mut node);
    let stopped = reqwest::Client::new()
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stopped.status(), 200);

    let got = stored(&dir.path().join("data"), id, "cam1").await;
    let r = runs(&seqs(&got));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    // The restarted node found its unacknowledged batches on disk and continued that run (same
    // boot id, the next sequence number), so the aggregator holds one unbroken run.
    assert_eq!(
        r.len(),
        1,
        "one unbroken run over both node starts: {r:?}\n{text}"
    );
    // The first start's batches reach into the time the traffic was held: those batches were
    // never acknowledged and the process that had them in memory was killed, so they came from
    // disk. The second start's come after a gap in capture time (the node was down).
    let times: Vec<i64> = got.iter().map(|(_, t)| *t).collect();
    let gap = (0..times.len().saturating_sub(1))
        .max_by_key(|&i| times[i + 1] - times[i])
        .expect("frames of both starts");
    let last_of_first = times[gap];
    assert!(
        times[gap + 1] >= killed_ns,
        "the second start captured after the kill\n{text}"
    );
    // Capture times are in the aggregator's clock through the node's estimated offset, good to
    // a few milliseconds (more through the proxy on a loaded machine): allow 50 ms.
    assert!(
        last_of_first >= held_ns + 1_000_000_000 && last_of_first <= killed_ns + 50_000_000,
        "the first run ends {:.2} s after the hold (the kill came 2 s after it)\n{text}",
        (last_of_first - held_ns) as f64 * 1e-9
    );
    assert!(
        text.contains("from a previous run"),
        "the restarted node loaded its backlog\n{text}"
    );
    agg.stop().await;
}
