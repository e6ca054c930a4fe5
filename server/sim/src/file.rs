//! TOML scenario files: cameras, scene, markers, motion (static, the robot test path, raster
//! strokes, an orbit, TRC or TUM replays), the painter's body, noise, duration, seed and phases, turned into the
//! same [`Scenario`]s the built-ins give. Parsing is pure: files a motion refers to are read
//! through a closure the caller passes, so this crate does no IO.

use crate::SimError;
use crate::motion::Motion;
use crate::noise::NoiseModel;
use crate::recorded::{looped_samples, parse_trc_marker, parse_tum_positions};
use crate::scenario::{
    Anchor, CameraModel, DEFAULT_START_NS, FRAME_JITTER_NS, Phase, Scenario, SimCamera, SimCapsule,
    SimMarker, exposure_phase_ns,
};
use crate::scene::Scene;
use crate::tool::{Attitude, SimAim, SimTool};
use boothcap_geometry::math::{Point3, Vector3, look_at};
use serde::Deserialize;
use std::f64::consts::TAU;

/// A scenario file as written (see `scenarios/*.toml` for commented examples).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    /// Seed of every noise stream; the same file and seed give bit-identical frames.
    pub seed: u64,
    /// Length of each phase, seconds.
    pub duration_s: f64,
    /// Camera model of every camera unless a camera names its own; default `vga`.
    #[serde(default)]
    pub camera_model: Option<CameraModel>,
    #[serde(default)]
    pub scene: SceneSpec,
    /// Cameras on a ring around a target (or use `camera` for explicit ones).
    #[serde(default)]
    pub ring: Option<RingSpec>,
    #[serde(default)]
    pub camera: Vec<CameraSpec>,
    /// Marker balls; default one blue 2 cm ball at the tool point.
    #[serde(default)]
    pub marker: Vec<MarkerFileSpec>,
    pub motion: MotionSpec,
    /// How the tool turns (markers' `offset_m` are then in the tool frame); default: it does not.
    #[serde(default)]
    pub tool: Option<ToolSpec>,
    /// The painter's body: capsules that hide the markers; default none.
    #[serde(default)]
    pub body: Vec<CapsuleFileSpec>,
    /// The noise model; omitted fields are the Kinect v2 model's.
    #[serde(default)]
    pub noise: NoiseModel,
    /// Phases one after another in true time, each overriding a measured condition; default one.
    #[serde(default)]
    pub phase: Vec<PhaseSpec>,
    /// Realism factors (every one on unless set to `false`; see [`crate::Realism`]).
    #[serde(default)]
    pub realism: crate::Realism,
}

/// The static booth: a room of walls `half_room_m` from the centre, a part on a stand.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSpec {
    pub half_room_m: f64,
    pub part_top_m: f64,
}

impl Default for SceneSpec {
    fn default() -> Self {
        Self {
            half_room_m: 2.8,
            part_top_m: 0.75,
        }
    }
}

/// `count` cameras evenly round a ring, looking at `target_m`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RingSpec {
    pub count: usize,
    /// Horizontal distance from the target, metres (a phase's `distance_m` replaces it by the
    /// straight-line distance at `elevation_deg`).
    #[serde(default = "default_ring_radius")]
    pub radius_m: f64,
    /// Height of the cameras above the target, metres.
    #[serde(default)]
    pub height_above_target_m: f64,
    #[serde(default = "work_centre")]
    pub target_m: [f64; 3],
    /// Azimuth of the first camera, degrees from the booth's x axis.
    #[serde(default = "default_azimuth")]
    pub first_azimuth_deg: f64,
}

fn default_ring_radius() -> f64 {
    2.2
}
fn default_azimuth() -> f64 {
    30.0
}
fn work_centre() -> [f64; 3] {
    Scenario::WORK_CENTRE_M
}

/// One explicitly placed camera.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub name: Option<String>,
    pub eye_m: [f64; 3],
    #[serde(default = "work_centre")]
    pub target_m: [f64; 3],
    pub model: Option<CameraModel>,
    pub fps: Option<f64>,
    pub clock_offset_ms: Option<f64>,
    pub exposure_phase_ms: Option<f64>,
    pub jitter_ms: Option<f64>,
    pub exposure_ms: Option<f64>,
    pub latency_ms: Option<f64>,
    pub usb_jitter_ms: Option<f64>,
    pub drift_ppm: Option<f64>,
}

/// One capsule of the painter's body (a segment between two points, and a radius).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapsuleFileSpec {
    pub name: String,
    /// Albedo; default the white coverall. Must not look like any marker under the lighting.
    #[serde(default = "coverall_rgb")]
    pub rgb: [u8; 3],
    pub radius_m: f64,
    pub a: AnchorFileSpec,
    pub b: AnchorFileSpec,
}

fn coverall_rgb() -> [u8; 3] {
    crate::builtin::COVERALL_RGB
}

