//! Tests of the renderer: geometry against ground truth, marker colours, noise statistics,
//! determinism and speed.

use super::*;
use boothcap_geometry::math::look_at;
use boothcap_vision::hsv::rgb_to_hsv;

const T0_NS: i64 = 1_700_000_000_123_456_789;
const FRAME_NS: i64 = 33_333_333;

/// The booth demo scenario with pinhole optics (true intrinsics and lens as the factory's, no
/// depth bias) and matte balls on global-shutter cameras without motion blur or sensor noise,
/// so the geometry tests compare against the plain projection; the optics and the appearance
/// factors have their own tests
/// ([`optics_image_through_the_true_lens_and_read_with_the_depth_bias`],
/// [`a_glossy_ball_has_a_clipped_highlight_that_does_not_move_its_centroid`] and the ones after
/// it).
fn booth(n: usize) -> Scenario {
    let mut s = crate::scenario::booth(n);
    for c in &mut s.cameras {
        c.optics = crate::realism::SimOptics::default();
        c.gloss = crate::realism::SimGloss::default();
        c.exposure_ns = 0;
        c.colour_sensor = None;
        c.readout_ns = 0;
        c.factory_readout_ns = 0;
        c.colour_delay_ns = 0;
    }
    s
}

fn quiet_booth() -> Scenario {
    let mut s = booth(3);
    s.noise = NoiseModel::none();
    s
}

/// The pixels whose depth belongs to the ball: near its image and within a radius (plus noise)
/// of its centre depth.
fn ball_depth_pixels(
    depth: &DepthImage,
    centre_camera: &Point3<f64>,
    radius_m: f64,
) -> Vec<(usize, usize, u16)> {
    let z_mm = centre_camera.z * 1e3;
    let pu = 525.0 * centre_camera.x / centre_camera.z + 319.5;
    let pv = 525.0 * centre_camera.y / centre_camera.z + 239.5;
    let window_px = 525.0 * radius_m / centre_camera.z * 2.0 + 2.0;
    let mut out = Vec::new();
    for v in 0..depth.height as usize {
        for u in 0..depth.width as usize {
            let d = depth.data[v * depth.width as usize + u];
            let near = (u as f64 - pu).abs() < window_px && (v as f64 - pv).abs() < window_px;
            if near && d != 0 && (f64::from(d) - z_mm).abs() < radius_m * 1e3 + 15.0 {
                out.push((u, v, d));
            }
        }
    }
    out
}

fn projection(r: &Renderer, t_ns: i64) -> (Point3<f64>, (f64, f64)) {
    let truth = r.ground_truth(t_ns);
    let c = truth.booth_from_camera.inverse() * truth.markers[0].1;
    let px = r.camera().intrinsics.project(&c).expect("in front");
    (c, px)
}

#[test]
fn ball_pixels_project_where_ground_truth_says() {
    let scenario = quiet_booth();
    for cam in 0..scenario.cameras.len() {
        let mut r = Renderer::new(&scenario, cam).expect("renderer");
        for k in 0..12 {
            let t = T0_NS + k * 377_000_000;
            let (_, depth) = r.render(t);
            let (c, (pu, pv)) = projection(&r, t);
            let pixels = ball_depth_pixels(&depth, &c, 0.02);
            assert!(
                pixels.len() > 40,
                "cam {cam} t {t}: {} ball pixels",
                pixels.len()
            );
            let n = pixels.len() as f64;
            let mu = pixels.iter().map(|p| p.0 as f64).sum::<f64>() / n;
            let mv = pixels.iter().map(|p| p.1 as f64).sum::<f64>() / n;
            assert!(
                (mu - pu).abs() < 0.5 && (mv - pv).abs() < 0.5,
                "cam {cam}: centroid ({mu:.2}, {mv:.2}) vs projection ({pu:.2}, {pv:.2})"
            );
            // Depth at the centre pixel: the front surface along the ray through the centre.
            let (u, v) = (pu.round() as usize, pv.round() as usize);
            let d_mm = f64::from(depth.data[v * 640 + u]);
            let ray = Vector3::new((u as f64 - 319.5) / 525.0, (v as f64 - 239.5) / 525.0, 1.0);
            let expect_z_mm = ray_sphere(&Point3::origin(), &ray, &c, 0.02).expect("hit") * 1e3;
            assert!(
                (d_mm - expect_z_mm).abs() <= 0.5 + 1e-6,
                "{d_mm} vs {expect_z_mm}"
            );
            let range_to_surface_m = c.coords.norm() - 0.02;
            let z_on_axis_mm = range_to_surface_m * c.z / c.coords.norm() * 1e3;
            assert!(
                (d_mm - z_on_axis_mm).abs() < 1.5,
                "{d_mm} vs {z_on_axis_mm}"
            );
        }
    }
}

