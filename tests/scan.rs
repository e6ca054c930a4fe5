//! `boothcap scan` as a user runs it: the simulator's hand-held scan of its pocketed block,
//! scored against the block's true surface; the mesh read back by Open3D; and a real Kinect v1
//! sequence (PCL's) fused and meshed without surfaces from its pixels that have no reading.

use std::path::Path;
use std::process::Command;

use boothcap_node::ReplaySource;

mod common;
use common::{boothcap, data, stdout_json};

/// Open3D's reading of a mesh file: its vertex and triangle counts. Fails (does not skip) when
/// python3 or Open3D is missing: `tests/run` installs them.
fn open3d_counts(path: &Path) -> (usize, usize) {
    let out = Command::new("python3")
        .arg("-c")
        .arg(
            "import sys, open3d, numpy; m = open3d.io.read_triangle_mesh(sys.argv[1]); \
             t = numpy.asarray(m.triangles); \
             assert len(t) == 0 or t.max() < len(m.vertices); \
             print(len(m.vertices), len(t))",
        )
        .arg(path)
        .output()
        .expect("python3 runs (tests/run installs it with Open3D)");
    assert!(
        out.status.success(),
        "Open3D could not read {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<usize> = text
        .split_whitespace()
        .map(|c| c.parse().expect("a count"))
        .collect();
    (v[0], v[1])
}

/// The bar the hand-held scan meets, metres: issue 18 asks for 3 mm; measured 0.73 mm (40 frames,
/// 4 mm voxels), so the test holds it to 1.5 mm.
const HANDHELD_RMS_BAR_M: f64 = 0.0015;

#[test]
fn a_hand_held_scan_meets_the_true_surface_and_opens_in_open3d() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ply = dir.path().join("part.ply");
    let out = boothcap(&[
        "scan",
        "--source",
        "sim:handheld:40",
        "--out",
        ply.to_str().expect("utf8"),
        "--voxel-m",
        "0.004",
        "--json",
    ]);
    let v = stdout_json(&out);
    eprintln!("hand-held scan: {v}");
    assert_eq!(v["frames"], 40, "every frame tracked and fused: {v}");
    let rms = v["rms_to_truth_m"].as_f64().expect("rms_to_truth_m");
    assert!(rms < HANDHELD_RMS_BAR_M, "RMS to the true surface {rms} m");
    let path_rmse = v["trajectory_rmse_m"].as_f64().expect("trajectory_rmse_m");
    // Measured 1.9 mm.
    assert!(path_rmse < 0.005, "camera path RMSE {path_rmse} m");
    let (vertices, triangles) = (
        v["vertices"].as_u64().expect("vertices") as usize,
        v["triangles"].as_u64().expect("triangles") as usize,
    );
    assert!(triangles > 20_000, "{triangles} triangles");
    assert_eq!(open3d_counts(&ply), (vertices, triangles));

    // The same scan, only the largest piece, as binary STL: Open3D reads the same triangles.
    let stl = dir.path().join("part.stl");
    let out = boothcap(&[
        "scan",
        "--source",
        "sim:handheld:40",
        "--max-frames",
        "8",
        "--out",
        stl.to_str().expect("utf8"),
        "--voxel-m",
        "0.008",
        "--largest",
        "--json",
    ]);
    let v = stdout_json(&out);
    let triangles = v["triangles"].as_u64().expect("triangles") as usize;
    assert_eq!(
        std::fs::metadata(&stl).expect("stl").len() as usize,
        84 + 50 * triangles
    );
    assert_eq!(open3d_counts(&stl).1, triangles);
}

/// Vertices of an OBJ file.
fn obj_vertices(path: &Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(path)
        .expect("obj")
        .lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| {
            let c: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect();
            [c[0], c[1], c[2]]
        })
        .collect()
}

