//! A simulation scenario: cameras, marker balls on the tool, the tool's motion, the painter's
//! body as moving capsules, the static scene, the noise model, the seed and the time span; plus
//! the `booth` demo scenario (the named built-in scenarios are in [`crate::builtin`]).

use crate::SimError;
use crate::motion::Motion;
use crate::noise::{NoiseModel, mix64};
use crate::scene::{Capsule, Lighting, Scene};
use crate::tool::SimTool;
use boothcap_geometry::math::{Isometry3, Point3, UnitQuaternion, Vector3, look_at};
use boothcap_vision::camera::Intrinsics;
use boothcap_vision::hsv::rgb_to_hsv;
use boothcap_vision::marker::MarkerSpec;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// One simulated RGB-D camera. `intrinsics` and `booth_from_camera` are the depth camera's;
/// colour is registered to depth (same viewpoint and intrinsics) unless `colour` gives the colour
/// camera of its own, as on a Kinect v2.
#[derive(Clone, Debug, PartialEq)]
pub struct SimCamera {
    pub name: String,
    pub intrinsics: Intrinsics,
    pub booth_from_camera: Isometry3<f64>,
    /// A separate colour camera (Kinect v2: 1920×1080, 5.2 cm from the depth camera); `None`
    /// for a registered camera.
    pub colour: Option<SimColourCamera>,
    /// The camera's clock minus true time: a frame captured at true time `t` is stamped
    /// `t + clock_offset_ns` by this camera.
    pub clock_offset_ns: i64,
    pub fps: f64,
    /// Where the camera's frame grid sits in its own clock: nominal frame `k` is exposed when
    /// the camera clock reads `k · period + exposure_phase_ns` (cameras are not synchronised).
    pub exposure_phase_ns: i64,
    /// Standard deviation of each frame's capture instant about its nominal time, ns (clamped
    /// to ±3σ and to a quarter period); each frame is stamped with its actual capture time.
    pub frame_jitter_ns: i64,
    /// Colour exposure time, ns: the marker balls are smeared over `[t − e/2, t + e/2]` in colour
    /// (motion blur); 0 renders an instant.
    pub exposure_ns: i64,
    /// Device latency from exposure to the frame's arrival at the host, ns: frames are stamped
    /// on arrival by the host clock, like real drivers ([`crate::Realism::latency`]).
    pub latency_ns: i64,
    /// σ of each frame's USB transfer jitter on top of the latency, ns.
    pub usb_jitter_ns: i64,
    /// The host clock's rate error, ppm: it reads `t + clock_offset_ns + drift · (t −
    /// drift_epoch_ns)` at true time `t`.
    pub clock_drift_ppm: f64,
    /// Where the drift is counted from, true time ns.
    pub drift_epoch_ns: i64,
    /// The network path of the node's clock-sync pings.
    pub network: crate::realism::SimNetwork,
    /// What the camera's optics do that its factory calibration (`intrinsics`, the lens
    /// distortion its source reports) does not say.
    pub optics: crate::realism::SimOptics,
    /// How glossy the marker balls look (their specular highlight); matte by default.
    pub gloss: crate::realism::SimGloss,
    /// The colour sensor's signal-dependent noise, replacing the noise model's fixed
    /// `colour_sigma_levels` when set.
    pub colour_sensor: Option<crate::realism::SimColourSensor>,
    /// True colour rolling-shutter readout, first row to last, ns (0: global shutter): row `r`
    /// of `H` is exposed `(r + 0.5 − H/2) / H · readout_ns` after the frame's instant.
    pub readout_ns: i64,
    /// The readout the camera's source reports (its factory value), ns.
    pub factory_readout_ns: i64,
    /// How long after the depth image the colour image is exposed, ns (negative: before):
    /// the frame's instant is the colour image's, its depth is drawn `colour_delay_ns` earlier
    /// (the painter's body is drawn at the colour instant in both of a registered camera).
    pub colour_delay_ns: i64,
}

/// The colour camera of a camera whose depth is not registered to colour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimColourCamera {
    pub intrinsics: Intrinsics,
    /// Maps a point in the depth camera's frame to the colour camera's frame.
    pub colour_from_depth: Isometry3<f64>,
}