#[test]
fn rendered_ball_is_found_by_its_spec_and_nothing_else_is() {
    let scenario = booth(3);
    let spec = &scenario.markers[0].spec;
    for cam in 0..scenario.cameras.len() {
        let mut r = Renderer::new(&scenario, cam).expect("renderer");
        for k in 0..8 {
            let t = T0_NS + k * 561_000_000;
            let (colour, depth) = r.render(t);
            let (c, (pu, pv)) = projection(&r, t);
            let (mut n, mut su, mut sv) = (0.0, 0.0, 0.0);
            for v in 0..480usize {
                for u in 0..640usize {
                    let i = 3 * (v * 640 + u);
                    let (h, s, val) =
                        rgb_to_hsv(colour.data[i], colour.data[i + 1], colour.data[i + 2]);
                    if spec.contains_hsv(h, s, val) {
                        // Every in-spec pixel is on the ball.
                        let (du, dv) = (u as f64 - pu, v as f64 - pv);
                        assert!(
                            du.hypot(dv) < 525.0 * 0.02 / c.z * 1.3 + 1.5,
                            "stray pixel {u},{v}"
                        );
                        n += 1.0;
                        su += u as f64;
                        sv += v as f64;
                    }
                }
            }
            // The ball's whole interior is in spec: at least as many pixels as have ball depth
            // minus its rim.
            let ball = ball_depth_pixels(&depth, &c, 0.02).len() as f64;
            assert!(
                n > 0.8 * ball,
                "cam {cam}: {n} in spec vs {ball} ball pixels"
            );
            assert!((su / n - pu).abs() < 0.5 && (sv / n - pv).abs() < 0.5);
        }
    }
}

