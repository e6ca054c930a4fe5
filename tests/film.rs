//! The spray on the part (issue 18 item 3), on meshes whose answer is known: a straight stroke
//! at constant speed and stand-off over a flat panel gives the spray-gun model's analytic
//! profile across the stroke (Gaussian and beta deposition); the paint is conserved; the
//! trigger stops it; stand-off and angle to a tilted plane are exact; a raster's film has its
//! coverage figures; the thickness PLY opens in plyfile and Open3D with its scalar.

use std::f64::consts::{PI, TAU};
use std::path::Path;

use boothcap_geometry::math::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use boothcap_scan::spray::ramp_rgb;
use boothcap_scan::{
    Deposition, FilmOptions, GunSample, Mesh, MeshRaycaster, SprayGun, simulate_film,
    spray_geometry, write_ply_scalar,
};

mod common;
use common::python_required;

/// A flat panel on z = 0 facing +z: `nx` × `ny` squares of `step_m`, centred on the origin.
fn panel(half_x_m: f64, half_y_m: f64, step_m: f64) -> Mesh {
    let nx = (2.0 * half_x_m / step_m).round() as u32;
    let ny = (2.0 * half_y_m / step_m).round() as u32;
    let mut m = Mesh::default();
    for j in 0..=ny {
        for i in 0..=nx {
            m.vertices_m.push([
                (-half_x_m + i as f64 * step_m) as f32,
                (-half_y_m + j as f64 * step_m) as f32,
                0.0,
            ]);
        }
    }
    let id = |i: u32, j: u32| j * (nx + 1) + i;
    for j in 0..ny {
        for i in 0..nx {
            m.triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            m.triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    m
}

/// The gun pointing straight down (its z along the booth's −z) at `position`.
fn down_at(position: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(position),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
    )
}

/// A straight stroke along x at `y_m`, height `stand_off_m`, from `x0` to `x1` at `speed_mps`,
/// sampled at 30 Hz from `t0_s`.
fn stroke(
    y_m: f64,
    stand_off_m: f64,
    x0: f64,
    x1: f64,
    speed_mps: f64,
    t0_s: f64,
) -> Vec<GunSample> {
    let duration_s = (x1 - x0).abs() / speed_mps;
    let n = (duration_s * 30.0).round() as usize;
    (0..=n)
        .map(|k| {
            let s = k as f64 / n as f64;
            GunSample {
                t_s: t0_s + s * duration_s,
                world_from_tcp: down_at(Vector3::new(x0 + (x1 - x0) * s, y_m, stand_off_m)),
            }
        })
        .collect()
}

/// A gun like a real air spray gun's: 20° half angle, 200 ml/min of paint at 40 % solids,
/// 60 % transfer efficiency.
fn gun(deposition: Deposition) -> SprayGun {
    SprayGun::new(20f64.to_radians(), 200e-6 / 60.0 * 0.4, 0.6, deposition).expect("gun")
}

/// A deposition profile written out in the test, g(ρ).
type Profile = Box<dyn Fn(f64) -> f64>;

/// Simpson's rule over `[a, b]` in `n` (even) panels.
fn simpson(a: f64, b: f64, n: usize, f: impl Fn(f64) -> f64) -> f64 {
    let h = (b - a) / n as f64;
    let inner: f64 = (1..n)
        .map(|k| f(a + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 })
        .sum();
    (f(a) + f(b) + inner) * h / 3.0
}

/// The model's profile across a straight stroke at `speed_mps` and height `h_m` over a flat
/// panel, at lateral offset `y_m`, µm, written out here from the model's definition (not
/// through the library): the profile `g(ρ)` per steradian normalised over the cone
/// (integrated in the plane at unit distance, dΩ = cos³θ dA), times η Q cos α / d², integrated
/// over the gun's positions x along the stroke (dt = dx / v) where the point is in the cone.
fn analytic_um(g: &dyn Fn(f64) -> f64, gun: &SprayGun, speed_mps: f64, h_m: f64, y_m: f64) -> f64 {
    let tan_max = gun.cone_half_angle_rad.tan();
    let per_sr = simpson(0.0, tan_max, 20_000, |s| {
        g(s / tan_max) * TAU * s / (1.0 + s * s).powf(1.5)
    });
    let radius_m = h_m * tan_max;
    if y_m.abs() >= radius_m {
        return 0.0;
    }
    let half_chord = (radius_m * radius_m - y_m * y_m).sqrt();
    let along = simpson(-half_chord, half_chord, 20_000, |x| {
        let d2 = x * x + y_m * y_m + h_m * h_m;
        let rho = (x * x + y_m * y_m).sqrt() / radius_m;
        // cos α = h / d on a flat panel under the gun.
        g(rho) / per_sr * (h_m / d2.sqrt()) / d2
    });
    gun.transfer_efficiency * gun.flow_m3ps * along / speed_mps * 1e6
}

#[test]
fn a_straight_stroke_lays_the_analytic_profile_and_conserves_the_paint() {
    const STAND_OFF_M: f64 = 0.25;
    const SPEED_MPS: f64 = 0.35;
    let mesh = panel(0.5, 0.15, 0.005);
    let samples = stroke(0.0, STAND_OFF_M, -0.35, 0.35, SPEED_MPS, 10.0);
    let t_end = samples.last().expect("samples").t_s;
    let sigma = 0.5;
    let beta = 2.5;
    let cases: [(Deposition, Profile); 2] = [
        (
            Deposition::Gaussian { sigma },
            Box::new(move |r: f64| (-r * r / (2.0 * sigma * sigma)).exp()),
        ),
        (
            Deposition::Beta { beta },
            Box::new(move |r: f64| (1.0 - r * r).powf(beta - 1.0)),
        ),
    ];
    for (deposition, g) in &cases {
        let gun = gun(*deposition);
        let film = simulate_film(
            &mesh,
            &gun,
            &samples,
            &[(10.0, t_end)],
            &FilmOptions::default(),
        )
        .expect("film");
        // The column of vertices across the middle of the stroke (x = 0).
        let column: Vec<(f64, f64)> = mesh
            .vertices_m
            .iter()
            .zip(&film.thickness_um)
            .filter(|(p, _)| p[0].abs() < 1e-6)
            .map(|(p, &h)| (f64::from(p[1]), h))
            .collect();
        assert!(column.len() > 50);
        let peak = analytic_um(g.as_ref(), &gun, SPEED_MPS, STAND_OFF_M, 0.0);
        let mut worst = 0.0f64;
        for &(y, simulated) in &column {
            let expected = analytic_um(g.as_ref(), &gun, SPEED_MPS, STAND_OFF_M, y);
            // Within 2 % of the value where the film is more than a tenth of its peak, and
            // within 2 % of the peak everywhere (the cone's edge).
            let error = (simulated - expected).abs();
            if expected > 0.1 * peak {
                worst = worst.max(error / expected);
                assert!(
                    error <= 0.02 * expected,
                    "{deposition:?} at y = {y} m: {simulated} µm against {expected} µm"
                );
            }
            assert!(error <= 0.02 * peak, "{deposition:?} at y = {y} m");
        }
        eprintln!(
            "{deposition:?}: peak {peak:.2} µm across the stroke, worst relative error {:.3} %",
            worst * 100.0
        );
        // All the paint that reached the panel is on it: η Q × the time sprayed.
        let volume_m3: f64 = film
            .thickness_um
            .iter()
            .zip(&film.vertex_area_m2)
            .map(|(h, a)| h * 1e-6 * a)
            .sum();
        let sent_m3 = gun.transfer_efficiency * gun.flow_m3ps * (t_end - 10.0);
        assert!((film.spray_s - (t_end - 10.0)).abs() < 1e-9);
        assert!(
            (volume_m3 / sent_m3 - 1.0).abs() < 0.01,
            "{deposition:?}: {volume_m3} m³ on the panel, {sent_m3} m³ sent"
        );
    }

    // The trigger released half-way: nothing past the cone's reach of that point.
    let gun = gun(Deposition::Beta { beta });
    let t_mid = 10.0 + 0.35 / SPEED_MPS;
    let film = simulate_film(
        &mesh,
        &gun,
        &samples,
        &[(10.0, t_mid)],
        &FilmOptions::default(),
    )
    .expect("film");
    let reach_m = STAND_OFF_M * gun.cone_half_angle_rad.tan();
    for (p, &h) in mesh.vertices_m.iter().zip(&film.thickness_um) {
        if f64::from(p[0]) > reach_m + 0.005 {
            assert_eq!(h, 0.0, "paint at {p:?} after the trigger was released");
        }
    }
    let before: Vec<f64> = mesh
        .vertices_m
        .iter()
        .zip(&film.thickness_um)
        .filter(|(p, _)| (f64::from(p[0]) + 0.15).abs() < 1e-6 && p[1].abs() < 1e-6)
        .map(|(_, &h)| h)
        .collect();
    let expected = analytic_um(
        &|r: f64| (1.0 - r * r).powf(beta - 1.0),
        &gun,
        SPEED_MPS,
        STAND_OFF_M,
        0.0,
    );
    assert!(
        (before[0] / expected - 1.0).abs() < 0.02,
        "{before:?} against {expected}"
    );
}

#[test]
fn stand_off_and_angle_to_a_known_plane_are_exact() {
    // A panel tilted 30° about x, lifted to z = 0.9 and moved along x.
    let booth_from_panel = Isometry3::new(
        Vector3::new(0.2, 0.0, 0.9),
        Vector3::x() * 30f64.to_radians(),
    );
    let mesh = panel(0.7, 0.7, 0.05).transformed(&booth_from_panel);
    let normal = booth_from_panel.rotation * Vector3::z();
    let on_plane = Point3::from(booth_from_panel.translation.vector);
    let caster = MeshRaycaster::new(&mesh);
    for k in 0..40 {
        let a = k as f64 * 0.61;
        // The gun 0.15–0.35 m in front of the plane, its axis up to 40° off the normal.
        let position = on_plane.coords
            + booth_from_panel.rotation * Vector3::new(0.2 * a.cos(), 0.2 * a.sin(), 0.0)
            + normal * (0.15 + 0.2 * (k % 5) as f64 / 4.0);
        let tilt = 40f64.to_radians() * (k % 7) as f64 / 6.0;
        let axis = -(booth_from_panel.rotation
            * Vector3::new(tilt.sin() * a.sin(), tilt.sin() * a.cos(), tilt.cos()));
        let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &axis).expect("rotation");
        let pose = Isometry3::from_parts(Translation3::from(position), rotation);
        let g = spray_geometry(&caster, &pose, 2.0).expect("the axis meets the panel");
        // The plane's own answers: distance along the axis to n·(x − p) = 0, and the angle
        // between −axis and n.
        let expected_m = (on_plane.coords - position).dot(&normal) / axis.dot(&normal);
        let expected_rad = (-axis.dot(&normal)).acos();
        assert!(
            (g.stand_off_m - expected_m).abs() < 1e-6,
            "pose {k}: {} against {expected_m} m",
            g.stand_off_m
        );
        assert!(
            (g.angle_to_normal_rad - expected_rad).abs() < 1e-6,
            "pose {k}: {} against {expected_rad} rad",
            g.angle_to_normal_rad
        );
        assert!((g.angle_to_normal_rad - tilt).abs() < 1e-6);
    }
    // Pointing away from the panel: no surface ahead.
    let away = Isometry3::from_parts(
        Translation3::from(on_plane.coords + normal * 0.2),
        UnitQuaternion::rotation_between(&Vector3::z(), &normal).expect("rotation"),
    );
    assert!(spray_geometry(&caster, &away, 2.0).is_none());
}

