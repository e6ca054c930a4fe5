//! End to end: a session recorded from two simulated nodes, exported over HTTP in every format
//! and read back by boothcap's own readers (the importers people would use); the CLI export from
//! the data dir; bad formats and options answered 400 with `{"error"}`; `boothcap compare` on the
//! real TUM ground truth against a perturbed copy, checked against evo_ape when it is installed.
//! The CSV is read by pandas and the PLY and PCD clouds by Open3D and plyfile when python3 has
//! them (skipped with a message otherwise).

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use boothcap_formats::pointcloud_read::read_point_cloud;
use boothcap_formats::{cloud, kinectlog, rapid, trc, tum};
use common::{
    Aggregator, EXPORT_CSV_HEADER, PATH_HEADER, TwoSimNodes, json, parse_csv, python,
    reader_missing, start_recording, stop_recording, wait_session_samples, which,
};

async fn get(url: &str) -> (u16, String) {
    let r = reqwest::get(url).await.expect("GET");
    let status = r.status().as_u16();
    (status, r.text().await.expect("body"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_session_exports_in_every_format() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data_dir = dir.path().join("data");
    let agg = Aggregator::start(&data_dir, None).await;
    let nodes = TwoSimNodes::start(&agg).await;
    let id = start_recording(&agg, "exports").await;
    // About two seconds of path at 30 Hz.
    wait_session_samples(&agg, id, 60, Duration::from_secs(60)).await;
    let stopped = stop_recording(&agg, id).await;
    nodes.stop().await;
    let duration_s = stopped["duration_s"].as_f64().expect("duration");
    let start_ns = stopped["started_at_ns"].as_i64().expect("start");
    let export = |q: &str| agg.url(&format!("/api/sessions/{id}/export?{q}"));

    // CSV: the documented header, path.csv's rows and t_unix_s; path.csv keeps DESIGN's
    // thirteen columns.
    let (status, csv) = get(&export("format=csv")).await;
    assert_eq!(status, 200, "{csv}");
    let (header, rows) = parse_csv(&csv);
    assert_eq!(header.join(","), EXPORT_CSV_HEADER);
    // Its header row is DESIGN's, so what its numbers are in comes as response headers.
    let answer = reqwest::get(export("format=csv")).await.expect("GET");
    let said = |name: &str| {
        answer
            .headers()
            .get(name)
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned)
    };
    assert_eq!(said("x-boothcap-frame").as_deref(), Some("booth"));
    assert_eq!(said("x-boothcap-units").as_deref(), Some("m"));
    assert_eq!(said("x-boothcap-time-base").as_deref(), Some("session"));
    assert_eq!(
        said("x-boothcap-session-start-ns"),
        Some(start_ns.to_string())
    );
    let path_answer = reqwest::get(agg.url(&format!("/api/sessions/{id}/path.csv")))
        .await
        .expect("GET");
    assert!(path_answer.headers().get("x-boothcap-frame").is_none());
    assert!(
        rows.len() as f64 > duration_s * 30.0 - 4.0,
        "{} rows",
        rows.len()
    );
    assert!(rows.iter().all(|r| r.len() == 14));
    let (_, path_csv) = get(&agg.url(&format!("/api/sessions/{id}/path.csv"))).await;
    let (path_header, path_rows) = parse_csv(&path_csv);
    assert_eq!(path_header.join(","), PATH_HEADER);
    assert_eq!(path_rows.len(), rows.len());
    for (p, r) in path_rows.iter().zip(&rows) {
        assert_eq!(p[..], r[..13]);
    }

    // JSON: metadata and every sample at full precision.
    let (status, body) = get(&export("format=json")).await;
    assert_eq!(status, 200);
    let doc: serde_json::Value = serde_json::from_str(&body).expect("JSON");
    assert_eq!(doc["session"]["id"].as_i64(), Some(id));
    let samples = doc["samples"].as_array().expect("samples");
    assert_eq!(samples.len(), rows.len());
    // What its numbers are in: the frame and the calibration the session was recorded with,
    // z up, metres, and each time column's base.
    let calibration = stopped["calibration_id"].clone();
    assert_eq!(doc["frame"], "booth");
    assert_eq!(doc["calibration_id"], calibration);
    assert_eq!(doc["axes"], "z-up");
    assert_eq!(doc["units"], "m");
    assert_eq!(
        doc["time_base"],
        serde_json::json!({"t_s": "session", "t_ns": "unix"})
    );
    assert_eq!(doc["session_start_ns"].as_i64(), Some(start_ns));
    // t_unix_s, the CSV's last column: the sample's epoch time to the ns, t_s after the start.
    for (r, j) in rows.iter().zip(samples) {
        let t_ns = j["t_ns"].as_i64().expect("t_ns");
        let want = format!("{}.{:09}", t_ns / 1_000_000_000, t_ns % 1_000_000_000);
        assert_eq!(r[13], want, "{r:?}");
        let t_s: f64 = r[0].parse().expect("t_s");
        assert!(
            ((t_ns - start_ns) as f64 * 1e-9 - t_s).abs() < 1e-6,
            "{r:?}"
        );
    }

    // kinectlog: the seed's layout, read back by the importer, same samples to its resolution.
    let (status, log) = get(&export("format=kinectlog")).await;
    assert_eq!(status, 200);
    assert!(log.starts_with("Kinect Motion Capture Log - "));
    assert!(log.contains("\nformat:<frame #>,<X>,<Y>,<Z>,<Time>\n-----\n\n<STARTLOG>\n0,"));
    let back = kinectlog::read_kinectlog(&log).expect("importer reads the export");
    assert_eq!(back.samples.len(), samples.len());
    for (s, j) in back.samples.iter().zip(samples) {
        let t_ns = j["t_ns"].as_i64().expect("t_ns");
        assert!(
            t_ns - s.t_ns >= 0 && t_ns - s.t_ns < 100,
            "{t_ns} vs {}",
            s.t_ns
        );
        for k in 0..3 {
            let want = j["position_m"][k].as_f64().expect("x");
            assert!((s.position_m[k] - want).abs() <= 5e-10);
        }
    }
    assert!((back.start_ns.expect("header date") - start_ns).abs() < 1_000_000_000);

    // TUM: parses, one pose per sample, absolute stamps.
    let (status, tum_text) = get(&export("format=tum")).await;
    assert_eq!(status, 200);
    let poses = tum::read_tum(&tum_text).expect("TUM parses");
    assert_eq!(poses.len(), samples.len());
    // Its stamp in `#` lines (which evo skips, below): parseable, and the same in words.
    let stamp_of = |line: &str| {
        boothcap_formats::stamp::parse_line(line).unwrap_or_else(|| panic!("stamp {line:?}"))
    };
    let tum_stamp = stamp_of(
        tum_text
            .lines()
            .find_map(|l| l.strip_prefix("# boothcap frame="))
            .map(|rest| format!("boothcap frame={rest}"))
            .as_deref()
            .expect("a stamp line"),
    );
    let want_calibration = calibration
        .as_i64()
        .map_or_else(|| "none".to_owned(), |c| c.to_string());
    for (key, want) in [
        ("frame", "booth"),
        ("calibration", want_calibration.as_str()),
        ("axes", "z-up"),
        ("units", "m"),
        ("time_base", "unix"),
    ] {
        assert_eq!(tum_stamp[key], want, "{key} in {tum_text:.400}");
    }
    assert_eq!(tum_stamp["session"], id.to_string());
    assert!(tum_text.contains("\n# booth frame ("), "{tum_text:.400}");
    assert_eq!(poses[0].t_ns, samples[0]["t_ns"].as_i64().expect("t_ns"));

    // TRC: parses, the marker is there, millimetres.
    let (status, text) = get(&export("format=trc")).await;
    assert_eq!(status, 200);
    let parsed = trc::read_trc(&text).expect("TRC parses");
    assert_eq!(parsed.markers, ["blue"]);
    assert_eq!(parsed.units, "mm");
    // The stamp is the first line's fifth field: millimetres, seconds from the session start.
    let first = text.lines().next().expect("a first line");
    let field = first.split('\t').nth(4).expect("a fifth field");
    let trc_stamp = stamp_of(field);
    assert_eq!(trc_stamp["units"], "mm", "{first}");
    assert_eq!(trc_stamp["time_base"], "session", "{first}");
    assert_eq!(
        trc_stamp["session_start_ns"],
        start_ns.to_string(),
        "{first}"
    );
    // OpenSim's axes and metres: heights on y, (x, y, z) written (x, z, -y), the stamp says so.
    let (status, y_up) = get(&export("format=trc&axes=y-up&units=m")).await;
    assert_eq!(status, 200, "{y_up}");
    let y_up_trc = trc::read_trc(&y_up).expect("y-up TRC parses");
    assert_eq!(y_up_trc.units, "m");
    let y_up_stamp = stamp_of(
        y_up.lines()
            .next()
            .and_then(|l| l.split('\t').nth(4))
            .expect("a stamp"),
    );
    assert_eq!(y_up_stamp["axes"], "y-up");
    assert_eq!(y_up_stamp["units"], "m");
    let z_up = parsed.samples(Some("blue")).expect("blue");
    let turned = y_up_trc.samples(Some("blue")).expect("blue");
    assert_eq!(turned.len(), z_up.len());
    for (a, b) in z_up.iter().zip(&turned) {
        let [x, y, z] = a.position_m;
        for (got, want) in b.position_m.iter().zip([x, z, -y]) {
            assert!((got - want).abs() < 2e-9, "{a:?} / {b:?}");
        }
    }
    for (q, says) in [
        ("format=trc&axes=x-up", "option `axes`"),
        ("format=trc&units=cm", "option `units`"),
        ("format=csv&axes=y-up", "applies to trc only"),
    ] {
        let (status, body) = get(&export(q)).await;
        assert_eq!(status, 400, "{q}: {body}");
        assert!(body.contains(says), "{q}: {body}");
    }
    assert!(
        (parsed.data_rate_hz - 30.0).abs() < 0.5,
        "{}",
        parsed.data_rate_hz
    );
    assert_eq!(
        parsed.samples(Some("blue")).expect("blue").len(),
        samples.len()
    );

    // `boothcap compare` of two exports of this session, with no flags: epoch seconds (TUM,
    // the CSV's t_unix_s), the kinectlog's dated time of day and the TRC's seconds from the start
    // are aligned, every pose pairs with itself. The error left is the files' rounding: nine
    // decimals of a metre in TUM and kinectlog, of a millimetre in TRC (under 1e-9 m per axis).
    let files = [
        ("tum", tum_text.as_str()),
        ("kinectlog", log.as_str()),
        ("csv", csv.as_str()),
        ("trc", text.as_str()),
    ];
    let mut paths = Vec::new();
    for (name, body) in files {
        let p = dir.path().join(format!("session.{name}"));
        std::fs::write(&p, body).expect("write export");
        paths.push(p);
    }
    // evo reads the stamped TUM file (its `#` lines skipped), every pose.
    let evo_poses = common::python_required(
        "evo.tools.file_interface",
        "import sys\n\
         from evo.tools import file_interface\n\
         print(file_interface.read_tum_trajectory_file(sys.argv[1]).num_poses)",
        &[&paths[0]],
    );
    assert_eq!(evo_poses, samples.len().to_string(), "{evo_poses}");
    for (k, want_base) in [(1, "epoch"), (2, "epoch"), (3, "from_start")] {
        let cmp = compare_json(&paths[0], &paths[k], &[]);
        assert_eq!(cmp["n"].as_u64(), Some(samples.len() as u64), "{cmp}");
        assert!(cmp["rmse_m"].as_f64().expect("rmse") < 1e-6, "{cmp}");
        assert_eq!(cmp["time_bases"]["reference"], "epoch", "{cmp}");
        assert_eq!(cmp["time_bases"]["estimate"], want_base, "{cmp}");
    }
    // Shifted past every pose: the error names the time bases and the ways out.
    let out = Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .arg("compare")
        .args([&paths[0], &paths[1]])
        .args(["--t-offset", "-100"])
        .output()
        .expect("run boothcap compare");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for want in [
        "no poses associated",
        "seconds since the epoch",
        "--t-offset",
        "--assoc nearest",
    ] {
        assert!(err.contains(want), "{want}: {err}");
    }
    let shifted = compare_json(&paths[0], &paths[1], &["--t-offset", "0.0333333"]);
    assert!(
        shifted["t_shift_s"].as_f64().expect("shift") > 0.03,
        "{shifted}"
    );

    // RAPID: passes the structural check, paint on and off in pairs, few targets.
    let (status, text) = get(&export(
        "format=rapid&simplify_m=0.003&tool=tGun&signal=doSpray",
    ))
    .await;
    assert_eq!(status, 200, "{text}");
    let summary = rapid::check_rapid(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert!(
        summary.moves >= 2 && summary.moves < samples.len(),
        "{summary:?}"
    );
    assert!(summary.paint_on >= 1 && summary.paint_on == summary.paint_off);
    // A booth-frame session: the work object is the booth frame, expected on the controller;
    // the gun opens the lead time (100 ms) before the stroke's first target, while moving.
    assert!(
        text.contains("tGun\\WObj:=wBooth;")
            && text.contains("TriggIO trPaintOn, 0.1\\Time\\DOp:=doSpray, 1;")
            && text.contains("Expected on the controller: digital output doSpray (1 opens the gun), tooldata tGun, wobjdata wBooth."),
        "{text}"
    );
    assert!(
        text.contains(&format!("MODULE Bc{id}_exports\n")),
        "named after the session: {text}"
    );
    println!(
        "{} samples; RAPID: {} moves in {} strokes",
        samples.len(),
        summary.moves,
        summary.paint_on
    );

    // The other brands: KUKA's .src/.dat pair and FANUC's programs in a .zip, URScript as text;
    // each passes its checker, with as many paint switches as the RAPID module.
    let cell = "&tool_number=2&base_number=3&signal_number=4&lead_ms=120&approach_m=0.08&home=0,-30,30,0,45,0";
    let zipped = |body: &[u8]| -> Vec<(String, String)> {
        let mut archive = zip::ZipArchive::new(std::io::Cursor::new(body.to_vec())).expect("a zip");
        (0..archive.len())
            .map(|i| {
                let mut f = archive.by_index(i).expect("entry");
                let mut text = String::new();
                std::io::Read::read_to_string(&mut f, &mut text).expect("text");
                (f.name().to_owned(), text)
            })
            .collect()
    };
    let r = reqwest::get(export(&format!("format=krl{cell}")))
        .await
        .expect("GET krl");
    assert_eq!(r.status(), 200);
    assert!(
        r.headers()["content-disposition"]
            .to_str()
            .unwrap_or("")
            .ends_with(".zip\"")
    );
    let files = zipped(&r.bytes().await.expect("body"));
    let names: Vec<&str> = files.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [format!("Bc{id}_exports.src"), format!("Bc{id}_exports.dat")]
    );
    let krl = boothcap_formats::krl::check_krl(&files[0].1, &files[1].1)
        .unwrap_or_else(|e| panic!("{e}\n{}", files[0].1));
    assert_eq!(krl.paint_on, summary.paint_on);
    assert!(files[0].1.contains("BAS(#TOOL, 2)") && files[0].1.contains("DO $OUT[4]=TRUE"));
    let r = reqwest::get(export(&format!("format=fanuc{cell}")))
        .await
        .expect("GET fanuc");
    assert_eq!(r.status(), 200);
    let files: Vec<boothcap_formats::fanuc::TpFile> = zipped(&r.bytes().await.expect("body"))
        .into_iter()
        .map(|(name, text)| boothcap_formats::fanuc::TpFile {
            name: name.trim_end_matches(".ls").to_owned(),
            text,
        })
        .collect();
    let tp = boothcap_formats::fanuc::check_fanuc(&files).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(tp.paint_on, summary.paint_on);
    assert!(files[0].text.contains("UTOOL_NUM=2 ;") && files[0].text.contains("UFRAME_NUM=3 ;"));
    let (status, ur) = get(&export(&format!("format=urscript{cell}"))).await;
    assert_eq!(status, 200, "{ur}");
    let urs =
        boothcap_formats::urscript::check_urscript(&ur).unwrap_or_else(|e| panic!("{e}\n{ur}"));
    assert_eq!(urs.paint_on, summary.paint_on);
    assert!(ur.contains("set_standard_digital_out(4, True)"), "{ur}");

    // Processing options: resampled to 10 Hz and smoothed.
    let (status, text) = get(&export(
        "format=csv&smooth=ma:5&resample_hz=10&max_gap_s=0.2",
    ))
    .await;
    assert_eq!(status, 200, "{text}");
    let (_, resampled) = parse_csv(&text);
    assert!(
        (resampled.len() as f64 - duration_s * 10.0).abs() <= 2.0,
        "{}",
        resampled.len()
    );
    let (_, trimmed) = parse_csv(&get(&export("format=csv&from_s=0.5&to_s=1.5")).await.1);
    assert!((trimmed.len() as i64 - 30).abs() <= 2, "{}", trimmed.len());

    // PLY and PCD: the cloud keyframes (about one per second per camera) in the booth frame.
    let ply = reqwest::get(export("format=ply"))
        .await
        .expect("GET ply")
        .bytes()
        .await
        .expect("body");
    assert!(ply.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    let ply_points = read_point_cloud(&ply).expect("our reader reads the PLY");
    let pcd = reqwest::get(export("format=pcd"))
        .await
        .expect("GET pcd")
        .bytes()
        .await
        .expect("body");
    let pcd_points = read_point_cloud(&pcd).expect("our reader reads the PCD");
    assert_eq!(
        ply_points, pcd_points,
        "the same points and colours in both formats"
    );
    assert_eq!(
        ply_points.dropped_non_finite, 0,
        "every exported point is finite"
    );
    let ply_colours = ply_points.colors.as_ref().expect("the PLY has colours");
    assert_eq!(ply_colours.len(), ply_points.points_m.len());
    let keyframes = String::from_utf8_lossy(&ply[..400])
        .lines()
        .find_map(|l| l.strip_prefix("comment booth frame, metres; "))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse::<usize>().ok())
        .expect("keyframe count in the header");
    // Two cameras, clouds at 1 Hz, a 2 s recording: one to three keyframes each.
    assert!((2..=6).contains(&keyframes), "{keyframes} keyframes");
    let ply_points = &ply_points.points_m;
    assert!(ply_points.len() > 1000, "{} points", ply_points.len());
    // The booth: floor at z = 0, walls and ceiling within a few metres of the work volume.
    let inside = ply_points
        .iter()
        .filter(|p| p.z > -0.05 && p.coords.iter().all(|v| v.abs() < 6.0))
        .count();
    assert!(
        inside * 100 >= ply_points.len() * 97,
        "{inside} of {} in the booth",
        ply_points.len()
    );
    let on_floor = ply_points.iter().filter(|p| p.z.abs() < 0.02).count();
    assert!(on_floor > 100, "{on_floor} points on the floor");
    let per_camera = reqwest::get(export("format=pcd&colour=camera"))
        .await
        .expect("GET pcd")
        .bytes()
        .await
        .expect("body");
    let coloured = read_point_cloud(&per_camera).expect("reads");
    assert_eq!(
        &coloured.points_m, ply_points,
        "the same points, other colours"
    );
    let mut colours = coloured.colors.expect("the PCD has colours");
    colours.sort_unstable();
    colours.dedup();
    assert_eq!(colours, [cloud::camera_colour(0), cloud::camera_colour(1)]);
    let ply_path = dir.path().join("session.ply");
    let pcd_path = dir.path().join("session.pcd");
    let csv_path = dir.path().join("session.csv");
    std::fs::write(&ply_path, &ply).expect("write");
    std::fs::write(&pcd_path, &pcd).expect("write");
    std::fs::write(&csv_path, &csv).expect("write");
    python_readers(
        &csv_path,
        rows.len(),
        &ply_path,
        &pcd_path,
        ply_points.len(),
    );

    // Errors: unknown format (naming the allowed ones), bad options (naming the option), clouds.
    let cases: &[(&str, u16, &str)] = &[
        ("format=xls", 400, "csv, json, kinectlog, trc, tum, rapid"),
        ("", 400, "option `format` is required"),
        ("format=csv&smooth=gauss", 400, "option `smooth`"),
        ("format=csv&simplify_m=-1", 400, "option `simplify_m`"),
        ("format=csv&resample_hz=abc", 400, "option `resample_hz`"),
        ("format=csv&max_gap_s=x", 400, "option `max_gap_s`"),
        ("format=csv&from_s=2&to_s=1", 400, "option `to_s`"),
        ("format=csv&palette=red", 400, "unknown option `palette`"),
        (
            "format=csv&colour=camera",
            400,
            "applies to ply and pcd only",
        ),
        ("format=ply&colour=blue", 400, "option `colour`"),
        ("format=rapid&tool=1gun", 400, "not a RAPID identifier"),
        (
            "format=csv&lead_ms=100",
            400,
            "applies to the robot programs",
        ),
        ("format=krl&inline=true", 400, "applies to rapid only"),
        (
            "format=krl&home=0,0,0",
            400,
            "option `home`: 3 joint angles",
        ),
        ("format=fanuc&tool_number=20", 400, "FANUC numbers"),
        ("format=urscript&tcp=0,0", 400, "option `tcp`"),
        ("format=rapid&lead_ms=800", 400, "at most 0.5 s"),
        ("format=krl&speed_override=9", 400, "speed_override"),
        ("format=csv&target=nose", 400, "option `target`"),
        ("format=ply&from_s=100", 422, "no cloud keyframes"),
    ];
    for (q, want_status, want) in cases {
        let (status, body) = get(&export(q)).await;
        assert_eq!(status, *want_status, "{q}: {body}");
        let v: serde_json::Value = serde_json::from_str(&body).expect("JSON error");
        let message = v["error"].as_str().expect("error string");
        assert!(message.contains(want), "{q}: {message}");
    }
    let (status, _) = get(&agg.url("/api/sessions/999/export?format=csv")).await;
    assert_eq!(status, 404);

    // Compare a session with itself: every sample pairs with itself, error 0.
    let cmp = json(&agg.url(&format!(
        "/api/sessions/{id}/compare?reference={id}&align=se3"
    )))
    .await;
    assert_eq!(cmp["n"].as_u64(), Some(samples.len() as u64), "{cmp}");
    assert!(cmp["rmse_m"].as_f64().expect("rmse") < 1e-9);
    assert_eq!(cmp["align"], "se3");
    let (status, body) = get(&agg.url(&format!(
        "/api/sessions/{id}/compare?align=affine&reference={id}"
    )))
    .await;
    assert_eq!(status, 400, "{body}");
    agg.stop().await;

    // The CLI exports from the data dir with no server, byte for byte as over HTTP.
    let out = dir.path().join("session.log");
    let status = Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(["export", "--data-dir"])
        .arg(&data_dir)
        .args(["--session", &id.to_string(), "--format", "kinectlog", "-o"])
        .arg(&out)
        .status()
        .expect("run boothcap export");
    assert!(status.success());
    assert_eq!(std::fs::read_to_string(&out).expect("written"), log);
    let bad = Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .args(["export", "--data-dir"])
        .arg(&data_dir)
        .args([
            "--session",
            &id.to_string(),
            "--format",
            "csv",
            "--smooth",
            "box",
        ])
        .output()
        .expect("run boothcap export");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("option `smooth`"));
}

