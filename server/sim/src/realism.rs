//! The errors a real booth's cameras have and the ideal simulator leaves out, as switchable
//! factors: each is a field of [`Realism`], on by default in every built-in scenario, the demo
//! and scenario files; `boothcap eval --ideal` (or `realism.FACTOR = false` in a file) turns one
//! off for an ablation.
//!
//! The true per-camera values are drawn deterministically from the camera's name (the same
//! device has the same latency in every phase of a scenario set), never told to the pipeline.

use crate::noise::mix64;
use crate::scenario::{Scenario, SimCamera};
use boothcap_geometry::lens_correction::LensCorrection;
use boothcap_vision::camera::{Distortion, Intrinsics};
use serde::{Deserialize, Serialize};

/// Which realism factors a scenario simulates. Every field but `colour_depth_offset` defaults
/// to `true`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Realism {
    /// Device latency from exposure to host arrival, 20–90 ms, different per camera (Kinect v2
    /// frames reach the host 50–90 ms after exposure; USB webcams 20–60 ms: the figures
    /// published by libfreenect2 and Azure Kinect issues on frame latency).
    pub latency: bool,
    /// USB transfer jitter of each frame's arrival, σ 2–4 ms (host-side arrival stamps of
    /// UVC/Kinect v2 frames scatter by a few ms).
    pub usb_jitter: bool,
    /// The node host clock's offset from the aggregator's, ±200–900 ms (an unsynchronised PC).
    pub clock_offset: bool,
    /// The node host clock's rate error, ±10–50 ppm (a PC crystal without NTP discipline).
    pub clock_drift: bool,
    /// The clock-sync pings cross a network with asymmetric delay (0.2–0.6 ms out,
    /// 0.5–1.5 ms back) and exponential jitter (mean 0.3 ms): a busy switched LAN.
    pub network: bool,
    /// The device's true focal length (±1 %, the same for both axes: square pixels) and
    /// principal point (±5 px) differ from the
    /// factory values its source reports (the spread of per-unit calibrations of Kinect v1/v2
    /// against their factory intrinsics).
    pub intrinsics: bool,
    /// The lens distorts (Brown–Conrady; factory coefficients of a Kinect-class lens, k1 0.09,
    /// k2 −0.27, k3 0.09 as libfreenect2 reads them from a Kinect v2), and the device's true
    /// coefficients differ slightly from the factory ones its source reports (k1 ±0.003,
    /// k2 ±0.005, p1 and p2 ±0.0002).
    pub distortion: bool,
    /// Each device's depth readings have a scale error (±0.5 %) and an offset (±5 mm):
    /// `reading = z · (1 + scale) + offset`, as published for Kinect v2 (Lachat et al. 2015,
    /// Fankhauser et al. 2015).
    pub depth_bias: bool,
    /// Motion blur: each camera's colour exposure lasts 10–33 ms, drawn per camera (Kinect v2
    /// colour auto-exposes up to 33 ms at 30 fps indoors, about 10 ms under bright booth
    /// lamps; the balls are drawn at sub-instants over the exposure and averaged).
    pub motion_blur: bool,
    /// A specular highlight on the glossy balls: a Blinn–Phong lobe (strength 0.8 of full
    /// scale, exponent 20, the usual fit of glossy plastic under an extended lamp), added in
    /// white to every channel and clipped by the sensor, so the ball's lit side has a
    /// desaturated, saturating spot.
    pub specular: bool,
    /// Signal-dependent colour sensor noise (photon-transfer model of EMVA 1288): shot noise
    /// of 2000–4000 e⁻ at full scale (a 2–3 µm-pixel CMOS sensor at the 2–4× analogue gain an
    /// indoor 30 fps exposure needs) and read noise of 1–2.5 levels, drawn per camera,
    /// instead of the noise model's fixed `colour_sigma_levels`: about 4 levels on a lit blue
    /// channel, 2.5 in shadow.
    pub colour_noise: bool,
    /// Colour rolling shutter: the rows are read out one after another over about 20 ms
    /// (Kinect v2 and webcam CMOS colour sensors), so row `r` of `H` is exposed
    /// `(r + 0.5 − H/2) / H · readout` after the frame's instant (its middle row's). The
    /// source reports the factory readout, 20 ms; each device's true readout differs by ±3 %.
    pub rolling_shutter: bool,
    /// Colour and depth are exposed at different instants: a Kinect v2's colour and depth
    /// cameras free-run against each other, so a colour frame and the depth frame paired
    /// with it are up to half a frame apart (libfreenect2 and the Azure Kinect SDK report
    /// per-stream timestamps that differ by up to 16 ms at 30 fps). Drawn per camera within
    /// ±half a period: the colour image is the frame's instant, the depth `colour_delay_ns`
    /// before it. **Off by default**: the pipeline does not correct it yet (each ball's depth
    /// is then from another instant than its colour centroid), and with it on the wand's
    /// latency and rotation bars fail (2.6 ms, 0.18°); `boothcap eval --realism-on
    /// colour_depth_offset` measures it.
    pub colour_depth_offset: bool,
}

