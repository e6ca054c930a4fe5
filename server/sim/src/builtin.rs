//! The named built-in scenarios: `static` (a ball held still at the seed's eight distances),
//! `dynamic` (the seed's robot test path at four speeds), `occlusion` (the painter's body passes
//! between the gun and camera 0) and `booth` (a painter's raster strokes over a panel, with the
//! trigger LED lit while spraying) and `wand` (a marker waved through the shared volume, for
//! calibrating the cameras against each other).
//!
//! Each returns one [`Scenario`] per phase; the phases follow one another in true time, as in one
//! recording session.

use crate::SimError;
use crate::motion::Motion;
use crate::noise::NoiseModel;
use crate::scenario::{
    Anchor, CLOCK_OFFSETS_MS, DEFAULT_START_NS, FRAME_JITTER_NS, Phase, Scenario, SimCamera,
    SimCapsule, SimMarker, exposure_phase_ns,
};
use crate::scene::{Material, Scene, SceneBox};
use crate::tool::{Attitude, SimTool};
use boothcap_geometry::math::{Isometry3, Point3, Vector3, look_at};
use boothcap_vision::camera::Intrinsics;
use std::f64::consts::TAU;

/// The names [`builtin`] accepts.
pub const BUILTIN: &[&str] = &["static", "dynamic", "occlusion", "booth", "wand"];

/// The seed's static test distances, metres.
pub const STATIC_DISTANCES_M: [f64; 8] = [0.6, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0];
/// The seed's dynamic test speeds, metres per second.
pub const DYNAMIC_SPEEDS_MPS: [f64; 4] = [0.25, 0.5, 0.75, 1.0];

/// Frames per static phase (3 s at 30 fps).
const STATIC_FRAMES: i64 = 90;
/// Cycles of the robot path per dynamic phase.
const DYNAMIC_CYCLES: i64 = 10;
/// Half extents of the dynamic test's box path: 4·(0.125 + 0.1 + 0.075) = 1.2 m per cycle, so
/// the four speeds take 100 s of simulated time in all.
const DYNAMIC_HALF_EXTENT_M: [f64; 3] = [0.125, 0.1, 0.075];
/// Length of the `occlusion` and `booth` scenarios.
const LONG_DURATION_NS: i64 = 20_000_000_000;
/// Clothing (a painter's white coverall) and skin: low saturation or orange hue, outside the
/// blue ball's and green LED's HSV ranges under any shading.
pub const COVERALL_RGB: [u8; 3] = [206, 204, 198];
pub const SKIN_RGB: [u8; 3] = [196, 150, 122];

const SEED: u64 = 0x5EED_B007;

/// The built-in scenario set `name` with `cameras` cameras (at least one).
pub fn builtin(name: &str, cameras: usize) -> Result<Vec<Scenario>, SimError> {
    if cameras == 0 {
        return Err(SimError::Cameras {
            reason: "a scenario needs at least one camera".to_owned(),
        });
    }
    let mut scenarios = match name {
        "static" => static_scenarios(cameras),
        "dynamic" => dynamic_scenarios(cameras),
        "occlusion" => vec![occlusion_scenario(cameras)],
        "booth" => vec![booth_scenario(cameras)],
        "wand" => vec![wand_scenario(cameras)],
        _ => {
            return Err(SimError::UnknownScenario {
                name: name.to_owned(),
                known: BUILTIN.join(", "),
            });
        }
    };
    // Every realism factor is on in every built-in scenario.
    crate::Realism::default().apply(&mut scenarios);
    Ok(scenarios)
}

/// A camera named `cam{i}` at `eye` looking at `target`, 30 fps, with the booth's clock offsets.
fn camera(i: usize, eye: Point3<f64>, target: Point3<f64>, intrinsics: Intrinsics) -> SimCamera {
    let clock_offset_ms =
        CLOCK_OFFSETS_MS[i % CLOCK_OFFSETS_MS.len()] + 13 * (i / CLOCK_OFFSETS_MS.len()) as i64;
    SimCamera {
        clock_offset_ns: clock_offset_ms * 1_000_000,
        exposure_phase_ns: exposure_phase_ns(i),
        frame_jitter_ns: FRAME_JITTER_NS,
        ..SimCamera::new(
            format!("cam{i}"),
            intrinsics,
            look_at(&eye, &target, &Vector3::z()),
        )
    }
}

