//! End to end: a session recorded from two simulated nodes, with spray events posted, exported
//! as MCAP and C3D over HTTP and by the CLI, and read by the tools people use: python3's `mcap`
//! with `mcap-ros2-support` decodes every message (the poses are the CSV export's, the events
//! the session's, the clouds the PLY export's points), `ezc3d` reads the C3D (markers, rate,
//! frames, positions in mm, the trigger channel, the events); boothcap's `read_c3d` reads its
//! own C3D and one that ezc3d wrote. A missing reader fails the test (`python_required`): none
//! of these checks can be skipped.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use boothcap_formats::c3d::read_c3d;
use boothcap_formats::pointcloud_read::read_point_cloud;
use common::{
    Aggregator, TwoSimNodes, parse_csv, python_required, start_recording, stop_recording,
    wait_session_samples,
};

async fn bytes(url: &str) -> (u16, String, Vec<u8>) {
    let r = reqwest::get(url).await.expect("GET");
    let status = r.status().as_u16();
    let disposition = r
        .headers()
        .get("content-disposition")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    (status, disposition, r.bytes().await.expect("body").to_vec())
}

/// The CSV rows per target: (t_s, [x, y, z] m), in time order.
fn csv_by_target(csv: &str) -> BTreeMap<String, Vec<(f64, [f64; 3])>> {
    let (_, rows) = parse_csv(csv);
    let mut out: BTreeMap<String, Vec<(f64, [f64; 3])>> = BTreeMap::new();
    let num = |c: &str| c.parse::<f64>().expect("number");
    for r in rows {
        out.entry(r[1].clone())
            .or_default()
            .push((num(&r[0]), [num(&r[2]), num(&r[3]), num(&r[4])]));
    }
    out
}

const MCAP_SCRIPT: &str = r#"
import sys, json
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
out = {"topics": {}, "poses": {}, "events": [], "clouds": 0, "cloud_points": 0,
       "cloud_fields": [], "tf_static": [], "frames": [], "profile": ""}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    out["profile"] = reader.get_header().profile
    for schema, channel, message, msg in reader.iter_decoded_messages():
        assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
        out["topics"][channel.topic] = out["topics"].get(channel.topic, 0) + 1
        if schema.name == "geometry_msgs/msg/PoseStamped":
            st = msg.header.stamp
            p, q = msg.pose.position, msg.pose.orientation
            assert st.sec * 10**9 + st.nanosec == message.log_time == message.publish_time
            out["frames"].append(msg.header.frame_id)
            out["poses"].setdefault(channel.topic, []).append(
                [message.log_time, p.x, p.y, p.z, q.w, q.x, q.y, q.z])
        elif schema.name == "std_msgs/msg/String":
            out["events"].append([message.log_time, msg.data])
        elif schema.name == "sensor_msgs/msg/PointCloud2":
            n = msg.width * msg.height
            assert n * msg.point_step == len(msg.data) == msg.row_step * msg.height
            out["clouds"] += 1
            out["cloud_points"] += n
            out["cloud_fields"] = [f.name for f in msg.fields]
            out["frames"].append(msg.header.frame_id)
        elif channel.topic == "/tf_static":
            out["tf_static"] = sorted(t.child_frame_id for t in msg.transforms)
            out["frames"] += [t.header.frame_id for t in msg.transforms]
        else:
            raise SystemExit("unexpected " + schema.name + " on " + channel.topic)
out["frames"] = sorted(set(out["frames"]))
print(json.dumps(out))
"#;

const EZC3D_READ: &str = r#"
import sys, json, ezc3d, numpy
c = ezc3d.c3d(sys.argv[1])
p = c["parameters"]
points = c["data"]["points"]
def clean(v):
    if isinstance(v, list):
        return [clean(x) for x in v]
    return None if v != v else v
