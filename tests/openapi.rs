//! The REST API's OpenAPI description (issue 15, item 2) against a real aggregator on
//! 127.0.0.1:0 with two simulated nodes and a recorded session: `/api/openapi.json` is a valid
//! OpenAPI 3.1 document (checked by PyPI's `openapi-spec-validator`), it lists exactly the
//! routes of `access::ROUTES` (but the WebSockets) and each operation is served; every JSON
//! answer of a GET matches its declared schema (checked by `openapi-schema-validator`);
//! `/api/version` names the protocol; sessions page with `limit`/`before`/`after`; a query
//! string an operation does not take is refused with what was wrong.

mod common;

use std::collections::BTreeSet;
use std::time::Duration;

use boothcap_aggregator::access::ROUTES;
use common::{
    Aggregator, TwoSimNodes, json, python_required, start_recording, stop_recording,
    wait_session_samples,
};
use serde_json::{Value, json};

/// Status and body of a request (`x-boothcap` set, as the dashboard's writes are).
async fn call(method: &str, url: &str) -> (u16, String) {
    let method = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
    let r = reqwest::Client::new()
        .request(method, url)
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("request");
    let status = r.status().as_u16();
    (status, r.text().await.expect("body"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_description_is_valid_lists_every_route_and_matches_what_is_served() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(&dir.path().join("data"), None).await;
    let nodes = TwoSimNodes::start(&agg).await;
    let first = start_recording(&agg, "older").await;
    stop_recording(&agg, first).await;
    let id = start_recording(&agg, "openapi").await;
    wait_session_samples(&agg, id, 30, Duration::from_secs(60)).await;
    stop_recording(&agg, id).await;

    // The document itself, validated by the tool API clients' generators use.
    let (status, text) = call("GET", &agg.url("/api/openapi.json")).await;
    assert_eq!(status, 200, "{text}");
    let spec: Value = serde_json::from_str(&text).expect("JSON");
    assert!(
        spec["openapi"]
            .as_str()
            .is_some_and(|v| v.starts_with("3.1")),
        "{}",
        spec["openapi"]
    );
    let spec_path = dir.path().join("openapi.json");
    std::fs::write(&spec_path, &text).expect("write spec");
    let verdict = python_required(
        "openapi_spec_validator",
        "import sys\n\
         from openapi_spec_validator import validate\n\
         from openapi_spec_validator.readers import read_from_filename\n\
         spec, _ = read_from_filename(sys.argv[1])\n\
         validate(spec)\n\
         print('valid', len(spec['paths']))",
        &[&spec_path],
    );
    assert!(verdict.starts_with("valid"), "{verdict}");

    // Its operations are the role table's routes (the WebSockets are not REST).
    let mut ops = BTreeSet::new();
    for (path, item) in spec["paths"].as_object().expect("paths") {
        for (method, op) in item.as_object().expect("item") {
            ops.insert((method.to_uppercase(), path.clone()));
            let text = op["description"].as_str().unwrap_or("");
            assert!(text.contains("Needs: "), "{method} {path} says no role");
        }
    }
    let table: BTreeSet<(String, String)> = ROUTES
        .iter()
        .filter(|(_, p, _)| !p.starts_with("/ws/"))
        .map(|(m, p, _)| (m.to_string(), p.to_string()))
        .chain([
            ("GET".to_owned(), "/healthz".to_owned()),
            ("POST".to_owned(), "/api/login".to_owned()),
        ])
        .collect();
    assert_eq!(ops, table, "the description and access::ROUTES differ");

    // Every operation is routed: with a missing resource it answers its own error, never
    // 405 or the unknown-path fallback. GETs with JSON answers are kept for the schemas.
    let calibration = json(&agg.url("/api/calibrations")).await[0]["id"].as_i64();
    let mut answers = Vec::new();
    for (method, path) in &ops {
        if method == "DELETE" && path == "/api/sessions/{id}" {
            continue; // checked below, last
        }
        let url_path = path
            .replace(
                "/api/calibrations/{id}",
                &format!("/api/calibrations/{}", calibration.unwrap_or(999_999)),
            )
            .replace("{id}", &id.to_string())
            .replace("{name}", "no-such-name");
        let (status, body) = call(method, &agg.url(&url_path)).await;
        assert_ne!(status, 405, "{method} {path}: {body}");
        assert!(
            !body.contains("no API route"),
            "{method} {path} is not routed: {body}"
        );
        if method == "GET"
            && let Ok(value) = serde_json::from_str::<Value>(&body)
        {
            answers.push(json!({"path": path, "status": status, "body": value}));
        }
    }
    assert!(answers.len() >= 15, "only {} JSON answers", answers.len());
    let answers_path = dir.path().join("answers.json");
    std::fs::write(
        &answers_path,
        serde_json::to_string(&answers).expect("json"),
    )
    .expect("write");
    // Each answer against its status's schema (or `default`, the error body), with the
    // document's components to resolve references in.
    let checked = python_required(
        "openapi_schema_validator",
        "import json, sys\n\
         from openapi_schema_validator import validate, OAS31Validator\n\
         spec = json.load(open(sys.argv[1]))\n\
         answers = json.load(open(sys.argv[2]))\n\
         n = 0\n\
         for a in answers:\n\
         \x20   responses = spec['paths'][a['path']]['get']['responses']\n\
         \x20   r = responses.get(str(a['status'])) or responses['default']\n\
         \x20   content = r.get('content', {}).get('application/json')\n\
         \x20   if content is None:\n\
         \x20       sys.exit(f\"{a['path']}: {a['status']} declares no JSON body\")\n\
         \x20   schema = dict(content['schema'], components=spec['components'])\n\
         \x20   try:\n\
         \x20       validate(a['body'], schema, cls=OAS31Validator)\n\
         \x20   except Exception as e:\n\
         \x20       sys.exit(f\"{a['path']} ({a['status']}): {e}\")\n\
         \x20   n += 1\n\
         print('checked', n)",
        &[&spec_path, &answers_path],
    );
    assert_eq!(checked, format!("checked {}", answers.len()), "{checked}");

    // The version a client checks first.
    let version = json(&agg.url("/api/version")).await;
    assert_eq!(version["product"], "boothcap");
    assert_eq!(
        version["protocol"],
        format!(
            "{}.{}",
            boothcap_protocol::PROTOCOL_MAJOR,
            boothcap_protocol::PROTOCOL_MINOR
        )
    );
    assert_eq!(version["openapi"], spec["openapi"]);

    // Paging: newest first; before/after take an id.
    let page = |q: &str| agg.url(&format!("/api/sessions?{q}"));
    let one = json(&page("limit=1")).await;
    assert_eq!(one.as_array().map(Vec::len), Some(1));
    assert_eq!(one[0]["id"], id);
    let older = json(&page(&format!("before={id}"))).await;
    assert_eq!(older[0]["id"], first, "{older}");
    let newer = json(&page(&format!("after={first}&limit=5"))).await;
    assert_eq!(newer.as_array().map(Vec::len), Some(1), "{newer}");
    for (q, says) in [
        ("limit=0", "limit"),
        ("limit=many", "limit"),
        ("limt=5", "unknown field `limt`"),
    ] {
        let (status, body) = call("GET", &page(q)).await;
        assert_eq!(status, 400, "?{q}: {body}");
        assert!(body.contains(says), "?{q}: {body}");
    }
    // An operation without query parameters refuses one, naming it.
    let (status, body) = call("GET", &agg.url("/api/nodes?verbose=1")).await;
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("unknown query parameter `verbose`"), "{body}");
    // One that parses its own says which options it has.
    let (status, body) = call(
        "GET",
        &agg.url(&format!(
            "/api/sessions/{id}/export?format=csv&colour_map=1"
        )),
    )
    .await;
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("options are format"), "{body}");

    // Deleting is routed too (the session goes).
    let (status, body) = call("DELETE", &agg.url(&format!("/api/sessions/{first}"))).await;
    assert_eq!(status, 204, "{body}");
    nodes.stop().await;
    agg.stop().await;
}

#[tokio::test]
async fn the_description_needs_a_token_where_the_api_does() {
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), Some("a-token-for-the-openapi-test-0123")).await;
    let (status, _) = call("GET", &agg.url("/api/openapi.json")).await;
    assert_eq!(status, 401);
    let r = reqwest::Client::new()
        .get(agg.url("/api/openapi.json"))
        .bearer_auth("a-token-for-the-openapi-test-0123")
        .send()
        .await
        .expect("GET");
    assert_eq!(r.status().as_u16(), 200);
    let spec: Value = r.json().await.expect("JSON");
    // The public operations say so; the others name both ways to authenticate.
    assert_eq!(spec["paths"]["/healthz"]["get"]["security"], json!([{}]));
    assert_eq!(
        spec["paths"]["/api/nodes"]["get"]["security"],
        json!([{"bearer": []}, {"cookie": []}])
    );
    agg.stop().await;
}
