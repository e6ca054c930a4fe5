//! Calibrations from live clouds end to end (a real aggregator, simulated nodes over WebSocket):
//! the booth frame from the floor of a booth whose calibration was tilted (against the
//! simulator's floor, z = 0), its errors, and ICP refinement of a calibration against the
//! simulator's true poses.

mod common;

use std::time::{Duration, Instant};

use boothcap_geometry::math::{
    Isometry3, Point3, RowMajor4, Translation3, UnitQuaternion, Vector3, from_row_major,
};
use serde_json::{Value, json};
use tokio_util::sync::CancellationToken;

/// The tests here each run a simulated booth; one at a time keeps them at full frame rate.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

async fn post(c: &reqwest::Client, url: &str, body: Option<&str>) -> (u16, Value) {
    // A bodiless POST says it is no cross-site form (the aggregator refuses it otherwise).
    let mut req = c.post(url).header("x-boothcap", "1");
    if let Some(b) = body {
        req = req
            .header("content-type", "application/json")
            .body(b.to_owned());
    }
    let r = req.send().await.expect("POST");
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

fn pose(v: &Value) -> Isometry3<f64> {
    let m: RowMajor4 = serde_json::from_value(v.clone()).expect("4x4");
    from_row_major(&m).expect("rigid")
}

/// The simulated booth's true poses, as nodes `cam0`.. name them.
fn truth(n: usize) -> Vec<(String, Isometry3<f64>)> {
    boothcap_sim::booth(n)
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (format!("cam{i}"), c.booth_from_camera))
        .collect()
}

/// Starts an aggregator whose `--calibration` file holds `poses` (none: uncalibrated).
async fn aggregator(
    dir: &std::path::Path,
    poses: Option<&[(String, Isometry3<f64>)]>,
) -> common::Aggregator {
    let mut config = boothcap_aggregator::Config::new(dir.join("data"));
    config.pose_hints = false;
    if let Some(poses) = poses {
        config.calibration_file = Some(common::write_calibration_corrected(
            &dir.join("calibration.json"),
            poses,
            &common::booth_corrections(poses.len()),
        ));
    }
    common::Aggregator::start_with(config).await
}