impl Default for Realism {
    fn default() -> Self {
        Self {
            latency: true,
            usb_jitter: true,
            clock_offset: true,
            clock_drift: true,
            network: true,
            intrinsics: true,
            distortion: true,
            depth_bias: true,
            motion_blur: true,
            specular: true,
            colour_noise: true,
            rolling_shutter: true,
            colour_depth_offset: false,
        }
    }
}

/// How glossy the marker balls look to a camera (Blinn–Phong): a highlight of
/// `strength · max(0, n·h)^shininess` of full scale, in white. Zero strength: matte (Lambert).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SimGloss {
    pub strength: f64,
    pub shininess: f64,
}

/// The balls' gloss when [`Realism::specular`] is on.
pub const BALL_GLOSS: SimGloss = SimGloss {
    strength: 0.8,
    shininess: 20.0,
};

/// A colour sensor's photon-transfer noise: a pixel at level `L` (0–255) has noise
/// `σ(L) = sqrt(read² + L · 255 / full_scale_electrons)` levels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimColourSensor {
    /// Read noise, 8-bit levels.
    pub read_sigma_levels: f64,
    /// The charge that reads full scale (255), electrons.
    pub full_scale_electrons: f64,
}

impl SimColourSensor {
    /// The noise σ at level `level`, 8-bit levels.
    pub fn sigma_levels(&self, level: f64) -> f64 {
        let shot = level.max(0.0) * 255.0 / self.full_scale_electrons.max(1.0);
        (self.read_sigma_levels * self.read_sigma_levels + shot).sqrt()
    }
}

/// The colour rolling-shutter readout (first to last row) the simulated sources report.
pub const FACTORY_READOUT_NS: i64 = 20_000_000;

/// A camera's optics as they are, beside what its factory calibration says.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SimOptics {
    /// True focal length over the factory one, minus one (fx, fy).
    pub focal_error: (f64, f64),
    /// True principal point minus the factory one, pixels (cx, cy).
    pub principal_point_error_px: (f64, f64),
    /// The lens distortion the camera's source reports (its factory calibration).
    pub factory_distortion: Distortion,
    /// The lens's true distortion.
    pub distortion: Distortion,
    /// Relative depth scale error: a surface at `z` reads `z · (1 + depth_scale_error) +
    /// depth_offset_m`.
    pub depth_scale_error: f64,
    /// Depth offset, metres.
    pub depth_offset_m: f64,
}

impl SimOptics {
    /// The true intrinsics of a camera whose factory intrinsics are `factory`.
    pub fn true_intrinsics(&self, factory: &Intrinsics) -> Intrinsics {
        Intrinsics {
            fx: factory.fx * (1.0 + self.focal_error.0),
            fy: factory.fy * (1.0 + self.focal_error.1),
            cx: factory.cx + self.principal_point_error_px.0,
            cy: factory.cy + self.principal_point_error_px.1,
            ..*factory
        }
    }