#[test]
fn ball_interior_colours_are_inside_the_spec() {
    let scenario = booth(3);
    let spec = &scenario.markers[0].spec;
    let mut r = Renderer::new(&scenario, 1).expect("renderer");
    let t = T0_NS;
    let (colour, _) = r.render(t);
    let (c, (pu, pv)) = projection(&r, t);
    let inner_px = 525.0 * 0.02 / c.z - 1.5;
    let mut checked = 0;
    for v in 0..480usize {
        for u in 0..640usize {
            if (u as f64 - pu).hypot(v as f64 - pv) < inner_px {
                let i = 3 * (v * 640 + u);
                let (h, s, val) =
                    rgb_to_hsv(colour.data[i], colour.data[i + 1], colour.data[i + 2]);
                assert!(
                    spec.contains_hsv(h, s, val),
                    "({h}, {s}, {val}) not in {spec:?}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 30);
}

/// A camera 1.5 m in front of a wall, looking straight at it, with the ball out of sight.
fn wall_scenario() -> Scenario {
    let mut s = booth(1);
    let eye = Point3::new(0.3, -1.3, 1.5);
    s.cameras[0].booth_from_camera = look_at(&eye, &Point3::new(0.3, -2.8, 1.5), &Vector3::z());
    s.motion = Motion::Static {
        position_m: Point3::new(0.0, 2.0, 1.2),
    };
    s
}

#[test]
fn depth_noise_matches_the_axial_model() {
    let scenario = wall_scenario();
    let mut r = Renderer::new(&scenario, 0).expect("renderer");
    let sigma_model_mm = kinect_v2_sigma_mm(1.5);
    let probes = [(320usize, 240usize), (100, 100), (500, 400), (37, 421)];
    let frames = 300;
    let mut samples = vec![Vec::new(); probes.len()];
    let mut patch_means = Vec::new();
    for k in 0..frames {
        let (_, depth) = r.render(T0_NS + k * FRAME_NS);
        for (p, &(u, v)) in probes.iter().enumerate() {
            samples[p].push(f64::from(depth.data[v * 640 + u]));
        }
        let mut sum = 0.0;
        for v in 230..240 {
            for u in 310..320 {
                sum += f64::from(depth.data[v * 640 + u]);
            }
        }
        patch_means.push(sum / 100.0);
    }
    let std = |xs: &[f64]| {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        (xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
    };
    for (p, xs) in samples.iter().enumerate() {
        let s = std(xs);
        // Off-centre probes see the wall a little farther and more obliquely.
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        assert!((1450.0..1700.0).contains(&m), "probe {p}: mean {m}");
        assert!(
            s > 0.5 * sigma_model_mm && s < 1.5 * sigma_model_mm * 1.3,
            "probe {p}: temporal std {s:.3} mm vs model {sigma_model_mm:.3} mm"
        );
    }
    let centre_std = std(&samples[0]);
    assert!(
        (centre_std / sigma_model_mm - 1.0).abs() < 0.5,
        "centre pixel: {centre_std:.3} mm vs model {sigma_model_mm:.3} mm"
    );
    // The correlated share survives averaging over a ball-sized patch.
    let patch_std = std(&patch_means);
    assert!(
        patch_std > 0.4 * sigma_model_mm,
        "patch mean std {patch_std:.3} mm"
    );
    println!(
        "wall at 1.5 m: pixel std {centre_std:.3} mm, 10x10 patch mean std {patch_std:.3} mm, model {sigma_model_mm:.3} mm"
    );
}

fn kinect_v2_sigma_mm(z_m: f64) -> f64 {
    crate::noise::kinect_v2_axial_sigma_m(z_m, 0.0) * 1e3
}

#[test]
fn invalid_outside_range_and_at_grazing_angles() {
    let scenario = quiet_booth();
    for cam in 0..3 {
        let mut r = Renderer::new(&scenario, cam).expect("renderer");
        let (_, depth) = r.render(T0_NS);
        let zeros = depth.data.iter().filter(|&&d| d == 0).count();
        assert!(zeros > 1000, "the far walls are out of range");
        assert!(
            depth
                .data
                .iter()
                .all(|&d| d == 0 || (480..=4520).contains(&d))
        );
        assert_eq!(depth.metres_per_unit, 0.001);
    }
    // Looking along the floor from just above it: the far floor is grazing, hence invalid.
    let mut s = booth(1);
    let eye = Point3::new(0.0, 0.0, 0.3);
    s.cameras[0].booth_from_camera = look_at(&eye, &Point3::new(0.0, -2.8, 0.3), &Vector3::z());
    let mut r = Renderer::new(&s, 0).expect("renderer");
    let (_, depth) = r.render(T0_NS);
    // The row that sees the floor 2.2 m ahead (before the wall at 2.8 m): 82° incidence.
    let row = (239.5 + 525.0 * 0.3 / 2.2_f64).round() as usize;
    assert_eq!(depth.data[row * 640 + 320], 0);
    let near_row = 479;
    assert_ne!(depth.data[near_row * 640 + 320], 0);
}

#[test]
fn frames_are_deterministic() {
    let scenario = booth(3);
    let mut a = Renderer::new(&scenario, 2).expect("renderer");
    let mut b = Renderer::new(&scenario, 2).expect("renderer");
    let fa = a.render(T0_NS);
    let _ = b.render(T0_NS + FRAME_NS);
    let fb = b.render(T0_NS);
    assert_eq!(fa.0.data, fb.0.data);
    assert_eq!(fa.1.data, fb.1.data);
    let fc = a.render(T0_NS + FRAME_NS);
    assert_ne!(fa.1.data, fc.1.data);
    let mut other = Renderer::new(&scenario, 1).expect("renderer");
    let _ = other.render(T0_NS);
    let mut reseeded = scenario.clone();
    reseeded.seed ^= 1;
    let mut d = Renderer::new(&reseeded, 2).expect("renderer");
    assert_ne!(d.render(T0_NS).1.data, fa.1.data);
}

#[test]
fn bad_inputs_are_errors() {
    let scenario = booth(2);
    assert!(matches!(
        Renderer::new(&scenario, 2),
        Err(SimError::CameraIndex { index: 2, count: 2 })
    ));
    let mut s = booth(1);
    s.cameras[0].intrinsics.fx = 0.0;
    assert!(matches!(
        Renderer::new(&s, 0),
        Err(SimError::Intrinsics { .. })
    ));
    let mut s = booth(1);
    s.markers[0].radius_m = -1.0;
    assert!(matches!(Renderer::new(&s, 0), Err(SimError::Marker { .. })));
}

#[test]
fn ground_truth_names_markers_and_pose() {
    let scenario = booth(3);
    let r = Renderer::new(&scenario, 0).expect("renderer");
    let truth = r.ground_truth(T0_NS);
    assert_eq!(truth.t_true_ns, T0_NS);
    assert_eq!(truth.markers.len(), 1);
    assert_eq!(truth.markers[0].0, "blue");
    assert_eq!(truth.markers[0].1, scenario.motion.position_at(T0_NS));
    assert_eq!(
        truth.booth_from_camera,
        scenario.cameras[0].booth_from_camera
    );
}

/// Prints the per-frame render time; meaningful in a release build
/// (`cargo test --release -p boothcap-sim render_timing -- --nocapture`).
#[test]
fn render_timing() {
    let scenario = booth(3);
    let mut r = Renderer::new(&scenario, 0).expect("renderer");
    let mut colour = ColorImage::new(640, 480);
    let mut depth = DepthImage::new(640, 480, 0.001);
    let frames = 60;
    let start = std::time::Instant::now();
    for k in 0..frames {
        r.render_into(T0_NS + k * FRAME_NS, &mut colour, &mut depth);
    }
    let into_ms = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
    let start = std::time::Instant::now();
    for k in 0..frames {
        std::hint::black_box(r.render(T0_NS + k * FRAME_NS));
    }
    let alloc_ms = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
    let mut quiet = Renderer::new(&quiet_booth(), 0).expect("renderer");
    let start = std::time::Instant::now();
    for k in 0..frames {
        quiet.render_into(T0_NS + k * FRAME_NS, &mut colour, &mut depth);
    }
    let quiet_ms = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
    println!(
        "640x480 frame: render_into {into_ms:.2} ms, render {alloc_ms:.2} ms, without noise {quiet_ms:.2} ms; spec {:?}",
        scenario.markers[0].spec
    );
}

/// The booth with Kinect v2 cameras (colour and depth apart) and no noise.
fn kinect2_booth() -> Scenario {
    let mut s = quiet_booth();
    crate::CameraModel::Kinect2.apply_all(std::slice::from_mut(&mut s));
    s
}

/// Centroid of the pixels the marker spec accepts.
fn blob_centroid(colour: &ColorImage, spec: &boothcap_vision::marker::MarkerSpec) -> (f64, f64) {
    let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
    for (i, px) in colour.data.chunks_exact(3).enumerate() {
        let (h, s, v) = rgb_to_hsv(px[0], px[1], px[2]);
        let hue_ok = h >= spec.hue.0 && h <= spec.hue.1;
        if hue_ok && s >= spec.sat.0 && v >= spec.val.0 {
            su += (i % colour.width as usize) as f64;
            sv += (i / colour.width as usize) as f64;
            n += 1.0;
        }
    }
    assert!(n > 0.0, "no marker pixels");
    (su / n, sv / n)
}

#[test]
fn kinect2_colour_and_depth_come_from_their_own_viewpoints() {
    let s = kinect2_booth();
    let mut r = Renderer::new(&s, 1).expect("renderer");
    let t = T0_NS + 5 * 377_000_000;
    let (colour, depth) = r.render(t);
    assert_eq!((colour.width, colour.height), (1920, 1080));
    assert_eq!((depth.width, depth.height), (512, 424));
    let cam = r.camera().clone();
    let ball_booth = r.ground_truth(t).markers[0].1;
    // Colour: the blob sits where the colour camera (5.2 cm to the depth camera's right)
    // projects the ball, not where a colour camera at the depth camera's pose would.
    let kc = cam.colour_intrinsics();
    let in_colour = cam.booth_from_colour().inverse() * ball_booth;
    let (pu, pv) = kc.project(&in_colour).expect("in front");
    let (mu, mv) = blob_centroid(&colour, &s.markers[0].spec);
    assert!(
        (mu - pu).abs() < 0.5 && (mv - pv).abs() < 0.5,
        "colour centroid ({mu:.2}, {mv:.2}) vs projection ({pu:.2}, {pv:.2})"
    );
    let registered = kc
        .project(&(cam.booth_from_camera.inverse() * ball_booth))
        .expect("in front");
    assert!(
        (registered.0 - pu).abs() > 15.0,
        "baseline disparity {:.1} px",
        registered.0 - pu
    );
    // Depth: the front surface at the depth camera's pixel under the centre.
    let in_depth = cam.booth_from_camera.inverse() * ball_booth;
    let kd = cam.intrinsics;
    let (du, dv) = kd.project(&in_depth).expect("in front");
    let (u, v) = (du.round(), dv.round());
    let d_mm = f64::from(depth.data[v as usize * 512 + u as usize]);
    let ray = Vector3::new((u - kd.cx) / kd.fx, (v - kd.cy) / kd.fy, 1.0);
    let expect_mm = ray_sphere(&Point3::origin(), &ray, &in_depth, 0.02).expect("hit") * 1e3;
    assert!(
        (d_mm - expect_mm).abs() <= 0.5 + 1e-6,
        "{d_mm} vs {expect_mm}"
    );
}

/// One ball 1 m from the camera, 0.5 m in front of the wall, seen by one registered camera.
fn ball_before_wall(noise: NoiseModel) -> (Scenario, Point3<f64>) {
    let mut s = wall_scenario();
    s.noise = noise;
    let booth_from_camera = s.cameras[0].booth_from_camera;
    let ball = booth_from_camera * Point3::new(0.02, -0.01, 1.0);
    s.motion = Motion::Static { position_m: ball };
    (s, booth_from_camera.inverse() * ball)
}

#[test]
fn flying_pixels_hang_between_the_ball_and_the_wall() {
    let mid_air = |noise: NoiseModel| {
        let (s, centre) = ball_before_wall(noise);
        let mut r = Renderer::new(&s, 0).expect("renderer");
        let (_, depth) = r.render(T0_NS);
        let k = r.camera().intrinsics;
        let (pu, pv) = k.project(&centre).expect("in front");
        let radius_px = k.fx * 0.02 / centre.z;
        let mut rim = Vec::new();
        for (i, &d) in depth.data.iter().enumerate() {
            let z_mm = f64::from(d);
            // Neither on the ball (front surface to centre depth) nor on the wall behind it.
            if d != 0 && z_mm > centre.z * 1e3 + 5.0 && z_mm < 1450.0 {
                let (u, v) = (
                    (i % depth.width as usize) as f64,
                    (i / depth.width as usize) as f64,
                );
                rim.push((u - pu).hypot(v - pv));
            }
        }
        (rim, radius_px)
    };
    let (rim, radius_px) = mid_air(NoiseModel::none());
    assert!(
        rim.is_empty(),
        "no flying pixels without the effect: {rim:?}"
    );
    let (rim, radius_px2) = mid_air(NoiseModel {
        flying_pixels: true,
        ..NoiseModel::none()
    });
    assert_eq!(radius_px, radius_px2);
    assert!(rim.len() >= 10, "{} flying pixels", rim.len());
    for d in &rim {
        assert!(
            (d - radius_px).abs() < 1.5,
            "flying pixel {d:.1} px from the centre"
        );
    }
}

#[test]
fn motion_blur_smears_the_ball_along_its_path() {
    let mut s = quiet_booth();
    let t = T0_NS + 2 * 377_000_000;
    let sharp = Renderer::new(&s, 0).expect("renderer").render(t).0;
    s.cameras[0].exposure_ns = 30_000_000;
    let blurred = Renderer::new(&s, 0).expect("renderer").render(t).0;
    let mut plain = s.clone();
    plain.markers.clear();
    let background = Renderer::new(&plain, 0).expect("renderer").render(t).0;
    let touched = |img: &ColorImage| {
        img.data
            .chunks_exact(3)
            .zip(background.data.chunks_exact(3))
            .filter(|(a, b)| a.iter().zip(*b).any(|(x, y)| x.abs_diff(*y) > 6))
            .count()
    };
    let (n_sharp, n_blurred) = (touched(&sharp), touched(&blurred));
    // The orbit moves 0.4–0.6 m/s: 12–18 mm in 30 ms, several pixels at 2.3 m.
    assert!(
        n_blurred as f64 > n_sharp as f64 * 1.15,
        "blurred {n_blurred} vs sharp {n_sharp} pixels"
    );
    // A symmetric exposure keeps the blob centred on the frame-time position.
    let spec = &s.markers[0].spec;
    let (a, b) = (blob_centroid(&sharp, spec), blob_centroid(&blurred, spec));
    assert!((a.0 - b.0).hypot(a.1 - b.1) < 0.5, "{a:?} vs {b:?}");
}

#[test]
fn frame_grid_has_phase_and_bounded_jitter() {
    let mut cam = booth(3).cameras[1].clone();
    let period = cam.frame_period_ns();
    assert!(cam.exposure_phase_ns > 0 && cam.frame_jitter_ns > 0);
    let dts: Vec<f64> = (0..600)
        .map(|k| (cam.frame_capture_ns(k) - k * period - cam.exposure_phase_ns) as f64)
        .collect();
    let sigma = (dts.iter().map(|d| d * d).sum::<f64>() / dts.len() as f64).sqrt();
    let jitter = cam.frame_jitter_ns as f64;
    assert!(
        (sigma - jitter).abs() < 0.15 * jitter,
        "σ {sigma} vs {jitter}"
    );
    assert!(dts.iter().all(|d| d.abs() <= 3.0 * jitter));
    assert_eq!(
        cam.frame_capture_ns(17),
        cam.frame_capture_ns(17),
        "deterministic"
    );
    let t = 1_700_000_000_000_000_000;
    let k = cam.first_frame_at_or_after(t);
    assert!(k * period + cam.exposure_phase_ns >= t);
    assert!((k - 1) * period + cam.exposure_phase_ns < t);
    cam.frame_jitter_ns = 0;
    assert_eq!(cam.frame_capture_ns(k), k * period + cam.exposure_phase_ns);
}

#[test]
fn flying_pixels_hang_between_a_body_capsule_and_the_wall() {
    // A vertical pole 5 cm thick 1 m in front of the camera, the wall 1.5 m behind it.
    let mid_air = |noise: NoiseModel| {
        let mut s = wall_scenario();
        s.noise = noise;
        let booth_from_camera = s.cameras[0].booth_from_camera;
        let end = |y: f64| crate::Anchor::fixed(booth_from_camera * Point3::new(0.0, y, 1.0));
        s.body = vec![crate::SimCapsule {
            name: "pole".to_owned(),
            rgb: crate::builtin::COVERALL_RGB,
            radius_m: 0.05,
            a: end(-0.3),
            b: end(0.3),
        }];
        let mut r = Renderer::new(&s, 0).expect("renderer");
        let (_, depth) = r.render(T0_NS);
        let k = r.camera().intrinsics;
        // The pole's outline columns, where rays graze it.
        let half_width_px = k.fx * 0.05 / (1.0f64 - 0.05f64.powi(2)).sqrt();
        let (left, right) = (k.cx - half_width_px, k.cx + half_width_px);
        let mut mid = Vec::new();
        for (i, &d) in depth.data.iter().enumerate() {
            let (u, v) = (i % depth.width as usize, i / depth.width as usize);
            let row_on_pole = (v as f64 - k.cy).abs() < k.fy * 0.25;
            // Neither on the pole (0.95–1.0 m) nor on the wall (1.5 m).
            if row_on_pole && d != 0 && d > 1010 && d < 1450 {
                mid.push((u as f64 - left).abs().min((u as f64 - right).abs()));
            }
        }
        mid
    };
    let mid = mid_air(NoiseModel::none());
    assert!(
        mid.is_empty(),
        "no flying pixels without the effect: {mid:?}"
    );
    let mid = mid_air(NoiseModel {
        flying_pixels: true,
        ..NoiseModel::none()
    });
    // Two outline columns over half the image's height, a few pixels wide in all.
    assert!(mid.len() >= 200, "{} flying pixels", mid.len());
    for d in &mid {
        assert!(*d < 1.5, "flying pixel {d:.1} px from the pole's outline");
    }
}

#[test]
fn optics_image_through_the_true_lens_and_read_with_the_depth_bias() {
    // The booth as built: every camera's true intrinsics, lens and depth bias differ from its
    // factory calibration. The ball's depth pixels centre where the true lens images the ball,
    // not where the factory pinhole would, and read the true depth times the scale plus the
    // offset.
    let mut scenario = crate::scenario::booth(3);
    scenario.noise = NoiseModel::none();
    for cam in 0..scenario.cameras.len() {
        let optics = scenario.cameras[cam].optics;
        assert!(!optics.distortion.is_none() && optics.depth_scale_error != 0.0);
        let factory = scenario.cameras[cam].intrinsics;
        let true_k = optics.true_intrinsics(&factory);
        let mut r = Renderer::new(&scenario, cam).expect("renderer");
        let mut moved = 0.0f64;
        for k in 0..8 {
            let t = T0_NS + k * 377_000_000;
            let (_, depth) = r.render(t);
            let truth = r.ground_truth(t);
            let c = truth.booth_from_camera.inverse() * truth.markers[0].1;
            let (pu, pv) = true_k
                .project_distorted(&optics.distortion, &c)
                .expect("in front");
            let (fu, fv) = factory.project(&c).expect("in front");
            moved = moved.max((pu - fu).hypot(pv - fv));
            // The ball's depth pixels near where the true lens images it.
            let window = 525.0 * 0.02 / c.z + 1.0;
            let mut sum = (0.0, 0.0, 0.0, 0usize);
            for v in 0..depth.height as usize {
                for u in 0..depth.width as usize {
                    let d = depth.data[v * depth.width as usize + u];
                    if d != 0
                        && (u as f64 - pu).hypot(v as f64 - pv) < window
                        && f64::from(d) < optics.depth_reading_m(c.z) * 1e3 + 5.0
                    {
                        sum.0 += u as f64;
                        sum.1 += v as f64;
                        sum.2 += f64::from(d);
                        sum.3 += 1;
                    }
                }
            }
            assert!(sum.3 > 20, "cam {cam}: {} pixels", sum.3);
            let n = sum.3 as f64;
            let (mu, mv) = (sum.0 / n, sum.1 / n);
            assert!(
                (mu - pu).abs() < 0.6 && (mv - pv).abs() < 0.6,
                "cam {cam}: centroid ({mu:.2}, {mv:.2}) vs true lens ({pu:.2}, {pv:.2})"
            );
            // The front of the ball is about 0.7 r nearer than its centre over the central
            // pixels; the reading carries the bias on top.
            let front_mm = optics.depth_reading_m(c.z - 0.7 * 0.02) * 1e3;
            assert!(
                (sum.2 / n - front_mm).abs() < 4.0,
                "cam {cam}: mean depth {:.1} mm vs {front_mm:.1} mm",
                sum.2 / n
            );
        }
        // The error is not negligible: the factory pinhole is pixels off somewhere.
        assert!(
            moved > 1.0,
            "cam {cam}: the lens moved the ball by {moved:.2} px only"
        );
    }
}

#[test]
fn a_glossy_ball_has_a_clipped_highlight_that_does_not_move_its_centroid() {
    // The ball 1 m in front of a camera looking level at a wall, lit from above: the
    // highlight sits on the ball's upper half, most of the way to its rim.
    let (mut s, c) = ball_before_wall(NoiseModel::none());
    let matte = Renderer::new(&s, 0).expect("renderer").render(T0_NS).0;
    s.cameras[0].gloss = crate::realism::BALL_GLOSS;
    let glossy = Renderer::new(&s, 0).expect("renderer").render(T0_NS).0;
    let k = s.cameras[0].intrinsics;
    let (pu, pv) = k.project(&c).expect("in front");
    let radius_px = k.fx * 0.02 / c.z;
    // The brightest pixel on the ball is clipped, grey-white, and above the centre.
    let (mut best, mut at) = (0u32, (0usize, 0usize));
    for v in 0..k.height as usize {
        for u in 0..k.width as usize {
            if (u as f64 - pu).hypot(v as f64 - pv) < radius_px {
                let i = 3 * (v * k.width as usize + u);
                let sum = glossy.data[i..i + 3].iter().map(|&x| u32::from(x)).sum();
                if sum > best {
                    (best, at) = (sum, (u, v));
                }
            }
        }
    }
    let i = 3 * (at.1 * k.width as usize + at.0);
    let px = &glossy.data[i..i + 3];
    let (_, sat, _) = rgb_to_hsv(px[0], px[1], px[2]);
    assert!(
        px.iter().any(|&x| x >= 250) && sat < 80,
        "highlight {px:?} at {at:?}"
    );
    assert!(
        (at.1 as f64) < pv - 0.3 * radius_px,
        "highlight at {at:?}, centre {pv:.1}"
    );
    // It punches a hole in the threshold mask, which moves the mask's centroid down, away
    // from it; the tracker's centroid counts the clipped pixels as the ball's and stays put.
    let spec = &s.markers[0].spec;
    let hole = glossy
        .data
        .chunks_exact(3)
        .zip(matte.data.chunks_exact(3))
        .filter(|(g, m)| {
            let (h, s, v) = rgb_to_hsv(m[0], m[1], m[2]);
            let (h2, s2, v2) = rgb_to_hsv(g[0], g[1], g[2]);
            spec.contains_hsv(h, s, v) && !spec.contains_hsv(h2, s2, v2)
        });
    let hole_px = hole.count();
    let mask = blob_centroid(&glossy, spec);
    let found = boothcap_vision::marker::detect(glossy.view(), spec, None, None).expect("found");
    let matte_found =
        boothcap_vision::marker::detect(matte.view(), spec, None, None).expect("found");
    println!(
        "highlight {px:?}, hole {hole_px} px of {:.0}; mask centroid off by {:.3} px, \
         tracker {:.3} px (matte {:.3} px)",
        std::f64::consts::PI * radius_px * radius_px,
        (mask.1 - pv),
        found.v - pv,
        matte_found.v - pv
    );
    assert!(hole_px >= 8, "{hole_px} pixels of highlight");
    assert!(
        mask.1 - pv > 0.1,
        "mask centroid {mask:?} vs ({pu:.2}, {pv:.2})"
    );
    assert!(
        (found.u - pu).abs() < 0.1 && (found.v - pv).abs() < 0.1,
        "tracker centroid ({:.2}, {:.2}) vs ({pu:.2}, {pv:.2})",
        found.u,
        found.v
    );
}

#[test]
fn colour_sensor_noise_grows_with_the_signal() {
    // The wall's colour with and without the sensor model: the residual's σ per level follows
    // the photon-transfer curve.
    let mut s = wall_scenario();
    s.noise = NoiseModel::none();
    let clean = Renderer::new(&s, 0).expect("renderer").render(T0_NS).0;
    let sensor = crate::realism::SimColourSensor {
        read_sigma_levels: 1.5,
        full_scale_electrons: 3000.0,
    };
    s.cameras[0].colour_sensor = Some(sensor);
    let mut r = Renderer::new(&s, 0).expect("renderer");
    let mut buckets: Vec<(f64, f64, f64)> = vec![(0.0, 0.0, 0.0); 256];
    for k in 0..4 {
        let noisy = r.render(T0_NS + k * FRAME_NS).0;
        for (&c, &n) in clean.data.iter().zip(&noisy.data) {
            let e = f64::from(n) - f64::from(c);
            let b = &mut buckets[usize::from(c)];
            *b = (b.0 + 1.0, b.1 + e, b.2 + e * e);
        }
    }
    let mut checked = 0;
    for (level, &(n, sum, sum2)) in buckets.iter().enumerate() {
        if n < 5000.0 || !(20..235).contains(&level) {
            continue;
        }
        let sigma = (sum2 / n - (sum / n).powi(2)).sqrt();
        let want = sensor.sigma_levels(level as f64);
        assert!(
            (sigma / want - 1.0).abs() < 0.1,
            "level {level}: σ {sigma:.2} vs {want:.2}"
        );
        assert!((sum / n).abs() < 0.2, "level {level}: mean {:.2}", sum / n);
        checked += 1;
    }
    assert!(checked >= 3, "{checked} levels checked");
}

#[test]
fn rolling_shutter_draws_each_row_band_at_its_instant() {
    // The ball rises at 2 m/s 1 m in front of the camera; rows are read top to bottom over
    // 20 ms, so the ball near the top of the image is drawn where it was several ms before
    // the frame's instant.
    let (mut s, _) = ball_before_wall(NoiseModel::none());
    let cam = s.cameras[0].clone();
    let start = cam.booth_from_camera * Point3::new(0.0, 0.6, 1.0);
    let end = cam.booth_from_camera * Point3::new(0.0, -0.6, 1.0);
    s.motion = Motion::Polyline {
        waypoints_m: vec![start, end],
        speed_mps: 2.0,
    };
    s.cameras[0].readout_ns = 20_000_000;
    let mut r = Renderer::new(&s, 0).expect("renderer");
    let spec = s.markers[0].spec.clone();
    let k = cam.intrinsics;
    // The path starts below the camera's axis at time 0 (a multiple of its period).
    for step in [120i64, 240, 420] {
        // Near the bottom, the middle and the top of the image.
        let t = step * 1_000_000;
        let colour = r.render(t).0;
        let (_, v) = blob_centroid(&colour, &spec);
        let dt = ((v + 0.5) / f64::from(k.height) - 0.5) * 20e6;
        let at = |t_ns: f64| {
            let p = cam.booth_from_camera.inverse() * s.motion.position_at(t_ns.round() as i64);
            k.project(&p).expect("in front").1
        };
        assert!(
            (at(t as f64 + dt) - v).abs() < 0.3,
            "row {v:.1}: {:.1} px off its instant",
            at(t as f64 + dt) - v
        );
        if dt.abs() > 4e6 {
            assert!(
                (at(t as f64) - v).abs() > 3.0,
                "row {v:.1} drawn at the frame instant"
            );
        }
    }
}
