//! End to end: the part's mesh attached to a session over REST (a real aggregator and SQLite
//! file): uploaded as STL, PLY or OBJ, kept across a restart, exported as binary STL and as
//! G-code sliced by Debian's PrusaSlicer; bad uploads and missing meshes get clear errors. A
//! demo recording (two simulated cameras, the painter's gun a tool with its trigger LED) sprays
//! on a wall put in front of it: the film report's stand-offs are the wall's own.

mod common;

use boothcap_geometry::math::{Quaternion, UnitQuaternion, Vector3};
use boothcap_scan::{Mesh, MeshFormat, read_mesh, write_mesh};
use common::{Aggregator, part_mesh};

fn bytes(mesh: &Mesh, format: MeshFormat) -> Vec<u8> {
    let mut out = Vec::new();
    write_mesh(mesh, format, &mut out).expect("mesh");
    out
}

async fn put(
    client: &reqwest::Client,
    url: &str,
    content_type: &str,
    body: Vec<u8>,
) -> (u16, serde_json::Value) {
    let r = client
        .put(url)
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("PUT");
    let status = r.status().as_u16();
    (status, r.json().await.expect("JSON answer"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_s_mesh_is_stored_and_exported_as_stl_and_gcode() {
    assert!(
        common::which("prusa-slicer").is_some(),
        "prusa-slicer is not on PATH: `bash tests/run` installs it"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = Aggregator::start(dir.path(), None).await;
    let client = reqwest::Client::new();
    let r = client
        .post(agg.url("/api/sessions"))
        .json(&serde_json::json!({"name": "door", "part": "pocket block"}))
        .send()
        .await
        .expect("start");
    assert_eq!(r.status().as_u16(), 201);
    let id = r.json::<serde_json::Value>().await.expect("session")["id"]
        .as_i64()
        .expect("id");
    let stop = client
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(stop.status().as_u16(), 200);
    let mesh_url = agg.url(&format!("/api/sessions/{id}/mesh"));
    let export = |format: &str| agg.url(&format!("/api/sessions/{id}/export?format={format}"));

    // No mesh yet: the exports say how to attach one.
    let r = client.get(export("stl")).send().await.expect("stl");
    assert_eq!(r.status().as_u16(), 422);
    let e: serde_json::Value = r.json().await.expect("error");
    assert!(
        e["error"]
            .as_str()
            .expect("error")
            .contains("PUT /api/sessions"),
        "{e}"
    );

    // Bad uploads: unknown format, not a mesh, a JSON content type, no such session.
    let mesh = part_mesh();
    let stl = bytes(&mesh, MeshFormat::Stl);
    let octet = "application/octet-stream";
    let (status, e) = put(
        &client,
        &format!("{mesh_url}?format=step"),
        octet,
        stl.clone(),
    )
    .await;
    assert_eq!(status, 400, "{e}");
    assert!(
        e["error"]
            .as_str()
            .expect("error")
            .contains("stl, ply or obj")
    );
    let (status, e) = put(
        &client,
        &format!("{mesh_url}?format=ply"),
        octet,
        b"ply\nformat ascii 1.0\nend_header\n".to_vec(),
    )
    .await;
    assert_eq!(status, 400, "{e}");
    assert!(
        e["error"].as_str().expect("error").contains("no triangles"),
        "{e}"
    );
    let (status, _) = put(
        &client,
        &format!("{mesh_url}?format=stl"),
        "text/plain",
        stl.clone(),
    )
    .await;
    assert_eq!(status, 415);
    let (status, _) = put(
        &client,
        &agg.url("/api/sessions/999/mesh?format=stl"),
        octet,
        stl.clone(),
    )
    .await;
    assert_eq!(status, 404);

    // An OBJ first, then the STL replaces it.
    let (status, info) = put(
        &client,
        &format!("{mesh_url}?format=obj"),
        octet,
        bytes(&mesh, MeshFormat::Obj),
    )
    .await;
    assert_eq!(status, 201, "{info}");
    assert_eq!(info["format"], "obj");
    let (status, info) = put(
        &client,
        &format!("{mesh_url}?format=stl"),
        octet,
        stl.clone(),
    )
    .await;
    assert_eq!(status, 201, "{info}");
    assert_eq!(info["format"], "stl");
    assert_eq!(info["triangles"], mesh.triangles.len());
    assert_eq!(info["vertices"], mesh.vertices_m.len());

    // Kept across a restart.
    agg.shutdown.cancel();
    agg.task.await.expect("join").expect("clean stop");
    let agg = Aggregator::start(dir.path(), None).await;
    let info: serde_json::Value = client
        .get(agg.url(&format!("/api/sessions/{id}/mesh")))
        .send()
        .await
        .expect("info")
        .json()
        .await
        .expect("info");
    assert_eq!(info["bytes"], stl.len(), "{info}");

    // STL: the same triangles back.
    let r = client
        .get(agg.url(&format!("/api/sessions/{id}/export?format=stl")))
        .send()
        .await
        .expect("stl");
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "model/stl");
    let back = read_mesh(&r.bytes().await.expect("body"), MeshFormat::Stl).expect("STL");
    assert_eq!(back.triangles.len(), mesh.triangles.len());

    // G-code: PrusaSlicer's layers span the part's 120 mm.
    let started = std::time::Instant::now();
    let r = client
        .get(agg.url(&format!("/api/sessions/{id}/export?format=gcode")))
        .send()
        .await
        .expect("gcode");
    assert_eq!(r.status().as_u16(), 200);
    assert!(
        r.headers()["content-disposition"]
            .to_str()
            .expect("header")
            .contains(&format!("session-{id}.gcode"))
    );
    let gcode = r.text().await.expect("text");
    let layers: Vec<f64> = gcode
        .lines()
        .filter_map(|l| l.strip_prefix(";Z:"))
        .map(|z| z.parse().expect("height"))
        .collect();
    eprintln!(
        "REST G-code: {} layers, {} bytes in {:.1} s",
        layers.len(),
        gcode.len(),
        started.elapsed().as_secs_f64()
    );
    assert_eq!(layers.len(), 600);
    assert!((layers[layers.len() - 1] - 120.0).abs() <= 0.2 + 1e-6);
    // Options of the path formats do not apply.
    let r = client
        .get(agg.url(&format!(
            "/api/sessions/{id}/export?format=gcode&smooth=none"
        )))
        .send()
        .await
        .expect("gcode");
    assert_eq!(r.status().as_u16(), 400);
    agg.shutdown.cancel();
    agg.task.await.expect("join").expect("clean stop");

    // `boothcap export --format gcode` from the data dir gives the same G-code layers.
    let out_file = dir.path().join("cli.gcode");
    let out = common::boothcap(&[
        "export",
        "--data-dir",
        dir.path().to_str().expect("utf8"),
        "--session",
        &id.to_string(),
        "--format",
        "gcode",
        "-o",
        out_file.to_str().expect("utf8"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli = std::fs::read_to_string(&out_file).expect("G-code");
    assert_eq!(cli.lines().filter(|l| l.starts_with(";Z:")).count(), 600);
    let out = common::boothcap(&[
        "export",
        "--data-dir",
        dir.path().to_str().expect("utf8"),
        "--session",
        &id.to_string(),
        "--format",
        "stl",
        "--smooth",
        "none",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--smooth does not apply"));
}

/// `n` × `n` squares of a plane through `centre` square to `normal`, `half_m` each way,
/// triangles facing `normal`.
fn plane_mesh(
    centre: Vector3<f64>,
    normal: Vector3<f64>,
    half_m: f64,
    n: u32,
) -> (Mesh, Vector3<f64>, Vector3<f64>) {
    let normal = normal.normalize();
    let helper = if normal.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = normal.cross(&helper).normalize();
    let v = normal.cross(&u);
    let mut m = Mesh::default();
    for j in 0..=n {
        for i in 0..=n {
            let a = -half_m + 2.0 * half_m * f64::from(i) / f64::from(n);
            let b = -half_m + 2.0 * half_m * f64::from(j) / f64::from(n);
            let p = centre + u * a + v * b;
            m.vertices_m.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let id = |i: u32, j: u32| j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            // u × v = normal: counter-clockwise in (u, v) faces the normal.
            m.triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            m.triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    (m, u, v)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_spray_lays_a_film_on_the_session_s_mesh() {
    use std::time::Duration;
    use tokio_util::sync::CancellationToken;
    let dir = tempfile::tempdir().expect("tempdir");
    let mut config = boothcap_aggregator::Config::new(dir.path().to_path_buf());
    config.tools = boothcap_sim::demo_booth(2)
        .tool_definition()
        .into_iter()
        .collect();
    let agg = Aggregator::start_with(config).await;
    let stop_nodes = CancellationToken::new();
    let nodes: Vec<_> = (0..2)
        .map(|i| {
            let mut options = boothcap_node::NodeOptions::new(
                &format!("cam{i}"),
                &agg.ws(),
                &format!("sim:demo:{i}"),
            );
            options.sim_cameras = 2;
            tokio::spawn(boothcap_node::run(options, stop_nodes.clone()))
        })
        .collect();
    common::wait_nodes(&agg, 2).await;
    let client = reqwest::Client::new();
    let r = client
        .post(agg.url("/api/sessions"))
        .json(&serde_json::json!({"name": "film"}))
        .send()
        .await
        .expect("start");
    assert_eq!(r.status().as_u16(), 201);
    let id = r.json::<serde_json::Value>().await.expect("session")["id"]
        .as_i64()
        .expect("id");
    // Two of the demo painter's strokes (1.5 s of every 2.25 s).
    tokio::time::sleep(Duration::from_millis(5_000)).await;
    let r = client
        .post(agg.url(&format!("/api/sessions/{id}/stop")))
        .header("x-boothcap", "1")
        .send()
        .await
        .expect("stop");
    assert_eq!(r.status().as_u16(), 200);
    stop_nodes.cancel();
    for n in nodes {
        let _ = n.await;
    }

    // The gun's spraying samples from the REST path and events.
    let csv = client
        .get(agg.url(&format!("/api/sessions/{id}/path.csv")))
        .send()
        .await
        .expect("csv")
        .text()
        .await
        .expect("text");
    let (header, rows) = common::parse_csv(&csv);
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    let events = common::json(&agg.url(&format!("/api/sessions/{id}/events"))).await;
    let mut on: Vec<(f64, f64)> = Vec::new();
    let mut since = None;
    for e in events.as_array().expect("events") {
        let t = e["t_s"].as_f64().expect("t_s");
        match e["kind"].as_str() {
            Some("spray_on") if since.is_none() => since = Some(t),
            Some("spray_off") => {
                if let Some(s) = since.take() {
                    on.push((s, t));
                }
            }
            _ => {}
        }
    }
    let last_t_s = rows
        .iter()
        .filter(|r| r[col("target")] == "gun")
        .map(|r| r[col("t_s")].parse::<f64>().expect("t_s"))
        .fold(0.0, f64::max);
    // Still spraying at the stop: on to the end.
    if let Some(s) = since {
        on.push((s, last_t_s));
    }
    let gun: Vec<(f64, Vector3<f64>, Vector3<f64>)> = rows
        .iter()
        .filter(|r| r[col("target")] == "gun" && !r[col("qw")].is_empty())
        .map(|r| {
            let f = |name: &str| r[col(name)].parse::<f64>().expect(name);
            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                f("qw"),
                f("qx"),
                f("qy"),
                f("qz"),
            ));
            (
                f("t_s"),
                Vector3::new(f("x_m"), f("y_m"), f("z_m")),
                q * Vector3::z(),
            )
        })
        .collect();
    let spraying: Vec<_> = gun
        .iter()
        .filter(|(t, _, _)| on.iter().any(|&(a, b)| *t >= a && *t <= b))
        .collect();
    assert!(
        spraying.len() > 30,
        "{} spraying gun samples, events {events}",
        spraying.len()
    );
    // A wall square to the mean spray axis, 0.25 m ahead of the mean nozzle position.
    let n = spraying.len() as f64;
    let mean_tcp = spraying.iter().map(|s| s.1).sum::<Vector3<f64>>() / n;
    let mean_axis = spraying
        .iter()
        .map(|s| s.2)
        .sum::<Vector3<f64>>()
        .normalize();
    let centre = mean_tcp + mean_axis * 0.25;
    let (wall, u, v) = plane_mesh(centre, -mean_axis, 1.5, 150);
    let (status, info) = put(
        &client,
        &agg.url(&format!("/api/sessions/{id}/mesh?format=ply")),
        "application/octet-stream",
        bytes(&wall, MeshFormat::Ply),
    )
    .await;
    assert_eq!(status, 201, "{info}");

    // With the mesh attached, the CSV export adds the stand-off and angle columns (after
    // t_unix_s): the wall's own geometry for the gun's oriented samples, empty for the balls;
    // path.csv keeps DESIGN's thirteen.
    let text = |url: String| {
        let client = client.clone();
        async move {
            let r = client.get(url).send().await.expect("GET");
            r.text().await.expect("text")
        }
    };
    let (path_header, _) =
        common::parse_csv(&text(agg.url(&format!("/api/sessions/{id}/path.csv"))).await);
    assert_eq!(path_header.join(","), common::PATH_HEADER);
    let csv = text(agg.url(&format!("/api/sessions/{id}/export?format=csv"))).await;
    let (spray_header, spray_rows) = common::parse_csv(&csv);
    assert_eq!(
        spray_header[..14].join(","),
        common::EXPORT_CSV_HEADER,
        "{spray_header:?}"
    );
    assert_eq!(
        spray_header[spray_header.len() - 2..],
        ["stand_off_m", "angle_to_normal_deg"],
        "{spray_header:?}"
    );
    assert_eq!(spray_rows.len(), rows.len());
    let (so, an) = (spray_header.len() - 2, spray_header.len() - 1);
    let mut checked = 0;
    for r in &spray_rows {
        if r[col("target")] != "gun" || r[col("qw")].is_empty() {
            assert!(r[so].is_empty() && r[an].is_empty(), "{r:?}");
            continue;
        }
        let f = |k: usize| r[k].parse::<f64>().expect("number");
        let p = Vector3::new(f(col("x_m")), f(col("y_m")), f(col("z_m")));
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            f(col("qw")),
            f(col("qx")),
            f(col("qy")),
            f(col("qz")),
        ));
        let a = q * Vector3::z();
        let d = (centre - p).dot(&-mean_axis) / a.dot(&-mean_axis);
        let hit = p + a * d;
        let on_wall = d > 0.0
            && d <= 2.0
            && (hit - centre).dot(&u).abs() <= 1.49
            && (hit - centre).dot(&v).abs() <= 1.49;
        if on_wall {
            assert!((f(so) - d).abs() < 1e-4, "{r:?}: the wall is {d} m away");
            let angle = a.dot(&mean_axis).clamp(-1.0, 1.0).acos().to_degrees();
            assert!((f(an) - angle).abs() < 1e-2, "{r:?}: {angle}°");
            checked += 1;
        }
    }
    assert!(
        checked > 50,
        "{checked} gun samples checked against the wall"
    );

    // The stand-offs the wall's own geometry gives, as the film report must.
    let mut expected = Vec::new();
    for (t, p, a) in &gun {
        if !on.iter().any(|&(s, e)| *t >= s && *t <= e) {
            continue;
        }
        let denom = a.dot(&-mean_axis);
        if denom >= 0.0 {
            continue;
        }
        let d = (centre - p).dot(&-mean_axis) / denom;
        let hit = p + a * d;
        if d > 0.0
            && d <= 2.0
            && (hit - centre).dot(&u).abs() <= 1.5
            && (hit - centre).dot(&v).abs() <= 1.5
        {
            expected.push(d);
        }
    }
    eprintln!(
        "{} gun samples in path.csv, {} spraying, {} on the wall; spray {on:?}",
        gun.len(),
        spraying.len(),
        expected.len()
    );
    let started = std::time::Instant::now();
    let report = common::json(&agg.url(&format!("/api/sessions/{id}/film"))).await;
    eprintln!(
        "film on the wall in {:.2} s: {report}",
        started.elapsed().as_secs_f64()
    );
    assert_eq!(report["target"], "gun");
    assert!(
        report["spray_s"].as_f64().expect("spray_s") > 1.0,
        "{report}"
    );
    assert!(report["max_um"].as_f64().expect("max_um") > 1.0, "{report}");
    assert!(
        report["mean_um"].as_f64().expect("mean_um") > 0.0,
        "{report}"
    );
    assert_eq!(report["samples_on_surface"], expected.len(), "{report}");
    let mean_expected = expected.iter().sum::<f64>() / expected.len() as f64;
    let mean = report["stand_off_m"]["mean"]
        .as_f64()
        .expect("mean stand-off");
    assert!(
        (mean - mean_expected).abs() < 1e-4,
        "mean stand-off {mean} m against the wall's {mean_expected} m"
    );
    // The film as PLY: the wall's vertices with their thickness.
    let r = client
        .get(agg.url(&format!("/api/sessions/{id}/export?format=film")))
        .send()
        .await
        .expect("film ply");
    assert_eq!(r.status().as_u16(), 200);
    let ply = r.bytes().await.expect("body");
    let head = String::from_utf8_lossy(&ply[..ply.len().min(600)]).into_owned();
    assert!(head.contains("property float thickness_um"), "{head}");
    let back = read_mesh(&ply, MeshFormat::Ply).expect("PLY");
    assert_eq!(back.vertices_m.len(), wall.vertices_m.len());
    // Bad gun options are named.
    let r = client
        .get(agg.url(&format!("/api/sessions/{id}/film?profile=cubic")))
        .send()
        .await
        .expect("bad");
    assert_eq!(r.status().as_u16(), 400);
    agg.shutdown.cancel();
    agg.task.await.expect("join").expect("clean stop");
}
