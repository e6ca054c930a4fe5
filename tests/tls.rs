//! TLS and CORS end to end: an aggregator serving HTTPS and WSS with a certificate from a private
//! CA made here (rcgen), a node that trusts the CA streaming marker batches that get stored, a
//! node that does not trust it failing verification (and retrying, never falling back to plain),
//! bad certificate files refused at start-up, graceful shutdown over TLS, and CORS preflights
//! allowed only for listed origins.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use boothcap_loadtest::{SyntheticNode, SyntheticOptions};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// PEM files of a private CA and a `localhost`/`127.0.0.1` server certificate it signed.
struct Pki {
    ca_pem: PathBuf,
    cert_pem: PathBuf,
    key_pem: PathBuf,
}

fn make_pki(dir: &Path) -> Pki {
    use rcgen::{
        BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair,
        KeyUsagePurpose,
    };
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).expect("CA params");
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "boothcap test CA");
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().expect("CA key"))
        .expect("CA certificate");
    let leaf_key = KeyPair::generate().expect("server key");
    let mut leaf_params =
        CertificateParams::new(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])
            .expect("server params");
    leaf_params
        .distinguished_name
        .push(DnType::CommonName, "boothcap aggregator");
    let leaf = leaf_params
        .signed_by(&leaf_key, &ca)
        .expect("server certificate");
    let pki = Pki {
        ca_pem: dir.join("ca.pem"),
        cert_pem: dir.join("aggregator.pem"),
        key_pem: dir.join("aggregator.key"),
    };
    std::fs::write(&pki.ca_pem, ca.as_ref().pem()).expect("write CA");
    std::fs::write(&pki.cert_pem, leaf.pem()).expect("write cert");
    std::fs::write(&pki.key_pem, leaf_key.serialize_pem()).expect("write key");
    pki
}

struct Server {
    addr: SocketAddr,
    shutdown: CancellationToken,
    task: JoinHandle<Result<(), boothcap_aggregator::AggregatorError>>,
}