/// An end of a body capsule: `follow · tool(t) + (1 − follow) · (at_m + sway(t)) + offset_m`,
/// so `follow = 1` is a hand (its `offset_m` then turns with a turning tool), 0 a point on its
/// own (swaying) path, and 0.5 an elbow halfway between its rest point and the hand.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorFileSpec {
    #[serde(default)]
    pub at_m: [f64; 3],
    #[serde(default)]
    pub follow: f64,
    #[serde(default)]
    pub offset_m: [f64; 3],
    /// Sinusoidal sway about `at_m` (amplitude per axis, booth frame, metres).
    #[serde(default)]
    pub sway_m: [f64; 3],
    #[serde(default = "default_sway_period")]
    pub sway_period_s: f64,
}

fn default_sway_period() -> f64 {
    5.0
}

/// A camera's clock and exposure; omitted fields are the booth's defaults for its index.
#[derive(Clone, Debug, Default)]
pub struct TimingSpec {
    pub fps: Option<f64>,
    pub clock_offset_ms: Option<f64>,
    pub exposure_phase_ms: Option<f64>,
    pub jitter_ms: Option<f64>,
    /// Colour exposure for motion blur, ms (0: none; default: drawn per camera, 10–33, with
    /// `realism.motion_blur`).
    pub exposure_ms: Option<f64>,
    /// Device latency exposure → host arrival, ms (default: drawn per camera, 20–90).
    pub latency_ms: Option<f64>,
    /// σ of the USB arrival jitter, ms (default: drawn per camera, 2–4).
    pub usb_jitter_ms: Option<f64>,
    /// Host clock rate error, ppm (default: drawn per camera, ±10–50).
    pub drift_ppm: Option<f64>,
}

/// A marker ball on the tool.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerFileSpec {
    pub name: String,
    pub rgb: [u8; 3],
    #[serde(default = "default_radius")]
    pub radius_m: f64,
    #[serde(default)]
    pub offset_m: [f64; 3],
    /// A trigger LED: lit only while the motion sprays (raster strokes).
    #[serde(default)]
    pub trigger_led: bool,
}

fn default_radius() -> f64 {
    0.02
}

/// The tool's path.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MotionSpec {
    /// Held still at `position_m`.
    Static { position_m: [f64; 3] },
    /// The seed's robot test path: the edges of a box (corners in all three axes).
    RobotPath {
        #[serde(default = "work_centre")]
        centre_m: [f64; 3],
        half_extent_m: [f64; 3],
        speed_mps: f64,
    },
    /// Raster paint strokes with semicircular turnarounds; sprays along the strokes.
    Raster {
        origin_m: [f64; 3],
        across: [f64; 3],
        down: [f64; 3],
        stroke_m: f64,
        row_step_m: f64,
        rows: u32,
        speed_mps: f64,
    },
    /// The demo's tilted orbit around `centre_m`.
    Orbit {
        #[serde(default = "work_centre")]
        centre_m: [f64; 3],
    },
    /// A hand marker of a Vicon TRC file (mm), centred on `centre_m`, looped forwards then back.
    Trc {
        path: String,
        marker: String,
        #[serde(default = "work_centre")]
        centre_m: [f64; 3],
    },
    /// TUM trajectory positions (`t x y z qx qy qz qw`), centred on `centre_m`, looped.
    Tum {
        path: String,
        #[serde(default = "work_centre")]
        centre_m: [f64; 3],
    },
}

/// A tool that turns: `rest_deg` and a sinusoidal wobble of yaw, pitch and roll (z-y-x),
/// its TCP in the tool frame, and whether the motion drives the TCP (`pivot`: the gun turns
/// about its fixed nozzle tip).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolSpec {
    #[serde(default = "default_tool_name")]
    pub name: String,
    #[serde(default)]
    pub rest_deg: [f64; 3],
    #[serde(default)]
    pub amplitude_deg: [f64; 3],
    #[serde(default = "default_wobble_periods")]
    pub period_s: [f64; 3],
    #[serde(default)]
    pub phase_deg: [f64; 3],
    #[serde(default)]
    pub tcp_m: [f64; 3],
    #[serde(default)]
    pub pivot: bool,
    /// Aim mode: the motion drives the point the spray axis is aimed at, from this mean
    /// stand-off (metres); not with `pivot`.
    #[serde(default)]
    pub aim_m: Option<f64>,
    /// The spray axis in the tool frame for aim mode (any length; default x, the nozzle).
    #[serde(default = "default_aim_axis")]
    pub aim_axis: [f64; 3],
    /// Half the range the stand-off varies by in aim mode, metres (default 0.05).
    #[serde(default = "default_aim_range")]
    pub aim_range_m: f64,
}

fn default_aim_axis() -> [f64; 3] {
    [1.0, 0.0, 0.0]
}

fn default_aim_range() -> f64 {
    0.05
}

fn default_tool_name() -> String {
    "gun".to_owned()
}

fn default_wobble_periods() -> [f64; 3] {
    [3.7, 2.9, 5.3]
}