/// A small deterministic normal generator (xorshift64* and Box–Muller), so the test needs no
/// random-number crate and always perturbs the same way.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

const FR1: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/data/motion/tum_fr1_xyz_groundtruth.txt"
);

fn compare_json(reference: &Path, estimate: &Path, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_boothcap"))
        .arg("compare")
        .arg(reference)
        .arg(estimate)
        .args(extra)
        .arg("--json")
        .output()
        .expect("run boothcap compare");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn compare_recovers_a_perturbation_of_real_motion_capture() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(FR1).expect("TUM ground truth from ../shared/data");
    let poses = tum::read_tum(&text).expect("reads");
    // The perturbed copy: every tenth pose dropped, a rigid offset, 1 mm noise per axis.
    let sigma_m = 0.001;
    let (angle, axis) = (0.3f64, [0.2f64, -0.5, 0.84]);
    let n = axis.iter().map(|a| a * a).sum::<f64>().sqrt();
    let [kx, ky, kz] = axis.map(|a| a / n);
    let (s, c) = angle.sin_cos();
    let r = [
        [
            c + kx * kx * (1.0 - c),
            kx * ky * (1.0 - c) - kz * s,
            kx * kz * (1.0 - c) + ky * s,
        ],
        [
            ky * kx * (1.0 - c) + kz * s,
            c + ky * ky * (1.0 - c),
            ky * kz * (1.0 - c) - kx * s,
        ],
        [
            kz * kx * (1.0 - c) - ky * s,
            kz * ky * (1.0 - c) + kx * s,
            c + kz * kz * (1.0 - c),
        ],
    ];
    let t = [0.4, -1.2, 0.25];
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let mut est = String::from("# perturbed copy of tum_fr1_xyz_groundtruth.txt\n");
    let mut kept = 0;
    for (i, p) in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .zip(&poses)
        .enumerate()
    {
        if i % 10 == 9 {
            continue;
        }
        let stamp = p.0.split_whitespace().next().expect("stamp");
        let x = p.1.position_m;
        let moved: Vec<f64> = (0..3)
            .map(|k| {
                r[k][0] * x[0] + r[k][1] * x[1] + r[k][2] * x[2] + t[k] + sigma_m * noise.normal()
            })
            .collect();
        est.push_str(&format!(
            "{stamp} {:.9} {:.9} {:.9} 0 0 0 1\n",
            moved[0], moved[1], moved[2]
        ));
        kept += 1;
    }
    let est_path = dir.path().join("estimate.txt");
    std::fs::write(&est_path, est).expect("write estimate");
    let ref_path = Path::new(FR1);

    let aligned = compare_json(ref_path, &est_path, &["--align", "se3"]);
    assert_eq!(aligned["n"].as_u64(), Some(kept), "{aligned}");
    assert_eq!(aligned["align"], "se3");
    assert_eq!(aligned["assoc"], "time");
    // The error of 3-D noise of σ per axis has an RMS of √3·σ.
    let rmse = aligned["rmse_m"].as_f64().expect("rmse");
    let expected = 3f64.sqrt() * sigma_m;
    assert!(
        (rmse / expected - 1.0).abs() < 0.05,
        "rmse {rmse} vs {expected}"
    );
    let keys: Vec<&String> = aligned.as_object().expect("object").keys().collect();
    for key in [
        "n",
        "rmse_m",
        "mean_m",
        "median_m",
        "std_m",
        "min_m",
        "max_m",
        "sse_m2",
        "align",
        "assoc",
        "time_bases",
        "t_shift_s",
    ] {
        assert!(keys.iter().any(|k| *k == key), "{key} missing: {aligned}");
    }
    assert_eq!(keys.len(), 12, "{aligned}");
    let unaligned = compare_json(ref_path, &est_path, &[]);
    assert!(unaligned["rmse_m"].as_f64().expect("rmse") > 0.1);
    let nearest = compare_json(
        ref_path,
        &est_path,
        &["--align", "se3", "--assoc", "nearest"],
    );
    // Point-to-segment aligns like ICP from the identity, so a 0.3 rad, 1.3 m offset is beyond
    // its reach; it still measures every estimated pose.
    assert_eq!(nearest["n"].as_u64(), Some(kept), "{nearest}");
    assert_eq!(nearest["assoc"], "nearest");
    println!(
        "se3 rmse {:.4} mm (noise √3·σ = {:.4} mm)",
        rmse * 1e3,
        expected * 1e3
    );

    // evo's numbers on the same files, when evo is installed (pip install evo).
    let Some(evo) = which("evo_ape") else {
        reader_missing("evo_ape is not on PATH (pip install evo)");
        return;
    };
    let zip = dir.path().join("evo.zip");
    let ran = Command::new(evo)
        .arg("tum")
        .arg(ref_path)
        .arg(&est_path)
        .args(["-a", "--no_warnings", "--save_results"])
        .arg(&zip)
        .output()
        .expect("run evo_ape");
    assert!(
        ran.status.success(),
        "{}",
        String::from_utf8_lossy(&ran.stderr)
    );
    let stats = Command::new("python3")
        .args([
            "-c",
            "import zipfile,sys; print(zipfile.ZipFile(sys.argv[1]).read('stats.json').decode())",
        ])
        .arg(&zip)
        .output()
        .expect("python3 reads the evo results");
    let evo_stats: serde_json::Value = serde_json::from_slice(&stats.stdout).expect("stats.json");
    for (ours, theirs) in [
        ("rmse_m", "rmse"),
        ("mean_m", "mean"),
        ("median_m", "median"),
        ("std_m", "std"),
        ("min_m", "min"),
        ("max_m", "max"),
        ("sse_m2", "sse"),
    ] {
        let a = aligned[ours].as_f64().expect("ours");
        let b = evo_stats[theirs].as_f64().expect("evo's");
        println!("{ours}: boothcap {a:.9} evo {b:.9}");
        assert!((a - b).abs() < 1e-6, "{ours}: {a} vs evo {b}");
    }
}