#[test]
fn a_real_kinect_sequence_meshes_where_it_has_readings() {
    let root = data("pcl-kinect-v1");
    let dir = tempfile::tempdir().expect("tempdir");
    let obj = dir.path().join("pcl.obj");
    let out = boothcap(&[
        "scan",
        "--source",
        &format!("replay:{}", root.display()),
        "--out",
        obj.to_str().expect("utf8"),
        "--voxel-m",
        "0.008",
        "--volume-m",
        "1.6",
        "--json",
    ]);
    let v = stdout_json(&out);
    eprintln!("PCL sequence: {v}");
    assert_eq!(v["frames"], 3, "{v}");
    assert!(
        v.get("rms_to_truth_m").is_none(),
        "no truth for real frames"
    );
    let vertices = obj_vertices(&obj);
    assert!(vertices.len() > 10_000, "{} vertices", vertices.len());
    assert_eq!(open3d_counts(&obj).0, vertices.len());

    // The scan's frame is the first camera's: every vertex projects onto that frame within
    // three voxels (sideways, at its depth) of a pixel with a reading within 3 cm of the
    // vertex's depth. A surface made up from pixels without one (taking 0 for a distance, or
    // carving along their rays) would sit where no reading is. (With 5×5 pixels instead of
    // three voxels, 1.7 % of the vertices miss: the mesh reaches a voxel or two into the
    // sensor's unread right-hand border, as far as the voxels there were seen.)
    const VOXEL_M: f64 = 0.008;
    let replay = ReplaySource::open(&root).expect("PCL sequence");
    let (_, depth) = replay.load(0).expect("frame 0");
    let (w, h) = (depth.width as i64, depth.height as i64);
    let (fx, fy, cx, cy) = (525.0, 525.0, 320.0, 240.0);
    let mut unsupported = 0usize;
    for p in &vertices {
        assert!(p[2] > 0.4, "a vertex {p:?} nearer than the sensor's range");
        let (u, v) = (
            (fx * p[0] / p[2] + cx).round() as i64,
            (fy * p[1] / p[2] + cy).round() as i64,
        );
        let r = (3.0 * VOXEL_M * fx / p[2]).ceil() as i64;
        let supported = (-r..=r).any(|dv| {
            (-r..=r).any(|du| {
                let (uu, vv) = (u + du, v + dv);
                if uu < 0 || vv < 0 || uu >= w || vv >= h {
                    return false;
                }
                let raw = depth.data[(vv * w + uu) as usize];
                raw > 0 && (f64::from(raw) * 1e-3 - p[2]).abs() < 0.03
            })
        });
        if !supported {
            unsupported += 1;
        }
    }
    eprintln!(
        "{unsupported} of {} vertices away from any reading",
        vertices.len()
    );
    // Measured 11 of 36 675.
    assert!(
        unsupported * 1000 <= vertices.len(),
        "{unsupported} of {} vertices away from any reading",
        vertices.len()
    );
}

#[test]
fn bad_sources_and_formats_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let stl = dir.path().join("x.stl");
    let out = boothcap(&[
        "scan",
        "--source",
        "sim:static",
        "--out",
        stl.to_str().expect("utf8"),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("sim:handheld"));
    let step = dir.path().join("x.step");
    let out = boothcap(&[
        "scan",
        "--source",
        "sim:handheld:2",
        "--out",
        step.to_str().expect("utf8"),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("stl, ply or obj"));
}

/// A scan run from a script (stderr piped, no `--json`) reports its progress a tenth at a time,
/// without terminal escapes, and still writes its mesh.
#[test]
fn a_piped_scan_shows_its_progress_a_tenth_at_a_time() {
    let dir = tempfile::tempdir().expect("tempdir");
    let stl = dir.path().join("part.stl");
    let out = boothcap(&[
        "scan",
        "--source",
        "sim:handheld:20",
        "--out",
        stl.to_str().expect("utf8"),
    ]);
    assert!(out.status.success(), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("scan: frame "))
        .collect();
    // 20 frames: a line at frames 2, 4, …, 20.
    assert_eq!(lines.len(), 10, "{stderr}");
    assert!(lines[0].starts_with("scan: frame 2/20 (10 %"), "{stderr}");
    assert!(lines[9].starts_with("scan: frame 20/20 (100 %"), "{stderr}");
    assert!(lines[9].contains("0 lost"), "{stderr}");
    assert!(
        !stderr.contains('\x1b'),
        "escape codes in a piped log: {stderr:?}"
    );
    assert!(std::fs::metadata(&stl).expect("the mesh").len() > 84);
}