impl SimColourCamera {
    /// Kinect v2's colour camera (DESIGN.md §4): 1920×1080, depth→colour translation
    /// (−0.052, 0, 0) m, no rotation.
    pub fn kinect_v2() -> Self {
        Self {
            intrinsics: Intrinsics::kinect_v2_color(),
            colour_from_depth: Isometry3::translation(-0.052, 0.0, 0.0),
        }
    }
}

impl SimCamera {
    /// A registered 30 fps camera `name` with `intrinsics` at `booth_from_camera`, on true time,
    /// exposed on the whole-period grid, without jitter or blur.
    pub fn new(
        name: impl Into<String>,
        intrinsics: Intrinsics,
        booth_from_camera: Isometry3<f64>,
    ) -> Self {
        Self {
            name: name.into(),
            intrinsics,
            booth_from_camera,
            colour: None,
            clock_offset_ns: 0,
            fps: 30.0,
            exposure_phase_ns: 0,
            frame_jitter_ns: 0,
            exposure_ns: 0,
            latency_ns: 0,
            usb_jitter_ns: 0,
            clock_drift_ppm: 0.0,
            drift_epoch_ns: DEFAULT_START_NS,
            network: crate::realism::SimNetwork::loopback(),
            optics: crate::realism::SimOptics::default(),
            gloss: crate::realism::SimGloss::default(),
            colour_sensor: None,
            readout_ns: 0,
            factory_readout_ns: 0,
            colour_delay_ns: 0,
        }
    }

    /// The time this camera's (host's) clock reads at true time `t_true_ns`.
    pub fn camera_time_ns(&self, t_true_ns: i64) -> i64 {
        let drift_ns =
            (self.clock_drift_ppm * 1e-6 * (t_true_ns - self.drift_epoch_ns) as f64).round();
        t_true_ns
            .saturating_add(self.clock_offset_ns)
            .saturating_add(drift_ns as i64)
    }

    /// The true time at which this camera's clock reads `t_camera_ns`.
    pub fn true_time_ns(&self, t_camera_ns: i64) -> i64 {
        let drift = self.clock_drift_ppm * 1e-6;
        let since_epoch = t_camera_ns
            .saturating_sub(self.clock_offset_ns)
            .saturating_sub(self.drift_epoch_ns);
        let drift_ns = (drift * since_epoch as f64 / (1.0 + drift)).round() as i64;
        t_camera_ns
            .saturating_sub(self.clock_offset_ns)
            .saturating_sub(drift_ns)
    }

    /// Host-clock time at which frame `k` arrives and is stamped: its exposure
    /// ([`SimCamera::frame_capture_ns`]) plus the device latency and this frame's USB jitter
    /// (Gaussian, clamped to ±3σ, deterministic in the camera's name and `k`).
    pub fn frame_stamp_ns(&self, k: i64) -> i64 {
        let exposure = self.frame_capture_ns(k);
        if self.usb_jitter_ns <= 0 {
            return exposure + self.latency_ns;
        }
        let z = mix64(crate::realism::name_hash(&self.name) ^ 0x05B0_05B0 ^ mix64(!(k as u64)));
        let (u1, u2) = (
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64,
            (((mix64(z) >> 11) as f64) + 0.5) / (1u64 << 53) as f64,
        );
        let g = ((-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()).clamp(-3.0, 3.0);
        exposure + self.latency_ns + (g * self.usb_jitter_ns as f64).round() as i64
    }

    /// The nominal frame period, nanoseconds.
    pub fn frame_period_ns(&self) -> i64 {
        if self.fps > 0.0 && self.fps.is_finite() {
            (1e9 / self.fps).round() as i64
        } else {
            0
        }
    }

    /// The colour camera's intrinsics (the depth camera's when registered).
    pub fn colour_intrinsics(&self) -> Intrinsics {
        self.colour.map_or(self.intrinsics, |c| c.intrinsics)
    }

    /// The depth camera as the tracker takes it, when colour is not registered to depth.
    pub fn tracker_depth_camera(&self) -> Option<boothcap_vision::DepthCamera> {
        self.colour.map(|c| boothcap_vision::DepthCamera {
            intrinsics: self.intrinsics,
            color_from_depth: c.colour_from_depth,
        })
    }

    /// The colour camera's pose (the depth camera's when registered).
    pub fn booth_from_colour(&self) -> Isometry3<f64> {
        match &self.colour {
            Some(c) => self.booth_from_camera * c.colour_from_depth.inverse(),
            None => self.booth_from_camera,
        }
    }

    /// Camera-clock capture time of frame `k` of the camera's grid: `k · period +
    /// exposure_phase_ns` plus this frame's jitter (deterministic in the camera's name and `k`).
    pub fn frame_capture_ns(&self, k: i64) -> i64 {
        let period = self.frame_period_ns();
        let nominal = k
            .saturating_mul(period)
            .saturating_add(self.exposure_phase_ns);
        if self.frame_jitter_ns <= 0 {
            return nominal;
        }
        let name_hash = self.name.bytes().fold(0xCBF2_9CE4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x100_0000_01B3)
        });
        let z = mix64(name_hash ^ mix64(k as u64));
        let (u1, u2) = (
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64,
            (((mix64(z) >> 11) as f64) + 0.5) / (1u64 << 53) as f64,
        );
        let g = (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos();
        let limit = (3 * self.frame_jitter_ns).min(period / 4) as f64;
        nominal
            + (g * self.frame_jitter_ns as f64)
                .clamp(-limit, limit)
                .round() as i64
    }