/// The point `distance_m` from `target` at azimuth `azimuth_rad` and elevation `elevation_rad`.
fn on_sphere(
    target: &Point3<f64>,
    distance_m: f64,
    azimuth_rad: f64,
    elevation_rad: f64,
) -> Point3<f64> {
    target
        + Vector3::new(
            azimuth_rad.cos() * elevation_rad.cos(),
            azimuth_rad.sin() * elevation_rad.cos(),
            elevation_rad.sin(),
        ) * distance_m
}

/// Ring azimuths: evenly spaced, starting 30° off the x axis like the demo booth.
fn ring_azimuth_rad(i: usize, n: usize) -> f64 {
    TAU * i as f64 / n as f64 + 30f64.to_radians()
}

fn work_centre() -> Point3<f64> {
    Point3::from(Vector3::from(Scenario::WORK_CENTRE_M))
}

/// `static`: the ball still at the work centre, every camera on a ring at `distance_m` from it,
/// 10° above it, looking at it; Kinect v2 depth intrinsics (colour registered to depth).
fn static_scenarios(n: usize) -> Vec<Scenario> {
    let ball = work_centre();
    let mut start_ns = DEFAULT_START_NS;
    STATIC_DISTANCES_M
        .iter()
        .enumerate()
        .map(|(phase_index, &distance_m)| {
            // The room grows so the farthest ring stays inside its walls.
            let scene = Scene::booth((distance_m + 1.0).max(2.8), 0.75);
            let cameras = (0..n)
                .map(|i| {
                    let eye = on_sphere(
                        &ball,
                        distance_m,
                        ring_azimuth_rad(i, n),
                        10f64.to_radians(),
                    );
                    camera(i, eye, ball, Intrinsics::kinect_v2_depth())
                })
                .collect();
            let duration_ns = STATIC_FRAMES * 1_000_000_000 / 30;
            let s = Scenario {
                name: "static".to_owned(),
                phase: Phase {
                    label: format!("{distance_m:.1} m"),
                    distance_m: Some(distance_m),
                    speed_mps: None,
                },
                cameras,
                markers: vec![SimMarker::blue(&scene.lighting)],
                motion: Motion::Static { position_m: ball },
                body: Vec::new(),
                spray: None,
                tool: None,
                noise: NoiseModel::kinect_v2(),
                seed: SEED ^ (0x100 + phase_index as u64),
                scene,
                start_ns,
                duration_ns,
            };
            start_ns += duration_ns;
            s
        })
        .collect()
}

/// `dynamic`: the robot test path (a 0.25 × 0.2 × 0.15 m box's edges, corners in all three
/// axes) around the work centre, ten cycles at each speed; cameras on a ring 2 m out and 0.6 m
/// up (2.09 m from the centre), Kinect v2 depth intrinsics.
fn dynamic_scenarios(n: usize) -> Vec<Scenario> {
    let centre = work_centre();
    let scene = Scene::booth(2.8, 0.75);
    let cameras: Vec<SimCamera> = (0..n)
        .map(|i| {
            let a = ring_azimuth_rad(i, n);
            let eye = Point3::new(2.0 * a.cos(), 2.0 * a.sin(), centre.z + 0.6);
            camera(i, eye, centre, Intrinsics::kinect_v2_depth())
        })
        .collect();
    let mut start_ns = DEFAULT_START_NS;
    DYNAMIC_SPEEDS_MPS
        .iter()
        .enumerate()
        .map(|(phase_index, &speed_mps)| {
            let motion =
                Motion::robot_test_path(centre, Vector3::from(DYNAMIC_HALF_EXTENT_M), speed_mps);
            let period_ns = motion.period_ns().unwrap_or(1_000_000_000);
            // Start each phase at a corner of the path, so its ten cycles are whole.
            let phase_start_ns = start_ns - start_ns.rem_euclid(period_ns) + period_ns;
            let duration_ns = DYNAMIC_CYCLES * period_ns;
            let s = Scenario {
                name: "dynamic".to_owned(),
                phase: Phase {
                    label: format!("{speed_mps:.2} m/s"),
                    distance_m: None,
                    speed_mps: Some(speed_mps),
                },
                cameras: cameras.clone(),
                markers: vec![SimMarker::blue(&scene.lighting)],
                motion,
                body: Vec::new(),
                spray: None,
                tool: None,
                noise: NoiseModel::kinect_v2(),
                seed: SEED ^ (0x200 + phase_index as u64),
                scene: scene.clone(),
                start_ns: phase_start_ns,
                duration_ns,
            };
            start_ns = phase_start_ns + duration_ns;
            s
        })
        .collect()
}

