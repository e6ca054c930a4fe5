//! A simulation scenario: cameras, marker balls, their motion, the static scene, the noise model
//! and the seed; plus the built-in `booth` demo scenario.

use crate::motion::Motion;
use crate::noise::NoiseModel;
use crate::scene::{Lighting, Scene};
use boothcap_geometry::math::{Isometry3, Point3, Vector3, look_at};
use boothcap_vision::camera::Intrinsics;
use boothcap_vision::hsv::rgb_to_hsv;
use boothcap_vision::marker::MarkerSpec;
use std::f64::consts::TAU;

/// One simulated registered RGB-D camera (colour and depth share the intrinsics and pose).
#[derive(Clone, Debug, PartialEq)]
pub struct SimCamera {
    pub name: String,
    pub intrinsics: Intrinsics,
    pub booth_from_camera: Isometry3<f64>,
    /// The camera's clock minus true time: a frame captured at true time `t` is stamped
    /// `t + clock_offset_ns` by this camera.
    pub clock_offset_ns: i64,
    pub fps: f64,
}

impl SimCamera {
    /// The time this camera's clock reads at true time `t_true_ns`.
    pub fn camera_time_ns(&self, t_true_ns: i64) -> i64 {
        t_true_ns.saturating_add(self.clock_offset_ns)
    }

    /// The true time at which this camera's clock reads `t_camera_ns`.
    pub fn true_time_ns(&self, t_camera_ns: i64) -> i64 {
        t_camera_ns.saturating_sub(self.clock_offset_ns)
    }

    /// The nominal frame period, nanoseconds.
    pub fn frame_period_ns(&self) -> i64 {
        if self.fps > 0.0 && self.fps.is_finite() {
            (1e9 / self.fps).round() as i64
        } else {
            0
        }
    }
}

/// A coloured marker ball.
#[derive(Clone, Debug, PartialEq)]
pub struct SimMarker {
    pub name: String,
    /// Albedo colour of the ball (fully lit it renders as this colour).
    pub rgb: [u8; 3],
    pub radius_m: f64,
    /// An HSV spec that the rendered ball satisfies under the scene's lighting.
    pub spec: MarkerSpec,
}

impl SimMarker {
    /// A marker of colour `rgb`, with a spec derived from how the ball renders between the
    /// darkest (ambient only) and brightest (fully lit) shading of `lighting`, with margins for
    /// sensor noise.
    pub fn new(name: impl Into<String>, rgb: [u8; 3], radius_m: f64, lighting: &Lighting) -> Self {
        let name = name.into();
        let (dark, bright) = lighting.shade_range();
        let shaded = |k: f64| rgb.map(|c| (f64::from(c) * k).round().clamp(0.0, 255.0) as u8);
        let (lo, hi) = (shaded(dark), shaded(bright.min(1.0)));
        let (h_lo, s_lo, v_lo) = rgb_to_hsv(lo[0], lo[1], lo[2]);
        let (h_hi, s_hi, v_hi) = rgb_to_hsv(hi[0], hi[1], hi[2]);
        let hue_margin = 10;
        let hue = (
            wrap_hue(i32::from(h_lo.min(h_hi)) - hue_margin),
            wrap_hue(i32::from(h_lo.max(h_hi)) + hue_margin),
        );
        let s_min = s_lo.min(s_hi);
        let sat = ((f64::from(s_min) * 0.65).round() as u8, 255);
        let val = ((f64::from(v_lo.min(v_hi)) * 0.7).round() as u8, 255);
        let spec = MarkerSpec {
            name: name.clone(),
            hue,
            sat,
            val,
            radius_m,
        };
        Self {
            name,
            rgb,
            radius_m,
            spec,
        }
    }

    /// The demo's blue ball, 2 cm radius like the seed's 4 cm balls.
    pub fn blue(lighting: &Lighting) -> Self {
        Self::new("blue", [28, 64, 205], 0.02, lighting)
    }
}

/// OpenCV hue arithmetic: 0..=179 wrapping.
fn wrap_hue(h: i32) -> u8 {
    h.rem_euclid(180) as u8
}

/// Everything a simulation needs; every frame is reproducible from it.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub cameras: Vec<SimCamera>,
    /// Marker balls. For now every marker rides `motion` (the demo has one ball); a tool with
    /// several markers at fixed offsets comes with the painter's gun.
    pub markers: Vec<SimMarker>,
    pub motion: Motion,
    pub noise: NoiseModel,
    pub seed: u64,
    /// The static booth: floor (z = 0, booth frame z up), walls, the part on its stand, light.
    pub scene: Scene,
}