/// POSTs until the answer is not "no cloud(s) yet" (nodes send a cloud a second), up to 30 s.
async fn post_when_clouds(c: &reqwest::Client, url: &str, body: Option<&str>) -> (u16, Value) {
    let started = Instant::now();
    loop {
        let (status, v) = post(c, url, body).await;
        let waiting = status == 422
            && v["error"]
                .as_str()
                .is_some_and(|e| e.contains("no cloud") || e.contains("need clouds"));
        if !waiting || started.elapsed() > Duration::from_secs(30) {
            return (status, v);
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
}

fn assert_error(status: u16, v: &Value, want: u16, says: &str) {
    assert_eq!(status, want, "{v}");
    let error = v["error"].as_str().unwrap_or_default();
    assert!(error.contains(says), "wanted {says:?}: {v}");
}

/// Height above the true floor (booth z = 0) of true floor points put through
/// `est_booth_from_camera * true_camera_from_booth`: per camera, the largest over a 2 m square.
fn floor_height_errors(est: &[Isometry3<f64>], truth: &[Isometry3<f64>]) -> Vec<f64> {
    est.iter()
        .zip(truth)
        .map(|(e, t)| {
            let est_from_true = e * t.inverse();
            (0..25)
                .map(|k| {
                    let p = Point3::new(
                        f64::from(k % 5) * 0.5 - 1.0,
                        f64::from(k / 5) * 0.5 - 1.0,
                        0.0,
                    );
                    (est_from_true * p).z.abs()
                })
                .fold(0.0, f64::max)
        })
        .collect()
}

/// With `record`'s poses the true floor (booth z = 0) is at z = 0 within 3 mm over 2 m × 2 m
/// and the true up within 0.1° of z, for every camera.
fn check_floor(record: &Value, truth: &[(String, Isometry3<f64>)]) {
    let est: Vec<Isometry3<f64>> = truth
        .iter()
        .map(|(n, _)| pose(&record["poses"][n]))
        .collect();
    let true_poses: Vec<Isometry3<f64>> = truth.iter().map(|(_, p)| *p).collect();
    let errors = floor_height_errors(&est, &true_poses);
    let up_errors: Vec<f64> = est
        .iter()
        .zip(&true_poses)
        .map(|(e, t)| {
            (e * t.inverse())
                .transform_vector(&Vector3::z())
                .angle(&Vector3::z())
        })
        .collect();
    for ((name, _), (h, a)) in truth.iter().zip(errors.iter().zip(&up_errors)) {
        println!(
            "{name}: true floor within {:.2} mm of z = 0 over 2 m × 2 m, up {:.3}° off",
            h * 1e3,
            a.to_degrees()
        );
        // Tolerance: 3 mm of height and 0.1° of tilt (the tilt was 3°, the height 12 cm).
        assert!(*h < 0.003, "{name}: {h} m");
        assert!(a.to_degrees() < 0.1, "{name}: {}°", a.to_degrees());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_floor_of_a_tilted_calibration_gives_the_true_floor() {
    let _serial = SERIAL.lock().await;
    let c = reqwest::Client::new();

    // No calibrated cameras at all.
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = aggregator(dir.path(), None).await;
    let (status, v) = post(&c, &agg.url("/api/calibrations/floor"), None).await;
    assert_error(status, &v, 422, "no calibrated cameras");
    agg.stop().await;

    // The booth's true poses, all tilted 3° about a horizontal axis and raised 12 cm.
    let truth = truth(3);
    let tilt = Isometry3::from_parts(
        Translation3::new(0.05, -0.03, 0.12),
        UnitQuaternion::from_scaled_axis(
            Vector3::new(1.0, 1.0, 0.0).normalize() * 3f64.to_radians(),
        ),
    );
    let tilted: Vec<(String, Isometry3<f64>)> =
        truth.iter().map(|(n, p)| (n.clone(), tilt * p)).collect();
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = aggregator(dir.path(), Some(&tilted)).await;
    let floor_url = agg.url("/api/calibrations/floor");
    // Calibrated, but no node has sent a cloud.
    let (status, v) = post(&c, &floor_url, None).await;
    assert_error(status, &v, 422, "no clouds yet");
    for (body, says) in [
        (r#"{"origin": [1, 2]}"#, "origin"),
        (r#"{"x_axis_toward": "east"}"#, "x_axis_toward"),
        (r#"{"max_tilt_deg": 90}"#, "max_tilt_deg"),
        (r#"{"up": [0, 0, 0]}"#, "up"),
        (r#"{"bogus": 1}"#, "bogus"),
        ("[1]", "JSON object"),
    ] {
        let (status, v) = post(&c, &floor_url, Some(body)).await;
        assert_error(status, &v, 400, says);
    }
    let stop = CancellationToken::new();
    let nodes: Vec<_> = (0..3)
        .map(|i| common::start_node(&format!("cam{i}"), &agg.ws(), i, 3, &stop))
        .collect();
    common::wait_nodes(&agg, 3).await;
    let (status, answer) = post_when_clouds(&c, &floor_url, None).await;
    assert_eq!(status, 200, "{answer}");
    let fit = &answer["fit"];
    let record = &answer["calibration"];
    println!("floor fit: {fit}");
    assert_eq!(record["kind"], "floor", "{record}");
    assert_eq!(record["active"], true, "{record}");
    assert_eq!(fit["cameras"], json!(["cam0", "cam1", "cam2"]), "{fit}");
    let tilt_deg = fit["tilt_corrected_deg"].as_f64().expect("tilt");
    assert!(fit["up"][2].as_f64() > Some(0.95), "{fit}");
    assert!((tilt_deg - 3.0).abs() < 0.1, "{fit}");
    assert!(fit["inliers"].as_u64() > Some(1000), "{fit}");
    assert!(fit["rms_residual_m"].as_f64() < Some(0.01), "{fit}");
    check_floor(record, &truth);
    // The nodes are placed with the new poses at once.
    let nodes_now = common::json(&agg.url("/api/nodes")).await;
    for n in nodes_now.as_array().expect("array") {
        let name = n["name"].as_str().expect("name");
        let (used, stored) = (pose(&n["booth_from_camera"]), pose(&record["poses"][name]));
        let diff = (used.to_homogeneous() - stored.to_homogeneous())
            .abs()
            .max();
        assert!(diff < 1e-9, "{n}");
    }
    // Refused while recording.
    let (status, session) = post(&c, &agg.url("/api/sessions"), Some(r#"{"name": "floor"}"#)).await;
    assert_eq!(status, 201, "{session}");
    let (status, v) = post(&c, &floor_url, None).await;
    assert_error(status, &v, 409, "recording");
    let sid = session["id"].as_i64().expect("id");
    let (status, _) = post(&c, &agg.url(&format!("/api/sessions/{sid}/stop")), None).await;
    assert_eq!(status, 200);
    stop.cancel();
    for n in nodes {
        let _ = n.await;
    }
    agg.stop().await;

    // A booth frame that is cam0's own camera frame (a wand run whose reference camera had no
    // pose: y down, z forward): the floor is found around the cameras' up, not z.
    let in_cam0: Vec<(String, Isometry3<f64>)> = truth
        .iter()
        .map(|(n, p)| (n.clone(), truth[0].1.inverse() * p))
        .collect();
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = aggregator(dir.path(), Some(&in_cam0)).await;
    let stop = CancellationToken::new();
    let nodes: Vec<_> = (0..3)
        .map(|i| common::start_node(&format!("cam{i}"), &agg.ws(), i, 3, &stop))
        .collect();
    common::wait_nodes(&agg, 3).await;
    let floor_url = agg.url("/api/calibrations/floor");
    let (status, answer) = post_when_clouds(&c, &floor_url, None).await;
    assert_eq!(status, 200, "{answer}");
    println!("floor fit in cam0's frame: {}", answer["fit"]);
    check_floor(&answer["calibration"], &truth);
    stop.cancel();
    for n in nodes {
        let _ = n.await;
    }
    agg.stop().await;
}

/// Rotation error (degrees) and RMS error over a 1.2 m cube of the work volume (metres) of
/// `est` against `truth`.
fn pose_error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let grid: Vec<Point3<f64>> = (0..27)
        .map(|k| {
            let f = |d: i32| f64::from(d - 1) * 0.6;
            Point3::new(f(k % 3), f((k / 3) % 3), 1.2 + f(k / 9))
        })
        .collect();
    let volume = (grid
        .iter()
        .map(|x| (est * (truth.inverse() * x) - x).norm_squared())
        .sum::<f64>()
        / grid.len() as f64)
        .sqrt();
    (
        (est.inverse() * truth).rotation.angle().to_degrees(),
        volume,
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn icp_refinement_against_the_true_poses() {
    let _serial = SERIAL.lock().await;
    let c = reqwest::Client::new();
    let truth = truth(3);
    // cam1 off by 0.6° and 14 mm (a poor calibration), cam2 off by a wand run's 0.03° and
    // 0.75 mm.
    let mut start = truth.clone();
    start[1].1 = Isometry3::from_parts(
        Translation3::new(0.008, -0.006, 0.007),
        UnitQuaternion::from_scaled_axis(
            Vector3::new(0.3, -1.0, 0.5).normalize() * 0.6f64.to_radians(),
        ),
    ) * start[1].1;
    start[2].1 = Isometry3::from_parts(
        Translation3::new(-0.0005, 0.0004, 0.0005),
        UnitQuaternion::from_scaled_axis(
            Vector3::new(1.0, 0.2, 0.1).normalize() * 0.03f64.to_radians(),
        ),
    ) * start[2].1;
    let dir = tempfile::tempdir().expect("tempdir");
    let agg = aggregator(dir.path(), Some(&start)).await;
    let refine_url = agg.url("/api/calibrations/1/refine");
    let (status, v) = post(&c, &refine_url, None).await;
    assert_error(status, &v, 422, "no cloud yet");
    for (body, want, says) in [
        (r#"{"reference": "nope"}"#, 400, "reference"),
        (
            r#"{"max_correspondence_m": 5}"#,
            400,
            "max_correspondence_m",
        ),
        (r#"{"method": "icp"}"#, 400, "method"),
    ] {
        let (status, v) = post(&c, &refine_url, Some(body)).await;
        assert_error(status, &v, want, says);
    }
    let (status, v) = post(&c, &agg.url("/api/calibrations/99/refine"), None).await;
    assert_error(status, &v, 404, "no calibration 99");
    let stop = CancellationToken::new();
    let nodes: Vec<_> = (0..3)
        .map(|i| common::start_node(&format!("cam{i}"), &agg.ws(), i, 3, &stop))
        .collect();
    common::wait_nodes(&agg, 3).await;
    // Three refinements of the same calibration from successive clouds: the guard's verdicts
    // and what each pose ICP found is worth against the truth (printed; see the README).
    for run in 0..3 {
        let (status, answer) =
            post_when_clouds(&c, &refine_url, Some(r#"{"reference": "cam0"}"#)).await;
        assert_eq!(status, 200, "{answer}");
        assert_eq!(answer["reference"], "cam0");
        let record = &answer["calibration"];
        let reports = answer["cameras"].as_array().expect("cameras");
        assert_eq!(reports.len(), 2, "{answer}");
        for r in reports {
            let name = r["name"].as_str().expect("name");
            let i: usize = name[3..].parse().expect("index");
            let icp_pose = pose(&r["refined_booth_from_camera"]);
            let (before, found) = (
                pose_error(&start[i].1, &truth[i].1),
                pose_error(&icp_pose, &truth[i].1),
            );
            let accepted = r["accepted"] == true;
            println!(
                "run {run}, {name}: start {:.3}°, {:.2} mm; ICP {:.3}°, {:.2} mm (correction \
                 {:.3}°, {:.2} mm); point-to-plane rms {:.2} → {:.2} mm, fitness {:.2}; {}",
                before.0,
                before.1 * 1e3,
                found.0,
                found.1 * 1e3,
                r["rotation_deg"].as_f64().unwrap_or(f64::NAN),
                r["translation_m"].as_f64().unwrap_or(f64::NAN) * 1e3,
                r["rmse_before_m"].as_f64().unwrap_or(f64::NAN) * 1e3,
                r["rmse_m"].as_f64().unwrap_or(f64::NAN) * 1e3,
                r["fitness"].as_f64().unwrap_or(f64::NAN),
                if accepted {
                    "accepted".to_owned()
                } else {
                    format!("refused: {}", r["refused"])
                }
            );
            // The guard: nothing over 1° or 2 cm is taken, and a refusal says why.
            assert_eq!(accepted, r["refused"].is_null(), "{r}");
            if accepted {
                assert!(r["rotation_deg"].as_f64() <= Some(1.0), "{r}");
                assert!(r["translation_m"].as_f64() <= Some(0.02), "{r}");
                assert!(r["rmse_m"].as_f64() < r["rmse_before_m"].as_f64(), "{r}");
            }
            if name == "cam2" {
                // A wand-quality pose is better than ICP resolves: never "refined".
                assert!(!accepted, "{r}");
            } else if accepted {
                // A pose 0.6° off is brought nearer in rotation (to 0.24–0.34°: ICP leaves
                // alone what the overlap does not constrain), by at least a quarter; in the work
                // volume it gains less (14.0 mm to 10.7–12.3 mm when accepted) and has once lost
                // 0.7 mm (14.6 mm: the overlap's centroid is not the work volume's), so it may
                // not lose more than a tenth.
                assert!(found.0 < 0.75 * before.0, "{r}");
                assert!(found.1 < 1.1 * before.1, "{r}");
            }
            if record.is_null() {
                assert!(!accepted, "{answer}");
                continue;
            }
            // The record holds ICP's pose for an accepted camera and the start for another.
            let stored = pose(&record["poses"][name]);
            let want = if accepted { icp_pose } else { start[i].1 };
            let diff = (stored.to_homogeneous() - want.to_homogeneous())
                .abs()
                .max();
            assert!(diff < 1e-9, "{name}: {record}");
        }
        if !record.is_null() {
            assert_eq!(record["kind"], "icp", "{record}");
            assert_eq!(record["active"], false, "{record}");
            let reference = pose(&record["poses"]["cam0"]);
            let diff = (reference.to_homogeneous() - start[0].1.to_homogeneous())
                .abs()
                .max();
            assert!(diff < 1e-9, "the reference stays: {record}");
        }
        // Newer clouds for the next run: nodes send one a second (time passing on purpose).
        tokio::time::sleep(Duration::from_millis(1200)).await;
    }
    stop.cancel();
    for n in nodes {
        let _ = n.await;
    }
    agg.stop().await;
}
