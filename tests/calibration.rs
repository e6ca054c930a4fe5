//! Calibration end to end: an `--uncalibrated` demo calibrated over REST with the marker wand
//! (poses against the simulator's truth), the default demo calibrated at start-up and reusing
//! its calibration, a `--calibration` file as a `file` record with a moved camera flagged,
//! the robot frame from reference points (and path.csv in it), and bad requests answered 4xx.

mod common;

use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use boothcap_geometry::math::{
    Isometry3, Point3, RowMajor4, Translation3, UnitQuaternion, Vector3, from_row_major,
};
use serde_json::{Value, json};
use tokio_util::sync::CancellationToken;

/// The tests here each run a simulated booth; one at a time keeps them at full frame rate on a
/// small machine.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// A `boothcap demo` child process on 127.0.0.1:0, stopped with SIGTERM when dropped.
struct Demo {
    child: Child,
    base: String,
    stdout: String,
}

impl Demo {
    fn start(data_dir: &std::path::Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_boothcap"))
            .args(["demo", "--listen", "127.0.0.1:0", "--data-dir"])
            .arg(data_dir)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn boothcap demo");
        // The banner is read on a thread of its own, so a demo that hangs before printing it
        // fails the test after a deadline instead of blocking it.
        let stdout_pipe = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            // Read to the end (past the banner too), so the demo never writes to a closed pipe.
            for line in std::io::BufReader::new(stdout_pipe).lines() {
                let Ok(line) = line else { break };
                let _ = tx.send(line);
            }
        });
        let deadline = Instant::now() + Duration::from_secs(300);
        let mut stdout = String::new();
        let base = loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = match rx.recv_timeout(left) {
                Ok(line) => line,
                Err(e) => {
                    let _ = child.kill();
                    panic!(
                        "the demo printed no dashboard URL within 300 s ({e}); it said:\n{stdout}"
                    )
                }
            };
            stdout.push_str(&line);
            stdout.push('\n');
            if let Some(url) = line.strip_prefix("dashboard: ") {
                break url.trim_end_matches('/').to_owned();
            }
        };
        Self {
            child,
            base,
            stdout,
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        common::terminate(&mut self.child, Duration::from_secs(10));
    }
}

