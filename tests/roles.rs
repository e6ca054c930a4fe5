//! Roles, named tokens, logins and the audit log (issue 16, items 5 and 8) against a real
//! aggregator on 127.0.0.1:0 and the real `boothcap token` / `boothcap audit` commands: every
//! route × role answers exactly as `access::ROUTES` says (and that table matches the router's
//! sources), node tokens stream only as their nodes, secrets are stored hashed, logins are
//! session ids that die with their token, wrong tokens are rate-limited, and every write is
//! audited and exported in a CSV that pandas reads.

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use boothcap_aggregator::access::{ROUTES, Role};
use common::Aggregator;
use futures_util::{SinkExt, StreamExt};
use reqwest::StatusCode;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const ADMIN: &str = "the-configured-admin-token-0123";

fn boothcap(args: &[&str]) -> std::process::Output {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(args)
        .env_remove("BOOTHCAP_CONFIG")
        .env_remove("BOOTHCAP_DATA_DIR")
        .output()
        .expect("run boothcap");
    assert!(
        out.status.success(),
        "boothcap {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Creates a token with the CLI (on the data dir, while the aggregator runs); returns its secret.
fn create_token(dir: &Path, name: &str, role: &str, nodes: Option<&str>) -> String {
    let dir = dir.to_str().expect("utf-8 dir");
    let mut args = vec![
        "token",
        "create",
        "--data-dir",
        dir,
        name,
        "--role",
        role,
        "--json",
    ];
    if let Some(n) = nodes {
        args.extend(["--nodes", n]);
    }
    let out = boothcap(&args);
    let v: Value = serde_json::from_slice(&out.stdout).expect("token JSON");
    assert_eq!(v["name"], name);
    assert_eq!(v["role"], role);
    v["secret"].as_str().expect("secret").to_owned()
}

fn http() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(20))
        .build()
        .expect("client")
}

/// A request to a route template with placeholders filled with ids and names that do not exist.
async fn call(agg: &Aggregator, method: &str, template: &str, bearer: &str) -> StatusCode {
    let path = template
        .replace("{id}", "999999")
        .replace("{name}", "no-such-name");
    let method = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
    let mut req = http()
        .request(method.clone(), agg.url(&path))
        .bearer_auth(bearer);
    if method == reqwest::Method::POST || method == reqwest::Method::PUT {
        req = req.header("content-type", "application/json").body("{}");
    }
    req.send().await.expect("request").status()
}

fn hello(node: &str) -> String {
    format!(
        r#"{{"type":"hello","protocol":"1.1","node":"{node}","camera":{{"model":"t","width":640,"height":480,"fx":525,"fy":525,"cx":319.5,"cy":239.5,"depth_registered":true}},"markers":["blue"]}}"#
    )
}

/// Opens `/ws/{path}` with a bearer token: `Ok(socket)` or `Err(http status)`.
async fn ws(
    agg: &Aggregator,
    path: &str,
    bearer: &str,
) -> Result<
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    u16,
> {
    let mut req = format!("{}/ws/{path}", agg.ws())
        .into_client_request()
        .expect("request");
    req.headers_mut().insert(
        "authorization",
        format!("Bearer {bearer}").parse().expect("header"),
    );
    match tokio_tungstenite::connect_async(req).await {
        Ok((socket, _)) => Ok(socket),
        Err(tokio_tungstenite::tungstenite::Error::Http(res)) => Err(res.status().as_u16()),
        Err(e) => panic!("ws {path}: {e}"),
    }
}

/// The first text message (or the close reason) after a hello.
async fn answer_to_hello(
    socket: &mut tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
    node: &str,
) -> String {
    socket
        .send(Message::text(hello(node)))
        .await
        .expect("hello");
    let msg = tokio::time::timeout(Duration::from_secs(5), socket.next())
        .await
        .expect("an answer within 5 s")
        .expect("a message")
        .expect("no socket error");
    match msg {
        Message::Text(t) => t.to_string(),
        Message::Close(Some(f)) => format!("close: {}", f.reason),
        other => format!("{other:?}"),
    }
}

