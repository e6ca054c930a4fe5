//! `boothcap gcode` as a user runs it: the simulator's part (its true surface as a closed mesh)
//! sliced by Debian's PrusaSlicer with boothcap's default profile, the G-code's layers spanning
//! the part's height; and the clear errors when the slicer is missing or fails.

use std::path::Path;

use boothcap_scan::{Mesh, MeshFormat, write_mesh};

mod common;
use common::{boothcap, part_mesh, stdout_json, which};

/// The profile's layer height, millimetres.
const LAYER_MM: f64 = 0.2;

fn write(mesh: &Mesh, path: &Path) {
    let mut bytes = Vec::new();
    write_mesh(
        mesh,
        MeshFormat::from_path(path).expect("format"),
        &mut bytes,
    )
    .expect("mesh");
    std::fs::write(path, bytes).expect("write mesh");
}

/// The layer heights of G-code, read here on their own (not through boothcap-slicer): the
/// `;Z:` mark PrusaSlicer writes after each `;LAYER_CHANGE`.
fn layers_mm(gcode: &str) -> Vec<f64> {
    let lines: Vec<&str> = gcode.lines().collect();
    lines
        .windows(2)
        .filter(|w| w[0] == ";LAYER_CHANGE")
        .map(|w| {
            w[1].strip_prefix(";Z:")
                .expect("a ;Z: mark after each layer change")
                .parse()
                .expect("a height")
        })
        .collect()
}

#[test]
fn the_simulated_part_slices_into_layers_that_span_its_height() {
    assert!(
        which("prusa-slicer").is_some(),
        "prusa-slicer is not on PATH: `bash tests/run` installs it (Debian's prusa-slicer)"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let mesh = part_mesh();
    let (lo, hi) = mesh
        .vertices_m
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[2]), hi.max(p[2]))
        });
    let height_mm = f64::from(hi - lo) * 1e3;
    assert!((height_mm - 120.0).abs() < 1e-3, "{height_mm}");
    let stl = dir.path().join("part.stl");
    write(&mesh, &stl);
    let gcode = dir.path().join("part.gcode");
    let out = boothcap(&[
        "gcode",
        stl.to_str().expect("utf8"),
        "--out",
        gcode.to_str().expect("utf8"),
        "--json",
    ]);
    let v = stdout_json(&out);
    eprintln!("sliced: {v}");
    let text = std::fs::read_to_string(&gcode).expect("G-code written");
    // The default profile is the one that sliced it (PrusaSlicer prints its settings).
    for setting in ["; layer_height = 0.2", "; nozzle_diameter = 0.4"] {
        assert!(text.contains(setting), "{setting}");
    }
    let layers = layers_mm(&text);
    assert_eq!(v["layers"], layers.len());
    let (first, last) = (layers[0], layers[layers.len() - 1]);
    assert!(
        first > 0.0 && first <= LAYER_MM + 1e-6,
        "first layer at {first} mm"
    );
    assert!(
        (last - height_mm).abs() <= LAYER_MM + 1e-6,
        "last layer at {last} mm, the part {height_mm} mm tall"
    );
    // Every layer one layer height above the last: nothing skipped, nothing twice.
    for w in layers.windows(2) {
        assert!((w[1] - w[0] - LAYER_MM).abs() < 1e-6, "{w:?}");
    }
    assert_eq!(layers.len(), (height_mm / LAYER_MM).round() as usize);
    // The same mesh as OBJ in millimetres at a quarter of its size, stood on its side (its y
    // up): the layers span its extent along y instead.
    let obj = dir.path().join("side.obj");
    let side = Mesh {
        vertices_m: mesh
            .vertices_m
            .iter()
            .map(|p| p.map(|c| c * 250.0))
            .collect(),
        triangles: mesh.triangles.clone(),
    };
    let (lo, hi) = side
        .vertices_m
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    let side_height_mm = f64::from(hi - lo);
    write(&side, &obj);
    let out = boothcap(&[
        "gcode",
        obj.to_str().expect("utf8"),
        "--units",
        "mm",
        "--up",
        "y",
        "--out",
        dir.path().join("side.gcode").to_str().expect("utf8"),
        "--json",
    ]);
    let v = stdout_json(&out);
    eprintln!("sliced on its side: {v}");
    let last = v["last_layer_z_mm"].as_f64().expect("last layer");
    assert!(
        (last - side_height_mm).abs() <= LAYER_MM + 1e-3,
        "last layer at {last} mm, the part {side_height_mm} mm tall on its side: {v}"
    );
}

#[test]
fn a_missing_or_failing_slicer_gets_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let stl = dir.path().join("part.stl");
    write(&part_mesh(), &stl);
    let out_gcode = dir.path().join("x.gcode");
    let run = |slicer: Option<&str>, path: &str| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_boothcap"));
        cmd.args(["gcode", stl.to_str().expect("utf8"), "--out"])
            .arg(&out_gcode)
            .env("PATH", path)
            .env_remove("BOOTHCAP_SLICER");
        if let Some(s) = slicer {
            cmd.args(["--slicer", s]);
        }
        let out = cmd.output().expect("run boothcap");
        assert!(!out.status.success());
        assert!(!out_gcode.exists(), "no G-code on a failure");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // Nothing on PATH: the error says what was looked for and how to get it.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).expect("dir");
    let err = run(None, empty.to_str().expect("utf8"));
    assert!(err.contains("no slicer found"), "{err}");
    assert!(
        err.contains("prusa-slicer") && err.contains("BOOTHCAP_SLICER"),
        "{err}"
    );
    // A configured path that is not there is named.
    let err = run(
        Some("/opt/nowhere/prusa-slicer"),
        empty.to_str().expect("utf8"),
    );
    assert!(err.contains("/opt/nowhere/prusa-slicer"), "{err}");
    // A slicer that fails: its own words come through.
    let fake = dir.path().join("fake-slicer");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'profile.ini: unknown printer_technology' >&2\nexit 3\n",
    )
    .expect("script");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    }
    let err = run(
        Some(fake.to_str().expect("utf8")),
        empty.to_str().expect("utf8"),
    );
    assert!(err.contains("unknown printer_technology"), "{err}");
    assert!(err.contains("exit status: 3"), "{err}");
    // An empty mesh file is refused before any slicer runs.
    let bad = dir.path().join("bad.stl");
    std::fs::write(&bad, b"solid x\nendsolid x\n").expect("bad");
    let out = boothcap(&["gcode", bad.to_str().expect("utf8"), "--out", "/dev/null"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no triangles"));
}
