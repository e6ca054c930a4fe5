//! Frame sources: where a node's RGB-D frames come from: the simulator (`sim`, `sim:K`,
//! `sim:SCENARIO[:K]`), recorded frames (`replay:PATH`, in [`crate::replay`]) and another
//! program's output (`pipe:CMD`, in [`crate::pipe`]) and a Kinect v1 through libfreenect
//! (`kinect`, in `crate::kinect`, with the cargo feature `kinect`).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use boothcap_capture::load_scenario_file;
use boothcap_geometry::math::Isometry3;
use boothcap_sim::{CameraModel, Renderer, Scenario};
use boothcap_vision::{DepthCamera, Intrinsics, MarkerSpec};
use thiserror::Error;

/// The frames every source delivers, defined with the capture pipeline that consumes them.
pub use boothcap_capture::Frame;

/// Why a source could not deliver.
#[derive(Debug, Error)]
pub enum SourceError {
    #[error("bad source spec {spec:?}: {why}")]
    Spec { spec: String, why: String },
    #[error("simulator: {0}")]
    Sim(#[from] boothcap_sim::SimError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("replay {}: {why}", path.display())]
    Replay { path: PathBuf, why: String },
    #[error("pipe {command:?}: {why}")]
    Pipe { command: String, why: String },
    #[error("kinect {index}: {why}")]
    Kinect { index: usize, why: String },
}

/// What a source says of its camera.
#[derive(Clone, Debug)]
pub struct SourceInfo {
    pub model: String,
    /// The colour camera's intrinsics (and the depth camera's when registered).
    pub intrinsics: Intrinsics,
    /// The colour camera's lens distortion, as its calibration says (zero when unknown).
    pub distortion: boothcap_vision::Distortion,
    pub depth_registered: bool,
    /// The depth camera when depth is not registered to colour (Kinect v2); marker positions
    /// are then in its frame.
    pub depth_camera: Option<DepthCamera>,
    /// The colour camera's rolling-shutter readout, first row to last, as its maker states
    /// it, ns (0: a global shutter, or unknown).
    pub colour_readout_ns: i64,
    /// A known `booth_from_camera` (the simulator's ground truth).
    pub booth_from_camera: Option<Isometry3<f64>>,
    /// With it, the camera's true latency and lens correction (the simulator's ground truth),
    /// announced as the hello's `correction_hint`.
    pub correction_hint: Option<boothcap_geometry::camera_correction::CameraCorrection>,
    /// Markers the source suggests tracking (the simulator knows its balls' colours).
    pub markers: Vec<MarkerSpec>,
}

/// A blocking stream of frames; `next_frame` waits until the frame's capture time.
pub trait FrameSource: Send {
    fn info(&self) -> SourceInfo;
    /// The node's clock, ns: the source's clock for sources with their own (simulated) clock.
    fn now_ns(&self) -> i64;
    /// The next frame, or `None` at the end of a finite source.
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError>;
}

/// The system clock, ns since the Unix epoch.
pub fn system_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// One camera of a simulated scenario, in real time: frames on the camera's own grid (its rate,
/// exposure phase and jitter) on its own clock (system clock plus the camera's simulated offset).
pub struct SimSource {
    scenario: Scenario,
    renderer: Renderer,
    camera_index: usize,
    /// Grid index of the next frame.
    next_k: i64,
    /// Whether to announce the true pose in the hello (off: the camera starts uncalibrated).
    pose_hint: bool,
    /// A second rendering of the scene with the marker on another path, used while the flag is
    /// set: the demo's painter waves the wand while a wand calibration collects.
    wand_phase: Option<(Renderer, Arc<AtomicBool>)>,
}

impl SimSource {
    pub fn new(mut scenario: Scenario, camera_index: usize) -> Result<Self, SourceError> {
        // The simulated host clock drifts from now on (not from the scenario's 2023 epoch).
        let started_ns = system_now_ns();
        // Every realism factor `eval` simulates stays on (device latency, USB jitter, the
        // optics): the aggregator's calibration estimates and takes them out.
        for c in &mut scenario.cameras {
            c.drift_epoch_ns = started_ns;
        }
        let renderer = Renderer::new(&scenario, camera_index)?;
        let now = system_now_ns() + renderer.camera().clock_offset_ns;
        Ok(Self {
            next_k: renderer.camera().first_frame_at_or_after(now),
            scenario,
            renderer,
            camera_index,
            pose_hint: true,
            wand_phase: None,
        })
    }

