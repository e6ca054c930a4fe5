//! `boothcap track` as a user runs it: the built binary on images written by the test, on bad
//! marker specs, and on a real TUM RGB-D frame.

use std::path::{Path, PathBuf};

mod common;
use common::{boothcap, stdout_json};

/// A grey, textured 320×240 image with an anti-aliased blue disc (4×4 supersampled).
fn write_disc_png(path: &Path, cx: f64, cy: f64, radius: f64) {
    let blue = [30.0, 60.0, 200.0];
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        let g = 110.0 + 20.0 * f64::from((x / 16 + y / 16) % 2);
        let mut inside = 0;
        for sy in 0..4 {
            for sx in 0..4 {
                let px = f64::from(x) - 0.375 + f64::from(sx) * 0.25;
                let py = f64::from(y) - 0.375 + f64::from(sy) * 0.25;
                if (px - cx).hypot(py - cy) <= radius {
                    inside += 1;
                }
            }
        }
        let a = f64::from(inside) / 16.0;
        image::Rgb(blue.map(|c: f64| (a * c + (1.0 - a) * g).round() as u8))
    });
    img.save(path).expect("write png");
}

const BLUE: &str = "name=blue,h=100..130,s=100..255,v=80..255";

#[test]
fn track_json_finds_a_disc_within_a_tenth_of_a_pixel() {
    let dir = tempfile::tempdir().expect("tempdir");
    let png = dir.path().join("disc.png");
    let overlay = dir.path().join("overlay.png");
    let (cx, cy) = (141.3, 97.8);
    write_disc_png(&png, cx, cy, 9.0);
    let out = boothcap(&[
        "track",
        "--color",
        png.to_str().expect("utf-8 path"),
        "--marker",
        BLUE,
        "--marker",
        "name=red,h=170..10,s=120..255,v=70..255",
        "--json",
        "--overlay",
        overlay.to_str().expect("utf-8 path"),
    ]);
    let json = stdout_json(&out);
    let markers = json["markers"].as_array().expect("markers array");
    assert_eq!(markers.len(), 2);
    let blue = &markers[0];
    assert_eq!(blue["name"], "blue");
    assert_eq!(blue["found"], true);
    let (u, v) = (
        blue["u"].as_f64().expect("u"),
        blue["v"].as_f64().expect("v"),
    );
    assert!((u - cx).hypot(v - cy) < 0.1, "({u}, {v}) vs ({cx}, {cy})");
    assert!(blue["area_px"].as_u64().expect("area") > 200);
    for key in ["depth_m", "x_m", "y_m", "z_m"] {
        assert!(blue[key].is_null(), "{key} without depth");
    }
    let red = &markers[1];
    assert_eq!(red["found"], false);
    assert!(red["u"].is_null() && red["v"].is_null());
    let drawn = image::open(&overlay).expect("overlay written").to_rgb8();
    assert_eq!(drawn.dimensions(), (320, 240));
    // The centroid cross is white.
    assert_eq!(drawn.get_pixel(141, 98).0, [255, 255, 255]);

    // Without --json: a table naming the marker.
    let out = boothcap(&[
        "track",
        "--color",
        png.to_str().expect("utf-8"),
        "--marker",
        BLUE,
    ]);
    assert!(out.status.success());
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("blue") && table.contains("yes"), "{table}");
}