    /// The exact correction of what a camera with factory intrinsics `factory` and these optics
    /// measures (the lens distortion's residual, true against factory coefficients, has no
    /// place in it). Truth: for scoring and the ideal calibration, never an estimate's input.
    pub fn correction(&self, factory: &Intrinsics) -> LensCorrection {
        let t = self.true_intrinsics(factory);
        let s = 1.0 + self.depth_scale_error;
        LensCorrection {
            a_x: factory.fx / t.fx,
            b_x: -(t.cx - factory.cx) / t.fx,
            a_y: factory.fy / t.fy,
            b_y: -(t.cy - factory.cy) / t.fy,
            depth_scale: 1.0 / s,
            depth_offset_m: -self.depth_offset_m / s,
        }
    }

    /// What the depth sensor reads for a surface at depth `z_m`, metres.
    pub fn depth_reading_m(&self, z_m: f64) -> f64 {
        z_m * (1.0 + self.depth_scale_error) + self.depth_offset_m
    }
}

/// The factory distortion of a Kinect-class lens (libfreenect2's typical Kinect v2 IR
/// coefficients), which the simulated cameras' sources report when distortion is on.
pub const FACTORY_DISTORTION: Distortion = Distortion {
    k1: 0.09,
    k2: -0.27,
    p1: 0.0,
    p2: 0.0,
    k3: 0.09,
};

/// The network path of one node's clock-sync pings.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SimNetwork {
    /// Aggregator → node delay, ns.
    pub out_ns: i64,
    /// Node → aggregator delay, ns.
    pub back_ns: i64,
    /// Mean of the exponential jitter added to each direction, ns.
    pub jitter_mean_ns: i64,
}

impl SimNetwork {
    /// Loopback: 50 µs each way, no jitter.
    pub fn loopback() -> Self {
        Self {
            out_ns: 50_000,
            back_ns: 50_000,
            jitter_mean_ns: 0,
        }
    }