/// A body point that sways along `direction_booth` (amplitude included) about `centre_m` with
/// period `period_ns`.
fn swaying(centre_m: Point3<f64>, direction_booth: Vector3<f64>, period_ns: i64) -> Anchor {
    Anchor::path(Motion::Lissajous {
        centre_m,
        amplitude_m: direction_booth,
        harmonics: [1, 1, 1],
        phase_rad: [0.0; 3],
        period_ns,
    })
}

/// `occlusion`: the ball drifts slowly about the work centre while the painter's torso and head
/// walk to and fro across camera 0's line of sight, 0.7 m in front of the ball; the other
/// cameras, at least 60° round the ring, keep seeing it. Registered 640×480 cameras on a ring
/// 2.2 m out, 1.6 m high.
fn occlusion_scenario(n: usize) -> Scenario {
    let centre = work_centre();
    let scene = Scene::booth(2.8, 0.75);
    let cameras: Vec<SimCamera> = (0..n)
        .map(|i| {
            let a = ring_azimuth_rad(i, n);
            let eye = Point3::new(2.2 * a.cos(), 2.2 * a.sin(), 1.6);
            camera(i, eye, centre, Intrinsics::kinect_v1())
        })
        .collect();
    let a0 = ring_azimuth_rad(0, n);
    let towards_cam0 = Vector3::new(a0.cos(), a0.sin(), 0.0);
    let lateral = Vector3::new(-a0.sin(), a0.cos(), 0.0);
    let walk_period_ns = 5_000_000_000;
    let body_at = |z_m: f64| {
        let mut p = centre + towards_cam0 * 0.7;
        p.z = z_m;
        swaying(p, lateral * 0.4, walk_period_ns)
    };
    let body = vec![
        SimCapsule {
            name: "torso".to_owned(),
            rgb: COVERALL_RGB,
            radius_m: 0.18,
            a: body_at(0.85),
            b: body_at(1.42),
        },
        SimCapsule {
            name: "head".to_owned(),
            rgb: SKIN_RGB,
            radius_m: 0.1,
            a: body_at(1.68),
            b: body_at(1.72),
        },
    ];
    Scenario {
        name: "occlusion".to_owned(),
        phase: Phase::named("occlusion"),
        cameras,
        markers: vec![SimMarker::blue(&scene.lighting)],
        motion: Motion::Lissajous {
            centre_m: centre,
            amplitude_m: Vector3::new(0.1, 0.1, 0.05),
            harmonics: [1, 1, 2],
            phase_rad: [0.0, std::f64::consts::FRAC_PI_2, 0.0],
            period_ns: 7_000_000_000,
        },
        body,
        spray: None,
        tool: None,
        noise: NoiseModel::kinect_v2(),
        seed: SEED ^ 0x300,
        scene,
        start_ns: DEFAULT_START_NS,
        duration_ns: LONG_DURATION_NS,
    }
}