    /// The first grid index whose nominal capture time is at or after camera time `t_camera_ns`.
    pub fn first_frame_at_or_after(&self, t_camera_ns: i64) -> i64 {
        let period = self.frame_period_ns().max(1);
        let from_phase = t_camera_ns.saturating_sub(self.exposure_phase_ns);
        from_phase.div_euclid(period) + i64::from(from_phase.rem_euclid(period) != 0)
    }
}

/// How a scenario's cameras are built; `--camera-model` on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraModel {
    /// A registered 640×480 RGB-D camera (Kinect v1 / PrimeSense intrinsics).
    Vga,
    /// Kinect v2 depth intrinsics 512×424 with colour rendered registered to it (cheap).
    Kinect2Registered,
    /// The full Kinect v2: depth 512×424 and colour 1920×1080 as separate cameras 5.2 cm apart.
    Kinect2,
}

impl CameraModel {
    /// Every model, in the order the help text lists them.
    pub const ALL: [CameraModel; 3] = [Self::Vga, Self::Kinect2Registered, Self::Kinect2];

    /// The model's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Vga => "vga",
            Self::Kinect2Registered => "kinect2-registered",
            Self::Kinect2 => "kinect2",
        }
    }

    /// Rebuilds `camera` as this model, keeping its name, depth-camera pose and timing.
    pub fn apply(self, camera: &mut SimCamera) {
        let (intrinsics, colour) = match self {
            Self::Vga => (Intrinsics::kinect_v1(), None),
            Self::Kinect2Registered => (Intrinsics::kinect_v2_depth(), None),
            Self::Kinect2 => (
                Intrinsics::kinect_v2_depth(),
                Some(SimColourCamera::kinect_v2()),
            ),
        };
        camera.intrinsics = intrinsics;
        camera.colour = colour;
    }

    /// Applies this model to every camera of every scenario.
    pub fn apply_all(self, scenarios: &mut [Scenario]) {
        for s in scenarios {
            for c in &mut s.cameras {
                self.apply(c);
            }
        }
    }
}

impl std::fmt::Display for CameraModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for CameraModel {
    type Err = SimError;

    fn from_str(s: &str) -> Result<Self, SimError> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| SimError::CameraModel {
                name: s.to_owned(),
                known: Self::ALL.map(Self::name).join(", "),
            })
    }
}

