//! `boothcap register` as a user runs it: PCL's bunny scans (against the transform PCL's own ICP
//! test once pinned), clouds moved by a known transform and written by the test as PLY and PCD,
//! a real Kinect cloud, and bad files.

use std::io::Write;
use std::path::Path;

use boothcap_formats::pointcloud_read::read_point_cloud;
use boothcap_geometry::math::{Isometry3, Point3, Vector3, from_row_major};

mod common;
use common::{boothcap, data, stdout_json};

fn transform_of(v: &serde_json::Value) -> Isometry3<f64> {
    let rows: [[f64; 4]; 4] = serde_json::from_value(v["transform"].clone()).expect("4×4 rows");
    from_row_major(&rows).expect("a rigid transform")
}

fn write_ply_binary(path: &Path, points: &[Point3<f64>]) {
    let mut f = std::fs::File::create(path).expect("create");
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\n\
         property float y\nproperty float z\nend_header\n",
        points.len()
    )
    .expect("header");
    for p in points {
        for c in [p.x, p.y, p.z] {
            f.write_all(&(c as f32).to_le_bytes()).expect("write");
        }
    }
}

fn write_pcd_ascii(path: &Path, points: &[Point3<f64>]) {
    let mut s = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n\
         WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        n = points.len()
    );
    for p in points {
        s.push_str(&format!("{:.9} {:.9} {:.9}\n", p.x, p.y, p.z));
    }
    std::fs::write(path, s).expect("write");
}

#[test]
fn bunny_scans_register_as_in_pcl_icp_test() {
    let out = boothcap(&[
        "register",
        data("registration/bun0.pcd").to_str().expect("path"),
        data("registration/bun4.pcd").to_str().expect("path"),
        "--max-dist",
        "0.05",
        "--max-iter",
        "50",
        "--json",
    ]);
    let v = stdout_json(&out);
    // The values PCL's test_registration.cpp checked for this registration (bun0 onto bun4, 50
    // iterations, epsilon 1e-8, 0.05 m) before the check was commented out, to 1e-4.
    let pcl = [
        [0.8806, 0.03648, -0.4724, 0.03453],
        [-0.02354, 0.9992, 0.03326, -0.001519],
        [0.4732, -0.01817, 0.8808, 0.04116],
    ];
    let rows: [[f64; 4]; 4] = serde_json::from_value(v["transform"].clone()).expect("rows");
    for (r, row) in pcl.iter().enumerate() {
        for (c, want) in row.iter().enumerate() {
            assert!(
                (rows[r][c] - want).abs() < 1e-3,
                "transform[{r}][{c}] = {} vs PCL's {want}: {v}",
                rows[r][c]
            );
        }
    }
    assert_eq!(rows[3], [0.0, 0.0, 0.0, 1.0]);
    assert_eq!(v["fitness"], 1.0);
    let rmse = v["rmse_m"].as_f64().expect("rmse_m");
    assert!(rmse > 0.001 && rmse < 0.01, "{v}");
    let iterations = v["iterations"].as_u64().expect("iterations");
    assert!((1..=50).contains(&iterations), "{v}");
    // Point to plane (the target's normals from the file) lands within a degree of it (the two
    // error measures have slightly different optima on these partly overlapping scans: 0.70° on
    // this pair), in fewer steps.
    let p2l = stdout_json(&boothcap(&[
        "register",
        data("registration/bun0.pcd").to_str().expect("path"),
        data("registration/bun4.pcd").to_str().expect("path"),
        "--point-to-plane",
        "--json",
    ]));
    let d = transform_of(&p2l) * transform_of(&v).inverse();
    assert!(d.rotation.angle().to_degrees() < 1.0, "{p2l}");
    assert!(
        p2l["iterations"].as_u64().expect("iterations") < iterations,
        "{p2l}"
    );
    assert_eq!(p2l["method"], "point_to_plane");
}