async fn get(c: &reqwest::Client, url: &str) -> (u16, Value) {
    let r = c.get(url).send().await.expect("GET");
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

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

/// Polls `/api/nodes` until `ready` holds for `n` nodes, up to `limit`; returns the last answer.
async fn wait_nodes_where(
    c: &reqwest::Client,
    url: &str,
    n: usize,
    limit: Duration,
    ready: impl Fn(&Value) -> bool,
) -> (bool, Value) {
    let started = Instant::now();
    loop {
        let (_, nodes) = get(c, url).await;
        let count = nodes
            .as_array()
            .map(|a| a.iter().filter(|x| ready(x)).count())
            .unwrap_or(0);
        if count >= n {
            return (true, nodes);
        }
        if started.elapsed() > limit {
            return (false, nodes);
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

fn pose(v: &Value) -> Isometry3<f64> {
    let m: RowMajor4 = serde_json::from_value(v.clone()).expect("4x4");
    from_row_major(&m).expect("rigid")
}

/// The demo's true poses: simulator camera i of the booth is node `cam{i+1}`.
fn demo_truth(nodes: usize) -> Vec<Isometry3<f64>> {
    boothcap_sim::booth(nodes)
        .cameras
        .iter()
        .map(|c| c.booth_from_camera)
        .collect()
}

/// Per camera: rotation error (degrees), camera-centre error and RMS error over the work volume
/// (metres) of `est` against `truth`, with the gauge fixed by the reference camera (index 0).
fn pose_errors(est: &[Isometry3<f64>], truth: &[Isometry3<f64>]) -> Vec<(f64, f64, f64)> {
    let grid: Vec<Point3<f64>> = (0..27)
        .map(|k| {
            let f = |d: i32| f64::from(d - 1) * 0.4;
            Point3::new(f(k % 3), f((k / 3) % 3), 1.2 + f(k / 9))
        })
        .collect();
    est.iter()
        .zip(truth)
        .map(|(e, t)| {
            let aligned = truth[0] * est[0].inverse() * e;
            let err = aligned.inverse() * t;
            let centre = (aligned.translation.vector - t.translation.vector).norm();
            let volume = (grid
                .iter()
                .map(|x| (aligned * (t.inverse() * x) - x).norm_squared())
                .sum::<f64>()
                / grid.len() as f64)
                .sqrt();
            (err.rotation.angle().to_degrees(), centre, volume)
        })
        .collect()
}

/// What `camera`'s pipeline measures, without noise, of a point at `p_camera` (its true camera
/// frame): imaged through the true intrinsics and lens, undistorted with the factory lens,
/// deprojected with the factory intrinsics at the biased depth reading (as `eval` scores).
fn measured(camera: &boothcap_sim::SimCamera, p_camera: &Point3<f64>) -> Point3<f64> {
    let optics = &camera.optics;
    let factory = camera.intrinsics;
    let true_k = optics.true_intrinsics(&factory);
    let Some((u, v)) = true_k.project_distorted(&optics.distortion, p_camera) else {
        return *p_camera;
    };
    let ray = factory.ray_z1_distorted(&optics.factory_distortion, u, v);
    Point3::from(ray * optics.depth_reading_m(p_camera.z))
}

/// Per camera of a calibration record (`names[i]` is simulator camera i of the demo booth):
/// rotation error (degrees) and RMS error over the work volume of where the record puts what
/// the camera measures (its lens correction, then its pose) against where the point is. With
/// `wand_gauges` the record's frame is first put on the truth by the one similarity (rotation,
/// translation, scale) that fits all cameras' points best: a wand of one ball sees none of the
/// seven (the record's booth frame is its reference camera's lens-corrected frame, on that
/// camera's depth scale), and that similarity's scale is returned; without, the record is
/// scored in the booth frame as it is.
fn record_errors(record: &Value, names: &[&str], wand_gauges: bool) -> (Vec<(f64, f64)>, f64) {
    let booth = boothcap_sim::booth(names.len());
    let grid: Vec<Point3<f64>> = (0..27)
        .map(|k| {
            let f = |d: i32| f64::from(d - 1) * 0.4;
            Point3::new(f(k % 3), f((k / 3) % 3), 1.2 + f(k / 9))
        })
        .collect();
    let est: Vec<Isometry3<f64>> = names.iter().map(|n| pose(&record["poses"][n])).collect();
    let lens: Vec<boothcap_geometry::lens_correction::LensCorrection> = names
        .iter()
        .map(|n| {
            serde_json::from_value(record["corrections"][n]["lens"].clone()).unwrap_or_default()
        })
        .collect();
    let truth = |i: usize| booth.cameras[i].booth_from_camera;
    // Where the record puts each grid point, per camera.
    let placed: Vec<Vec<Point3<f64>>> = (0..names.len())
        .map(|i| {
            grid.iter()
                .map(|x| {
                    let m = measured(&booth.cameras[i], &(truth(i).inverse() * x));
                    est[i] * lens[i].apply(&m)
                })
                .collect()
        })
        .collect();
    let gauge = if wand_gauges {
        let src: Vec<Point3<f64>> = placed.iter().flatten().copied().collect();
        let dst: Vec<Point3<f64>> = placed.iter().flat_map(|_| grid.iter().copied()).collect();
        boothcap_geometry::rigid::umeyama(&src, &dst, true).expect("similarity")
    } else {
        boothcap_geometry::rigid::Similarity::identity()
    };
    let errors = (0..names.len())
        .map(|i| {
            let r_est = gauge.rotation * est[i].rotation.to_rotation_matrix();
            let r_true = truth(i).rotation.to_rotation_matrix();
            let rot = (r_est.inverse() * r_true).angle();
            let volume = (placed[i]
                .iter()
                .zip(&grid)
                .map(|(e, x)| (gauge.apply(e) - x).norm_squared())
                .sum::<f64>()
                / grid.len() as f64)
                .sqrt();
            (rot.to_degrees(), volume)
        })
        .collect();
    (errors, gauge.scale)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uncalibrated_demo_is_calibrated_with_the_wand_over_rest() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let demo = Demo::start(dir.path(), &["--uncalibrated"]);
    assert!(demo.stdout.contains("uncalibrated"), "{}", demo.stdout);
    let c = reqwest::Client::new();
    let nodes_url = demo.url("/api/nodes");
    let (ok, nodes) = wait_nodes_where(&c, &nodes_url, 3, Duration::from_secs(60), |n| {
        n["connected"] == true && n["fps"].as_f64() > Some(5.0)
    })
    .await;
    assert!(ok, "{nodes}");
    for n in nodes.as_array().expect("array") {
        assert_eq!(n["calibrated"], false, "{n}");
        assert_eq!(n["moved"], false, "{n}");
        assert!(n["booth_from_camera"].is_null(), "no pose hints: {n}");
        assert!(n["calibration_residual_m"].is_null(), "{n}");
    }
    let (status, list) = get(&c, &demo.url("/api/calibrations")).await;
    assert_eq!((status, list), (200, json!([])));

    // Bad requests name what is wrong.
    let bad = [
        (
            "/api/calibrations/wand/start",
            Some(r#"{"marker": 5}"#),
            400,
            "marker",
        ),
        (
            "/api/calibrations/wand/start",
            Some(r#"{"reference": "nope"}"#),
            400,
            "reference",
        ),
        (
            "/api/calibrations/wand/start",
            Some(r#"{"bogus": 1}"#),
            400,
            "bogus",
        ),
        (
            "/api/calibrations/wand/start",
            Some("{not json"),
            400,
            "invalid request body",
        ),
        ("/api/calibrations/wand/stop", None, 409, "no wand run"),
        (
            "/api/calibrations/999/apply",
            None,
            404,
            "no calibration 999",
        ),
        ("/api/calibrations/robot/points", Some("{}"), 400, "robot_m"),
        (
            "/api/calibrations/robot/points",
            Some(r#"{"robot_m": [1, 2]}"#),
            400,
            "robot_m",
        ),
        (
            "/api/calibrations/robot/points",
            Some(r#"{"robot_m": [0, 0, 0]}"#),
            422,
            "not seen",
        ),
        ("/api/calibrations/robot/solve", None, 422, "at least 3"),
    ];
    for (path, body, want, says) in bad {
        let (status, v) = post(&c, &demo.url(path), body).await;
        assert_eq!(status, want, "{path} {body:?}: {v}");
        let error = v["error"].as_str().unwrap_or_default();
        assert!(error.contains(says), "{path} {body:?}: {v}");
    }
    let (status, v) = get(&c, &demo.url("/api/calibrations/999")).await;
    assert_eq!(status, 404, "{v}");
    assert!(v["error"].is_string());

    // Start, wait for enough time-aligned observations over the volume, stop, apply.
    let (status, run) = post(
        &c,
        &demo.url("/api/calibrations/wand/start"),
        Some(r#"{"reference": "cam1"}"#),
    )
    .await;
    assert_eq!(status, 201, "{run}");
    assert_eq!(run["state"], "collecting");
    assert_eq!(run["marker"], "blue");
    let (status, v) = post(&c, &demo.url("/api/calibrations/wand/start"), None).await;
    assert_eq!(status, 409, "{v}");
    let started = Instant::now();
    let progress = loop {
        let (_, run) = get(&c, &demo.url("/api/calibrations/wand")).await;
        let cameras = run["cameras"].as_array().cloned().unwrap_or_default();
        let enough = cameras.len() == 3
            && cameras.iter().all(|c| {
                c["observations"].as_u64() >= Some(750) && c["coverage"].as_f64() >= Some(0.5)
            });
        if enough || started.elapsed() > Duration::from_secs(240) {
            break run;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    println!("wand run before stop: {progress}");
    let (_, nodes) = get(&c, &nodes_url).await;
    println!("nodes before stop: {nodes}");
    assert_eq!(progress["state"], "collecting", "{progress}");
    let (status, record) = post(&c, &demo.url("/api/calibrations/wand/stop"), None).await;
    assert_eq!(status, 200, "{record}");
    assert_eq!(record["kind"], "wand");
    assert_eq!(record["active"], false);
    assert_eq!(record["reference"], "cam1");
    let id = record["id"].as_i64().expect("id");
    let (_, run) = get(&c, &demo.url("/api/calibrations/wand")).await;
    assert_eq!(run["state"], "done", "{run}");
    assert_eq!(run["result"]["id"], id);
    for cam in record["cameras"].as_array().expect("cameras") {
        assert!(cam["observations"].as_u64() > Some(500), "{cam}");
        assert!(cam["rms_residual_m"].as_f64() < Some(0.004), "{cam}");
        assert!(cam["coverage"].as_f64() > Some(0.2), "{cam}");
    }
    let names = ["cam1", "cam2", "cam3"];
    let est: Vec<Isometry3<f64>> = names.iter().map(|n| pose(&record["poses"][n])).collect();
    // The camera centres, for the record: with the depth offsets estimated a camera may slide
    // along its axis against its offset at almost no cost, so they are not what is asserted.
    let centres = pose_errors(&est, &demo_truth(3));
    let (errors, scale) = record_errors(&record, &names, true);
    println!(
        "wand over REST: the frame's scale {:.3} % off (a gauge of a one-ball wand, with its \
         rotation and translation)",
        (1.0 / scale - 1.0) * 100.0
    );
    for ((name, (rot_deg, volume_m)), (_, centre_m, _)) in names.iter().zip(&errors).zip(&centres) {
        let latency = &record["corrections"][name];
        println!(
            "{name}: rotation {rot_deg:.4}°, work volume {:.2} mm RMS (camera centre {:.2} \
             mm), latency {:.2} ± {:.2} ms against cam1",
            volume_m * 1e3,
            centre_m * 1e3,
            latency["latency_ns"].as_f64().unwrap_or(0.0) * 1e-6,
            latency["latency_sigma_ns"].as_f64().unwrap_or(0.0) * 1e-6,
        );
        assert!(*rot_deg < 0.1, "{name}: {rot_deg}°");
        assert!(*volume_m < 0.002, "{name}: {volume_m} m");
    }
    // Within the spread of real devices' depth scales (±0.5 %).
    assert!((scale - 1.0).abs() < 0.01, "scale {scale}");
    // Each camera's latency against the reference, within 2 ms of the simulator's truth.
    let booth = boothcap_sim::booth(3);
    for (i, name) in names.iter().enumerate() {
        let est_ms = record["corrections"][name]["latency_ns"]
            .as_f64()
            .expect("latency")
            * 1e-6;
        let true_ms = (booth.cameras[i].latency_ns - booth.cameras[0].latency_ns) as f64 * 1e-6;
        assert!(
            (est_ms - true_ms).abs() < 2.0,
            "{name}: {est_ms} ms, true {true_ms} ms"
        );
    }

    let (status, applied) = post(
        &c,
        &demo.url(&format!("/api/calibrations/{id}/apply")),
        None,
    )
    .await;
    assert_eq!(status, 200, "{applied}");
    assert_eq!(applied["active"], true);
    let (ok, nodes) = wait_nodes_where(&c, &nodes_url, 3, Duration::from_secs(10), |n| {
        n["calibrated"] == true && n["booth_from_camera"].is_array()
    })
    .await;
    assert!(ok, "{nodes}");
    // The calibrated cameras agree: the residuals settle at millimetres, nothing is moved.
    let (ok, nodes) = wait_nodes_where(&c, &nodes_url, 3, Duration::from_secs(20), |n| {
        n["calibration_residual_m"].as_f64() < Some(0.01) && n["moved"] == false
    })
    .await;
    assert!(ok, "{nodes}");

    // A session started now records the calibration; applying during it is refused.
    let (status, session) = post(
        &c,
        &demo.url("/api/sessions"),
        Some(r#"{"name": "after wand"}"#),
    )
    .await;
    assert_eq!(status, 201, "{session}");
    assert_eq!(session["calibration_id"], id, "{session}");
    let (status, v) = post(
        &c,
        &demo.url(&format!("/api/calibrations/{id}/apply")),
        None,
    )
    .await;
    assert_eq!(status, 409, "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap_or_default()
            .contains("recording")
    );
    let sid = session["id"].as_i64().expect("id");
    let (status, _) = post(&c, &demo.url(&format!("/api/sessions/{sid}/stop")), None).await;
    assert_eq!(status, 200);
    let (_, list) = get(&c, &demo.url("/api/calibrations")).await;
    assert_eq!(list.as_array().map(Vec::len), Some(1), "{list}");
    assert_eq!(list[0]["active"], true);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn default_demo_is_calibrated_within_20_s_and_reuses_its_calibration() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let c = reqwest::Client::new();
    for start in 0..2 {
        let spawned = Instant::now();
        let demo = Demo::start(dir.path(), &[]);
        let (ok, nodes) = wait_nodes_where(
            &c,
            &demo.url("/api/nodes"),
            3,
            Duration::from_secs(20).saturating_sub(spawned.elapsed()),
            |n| n["connected"] == true && n["calibrated"] == true,
        )
        .await;
        assert!(ok, "start {start}: calibrated within 20 s: {nodes}");
        println!(
            "start {start}: three cameras connected and calibrated {:.1} s after spawn",
            spawned.elapsed().as_secs_f64()
        );
        // Never records by itself; the second start uses the first's calibration again.
        let (_, sessions) = get(&c, &demo.url("/api/sessions")).await;
        assert_eq!(sessions, json!([]));
        let (_, list) = get(&c, &demo.url("/api/calibrations")).await;
        assert_eq!(list.as_array().map(Vec::len), Some(1), "{list}");
        assert_eq!(list[0]["kind"], "wand");
        assert_eq!(list[0]["active"], true);
        let names = ["cam1", "cam2", "cam3"];
        // In the booth frame as the record has it (the simulated robot phase gave frame,
        // scale and the reference's latency), through each camera's true optics.
        let (errors, _) = record_errors(&list[0], &names, false);
        let booth = boothcap_sim::booth(3);
        for (i, (name, (rot_deg, volume_m))) in names.iter().zip(errors).enumerate() {
            let latency_ms = list[0]["corrections"][name]["latency_ns"]
                .as_f64()
                .unwrap_or(0.0)
                * 1e-6;
            let true_ms = booth.cameras[i].latency_ns as f64 * 1e-6;
            println!(
                "start-up wand phase, {name}: {rot_deg:.4}°, work volume {:.2} mm, latency \
                 {latency_ms:.2} ms (true {true_ms:.2} ms)",
                volume_m * 1e3,
            );
            assert!(rot_deg < 0.2 && volume_m < 0.004, "{name}");
            assert!((latency_ms - true_ms).abs() < 2.0, "{name}");
        }
    }
}

/// Writes `booth_from_camera` poses as a `--calibration` file, with the three-camera booth's
/// true latencies and lens corrections (the nodes stream with every realism factor on).
fn calibration_file(
    dir: &std::path::Path,
    poses: &[(String, Isometry3<f64>)],
) -> std::path::PathBuf {
    common::write_calibration_corrected(
        &dir.join("calibration.json"),
        poses,
        &common::booth_corrections(3),
    )
}

async fn start_aggregator(config: boothcap_aggregator::Config) -> common::Aggregator {
    common::Aggregator::start_with(config).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_calibration_file_is_a_record_and_a_camera_shifted_5_cm_is_flagged_as_moved() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let truth: Vec<Isometry3<f64>> = boothcap_sim::booth(3)
        .cameras
        .iter()
        .map(|c| c.booth_from_camera)
        .collect();
    let mut poses: Vec<(String, Isometry3<f64>)> = truth
        .iter()
        .enumerate()
        .map(|(i, p)| (format!("cam{i}"), *p))
        .collect();
    poses[1].1 = Translation3::new(0.05, 0.0, 0.0) * poses[1].1;
    let mut config = boothcap_aggregator::Config::new(dir.path().join("data"));
    config.calibration_file = Some(calibration_file(dir.path(), &poses));
    let agg = start_aggregator(config.clone()).await;
    let c = reqwest::Client::new();
    let (_, list) = get(&c, &agg.url("/api/calibrations")).await;
    assert_eq!(list.as_array().map(Vec::len), Some(1), "{list}");
    assert_eq!(list[0]["kind"], "file");
    assert_eq!(list[0]["active"], true);
    let stop = CancellationToken::new();
    let nodes: Vec<_> = (0..3)
        .map(|i| common::start_node(&format!("cam{i}"), &agg.ws(), i, 3, &stop))
        .collect();
    let (ok, answer) = wait_nodes_where(
        &c,
        &agg.url("/api/nodes"),
        1,
        Duration::from_secs(90),
        |n| n["name"] == "cam1" && n["moved"] == true,
    )
    .await;
    assert!(ok, "cam1 flagged as moved: {answer}");
    for n in answer.as_array().expect("array") {
        assert_eq!(n["calibrated"], true, "{n}");
        let residual = n["calibration_residual_m"].as_f64().expect("residual");
        if n["name"] == "cam1" {
            assert!((0.035..0.065).contains(&residual), "{n}");
        } else {
            assert_eq!(n["moved"], false, "{n}");
            assert!(residual < 0.01, "{n}");
        }
    }
    stop.cancel();
    for n in nodes {
        let _ = n.await;
    }
    agg.stop().await;
    // The same file at the next start is the same record, not a new one.
    let agg = start_aggregator(config).await;
    let (_, list) = get(&c, &agg.url("/api/calibrations")).await;
    assert_eq!(list.as_array().map(Vec::len), Some(1), "{list}");
    agg.stop().await;
}

/// A one-phase scenario file: a still ball at `position_m` seen by two cameras.
fn still_ball(dir: &std::path::Path, k: usize, position_m: Point3<f64>) -> std::path::PathBuf {
    let text = format!(
        "name = \"still\"\nseed = 1\nduration_s = 600.0\n\n[ring]\ncount = 2\nradius_m = 2.0\n\
         height_above_target_m = 0.6\ntarget_m = [0.0, 0.0, 1.2]\n\n[motion]\nkind = \"static\"\n\
         position_m = [{}, {}, {}]\n",
        position_m.x, position_m.y, position_m.z
    );
    let path = dir.join(format!("still{k}.toml"));
    std::fs::write(&path, text).expect("write");
    path
}

/// Reads `/ws/live` until no sample of `blue` has come for 1.5 s (the track has ended).
async fn wait_track_gone(agg: &common::Aggregator) {
    use futures_util::StreamExt;
    let mut ws = agg.live().await;
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut last_blue = Instant::now();
    while last_blue.elapsed() < Duration::from_millis(1500) {
        assert!(Instant::now() < deadline, "the blue track never ended");
        let Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(text)))) =
            tokio::time::timeout(Duration::from_millis(200), ws.next()).await
        else {
            continue;
        };
        let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        if v["type"] == "sample" && v["target"] == "blue" {
            last_blue = Instant::now();
        }
    }
}

/// Reads `/ws/live` until ten fused, not predicted samples of `blue` in a row (a third of a
/// second) lie within 5 mm of `p_booth`: the new nodes' track has settled there; returns the
/// last. (Two in a row within 1 cm let a robot point be taken from a track still settling, now
/// and then a centimetre off, and the robot frame 0.5° off.)
async fn wait_fused_at(agg: &common::Aggregator, p_booth: &Point3<f64>) -> Point3<f64> {
    use futures_util::StreamExt;
    let mut ws = agg.live().await;
    let mut near = 0;
    // What was seen, for the failure message: fused and predicted samples of `blue`, the
    // closest fused one and the last one.
    let (mut fused, mut predicted, mut closest_m) = (0usize, 0usize, f64::INFINITY);
    let mut last = Value::Null;
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let msg = match tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            Ok(Some(Ok(msg))) => msg,
            Ok(None | Some(Err(_))) => {
                // The server closed the live socket: open another rather than spin.
                ws = agg.live().await;
                continue;
            }
            Err(_) => continue,
        };
        let tokio_tungstenite::tungstenite::Message::Text(text) = msg else {
            continue;
        };
        let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        if v["type"] != "sample" || v["target"] != "blue" {
            continue;
        }
        if v["predicted"] != false {
            predicted += 1;
            continue;
        }
        fused += 1;
        let x = Point3::new(
            v["x_m"].as_f64().unwrap_or(f64::NAN),
            v["y_m"].as_f64().unwrap_or(f64::NAN),
            v["z_m"].as_f64().unwrap_or(f64::NAN),
        );
        closest_m = closest_m.min((x - p_booth).norm());
        last = v;
        near = if (x - p_booth).norm() < 0.005 {
            near + 1
        } else {
            0
        };
        if near >= 10 {
            return x;
        }
    }
    let nodes = reqwest::get(agg.url("/api/nodes"))
        .await
        .expect("nodes")
        .text()
        .await
        .unwrap_or_default();
    panic!(
        "the marker was never fused near {p_booth} for ten samples in a row: {fused} fused \
         samples (closest {:.1} mm, last {last}), {predicted} predicted; nodes: {nodes}",
        closest_m * 1e3
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_points_recover_a_known_transform_and_path_csv_is_in_the_robot_frame() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().expect("tempdir");
    // A plain aggregator: the simulated nodes' pose hints place them in the booth frame.
    let agg = common::Aggregator::start(&dir.path().join("data"), None).await;
    let c = reqwest::Client::new();
    let robot_from_booth = Isometry3::from_parts(
        Translation3::new(1.2, -0.4, 0.3),
        UnitQuaternion::from_euler_angles(0.02, -0.03, 1.9),
    );
    let booth_points = [
        Point3::new(0.0, 0.0, 1.2),
        Point3::new(0.3, 0.0, 1.1),
        Point3::new(0.0, 0.25, 1.35),
        Point3::new(-0.2, -0.2, 1.25),
    ];
    let points_url = agg.url("/api/calibrations/robot/points");
    let mut running: Option<(CancellationToken, Vec<_>)> = None;
    for (k, p) in booth_points.iter().enumerate() {
        if let Some((stop, nodes)) = running.take() {
            stop.cancel();
            for n in nodes {
                let _ = n.await;
            }
            // The ball jumps to the next point with new nodes: let the old track end first, as
            // it would while a robot carries the ball there. A track alive at the old point when
            // the new nodes' observations arrive 0.2–0.4 m away was seen (once in CI, once
            // locally) not to settle for a minute: one camera's views only, 5.8 m/s on a still
            // ball. The suspect is the fuser's restart after three rejections, which keeps the
            // old velocity (`Imm::with_velocity`); open in the fusion code, not hidden here.
            wait_track_gone(&agg).await;
        }
        let file = still_ball(dir.path(), k, *p);
        let stop = CancellationToken::new();
        let nodes: Vec<_> = (0..2)
            .map(|i| {
                let mut o = boothcap_node::NodeOptions::new(
                    &format!("cam{i}"),
                    &agg.ws(),
                    &format!("sim-file:{}:{i}", file.display()),
                );
                o.sim_cameras = 2;
                tokio::spawn(boothcap_node::run(o, stop.clone()))
            })
            .collect();
        wait_fused_at(&agg, p).await;
        let robot_m = robot_from_booth * p;
        let body = json!({"robot_m": [robot_m.x, robot_m.y, robot_m.z], "marker": "blue"});
        let (status, v) = post(&c, &points_url, Some(&body.to_string())).await;
        assert_eq!(status, 201, "{v}");
        let points = v["points"].as_array().expect("points");
        assert_eq!(points.len(), k + 1, "{v}");
        let booth: [f64; 3] =
            serde_json::from_value(points[k]["booth_m"].clone()).expect("booth_m");
        assert!((Point3::from(booth) - p).norm() < 0.01, "{v}");
        if k == 1 {
            // Two points are not enough.
            let (status, v) = post(&c, &agg.url("/api/calibrations/robot/solve"), None).await;
            assert_eq!(status, 422, "{v}");
            assert!(
                v["error"]
                    .as_str()
                    .unwrap_or_default()
                    .contains("at least 3"),
                "{v}"
            );
        }
        running = Some((stop, nodes));
    }
    let (_, listed) = get(&c, &points_url).await;
    assert_eq!(listed["points"].as_array().map(Vec::len), Some(4));
    let (status, record) = post(&c, &agg.url("/api/calibrations/robot/solve"), None).await;
    assert_eq!(status, 200, "{record}");
    assert_eq!(record["kind"], "robot");
    assert_eq!(record["active"], true);
    assert_eq!(
        record["residuals_m"].as_array().map(Vec::len),
        Some(4),
        "a residual per point: {record}"
    );
    let est = pose(&record["robot_from_booth"]);
    let err = est.inverse() * robot_from_booth;
    let rms = record["robot_rms_m"].as_f64().expect("rms");
    println!(
        "robot frame from 4 points: {:.3}°, {:.2} mm, rms {:.2} mm",
        err.rotation.angle().to_degrees(),
        err.translation.vector.norm() * 1e3,
        rms * 1e3
    );
    assert!(err.rotation.angle().to_degrees() < 0.5, "{record}");
    assert!(err.translation.vector.norm() < 0.005, "{record}");
    assert!(rms < 0.003, "{record}");

    // A session recorded now has its path in the robot frame: the ball sits at robot_from_booth
    // times its booth position.
    let (status, session) = post(&c, &agg.url("/api/sessions"), Some(r#"{"name": "robot"}"#)).await;
    assert_eq!(status, 201, "{session}");
    assert_eq!(session["calibration_id"], record["id"]);
    let sid = session["id"].as_i64().expect("id");
    wait_fused_at(&agg, &booth_points[3]).await;
    // A cloud keyframe of each camera is stored (nodes send clouds at 1 Hz).
    common::wait_keyframes(&agg, sid, 2, Duration::from_secs(30)).await;
    let (status, _) = post(&c, &agg.url(&format!("/api/sessions/{sid}/stop")), None).await;
    assert_eq!(status, 200);
    let csv = c
        .get(agg.url(&format!("/api/sessions/{sid}/path.csv")))
        .send()
        .await
        .expect("csv")
        .text()
        .await
        .expect("text");
    let (header, rows) = common::parse_csv(&csv);
    assert_eq!(header.join(","), common::PATH_HEADER);
    assert!(!rows.is_empty(), "{csv}");
    let want = robot_from_booth * booth_points[3];
    for row in &rows {
        let x: Vec<f64> = row[2..5]
            .iter()
            .map(|v| v.parse().expect("number"))
            .collect();
        // Within 1 cm: a path left in the booth frame would be metres off. (The last smoothed
        // sample used to be extrapolated past the last grid time, now and then 1.1 cm off this
        // still ball; since it is smoothed, twelve runs gave at most 2.6 mm, the robot frame's
        // own error included.)
        assert!(
            (Point3::new(x[0], x[1], x[2]) - want).norm() < 0.01,
            "{row:?} vs {want}"
        );
    }
    // Its clouds too: the PLY's points are robot_from_booth (the record's) applied to the
    // booth-frame points of the same keyframes (read from the SQLite file beside the server).
    let ply = c
        .get(agg.url(&format!("/api/sessions/{sid}/export?format=ply")))
        .send()
        .await
        .expect("ply")
        .bytes()
        .await
        .expect("body");
    assert!(
        String::from_utf8_lossy(&ply[..400]).contains("comment robot frame, metres; "),
        "{}",
        String::from_utf8_lossy(&ply[..400])
    );
    let robot_cloud = boothcap_formats::pointcloud_read::read_ply(&ply).expect("PLY");
    assert_eq!(robot_cloud.dropped_non_finite, 0);
    let robot_colours = robot_cloud.colors.as_ref().expect("the PLY has colours");
    let robot_points = &robot_cloud.points_m;
    let storage = boothcap_aggregator::Storage::open(&dir.path().join("data"))
        .await
        .expect("storage");
    let stored = storage.session(sid).await.expect("session").expect("some");
    let keyframes = storage.keyframes(sid).await.expect("keyframes");
    let options =
        boothcap_aggregator::export::ExportOptions::parse([("format", "ply")]).expect("options");
    let (booth_points_cloud, comments) =
        boothcap_aggregator::export::cloud_points(&stored, &keyframes, None, &options)
            .expect("booth-frame points");
    assert!(comments[1].starts_with("booth frame"), "{comments:?}");
    assert_eq!(robot_points.len(), booth_points_cloud.len());
    assert!(robot_points.len() > 1000, "{} points", robot_points.len());
    let mut worst = 0.0f64;
    assert_eq!(robot_colours.len(), robot_points.len());
    for ((r, rgb), b) in robot_points
        .iter()
        .zip(robot_colours)
        .zip(&booth_points_cloud)
    {
        let [x, y, z] = b.position_m.map(f64::from);
        let want = est * Point3::new(x, y, z);
        worst = worst.max((r - want).norm());
        assert_eq!(*rgb, b.rgb);
    }
    // f32 positions a few metres from the origin: a few micrometres of rounding.
    assert!(
        worst < 1e-5,
        "worst point {worst} m from robot_from_booth * booth"
    );
    println!(
        "{} cloud points in the robot frame, worst {worst:.2e} m",
        robot_points.len()
    );
    drop(storage);

    // A fifth point typed 3 cm off (the ball is still at the fourth): the fit's RMS is over
    // 5 mm, so the solve is refused with each point's residual, unless forced.
    let off = robot_from_booth * booth_points[3] + Vector3::new(0.03, 0.0, 0.0);
    let body = json!({"robot_mm": [off.x * 1e3, off.y * 1e3, off.z * 1e3], "marker": "blue"});
    let (status, v) = post(&c, &points_url, Some(&body.to_string())).await;
    assert_eq!(status, 201, "{v}");
    let (status, refused) = post(&c, &agg.url("/api/calibrations/robot/solve"), None).await;
    assert_eq!(status, 422, "{refused}");
    assert!(refused["rms_m"].as_f64() > Some(0.005), "{refused}");
    let residuals = refused["residuals_m"].as_array().expect("residuals");
    assert_eq!(residuals.len(), 5, "{refused}");
    let worst = residuals
        .iter()
        .filter_map(Value::as_f64)
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i);
    assert_eq!(worst, Some(4), "the mistyped point is the worst: {refused}");
    assert!(
        refused["error"]
            .as_str()
            .unwrap_or_default()
            .contains("force=true"),
        "{refused}"
    );
    let forced_url = agg.url("/api/calibrations/robot/solve?force=true");
    let (status, forced) = post(&c, &forced_url, None).await;
    assert_eq!(status, 200, "{forced}");
    assert_eq!(forced["residuals_m"].as_array().map(Vec::len), Some(5));
    assert!(forced["robot_rms_m"].as_f64() > Some(0.005), "{forced}");

    let r = c.delete(&points_url).send().await.expect("delete");
    assert_eq!(r.status().as_u16(), 200);
    let (_, listed) = get(&c, &points_url).await;
    assert_eq!(listed, json!({"points": []}));
    if let Some((stop, nodes)) = running.take() {
        stop.cancel();
        for n in nodes {
            let _ = n.await;
        }
    }
    agg.stop().await;
}

/// Share of `blue`'s rows in a session's `path.csv` that fuse `camera` with a residual under
/// 5 mm, and the number of `blue` rows.
async fn agreeing_share(agg: &common::Aggregator, id: i64, camera: &str) -> (f64, usize) {
    let csv = reqwest::get(agg.url(&format!("/api/sessions/{id}/path.csv")))
        .await
        .expect("csv")
        .text()
        .await
        .expect("text");
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r.len() >= 13 && r[1] == "blue")
        .collect();
    let agreeing = rows
        .iter()
        .filter(|r| r[10].split(';').any(|v| v == camera))
        .filter(|r| r[11].parse::<f64>().is_ok_and(|res| res < 0.005))
        .count();
    (agreeing as f64 / rows.len().max(1) as f64, rows.len())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_session_is_fused_again_with_a_better_calibration() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let good: Vec<(String, Isometry3<f64>)> = boothcap_sim::booth(3)
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (format!("cam{i}"), c.booth_from_camera))
        .collect();
    let mut bad = good.clone();
    bad[1].1 = Translation3::new(0.0, 0.0, 0.03) * bad[1].1;
    // Recorded with camera 1 placed 3 cm too high.
    let mut config = boothcap_aggregator::Config::new(dir.path().join("data"));
    config.calibration_file = Some(calibration_file(dir.path(), &bad));
    let agg = start_aggregator(config.clone()).await;
    let c = reqwest::Client::new();
    let (_, list) = get(&c, &agg.url("/api/calibrations")).await;
    let bad_id = list[0]["id"].as_i64().expect("id");
    let stop = CancellationToken::new();
    let nodes: Vec<_> = (0..3)
        .map(|i| common::start_node(&format!("cam{i}"), &agg.ws(), i, 3, &stop))
        .collect();
    let (ok, answer) = wait_nodes_where(
        &c,
        &agg.url("/api/nodes"),
        3,
        Duration::from_secs(90),
        |n| n["fps"].as_f64().is_some_and(|f| f > 10.0),
    )
    .await;
    assert!(ok, "nodes stream: {answer}");
    let (status, session) = post(
        &c,
        &agg.url("/api/sessions"),
        Some(r#"{"name": "re-fuse"}"#),
    )
    .await;
    assert_eq!(status, 201, "{session}");
    let id = session["id"].as_i64().expect("id");
    assert_eq!(
        session["calibration_id"].as_i64(),
        Some(bad_id),
        "{session}"
    );
    // About four seconds of path at 30 Hz.
    common::wait_session_samples(&agg, id, 120, Duration::from_secs(60)).await;
    let (status, _) = post(&c, &agg.url(&format!("/api/sessions/{id}/stop")), None).await;
    assert_eq!(status, 200);
    stop.cancel();
    for n in nodes {
        let _ = n.await;
    }
    let (before, rows_before) = agreeing_share(&agg, id, "cam1").await;
    agg.stop().await;

    // A better calibration arrives (here the true poses, from another file): a new record.
    let good_dir = dir.path().join("good");
    std::fs::create_dir_all(&good_dir).expect("dir");
    config.calibration_file = Some(calibration_file(&good_dir, &good));
    let agg = start_aggregator(config).await;
    let (_, list) = get(&c, &agg.url("/api/calibrations")).await;
    assert_eq!(list.as_array().map(Vec::len), Some(2), "{list}");
    let good_id = list[0]["id"].as_i64().expect("id");
    assert_ne!(good_id, bad_id);
    let refuse = agg.url(&format!("/api/sessions/{id}/refuse"));
    for (body, status, says) in [
        (r#"{"calibration": 1}"#, 400, "unknown field"),
        (r#"{"calibration_id": "one"}"#, 400, "calibration_id"),
        ("not json", 400, "body"),
        (
            r#"{"calibration_id": 999999}"#,
            404,
            "calibration_id: no calibration 999999",
        ),
    ] {
        let (got, answer) = post(&c, &refuse, Some(body)).await;
        assert_eq!(got, status, "{body}: {answer}");
        let error = answer["error"].as_str().unwrap_or_default();
        assert!(error.contains(says), "{body}: {answer}");
    }
    // A refused request changed nothing.
    let (_, kept) = get(&c, &agg.url(&format!("/api/sessions/{id}"))).await;
    assert_eq!(kept["calibration_id"].as_i64(), Some(bad_id), "{kept}");

    let (status, answer) = post(
        &c,
        &refuse,
        Some(&json!({"calibration_id": good_id}).to_string()),
    )
    .await;
    assert_eq!(status, 200, "{answer}");
    assert_eq!(answer["calibration_id"].as_i64(), Some(good_id), "{answer}");
    assert!(
        answer["samples"].as_u64().is_some_and(|n| n > 30),
        "{answer}"
    );
    let (_, session) = get(&c, &agg.url(&format!("/api/sessions/{id}"))).await;
    assert_eq!(
        session["calibration_id"].as_i64(),
        Some(good_id),
        "{session}"
    );
    let (after, rows_after) = agreeing_share(&agg, id, "cam1").await;
    println!(
        "rows fusing cam1 within 5 mm: {:.0} % of {rows_before} with the shifted pose, \
         {:.0} % of {rows_after} with the true poses",
        before * 100.0,
        after * 100.0
    );
    assert!(before < 0.2, "the shifted camera disagrees: {before}");
    assert!(
        after > 0.8,
        "re-fused with the true poses it agrees: {after}"
    );
    agg.stop().await;
}
