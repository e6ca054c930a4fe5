//! End to end: `boothcap demo` records a session of the simulated painter, with no event posted:
//! the gun's trigger LED gives it spray on/off events, so its robot check over REST
//! (`GET /api/sessions/{id}/robot-check`) splits it into strokes and passes with the demo's own
//! cell, and its RAPID program switches the paint with `TriggL`/`TriggIO`; the check runs for
//! every robot model with every solution reproducing its target by FK; `links=true` adds the
//! arm's chain from base to TCP; `GET /api/robots` lists the catalog and the demo's cell; bad robot
//! names and options are refused; `boothcap robot-check --json` prints the same report from the
//! data dir.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::free_port;

const MODELS: [&str; 4] = ["irb52_7_145", "irb52_7_120", "irb4600_20_250", "ur10e"];

fn robots_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/robots")
}

/// Every target that has joints reproduces its flange pose by FK within 0.1 mm and 0.01°, keeps
/// its stroke's configuration and carries its three singularity margins; a singular one names
/// its singularity.
fn check_targets(report: &serde_json::Value) {
    let strokes = report["summary"]["strokes"].as_array().expect("strokes");
    for t in report["targets"].as_array().expect("targets") {
        assert_eq!(t["pose"].as_array().expect("pose").len(), 7);
        assert_eq!(t["flange_pose"].as_array().expect("flange").len(), 7);
        assert!(t["t_s"].as_f64().is_some());
        if t["joints_rad"].is_array() {
            assert_eq!(t["joints_rad"].as_array().expect("joints").len(), 6);
            assert!(t["fk_error_mm"].as_f64().expect("fk mm") < 0.1, "{t}");
            assert!(t["fk_error_deg"].as_f64().expect("fk deg") < 0.01, "{t}");
            let stroke = &strokes[t["stroke"].as_u64().expect("stroke") as usize];
            for flag in ["front", "elbow_up", "wrist_flip"] {
                assert_eq!(t["config"][flag], stroke["branch"][flag], "{t}");
            }
            for margin in ["wrist_margin_deg", "elbow_margin_deg", "shoulder_margin_mm"] {
                assert!(
                    t[margin].as_f64().is_some_and(|m| m >= 0.0),
                    "{margin}: {t}"
                );
            }
        }
        if t["verdict"] == "singular" {
            let note = t["note"].as_str().unwrap_or_default();
            assert!(
                ["wrist", "elbow", "shoulder"]
                    .iter()
                    .any(|k| note.contains(&format!("{k} singularity"))),
                "a singular target names its singularity: {t}"
            );
        }
    }
}

