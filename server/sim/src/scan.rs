//! Scan scenarios: the booth's part (a block with a pocket, [`ScanPart`]) on a stand, seen by a
//! ring of fixed cameras (`booth_scan`) or by one camera carried around it by hand
//! (`HandheldScan`); the true surfaces come with the scene ([`Scene::distance_to_surface_m`]).

use crate::SimError;
use crate::motion::Motion;
use crate::noise::NoiseModel;
use crate::part::ScanPart;
use crate::render::Renderer;
use crate::scenario::{DEFAULT_START_NS, Phase, Scenario, SimCamera};
use crate::scene::{Material, Scene, SceneBox};
use boothcap_geometry::math::{Isometry3, Point3, Vector3, look_at};
use boothcap_vision::camera::Intrinsics;
use boothcap_vision::image::DepthImage;
use std::f64::consts::TAU;

/// Height of the part's bottom face (the top of its stand), metres.
pub const PART_BOTTOM_M: f64 = 0.8;
/// The part's turn about the vertical, radians (so no face is square to a camera ring axis).
const PART_YAW_RAD: f64 = 0.35;
/// A frame period of 30 fps, ns.
const PERIOD_NS: i64 = 33_333_333;

/// The booth with the scan part on a post instead of the painter's panel: floor, walls, a
/// 6 × 6 cm post from the floor to [`PART_BOTTOM_M`] and the part on it.
pub fn scan_scene() -> Scene {
    let mut scene = Scene::booth(2.8, 0.75);
    scene.boxes.clear();
    let post_half = Vector3::new(0.03, 0.03, PART_BOTTOM_M / 2.0);
    scene.boxes.push(SceneBox {
        name: "post".to_owned(),
        booth_from_box: Isometry3::new(Vector3::new(0.0, 0.0, post_half.z), Vector3::zeros()),
        half_extents_m: post_half,
        material: Material::Solid {
            rgb: [128, 128, 126],
        },
    });
    scene.parts.push(ScanPart::pocket_block(
        [0.0, 0.0],
        PART_BOTTOM_M,
        PART_YAW_RAD,
    ));
    scene
}

/// The centre of the scan part's bounding box, booth frame: where the scan cameras look.
pub fn part_centre() -> Point3<f64> {
    let scene = scan_scene();
    let (lo, hi) = scene.parts[0].bounds_booth_m();
    Point3::from((lo.coords + hi.coords) / 2.0)
}

/// A scan scenario around `scan_scene` with `cameras` (no markers, nothing moves), Kinect v2
/// depth noise with flying pixels, `frames` frames at 30 fps.
fn scan_scenario(name: &str, cameras: Vec<SimCamera>, frames: usize) -> Scenario {
    Scenario {
        name: name.to_owned(),
        phase: Phase::named("scan"),
        cameras,
        markers: Vec::new(),
        motion: Motion::Static {
            position_m: part_centre(),
        },
        tool: None,
        body: Vec::new(),
        spray: None,
        noise: NoiseModel::kinect_v2(),
        seed: 0x5CA7_0001,
        scene: scan_scene(),
        start_ns: DEFAULT_START_NS,
        duration_ns: frames.max(1) as i64 * PERIOD_NS,
    }
}

/// `cameras` fixed registered 640×480 cameras on a ring 1.2 m (horizontally) around the part,
/// alternately 0.55 and 0.8 m above it, looking at it; `frames` frames each. With
/// `optics_errors` every camera gets the booth's lens and depth errors ([`crate::Realism`]:
/// true intrinsics, distortion and depth bias off the factory values); without, its optics are
/// as its factory calibration says.
pub fn booth_scan(cameras: usize, frames: usize, optics_errors: bool) -> Scenario {
    let centre = part_centre();
    let cams = (0..cameras)
        .map(|i| {
            let azimuth = TAU * i as f64 / cameras as f64 + 0.3;
            let up_m = if i % 2 == 0 { 0.55 } else { 0.8 };
            let eye = centre + Vector3::new(1.2 * azimuth.cos(), 1.2 * azimuth.sin(), up_m);
            let mut c = SimCamera::new(
                format!("cam{i}"),
                Intrinsics::kinect_v1(),
                look_at(&eye, &centre, &Vector3::z()),
            );
            if optics_errors {
                let realism = crate::Realism {
                    latency: false,
                    usb_jitter: false,
                    clock_offset: false,
                    clock_drift: false,
                    network: false,
                    ..crate::Realism::default()
                };
                realism.apply_to_camera(&mut c);
            }
            c
        })
        .collect();
    scan_scenario("booth-scan", cams, frames)
}

/// One camera carried by hand around the part: `frames` frames at 30 fps along a 120° arc,
/// 0.75–0.9 m from the part and 30–45° above it, with a hand's few millimetres of shake.
#[derive(Clone, Debug)]
pub struct HandheldScan {
    /// The scenario of the first pose (its one camera is moved for every frame).
    pub scenario: Scenario,
    /// The camera's true `booth_from_camera` per frame: ground truth, for scoring only.
    pub booth_from_camera_true: Vec<Isometry3<f64>>,
}