/// The (method, path) pairs the router registers behind the token check: every operation of
/// the OpenAPI description (which `utoipa_axum::routes!` builds from the same list as the
/// router) but the public ones, and the WebSockets, read from the plain
/// `.route("PATH", get(..))` calls in `server/aggregator/src/http/*.rs`.
fn routes_in_sources() -> BTreeSet<(String, String)> {
    let mut out = BTreeSet::new();
    let spec = serde_json::to_value(boothcap_aggregator::http::openapi::spec()).expect("spec");
    for (path, item) in spec["paths"].as_object().expect("paths") {
        if path == "/api/login" || path == "/healthz" {
            continue;
        }
        for method in item.as_object().expect("item").keys() {
            out.insert((method.to_uppercase(), path.clone()));
        }
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("server/aggregator/src/http");
    for entry in std::fs::read_dir(&dir).expect("http dir") {
        let text = std::fs::read_to_string(entry.expect("entry").path()).expect("source");
        for call in text.split(".route(\"").skip(1) {
            let path = call.split('"').next().expect("path literal").to_owned();
            if path.ends_with("{*rest}") {
                continue;
            }
            let handler = &call[..call.find(')').unwrap_or(call.len())];
            assert!(
                handler.contains("get("),
                "{path}: only the WebSockets are plain routes"
            );
            out.insert(("GET".to_owned(), path));
        }
    }
    out
}

#[test]
fn the_role_table_lists_exactly_the_routes_the_router_has() {
    let sources = routes_in_sources();
    let table: BTreeSet<(String, String)> = ROUTES
        .iter()
        .map(|(m, p, _)| (m.to_string(), p.to_string()))
        .collect();
    assert!(sources.len() > 30, "found only {} routes", sources.len());
    let missing: Vec<_> = sources.difference(&table).collect();
    let stale: Vec<_> = table.difference(&sources).collect();
    assert!(
        missing.is_empty() && stale.is_empty(),
        "routes without a role in access::ROUTES: {missing:?}; listed but not routed: {stale:?}"
    );
}

#[tokio::test]
async fn every_route_and_role_answers_as_the_table_says() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), Some(ADMIN)).await;
    let tokens = [
        (
            Role::Viewer,
            create_token(dir.path(), "viewer-1", "viewer", None),
        ),
        (
            Role::Operator,
            create_token(dir.path(), "operator-1", "operator", None),
        ),
        (
            Role::Admin,
            create_token(dir.path(), "admin-1", "admin", None),
        ),
        (
            Role::Node,
            create_token(dir.path(), "cam1-host", "node", Some("cam1")),
        ),
        (Role::Admin, ADMIN.to_owned()),
    ];
    let mut checked = 0;
    for (role, secret) in &tokens {
        for &(method, template, need) in ROUTES {
            if template.starts_with("/ws/") {
                continue;
            }
            let status = call(&agg, method, template, secret).await;
            if role.allows(need) {
                assert!(
                    status != StatusCode::FORBIDDEN && status != StatusCode::UNAUTHORIZED,
                    "{role:?} {method} {template}: {status}, but the table allows it"
                );
            } else {
                assert_eq!(
                    status,
                    StatusCode::FORBIDDEN,
                    "{role:?} {method} {template}: the table refuses it"
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 150, "{checked} route × role checks");
    // A wrong token: 401 (one only: wrong tokens count against this address).
    let status = call(&agg, "GET", "/api/sessions", "not-a-token-of-this-booth").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);

    // WebSockets: the live view for readers, ingest for nodes (as their own names) and admin.
    let [viewer, operator, _, node, admin] = &tokens;
    assert!(
        ws(&agg, "live", &viewer.1).await.is_ok(),
        "viewer reads live"
    );
    assert_eq!(ws(&agg, "live", &node.1).await.err(), Some(403));
    assert_eq!(ws(&agg, "ingest", &viewer.1).await.err(), Some(403));
    assert_eq!(ws(&agg, "ingest", &operator.1).await.err(), Some(403));
    let mut own = ws(&agg, "ingest", &node.1).await.expect("node ingests");
    let welcome = answer_to_hello(&mut own, "cam1").await;
    assert!(welcome.contains("\"welcome\""), "cam1: {welcome}");
    let mut other = ws(&agg, "ingest", &node.1).await.expect("upgrade");
    let refused = answer_to_hello(&mut other, "cam2").await;
    assert!(
        refused.starts_with("close:") && refused.contains("cam2"),
        "a node token streams only as its own nodes: {refused}"
    );
    let mut any = ws(&agg, "ingest", &admin.1).await.expect("admin ingests");
    let welcome = answer_to_hello(&mut any, "cam9").await;
    assert!(welcome.contains("\"welcome\""), "admin: {welcome}");
    agg.stop().await;
}

#[tokio::test]
async fn secrets_are_stored_hashed_logins_are_session_ids_and_revoking_ends_both() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), Some(ADMIN)).await;
    let secret = create_token(dir.path(), "cell-pc", "operator", None);
    assert!(secret.len() >= boothcap_aggregator::access::MIN_TOKEN_CHARS);
    let client = http();
    let ok = client
        .get(agg.url("/api/sessions"))
        .bearer_auth(&secret)
        .send()
        .await
        .expect("get");
    assert_eq!(ok.status(), StatusCode::OK, "a new token works at once");

    // The login cookie is a session id, not the token, and HttpOnly + SameSite.
    let login = client
        .post(agg.url("/api/login"))
        .json(&json!({"token": secret}))
        .send()
        .await
        .expect("login");
    assert_eq!(login.status(), StatusCode::NO_CONTENT);
    let set_cookie = login
        .headers()
        .get("set-cookie")
        .and_then(|v| v.to_str().ok())
        .expect("cookie")
        .to_owned();
    assert!(set_cookie.contains("HttpOnly") && set_cookie.contains("SameSite=Strict"));
    let session = set_cookie
        .split(';')
        .next()
        .and_then(|kv| kv.split_once('='))
        .map(|(_, v)| v.to_owned())
        .expect("cookie value");
    assert!(
        !session.contains(&secret) && session.len() >= 32,
        "{set_cookie}"
    );
    let with_cookie = |path: &str| {
        client
            .get(agg.url(path))
            .header(
                "cookie",
                format!("{}={session}", boothcap_aggregator::auth::COOKIE),
            )
            .send()
    };
    let who: Value = with_cookie("/api/whoami")
        .await
        .expect("whoami")
        .json()
        .await
        .expect("json");
    assert_eq!(who["name"], "cell-pc");
    assert_eq!(who["role"], "operator");
    assert_eq!(who["tokens_required"], true);

    // Last use is recorded (the list never shows a secret or its hash).
    let list = boothcap(&[
        "token",
        "list",
        "--data-dir",
        dir.path().to_str().expect("dir"),
        "--json",
    ]);
    let list: Value = serde_json::from_slice(&list.stdout).expect("list JSON");
    let row = list
        .as_array()
        .and_then(|a| a.iter().find(|t| t["name"] == "cell-pc"))
        .expect("listed");
    assert!(row["last_used_ns"].as_i64().is_some(), "{row}");
    assert!(!list.to_string().contains(&secret));

    // Revoked on the data dir while the aggregator runs: the bearer and the login stop at once.
    boothcap(&[
        "token",
        "revoke",
        "--data-dir",
        dir.path().to_str().expect("dir"),
        "cell-pc",
    ]);
    let after = client
        .get(agg.url("/api/sessions"))
        .bearer_auth(&secret)
        .send()
        .await
        .expect("get");
    assert_eq!(after.status(), StatusCode::UNAUTHORIZED);
    let after = with_cookie("/api/sessions").await.expect("get");
    assert_eq!(after.status(), StatusCode::UNAUTHORIZED);

    // A node token cannot sign in to the dashboard.
    let node = create_token(dir.path(), "cam1-host", "node", Some("cam1"));
    let login = client
        .post(agg.url("/api/login"))
        .json(&json!({"token": node}))
        .send()
        .await
        .expect("login");
    let status = login.status();
    let text = login.text().await.unwrap_or_default();
    assert_eq!(status, StatusCode::FORBIDDEN, "{text}");
    agg.stop().await;
    // Only the hash is on disk: not in the database file nor its write-ahead log. (Read once the
    // aggregator has stopped: closing another descriptor of a database file in the process that
    // has it open drops SQLite's POSIX locks, which corrupts it.)
    let mut bytes = Vec::new();
    for name in ["boothcap.sqlite", "boothcap.sqlite-wal"] {
        if let Ok(b) = std::fs::read(dir.path().join(name)) {
            bytes.extend(b);
        }
    }
    let holds = |needle: &str| bytes.windows(needle.len()).any(|w| w == needle.as_bytes());
    assert!(!holds(&secret), "the secret is stored in the clear");
    assert!(
        holds(&boothcap_aggregator::access::secret_sha256(&secret)),
        "its hash is stored"
    );
}