impl Server {
    async fn start(config: boothcap_aggregator::Config) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let shutdown = CancellationToken::new();
        let task = tokio::spawn(boothcap_aggregator::run(config, listener, shutdown.clone()));
        Self {
            addr,
            shutdown,
            task,
        }
    }

    fn https(&self, path: &str) -> String {
        format!("https://localhost:{}{path}", self.addr.port())
    }

    fn http(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    async fn wait_healthy(&self, client: &reqwest::Client, url: &str) {
        for _ in 0..200 {
            if let Ok(r) = client.get(url).send().await {
                if r.status().is_success() {
                    return;
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("aggregator never answered {url}");
    }

    /// Graceful stop; returns within 5 s or panics.
    async fn stop(self) {
        self.shutdown.cancel();
        tokio::time::timeout(Duration::from_secs(5), self.task)
            .await
            .expect("aggregator stops within 5 s")
            .expect("task joins")
            .expect("aggregator ran cleanly");
    }
}

fn tls_config(data_dir: &Path, pki: &Pki) -> boothcap_aggregator::Config {
    let mut config = boothcap_aggregator::Config::new(data_dir.to_path_buf());
    config.tls = Some(boothcap_aggregator::tls::TlsFiles {
        cert_pem: pki.cert_pem.clone(),
        key_pem: pki.key_pem.clone(),
    });
    config
}

fn client_trusting(ca_pem: &Path) -> reqwest::Client {
    let ca = reqwest::Certificate::from_pem(&std::fs::read(ca_pem).expect("read CA"))
        .expect("CA certificate");
    reqwest::Client::builder()
        .add_root_certificate(ca)
        .build()
        .expect("client")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_trusting_the_ca_streams_over_wss_and_one_that_does_not_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pki = make_pki(dir.path());
    let agg = Server::start(tls_config(&dir.path().join("data"), &pki)).await;
    let https = client_trusting(&pki.ca_pem);
    agg.wait_healthy(&https, &agg.https("/healthz")).await;

    // The port speaks TLS only: a plain HTTP request gets no answer from the API.
    let plain = reqwest::Client::new()
        .get(agg.http("/healthz"))
        .send()
        .await;
    assert!(
        plain.as_ref().map_or(true, |r| !r.status().is_success()),
        "plain HTTP on the TLS port must not be served: {plain:?}"
    );
    // Without the CA, HTTPS does not verify.
    let untrusted = reqwest::Client::new()
        .get(agg.https("/healthz"))
        .send()
        .await;
    assert!(untrusted.is_err(), "an untrusted certificate must fail");

    let stop = CancellationToken::new();
    let wss = format!("wss://localhost:{}", agg.addr.port());
    let mut trusting = SyntheticOptions::new("tls-ok", &wss, 0, 2);
    trusting.tls =
        Some(boothcap_node::tls::client_config(Some(&pki.ca_pem)).expect("client config"));
    let mut distrusting = SyntheticOptions::new("tls-no-ca", &wss, 1, 2);
    distrusting.tls = Some(boothcap_node::tls::client_config(None).expect("client config"));
    let good = SyntheticNode::start(trusting, stop.clone());
    let bad = SyntheticNode::start(distrusting, stop.clone());

    // Wait for the trusted node to be connected with a clock offset.
    let mut connected = false;
    for _ in 0..300 {
        let nodes: serde_json::Value = https
            .get(agg.https("/api/nodes"))
            .send()
            .await
            .expect("GET /api/nodes")
            .json()
            .await
            .expect("json");
        let node = nodes
            .as_array()
            .and_then(|a| a.iter().find(|n| n["name"] == "tls-ok"))
            .cloned();
        if node.is_some_and(|n| n["connected"] == true && n["clock_offset_ms"].is_number()) {
            connected = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(connected, "the node trusting the CA connects over wss://");

    let session: serde_json::Value = https
        .post(agg.https("/api/sessions"))
        .json(&serde_json::json!({"name": "over TLS"}))
        .send()
        .await
        .expect("start")
        .json()
        .await
        .expect("json");
    let id = session["id"].as_i64().expect("id");
    // A margin, not a wait for a condition: the first batch's capture time, mapped by the
    // node's estimated clock offset (a few ms off), must fall after the session's start.
    tokio::time::sleep(Duration::from_millis(50)).await;
    good.begin();
    bad.begin();
    // Let the good node produce a few seconds' worth while the bad one keeps retrying.
    let mut tries = 0;
    while good.produced().len() < 60 || bad.stats().last_error.is_none() {
        tries += 1;
        assert!(tries < 600, "nodes make no progress");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    good.end_capture();
    let produced = tokio::time::timeout(Duration::from_secs(60), good.join())
        .await
        .expect("the node drains within 60 s");
    let stopped = https
        .post(agg.https(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stopped.status(), 200);

    let bad_stats = bad.stats();
    assert_eq!(bad_stats.connects, 0, "no connection without the CA");
    let why = bad_stats.last_error.expect("an error is reported");
    assert!(
        why.contains("TLS") && why.contains("certificate"),
        "the node says its certificate check failed: {why}"
    );
    let nodes: serde_json::Value = https
        .get(agg.https("/api/nodes"))
        .send()
        .await
        .expect("GET")
        .json()
        .await
        .expect("json");
    assert!(
        !nodes
            .as_array()
            .expect("array")
            .iter()
            .any(|n| n["name"] == "tls-no-ca"),
        "the refused node never reached the aggregator: {nodes}"
    );
    bad.abort();
    stop.cancel();
    agg.stop().await;

    let storage = boothcap_aggregator::Storage::open(&dir.path().join("data"))
        .await
        .expect("open storage");
    let stored: Vec<u64> = storage
        .frames(id, "tls-ok")
        .await
        .expect("frames")
        .into_iter()
        .map(|(s, _)| s)
        .collect();
    let sent: Vec<u64> = produced.iter().map(|(s, _)| *s).collect();
    assert!(sent.len() >= 60, "produced {}", sent.len());
    assert_eq!(stored, sent, "every batch sent over wss:// is stored once");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_certificate_or_key_files_stop_start_up_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pki = make_pki(dir.path());
    let garbage = dir.path().join("garbage.pem");
    std::fs::write(&garbage, "not a certificate\n").expect("write");
    let missing = dir.path().join("missing.pem");
    let check = |cert: &Path, key: &Path, expected: &str| {
        let mut config = boothcap_aggregator::Config::new(dir.path().join("data"));
        config.tls = Some(boothcap_aggregator::tls::TlsFiles {
            cert_pem: cert.to_path_buf(),
            key_pem: key.to_path_buf(),
        });
        let expected = expected.to_owned();
        async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
                .await
                .expect("bind");
            let err = boothcap_aggregator::run(config, listener, CancellationToken::new())
                .await
                .expect_err("start-up must fail");
            let text = err.to_string();
            assert!(text.contains(&expected), "{text:?} names {expected:?}");
        }
    };
    check(&missing, &pki.key_pem, "certificate file").await;
    check(&missing, &pki.key_pem, "missing.pem").await;
    check(&garbage, &pki.key_pem, "garbage.pem").await;
    check(&pki.cert_pem, &garbage, "key file").await;
    check(&pki.cert_pem, &garbage, "garbage.pem").await;
    // A key of another certificate does not fit.
    check(&pki.ca_pem, &pki.key_pem, "does not fit").await;
}

#[test]
fn the_cli_names_a_missing_certificate_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(["aggregator", "--listen", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path())
        .arg("--tls-cert")
        .arg(dir.path().join("nope.pem"))
        .arg("--tls-key")
        .arg(dir.path().join("nope.key"))
        .env_remove("BOOTHCAP_CONFIG")
        .output()
        .expect("run boothcap");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("TLS certificate file") && stderr.contains("nope.pem"),
        "{stderr}"
    );
    // --tls-cert without --tls-key is a usage error.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(["aggregator", "--tls-cert", "a.pem"])
        .env_remove("BOOTHCAP_CONFIG")
        .env_remove("BOOTHCAP_TLS_KEY")
        .output()
        .expect("run boothcap");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
}

/// Sends a CORS preflight for `POST /api/sessions` from `origin`.
async fn preflight(base: &str, origin: &str) -> reqwest::Response {
    reqwest::Client::new()
        .request(reqwest::Method::OPTIONS, format!("{base}/api/sessions"))
        .header("origin", origin)
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "authorization,content-type",
        )
        .send()
        .await
        .expect("OPTIONS")
}

fn header(r: &reqwest::Response, name: &str) -> Option<String> {
    r.headers()
        .get(name)
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cors_is_closed_by_default_and_open_only_to_listed_origins() {
    let dir = tempfile::tempdir().expect("tempdir");
    let plain = reqwest::Client::new();

    // Closed: no CORS headers at all, on a preflight or on a real request.
    let closed = Server::start(boothcap_aggregator::Config::new(dir.path().join("closed"))).await;
    closed.wait_healthy(&plain, &closed.http("/healthz")).await;
    let base = closed.http("");
    let r = preflight(&base, "http://cell-pc.example").await;
    assert_eq!(header(&r, "access-control-allow-origin"), None);
    let r = plain
        .get(closed.http("/api/sessions"))
        .header("origin", "http://cell-pc.example")
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status(), 200);
    assert_eq!(header(&r, "access-control-allow-origin"), None);
    closed.stop().await;

    // Open to one origin, with a token: preflights carry no token and are answered anyway.
    let mut config = boothcap_aggregator::Config::new(dir.path().join("open"));
    config.cors_origins = vec!["http://cell-pc.example:3000".into()];
    config.token = Some("s3cret-token-for-cors".into());
    let open = Server::start(config).await;
    open.wait_healthy(&plain, &open.http("/healthz")).await;
    let base = open.http("");
    let r = preflight(&base, "http://cell-pc.example:3000").await;
    assert!(r.status().is_success(), "{}", r.status());
    assert_eq!(
        header(&r, "access-control-allow-origin").as_deref(),
        Some("http://cell-pc.example:3000")
    );
    let methods = header(&r, "access-control-allow-methods").unwrap_or_default();
    for m in ["GET", "POST", "PUT", "DELETE"] {
        assert!(methods.contains(m), "{m} in {methods:?}");
    }
    let headers = header(&r, "access-control-allow-headers")
        .unwrap_or_default()
        .to_ascii_lowercase();
    assert!(
        headers.contains("authorization") && headers.contains("content-type"),
        "{headers:?}"
    );
    for unlisted in [
        "http://evil.example",
        "http://cell-pc.example",
        "https://cell-pc.example:3000",
    ] {
        let r = preflight(&base, unlisted).await;
        assert_eq!(
            header(&r, "access-control-allow-origin"),
            None,
            "{unlisted} is not allowed"
        );
    }
    // A real request from the listed origin still needs the token, and says who may read it.
    let r = plain
        .get(open.http("/api/sessions"))
        .header("origin", "http://cell-pc.example:3000")
        .bearer_auth("s3cret-token-for-cors")
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status(), 200);
    assert_eq!(
        header(&r, "access-control-allow-origin").as_deref(),
        Some("http://cell-pc.example:3000")
    );
    let r = plain
        .get(open.http("/api/sessions"))
        .header("origin", "http://cell-pc.example:3000")
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status(), 401, "CORS does not open the API");
    open.stop().await;

    // A malformed origin is a start-up error that names it.
    let mut config = boothcap_aggregator::Config::new(dir.path().join("bad"));
    config.cors_origins = vec!["http://cell-pc.example/app".into()];
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let err = boothcap_aggregator::run(config, listener, CancellationToken::new())
        .await
        .expect_err("a bad origin stops start-up");
    assert!(
        err.to_string().contains("http://cell-pc.example/app"),
        "{err}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_reads_tls_and_cors_from_its_config_file_and_stops_gracefully() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pki = make_pki(dir.path());
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let config = dir.path().join("boothcap.toml");
    std::fs::write(
        &config,
        format!(
            "[aggregator]\nlisten = \"127.0.0.1:{port}\"\ndata_dir = {:?}\ntls_cert = {:?}\n\
             tls_key = {:?}\ncors_origins = [\"https://cell-pc.example\"]\n",
            dir.path().join("data"),
            pki.cert_pem,
            pki.key_pem
        ),
    )
    .expect("write config");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(["aggregator", "--config"])
        .arg(&config)
        .env_remove("BOOTHCAP_TOKEN")
        .env_remove("BOOTHCAP_TLS_CERT")
        .env_remove("BOOTHCAP_TLS_KEY")
        .env_remove("BOOTHCAP_CORS_ORIGINS")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn aggregator");
    let https = client_trusting(&pki.ca_pem);
    let base = format!("https://localhost:{port}");
    let mut healthy = false;
    for _ in 0..400 {
        if let Ok(r) = https.get(format!("{base}/healthz")).send().await {
            healthy = r.status().is_success();
            if healthy {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(healthy, "the aggregator serves HTTPS from its config file");
    let r = https
        .request(reqwest::Method::OPTIONS, format!("{base}/api/sessions"))
        .header("origin", "https://cell-pc.example")
        .header("access-control-request-method", "POST")
        .send()
        .await
        .expect("preflight");
    assert_eq!(
        header(&r, "access-control-allow-origin").as_deref(),
        Some("https://cell-pc.example")
    );
    // SIGTERM: the one graceful path, over TLS too.
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let mut exited = None;
    for _ in 0..100 {
        if let Ok(Some(status)) = child.try_wait() {
            exited = Some(status);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let Some(status) = exited else {
        let _ = child.kill();
        panic!("the aggregator did not stop within 5 s of SIGTERM");
    };
    assert!(status.success(), "clean exit: {status}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn under_tls_answers_carry_hsts_and_the_login_cookie_is_secure() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pki = make_pki(dir.path());
    let mut config = tls_config(&dir.path().join("data"), &pki);
    config.token = Some("a-token-for-the-hsts-test".into());
    let agg = Server::start(config).await;
    let https = client_trusting(&pki.ca_pem);
    agg.wait_healthy(&https, &agg.https("/healthz")).await;
    let r = https.get(agg.https("/healthz")).send().await.expect("GET");
    assert_eq!(
        header(&r, "strict-transport-security").as_deref(),
        Some("max-age=31536000")
    );
    let login = https
        .post(agg.https("/api/login"))
        .json(&serde_json::json!({"token": "a-token-for-the-hsts-test"}))
        .send()
        .await
        .expect("login");
    assert_eq!(login.status().as_u16(), 204);
    let cookie = header(&login, "set-cookie").expect("a login cookie");
    assert!(cookie.contains("; Secure"), "{cookie}");
    agg.stop().await;
}