/// A coloured marker ball on the tool.
#[derive(Clone, Debug, PartialEq)]
pub struct SimMarker {
    pub name: String,
    /// Albedo colour of the ball (fully lit it renders as this colour).
    pub rgb: [u8; 3],
    pub radius_m: f64,
    /// An HSV spec that the rendered ball satisfies under the scene's lighting.
    pub spec: MarkerSpec,
    /// The ball's centre relative to the tool point (`Scenario::motion`), in the tool frame of
    /// `Scenario::tool` (it turns with the tool), or in the booth frame for a tool that does
    /// not turn.
    pub offset_m: Vector3<f64>,
    /// A trigger LED: rendered (lit) only while the painter sprays ([`Scenario::trigger_on_at`]).
    pub trigger_led: bool,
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
            offset_m: Vector3::zeros(),
            trigger_led: false,
        }
    }

    /// The same marker at `offset_m` from the tool point.
    pub fn at_offset(mut self, offset_m: Vector3<f64>) -> Self {
        self.offset_m = offset_m;
        self
    }

    /// The gun's green trigger LED, 8 mm radius, lit only while spraying.
    pub fn trigger_led(lighting: &Lighting, offset_m: Vector3<f64>) -> Self {
        let mut m = Self::new("trigger", [40, 210, 70], 0.008, lighting).at_offset(offset_m);
        m.trigger_led = true;
        m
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

/// A point of the painter's body: `tool_weight · tool + (1 − tool_weight) · path(t) + offset_m`,
/// so a hand follows the tool (weight 1), a shoulder has its own path (weight 0), and an elbow
/// sits between them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Anchor {
    pub path: Motion,
    pub tool_weight: f64,
    pub offset_m: Vector3<f64>,
}

impl Anchor {
    /// A point on its own path.
    pub fn path(path: Motion) -> Self {
        Self {
            path,
            tool_weight: 0.0,
            offset_m: Vector3::zeros(),
        }
    }

    /// A point that does not move.
    pub fn fixed(position_m: Point3<f64>) -> Self {
        Self::path(Motion::Static { position_m })
    }

    /// A point at a fixed offset from the tool.
    pub fn tool(offset_m: Vector3<f64>) -> Self {
        Self {
            path: Motion::Static {
                position_m: Point3::origin(),
            },
            tool_weight: 1.0,
            offset_m,
        }
    }

    /// Where the point is when the tool is at `tool_m`, turned by `tool_rotation`: a point
    /// that follows the tool fully (`tool_weight` 1, a hand) has its offset in the tool frame
    /// and turns with it; others keep a booth-frame offset.
    pub fn position_at(
        &self,
        tool_m: &Point3<f64>,
        tool_rotation: Option<&UnitQuaternion<f64>>,
        t_true_ns: i64,
    ) -> Point3<f64> {
        let own = self.path.position_at(t_true_ns);
        let offset_m = match tool_rotation {
            Some(r) if self.tool_weight == 1.0 => r * self.offset_m,
            _ => self.offset_m,
        };
        Point3::from(
            tool_m.coords * self.tool_weight + own.coords * (1.0 - self.tool_weight) + offset_m,
        )
    }
}

/// One capsule of the painter's body (a torso, an upper arm, a forearm, the head).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimCapsule {
    pub name: String,
    /// Albedo (skin or clothing): outside every marker's HSV range under the scene's lighting.
    pub rgb: [u8; 3],
    pub radius_m: f64,
    pub a: Anchor,
    pub b: Anchor,
}

/// Which part of a built-in scenario set a scenario is, and the value it measures at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Phase {
    /// A short label, e.g. `1.5 m` or `0.50 m/s`.
    pub label: String,
    /// The distance from the ball to every camera (`static`).
    pub distance_m: Option<f64>,
    /// The commanded speed of the path (`dynamic`).
    pub speed_mps: Option<f64>,
}

impl Phase {
    /// A phase that measures nothing in particular.
    pub fn named(label: impl Into<String>) -> Self {
        Self {
            label: label.into(),
            distance_m: None,
            speed_mps: None,
        }
    }
}

/// A painter's trigger schedule for a path that has none of its own ([`Motion::spraying_at`]
/// is `None`): the trigger is pulled for the first `on_ns` of every `period_ns`, counted from
/// the Unix epoch as periodic paths are, so with a period that divides the path's each pass
/// sprays the same stretches.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SprayCycle {
    pub period_ns: i64,
    pub on_ns: i64,
}

