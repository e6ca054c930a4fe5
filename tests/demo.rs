//! Black-box test of the binary: `boothcap demo` answers within 20 s, lists three connected
//! nodes, records a session with at least 100 CSV rows in 5 s, serves the dashboard, and stops
//! cleanly on Ctrl-C (SIGINT) with no warning or colour code in its log.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{PATH_HEADER, free_port, parse_csv, wait_until};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let started = Instant::now();
    let mut child = common::ChildGuard(
        common::demo_command(&format!("127.0.0.1:{port}"), dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn boothcap demo"),
    );
    // The log, drained as it comes so the pipe never fills.
    let mut stderr = child.stderr.take().expect("stderr");
    let log = std::thread::spawn(move || {
        let mut text = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut text).expect("read the log");
        text
    });

    let c = reqwest::Client::new();
    let body: serde_json::Value = wait_until(
        "healthz within 20 s",
        Duration::from_secs(20).saturating_sub(started.elapsed()),
        || async {
            let r = c.get(format!("{base}/healthz")).send().await.ok()?;
            Some(r.json().await.expect("json"))
        },
    )
    .await;
    assert_eq!(body["status"], "ok");

    // Three nodes connected (allow them a few seconds to come up and report a frame rate).
    let nodes = common::wait_nodes_at(&base, 3, 5.0, Duration::from_secs(15)).await;
    let names: Vec<&str> = nodes
        .as_array()
        .expect("array")
        .iter()
        .filter_map(|n| n["name"].as_str())
        .collect();
    assert_eq!(names, ["cam1", "cam2", "cam3"], "{nodes}");

    let session: serde_json::Value = c
        .post(format!("{base}/api/sessions"))
        .json(&serde_json::json!({"name": "demo check"}))
        .send()
        .await
        .expect("start")
        .json()
        .await
        .expect("json");
    let id = session["id"].as_i64().expect("id");
    // Record until the session holds the rows the CSV check below needs.
    let url = format!("{base}/api/sessions/{id}");
    common::wait_until(
        "the demo's session to count 120 samples",
        Duration::from_secs(60),
        || {
            let (c, url) = (c.clone(), url.clone());
            async move {
                let s: serde_json::Value = c.get(&url).send().await.ok()?.json().await.ok()?;
                (s["samples"].as_i64() >= Some(120)).then_some(())
            }
        },
    )
    .await;
    let stop = c
        .post(format!("{base}/api/sessions/{id}/stop"))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stop.status().as_u16(), 200);
    let csv = c
        .get(format!("{base}/api/sessions/{id}/path.csv"))
        .send()
        .await
        .expect("csv")
        .text()
        .await
        .expect("text");
    let (header, rows) = parse_csv(&csv);
    assert_eq!(header.join(","), PATH_HEADER);
    assert!(rows.len() >= 100, "{} rows", rows.len());

    let page = c.get(format!("{base}/")).send().await.expect("page");
    assert_eq!(page.status().as_u16(), 200);
    assert!(page.text().await.expect("html").contains("boothcap"));

    // Ctrl-C: a clean exit within 5 s.
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(exit) = child.try_wait().expect("wait") {
            assert!(exit.success(), "demo exited with {exit}");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "demo did not stop within 5 s of SIGINT"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut out = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().expect("stdout"), &mut out)
        .expect("read");
    assert!(
        out.contains(&format!("http://127.0.0.1:{port}/")),
        "prints the dashboard URL: {out}"
    );
    let log = log.join().expect("the log reader");
    assert!(log.contains("shutting down"), "{log}");
    for line in log.lines() {
        assert!(
            !line.contains(" WARN ") && !line.contains(" ERROR "),
            "a clean Ctrl-C logs no warning: {line}"
        );
    }
    assert!(
        !log.contains('\u{1b}'),
        "no colour codes in a piped log: {log}"
    );
}
