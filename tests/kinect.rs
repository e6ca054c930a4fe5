//! The `kinect` source end to end without a Kinect: a simulated Kinect v1 (IR depth camera and
//! colour camera apart, as the hardware is) is written as a fakenect recording (libfreenect's own
//! playback library, shipped in Debian's `libfreenect-dev`), and the built `boothcap node
//! --source kinect:0:raw`, loaded against fakenect instead of the USB driver, streams it through
//! the real libfreenect_sync wrapper to a real aggregator. The fused ball must sit where the
//! simulator put it. Only built with `--features kinect` (`.ci/run` runs it).
#![cfg(feature = "kinect")]

mod common;

use std::io::Write;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use boothcap_geometry::math::Point3;
use boothcap_node::kinect::{
    kinect_v1_color_from_depth, kinect_v1_ir_intrinsics, kinect_v1_rgb_intrinsics,
    m_to_raw_disparity,
};
use boothcap_sim::{Renderer, SimColourCamera};
use futures_util::StreamExt;

const FAKENECT_DIR: &str = "/usr/lib/x86_64-linux-gnu/fakenect";

struct Node(Child);

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Writes a still ball as fakenect's recording layout: `INDEX.txt` naming one `d-TIME-TS.pgm`
/// (11-bit disparity, native-endian u16 after a one-line header) and one `r-TIME-TS.ppm` (RGB)
/// per frame, `frames` frames at 30 Hz. Debian's fakenect (0.5.3) does not loop, so the
/// recording is long; its frames are `distinct` renderings named again by symbolic links.
/// Returns the ball's centre in the depth camera's frame and the marker's spec.
fn write_recording(dir: &Path, frames: usize, distinct: usize) -> (Point3<f64>, String) {
    let set = boothcap_sim::builtin("static", 1).expect("static scenario");
    let mut scenario = set
        .into_iter()
        .find(|s| s.phase.label == "1.0 m")
        .expect("the 1.0 m phase");
    let camera = &mut scenario.cameras[0];
    camera.intrinsics = kinect_v1_ir_intrinsics();
    camera.colour = Some(SimColourCamera {
        intrinsics: kinect_v1_rgb_intrinsics(),
        colour_from_depth: kinect_v1_color_from_depth(),
    });
    let booth_from_depth = camera.booth_from_camera;
    let marker = scenario.markers[0].spec.to_string();
    let mut renderer = Renderer::new(&scenario, 0).expect("renderer");
    for k in 0..distinct {
        let (colour, depth) = renderer.render(k as i64 * 33_333_333);
        assert_eq!((depth.width, colour.width), (640, 640));
        let mut d = b"P5 640 480 65535\n".to_vec();
        for &v in &depth.data {
            let raw = if v == 0 {
                2047
            } else {
                m_to_raw_disparity(f64::from(v) * f64::from(depth.metres_per_unit))
            };
            d.extend_from_slice(&raw.to_ne_bytes());
        }
        std::fs::write(dir.join(format!("depth{k}")), d).expect("depth file");
        let mut r = b"P6 640 480 255\n".to_vec();
        r.extend_from_slice(&colour.data);
        std::fs::write(dir.join(format!("colour{k}")), r).expect("colour file");
    }
    let mut index = std::fs::File::create(dir.join("INDEX.txt")).expect("index");
    for k in 0..frames {
        let t_s = 1.0 + k as f64 / 30.0;
        let ts = (k as u32) * 2_000_000;
        for (kind, file, ext) in [('d', "depth", "pgm"), ('r', "colour", "ppm")] {
            let name = format!("{kind}-{t_s:.6}-{ts}.{ext}");
            std::os::unix::fs::symlink(format!("{file}{}", k % distinct), dir.join(&name))
                .expect("link");
            writeln!(index, "{name}").expect("index line");
        }
    }
    let ball_booth = scenario.marker_positions_at(0)[0].1;
    (booth_from_depth.inverse() * ball_booth, marker)
}