impl SprayCycle {
    /// Whether the trigger is pulled at `t_ns`.
    pub fn on_at(&self, t_ns: i64) -> bool {
        self.period_ns > 0 && t_ns.rem_euclid(self.period_ns) < self.on_ns
    }
}

/// Whether the painter sprays at `t_ns`: during the motion's own strokes when it has a trigger
/// schedule (raster), else on `cycle`'s, else never.
pub(crate) fn spraying(motion: &Motion, cycle: Option<&SprayCycle>, t_ns: i64) -> bool {
    motion
        .spraying_at(t_ns)
        .or_else(|| cycle.map(|c| c.on_at(t_ns)))
        .unwrap_or(false)
}

/// Everything a simulation needs; every frame is reproducible from it.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub phase: Phase,
    pub cameras: Vec<SimCamera>,
    /// Marker balls on the tool, each at its offset from the tool point `motion`.
    pub markers: Vec<SimMarker>,
    /// The path of the tool point (of the TCP for a pivoting tool).
    pub motion: Motion,
    /// How the tool turns; `None`: it keeps the booth's orientation and markers' offsets are
    /// booth-frame vectors.
    pub tool: Option<SimTool>,
    /// The painter's body: capsules that occlude the markers and the scene.
    pub body: Vec<SimCapsule>,
    /// When the trigger LED is lit on a motion without strokes of its own (`None`: never).
    pub spray: Option<SprayCycle>,
    pub noise: NoiseModel,
    pub seed: u64,
    /// The static booth: floor (z = 0, booth frame z up), walls, the part on its stand, light.
    pub scene: Scene,
    /// Start of the scenario in true time, ns: each camera's frames are those of its own grid
    /// (see [`SimCamera::frame_capture_ns`]) from here on ([`Scenario::frame_time_true_ns`]).
    pub start_ns: i64,
    /// How long the scenario runs, ns.
    pub duration_ns: i64,
}

impl Scenario {
    /// Every marker's centre at true time `t_true_ns`, booth frame.
    pub fn marker_positions_at(&self, t_true_ns: i64) -> Vec<(String, Point3<f64>)> {
        marker_positions(&self.markers, &self.motion, self.tool.as_ref(), t_true_ns)
    }

    /// `booth_from_tool` at `t_true_ns` for a scenario whose tool turns.
    pub fn tool_pose_at(&self, t_true_ns: i64) -> Option<Isometry3<f64>> {
        tool_pose(&self.motion, self.tool.as_ref(), t_true_ns)
    }

    /// The turning tool as a rigid body: its balls other than the trigger LED at their
    /// tool-frame offsets, and its TCP; `None` when the tool does not turn or has fewer than
    /// three such balls.
    pub fn tool_definition(&self) -> Option<boothcap_geometry::rigid_body::ToolDefinition> {
        use boothcap_geometry::rigid_body::{ToolDefinition, ToolMarker};
        let tool = self.tool.as_ref()?;
        let markers = self
            .markers
            .iter()
            .filter(|m| !m.trigger_led)
            .map(|m| ToolMarker {
                marker: m.name.clone(),
                tool_m: m.offset_m.into(),
            })
            .collect();
        ToolDefinition::new(tool.name.clone(), markers, tool.tcp_tool_m).ok()
    }

    /// The TCP (nozzle tip) in the booth frame at `t_true_ns`, for a scenario whose tool turns.
    pub fn tcp_at(&self, t_true_ns: i64) -> Option<Point3<f64>> {
        let tool = self.tool.as_ref()?;
        Some(tool.tcp_booth_m(&self.tool_pose_at(t_true_ns)?))
    }

    /// Whether the painter sprays at `t_true_ns` (the trigger LED is lit): during raster
    /// strokes, or on the scenario's [`SprayCycle`]; never for paths without either.
    pub fn trigger_on_at(&self, t_true_ns: i64) -> bool {
        spraying(&self.motion, self.spray.as_ref(), t_true_ns)
    }

    /// The painter's capsules at `t_true_ns`, booth frame.
    pub fn body_at(&self, t_true_ns: i64) -> Vec<Capsule> {
        body_at(&self.body, &self.motion, self.tool.as_ref(), t_true_ns)
    }