    /// While `flag` is set, the marker follows `motion` instead of the scenario's path.
    pub fn with_wand_phase(
        mut self,
        motion: boothcap_sim::Motion,
        flag: Arc<AtomicBool>,
    ) -> Result<Self, SourceError> {
        // A calibration wand is one ball on a stick, waved with the painter out of the way: the
        // scenario's first ball alone, no tool that turns, no body (a turning gun and the hand
        // holding it hide parts of the ball and bias the poses by millimetres).
        let mut scenario = self.scenario.clone();
        scenario.motion = motion;
        scenario.markers.truncate(1);
        for m in &mut scenario.markers {
            m.offset_m = boothcap_geometry::math::Vector3::zeros();
            m.trigger_led = false;
        }
        scenario.tool = None;
        scenario.body = Vec::new();
        let renderer = Renderer::new(&scenario, self.camera_index)?;
        self.wand_phase = Some((renderer, flag));
        Ok(self)
    }

    /// Whether the hello announces the simulator's true pose (on by default).
    pub fn with_pose_hint(mut self, on: bool) -> Self {
        self.pose_hint = on;
        self
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn camera_index(&self) -> usize {
        self.camera_index
    }
}

impl FrameSource for SimSource {
    fn info(&self) -> SourceInfo {
        let cam = self.renderer.camera();
        let depth_camera = cam.tracker_depth_camera();
        SourceInfo {
            model: match depth_camera {
                Some(_) => "sim-kinect2".to_owned(),
                None => format!("sim-{}x{}", cam.intrinsics.width, cam.intrinsics.height),
            },
            intrinsics: cam.colour_intrinsics(),
            // What the factory calibration says; the true lens differs a little.
            distortion: cam.optics.factory_distortion,
            depth_registered: depth_camera.is_none(),
            depth_camera,
            booth_from_camera: self.pose_hint.then_some(cam.booth_from_camera),
            // The truth that goes with the true pose: the device latency (exposure to the
            // host's arrival stamp) and the correction of its optics (true intrinsics and depth
            // bias against the factory values the source reports).
            correction_hint: self.pose_hint.then(|| {
                boothcap_geometry::camera_correction::CameraCorrection {
                    latency_ns: cam.latency_ns,
                    latency_sigma_ns: 0.0,
                    lens: cam.optics.correction(&cam.intrinsics),
                }
            }),
            // The factory readout; the device's true one differs a little.
            colour_readout_ns: cam.factory_readout_ns,
            markers: self
                .scenario
                .markers
                .iter()
                .map(|m| m.spec.clone())
                .collect(),
        }
    }

