//! Shared helpers of the end-to-end tests: a real aggregator on 127.0.0.1:0, simulated nodes,
//! small HTTP helpers, and waiting for a condition with a deadline (never a fixed sleep that
//! gates an assertion).
#![allow(dead_code)]

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

pub struct Aggregator {
    pub addr: SocketAddr,
    pub data_dir: PathBuf,
    pub shutdown: CancellationToken,
    pub task: JoinHandle<Result<(), boothcap_aggregator::AggregatorError>>,
}

impl Aggregator {
    pub async fn start(data_dir: &Path, token: Option<&str>) -> Self {
        let mut config = boothcap_aggregator::Config::new(data_dir.to_path_buf());
        config.token = token.map(str::to_owned);
        Self::start_with(config).await
    }

    /// Starts an aggregator with `config` on 127.0.0.1:0 and waits until it is healthy.
    pub async fn start_with(config: boothcap_aggregator::Config) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let data_dir = config.data_dir.clone();
        let shutdown = CancellationToken::new();
        let task = tokio::spawn(boothcap_aggregator::run(config, listener, shutdown.clone()));
        let agg = Self {
            addr,
            data_dir,
            shutdown,
            task,
        };
        agg.wait_healthy().await;
        agg
    }

    /// The aggregator's SQLite file, for tests that look at what was stored.
    pub fn database(&self) -> PathBuf {
        self.data_dir.join("boothcap.sqlite")
    }

    /// A WebSocket to `/ws/live` (the aggregator is healthy, so it connects at once).
    pub async fn live(
        &self,
    ) -> tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>
    {
        tokio_tungstenite::connect_async(format!("{}/ws/live", self.ws()))
            .await
            .expect("connect /ws/live")
            .0
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub fn ws(&self) -> String {
        format!("ws://{}", self.addr)
    }

    pub async fn wait_healthy(&self) {
        wait_healthy_at(&self.url(""), Duration::from_secs(10)).await;
    }

    /// Graceful stop; returns within 5 s or panics.
    pub async fn stop(self) {
        self.shutdown.cancel();
        tokio::time::timeout(Duration::from_secs(5), self.task)
            .await
            .expect("aggregator stops within 5 s")
            .expect("task joins")
            .expect("aggregator ran cleanly");
    }
}

/// Waits until `GET {base}/healthz` answers a success, or panics after `timeout`.
pub async fn wait_healthy_at(base: &str, timeout: Duration) {
    let url = format!("{base}/healthz");
    wait_until(&format!("{url} to answer"), timeout, || async {
        let r = reqwest::get(&url).await.ok()?;
        r.status().is_success().then_some(())
    })
    .await
}

/// A free TCP port on loopback, for a child process told to listen on it.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