/// `booth`: a painter sprays a 0.9 × 0.5 m panel (centre 1.2 m high, turned 20°) in five
/// horizontal passes with semicircular turnarounds, 0.25 m from its face at 0.5 m/s, down the
/// panel and back up (20 s a loop). The gun's blue ball rides the path, magenta and yellow
/// balls 13 cm behind it make the gun a rigid body (`gun`, see [`booth_gun`]) that turns with
/// the painter's wrist; a green trigger LED on the gun's back is lit during strokes only. The painter's torso, head and right arm (capsules)
/// move with the hand and hide the gun from some cameras at times. Registered 640×480 cameras
/// high on the painter's side of the panel, 2.3 m out and 2.4 m up.
fn booth_scenario(n: usize) -> Scenario {
    let panel_centre = Point3::new(0.0, 0.0, 1.2);
    let mut scene = Scene::booth(2.8, 1.45);
    let yaw = 20f64.to_radians();
    let panel_from_local = Isometry3::new(panel_centre.coords, Vector3::z() * yaw);
    // Panel axes: `across` along its width, `facing` the painter's view direction (the face's
    // normal points at -facing), the painter's right is `across`.
    let across = panel_from_local.transform_vector(&Vector3::x());
    let facing = panel_from_local.transform_vector(&Vector3::y());
    let beside_m = panel_centre - across * 0.95 - facing * 0.3;
    scene.boxes.extend(booth_distractor(
        Point3::new(beside_m.x, beside_m.y, 0.0),
        yaw,
    ));
    let standoff_m = 0.015 + 0.25;
    let origin = panel_centre - across * 0.55 - facing * standoff_m + Vector3::z() * 0.2;
    let motion = Motion::Raster {
        origin_m: origin,
        across_booth: across,
        down_booth: -Vector3::z(),
        stroke_m: 1.1,
        row_step_m: 0.1,
        rows: 5,
        speed_mps: 0.5,
    };
    // The mean tool position: the middle of the raster.
    let tool_mean = panel_centre - facing * standoff_m;
    // A body point that follows `weight` of the hand's excursion about `rest_m`.
    let follows = |rest_m: Point3<f64>, weight: f64| Anchor {
        path: Motion::Static {
            position_m: Point3::from((rest_m.coords - tool_mean.coords * weight) / (1.0 - weight)),
        },
        tool_weight: weight,
        offset_m: Vector3::zeros(),
    };
    let body_base = panel_centre - facing * 0.85;
    let at_height = |p: Point3<f64>, z_m: f64| Point3::new(p.x, p.y, z_m);
    let shoulder = at_height(body_base + across * 0.19, 1.42);
    let elbow = Anchor {
        offset_m: Vector3::new(0.0, 0.0, -0.18),
        ..follows(
            Point3::from((shoulder.coords + tool_mean.coords) / 2.0),
            0.5,
        )
    };
    let body = vec![
        SimCapsule {
            name: "torso".to_owned(),
            rgb: COVERALL_RGB,
            radius_m: 0.17,
            a: follows(at_height(body_base, 0.95), 0.15),
            b: follows(at_height(body_base, 1.38), 0.3),
        },
        SimCapsule {
            name: "head".to_owned(),
            rgb: SKIN_RGB,
            radius_m: 0.1,
            a: follows(at_height(body_base, 1.64), 0.3),
            b: follows(at_height(body_base, 1.68), 0.3),
        },
        SimCapsule {
            name: "upper_arm".to_owned(),
            rgb: COVERALL_RGB,
            radius_m: 0.05,
            a: follows(shoulder, 0.3),
            b: elbow.clone(),
        },
        SimCapsule {
            name: "forearm".to_owned(),
            rgb: COVERALL_RGB,
            radius_m: 0.04,
            a: elbow,
            // The hand grips the gun behind and below the ball (tool frame: x towards the
            // panel, z up).
            b: Anchor::tool(Vector3::new(-0.1, 0.0, -0.06)),
        },
    ];
    // Cameras on the painter's side: azimuths spread over 150° about the direction the painter
    // comes from, bunched on the left (away from the spraying arm) so none looks straight over
    // the painter's head or along the arm.
    let behind = (-facing.y).atan2(-facing.x);
    let cameras: Vec<SimCamera> = (0..n)
        .map(|i| {
            let spread = if n == 1 {
                0.8
            } else {
                -0.85 + 1.65 * (i as f64 / (n - 1) as f64).powf(1.6)
            };
            let a = behind + spread * std::f64::consts::PI * 0.5;
            let eye = Point3::new(
                panel_centre.x + 2.3 * a.cos(),
                panel_centre.y + 2.3 * a.sin(),
                2.4,
            );
            camera(i, eye, tool_mean, Intrinsics::kinect_v1())
        })
        .collect();
    let (markers, tool) = booth_gun(&scene, facing.y.atan2(facing.x));
    Scenario {
        name: "booth".to_owned(),
        phase: Phase::named("booth"),
        cameras,
        markers,
        motion,
        body,
        spray: None,
        tool: Some(tool),
        noise: NoiseModel::kinect_v2(),
        seed: SEED ^ 0x400,
        scene,
        start_ns: DEFAULT_START_NS,
        duration_ns: LONG_DURATION_NS,
    }
}

/// The name of the `booth` scenario's same-hue distractor (a scene box).
pub const BOOTH_DISTRACTOR: &str = "distractor: blue part";