#[tokio::test]
async fn fakenect_recording_streams_through_the_kinect_source() {
    if !Path::new(FAKENECT_DIR).join("libfreenect.so.0.5").exists() {
        panic!("{FAKENECT_DIR} is missing: install libfreenect-dev (the .ci/run does)");
    }
    let data = tempfile::tempdir().expect("tempdir");
    let recording = data.path().join("fakenect");
    std::fs::create_dir(&recording).expect("mkdir");
    let (ball_in_depth_m, marker) = write_recording(&recording, 1800, 8);

    // The node's pose is the identity, so fused samples are in its depth camera's frame.
    let calibration = common::write_calibration(
        &data.path().join("poses.json"),
        &[(
            "kinect".to_owned(),
            boothcap_geometry::math::Isometry3::identity(),
        )],
    );
    let mut config = boothcap_aggregator::Config::new(data.path().join("db"));
    config.calibration_file = Some(calibration);
    let agg = common::Aggregator::start_with(config).await;
    let addr = agg.addr;
    let mut live = agg.live().await;
    let _node = Node(
        Command::new(env!("CARGO_BIN_EXE_boothcap"))
            .args(["node", "--name", "kinect", "--aggregator"])
            .arg(format!("ws://{addr}"))
            .args(["--source", "kinect:0:raw", "--marker", &marker])
            .env("LD_LIBRARY_PATH", FAKENECT_DIR)
            .env("FAKENECT_PATH", &recording)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the node"),
    );

    // Twenty fused samples of the ball (the recording loops).
    let samples = tokio::time::timeout(Duration::from_secs(60), async {
        let mut samples = Vec::new();
        while let Some(msg) = live.next().await {
            if let tokio_tungstenite::tungstenite::Message::Text(text) = msg.expect("live") {
                let v: serde_json::Value = serde_json::from_str(&text).expect("json");
                if v["type"] == "sample" && v["predicted"] == false {
                    let p = ["x_m", "y_m", "z_m"].map(|k| v[k].as_f64().expect("coordinate"));
                    samples.push(Point3::new(p[0], p[1], p[2]));
                    if samples.len() == 20 {
                        return samples;
                    }
                }
            }
        }
        panic!("/ws/live closed before the samples came");
    })
    .await
    .expect("fused samples from the fakenect-fed node within 60 s");

    let nodes: serde_json::Value = reqwest::get(format!("http://{addr}/api/nodes"))
        .await
        .expect("nodes")
        .json()
        .await
        .expect("json");
    let node = &nodes.as_array().expect("array")[0];
    println!("node: {node}");
    assert_eq!(node["camera"]["model"], "kinect-v1-raw");
    assert_eq!(node["camera"]["depth_registered"], false);

    let errors: Vec<f64> = samples
        .iter()
        .map(|p| (p - ball_in_depth_m).norm())
        .collect();
    let worst = errors.iter().copied().fold(0.0, f64::max);
    println!(
        "ball at {ball_in_depth_m:?} (depth frame); worst of {} fused samples {:.2} mm off",
        samples.len(),
        worst * 1000.0
    );
    // The 11-bit disparity quantises depth in steps of about 3 mm at 1 m; the ball's centre is
    // found from hundreds of pixels, so it lands well inside a centimetre.
    assert!(worst < 0.01, "fused ball {worst} m from the truth");

    agg.stop().await;
}

#[test]
fn a_kinect_whose_stream_ends_is_reported() {
    // Debian's fakenect stops at the end of its recording (it does not loop), as an unplugged
    // Kinect stops: libfreenect's event loop fails, and the node must say so, not crash or hang.
    use std::io::BufRead;
    let data = tempfile::tempdir().expect("tempdir");
    let recording = data.path().join("fakenect");
    std::fs::create_dir(&recording).expect("mkdir");
    let (_, marker) = write_recording(&recording, 20, 4);
    let mut node = Node(
        Command::new(env!("CARGO_BIN_EXE_boothcap"))
            // No aggregator listens there; the node retries while its source runs dry.
            .args([
                "node",
                "--name",
                "kinect",
                "--aggregator",
                "ws://127.0.0.1:9",
            ])
            .args(["--source", "kinect:0:raw", "--marker", &marker])
            .env("LD_LIBRARY_PATH", FAKENECT_DIR)
            .env("FAKENECT_PATH", &recording)
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start the node"),
    );
    let stderr = node.0.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let mut seen = Vec::new();
    let reported = loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) if line.contains("source failed") => break line,
            Ok(line) => seen.push(line),
            Err(e) => panic!(
                "no end of stream reported within 60 s ({e}; node {:?}); it said:\n{}",
                node.0.try_wait(),
                seen.join("\n")
            ),
        }
    };
    println!("{reported}");
    assert!(
        reported.contains("kinect 0: libfreenect's event loop failed"),
        "{reported}"
    );
    // The node is still running (retrying its uplink with what it captured), not crashed: half
    // a second in which it could have died (time passing on purpose).
    std::thread::sleep(Duration::from_millis(500));
    assert!(node.0.try_wait().expect("wait").is_none(), "the node died");
}