/// Starts `boothcap aggregator` on 127.0.0.1:`port` with `data_dir` and `extra` flags (no token,
/// no config file from the environment), its log appended to `log` (or dropped).
pub fn spawn_aggregator(
    port: u16,
    data_dir: &Path,
    extra: &[&str],
    log: Option<&Path>,
) -> std::process::Child {
    let stderr = match log {
        Some(path) => std::process::Stdio::from(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .expect("log file"),
        ),
        None => std::process::Stdio::null(),
    };
    std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(["aggregator", "--listen", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(data_dir)
        .args(extra)
        .env_remove("BOOTHCAP_TOKEN")
        .env_remove("BOOTHCAP_CONFIG")
        .stdout(std::process::Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("spawn aggregator")
}

/// `boothcap demo` listening on `listen` with `data_dir` (no token, no config file from the
/// environment), its output dropped; callers add flags (and pipes) before spawning it.
pub fn demo_command(listen: &str, data_dir: &Path) -> std::process::Command {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"));
    command
        .args(["demo", "--listen", listen, "--data-dir"])
        .arg(data_dir)
        .env_remove("BOOTHCAP_TOKEN")
        .env_remove("BOOTHCAP_CONFIG")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    command
}

/// Waits until `n` nodes are connected and report over `min_fps` frames a second; returns the
/// list. Panics after `timeout`.
pub async fn wait_nodes_at(
    base: &str,
    n: usize,
    min_fps: f64,
    timeout: Duration,
) -> serde_json::Value {
    let what = format!("{n} nodes connected at over {min_fps} fps");
    wait_nodes_where(base, n, &what, timeout, |x| {
        x["connected"] == true && x["fps"].as_f64() > Some(min_fps)
    })
    .await
}

/// Sends SIGTERM and waits up to `grace` for the child to exit; returns its status, or kills
/// it and returns `None` when it did not stop in time.
pub fn terminate(
    child: &mut std::process::Child,
    grace: Duration,
) -> Option<std::process::ExitStatus> {
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
    None
}

/// Polls `{base}/api/nodes` until at least `n` nodes are `ready`, and returns the list; panics
/// after `timeout` with `what` and the last answer.
pub async fn wait_nodes_where(
    base: &str,
    n: usize,
    what: &str,
    timeout: Duration,
    ready: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let url = format!("{base}/api/nodes");
    let deadline = Instant::now() + timeout;
    let mut last = serde_json::Value::Null;
    while Instant::now() < deadline {
        if let Ok(r) = reqwest::get(&url).await {
            last = r.json().await.unwrap_or_default();
            let count = last
                .as_array()
                .map_or(0, |a| a.iter().filter(|x| ready(x)).count());
            if count >= n {
                return last;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("timed out after {timeout:?} waiting for {what}; last answer {last}");
}

/// Waits until every node of `names` is connected with a clock offset, or panics after `timeout`.
pub async fn wait_nodes_named(base: &str, names: &[&str], timeout: Duration) {
    let what = format!("nodes {names:?} to connect and sync their clocks");
    wait_nodes_where(base, names.len(), &what, timeout, |x| {
        x["connected"] == true
            && !x["clock_offset_ms"].is_null()
            && names.iter().any(|m| x["name"] == *m)
    })
    .await;
}

/// Starts a simulated node for camera `index` of a booth with `cameras` cameras.
pub fn start_node(
    name: &str,
    url: &str,
    index: usize,
    cameras: usize,
    stop: &CancellationToken,
) -> JoinHandle<Result<(), boothcap_node::NodeError>> {
    let mut options = boothcap_node::NodeOptions::new(name, url, &format!("sim:{index}"));
    options.sim_cameras = cameras;
    tokio::spawn(boothcap_node::run(options, stop.clone()))
}

pub async fn json(url: &str) -> serde_json::Value {
    reqwest::get(url)
        .await
        .expect("GET")
        .json()
        .await
        .expect("JSON body")
}

/// Polls `/api/nodes` until `n` nodes are connected with a clock offset, or panics after 20 s.
pub async fn wait_nodes(agg: &Aggregator, n: usize) -> serde_json::Value {
    let what = format!("{n} nodes connected with a clock offset at over 10 fps");
    wait_nodes_where(&agg.url(""), n, &what, Duration::from_secs(20), |x| {
        x["connected"] == true && x["clock_offset_ms"].is_number() && x["fps"].as_f64() > Some(10.0)
    })
    .await
}

/// Parsed `path.csv`: header and rows of cells.
pub fn parse_csv(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

/// `path.csv`'s header (DESIGN.md's stable thirteen columns).
pub const PATH_HEADER: &str =
    "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted";

/// The CSV export's header: `path.csv`'s and `t_unix_s`.
pub const EXPORT_CSV_HEADER: &str =
    "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted,t_unix_s";

/// Polls `probe` every 50 ms until it gives `Some`, and returns that; panics after `timeout`
/// naming `what` was awaited, so a hung condition fails with a message instead of a sleep that
/// was too short.
pub async fn wait_until<T, F, Fut>(what: &str, timeout: Duration, mut probe: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = probe().await {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits until `n` fused, not predicted samples of `target` have come over `/ws/live` (the
/// track has settled, as a painter gets ready before recording), or panics after `timeout`.
pub async fn wait_live_samples(agg: &Aggregator, target: &str, n: usize, timeout: Duration) {
    use futures_util::StreamExt;
    let mut ws = agg.live().await;
    let deadline = Instant::now() + timeout;
    let mut seen = 0;
    while seen < n {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(
            !left.is_zero(),
            "timed out after {timeout:?}: {seen} of {n} live samples of {target}"
        );
        let Ok(Some(Ok(msg))) = tokio::time::timeout(left, ws.next()).await else {
            continue;
        };
        let tokio_tungstenite::tungstenite::Message::Text(text) = msg else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        if v["type"] == "sample" && v["target"] == target && v["predicted"] == false {
            seen += 1;
        }
    }
}

/// Waits until the recording session `id` counts at least `n` fused samples; returns the
/// session's JSON. Panics after `timeout`.
pub async fn wait_session_samples(
    agg: &Aggregator,
    id: i64,
    n: i64,
    timeout: Duration,
) -> serde_json::Value {
    let url = agg.url(&format!("/api/sessions/{id}"));
    wait_until(
        &format!("session {id} to count {n} samples"),
        timeout,
        || async {
            let s = json(&url).await;
            (s["samples"].as_i64() >= Some(n)).then_some(s)
        },
    )
    .await
}

/// Writes a `--calibration` file placing each named camera at its booth pose.
pub fn write_calibration(
    path: &Path,
    poses: &[(String, boothcap_geometry::math::Isometry3<f64>)],
) -> PathBuf {
    let cameras: serde_json::Map<String, serde_json::Value> = poses
        .iter()
        .map(|(n, p)| {
            (
                n.clone(),
                serde_json::json!(boothcap_geometry::math::to_row_major(p)),
            )
        })
        .collect();
    std::fs::write(path, serde_json::json!({"cameras": cameras}).to_string())
        .expect("write the calibration file");
    path.to_path_buf()
}

/// The simulator's true latency and lens correction of a camera (what a perfect temporal and
/// lens calibration finds), as a calibration file's `corrections` entry. The calibration
/// files of tests that check what the aggregator does with a calibration, not how well one is
/// estimated (the wand tests and `eval` do that), carry it with the true poses.
pub fn true_correction(c: &boothcap_sim::SimCamera) -> serde_json::Value {
    serde_json::json!({
        "latency_ns": c.latency_ns,
        "lens": c.optics.correction(&c.intrinsics),
    })
}

/// The true corrections of a `cameras`-camera booth's cameras, named `cam0`.. as the tests'
/// nodes are.
pub fn booth_corrections(cameras: usize) -> Vec<(String, serde_json::Value)> {
    boothcap_sim::booth(cameras)
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (format!("cam{i}"), true_correction(c)))
        .collect()
}

/// Writes a `--calibration` file with poses and, for the cameras named in `corrections` that
/// have a pose, their latency and lens correction.
pub fn write_calibration_corrected(
    path: &Path,
    poses: &[(String, boothcap_geometry::math::Isometry3<f64>)],
    corrections: &[(String, serde_json::Value)],
) -> PathBuf {
    write_calibration(path, poses);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json");
    let corrections: serde_json::Map<String, serde_json::Value> = corrections
        .iter()
        .filter(|(n, _)| poses.iter().any(|(m, _)| m == n))
        .cloned()
        .collect();
    v["corrections"] = serde_json::Value::Object(corrections);
    std::fs::write(path, v.to_string()).expect("write the calibration file");
    path.to_path_buf()
}

/// Waits until the session `id` has a stored cloud keyframe of each of `nodes` cameras (nodes
/// send clouds at about 1 Hz and keyframes are written best effort), reading the SQLite file.
pub async fn wait_keyframes(agg: &Aggregator, id: i64, nodes: i64, timeout: Duration) {
    use sqlx::Connection;
    let url = format!("sqlite://{}?mode=ro", agg.database().display());
    let mut db = sqlx::SqliteConnection::connect(&url)
        .await
        .expect("open the aggregator's database read-only");
    let deadline = Instant::now() + timeout;
    loop {
        let have: i64 = sqlx::query_scalar(
            "SELECT COUNT(DISTINCT node) FROM cloud_keyframes WHERE session_id = ?",
        )
        .bind(id)
        .fetch_one(&mut db)
        .await
        .unwrap_or(0);
        if have >= nodes {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?}: keyframes of {have} of {nodes} cameras in session {id}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// `(seq, t_ns)` of the frames stored for `node` in session `session`, read from the SQLite file
/// `database` through a read-only connection (the aggregator may be writing meanwhile); empty
/// while the file or its rows are not there yet.
pub async fn stored_frames(database: &Path, session: i64, node: &str) -> Vec<(u64, i64)> {
    use sqlx::Connection;
    let url = format!("sqlite://{}?mode=ro", database.display());
    let Ok(mut db) = sqlx::SqliteConnection::connect(&url).await else {
        return Vec::new();
    };
    sqlx::query_as::<_, (i64, i64)>(
        "SELECT seq, t_ns FROM frames WHERE session_id = ? AND node = ? ORDER BY seq",
    )
    .bind(session)
    .bind(node)
    .fetch_all(&mut db)
    .await
    .unwrap_or_default()
    .into_iter()
    .map(|(seq, t)| (seq as u64, t))
    .collect()
}

/// A child process that is killed when dropped, so a test that fails leaves no server behind
/// it (a `boothcap demo` left running loads the machine for every test after it).
pub struct ChildGuard(pub std::process::Child);

impl std::ops::Deref for ChildGuard {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for ChildGuard {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Runs a python3 snippet when python3 has `modules`; `None` (with a message) when it has not.
pub fn python(modules: &str, script: &str, args: &[&Path]) -> Option<String> {
    let probe = std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        reader_missing(&format!("python3 with {modules} is not available"));
        return None;
    }
    Some(run_python(modules, script, args))
}

/// Runs a python3 snippet (its modules checked by the caller): its trimmed stdout; a failure
/// fails the test with its stderr.
fn run_python(modules: &str, script: &str, args: &[&Path]) -> String {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "{modules}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// A missing external reader fails the test (`bash tests/run` installs them all), unless
/// `BOOTHCAP_SKIP_READERS=1` says to skip those checks on a machine without them.
pub fn reader_missing(what: &str) {
    assert!(
        std::env::var("BOOTHCAP_SKIP_READERS").is_ok_and(|v| v == "1"),
        "{what}: `bash tests/run` installs the readers; set BOOTHCAP_SKIP_READERS=1 to skip \
         the cross-checks against them"
    );
    println!("BOOTHCAP_SKIP_READERS=1: skipping a check: {what}");
}

/// Runs a python3 snippet that needs `modules`; a missing module fails the test with what to
/// install (`bash tests/run` installs them), with no way to skip.
pub fn python_required(modules: &str, script: &str, args: &[&Path]) -> String {
    let probe = std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output()
        .expect("python3 runs (the interop tests need it)");
    assert!(
        probe.status.success(),
        "python3 cannot import {modules}: `bash tests/run` installs them (PY_PACKAGES): {}",
        String::from_utf8_lossy(&probe.stderr)
    );
    run_python(modules, script, args)
}

pub fn which(program: &str) -> Option<std::path::PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|p| p.join(program))
            .find(|p| p.is_file())
    })
}

/// Runs the built `boothcap` binary with `args`, as a user would.
pub fn boothcap(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(args)
        .output()
        .expect("run boothcap")
}

/// The one JSON object a successful `boothcap … --json` printed.
pub fn stdout_json(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "boothcap failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

/// A file of `../shared/data/`.
pub fn data(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(path)
}

/// Two simulated cameras of a two-camera booth streaming to an aggregator, `blue` fused live.
pub struct TwoSimNodes {
    stop: CancellationToken,
    nodes: [JoinHandle<Result<(), boothcap_node::NodeError>>; 2],
}

impl TwoSimNodes {
    /// Starts `cam1` and `cam2` and waits until both are connected and `blue` is fused live.
    pub async fn start(agg: &Aggregator) -> Self {
        let stop = CancellationToken::new();
        let nodes = [
            start_node("cam1", &agg.ws(), 0, 2, &stop),
            start_node("cam2", &agg.ws(), 1, 2, &stop),
        ];
        wait_nodes(agg, 2).await;
        wait_live_samples(agg, "blue", 15, Duration::from_secs(30)).await;
        Self { stop, nodes }
    }

    /// Stops both nodes and waits for them to end.
    pub async fn stop(self) {
        self.stop.cancel();
        for node in self.nodes {
            let _ = node.await;
        }
    }
}

/// Starts a recording named `name` over REST: its session id.
pub async fn start_recording(agg: &Aggregator, name: &str) -> i64 {
    let session: serde_json::Value = reqwest::Client::new()
        .post(agg.url("/api/sessions"))
        .json(&serde_json::json!({ "name": name }))
        .send()
        .await
        .expect("POST /api/sessions")
        .json()
        .await
        .expect("session");
    session["id"].as_i64().expect("id")
}

/// Stops recording `id` over REST (200 asserted): the stopped session.
pub async fn stop_recording(agg: &Aggregator, id: i64) -> serde_json::Value {
    let r = reqwest::Client::new()
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(r.status().as_u16(), 200, "stopping session {id}");
    r.json().await.expect("session")
}

/// The simulated booth's part, its true surface as a boothcap mesh (booth frame, metres).
pub fn part_mesh() -> boothcap_scan::Mesh {
    let surface = boothcap_sim::scan_scene().parts[0].surface_mesh_booth();
    boothcap_scan::Mesh {
        vertices_m: surface
            .vertices_m
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect(),
        triangles: surface.triangles,
    }
}