/// A blue part of the blue ball's own paint (25 × 18 cm, 3 cm thick) on a grey rack whose foot is
/// at `foot_m` (booth frame), turned by `yaw_rad` like the panel: a thing of the marker's hue in
/// the cameras' view, 35 cm beside the first stroke's start, that the tracker must reject by
/// its size at its depth.
fn booth_distractor(foot_m: Point3<f64>, yaw_rad: f64) -> [SceneBox; 2] {
    let rack_half = Vector3::new(0.03, 0.03, 0.45);
    let part_half = Vector3::new(0.125, 0.015, 0.09);
    let at = |z_m: f64| Isometry3::new(foot_m.coords + Vector3::z() * z_m, Vector3::z() * yaw_rad);
    [
        SceneBox {
            name: "rack".to_owned(),
            booth_from_box: at(rack_half.z),
            half_extents_m: rack_half,
            material: Material::Solid {
                rgb: [120, 120, 118],
            },
        },
        SceneBox {
            name: BOOTH_DISTRACTOR.to_owned(),
            booth_from_box: at(2.0 * rack_half.z + part_half.z),
            half_extents_m: part_half,
            material: Material::Solid {
                rgb: BOOTH_BLUE_RGB,
            },
        },
    ]
}

/// The paint of the `booth` gun's blue ball.
const BOOTH_BLUE_RGB: [u8; 3] = [28, 64, 205];

/// The tool-frame positions of the `booth` gun's balls (x along the nozzle towards the panel,
/// y to the painter's left, z up; metres from the blue ball, the tool point): a triangle about
/// 13 cm a side on the gun's top, non-collinear so the gun's orientation follows from them.
pub const BOOTH_GUN_MARKERS_TOOL_M: [(&str, [f64; 3]); 3] = [
    ("blue", [0.0, 0.0, 0.0]),
    ("magenta", [-0.11, 0.065, -0.01]),
    ("yellow", [-0.11, -0.065, 0.01]),
];

/// The `booth` gun's nozzle tip (TCP) in its tool frame: 8 cm in front of the blue ball and
/// 5 cm below it, so the tip sprays from about 17 cm off the panel.
pub const BOOTH_GUN_TCP_TOOL_M: [f64; 3] = [0.08, 0.0, -0.05];

/// The name of the `booth` gun as a rigid body.
pub const BOOTH_GUN: &str = "gun";

/// The `booth` gun: blue, magenta and yellow 2 cm balls (hues 114, 155 and 26 in OpenCV's
/// 0–179, apart from each other, from the green trigger LED's 65 and from skin and the
/// coverall, which are too little saturated), the trigger LED on its back, and its
/// orientation: pointing at the panel (`yaw_rad` about the vertical) with a painter's wrist
/// motion, ±12° of yaw, ±8° of pitch and ±10° of roll over a few seconds each.
pub(crate) fn booth_gun(scene: &Scene, yaw_rad: f64) -> (Vec<SimMarker>, SimTool) {
    let mut markers: Vec<SimMarker> = BOOTH_GUN_MARKERS_TOOL_M
        .iter()
        .map(|(name, offset)| {
            let rgb = match *name {
                "blue" => BOOTH_BLUE_RGB,
                "magenta" => [205, 40, 170],
                _ => [215, 190, 30],
            };
            SimMarker::new(*name, rgb, 0.02, &scene.lighting).at_offset(Vector3::from(*offset))
        })
        .collect();
    // Second, where the trigger LED has always been in this scenario's marker list.
    markers.insert(
        1,
        SimMarker::trigger_led(&scene.lighting, Vector3::new(-0.05, 0.0, 0.025)),
    );
    let tool = SimTool {
        name: BOOTH_GUN.to_owned(),
        attitude: Attitude {
            rest_rad: [yaw_rad, 0.0, 0.0],
            amplitude_rad: [12f64.to_radians(), 8f64.to_radians(), 10f64.to_radians()],
            period_ns: [3_700_000_000, 2_900_000_000, 5_300_000_000],
            phase_rad: [0.0, 1.0, 2.0],
        },
        tcp_tool_m: Vector3::from(BOOTH_GUN_TCP_TOOL_M),
        pivot: false,
        aim: None,
    };
    (markers, tool)
}

/// Length of the `wand` scenario: 30 s, what a user spends waving a wand in a booth.
const WAND_DURATION_NS: i64 = 30_000_000_000;