    /// How many frames camera `camera` captures in `duration_ns` (0 for a bad index).
    pub fn frame_count(&self, camera: usize) -> usize {
        let period_ns = self
            .cameras
            .get(camera)
            .map_or(0, SimCamera::frame_period_ns);
        if period_ns <= 0 || self.duration_ns <= 0 {
            return 0;
        }
        (self.duration_ns / period_ns) as usize
    }

    /// True capture time of frame `k` of camera `camera`: the `k`-th frame of the camera's grid
    /// (its exposure phase, in its clock, with jitter) from `start_ns` on.
    pub fn frame_time_true_ns(&self, camera: usize, k: usize) -> i64 {
        let Some(cam) = self.cameras.get(camera) else {
            return self.start_ns;
        };
        let first = cam.first_frame_at_or_after(cam.camera_time_ns(self.start_ns));
        cam.true_time_ns(cam.frame_capture_ns(first + k as i64))
    }

    /// The centre of the work volume, where the booth's cameras look.
    pub const WORK_CENTRE_M: [f64; 3] = [0.0, 0.0, 1.2];
}

/// `booth_from_tool` at `t_true_ns` for a tool that turns.
pub(crate) fn tool_pose(
    motion: &Motion,
    tool: Option<&SimTool>,
    t_true_ns: i64,
) -> Option<Isometry3<f64>> {
    Some(tool?.booth_from_tool(&motion.position_at(t_true_ns), t_true_ns))
}

/// Every marker's centre at `t_true_ns`, booth frame: the tool point plus the marker's offset
/// (turned with the tool when it turns).
pub(crate) fn marker_positions(
    markers: &[SimMarker],
    motion: &Motion,
    tool: Option<&SimTool>,
    t_true_ns: i64,
) -> Vec<(String, Point3<f64>)> {
    match tool_pose(motion, tool, t_true_ns) {
        Some(pose) => markers
            .iter()
            .map(|m| (m.name.clone(), pose * Point3::from(m.offset_m)))
            .collect(),
        None => {
            let p = motion.position_at(t_true_ns);
            markers
                .iter()
                .map(|m| (m.name.clone(), p + m.offset_m))
                .collect()
        }
    }
}

/// The body's capsules at `t_true_ns`, booth frame.
pub(crate) fn body_at(
    body: &[SimCapsule],
    motion: &Motion,
    tool: Option<&SimTool>,
    t_true_ns: i64,
) -> Vec<Capsule> {
    let pose = tool_pose(motion, tool, t_true_ns);
    let tool_m = pose.map_or_else(
        || motion.position_at(t_true_ns),
        |p| Point3::from(p.translation.vector),
    );
    let rotation = pose.map(|p| p.rotation);
    body.iter()
        .map(|c| Capsule {
            a_m: c.a.position_at(&tool_m, rotation.as_ref(), t_true_ns),
            b_m: c.b.position_at(&tool_m, rotation.as_ref(), t_true_ns),
            radius_m: c.radius_m,
        })
        .collect()
}

/// True time of the first frame of the built-in scenarios: a Unix time (2023-11-14), so
/// timestamps look like a real capture's.
pub const DEFAULT_START_NS: i64 = 1_700_000_000_000_000_000;

/// Clock offsets for the booth's cameras: tens to hundreds of milliseconds, some negative.
pub(crate) const CLOCK_OFFSETS_MS: [i64; 6] = [37, -121, 254, -68, 183, -9];

/// Frame-time jitter of the simulated cameras, ns (σ): USB cameras deliver frames about a
/// millisecond off their nominal grid.
pub(crate) const FRAME_JITTER_NS: i64 = 1_000_000;