#[test]
fn a_raster_gives_a_thickness_map_that_plyfile_and_open3d_read() {
    // Five passes 0.1 m apart (half the footprint's width at 0.25 m), alternating direction,
    // over a 0.8 × 0.6 m panel; 0.5 s between passes with the trigger off.
    const STAND_OFF_M: f64 = 0.25;
    const SPEED_MPS: f64 = 0.35;
    let mesh = panel(0.4, 0.3, 0.005);
    let mut samples = Vec::new();
    let mut on = Vec::new();
    let mut t = 0.0;
    for pass in 0..5 {
        let y = -0.2 + 0.1 * pass as f64;
        let (x0, x1) = if pass % 2 == 0 {
            (-0.5, 0.5)
        } else {
            (0.5, -0.5)
        };
        let s = stroke(y, STAND_OFF_M, x0, x1, SPEED_MPS, t);
        let end = s.last().expect("samples").t_s;
        on.push((t, end));
        samples.extend(s);
        t = end + 0.5;
    }
    let gun = gun(Deposition::Beta { beta: 2.5 });
    let started = std::time::Instant::now();
    let film = simulate_film(&mesh, &gun, &samples, &on, &FilmOptions::default()).expect("film");
    let seconds = started.elapsed().as_secs_f64();
    // The target film 15–30 µm, judged inside the outer passes (|y| ≤ 0.2 m) and away from the
    // ends where the gun turns (|x| ≤ 0.3 m).
    let inner = |i: usize| {
        let p = mesh.vertices_m[i];
        p[0].abs() <= 0.3 && p[1].abs() <= 0.2
    };
    let whole = film.stats(15.0, 30.0, |_| true);
    let centre = film.stats(15.0, 30.0, inner);
    eprintln!(
        "raster, {} vertices, {:.2} s: whole panel {whole:?}; inside the passes {centre:?}",
        mesh.vertices_m.len(),
        seconds
    );
    assert!((whole.coverage + whole.thin_fraction + whole.thick_fraction - 1.0).abs() < 1e-9);
    assert!(centre.coverage > 0.95, "{centre:?}");
    assert!(centre.uniformity > 0.9, "{centre:?}");
    assert!(
        whole.thin_fraction > centre.thin_fraction,
        "the panel's edges are bare"
    );

    // The mesh coloured by thickness, with the thickness as a scalar.
    let dir = tempfile::tempdir().expect("tempdir");
    let ply = dir.path().join("film.ply");
    let values: Vec<f32> = film.thickness_um.iter().map(|&h| h as f32).collect();
    let colours: Vec<[u8; 3]> = film
        .thickness_um
        .iter()
        .map(|&h| ramp_rgb(h, 0.0, 30.0))
        .collect();
    let mut bytes = Vec::new();
    write_ply_scalar(&mesh, "thickness_um", &values, &colours, &mut bytes).expect("ply");
    std::fs::write(&ply, &bytes).expect("write ply");
    // A copy that outlives the test, for the README's picture (`bench/film_picture.py`).
    std::fs::write(
        Path::new(env!("CARGO_TARGET_TMPDIR")).join("film-raster.ply"),
        &bytes,
    )
    .expect("write the copy");
    let out = python_required(
        "plyfile, numpy, open3d",
        "import sys, numpy, plyfile, open3d\n\
         d = plyfile.PlyData.read(sys.argv[1])\n\
         v = d['vertex']\n\
         h = numpy.asarray(v['thickness_um'], dtype=float)\n\
         m = open3d.io.read_triangle_mesh(sys.argv[1])\n\
         assert m.has_vertex_colors()\n\
         print(len(h), len(d['face']), '%.6f' % h.max(), '%.6f' % h.sum(), len(m.vertices), len(m.triangles))",
        &[&ply],
    );
    let cells: Vec<f64> = out
        .split_whitespace()
        .map(|c| c.parse().expect("a number"))
        .collect();
    assert_eq!(cells[0] as usize, mesh.vertices_m.len());
    assert_eq!(cells[1] as usize, mesh.triangles.len());
    let max = values.iter().fold(0f32, |m, &v| m.max(v));
    let sum: f64 = values.iter().map(|&v| f64::from(v)).sum();
    assert!((cells[2] - f64::from(max)).abs() < 1e-3);
    assert!((cells[3] / sum - 1.0).abs() < 1e-6);
    assert_eq!(cells[4] as usize, mesh.vertices_m.len());
    assert_eq!(cells[5] as usize, mesh.triangles.len());
}