#[test]
fn recovers_a_known_transform_from_files_it_wrote() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bunny = read_point_cloud(&std::fs::read(data("registration/bun0.pcd")).expect("read"))
        .expect("bun0")
        .points_m;
    let target_from_source = Isometry3::new(
        Vector3::new(0.012, -0.02, 0.008),
        Vector3::new(0.05, -0.08, 0.06),
    );
    let moved: Vec<Point3<f64>> = bunny.iter().map(|p| target_from_source * p).collect();
    let source_pcd = dir.path().join("source.pcd");
    let target_ply = dir.path().join("target.ply");
    write_pcd_ascii(&source_pcd, &bunny);
    write_ply_binary(&target_ply, &moved);
    for method in [None, Some("--point-to-plane")] {
        let mut args = vec![
            "register",
            source_pcd.to_str().expect("path"),
            target_ply.to_str().expect("path"),
            "--max-iter",
            "100",
            "--json",
        ];
        args.extend(method);
        let v = stdout_json(&boothcap(&args));
        let err = transform_of(&v) * target_from_source.inverse();
        // f32 coordinates in the PLY file (7 significant digits) are the only error.
        assert!(err.rotation.angle() < 1e-5, "{method:?}: {v}");
        assert!(err.translation.vector.norm() < 1e-5, "{method:?}: {v}");
        assert!(v["rmse_m"].as_f64().expect("rmse") < 1e-5, "{v}");
        assert_eq!(v["fitness"], 1.0);
    }
}

#[test]
fn real_kinect_cloud_moved_by_a_known_transform_is_found_again() {
    let dir = tempfile::tempdir().expect("tempdir");
    let source = data("pcl-kinect-v1/frame_20121214T142255.814212_cloud.pcd");
    let cloud = read_point_cloud(&std::fs::read(&source).expect("read")).expect("kinect");
    // Every 4th point keeps the test quick; the source keeps all 271k.
    let target_from_source = Isometry3::new(
        Vector3::new(0.02, 0.01, -0.015),
        Vector3::new(0.01, 0.02, -0.01),
    );
    let moved: Vec<Point3<f64>> = cloud
        .points_m
        .iter()
        .step_by(4)
        .map(|p| target_from_source * p)
        .collect();
    let target = dir.path().join("moved.ply");
    write_ply_binary(&target, &moved);
    let v = stdout_json(&boothcap(&[
        "register",
        source.to_str().expect("path"),
        target.to_str().expect("path"),
        "--point-to-plane",
        "--max-dist",
        "0.05",
        "--json",
    ]));
    assert_eq!(v["source_points"], cloud.points_m.len());
    let err = transform_of(&v) * target_from_source.inverse();
    assert!(err.rotation.angle().to_degrees() < 0.05, "{v}");
    assert!(err.translation.vector.norm() < 0.001, "{v}");
    assert!(v["fitness"].as_f64().expect("fitness") > 0.95, "{v}");
}