/// The exports in the readers people use: pandas (CSV), Open3D (PLY and PCD), plyfile (PLY).
fn python_readers(csv: &Path, rows: usize, ply: &Path, pcd: &Path, points: usize) {
    if let Some(out) = python(
        "pandas",
        "import sys, pandas; d = pandas.read_csv(sys.argv[1]); \
         print(len(d), ','.join(d.columns), d['x_m'].dtype, d['target'].iloc[0], \
         int(d['predicted'].isin([0, 1]).all()))",
        &[csv],
    ) {
        assert_eq!(
            out,
            format!("{rows} {EXPORT_CSV_HEADER} float64 blue 1"),
            "pandas reads the CSV"
        );
    }
    if let Some(out) = python(
        "open3d",
        "import sys, open3d, numpy; \
         a = open3d.io.read_point_cloud(sys.argv[1]); b = open3d.io.read_point_cloud(sys.argv[2]); \
         pa, pb = numpy.asarray(a.points), numpy.asarray(b.points); \
         print(len(pa), len(pb), int(a.has_colors() and b.has_colors()), \
         float(numpy.abs(pa - pb).max()), float(numpy.abs(numpy.asarray(a.colors) - numpy.asarray(b.colors)).max()))",
        &[ply, pcd],
    ) {
        let v: Vec<f64> = out.split(' ').map(|c| c.parse().expect("number")).collect();
        assert_eq!(
            (v[0] as usize, v[1] as usize, v[2]),
            (points, points, 1.0),
            "{out}"
        );
        assert!(
            v[3] < 1e-6 && v[4] < 1e-6,
            "Open3D reads the same PLY and PCD: {out}"
        );
    }
    if let Some(out) = python(
        "plyfile",
        "import sys, plyfile; v = plyfile.PlyData.read(sys.argv[1])['vertex']; \
         print(v.count, ' '.join(p.name for p in v.properties))",
        &[ply],
    ) {
        assert_eq!(out, format!("{points} x y z red green blue"), "plyfile");
    }
}