    fn now_ns(&self) -> i64 {
        self.renderer.camera().camera_time_ns(system_now_ns())
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let cam = self.renderer.camera();
        let period = cam.frame_period_ns();
        let now = self.now_ns();
        // Like a real driver, the frame is stamped by the host clock when it arrives: its
        // exposure plus the device latency and USB jitter.
        let mut t_capture_ns = cam.frame_stamp_ns(self.next_k);
        if now < t_capture_ns {
            std::thread::sleep(Duration::from_nanos((t_capture_ns - now) as u64));
        } else if now - t_capture_ns > 2 * period {
            // Fell behind (a loaded machine): skip frames rather than build a queue.
            self.next_k = cam.first_frame_at_or_after(now - cam.latency_ns) - 1;
            t_capture_ns = cam.frame_stamp_ns(self.next_k);
        }
        let t_true_ns = cam.true_time_ns(cam.frame_capture_ns(self.next_k));
        self.next_k += 1;
        let (color, depth) = match &mut self.wand_phase {
            Some((wand, flag)) if flag.load(Ordering::Relaxed) => wand.render(t_true_ns),
            _ => self.renderer.render(t_true_ns),
        };
        Ok(Some(Frame {
            t_capture_ns,
            color,
            depth,
        }))
    }
}

/// Opens a source from its spec:
/// - `sim` or `sim:K`: camera K (default 0) of the demo booth with `cameras` cameras;
/// - `sim:SCENARIO` or `sim:SCENARIO:K`: camera K of a built-in scenario (`static`, `dynamic`,
///   `occlusion`, `booth`) with `cameras` cameras, its first phase (`SCENARIO@LABEL` picks
///   another, e.g. `sim:static@2.0 m:1`), played in real time;
/// - `sim-file:PATH` or `sim-file:PATH:K`: camera K of a TOML scenario file's first phase;
/// - `replay:PATH`: a TUM RGB-D folder or a PCL TIFF sequence, in real time, looping;
/// - `pipe:CMD`: frames in the raw format of [`crate::pipe`] on the standard output of `sh -c CMD`;
/// - `kinect`, `kinect:INDEX`, `kinect:INDEX:raw`: Kinect v1 number INDEX (default 0) through
///   libfreenect, depth registered to colour by libfreenect or (`raw`) the 11-bit stream mapped
///   here (only with the cargo feature `kinect`).
pub fn open(spec: &str, cameras: usize) -> Result<Box<dyn FrameSource>, SourceError> {
    open_with_model(spec, cameras, None)
}

/// [`open`] with the simulated cameras rebuilt as `camera_model` (`--camera-model`; `None`
/// keeps each scenario's own: registered 640×480 for the demo booth).
pub fn open_with_model(
    spec: &str,
    cameras: usize,
    camera_model: Option<CameraModel>,
) -> Result<Box<dyn FrameSource>, SourceError> {
    let bad = |why: &str| SourceError::Spec {
        spec: spec.to_owned(),
        why: why.to_owned(),
    };
    let (kind, arg) = spec.split_once(':').unwrap_or((spec, ""));
    match kind {
        "sim" => {
            let (scenario, index) = parse_sim_arg(arg).map_err(|why| bad(&why))?;
            let cameras = cameras.max(index + 1);
            let scenario = match scenario {
                None => boothcap_sim::booth(cameras),
                Some(("demo", None)) => boothcap_sim::demo_booth(cameras),
                Some((name, phase)) => {
                    let set = boothcap_sim::builtin(name, cameras)?;
                    let labels: Vec<String> = set.iter().map(|s| s.phase.label.clone()).collect();
                    match phase {
                        None => set.into_iter().next(),
                        Some(label) => set.into_iter().find(|s| s.phase.label == label),
                    }
                    .ok_or_else(|| {
                        bad(&format!(
                            "no phase {phase:?}; phases: {}",
                            labels.join(", ")
                        ))
                    })?
                }
            };
            let mut scenario = scenario;
            if let Some(model) = camera_model {
                model.apply_all(std::slice::from_mut(&mut scenario));
            }
            Ok(Box::new(SimSource::new(scenario, index)?))
        }
        "sim-file" => {
            // PATH or PATH:K; a trailing `:K` is a camera index only when it parses as one.
            let (path, index) = match arg.rsplit_once(':') {
                Some((p, k)) if k.parse::<usize>().is_ok() => (p, k.parse().unwrap_or(0)),
                _ => (arg, 0),
            };
            if path.is_empty() {
                return Err(bad("sim-file:PATH[:K] needs a scenario file"));
            }
            let path = std::path::Path::new(path);
            let text = std::fs::read_to_string(path).map_err(|source| SourceError::Io {
                path: path.to_owned(),
                source,
            })?;
            let mut scenario = load_scenario_file(path, &text)?
                .into_iter()
                .next()
                .ok_or_else(|| bad("the scenario file has no phases"))?;
            if let Some(model) = camera_model {
                model.apply_all(std::slice::from_mut(&mut scenario));
            }
            if index >= scenario.cameras.len() {
                return Err(bad(&format!(
                    "camera {index} out of range: the file has {} cameras",
                    scenario.cameras.len()
                )));
            }
            Ok(Box::new(SimSource::new(scenario, index)?))
        }
        "replay" => {
            if arg.is_empty() {
                return Err(bad("replay:PATH needs a folder"));
            }
            Ok(Box::new(crate::replay::ReplaySource::open(
                std::path::Path::new(arg),
            )?))
        }
        "pipe" => {
            if arg.trim().is_empty() {
                return Err(bad("pipe:CMD needs a command"));
            }
            Ok(Box::new(crate::pipe::PipeSource::spawn(arg)?))
        }
        #[cfg(feature = "kinect")]
        "kinect" => {
            let (index, mode) = crate::kinect::parse_arg(arg).map_err(|why| bad(&why))?;
            Ok(Box::new(crate::kinect::KinectSource::open(index, mode)?))
        }
        #[cfg(not(feature = "kinect"))]
        "kinect" => Err(bad(
            "this boothcap was built without Kinect support: build it with `cargo build --release \
             --features kinect` (needs libfreenect-dev), or feed the camera through pipe:CMD",
        )),
        _ => Err(bad(
            "expected sim, sim:K, sim:SCENARIO[:K], sim-file:PATH[:K], replay:PATH, pipe:CMD or kinect",
        )),
    }
}

/// A built-in scenario name with an optional phase label.
type ScenarioChoice<'a> = Option<(&'a str, Option<&'a str>)>;

/// Splits what follows `sim:`: ``, `K`, `SCENARIO`, `SCENARIO:K`, with `SCENARIO` possibly
/// `NAME@PHASE`.
fn parse_sim_arg(arg: &str) -> Result<(ScenarioChoice<'_>, usize), String> {
    const USAGE: &str = "expected sim, sim:K, sim:SCENARIO or sim:SCENARIO:K (K a camera index; \
                         SCENARIO a built-in or `demo`, the demo's turning gun)";
    if arg.is_empty() {
        return Ok((None, 0));
    }
    if let Ok(index) = arg.parse::<usize>() {
        return Ok((None, index));
    }
    let (scenario, index) = match arg.rsplit_once(':') {
        Some((scenario, k)) => (
            scenario,
            k.parse::<usize>()
                .map_err(|_| format!("{USAGE}; bad K {k:?}"))?,
        ),
        None => (arg, 0),
    };
    let (name, phase) = match scenario.split_once('@') {
        Some((name, phase)) => (name, Some(phase)),
        None => (scenario, None),
    };
    if name.is_empty() {
        return Err(USAGE.to_owned());
    }
    Ok((Some((name, phase)), index))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_specs() {
        assert_eq!(parse_sim_arg(""), Ok((None, 0)));
        assert_eq!(parse_sim_arg("2"), Ok((None, 2)));
        assert_eq!(parse_sim_arg("booth"), Ok((Some(("booth", None)), 0)));
        assert_eq!(parse_sim_arg("static:1"), Ok((Some(("static", None)), 1)));
        assert_eq!(
            parse_sim_arg("static@2.0 m:1"),
            Ok((Some(("static", Some("2.0 m"))), 1))
        );
        assert!(parse_sim_arg("static:x").is_err());
        assert!(parse_sim_arg(":1").is_err());
    }

    #[test]
    fn open_sim_scenarios_and_bad_specs() {
        let s = open("sim:occlusion:2", 3).expect("occlusion");
        assert_eq!(s.info().intrinsics, Intrinsics::kinect_v1());
        let s = open("sim:static@4.0 m:1", 1).expect("static phase");
        let info = s.info();
        assert_eq!(info.intrinsics, Intrinsics::kinect_v2_depth());
        let eye = info.booth_from_camera.expect("pose").translation.vector;
        assert!(((eye - nalgebra_centre()).norm() - 4.0).abs() < 1e-9);
        assert!(open("sim", 3).is_ok());
        assert!(open("sim:1", 3).is_ok());
        let err = open("sim:nope:0", 3).err().expect("unknown");
        assert!(
            err.to_string()
                .contains("static, dynamic, occlusion, booth"),
            "{err}"
        );
        let err = open("sim:static@9 m", 3).err().expect("no such phase");
        assert!(err.to_string().contains("0.6 m, 1.0 m"), "{err}");
        assert!(open("replay:", 3).is_err());
        assert!(open("replay:/nonexistent", 3).is_err());
        assert!(open("pipe:", 3).is_err());
    }

    fn nalgebra_centre() -> boothcap_geometry::math::Vector3<f64> {
        boothcap_geometry::math::Vector3::from(Scenario::WORK_CENTRE_M)
    }

    #[test]
    fn sim_source_delivers_a_builtin_frame() {
        let mut s = open("sim:booth:1", 3).expect("booth");
        let frame = s.next_frame().expect("frame").expect("frame");
        assert_eq!((frame.depth.width, frame.depth.height), (640, 480));
        // The gun's blue, magenta and yellow balls and its trigger LED.
        assert_eq!(s.info().markers.len(), 4);
        let demo = open("sim:demo:0", 2).expect("demo");
        let names: Vec<String> = demo.info().markers.iter().map(|m| m.name.clone()).collect();
        assert_eq!(names, ["blue", "trigger", "magenta", "yellow"]);
    }

    #[cfg(not(feature = "kinect"))]
    #[test]
    fn kinect_without_the_feature_says_how_to_get_it() {
        let e = open("kinect:0", 1).err().expect("no kinect in this build");
        let text = e.to_string();
        assert!(text.contains("--features kinect"), "{text}");
        assert!(text.contains("libfreenect-dev"), "{text}");
    }

    #[test]
    fn kinect2_sim_source_states_its_depth_camera() {
        let mut s = open_with_model("sim:booth:0", 1, Some(CameraModel::Kinect2)).expect("kinect2");
        let info = s.info();
        assert!(!info.depth_registered);
        assert_eq!(info.model, "sim-kinect2");
        assert_eq!(info.intrinsics, Intrinsics::kinect_v2_color());
        let dc = info.depth_camera.expect("depth camera");
        assert_eq!(dc.intrinsics, Intrinsics::kinect_v2_depth());
        assert!((dc.color_from_depth.translation.vector.x + 0.052).abs() < 1e-12);
        let frame = s.next_frame().expect("frame").expect("frame");
        assert_eq!((frame.color.width, frame.color.height), (1920, 1080));
        assert_eq!((frame.depth.width, frame.depth.height), (512, 424));
        // The default stays the registered 640×480 camera.
        let info = open("sim:booth:0", 1).expect("booth").info();
        assert!(info.depth_registered && info.depth_camera.is_none());
        assert_eq!(info.intrinsics, Intrinsics::kinect_v1());
    }

    #[test]
    fn sim_file_sources() {
        let dir = std::env::temp_dir().join(format!("boothcap-simfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("two.toml");
        std::fs::write(
            &path,
            "name = \"two\"\nseed = 1\nduration_s = 5.0\ncamera_model = \"kinect2-registered\"\n\
             [ring]\ncount = 2\n[motion]\nkind = \"orbit\"\n",
        )
        .expect("write");
        let s = open(&format!("sim-file:{}:1", path.display()), 3).expect("camera 1");
        assert_eq!(s.info().intrinsics, Intrinsics::kinect_v2_depth());
        assert!(open(&format!("sim-file:{}", path.display()), 3).is_ok());
        let err = open(&format!("sim-file:{}:2", path.display()), 3)
            .err()
            .expect("no camera 2")
            .to_string();
        assert!(err.contains("the file has 2 cameras"), "{err}");
        let err = open("sim-file:/nonexistent/x.toml", 3)
            .err()
            .expect("missing")
            .to_string();
        assert!(err.contains("/nonexistent/x.toml"), "{err}");
        std::fs::write(&path, "name = 1").expect("write");
        let err = open(&format!("sim-file:{}", path.display()), 3)
            .err()
            .expect("bad file")
            .to_string();
        assert!(err.contains("scenario file"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