/// `wand`: the blue ball waved through a 0.8 × 0.8 × 0.7 m volume about the work centre on a
/// Lissajous path whose three frequencies (2, 3 and 5 cycles in 30 s) fill the box, at up to
/// 0.4 m/s; cameras on a ring 2.2 m out, 1.9 m up (0.7 m above the centre), looking at it, at
/// different heights by ±0.15 m so no two share a plane. Kinect v2 depth intrinsics. What a
/// user does to calibrate the cameras against each other.
fn wand_scenario(n: usize) -> Scenario {
    let centre = work_centre();
    let scene = Scene::booth(2.8, 0.75);
    let cameras: Vec<SimCamera> = (0..n)
        .map(|i| {
            let a = ring_azimuth_rad(i, n);
            let dz = [0.0, 0.15, -0.15][i % 3];
            let eye = Point3::new(2.2 * a.cos(), 2.2 * a.sin(), centre.z + 0.7 + dz);
            camera(i, eye, centre, Intrinsics::kinect_v2_depth())
        })
        .collect();
    Scenario {
        name: "wand".to_owned(),
        phase: Phase::named("wand"),
        cameras,
        markers: vec![SimMarker::blue(&scene.lighting)],
        motion: Motion::Lissajous {
            centre_m: centre,
            amplitude_m: Vector3::new(0.4, 0.4, 0.35),
            harmonics: [2, 3, 5],
            phase_rad: [0.0, 0.7, 1.9],
            period_ns: WAND_DURATION_NS,
        },
        body: Vec::new(),
        spray: None,
        tool: None,
        noise: NoiseModel::kinect_v2(),
        seed: SEED ^ 0x500,
        scene,
        start_ns: DEFAULT_START_NS,
        duration_ns: WAND_DURATION_NS,
    }
}

/// A wand phase for `scenario`'s cameras: its scene and cameras, its first marker waved without
/// the painter through a 0.8 × 0.8 × 0.7 m volume about the middle of the scenario's marker
/// path (like [`builtin`]`("wand")`; smaller when a camera is nearer than 1.2 m), over `duration_ns` ending 1 s before the scenario starts.
/// What `eval` calibrates the cameras with before it measures.
pub fn wand_phase_for(scenario: &Scenario, duration_ns: i64) -> Scenario {
    let samples = 64;
    let first = scenario.markers.first().map(|m| m.name.clone());
    let sum = (0..samples)
        .filter_map(|k| {
            let t = scenario.start_ns + scenario.duration_ns / samples * k;
            scenario
                .marker_positions_at(t)
                .into_iter()
                .find(|(n, _)| Some(n) == first.as_ref())
                .map(|(_, p)| p.coords)
        })
        .fold((Vector3::zeros(), 0usize), |(s, n), p| (s + p, n + 1));
    let centre = if sum.1 > 0 {
        Point3::from(sum.0 / sum.1 as f64)
    } else {
        work_centre()
    };
    // Cameras close to the work (the static test's 0.6 m ring) see a smaller volume: keep the
    // wand within a third of the distance to the nearest camera, so it stays in view and in
    // depth range.
    let nearest_m = scenario
        .cameras
        .iter()
        .map(|c| (c.booth_from_camera.translation.vector - centre.coords).norm())
        .fold(f64::INFINITY, f64::min);
    let scale = (nearest_m / 3.0 / 0.4).min(1.0);
    let mut wand = scenario.clone();
    wand.name = format!("{}-wand", scenario.name);
    wand.phase = Phase::named("wand");
    wand.markers.truncate(1);
    for m in &mut wand.markers {
        m.offset_m = Vector3::zeros();
        m.trigger_led = false;
    }
    wand.body = Vec::new();
    // The wand is one ball on a stick: no tool that turns.
    wand.tool = None;
    wand.motion = Motion::Lissajous {
        centre_m: centre,
        amplitude_m: Vector3::new(0.4, 0.4, 0.35) * scale,
        harmonics: [2, 3, 5],
        phase_rad: [0.0, 0.7, 1.9],
        period_ns: duration_ns.max(1),
    };
    wand.seed = scenario.seed ^ 0x5a5a;
    wand.start_ns = scenario.start_ns - duration_ns - 1_000_000_000;
    wand.duration_ns = duration_ns;
    wand
}

#[cfg(test)]
#[path = "builtin_tests.rs"]
mod tests;