#[tokio::test]
async fn wrong_tokens_are_rate_limited_per_address_and_audited() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), Some(ADMIN)).await;
    let client = http();
    let login = |token: &str| {
        client
            .post(agg.url("/api/login"))
            .json(&json!({ "token": token }))
            .send()
    };
    for i in 0..boothcap_aggregator::access::MAX_FAILURES {
        let r = login(&format!("guess-number-{i:06}-xxxx"))
            .await
            .expect("login");
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "guess {i}");
    }
    // Past the limit the address waits, even with the right token, on login and bearer alike.
    let r = login(ADMIN).await.expect("login");
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    let wait: u64 = r
        .headers()
        .get("retry-after")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok())
        .expect("Retry-After");
    assert!((1..=60).contains(&wait), "{wait}");
    let r = client
        .get(agg.url("/api/sessions"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .expect("get");
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    // Each failure is in the audit log (read from the database: this address is locked out).
    let storage = boothcap_aggregator::storage::Storage::open(dir.path())
        .await
        .expect("open");
    let log = storage.audit_log(100, None).await.expect("audit");
    let failed = log
        .iter()
        .filter(|r| r.action == "POST /api/login" && r.status == 401 && r.actor == "?")
        .count();
    assert_eq!(failed, boothcap_aggregator::access::MAX_FAILURES, "{log:?}");
    assert!(log.iter().all(|r| r.peer == "127.0.0.1"), "{log:?}");
    agg.stop().await;
}

#[tokio::test]
async fn every_write_is_audited_with_its_actor_and_boothcap_audit_exports_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), Some(ADMIN)).await;
    let operator = create_token(dir.path(), "painter-pc", "operator", None);
    let viewer = create_token(dir.path(), "viewer-1", "viewer", None);
    let client = http();
    let started: Value = client
        .post(agg.url("/api/sessions"))
        .bearer_auth(&operator)
        .json(&json!({"name": "audited"}))
        .send()
        .await
        .expect("start")
        .json()
        .await
        .expect("json");
    let id = started["id"].as_i64().expect("session id");
    let stop = client
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .bearer_auth(&operator)
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert!(stop.status().is_success(), "{}", stop.status());
    let delete = client
        .delete(agg.url(&format!("/api/sessions/{id}")))
        .bearer_auth(&viewer)
        .send()
        .await
        .expect("delete");
    assert_eq!(delete.status(), StatusCode::FORBIDDEN);
    let delete = client
        .delete(agg.url(&format!("/api/sessions/{id}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .expect("delete");
    assert!(delete.status().is_success(), "{}", delete.status());

    // Admins read it over REST; others may not.
    let log: Value = client
        .get(agg.url("/api/audit?limit=10"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .expect("audit")
        .json()
        .await
        .expect("json");
    let entries: Vec<(String, String, i64)> = log
        .as_array()
        .expect("array")
        .iter()
        .map(|e| {
            (
                e["actor"].as_str().unwrap_or("").to_owned(),
                e["action"].as_str().unwrap_or("").to_owned(),
                e["status"].as_i64().unwrap_or(0),
            )
        })
        .collect();
    let want = [
        (
            "admin".to_owned(),
            format!("DELETE /api/sessions/{id}"),
            204,
        ),
        (
            "viewer-1".to_owned(),
            format!("DELETE /api/sessions/{id}"),
            403,
        ),
        (
            "painter-pc".to_owned(),
            format!("POST /api/sessions/{id}/stop"),
            200,
        ),
        (
            "painter-pc".to_owned(),
            "POST /api/sessions".to_owned(),
            201,
        ),
    ];
    assert_eq!(&entries[..4], &want[..], "newest first");
    let r = client
        .get(agg.url("/api/audit"))
        .bearer_auth(&operator)
        .send()
        .await
        .expect("audit");
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    agg.stop().await;

    // `boothcap audit` writes a CSV that pandas reads with the same rows.
    let csv = dir.path().join("audit.csv");
    boothcap(&[
        "audit",
        "--data-dir",
        dir.path().to_str().expect("dir"),
        "-o",
        csv.to_str().expect("path"),
    ]);
    let script = r#"
import json, sys
import pandas as pd
df = pd.read_csv(sys.argv[1])
print(json.dumps({"columns": list(df.columns), "rows": df.head(4)[["actor", "action", "status"]].values.tolist(),
                  "times": pd.to_datetime(df["time"]).notna().all().item()}))
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script, csv.to_str().expect("path")])
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "pandas: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: Value = serde_json::from_slice(&out.stdout).expect("pandas JSON");
    assert_eq!(
        read["columns"],
        json!(["id", "time", "actor", "role", "action", "status", "peer"])
    );
    assert_eq!(read["times"], true, "times parse: {read}");
    let rows = read["rows"].as_array().expect("rows");
    assert_eq!(
        rows[0],
        json!(["admin", format!("DELETE /api/sessions/{id}"), 204])
    );
    assert_eq!(
        rows[1],
        json!(["viewer-1", format!("DELETE /api/sessions/{id}"), 403])
    );
    assert_eq!(rows[3], json!(["painter-pc", "POST /api/sessions", 201]));
}

#[tokio::test]
async fn a_short_token_is_refused_at_start() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut config = boothcap_aggregator::Config::new(dir.path().to_path_buf());
    config.token = Some("short".into());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let err = boothcap_aggregator::run(config, listener, Default::default())
        .await
        .expect_err("refused");
    assert!(err.to_string().contains("at least 16"), "{err}");
}

#[test]
fn token_and_audit_commands_refuse_a_data_dir_without_a_database() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("typo");
    let missing = missing.to_str().expect("utf-8");
    for args in [
        vec!["token", "list", "--data-dir", missing],
        vec!["token", "revoke", "--data-dir", missing, "x"],
        vec!["audit", "--data-dir", missing],
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"))
            .args(&args)
            .output()
            .expect("run boothcap");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains("no boothcap.sqlite in"), "{args:?}: {err}");
    }
    assert!(
        !dir.path().join("typo").exists(),
        "nothing is created on a typo"
    );
}