/// Exposure phase of camera `i`: the cameras free-run, so their frame grids are offset from
/// one another by a fraction of the 33.3 ms period that differs per camera.
pub(crate) fn exposure_phase_ns(i: usize) -> i64 {
    (i as i64 * 11_700_000 + 4_100_000) % 33_333_333
}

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
                clock_offset_ns: clock_offset_ms * 1_000_000,
                exposure_phase_ns: exposure_phase_ns(i),
                frame_jitter_ns: FRAME_JITTER_NS,
                ..SimCamera::new(
                    format!("cam{i}"),
                    Intrinsics::kinect_v1(),
                    look_at(&eye, &centre, &Vector3::z()),
                )
            }
        })
        .collect();
    let markers = vec![SimMarker::blue(&scene.lighting)];
    let mut cameras = cameras;
    for c in &mut cameras {
        crate::Realism::default().apply_to_camera(c);
    }
    Scenario {
        name: "booth".to_owned(),
        phase: Phase::named("demo"),
        cameras,
        markers,
        motion: Motion::orbit(centre),
        body: Vec::new(),
        spray: None,
        tool: None,
        noise: NoiseModel::kinect_v2(),
        seed: 0x0B00_7CA9,
        scene,
        start_ns: DEFAULT_START_NS,
        duration_ns: 60_000_000_000,
    }
}

/// The demo painter's trigger: pulled for 1.5 s of every 2.25 s, so each 4.5 s orbit has two
/// strokes of about 0.75 m and two 0.75 s pauses (longer than the trigger's debouncing).
pub const DEMO_SPRAY: SprayCycle = SprayCycle {
    period_ns: 2_250_000_000,
    on_ns: 1_500_000_000,
};

/// What `boothcap demo` simulates (`sim:demo:K`): [`booth`] with the blue ball on a gun that
/// turns with a painter's wrist and carries magenta and yellow balls 13 cm away (the `booth`
/// scenario's gun, pointing along +x at rest), which the demo tracks as the rigid body `gun`;
/// its green trigger LED is lit while the painter sprays ([`DEMO_SPRAY`]), so recordings get
/// spray events (strokes, paint on and off) without anyone posting them.
pub fn demo_booth(n_cameras: usize) -> Scenario {
    let mut s = booth(n_cameras);
    let (markers, tool) = crate::builtin::booth_gun(&s.scene, 0.0);
    s.name = "demo".to_owned();
    s.markers = markers;
    s.tool = Some(tool);
    s.spray = Some(DEMO_SPRAY);
    s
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
    fn demo_gun_keeps_its_trigger_led_lit_on_the_spray_cycle() {
        let s = demo_booth(3);
        let led = s
            .markers
            .iter()
            .position(|m| m.trigger_led)
            .expect("the demo's gun has its LED");
        assert_eq!(s.markers[led].name, "trigger");
        // The LED is no ball of the rigid body.
        let gun = s.tool_definition().expect("the gun is a tool");
        assert_eq!(gun.markers.len(), 3);
        assert!(gun.markers.iter().all(|m| m.marker != "trigger"));
        // Lit two thirds of the time, in two strokes per 4.5 s orbit.
        let step_ns = 10_000_000;
        let period_ns = 4_500_000_000;
        let on: Vec<bool> = (0..period_ns / step_ns)
            .map(|k| s.trigger_on_at(s.start_ns + k * step_ns))
            .collect();
        let fraction = on.iter().filter(|o| **o).count() as f64 / on.len() as f64;
        assert!((fraction - 2.0 / 3.0).abs() < 0.01, "{fraction}");
        let edges = on.windows(2).filter(|w| !w[0] && w[1]).count();
        assert!(
            (1..=2).contains(&edges),
            "{edges} rising edges in one orbit"
        );
        // The renderer agrees, and draws the LED only while it is lit.
        let r = crate::Renderer::new(&s, 0).expect("renderer");
        for k in (0..period_ns / step_ns).step_by(7) {
            let t = s.start_ns + k * step_ns;
            let truth = r.ground_truth(t);
            assert_eq!(truth.trigger_on, s.trigger_on_at(t), "at {t}");
            if !truth.trigger_on {
                assert!(!truth.visible[led]);
            }
        }
        // The other scenarios built on the booth keep no schedule.
        assert_eq!(booth(3).spray, None);
    }

    #[test]
    fn blue_spec_is_blue() {
        let m = SimMarker::blue(&Lighting::booth());
        assert!(m.spec.hue.0 >= 95 && m.spec.hue.1 <= 135, "{:?}", m.spec);
        assert!(m.spec.sat.0 >= 80);
        assert_eq!(m.spec.radius_m, 0.02);
    }
}
