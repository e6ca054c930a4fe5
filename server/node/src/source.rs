//! Frame sources: where a node's RGB-D frames come from (the simulator for now; replay, pipe and
//! Kinect hardware grow here behind the same trait).

use std::time::Duration;

use boothcap_geometry::math::Isometry3;
use boothcap_sim::{Renderer, Scenario};
use boothcap_vision::{ColorImage, DepthImage, Intrinsics, MarkerSpec};
use thiserror::Error;

/// Why a source could not deliver.
#[derive(Debug, Error)]
pub enum SourceError {
    #[error("bad source spec {spec:?}: {why}")]
    Spec { spec: String, why: String },
    #[error("simulator: {0}")]
    Sim(#[from] boothcap_sim::SimError),
}

/// One registered RGB-D frame.
#[derive(Debug)]
pub struct Frame {
    /// Capture time in the node's clock, ns.
    pub t_capture_ns: i64,
    pub color: ColorImage,
    pub depth: DepthImage,
}

/// What a source says of its camera.
#[derive(Clone, Debug)]
pub struct SourceInfo {
    pub model: String,
    pub intrinsics: Intrinsics,
    pub depth_registered: bool,
    /// A known `booth_from_camera` (the simulator's ground truth).
    pub booth_from_camera: Option<Isometry3<f64>>,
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

/// One camera of a simulated scenario, in real time: frames at the camera's rate on its own
/// clock (system clock plus the camera's simulated offset).
pub struct SimSource {
    scenario: Scenario,
    renderer: Renderer,
    camera_index: usize,
    next_t_ns: i64,
}

impl SimSource {
    pub fn new(scenario: Scenario, camera_index: usize) -> Result<Self, SourceError> {
        let renderer = Renderer::new(&scenario, camera_index)?;
        let period = renderer.camera().frame_period_ns();
        let now = system_now_ns() + renderer.camera().clock_offset_ns;
        Ok(Self {
            scenario,
            renderer,
            camera_index,
            next_t_ns: (now / period + 1) * period,
        })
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
        SourceInfo {
            model: format!("sim-{}x{}", cam.intrinsics.width, cam.intrinsics.height),
            intrinsics: cam.intrinsics,
            depth_registered: true,
            booth_from_camera: Some(cam.booth_from_camera),
            markers: self
                .scenario
                .markers
                .iter()
                .map(|m| m.spec.clone())
                .collect(),
        }
    }

    fn now_ns(&self) -> i64 {
        system_now_ns() + self.renderer.camera().clock_offset_ns
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let period = self.renderer.camera().frame_period_ns();
        let now = self.now_ns();
        if now < self.next_t_ns {
            std::thread::sleep(Duration::from_nanos((self.next_t_ns - now) as u64));
        } else if now - self.next_t_ns > 2 * period {
            // Fell behind (a loaded machine): skip frames rather than build a queue.
            self.next_t_ns = (now / period) * period;
        }
        let t_capture_ns = self.next_t_ns;
        self.next_t_ns += period;
        let t_true_ns = self.renderer.camera().true_time_ns(t_capture_ns);
        let (color, depth) = self.renderer.render(t_true_ns);
        Ok(Some(Frame {
            t_capture_ns,
            color,
            depth,
        }))
    }
}

/// Parses `sim` or `sim:K` (camera K of the built-in booth with `cameras` cameras).
pub fn open(spec: &str, cameras: usize) -> Result<Box<dyn FrameSource>, SourceError> {
    let bad = |why: &str| SourceError::Spec {
        spec: spec.to_owned(),
        why: why.to_owned(),
    };
    let (kind, arg) = spec.split_once(':').unwrap_or((spec, ""));
    match kind {
        "sim" => {
            let index: usize = if arg.is_empty() {
                0
            } else {
                arg.parse()
                    .map_err(|_| bad("sim:K needs a camera index K, e.g. sim:1"))?
            };
            let cameras = cameras.max(index + 1);
            Ok(Box::new(SimSource::new(
                boothcap_sim::booth(cameras),
                index,
            )?))
        }
        "replay" | "kinect" | "pipe" => Err(bad("this source is not built yet; use sim or sim:K")),
        _ => Err(bad("expected sim, sim:K, replay:PATH, pipe:CMD or kinect")),
    }
}