    /// The one-way delays of ping `k`'s exchange (out, back), ns: deterministic in `k` and
    /// `salt`.
    pub fn delays_ns(&self, salt: u64, k: u64) -> (i64, i64) {
        let exp = |z: u64| {
            let u = ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
            (-u.ln() * self.jitter_mean_ns as f64).round() as i64
        };
        let z = mix64(salt ^ mix64(k.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        (self.out_ns + exp(z), self.back_ns + exp(mix64(z)))
    }
}

/// The names of the factors, in [`Realism::factors`] order.
pub const FACTORS: &[&str] = &[
    "latency",
    "usb_jitter",
    "clock_offset",
    "clock_drift",
    "network",
    "intrinsics",
    "distortion",
    "depth_bias",
    "motion_blur",
    "specular",
    "colour_noise",
    "rolling_shutter",
    "colour_depth_offset",
];

impl Realism {
    /// Every factor off: the ideal simulator (`--ideal`).
    pub fn ideal() -> Self {
        Self {
            latency: false,
            usb_jitter: false,
            clock_offset: false,
            clock_drift: false,
            network: false,
            intrinsics: false,
            distortion: false,
            depth_bias: false,
            motion_blur: false,
            specular: false,
            colour_noise: false,
            rolling_shutter: false,
            colour_depth_offset: false,
        }
    }

    /// Each factor and whether it is on, in [`FACTORS`] order.
    pub fn factors(&self) -> Vec<(&'static str, bool)> {
        FACTORS
            .iter()
            .zip([
                self.latency,
                self.usb_jitter,
                self.clock_offset,
                self.clock_drift,
                self.network,
                self.intrinsics,
                self.distortion,
                self.depth_bias,
                self.motion_blur,
                self.specular,
                self.colour_noise,
                self.rolling_shutter,
                self.colour_depth_offset,
            ])
            .map(|(n, on)| (*n, on))
            .collect()
    }

    /// Sets factor `name` (one of [`FACTORS`]); `false` for an unknown name.
    pub fn set(&mut self, name: &str, on: bool) -> bool {
        let field = match name {
            "latency" => &mut self.latency,
            "usb_jitter" => &mut self.usb_jitter,
            "clock_offset" => &mut self.clock_offset,
            "clock_drift" => &mut self.clock_drift,
            "network" => &mut self.network,
            "intrinsics" => &mut self.intrinsics,
            "distortion" => &mut self.distortion,
            "depth_bias" => &mut self.depth_bias,
            "motion_blur" => &mut self.motion_blur,
            "specular" => &mut self.specular,
            "colour_noise" => &mut self.colour_noise,
            "rolling_shutter" => &mut self.rolling_shutter,
            "colour_depth_offset" => &mut self.colour_depth_offset,
            _ => return false,
        };
        *field = on;
        true
    }

    /// Gives camera `camera` its true timing and optical errors (a factor that is off gets the
    /// ideal value).
    pub fn apply_to_camera(&self, camera: &mut SimCamera) {
        let key = name_hash(&camera.name);
        let u = |salt: u64| ((mix64(key ^ salt) >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let sign = |salt: u64| {
            if mix64(key ^ salt) & 1 == 0 {
                1.0
            } else {
                -1.0
            }
        };
        camera.latency_ns = if self.latency {
            ((20.0 + 70.0 * u(0x1A7)) * 1e6).round() as i64
        } else {
            0
        };
        camera.usb_jitter_ns = if self.usb_jitter {
            ((2.0 + 2.0 * u(0x05B)) * 1e6).round() as i64
        } else {
            0
        };
        camera.clock_offset_ns = if self.clock_offset {
            (sign(0xC10) * (200.0 + 700.0 * u(0xC1C)) * 1e6).round() as i64
        } else {
            0
        };
        camera.clock_drift_ppm = if self.clock_drift {
            sign(0xD21) * (10.0 + 40.0 * u(0xD2F))
        } else {
            0.0
        };
        camera.network = if self.network {
            SimNetwork {
                out_ns: ((0.2 + 0.4 * u(0x0E7)) * 1e6).round() as i64,
                back_ns: ((0.5 + 1.0 * u(0xBAC)) * 1e6).round() as i64,
                jitter_mean_ns: 300_000,
            }
        } else {
            SimNetwork::loopback()
        };
        // A value uniform in ±`half`.
        let spread = |salt: u64, half: f64| (2.0 * u(salt) - 1.0) * half;
        let optics = &mut camera.optics;
        (optics.focal_error, optics.principal_point_error_px) = if self.intrinsics {
            // Square pixels: one focal error for both axes.
            let focal = spread(0xF0C, 0.01);
            ((focal, focal), (spread(0xCC0, 5.0), spread(0xCC1, 5.0)))
        } else {
            ((0.0, 0.0), (0.0, 0.0))
        };
        (optics.factory_distortion, optics.distortion) = if self.distortion {
            let f = FACTORY_DISTORTION;
            (
                f,
                Distortion {
                    k1: f.k1 + spread(0xD01, 0.003),
                    k2: f.k2 + spread(0xD02, 0.005),
                    p1: spread(0xD03, 0.0002),
                    p2: spread(0xD04, 0.0002),
                    k3: f.k3,
                },
            )
        } else {
            (Distortion::default(), Distortion::default())
        };
        (optics.depth_scale_error, optics.depth_offset_m) = if self.depth_bias {
            (spread(0xDE5, 0.005), spread(0xDE0, 0.005))
        } else {
            (0.0, 0.0)
        };
        camera.exposure_ns = if self.motion_blur {
            ((10.0 + 23.0 * u(0xB1A)) * 1e6).round() as i64
        } else {
            0
        };
        camera.gloss = if self.specular {
            BALL_GLOSS
        } else {
            SimGloss::default()
        };
        camera.colour_sensor = self.colour_noise.then(|| SimColourSensor {
            read_sigma_levels: 1.0 + 1.5 * u(0x2EAD),
            full_scale_electrons: 2000.0 + 2000.0 * u(0xE1EC),
        });
        (camera.readout_ns, camera.factory_readout_ns) = if self.rolling_shutter {
            let f = FACTORY_READOUT_NS as f64;
            (
                (f * (1.0 + spread(0x5407, 0.03))).round() as i64,
                FACTORY_READOUT_NS,
            )
        } else {
            (0, 0)
        };
        camera.colour_delay_ns = if self.colour_depth_offset {
            spread(0xC0DE, 0.5 * camera.frame_period_ns() as f64).round() as i64
        } else {
            0
        };
    }

    /// Applies [`Realism::apply_to_camera`] to every camera of every scenario.
    pub fn apply(&self, scenarios: &mut [Scenario]) {
        for s in scenarios {
            for c in &mut s.cameras {
                self.apply_to_camera(c);
            }
        }
    }
}

/// FNV-1a of a camera name.
pub(crate) fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01B3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use boothcap_geometry::math::Isometry3;
    use boothcap_vision::camera::Intrinsics;

    #[test]
    fn factors_draw_values_in_their_documented_ranges_and_turn_off() {
        let mut latencies = Vec::new();
        for i in 0..8 {
            let mut c = SimCamera::new(
                format!("cam{i}"),
                Intrinsics::kinect_v1(),
                Isometry3::identity(),
            );
            let all = Realism {
                colour_depth_offset: true,
                ..Realism::default()
            };
            all.apply_to_camera(&mut c);
            assert!((20_000_000..=90_000_000).contains(&c.latency_ns), "{c:?}");
            assert!((2_000_000..=4_000_000).contains(&c.usb_jitter_ns), "{c:?}");
            assert!((200_000_000..=900_000_000).contains(&c.clock_offset_ns.abs()));
            assert!((10.0..=50.0).contains(&c.clock_drift_ppm.abs()), "{c:?}");
            assert!(c.network.back_ns > c.network.out_ns || c.network.out_ns > 0);
            assert!((10_000_000..=33_000_000).contains(&c.exposure_ns), "{c:?}");
            assert_eq!(c.gloss, BALL_GLOSS);
            let sensor = c.colour_sensor.expect("colour noise on");
            assert!(
                (1.0..=2.5).contains(&sensor.read_sigma_levels),
                "{sensor:?}"
            );
            assert!((2000.0..=4000.0).contains(&sensor.full_scale_electrons));
            // A lit blue channel (205) has about 4 levels of noise.
            assert!(
                (3.5..6.0).contains(&sensor.sigma_levels(205.0)),
                "{sensor:?}"
            );
            assert_eq!(c.factory_readout_ns, FACTORY_READOUT_NS);
            assert!(
                (c.readout_ns - FACTORY_READOUT_NS).abs() <= 600_000,
                "{c:?}"
            );
            assert!(c.colour_delay_ns.abs() <= c.frame_period_ns() / 2, "{c:?}");
            latencies.push(c.latency_ns);
            Realism::ideal().apply_to_camera(&mut c);
            assert_eq!(
                (c.latency_ns, c.usb_jitter_ns, c.clock_offset_ns),
                (0, 0, 0)
            );
            assert_eq!(c.clock_drift_ppm, 0.0);
            assert_eq!(
                (c.exposure_ns, c.readout_ns, c.factory_readout_ns),
                (0, 0, 0)
            );
            assert!(c.colour_sensor.is_none() && c.gloss.strength == 0.0);
            assert_eq!(c.colour_delay_ns, 0);
        }
        latencies.sort();
        latencies.dedup();
        assert_eq!(latencies.len(), 8, "every camera its own latency");
        let mut r = Realism::default();
        assert!(r.set("latency", false) && !r.latency);
        assert!(!r.set("nope", false));
        assert_eq!(r.factors().len(), FACTORS.len());
    }
}