impl HandheldScan {
    pub fn new(frames: usize) -> Self {
        let centre = part_centre();
        let n = frames.max(1);
        let poses: Vec<Isometry3<f64>> = (0..n)
            .map(|k| {
                let s = k as f64 / (n.max(2) - 1) as f64;
                let azimuth = -0.4 + s * 120f64.to_radians();
                let elevation = (30.0 + 15.0 * (s * TAU * 0.5).sin()).to_radians();
                let distance_m = 0.82 + 0.07 * (s * TAU).cos();
                let shake = Vector3::new(
                    0.003 * (k as f64 * 1.7).sin(),
                    0.003 * (k as f64 * 2.3).cos(),
                    0.002 * (k as f64 * 3.1).sin(),
                );
                let eye = centre
                    + Vector3::new(
                        distance_m * elevation.cos() * azimuth.cos(),
                        distance_m * elevation.cos() * azimuth.sin(),
                        distance_m * elevation.sin(),
                    )
                    + shake;
                let aim = centre + Vector3::new(0.0, 0.0, -0.02) + shake * 2.0;
                look_at(&eye, &aim, &Vector3::z())
            })
            .collect();
        let camera = SimCamera::new("hand", Intrinsics::kinect_v1(), poses[0]);
        Self {
            scenario: scan_scenario("handheld-scan", vec![camera], n),
            booth_from_camera_true: poses,
        }
    }

    pub fn frames(&self) -> usize {
        self.booth_from_camera_true.len()
    }

    /// Frame `k`'s depth image (millimetres, 0 = no reading), rendered from its true pose with
    /// the scenario's noise.
    pub fn render_depth(&self, k: usize) -> Result<DepthImage, SimError> {
        let pose = self
            .booth_from_camera_true
            .get(k)
            .ok_or(SimError::CameraIndex {
                index: k,
                count: self.frames(),
            })?;
        let mut scenario = self.scenario.clone();
        scenario.cameras[0].booth_from_camera = *pose;
        let mut renderer = Renderer::new(&scenario, 0)?;
        let (_, depth) = renderer.render(scenario.start_ns + k as i64 * PERIOD_NS);
        Ok(depth)
    }
}

/// Frame `k` of camera `camera` of a [`booth_scan`] scenario: its depth image.
pub fn render_booth_depth(renderer: &mut Renderer, scenario: &Scenario, k: usize) -> DepthImage {
    let camera = renderer.camera_index();
    let (_, depth) = renderer.render(scenario.frame_time_true_ns(camera, k));
    depth
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn booth_scan_cameras_see_the_part_with_noise() {
        let s = booth_scan(4, 2, false);
        let part = &s.scene.parts[0];
        let mut r = Renderer::new(&s, 1).expect("renderer");
        let cam = r.camera().clone();
        let a = render_booth_depth(&mut r, &s, 0);
        let b = render_booth_depth(&mut r, &s, 1);
        assert_ne!(a.data, b.data, "frames differ by their noise");
        // Pixels on the part: deprojected through the nominal intrinsics and the camera's pose,
        // they lie within a few σ of its true surface.
        let k = cam.intrinsics;
        let (mut on_part, mut sum_sq) = (0usize, 0.0);
        for v in 0..k.height {
            for u in 0..k.width {
                let raw = a.data[(v * k.width + u) as usize];
                if raw == 0 {
                    continue;
                }
                let z = f64::from(raw) * 1e-3;
                let p_camera = Point3::new(
                    (f64::from(u) - k.cx) * z / k.fx,
                    (f64::from(v) - k.cy) * z / k.fy,
                    z,
                );
                let p = cam.booth_from_camera * p_camera;
                let (lo, hi) = part.bounds_booth_m();
                if (0..3).all(|i| p[i] > lo[i] + 0.01 && p[i] < hi[i] - 0.01) {
                    on_part += 1;
                    sum_sq += part.distance_to_surface_m(&p).powi(2);
                }
            }
        }
        let rms = (sum_sq / on_part as f64).sqrt();
        assert!(on_part > 5000, "{on_part} pixels on the part");
        assert!(rms < 0.004, "rms {rms} m");
    }

    #[test]
    fn handheld_frames_follow_the_path() {
        let h = HandheldScan::new(30);
        assert_eq!(h.frames(), 30);
        let centre = part_centre();
        for pose in &h.booth_from_camera_true {
            let d = (Point3::from(pose.translation.vector) - centre).norm();
            assert!((0.7..0.95).contains(&d), "{d}");
        }
        let depth = h.render_depth(29).expect("frame");
        let valid = depth.data.iter().filter(|&&d| d > 0).count();
        assert!(valid > 100_000, "{valid}");
        assert!(h.render_depth(30).is_err());
    }

    #[test]
    fn the_scene_truth_is_zero_on_rendered_surfaces_without_noise() {
        let mut s = booth_scan(1, 1, false);
        s.noise = NoiseModel::none();
        let mut r = Renderer::new(&s, 0).expect("renderer");
        let cam = r.camera().clone();
        let depth = render_booth_depth(&mut r, &s, 0);
        let k = cam.intrinsics;
        let mut worst: f64 = 0.0;
        for v in (0..k.height).step_by(7) {
            for u in (0..k.width).step_by(7) {
                let raw = depth.data[(v * k.width + u) as usize];
                if raw == 0 {
                    continue;
                }
                let z = f64::from(raw) * 1e-3;
                let p = cam.booth_from_camera
                    * Point3::new(
                        (f64::from(u) - k.cx) * z / k.fx,
                        (f64::from(v) - k.cy) * z / k.fy,
                        z,
                    );
                worst = worst.max(s.scene.distance_to_surface_m(&p));
            }
        }
        // Millimetre quantisation of the depth, seen along the ray at most.
        assert!(worst < 0.0012, "{worst}");
    }
}