#[test]
fn a_far_start_registers_from_a_guess_and_voxels_shrink_the_work() {
    // The Kinect cloud turned by 40° and moved 71 cm: from the identity ICP does not find it
    // (an error, or a wrong pose); from a guess 2° and 2 cm off it does, also on 1 cm voxels,
    // and says so on stderr as it goes.
    let dir = tempfile::tempdir().expect("tempdir");
    let file = data("pcl-kinect-v1/frame_20121214T142255.814212_cloud.pcd");
    let cloud = read_point_cloud(&std::fs::read(&file).expect("read")).expect("kinect");
    let target_from_source = Isometry3::new(
        Vector3::new(0.5, -0.3, 0.4),
        Vector3::new(0.0, 40f64.to_radians(), 0.0),
    );
    // Every 8th point of the source and the other every 8th moved: the test stays quick.
    let kept: Vec<Point3<f64>> = cloud.points_m.iter().step_by(8).copied().collect();
    let moved: Vec<Point3<f64>> = cloud
        .points_m
        .iter()
        .skip(4)
        .step_by(8)
        .map(|p| target_from_source * p)
        .collect();
    let (source, target) = (dir.path().join("kept.ply"), dir.path().join("moved.ply"));
    write_ply_binary(&source, &kept);
    write_ply_binary(&target, &moved);
    let guess = Isometry3::new(
        Vector3::new(0.012, 0.01, -0.008),
        Vector3::new(0.02, 0.025, -0.01),
    ) * target_from_source;
    let rows = boothcap_geometry::math::to_row_major(&guess);
    let inline: Vec<String> = rows.iter().flatten().map(|v| format!("{v:.12}")).collect();
    let guess_file = dir.path().join("guess.json");
    std::fs::write(&guess_file, serde_json::to_string(&rows).expect("json")).expect("write");
    let (src, tgt) = (
        source.to_str().expect("path"),
        target.to_str().expect("path"),
    );
    let base = [
        "register",
        src,
        tgt,
        "--point-to-plane",
        "--max-dist",
        "0.05",
        "--json",
    ];
    let error = |v: &serde_json::Value| {
        let e = transform_of(v) * target_from_source.inverse();
        (e.rotation.angle().to_degrees(), e.translation.vector.norm())
    };
    let out = boothcap(&base);
    if out.status.success() {
        let from_identity = stdout_json(&out);
        let (deg, m) = error(&from_identity);
        assert!(deg > 1.0 || m > 0.01, "{deg}° {m} m: {from_identity}");
    }
    let inline = inline.join(",");
    let guess_path = guess_file.to_str().expect("path");
    for init in [inline.as_str(), guess_path] {
        let out = boothcap(&[&base[..], &["--init", init]].concat());
        let v = stdout_json(&out);
        let (deg, m) = error(&v);
        assert!(deg < 0.05 && m < 0.001, "--init {init}: {deg}° {m} m: {v}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("register: iteration 1/50: rmse"),
            "{stderr}"
        );
    }
    let out = boothcap(&[&base[..], &["--init", guess_path, "--voxel-m", "0.01"]].concat());
    let v = stdout_json(&out);
    let (deg, m) = error(&v);
    assert!(deg < 0.1 && m < 0.002, "on voxels: {deg}° {m} m: {v}");
    assert_eq!(v["source_points_read"], kept.len());
    assert_eq!(v["voxel_m"], 0.01);
    let left = v["source_points"].as_u64().expect("source_points") as usize;
    assert!(
        left * 2 < kept.len(),
        "{left} of {} points left: {v}",
        kept.len()
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("after 0.01 m voxels"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn bad_files_get_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let junk = dir.path().join("junk.ply");
    std::fs::write(&junk, "hello, I am not a cloud\n").expect("write");
    let bun = data("registration/bun0.pcd");
    let bun = bun.to_str().expect("path");
    let check = |args: &[&str], expect: &str| {
        let out = boothcap(args);
        assert!(!out.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err:?} lacks {expect:?}");
    };
    check(
        &["register", junk.to_str().expect("p"), bun],
        "not a PCD or PLY file",
    );
    check(&["register", junk.to_str().expect("p"), bun], "junk.ply");
    check(
        &["register", bun, "/nonexistent/cloud.pcd"],
        "reading /nonexistent/cloud.pcd",
    );
    check(
        &["register", bun, bun, "--max-dist=-1"],
        "--max-dist must be a positive",
    );
    check(
        &["register", bun, bun, "--max-dist", "0"],
        "--max-dist must be a positive",
    );
    check(
        &["register", bun, bun, "--voxel-m", "0"],
        "--voxel-m must be a positive",
    );
    check(
        &["register", bun, bun, "--init", "1,0,0,0"],
        "expected sixteen numbers",
    );
    check(
        &[
            "register",
            bun,
            bun,
            "--init",
            "1,0,0,0, 0,1,0,0, 0,0,1,x, 0,0,0,1",
        ],
        "\"x\" is not a number",
    );
    check(
        &[
            "register",
            bun,
            bun,
            "--init",
            "2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1",
        ],
        "not a rigid transform",
    );
    // Clouds that do not overlap at the start.
    let far = dir.path().join("far.ply");
    write_ply_binary(
        &far,
        &[
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(10.0, 1.0, 0.0),
            Point3::new(10.0, 0.0, 1.0),
        ],
    );
    check(
        &["register", bun, far.to_str().expect("p")],
        "do not overlap",
    );
}