#[test]
fn bad_input_fails_with_a_message_naming_what_was_wrong() {
    let dir = tempfile::tempdir().expect("tempdir");
    let png = dir.path().join("disc.png");
    write_disc_png(&png, 100.0, 100.0, 8.0);
    let png = png.to_str().expect("utf-8");
    let check = |args: &[&str], needle: &str| {
        let out = boothcap(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    check(
        &[
            "track",
            "--color",
            png,
            "--marker",
            "name=b,h=100..300,s=0..255,v=0..255",
        ],
        "`h`",
    );
    check(
        &[
            "track",
            "--color",
            png,
            "--marker",
            "name=b,h=100..130,v=0..255",
        ],
        "`s`",
    );
    check(
        &[
            "track",
            "--color",
            png,
            "--marker",
            "name=b,h=1..2,s=0..255,v=0..255,hue=3",
        ],
        "`hue`",
    );
    check(
        &["track", "--color", "/nonexistent/x.png", "--marker", BLUE],
        "/nonexistent/x.png",
    );
    // A colour image used as depth, and a depth map of another shape.
    check(
        &["track", "--color", png, "--depth", png, "--marker", BLUE],
        "16-bit",
    );
    let depth = dir.path().join("depth.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(100, 100, image::Luma([1500u16]))
        .save(&depth)
        .expect("write depth");
    check(
        &[
            "track",
            "--color",
            png,
            "--depth",
            depth.to_str().expect("utf-8"),
            "--marker",
            BLUE,
        ],
        "aspect ratio",
    );
}

#[test]
fn track_maps_an_unregistered_depth_camera_into_colour() {
    let dir = tempfile::tempdir().expect("tempdir");
    let png = dir.path().join("disc.png");
    let (cx, cy) = (201.0, 110.0);
    write_disc_png(&png, cx, cy, 9.0);
    // A flat wall 1.5 m in front of a depth camera of half the colour resolution, 5 cm to the
    // colour camera's left.
    let depth = dir.path().join("depth.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(160, 120, image::Luma([1500u16]))
        .save(&depth)
        .expect("write depth");
    let camera = dir.path().join("camera.json");
    let file = serde_json::json!({
        "color": {"width": 320, "height": 240, "fx": 500.0, "fy": 500.0, "cx": 159.5, "cy": 119.5},
        "depth": {"width": 160, "height": 120, "fx": 250.0, "fy": 250.0, "cx": 79.5, "cy": 59.5},
        "color_from_depth": [[1, 0, 0, -0.05], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    });
    std::fs::write(&camera, file.to_string()).expect("write camera");
    let path = |p: &Path| p.to_str().expect("utf-8").to_string();
    let out = boothcap(&[
        "track",
        "--color",
        &path(&png),
        "--depth",
        &path(&depth),
        "--camera",
        &path(&camera),
        "--marker",
        BLUE,
        "--json",
    ]);
    let json = stdout_json(&out);
    let m = &json["markers"][0];
    assert_eq!(m["found"], true);
    let get = |k: &str| m[k].as_f64().unwrap_or_else(|| panic!("{k} in {m}"));
    assert!((get("depth_m") - 1.5).abs() < 0.001, "{m}");
    // The centre lies behind the surface, on the colour pixel's ray, reported in the depth
    // camera's frame (5 cm to the right of where colour sees it).
    let z = get("z_m");
    assert!(z > 1.5 && z < 1.525, "{m}");
    let x_color = (get("u") - 159.5) / 500.0 * z;
    assert!((get("x_m") - (x_color + 0.05)).abs() < 0.002, "{m}");

    // A camera file whose extrinsic is not rigid is refused, naming the field.
    let bad = dir.path().join("bad.json");
    let mut file = file;
    file["color_from_depth"][0][0] = serde_json::json!(2.0);
    std::fs::write(&bad, file.to_string()).expect("write camera");
    let out = boothcap(&[
        "track",
        "--color",
        &path(&png),
        "--camera",
        &path(&bad),
        "--marker",
        BLUE,
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("color_from_depth"), "{err}");
}

fn tum_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/tum-rgbd");
    if dir.join("fr3_color.png").is_file() && dir.join("fr3_depth.png").is_file() {
        Some(dir)
    } else {
        // CI always has ../shared beside the clone: there a missing data set is a failure.
        assert!(
            std::env::var_os("CI").is_none(),
            "{} is absent (CI has ../shared/data beside the clone)",
            dir.display()
        );
        println!("skipping: {} is absent", dir.display());
        None
    }
}

#[test]
fn track_on_a_real_tum_frame_is_finite_or_not_found() {
    let Some(dir) = tum_dir() else {
        return;
    };
    let color = dir.join("fr3_color.png");
    let depth = dir.join("fr3_depth.png");
    let out = boothcap(&[
        "track",
        "--color",
        color.to_str().expect("utf-8"),
        "--depth",
        depth.to_str().expect("utf-8"),
        "--depth-scale",
        "0.0002",
        "--marker",
        BLUE,
        "--marker",
        "name=red,h=170..10,s=120..255,v=70..255",
        "--json",
    ]);
    // serde_json refuses NaN, so parsing proves there is none; found markers have numbers.
    let json = stdout_json(&out);
    for m in json["markers"].as_array().expect("markers") {
        println!("{m}");
        if m["found"] == true {
            for key in ["u", "v"] {
                assert!(m[key].as_f64().is_some_and(f64::is_finite), "{m}");
            }
            for key in ["depth_m", "x_m", "y_m", "z_m"] {
                assert!(m[key].is_null() || m[key].as_f64().is_some_and(f64::is_finite));
            }
        } else {
            assert_eq!(m["found"], false);
            assert!(m["u"].is_null());
        }
    }
}

/// The marker colours a new user meets: the demo gun's three balls and its trigger LED (the
/// booth scenario's specs, derived from its lighting), and the README's example blue.
fn default_marker_specs() -> Vec<String> {
    let mut specs: Vec<String> = boothcap_sim::builtin("booth", 1).expect("booth")[0]
        .markers
        .iter()
        .map(|m| m.spec.to_string())
        .collect();
    specs.push(format!("{BLUE},radius_m=0.02").replace("name=blue", "name=readme_blue"));
    specs
}

#[test]
fn track_finds_no_marker_in_real_kinect_frames_without_a_ball() {
    // PCL's Kinect v1 frames (a desk, a laptop, boxes, a blue-green bin at the edge) hold no
    // marker ball: a teal bin, a yellow box side and lit edges have the markers' hues, but not
    // a ball's shape or its size at their depth.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/pcl-kinect-v1");
    let colours: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (../shared/data beside the clone)", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with("_rgb.tiff"))
        .collect();
    assert_eq!(colours.len(), 3, "{colours:?}");
    let specs = default_marker_specs();
    assert!(specs.len() >= 5, "{specs:?}");
    let camera = dir.join("intrinsics.xml");
    for color in &colours {
        let depth = PathBuf::from(color.to_string_lossy().replace("_rgb.tiff", "_depth.tiff"));
        let mut args = vec![
            "track".to_owned(),
            "--color".to_owned(),
            color.display().to_string(),
            "--depth".to_owned(),
            depth.display().to_string(),
            "--camera".to_owned(),
            camera.display().to_string(),
            "--json".to_owned(),
        ];
        for s in &specs {
            args.push("--marker".to_owned());
            args.push(s.clone());
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let json = stdout_json(&boothcap(&args));
        let markers = json["markers"].as_array().expect("markers");
        assert_eq!(markers.len(), specs.len());
        for m in markers {
            assert_eq!(m["found"], false, "{}: {m}", color.display());
        }
    }
}