/// One phase: a label and the condition it measures.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseSpec {
    pub label: Option<String>,
    /// Distance from every ring camera to the target, metres (like the built-in `static`).
    pub distance_m: Option<f64>,
    /// Speed of the robot path or raster, metres per second (like the built-in `dynamic`).
    pub speed_mps: Option<f64>,
}

fn file_error(field: impl Into<String>, reason: impl Into<String>) -> SimError {
    SimError::File {
        field: field.into(),
        reason: reason.into(),
    }
}

fn point(p: [f64; 3]) -> Point3<f64> {
    Point3::new(p[0], p[1], p[2])
}

fn finite(field: &str, values: &[f64]) -> Result<(), SimError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(file_error(field, "must be finite numbers"))
    }
}

fn positive(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(file_error(field, format!("must be positive, got {v}")))
    }
}

fn ms_to_ns(ms: f64) -> i64 {
    (ms * 1e6).round() as i64
}

impl ScenarioFile {
    /// Parses a scenario file; the error names the line and the bad key.
    pub fn parse(text: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::File {
            field: e
                .span()
                .map(|s| {
                    let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                    format!("line {line}")
                })
                .unwrap_or_else(|| "file".to_owned()),
            reason: e.message().to_owned(),
        })
    }

    /// Builds the scenario's phases; `read(path)` returns the text of a motion file the
    /// scenario names (relative paths as the caller resolves them).
    pub fn build(
        &self,
        read: impl Fn(&str) -> Result<String, String>,
    ) -> Result<Vec<Scenario>, SimError> {
        if self.name.trim().is_empty() {
            return Err(file_error("name", "must not be empty"));
        }
        positive("duration_s", self.duration_s)?;
        if self.duration_s > 3600.0 {
            return Err(file_error("duration_s", "at most 3600 s per phase"));
        }
        positive("scene.half_room_m", self.scene.half_room_m)?;
        positive("scene.part_top_m", self.scene.part_top_m)?;
        self.noise
            .validate()
            .map_err(|e| file_error("noise", e.to_string()))?;
        let scene = Scene::booth(self.scene.half_room_m, self.scene.part_top_m);
        let markers = self.markers(&scene)?;
        let body = self.body(&scene, &markers)?;
        let motion = self.motion(&read)?;
        let tool = self.tool()?;
        let phases = if self.phase.is_empty() {
            vec![PhaseSpec {
                label: None,
                distance_m: None,
                speed_mps: None,
            }]
        } else {
            self.phase.clone()
        };
        let duration_ns = (self.duration_s * 1e9).round() as i64;
        let mut start_ns = DEFAULT_START_NS;
        let mut out = Vec::new();
        for (i, p) in phases.iter().enumerate() {
            let field = |f: &str| format!("phase[{i}].{f}");
            let mut motion = motion.clone();
            if let Some(v) = p.speed_mps {
                positive(&field("speed_mps"), v)?;
                match &mut motion {
                    Motion::Polyline { speed_mps, .. } | Motion::Raster { speed_mps, .. } => {
                        *speed_mps = v;
                    }
                    _ => {
                        return Err(file_error(
                            field("speed_mps"),
                            "only a robot-path or raster motion has a speed",
                        ));
                    }
                }
            }
            if let Some(d) = p.distance_m {
                positive(&field("distance_m"), d)?;
                if self.ring.is_none() {
                    return Err(file_error(field("distance_m"), "needs a [ring] of cameras"));
                }
            }
            let cameras = self.cameras(p.distance_m)?;
            // A periodic path starts each phase at its own start, so its cycles are whole.
            let phase_start_ns = match motion.period_ns() {
                Some(period) if period > 0 => start_ns - start_ns.rem_euclid(period) + period,
                _ => start_ns,
            };
            let label = p
                .label
                .clone()
                .unwrap_or_else(|| match (p.distance_m, p.speed_mps) {
                    (Some(d), _) => format!("{d:.1} m"),
                    (None, Some(v)) => format!("{v:.2} m/s"),
                    _ => self.name.clone(),
                });
            out.push(Scenario {
                name: self.name.clone(),
                phase: Phase {
                    label,
                    distance_m: p.distance_m,
                    speed_mps: p.speed_mps,
                },
                cameras,
                markers: markers.clone(),
                motion,
                body: body.clone(),
                spray: None,
                tool: tool.clone(),
                noise: self.noise.clone(),
                seed: self.seed ^ (0x100 * (i as u64 + 1)),
                scene: scene.clone(),
                start_ns: phase_start_ns,
                duration_ns,
            });
            start_ns = phase_start_ns + duration_ns;
        }
        Ok(out)
    }

    fn tool(&self) -> Result<Option<SimTool>, SimError> {
        let Some(t) = &self.tool else {
            return Ok(None);
        };
        crate::protocol_name_check(&t.name).map_err(|reason| file_error("tool.name", reason))?;
        finite("tool.rest_deg", &t.rest_deg)?;
        finite("tool.amplitude_deg", &t.amplitude_deg)?;
        finite("tool.phase_deg", &t.phase_deg)?;
        finite("tool.tcp_m", &t.tcp_m)?;
        for (i, p) in t.period_s.iter().enumerate() {
            positive(&format!("tool.period_s[{i}]"), *p)?;
        }
        let aim = match t.aim_m {
            None => None,
            Some(_) if t.pivot => {
                return Err(file_error(
                    "tool.aim_m",
                    "a tool either pivots (pivot = true) or aims (aim_m), not both",
                ));
            }
            Some(stand_off_m) => {
                positive("tool.aim_m", stand_off_m)?;
                finite("tool.aim_axis", &t.aim_axis)?;
                finite("tool.aim_range_m", &[t.aim_range_m])?;
                let axis = Vector3::from(t.aim_axis);
                if axis.norm() < 1e-9 {
                    return Err(file_error("tool.aim_axis", "must not be zero"));
                }
                if !(0.0..stand_off_m).contains(&t.aim_range_m) {
                    return Err(file_error(
                        "tool.aim_range_m",
                        "must be at least 0 and less than aim_m",
                    ));
                }
                Some(SimAim {
                    axis_tool: axis.normalize(),
                    stand_off_m,
                    stand_off_amplitude_m: t.aim_range_m,
                    period_ns: 3_100_000_000,
                })
            }
        };
        Ok(Some(SimTool {
            name: t.name.clone(),
            attitude: Attitude {
                rest_rad: t.rest_deg.map(f64::to_radians),
                amplitude_rad: t.amplitude_deg.map(f64::to_radians),
                period_ns: t.period_s.map(|s| (s * 1e9).round() as i64),
                phase_rad: t.phase_deg.map(f64::to_radians),
            },
            tcp_tool_m: Vector3::from(t.tcp_m),
            pivot: t.pivot,
            aim,
        }))
    }

    fn body(&self, scene: &Scene, markers: &[SimMarker]) -> Result<Vec<SimCapsule>, SimError> {
        let (dark, bright) = scene.lighting.shade_range();
        self.body
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let field = |f: &str| format!("body[{i}].{f}");
                if c.name.trim().is_empty() {
                    return Err(file_error(field("name"), "must not be empty"));
                }
                positive(&field("radius_m"), c.radius_m)?;
                // Shaded anywhere between the darkest and the brightest side, the capsule must
                // not pass for a marker, or the tracker would follow the painter's sleeve.
                for step in 0..=10 {
                    let k = dark + (bright.min(1.0) - dark) * f64::from(step) / 10.0;
                    let [r, g, b] = c
                        .rgb
                        .map(|v| (f64::from(v) * k).round().clamp(0.0, 255.0) as u8);
                    let (h, sat, v) = boothcap_vision::hsv::rgb_to_hsv(r, g, b);
                    if let Some(m) = markers.iter().find(|m| m.spec.contains_hsv(h, sat, v)) {
                        return Err(file_error(
                            field("rgb"),
                            format!(
                                "{:?} shades to [{r}, {g}, {b}], inside marker {:?}'s colour range",
                                c.rgb, m.name
                            ),
                        ));
                    }
                }
                let anchor = |end: &str, a: &AnchorFileSpec| -> Result<Anchor, SimError> {
                    let f = |k: &str| field(&format!("{end}.{k}"));
                    finite(&f("at_m"), &a.at_m)?;
                    finite(&f("offset_m"), &a.offset_m)?;
                    finite(&f("sway_m"), &a.sway_m)?;
                    if !(0.0..=1.0).contains(&a.follow) {
                        return Err(file_error(
                            f("follow"),
                            format!("must be between 0 and 1, got {}", a.follow),
                        ));
                    }
                    positive(&f("sway_period_s"), a.sway_period_s)?;
                    let path = if a.sway_m == [0.0; 3] {
                        Motion::Static {
                            position_m: point(a.at_m),
                        }
                    } else {
                        Motion::Lissajous {
                            centre_m: point(a.at_m),
                            amplitude_m: Vector3::from(a.sway_m),
                            harmonics: [1, 1, 1],
                            phase_rad: [0.0; 3],
                            period_ns: (a.sway_period_s * 1e9).round() as i64,
                        }
                    };
                    Ok(Anchor {
                        path,
                        tool_weight: a.follow,
                        offset_m: Vector3::from(a.offset_m),
                    })
                };
                Ok(SimCapsule {
                    name: c.name.clone(),
                    rgb: c.rgb,
                    radius_m: c.radius_m,
                    a: anchor("a", &c.a)?,
                    b: anchor("b", &c.b)?,
                })
            })
            .collect()
    }

    fn markers(&self, scene: &Scene) -> Result<Vec<SimMarker>, SimError> {
        if self.marker.is_empty() {
            return Ok(vec![SimMarker::blue(&scene.lighting)]);
        }
        self.marker
            .iter()
            .enumerate()
            .map(|(i, m)| {
                positive(&format!("marker[{i}].radius_m"), m.radius_m)?;
                finite(&format!("marker[{i}].offset_m"), &m.offset_m)?;
                let mut s = SimMarker::new(&m.name, m.rgb, m.radius_m, &scene.lighting)
                    .at_offset(Vector3::from(m.offset_m));
                s.trigger_led = m.trigger_led;
                Ok(s)
            })
            .collect()
    }

    fn motion(&self, read: &impl Fn(&str) -> Result<String, String>) -> Result<Motion, SimError> {
        let m = match &self.motion {
            MotionSpec::Static { position_m } => {
                finite("motion.position_m", position_m)?;
                Motion::Static {
                    position_m: point(*position_m),
                }
            }
            MotionSpec::RobotPath {
                centre_m,
                half_extent_m,
                speed_mps,
            } => {
                finite("motion.centre_m", centre_m)?;
                for (axis, h) in half_extent_m.iter().enumerate() {
                    positive(&format!("motion.half_extent_m[{axis}]"), *h)?;
                }
                positive("motion.speed_mps", *speed_mps)?;
                Motion::robot_test_path(point(*centre_m), Vector3::from(*half_extent_m), *speed_mps)
            }
            MotionSpec::Raster {
                origin_m,
                across,
                down,
                stroke_m,
                row_step_m,
                rows,
                speed_mps,
            } => {
                finite("motion.origin_m", origin_m)?;
                let unit = |field: &str, v: &[f64; 3]| {
                    let v = Vector3::from(*v);
                    if v.norm().is_finite() && v.norm() > 1e-9 {
                        Ok(v.normalize())
                    } else {
                        Err(file_error(field, "must be a non-zero direction"))
                    }
                };
                let (across, down) = (unit("motion.across", across)?, unit("motion.down", down)?);
                if across.dot(&down).abs() > 1e-6 {
                    return Err(file_error("motion.down", "must be perpendicular to across"));
                }
                positive("motion.stroke_m", *stroke_m)?;
                positive("motion.row_step_m", *row_step_m)?;
                positive("motion.speed_mps", *speed_mps)?;
                if *rows < 2 {
                    return Err(file_error("motion.rows", "need at least 2 rows"));
                }
                Motion::Raster {
                    origin_m: point(*origin_m),
                    across_booth: across,
                    down_booth: down,
                    stroke_m: *stroke_m,
                    row_step_m: *row_step_m,
                    rows: *rows,
                    speed_mps: *speed_mps,
                }
            }
            MotionSpec::Orbit { centre_m } => {
                finite("motion.centre_m", centre_m)?;
                Motion::orbit(point(*centre_m))
            }
            MotionSpec::Trc {
                path,
                marker,
                centre_m,
            } => {
                let text = read(path).map_err(|e| file_error("motion.path", e))?;
                let track = parse_trc_marker(&text, marker)?;
                looped_samples(&track, point(*centre_m))
            }
            MotionSpec::Tum { path, centre_m } => {
                let text = read(path).map_err(|e| file_error("motion.path", e))?;
                let track = parse_tum_positions(&text)?;
                looped_samples(&track, point(*centre_m))
            }
        };
        Ok(m)
    }

    /// The cameras, with the ring at `distance_m` from its target when a phase says so.
    fn cameras(&self, distance_m: Option<f64>) -> Result<Vec<SimCamera>, SimError> {
        if self.ring.is_some() != self.camera.is_empty() {
            return Err(file_error(
                "ring",
                "give either a [ring] or one or more [[camera]] tables",
            ));
        }
        let default_model = self.camera_model.unwrap_or(CameraModel::Vga);
        let mut out = Vec::new();
        if let Some(ring) = &self.ring {
            if !(1..=16).contains(&ring.count) {
                return Err(file_error("ring.count", "must be 1 to 16"));
            }
            positive("ring.radius_m", ring.radius_m)?;
            finite("ring.target_m", &ring.target_m)?;
            finite("ring.height_above_target_m", &[ring.height_above_target_m])?;
            let target = point(ring.target_m);
            for i in 0..ring.count {
                let a = TAU * i as f64 / ring.count as f64 + ring.first_azimuth_deg.to_radians();
                let (radius, height) = match distance_m {
                    // Keep the ring's elevation angle, at the phase's distance.
                    Some(d) => {
                        let elevation = ring.height_above_target_m.atan2(ring.radius_m);
                        (d * elevation.cos(), d * elevation.sin())
                    }
                    None => (ring.radius_m, ring.height_above_target_m),
                };
                let eye = target + Vector3::new(radius * a.cos(), radius * a.sin(), height);
                out.push(self.camera(
                    i,
                    None,
                    eye,
                    target,
                    default_model,
                    &TimingSpec::default(),
                )?);
            }
        }
        for (i, c) in self.camera.iter().enumerate() {
            finite(&format!("camera[{i}].eye_m"), &c.eye_m)?;
            finite(&format!("camera[{i}].target_m"), &c.target_m)?;
            if (point(c.eye_m) - point(c.target_m)).norm() < 1e-3 {
                return Err(file_error(
                    format!("camera[{i}].target_m"),
                    "must differ from eye_m",
                ));
            }
            out.push(self.camera(
                i,
                c.name.clone(),
                point(c.eye_m),
                point(c.target_m),
                c.model.unwrap_or(default_model),
                &TimingSpec {
                    fps: c.fps,
                    clock_offset_ms: c.clock_offset_ms,
                    exposure_phase_ms: c.exposure_phase_ms,
                    jitter_ms: c.jitter_ms,
                    exposure_ms: c.exposure_ms,
                    latency_ms: c.latency_ms,
                    usb_jitter_ms: c.usb_jitter_ms,
                    drift_ppm: c.drift_ppm,
                },
            )?);
        }
        Ok(out)
    }

    fn camera(
        &self,
        i: usize,
        name: Option<String>,
        eye: Point3<f64>,
        target: Point3<f64>,
        model: CameraModel,
        timing: &TimingSpec,
    ) -> Result<SimCamera, SimError> {
        let field = |f: &str| format!("camera[{i}].{f}");
        let mut cam = SimCamera::new(
            name.unwrap_or_else(|| format!("cam{i}")),
            boothcap_vision::camera::Intrinsics::kinect_v1(),
            look_at(&eye, &target, &Vector3::z()),
        );
        model.apply(&mut cam);
        self.realism.apply_to_camera(&mut cam);
        if let Some(ms) = timing.clock_offset_ms {
            cam.clock_offset_ns = ms_to_ns(ms);
        }
        if let Some(ms) = timing.latency_ms {
            cam.latency_ns = ms_to_ns(ms);
        }
        if let Some(ms) = timing.usb_jitter_ms {
            cam.usb_jitter_ns = ms_to_ns(ms);
        }
        if let Some(ppm) = timing.drift_ppm {
            cam.clock_drift_ppm = ppm;
        }
        finite(&field("drift_ppm"), &[timing.drift_ppm.unwrap_or(0.0)])?;
        if cam.latency_ns < 0 || cam.latency_ns > 1_000_000_000 {
            return Err(file_error(field("latency_ms"), "must be 0 to 1000"));
        }
        if cam.usb_jitter_ns < 0 || cam.usb_jitter_ns > cam.frame_period_ns() / 4 {
            return Err(file_error(
                field("usb_jitter_ms"),
                "must be 0 to a quarter period",
            ));
        }
        if cam.clock_drift_ppm.abs() > 1000.0 {
            return Err(file_error(field("drift_ppm"), "must be within ±1000"));
        }
        cam.exposure_phase_ns = timing
            .exposure_phase_ms
            .map_or(exposure_phase_ns(i), ms_to_ns);
        cam.frame_jitter_ns = timing.jitter_ms.map_or(FRAME_JITTER_NS, ms_to_ns);
        if let Some(ms) = timing.exposure_ms {
            cam.exposure_ns = ms_to_ns(ms);
        }
        cam.fps = timing.fps.unwrap_or(30.0);
        if !(cam.fps > 0.0 && cam.fps <= 1000.0) {
            return Err(file_error(field("fps"), "must be in (0, 1000]"));
        }
        finite(
            &field("clock_offset_ms"),
            &[timing.clock_offset_ms.unwrap_or(0.0)],
        )?;
        let period = cam.frame_period_ns();
        if timing.exposure_ms.is_none() {
            // A drawn exposure never outlasts the frame (a faster camera exposes shorter).
            cam.exposure_ns = cam.exposure_ns.min(period);
        }
        // Colour and depth stay within half a frame of each other at any rate.
        cam.colour_delay_ns = cam.colour_delay_ns.clamp(-period / 2, period / 2);
        if cam.frame_jitter_ns < 0 || cam.frame_jitter_ns > period / 4 {
            return Err(file_error(
                field("jitter_ms"),
                "must be 0 to a quarter period",
            ));
        }
        if cam.exposure_ns < 0 || cam.exposure_ns > period {
            return Err(file_error(field("exposure_ms"), "must be 0 to one period"));
        }
        if cam.exposure_phase_ns < 0 || cam.exposure_phase_ns >= period {
            return Err(file_error(
                field("exposure_phase_ms"),
                "must be 0 to one period",
            ));
        }
        Ok(cam)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
seed = 7
duration_s = 1.0
[ring]
count = 2
[motion]
kind = "robot-path"
half_extent_m = [0.1, 0.1, 0.1]
speed_mps = 0.5
[[phase]]
speed_mps = 0.25
[[phase]]
speed_mps = 1.0
"#;

    fn no_files(_: &str) -> Result<String, String> {
        Err("no files here".to_owned())
    }

    fn check_err(text: &str, expect: &str) {
        let err = ScenarioFile::parse(text)
            .and_then(|f| f.build(no_files))
            .expect_err("should fail")
            .to_string();
        assert!(err.contains(expect), "{err:?} should contain {expect:?}");
    }

    #[test]
    fn a_file_builds_its_phases() {
        let set = ScenarioFile::parse(MINIMAL)
            .expect("parses")
            .build(no_files)
            .expect("builds");
        assert_eq!(set.len(), 2);
        assert_eq!(set[0].phase.speed_mps, Some(0.25));
        assert_eq!(set[1].phase.label, "1.00 m/s");
        assert!(set[1].start_ns >= set[0].start_ns + set[0].duration_ns);
        assert_eq!(set[0].cameras.len(), 2);
        assert_eq!(set[0].cameras[0].intrinsics.width, 640);
        assert_eq!(set[0].markers.len(), 1);
        assert_eq!(set[0].noise, NoiseModel::kinect_v2());
        match &set[1].motion {
            Motion::Polyline { speed_mps, .. } => assert_eq!(*speed_mps, 1.0),
            m => panic!("{m:?}"),
        }
        // Same text, same scenarios.
        let again = ScenarioFile::parse(MINIMAL)
            .expect("parses")
            .build(no_files)
            .expect("builds");
        assert_eq!(set, again);
    }

    #[test]
    fn bad_fields_are_named() {
        check_err(
            &MINIMAL.replace("seed = 7", "seed = 7\nsede = 1"),
            "line 4: unknown field `sede`",
        );
        check_err(&MINIMAL.replace("seed = 7\n", ""), "missing field `seed`");
        check_err(
            &MINIMAL.replace("duration_s = 1.0", "duration_s = -1.0"),
            "duration_s",
        );
        check_err(&MINIMAL.replace("count = 2", "count = 0"), "ring.count");
        check_err(
            &MINIMAL.replace("speed_mps = 0.25", "speed_mps = 0.0"),
            "phase[0].speed_mps",
        );
        check_err(
            &MINIMAL.replace("kind = \"robot-path\"", "kind = \"teleport\""),
            "teleport",
        );
        check_err(
            &MINIMAL.replace("[ring]", "camera_model = \"kinect9\"\n[ring]"),
            "kinect9",
        );
        check_err(
            &MINIMAL.replace("count = 2", "count = 2\nradius_m = \"far\""),
            "line 7",
        );
        check_err(
            "name = \"t\"\nseed = 1\nduration_s = 1.0\n[ring]\ncount = 1\n[motion]\nkind = \"trc\"\npath = \"x.trc\"\nmarker = \"WRIST\"\n",
            "motion.path: no files here",
        );
        check_err(
            &MINIMAL.replace(
                "[[phase]]\nspeed_mps = 0.25",
                "[noise]\ncorrelated_variance_fraction = 2.0\n[[phase]]\nspeed_mps = 0.25",
            ),
            "correlated_variance_fraction",
        );
    }

    #[test]
    fn a_tool_table_makes_the_tool_turn() {
        let text = MINIMAL.replace(
            "[[phase]]\nspeed_mps = 0.25",
            "[tool]\nrest_deg = [90.0, 0.0, 0.0]\namplitude_deg = [10.0, 5.0, 5.0]\n\
             tcp_m = [0.1, 0.0, 0.0]\npivot = true\n\
             [[marker]]\nname = \"blue\"\nrgb = [28, 64, 205]\noffset_m = [-0.1, 0.0, 0.0]\n\
             [[phase]]\nspeed_mps = 0.25",
        );
        let set = ScenarioFile::parse(&text)
            .and_then(|f| f.build(no_files))
            .expect("builds");
        let s = &set[0];
        let tool = s.tool.as_ref().expect("tool");
        assert_eq!(tool.name, "gun");
        assert!(tool.pivot);
        // Pivoting: the TCP is on the path, the ball 0.1 m behind it along the tool's x.
        let t = s.start_ns + 400_000_000;
        let tcp = s.tcp_at(t).expect("tcp");
        assert!((tcp - s.motion.position_at(t)).norm() < 1e-12);
        let ball = s.marker_positions_at(t)[0].1;
        assert!(((ball - tcp).norm() - 0.2).abs() < 1e-12);
        check_err(
            &MINIMAL.replace(
                "[[phase]]\nspeed_mps = 0.25",
                "[tool]\nperiod_s = [1.0, 0.0, 1.0]\n[[phase]]\nspeed_mps = 0.25",
            ),
            "tool.period_s[1]",
        );
        check_err(
            &MINIMAL.replace(
                "[[phase]]\nspeed_mps = 0.25",
                "[tool]\nspin = 1\n[[phase]]\nspeed_mps = 0.25",
            ),
            "spin",
        );
        for (tool, expect) in [
            ("pivot = true\naim_m = 0.3", "not both"),
            ("aim_m = -0.3", "tool.aim_m"),
            ("aim_m = 0.3\naim_axis = [0.0, 0.0, 0.0]", "tool.aim_axis"),
            ("aim_m = 0.3\naim_range_m = 0.3", "tool.aim_range_m"),
        ] {
            check_err(
                &MINIMAL.replace(
                    "[[phase]]\nspeed_mps = 0.25",
                    &format!("[tool]\n{tool}\n[[phase]]\nspeed_mps = 0.25"),
                ),
                expect,
            );
        }
        // Aiming: the spray axis passes through the path's point.
        let text = MINIMAL.replace(
            "[[phase]]\nspeed_mps = 0.25",
            "[tool]\namplitude_deg = [10.0, 5.0, 5.0]\ntcp_m = [0.1, 0.0, 0.0]\naim_m = 0.3\n\
             aim_axis = [2.0, 0.0, 0.0]\n[[phase]]\nspeed_mps = 0.25",
        );
        let set = ScenarioFile::parse(&text)
            .and_then(|f| f.build(no_files))
            .expect("builds");
        let s = &set[0];
        let tool = s.tool.as_ref().expect("tool");
        assert_eq!(tool.aim.expect("aims").axis_tool, Vector3::x());
        let t = s.start_ns + 400_000_000;
        let tcp = s.tcp_at(t).expect("tcp");
        let pose = tool.booth_from_tool(&s.motion.position_at(t), t);
        let to_target = s.motion.position_at(t) - tcp;
        let along = pose.rotation * Vector3::x();
        assert!(to_target.normalize().cross(&along).norm() < 1e-12 && to_target.dot(&along) > 0.0);
    }

    const BODY: &str = r#"
name = "b"
seed = 2
duration_s = 1.0
[[camera]]
eye_m = [0.0, -2.0, 1.2]
target_m = [0.0, 0.0, 1.2]
[motion]
kind = "static"
position_m = [0.0, 0.0, 1.2]
[[body]]
name = "torso"
radius_m = 0.15
a = { at_m = [0.0, -1.0, 0.9] }
b = { at_m = [0.0, -1.0, 1.5], sway_m = [0.2, 0.0, 0.0], sway_period_s = 2.0 }
[[body]]
name = "forearm"
rgb = [196, 150, 122]
radius_m = 0.04
a = { at_m = [0.2, -0.8, 1.3], follow = 0.5 }
b = { follow = 1.0, offset_m = [0.0, -0.08, -0.02] }
"#;

    #[test]
    fn a_body_table_makes_capsules_that_hide_the_ball() {
        let set = ScenarioFile::parse(BODY)
            .expect("parses")
            .build(no_files)
            .expect("builds");
        let s = &set[0];
        assert_eq!(s.body.len(), 2);
        assert_eq!(s.body[0].rgb, crate::builtin::COVERALL_RGB);
        assert_eq!(s.body[1].a.tool_weight, 0.5);
        // The torso's top sways ±0.2 m across the camera's line of sight to the ball and its
        // foot stands on it, so at the ball's height its axis is never 0.1 m off the line and
        // its 0.15 m radius always hides the ball.
        let r = crate::Renderer::new(s, 0).expect("renderer");
        let capsules = s.body_at(s.start_ns);
        let hand = capsules[1].b_m;
        assert!(
            (hand - Point3::new(0.0, -0.08, 1.18)).norm() < 1e-9,
            "{hand:?}"
        );
        let gt = r.ground_truth(s.start_ns);
        assert_eq!(gt.visible, vec![false], "the torso hides the ball");
        // Without the body, the ball is in plain view.
        let mut bare = s.clone();
        bare.body.clear();
        let gt = crate::Renderer::new(&bare, 0)
            .expect("renderer")
            .ground_truth(bare.start_ns);
        assert_eq!(gt.visible, vec![true]);
    }

    #[test]
    fn bad_body_fields_are_named() {
        let bad = |from: &str, to: &str, expect: &str| {
            assert!(BODY.contains(from), "{from}");
            check_err(&BODY.replacen(from, to, 1), expect);
        };
        bad("radius_m = 0.15", "radius_m = 0.0", "body[0].radius_m");
        bad(
            "follow = 0.5",
            "follow = 1.5",
            "body[1].a.follow: must be between 0 and 1",
        );
        bad(
            "rgb = [196, 150, 122]",
            "rgb = [28, 64, 205]",
            "body[1].rgb: [28, 64, 205] shades to",
        );
        bad(
            "sway_period_s = 2.0",
            "sway_period_s = 0.0",
            "body[0].b.sway_period_s",
        );
        bad("name = \"torso\"", "name = \" \"", "body[0].name");
        bad(
            "a = { at_m",
            "a = { at = [0, 0, 0], at_m",
            "unknown field `at`",
        );
    }

    #[test]
    fn shipped_example_files_build() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).expect("scenarios/") {
            let path = entry.expect("entry").path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let text = std::fs::read_to_string(&path).expect("read");
            let file =
                ScenarioFile::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let base = path.parent().expect("dir").to_owned();
            let built =
                file.build(|p| std::fs::read_to_string(base.join(p)).map_err(|e| e.to_string()));
            match built {
                Ok(set) => assert!(!set.is_empty()),
                // The motion data lives outside the repository; without it only the path fails.
                Err(e) => assert!(
                    e.to_string().contains("motion.path"),
                    "{}: {e}",
                    path.display()
                ),
            }
            seen += 1;
        }
        assert!(seen >= 5, "{seen} example files");
    }
}