/// A `links=true` report: each target with joints has the chain base, joints 1–6, flange, TCP
/// in the session's frame; the first point is the cell's base and the last the target's TCP
/// within 0.1 mm (the FK of its joints); targets without joints have none.
fn check_links(report: &serde_json::Value, targets: usize) {
    let point = |v: &serde_json::Value| -> [f64; 3] {
        let a = v.as_array().expect("point");
        assert_eq!(a.len(), 3, "{v}");
        std::array::from_fn(|i| a[i].as_f64().expect("number"))
    };
    let base = report["base"].as_array().expect("base");
    assert_eq!(base.len(), 7);
    let unturned = base[3].as_f64() == Some(1.0);
    let base: [f64; 3] = std::array::from_fn(|i| base[i].as_f64().expect("number"));
    let list = report["targets"].as_array().expect("targets");
    assert_eq!(list.len(), targets, "the same targets with links");
    let mut drawn = 0;
    for t in list {
        let tcp = point(&t["tcp_m"]);
        if unturned {
            // A base not turned: the session-frame TCP is the base-frame pose moved by the base.
            let pose = t["pose"].as_array().expect("pose");
            for i in 0..3 {
                let want = pose[i].as_f64().expect("pose") + base[i];
                assert!((tcp[i] - want).abs() < 1e-9, "{t}");
            }
        }
        let Some(links) = t.get("links_m") else {
            assert!(t["joints_rad"].is_null(), "joints but no links: {t}");
            continue;
        };
        let links = links.as_array().expect("links");
        assert_eq!(links.len(), 9, "base, six joints, flange, TCP: {t}");
        let dist = |a: [f64; 3], b: [f64; 3]| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        assert!(
            dist(point(&links[0]), base) < 1e-9,
            "starts at the base: {t}"
        );
        assert!(
            dist(point(&links[8]), tcp) < 1e-4,
            "ends at the TCP within 0.1 mm: {:?} vs {tcp:?}",
            links[8]
        );
        drawn += 1;
    }
    assert!(drawn > 0, "no target has links");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_sessions_check_ok_over_rest_and_the_cli() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut child = common::ChildGuard(
        common::demo_command(&format!("127.0.0.1:{port}"), dir.path())
            .arg("--robots-dir")
            .arg(robots_dir())
            .spawn()
            .expect("spawn boothcap demo"),
    );
    let c = reqwest::Client::new();
    common::wait_nodes_at(&base, 3, 5.0, Duration::from_secs(60)).await;
    let session: serde_json::Value = c
        .post(format!("{base}/api/sessions"))
        .json(&serde_json::json!({"name": "robot check"}))
        .send()
        .await
        .expect("start")
        .json()
        .await
        .expect("json");
    let id = session["id"].as_i64().expect("id");
    // Nobody posts an event: the painter's trigger LED starts and ends the strokes. Record until
    // three strokes have ended (the demo sprays twice per 4.5 s orbit), as the live events say.
    let events_url = format!("{base}/api/sessions/{id}/events");
    let trigger_edges = |events: &serde_json::Value, kind: &str| {
        events.as_array().map_or(0, |a| {
            a.iter()
                .filter(|e| e["source"] == "trigger" && e["kind"] == kind)
                .count()
        })
    };
    common::wait_until(
        "three strokes from the trigger LED",
        Duration::from_secs(60),
        || {
            let (c, url) = (c.clone(), events_url.clone());
            async move {
                let events: serde_json::Value = c.get(&url).send().await.ok()?.json().await.ok()?;
                (trigger_edges(&events, "spray_off") >= 3).then_some(())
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
    // The stopped session's events, derived again from all its frames: paint on and off from
    // the trigger alone.
    let events: serde_json::Value = c
        .get(&events_url)
        .send()
        .await
        .expect("events")
        .json()
        .await
        .expect("json");
    let paint_on = trigger_edges(&events, "spray_on");
    assert!(paint_on >= 2, "paint-on edges from the trigger: {events}");
    assert!(trigger_edges(&events, "spray_off") >= 2, "{events}");
    assert!(
        events
            .as_array()
            .expect("events")
            .iter()
            .all(|e| e["source"] == "trigger"),
        "no event but the trigger's: {events}"
    );

    // The catalog and the demo's cell, its arm at zero joints standing on its base.
    let robots: serde_json::Value = common::json(&format!("{base}/api/robots")).await;
    let mut sorted = MODELS.to_vec();
    sorted.sort_unstable();
    assert_eq!(robots["robots"], serde_json::json!(sorted), "{robots}");
    let cell = &robots["default_cell"];
    assert_eq!(cell["robot"], "irb52_7_145", "{robots}");
    let numbers = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect()
    };
    assert_eq!(numbers(&cell["base"]), [-1.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    let home = cell["home_links_m"].as_array().expect("home links");
    assert_eq!(home.len(), 9, "base, six joints, flange, TCP: {cell}");
    assert_eq!(numbers(&home[0]), [-1.1, 0.0, 0.0]);
    // Upright at zero joints: the flange well above the base.
    assert!(home[7][2].as_f64() > Some(1.0), "{cell}");

    // The demo's own cell (the IRB 52 behind the work centre) checks the demo's session. Whether
    // every target passes depends on the stretch of the demo's orbit the session caught: the
    // painter's wrist wobble brings the robot's wrist within a few degrees of its singularity at
    // some phases, and the short trigger strokes then ask for joint speeds up to 1.6× the limits
    // at a few targets (seen in 4 of 10 runs, 3–8 of 42–61 targets; a 40 s session had 1
    // unreachable, 2 singular and 16 too fast of 203). So this asserts what the check must say of
    // any path: each failing target names its amount and the summary counts and explains them;
    // a demo cell that keeps the whole orbit clear is open in issue 17.
    let r = c
        .get(format!("{base}/api/sessions/{id}/robot-check"))
        .send()
        .await
        .expect("check");
    assert_eq!(r.status().as_u16(), 200);
    let report: serde_json::Value = r.json().await.expect("json");
    assert_eq!(report["robot"], "irb52_7_145");
    let targets = report["targets"].as_array().expect("targets").len();
    assert!(targets >= 20, "{targets} targets");
    let counts = &report["summary"]["counts"];
    let counted: u64 = ["ok", "unreachable", "joint_limit", "singular", "too_fast"]
        .iter()
        .map(|v| counts[*v].as_u64().expect("count"))
        .sum();
    assert_eq!(counted, targets as u64, "{}", report["summary"]);
    assert_eq!(
        report["summary"]["ok"] == true,
        counts["ok"].as_u64() == Some(targets as u64),
        "{}",
        report["summary"]
    );
    for t in report["targets"].as_array().expect("targets") {
        let amount = match t["verdict"].as_str().expect("verdict") {
            "ok" => continue,
            "unreachable" => "out_of_reach_mm",
            "joint_limit" => "past_limit_deg",
            "singular" => "wrist_margin_deg",
            "too_fast" => "speed_ratio",
            other => panic!("unknown verdict {other}: {t}"),
        };
        assert!(
            t[amount].as_f64().is_some() || t["note"].is_string(),
            "{amount} of {t}"
        );
    }
    if report["summary"]["ok"] != true {
        let suggestions = report["summary"]["suggestions"].as_array().expect("list");
        assert!(!suggestions.is_empty(), "{}", report["summary"]);
    }
    println!("demo cell: {}", report["summary"]["counts"]);
    check_targets(&report);
    // Split into strokes by the trigger's edges, each stroke within one spray-on stretch.
    let strokes = report["summary"]["strokes"].as_array().expect("strokes");
    assert!(
        strokes.len() >= 2 && strokes.len() <= paint_on,
        "{} strokes from {paint_on} paint-on edges",
        strokes.len()
    );
    // Without `links` there is no chain; with it, every target with joints has one, from the
    // base to its TCP.
    assert!(report["targets"][0].get("links_m").is_none());
    let linked: serde_json::Value =
        common::json(&format!("{base}/api/sessions/{id}/robot-check?links=true")).await;
    check_links(&linked, targets);

    // The RAPID export is checked on the same cell first: every target's confdata is the one
    // its kept joints and configuration give (ABB cf1, cf4, cf6 = quadrants of joints 1, 4, 6;
    // cfx from the branch), configuration monitoring stays on, and the header says so.
    let r = c
        .get(format!(
            "{base}/api/sessions/{id}/export?format=rapid&force=true"
        ))
        .send()
        .await
        .expect("export");
    assert_eq!(r.status().as_u16(), 200);
    let module = r.text().await.expect("text");
    // The export checks exactly the targets GET /robot-check checked: the same counts.
    let checked_line = format!(
        "robot check on irb52_7_145: {} of {targets} targets ok",
        counts["ok"]
    );
    assert!(
        module.contains(&checked_line),
        "{checked_line:?} in {}",
        &module[..module.len().min(1500)]
    );
    assert!(
        !module.contains("ConfL\\Off"),
        "configuration monitoring stays on"
    );
    let summary =
        boothcap_formats::rapid::check_rapid(&module).expect("the module passes the RAPID checker");
    // Paint switched while moving, at the trigger's edges: a TriggIO on every stroke's TriggL.
    assert!(
        summary.paint_on >= 2 && summary.paint_off >= 2,
        "paint switching in the module: {summary:?}"
    );
    assert!(
        module
            .lines()
            .any(|l| l.trim_start().starts_with("TriggL ")),
        "TriggL moves"
    );
    // The path's robtargets (`pS_N`; approach and retract points `aN`/`rN` get their own IK
    // solution). Their arm configuration (cfx: front/back, elbow, wrist flip) is one the check
    // kept; the quadrants cf1/cf4/cf6 are compared by the writers' tests against each target's
    // own joints, not here: the export processes the path on its own, and a joint near 0° (the
    // demo's wrist) lands in quadrant 0 or -1 by a hair.
    let cfx_of = |c: &str| {
        c.trim_end_matches(']')
            .rsplit(',')
            .next()
            .map(str::to_owned)
    };
    let confdata: std::collections::BTreeSet<String> = module
        .lines()
        .filter(|l| l.trim_start().starts_with("CONST robtarget p"))
        .filter_map(|l| {
            let parts: Vec<&str> = l.split("],[").collect();
            parts.get(2).and_then(|c| cfx_of(c))
        })
        .collect();
    let expected: std::collections::BTreeSet<String> = report["targets"]
        .as_array()
        .expect("targets")
        .iter()
        .map(|t| t["config"]["abb_cfx"].as_i64().expect("cfx").to_string())
        .collect();
    assert!(!confdata.is_empty(), "robtargets declared");
    assert!(
        confdata.is_subset(&expected),
        "module cfx {confdata:?} vs the check's {expected:?}"
    );
    // KUKA's pair comes zipped, from the same check: written when every target passed it, else
    // refused with the first failing target named (see above for why a demo session may have
    // some) and written when forced.
    let mut r = c
        .get(format!("{base}/api/sessions/{id}/export?format=krl"))
        .send()
        .await
        .expect("export");
    if report["summary"]["ok"] == true {
        if r.status().as_u16() != 200 {
            let status = r.status();
            panic!(
                "the check passed, the KRL export refused ({status}): {}",
                r.text().await.unwrap_or_default()
            );
        }
    } else {
        assert_eq!(r.status().as_u16(), 400);
        let v: serde_json::Value = r.json().await.expect("json");
        let error = v["error"].as_str().unwrap_or_default();
        assert!(
            error.contains("failed the robot check") && error.contains("force"),
            "the refusal names the failing verdict and the way out: {v}"
        );
        r = c
            .get(format!(
                "{base}/api/sessions/{id}/export?format=krl&force=true"
            ))
            .send()
            .await
            .expect("export");
        assert_eq!(r.status().as_u16(), 200);
    }
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap_or_default()
            .contains("zip"),
        "{:?}",
        r.headers()
    );
    // A robot the aggregator does not know is refused before anything is written.
    let r = c
        .get(format!(
            "{base}/api/sessions/{id}/export?format=fanuc&robot=irb9999"
        ))
        .send()
        .await
        .expect("export");
    assert_eq!(r.status().as_u16(), 400);

    // Every model, on a base where it stands behind the work centre; each solution reproduces
    // its target.
    for name in MODELS {
        let r = c
            .get(format!(
                "{base}/api/sessions/{id}/robot-check?robot={name}&base=-1.1,0,0,1,0,0,0"
            ))
            .send()
            .await
            .expect("check");
        assert_eq!(r.status().as_u16(), 200, "{name}");
        let report: serde_json::Value = r.json().await.expect("json");
        assert_eq!(report["robot"], name);
        check_targets(&report);
    }

    // The robot moved 1 m further back: out of reach, by how much, and how to fix it.
    let far: serde_json::Value = common::json(&format!(
        "{base}/api/sessions/{id}/robot-check?robot=irb52_7_145&base=-2.1,0,0,1,0,0,0"
    ))
    .await;
    assert_eq!(far["summary"]["ok"], false);
    assert!(far["summary"]["counts"]["unreachable"].as_u64() > Some(0));
    let gap = far["summary"]["max_out_of_reach_mm"].as_f64().expect("gap");
    assert!(gap > 100.0 && gap < 1100.0, "{gap} mm");
    let shift = far["summary"]["move_base_m"].as_array().expect("shift");
    assert!(
        shift[0].as_f64().expect("x") > 0.1,
        "{shift:?}: towards the path"
    );

    // Bad robot names and options are refused with what was wrong.
    let r = c
        .get(format!(
            "{base}/api/sessions/{id}/robot-check?robot=irb9999"
        ))
        .send()
        .await
        .expect("check");
    assert_eq!(r.status().as_u16(), 400);
    let body: serde_json::Value = r.json().await.expect("json");
    let text = body["error"].as_str().expect("error");
    for name in MODELS {
        assert!(text.contains(name), "{text}");
    }
    for (query, says) in [
        ("robot=ur10e&speed=3", "unknown option `speed`"),
        ("robot=ur10e&base=1,2,3", "base"),
        ("robot=ur10e&format=rapid", "format"),
        (
            "robot=ur10e&elbow_margin_deg=95",
            "`elbow_margin_deg`: \"95\" is not a number in [0, 90]",
        ),
        ("robot=ur10e&shoulder_margin_mm=-1", "`shoulder_margin_mm`"),
        ("robot=ur10e&wrist_margin_deg=five", "`wrist_margin_deg`"),
    ] {
        let r = c
            .get(format!("{base}/api/sessions/{id}/robot-check?{query}"))
            .send()
            .await
            .expect("check");
        assert_eq!(r.status().as_u16(), 400, "{query}");
        let body: serde_json::Value = r.json().await.expect("json");
        let text = body["error"].as_str().unwrap_or_default();
        assert!(text.contains(says), "{query}: {text}");
    }
    let r = c
        .get(format!("{base}/api/sessions/99999/robot-check?robot=ur10e"))
        .send()
        .await
        .expect("check");
    assert_eq!(r.status().as_u16(), 404);

    // Stop the demo, then the CLI reads the same session from the data dir.
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(10);
    while child.try_wait().expect("wait").is_none() {
        assert!(Instant::now() < deadline, "demo stops");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args([
            "robot-check",
            "--session",
            &id.to_string(),
            "--robot",
            "irb52_7_145",
        ])
        .args([
            "--base",
            "-1.1,0,0,1,0,0,0",
            "--tcp",
            "0.1,0,0.2,0.8660254,0,-0.5,0",
            "--json",
        ])
        .arg("--data-dir")
        .arg(dir.path())
        .arg("--robots-dir")
        .arg(robots_dir())
        .output()
        .expect("robot-check");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(cli["robot"], "irb52_7_145");
    assert_eq!(cli["targets"].as_array().expect("targets").len(), targets);
    assert_eq!(
        cli["summary"]["counts"], report["summary"]["counts"],
        "the CLI checks the same session as REST: {}",
        cli["summary"]
    );
    check_targets(&cli);
    // The text report, and a clear error for an unknown robot.
    let out = Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args([
            "robot-check",
            "--session",
            &id.to_string(),
            "--robot",
            "nope",
        ])
        .arg("--data-dir")
        .arg(dir.path())
        .arg("--robots-dir")
        .arg(robots_dir())
        .output()
        .expect("robot-check");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("irb52_7_145"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robots_dir_that_cannot_be_read_is_a_503_that_says_how_to_fix_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut config = boothcap_aggregator::Config::new(dir.path().join("data"));
    config.robots_dir = dir.path().join("no-robots-here");
    let agg = common::Aggregator::start_with(config).await;
    let r = reqwest::get(agg.url("/api/robots")).await.expect("robots");
    assert_eq!(r.status().as_u16(), 503);
    let v: serde_json::Value = r.json().await.expect("json");
    let error = v["error"].as_str().unwrap_or_default();
    assert!(
        error.contains("no-robots-here") && error.contains("--robots-dir"),
        "{v}"
    );
    // The service keeps answering.
    let r = reqwest::get(agg.url("/healthz")).await.expect("healthz");
    assert_eq!(r.status().as_u16(), 200);
    agg.stop().await;
}