ev = p["EVENT"]
print(json.dumps({
    "labels": list(p["POINT"]["LABELS"]["value"]),
    "units": p["POINT"]["UNITS"]["value"][0],
    "rate": float(p["POINT"]["RATE"]["value"][0]),
    "header_rate": float(c["header"]["points"]["frame_rate"]),
    "frames": int(points.shape[2]),
    "xyz": clean(points[:3].transpose(2, 1, 0).tolist()),
    "residuals": clean(c["data"]["meta_points"]["residuals"][0].T.tolist()),
    "analog_labels": list(p["ANALOG"]["LABELS"]["value"]),
    "analog": c["data"]["analogs"][0].tolist(),
    "event_labels": list(ev["LABELS"]["value"]) if int(ev["USED"]["value"][0]) else [],
    "event_contexts": list(ev["CONTEXTS"]["value"]) if int(ev["USED"]["value"][0]) else [],
    "event_times": numpy.asarray(ev["TIMES"]["value"]).T.tolist() if int(ev["USED"]["value"][0]) else [],
    "frame": p["BOOTHCAP"]["FRAME"]["value"][0],
}))
"#;

const EZC3D_WRITE: &str = r#"
import sys, ezc3d, numpy
c = ezc3d.c3d()
c["parameters"]["POINT"]["RATE"]["value"] = [120.0]
c["parameters"]["POINT"]["LABELS"]["value"] = ("HEEL", "TOE")
points = numpy.zeros((3, 2, 5))
points[0, 0, :] = numpy.arange(5) * 10.0
points[1, 0, :] = -3.5
points[2, 1, :] = numpy.arange(5) + 0.25
points[:, 1, 2] = numpy.nan
c["data"]["points"] = points
c["parameters"]["ANALOG"]["RATE"]["value"] = [240.0]
c["parameters"]["ANALOG"]["LABELS"]["value"] = ("EMG",)
c["data"]["analogs"] = numpy.arange(10, dtype=float).reshape((1, 1, 10)) * 0.5
c.write(sys.argv[1])
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_exports_as_mcap_and_c3d_that_ros_and_ezc3d_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data_dir = dir.path().join("data");
    let agg = Aggregator::start(&data_dir, None).await;
    let nodes = TwoSimNodes::start(&agg).await;
    let client = reqwest::Client::new();
    let id = start_recording(&agg, "interop").await;
    let post_event = |kind: &'static str| {
        let client = client.clone();
        let url = agg.url(&format!("/api/sessions/{id}/events"));
        async move {
            let r = client
                .post(url)
                .json(&serde_json::json!({ "kind": kind }))
                .send()
                .await
                .expect("POST event");
            assert_eq!(r.status().as_u16(), 201, "{kind}");
        }
    };
    // About three seconds of path at 30 Hz, sprayed in the middle second.
    wait_session_samples(&agg, id, 30, Duration::from_secs(60)).await;
    post_event("spray_on").await;
    wait_session_samples(&agg, id, 60, Duration::from_secs(60)).await;
    post_event("spray_off").await;
    wait_session_samples(&agg, id, 90, Duration::from_secs(60)).await;
    stop_recording(&agg, id).await;
    nodes.stop().await;
    let export = |q: &str| agg.url(&format!("/api/sessions/{id}/export?{q}"));

    let (status, _, csv) = bytes(&export("format=csv")).await;
    assert_eq!(status, 200);
    let csv = String::from_utf8(csv).expect("UTF-8");
    let by_target = csv_by_target(&csv);
    let rows: usize = by_target.values().map(Vec::len).sum();
    assert!(rows >= 90, "{rows} rows");
    let (_, _, doc) = bytes(&export("format=json")).await;
    let doc: serde_json::Value = serde_json::from_slice(&doc).expect("JSON");
    let start_ns = doc["session"]["started_at_ns"].as_i64().expect("start");
    let events: Vec<(i64, String)> = doc["events"]
        .as_array()
        .expect("events")
        .iter()
        .map(|e| {
            (
                e["t_ns"].as_i64().expect("t_ns"),
                e["kind"].as_str().expect("kind").to_owned(),
            )
        })
        .collect();
    let kinds: Vec<&str> = events.iter().map(|(_, k)| k.as_str()).collect();
    assert!(
        kinds.contains(&"spray_on") && kinds.contains(&"spray_off"),
        "{kinds:?}"
    );
    let first_ns = doc["samples"]
        .as_array()
        .expect("samples")
        .iter()
        .map(|s| s["t_ns"].as_i64().expect("t_ns"))
        .min()
        .expect("a sample");

    // MCAP: a binary attachment; every message decodes in python3's ROS 2 reader.
    let (status, disposition, mcap) = bytes(&export("format=mcap")).await;
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&mcap));
    assert!(
        disposition.ends_with(&format!("session-{id}.mcap\"")),
        "{disposition}"
    );
    assert!(mcap.starts_with(b"\x89MCAP0\r\n"));
    let mcap_path = dir.path().join("session.mcap");
    std::fs::write(&mcap_path, &mcap).expect("write");
    let (_, _, ply) = bytes(&export("format=ply")).await;
    let ply_points = read_point_cloud(&ply).expect("PLY").points_m.len();
    {
        let out = python_required("mcap, mcap_ros2", MCAP_SCRIPT, &[&mcap_path]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("JSON from python");
        assert_eq!(v["profile"], "ros2");
        assert_eq!(v["frames"], serde_json::json!(["booth"]), "{}", v["frames"]);
        let poses = v["poses"].as_object().expect("poses");
        assert_eq!(poses.len(), by_target.len(), "a topic per target");
        for (target, rows) in &by_target {
            let topic = format!("/boothcap/{target}/pose");
            let got = poses[&topic].as_array().expect("poses of the target");
            assert_eq!(got.len(), rows.len(), "{topic}");
            for (p, (t_s, xyz)) in got.iter().zip(rows) {
                let t_ns = p[0].as_i64().expect("log_time");
                assert!(
                    ((t_ns - start_ns) as f64 * 1e-9 - t_s).abs() < 1e-6,
                    "{topic}: {t_ns} vs {t_s}"
                );
                for k in 0..3 {
                    let got = p[k + 1].as_f64().expect("position");
                    assert!((got - xyz[k]).abs() < 1e-6, "{topic}: {got} vs {}", xyz[k]);
                }
            }
        }
        let got_events: Vec<(i64, String)> = v["events"]
            .as_array()
            .expect("events")
            .iter()
            .map(|e| {
                (
                    e[0].as_i64().expect("t"),
                    e[1].as_str().expect("kind").into(),
                )
            })
            .collect();
        assert_eq!(got_events, events);
        assert_eq!(
            v["tf_static"],
            serde_json::json!(["camera_cam1", "camera_cam2"]),
            "the calibrated cameras"
        );
        assert_eq!(v["cloud_fields"], serde_json::json!(["x", "y", "z", "rgb"]));
        assert!(v["clouds"].as_u64() >= Some(2), "{}", v["clouds"]);
        assert_eq!(
            v["cloud_points"].as_u64(),
            Some(ply_points as u64),
            "the PLY export's points"
        );
        println!("MCAP topics: {}", v["topics"]);
    }
    let (status, _, no_clouds) = bytes(&export("format=mcap&clouds=false")).await;
    assert_eq!(status, 200);
    assert!(no_clouds.len() + ply_points * 12 < mcap.len());

    // C3D: ezc3d reads the markers, the rate, the frames, the trigger and the events.
    let (status, disposition, c3d) = bytes(&export("format=c3d")).await;
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&c3d));
    assert!(
        disposition.ends_with(&format!("session-{id}.c3d\"")),
        "{disposition}"
    );
    let c3d_path = dir.path().join("session.c3d");
    std::fs::write(&c3d_path, &c3d).expect("write");
    let labels: Vec<&String> = by_target.keys().collect();
    let last_ns = start_ns
        + (by_target
            .values()
            .flat_map(|r| r.iter().map(|(t, _)| *t))
            .fold(0.0, f64::max)
            * 1e9)
            .round() as i64;
    let rate = 30.0;
    let frames = ((last_ns - first_ns) as f64 * 1e-9 * rate).round() as usize + 1;
    let spraying = |t_ns: i64| {
        events
            .iter()
            .filter(|(t, _)| *t <= t_ns)
            .fold(false, |on, (_, k)| match k.as_str() {
                "spray_on" => true,
                "spray_off" => false,
                _ => on,
            })
    };
    {
        let out = python_required("ezc3d, numpy", EZC3D_READ, &[&c3d_path]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("JSON from python");
        let got_labels: Vec<&str> = v["labels"]
            .as_array()
            .expect("labels")
            .iter()
            .map(|l| l.as_str().expect("label"))
            .collect();
        let mut sorted = got_labels.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, labels, "a marker per target");
        assert_eq!(v["units"], "mm");
        assert_eq!(v["rate"].as_f64(), Some(rate));
        assert_eq!(v["header_rate"].as_f64(), Some(rate));
        assert_eq!(v["frames"].as_u64(), Some(frames as u64));
        assert_eq!(v["frame"], "booth");
        let xyz = v["xyz"].as_array().expect("frames");
        let residuals = v["residuals"].as_array().expect("residuals");
        for (m, label) in got_labels.iter().enumerate() {
            let rows = &by_target[*label];
            let mut seen = vec![false; frames];
            for (t_s, p) in rows {
                let t_ns = start_ns + (t_s * 1e9).round() as i64;
                let f = ((t_ns - first_ns) as f64 * 1e-9 * rate).round() as usize;
                assert!(!seen[f], "{label}: two samples in frame {f}");
                seen[f] = true;
                for k in 0..3 {
                    let got = xyz[f][m][k].as_f64().expect("a valid point");
                    assert!(
                        (got - p[k] * 1e3).abs() < 1e-3,
                        "{label} frame {f}: {got} mm vs {} m",
                        p[k]
                    );
                }
                assert!(residuals[f][m].as_f64() >= Some(0.0), "valid");
            }
            for (f, s) in seen.iter().enumerate() {
                if !s {
                    assert!(residuals[f][m].as_f64() < Some(0.0), "{label} {f}: invalid");
                }
            }
        }
        assert_eq!(v["analog_labels"], serde_json::json!(["trigger"]));
        let analog = v["analog"][0].as_array().expect("trigger samples");
        assert_eq!(analog.len(), frames);
        for (f, a) in analog.iter().enumerate() {
            let t_ns = first_ns + (f as f64 * 1e9 / rate).round() as i64;
            let want = if spraying(t_ns) { 1.0 } else { 0.0 };
            assert_eq!(a.as_f64(), Some(want), "trigger at frame {f}");
        }
        let got_events: Vec<(f64, String)> = v["event_times"]
            .as_array()
            .expect("times")
            .iter()
            .zip(v["event_labels"].as_array().expect("labels"))
            .map(|(t, l)| {
                let minutes = t[0].as_f64().expect("minutes");
                let seconds = t[1].as_f64().expect("seconds");
                (
                    60.0 * minutes + seconds,
                    l.as_str().expect("label").to_owned(),
                )
            })
            .collect();
        assert_eq!(got_events.len(), events.len());
        for ((t_s, label), (t_ns, kind)) in got_events.iter().zip(&events) {
            assert_eq!(label, kind);
            assert!(
                (t_s - (t_ns - first_ns) as f64 * 1e-9).abs() < 1e-4,
                "{kind}: {t_s} s"
            );
        }
        assert!(
            v["event_contexts"]
                .as_array()
                .expect("contexts")
                .iter()
                .all(|c| c == "General")
        );
    }

    // boothcap reads its own C3D back: the CSV's samples, to float32.
    let ours = read_c3d(&c3d).expect("read_c3d reads the export");
    assert_eq!(ours.frames.len(), frames);
    assert_eq!(ours.first_frame_ns(), first_ns);
    for (target, rows) in &by_target {
        let back = ours.samples(Some(target)).expect("the target");
        assert_eq!(back.len(), rows.len(), "{target}");
        for (s, (t_s, p)) in back.iter().zip(rows) {
            assert!(((s.t_ns - start_ns) as f64 * 1e-9 - t_s).abs() < 1e-4);
            for (got, want) in s.position_m.iter().zip(p) {
                assert!((got - want).abs() < 1e-6, "{target}: {got} vs {want}");
            }
        }
    }
    println!(
        "sizes: MCAP {} B ({} B with clouds=false, {ply_points} cloud points), C3D {} B \
         ({frames} frames of {} markers, {} CSV rows)",
        mcap.len(),
        no_clouds.len(),
        c3d.len(),
        by_target.len(),
        rows
    );
    let kinds_back: Vec<&str> = ours.events.iter().map(|e| e.label.as_str()).collect();
    assert_eq!(kinds_back, kinds);

    // ... and a C3D that ezc3d wrote.
    let theirs_path = dir.path().join("ezc3d.c3d");
    {
        python_required("ezc3d, numpy", EZC3D_WRITE, &[&theirs_path]);
        let theirs = read_c3d(&std::fs::read(&theirs_path).expect("written")).expect("reads");
        assert_eq!(theirs.labels, ["HEEL", "TOE"]);
        assert_eq!(theirs.rate_hz, 120.0);
        assert_eq!(theirs.frames.len(), 5);
        for (f, frame) in theirs.frames.iter().enumerate() {
            assert_eq!(frame[0], Some([10.0 * f as f64, -3.5, 0.0]), "HEEL {f}");
            if f == 2 {
                assert_eq!(frame[1], None, "TOE is missing in frame 3");
            } else {
                assert_eq!(frame[1], Some([0.0, 0.0, f as f64 + 0.25]), "TOE {f}");
            }
        }
        assert_eq!(theirs.analog_labels, ["EMG"]);
        let emg: Vec<f64> = (0..10).map(|k| k as f64 * 0.5).collect();
        assert_eq!(theirs.analog, [emg]);
        assert_eq!(theirs.analog_rate_hz, 240.0);
    }

    // Options that do not apply are refused by name.
    let cases: &[(&str, u16, &str)] = &[
        ("format=csv&clouds=false", 400, "applies to mcap only"),
        ("format=mcap&clouds=maybe", 400, "option `clouds`"),
        ("format=c3d&colour=rgb", 400, "applies to ply and pcd only"),
        ("format=c3d&from_s=100", 422, "no samples"),
        ("format=mcap&target=nose", 400, "option `target`"),
    ];
    for (q, want_status, want) in cases {
        let (status, _, body) = bytes(&export(q)).await;
        let body = String::from_utf8_lossy(&body);
        assert_eq!(status, *want_status, "{q}: {body}");
        assert!(body.contains(want), "{q}: {body}");
    }
    agg.stop().await;

    // The CLI writes the same bytes from the data dir, with no server.
    for (format, over_http) in [("mcap", &mcap), ("c3d", &c3d)] {
        let out = dir.path().join(format!("cli.{format}"));
        let status = Command::new(env!("CARGO_BIN_EXE_boothcap"))
            .args(["export", "--data-dir"])
            .arg(&data_dir)
            .args(["--session", &id.to_string(), "--format", format, "-o"])
            .arg(&out)
            .status()
            .expect("run boothcap export");
        assert!(status.success(), "{format}");
        assert!(
            std::fs::read(Path::new(&out)).expect("written") == *over_http,
            "{format}: the CLI's bytes are the server's"
        );
    }
}
