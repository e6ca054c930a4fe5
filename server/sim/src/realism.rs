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

/// Which realism factors a scenario simulates. Every field defaults to `true`.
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
        }
    }
}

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
            Realism::default().apply_to_camera(&mut c);
            assert!((20_000_000..=90_000_000).contains(&c.latency_ns), "{c:?}");
            assert!((2_000_000..=4_000_000).contains(&c.usb_jitter_ns), "{c:?}");
            assert!((200_000_000..=900_000_000).contains(&c.clock_offset_ns.abs()));
            assert!((10.0..=50.0).contains(&c.clock_drift_ppm.abs()), "{c:?}");
            assert!(c.network.back_ns > c.network.out_ns || c.network.out_ns > 0);
            latencies.push(c.latency_ns);
            Realism::ideal().apply_to_camera(&mut c);
            assert_eq!(
                (c.latency_ns, c.usb_jitter_ns, c.clock_offset_ns),
                (0, 0, 0)
            );
            assert_eq!(c.clock_drift_ppm, 0.0);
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