impl Scenario {
    /// Every marker's centre at true time `t_true_ns`, booth frame.
    pub fn marker_positions_at(&self, t_true_ns: i64) -> Vec<(String, Point3<f64>)> {
        marker_positions(&self.markers, &self.motion, t_true_ns)
    }

    /// The centre of the work volume, where the booth's cameras look.
    pub const WORK_CENTRE_M: [f64; 3] = [0.0, 0.0, 1.2];
}

/// Every marker's centre at `t_true_ns`, booth frame: for now all ride `motion`.
pub(crate) fn marker_positions(
    markers: &[SimMarker],
    motion: &Motion,
    t_true_ns: i64,
) -> Vec<(String, Point3<f64>)> {
    let p = motion.position_at(t_true_ns);
    markers.iter().map(|m| (m.name.clone(), p)).collect()
}

/// Clock offsets for the booth's cameras: tens to hundreds of milliseconds, some negative.
const CLOCK_OFFSETS_MS: [i64; 6] = [37, -121, 254, -68, 183, -9];

/// The demo booth: `n_cameras` registered 640×480 Kinect v1-style cameras at 30 fps on a ring
/// 2.2–2.4 m around the work volume centre (0, 0, 1.2) m, 1.75–1.85 m high, looking at it; each
/// with its own clock offset. One blue 2 cm ball orbits the centre at 0.42–0.59 m/s within
/// ±0.3 m (horizontal) and ±0.15 m (vertical); the part below it never hides it.
pub fn booth(n_cameras: usize) -> Scenario {
    let centre = Point3::from(Vector3::from(Scenario::WORK_CENTRE_M));
    let scene = Scene::booth(2.8, 0.75);
    let cameras = (0..n_cameras)
        .map(|i| {
            let angle_rad = TAU * i as f64 / n_cameras as f64 + 30f64.to_radians();
            let radius_m = 2.2 + 0.2 * (i % 2) as f64;
            let height_m = 1.8 + 0.05 * ((i % 3) as f64 - 1.0);
            let eye = Point3::new(
                radius_m * angle_rad.cos(),
                radius_m * angle_rad.sin(),
                height_m,
            );
            let clock_offset_ms = CLOCK_OFFSETS_MS[i % CLOCK_OFFSETS_MS.len()]
                + 13 * (i / CLOCK_OFFSETS_MS.len()) as i64;
            SimCamera {
                name: format!("cam{i}"),
                intrinsics: Intrinsics::kinect_v1(),
                booth_from_camera: look_at(&eye, &centre, &Vector3::z()),
                clock_offset_ns: clock_offset_ms * 1_000_000,
                fps: 30.0,
            }
        })
        .collect();
    let markers = vec![SimMarker::blue(&scene.lighting)];
    Scenario {
        name: "booth".to_owned(),
        cameras,
        markers,
        motion: Motion::orbit(centre),
        noise: NoiseModel::kinect_v2(),
        seed: 0x0B00_7CA9,
        scene,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn booth_cameras_ring_the_work_volume() {
        let s = booth(3);
        assert_eq!(s.cameras.len(), 3);
        let centre = Point3::new(0.0, 0.0, 1.2);
        let mut offsets = std::collections::HashSet::new();
        for cam in &s.cameras {
            let eye = cam.booth_from_camera.translation.vector;
            let horizontal_m = (eye.x * eye.x + eye.y * eye.y).sqrt();
            assert!((2.0..=2.5).contains(&horizontal_m));
            assert!((eye.z - 1.8).abs() < 0.1);
            // The optical axis points at the centre.
            let camera_from_booth = cam.booth_from_camera.inverse();
            let c = camera_from_booth * centre;
            assert!(c.x.abs() < 1e-9 && c.y.abs() < 1e-9 && c.z > 2.0);
            assert!(offsets.insert(cam.clock_offset_ns));
            assert_eq!(cam.frame_period_ns(), 33_333_333);
        }
        assert!(s.cameras.iter().any(|c| c.clock_offset_ns < 0));
        assert!(s.noise.validate().is_ok());
    }

    #[test]
    fn blue_spec_is_blue() {
        let m = SimMarker::blue(&Lighting::booth());
        assert!(m.spec.hue.0 >= 95 && m.spec.hue.1 <= 135, "{:?}", m.spec);
        assert!(m.spec.sat.0 >= 80);
        assert_eq!(m.spec.radius_m, 0.02);
    }
}
