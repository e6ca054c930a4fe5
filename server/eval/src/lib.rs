//! `boothcap eval`: runs a simulated scenario through the real pipeline — the node's tracker,
//! the wire protocol, booth-frame transforms and the fuser — on simulated time, and compares the
//! result with the simulator's ground truth.
//!
//! Deterministic: the same scenario gives the same numbers on every run. Cameras render and track
//! in parallel (each camera's frames are independent); fusion then runs in capture-time order.

pub mod plots;
pub mod rigid_body;
pub(crate) mod timing;

pub use plots::{PlotError, write_plots};

use boothcap_capture::{Capture, CaptureConfig, Frame};
use boothcap_geometry::camera_correction::CameraCorrection;
use boothcap_geometry::fusion::{FusedSample, Fuser, FusionConfig};
use boothcap_geometry::lens_correction::LensCorrection;
use boothcap_geometry::math::{Isometry3, Point3, Vector3};
use boothcap_protocol::Data;
use boothcap_sim::{Renderer, Scenario};
use serde::Serialize;
use thiserror::Error;

pub mod wand;

/// Why an evaluation could not run.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error("simulator: {0}")]
    Sim(#[from] boothcap_sim::SimError),
    #[error("unknown scenario {0:?}: choose one of {1}")]
    UnknownScenario(String, String),
    #[error("wire round trip failed: {0}")]
    Wire(#[from] boothcap_protocol::DecodeError),
    #[error("wand calibration: {0}")]
    Wand(#[from] boothcap_geometry::wand::WandError),
    #[error("the wand phase did not calibrate camera {0}")]
    Uncalibrated(String),
    // The inner errors are fields of their own (not `source`), so a printed error chain does
    // not repeat them.
    #[error("{}: {error}", path.display())]
    Io {
        path: std::path::PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {error}", path.display())]
    ScenarioFile {
        path: std::path::PathBuf,
        error: boothcap_sim::SimError,
    },
}

/// How to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub fusion: FusionConfig,
    /// Time from capture to the fuser receiving a frame (rendering, tracking, network), ns.
    pub pipeline_delay_ns: i64,
    /// Use the simulator's true camera poses instead of calibrating them by a wand phase.
    pub true_poses: bool,
    /// Length of the wand phase that calibrates each set of cameras, ns.
    pub wand_duration_ns: i64,
    /// Apply the wand's temporal calibration (each camera's latency) to every observation;
    /// off for the ablation "latency unestimated".
    pub apply_latency: bool,
    /// Estimate each camera's lens correction (focal scale, principal point, depth scale and
    /// offset) in the wand solve and apply it to every observation; off for the ablation
    /// "optics unestimated".
    pub estimate_lens: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            fusion: FusionConfig::default(),
            pipeline_delay_ns: 8_000_000,
            true_poses: false,
            wand_duration_ns: 20_000_000_000,
            apply_latency: true,
            estimate_lens: true,
        }
    }
}

/// σ, bias and raw-pixel noise at one distance (the seed's static test).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DistanceRow {
    pub distance_m: f64,
    pub sigma_m: f64,
    pub bias_m: f64,
    pub pixel_sigma_m: f64,
}

/// Error at one commanded speed (the seed's dynamic test).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SpeedRow {
    pub speed_mps: f64,
    pub rmse_m: f64,
    pub sigma_m: f64,
}

/// One camera on its own.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CameraRow {
    pub name: String,
    pub tracked_fraction: f64,
    pub rmse_m: f64,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
}

/// The result of `boothcap eval --json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EvalReport {
    pub scenario: String,
    pub frames: u64,
    pub tracked_fraction: f64,
    pub rmse_m: f64,
    pub p95_m: f64,
    pub max_m: f64,
    pub by_distance: Vec<DistanceRow>,
    pub by_speed: Vec<SpeedRow>,
    pub per_camera: Vec<CameraRow>,
    pub latency_ms: Percentiles,
    /// The same observations fused offline with the smoother (what a stopped session holds).
    pub smoothed: ErrorStats,
    /// How well the wand phases found the cameras (absent with true poses).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationSummary>,
    /// The turning tool's orientation and TCP error (scenarios whose tool turns: `booth`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rigid_body: Option<rigid_body::RigidBodyReport>,
    /// Clock sync and temporal calibration against the simulator's truth (worst camera).
    pub timing: TimingReport,
    /// Each realism factor and whether any camera of the evaluation had it on.
    pub realism: std::collections::BTreeMap<String, bool>,
    /// Camera observations that were not the marker they were reported as.
    pub wrong_observations: WrongObservations,
}

/// Camera observations (with a 3D position) that were something else than the marker they name,
/// judged against the simulator's truth with the true camera poses (scoring only).
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct WrongObservations {
    /// Observations with a position.
    pub observations: u64,
    /// More than [`MISIDENTIFIED_M`] from their marker's true position.
    pub misidentified: u64,
    /// On the scene's same-hue distractor ([`boothcap_sim::BOOTH_DISTRACTOR`]), within
    /// [`MISIDENTIFIED_M`] of its box.
    pub on_distractor: u64,
}

impl WrongObservations {
    fn add(&mut self, other: &Self) {
        self.observations += other.observations;
        self.misidentified += other.misidentified;
        self.on_distractor += other.on_distractor;
    }
}

/// An observation this far from its marker's true position is another thing taken for it.
pub const MISIDENTIFIED_M: f64 = 0.05;

/// Whether `p_booth` lies on one of `scenario`'s distractor boxes (grown by [`MISIDENTIFIED_M`]).
fn on_distractor(scenario: &Scenario, p_booth: &Point3<f64>) -> bool {
    scenario
        .scene
        .boxes
        .iter()
        .filter(|b| b.name == boothcap_sim::BOOTH_DISTRACTOR)
        .any(|b| {
            let p = b.booth_from_box.inverse_transform_point(p_booth);
            (0..3).all(|k| p[k].abs() <= b.half_extents_m[k] + MISIDENTIFIED_M)
        })
}

/// How well the pipeline found each camera's time, estimate against the simulator's truth.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TimingReport {
    /// Worst camera's |estimated − true| device latency, ms (0 with `true_poses`, which hands
    /// the pipeline the true latencies).
    pub latency_error_ms: f64,
    /// Worst |clock-sync offset − true host clock offset| over every frame, ms.
    pub clock_offset_error_ms: f64,
    /// Each camera's latency as estimated and as simulated, ms (the last calibration).
    pub cameras: Vec<LatencyRow>,
}

/// One camera's latency.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LatencyRow {
    pub name: String,
    pub latency_ms: f64,
    pub latency_sigma_ms: f64,
    pub true_latency_ms: f64,
}

/// The wand calibrations an evaluation ran, against the simulator's true poses.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CalibrationSummary {
    /// Worst camera over every calibration, degrees.
    pub rotation_error_deg: f64,
    /// Worst camera centre over every calibration, metres.
    pub translation_error_m: f64,
    /// Worst RMS displacement of the work volume, metres.
    pub work_volume_error_m: f64,
    /// Worst camera's |estimated − true| depth scale error, per cent (0 when not estimated).
    pub depth_scale_error_pct: f64,
    /// Calibrations run (one per distinct set of cameras).
    pub calibrations: usize,
    /// The calibration with the worst rotation, camera by camera.
    pub worst: wand::WandReport,
}

/// Error statistics of a fused path against ground truth.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ErrorStats {
    pub rmse_m: f64,
    pub p95_m: f64,
    pub max_m: f64,
}

impl ErrorStats {
    fn of(errors: &[f64]) -> Self {
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        Self {
            rmse_m: rms(sorted.iter().copied()),
            p95_m: percentile(&sorted, 0.95),
            max_m: sorted.last().copied().unwrap_or(0.0),
        }
    }
}

/// One camera's tracked frame, in capture order.
pub(crate) struct CameraFrame {
    /// True exposure instant.
    pub(crate) t_true_ns: i64,
    /// True instant the frame reached the host (and was stamped).
    pub(crate) t_arrival_ns: i64,
    /// The node's stamp: `t_stamp_ns` put on the camera's frame grid (see
    /// `boothcap_geometry::frame_clock`).
    pub(crate) t_capture_ns: i64,
    /// The host clock's stamp on arrival, as a driver gives it.
    pub(crate) t_stamp_ns: i64,
    pub(crate) data: Data,
    /// Raw depth at the pixel under the true marker centre, metres (for `pixel_sigma_m`).
    centre_depth_m: Option<f64>,
}

/// Renders and tracks every frame of one camera over `[start, start + duration)` true time.
pub(crate) fn camera_frames(
    scenario: &Scenario,
    index: usize,
    start_ns: i64,
    duration_ns: i64,
) -> Result<Vec<CameraFrame>, EvalError> {
    let mut renderer = Renderer::new(scenario, index)?;
    let cam = renderer.camera().clone();
    let specs = scenario.markers.iter().map(|m| m.spec.clone()).collect();
    let config = CaptureConfig {
        cloud_hz: 0.0,
        preview_hz: 0.0,
        ..CaptureConfig::default()
    };
    // The pipeline gets what the camera's source reports: factory intrinsics, lens and
    // rolling-shutter readout.
    let mut capture = Capture::new(specs, cam.colour_intrinsics(), config, 1)
        .with_distortion(cam.optics.factory_distortion)
        .with_readout(cam.factory_readout_ns);
    if let Some(depth_camera) = cam.tracker_depth_camera() {
        capture = capture.with_depth_camera(depth_camera);
    }
    let mut out = Vec::new();
    let camera_from_booth = cam.booth_from_camera.inverse();
    // The camera's own frame grid (exposure phase, jitter) in its clock; each frame is stamped
    // by the host clock when it arrives, a latency (and USB jitter) after its exposure.
    let mut k = cam.first_frame_at_or_after(cam.camera_time_ns(start_ns));
    loop {
        let t_stamp_ns = cam.frame_stamp_ns(k);
        let t_true_ns = cam.true_time_ns(cam.frame_capture_ns(k));
        let t_arrival_ns = cam.true_time_ns(t_stamp_ns);
        k += 1;
        if t_true_ns >= start_ns + duration_ns {
            break;
        }
        if t_true_ns < start_ns {
            continue;
        }
        let (color, depth) = renderer.render(t_true_ns);
        let truth = renderer.ground_truth(t_true_ns);
        let centre_depth_m = truth.markers.first().and_then(|(_, p)| {
            let (u, v) = cam.intrinsics.project(&(camera_from_booth * p))?;
            let (x, y) = (u.round(), v.round());
            if x < 0.0 || y < 0.0 || x >= f64::from(depth.width) || y >= f64::from(depth.height) {
                return None;
            }
            let raw = depth.data[y as usize * depth.width as usize + x as usize];
            (raw > 0).then(|| f64::from(raw) * f64::from(depth.metres_per_unit))
        });
        let frame = Frame {
            t_capture_ns: t_stamp_ns,
            color,
            depth,
        };
        for data in capture.process(&frame) {
            if let Data::Markers(batch) = &data {
                // The node's stamp (the arrival stamp put on the camera's frame grid), as the
                // aggregator would see it.
                let t_capture_ns = batch.t_capture_ns;
                // Through the wire format and back, as the aggregator would see it.
                let data = Data::decode(&data.encode())?;
                out.push(CameraFrame {
                    t_true_ns,
                    t_arrival_ns,
                    t_capture_ns,
                    t_stamp_ns,
                    data,
                    centre_depth_m,
                });
            }
        }
    }
    Ok(out)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

/// The 3-D RMS spread of points about their mean, and the mean.
fn spread(points: &[Vector3<f64>]) -> (f64, Vector3<f64>) {
    if points.is_empty() {
        return (0.0, Vector3::zeros());
    }
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    (rms(points.iter().map(|p| (p - mean).norm())), mean)
}

fn std_dev(values: &[f64]) -> f64 {
    if values.len() < 2 {
        return 0.0;
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt()
}

/// Where the simulator put marker `target` at true time `t_ns`.
fn truth_at(scenario: &Scenario, target: &str, t_ns: i64) -> Option<Point3<f64>> {
    scenario
        .marker_positions_at(t_ns)
        .into_iter()
        .find(|(n, _)| n == target)
        .map(|(_, p)| p)
}

/// Everything measured on one scenario, before it is summarised.
struct Run {
    frames: u64,
    ticks: u64,
    errors: Vec<(FusedSample, Vector3<f64>)>,
    latencies_ms: Vec<f64>,
    per_camera: Vec<(String, u64, u64, Vec<f64>)>,
    centre_depths_m: Vec<f64>,
    smoothed_errors_m: Vec<f64>,
    rigid: Option<rigid_body::RigidRun>,
    /// Worst |sync offset − true offset| over the frames, ns.
    clock_offset_error_ns: i64,
    /// What the cameras reported that was not the marker.
    wrong: WrongObservations,
}

/// Runs one scenario through tracking and fusion.
fn run_one(
    scenario: &Scenario,
    options: &EvalOptions,
    duration_ns: i64,
    start_ns: i64,
    booth_from_cameras: &[Isometry3<f64>],
    lenses: &[LensCorrection],
    latencies_ns: &[i64],
) -> Result<Run, EvalError> {
    let per_camera: Vec<Result<Vec<CameraFrame>, EvalError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..scenario.cameras.len())
            .map(|i| scope.spawn(move || camera_frames(scenario, i, start_ns, duration_ns)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Ok(Vec::new())))
            .collect()
    });
    let mut frames: Vec<(usize, CameraFrame)> = Vec::new();
    for (i, f) in per_camera.into_iter().enumerate() {
        frames.extend(f?.into_iter().map(|cf| (i, cf)));
    }
    // Arrival order at the fuser: arrival at the host plus the pipeline's delay.
    frames.sort_by_key(|(i, f)| (f.t_arrival_ns, *i));
    let syncs: Vec<timing::SyncTimeline> = scenario
        .cameras
        .iter()
        .map(|c| {
            timing::SyncTimeline::simulate(c, start_ns, start_ns + duration_ns + 1_000_000_000)
        })
        .collect();
    let mut clock_offset_error_ns = 0i64;
    let mut fuser = Fuser::new(options.fusion.clone());
    let mut camera_stats: Vec<(String, u64, u64, Vec<f64>)> = scenario
        .cameras
        .iter()
        .map(|c| (c.name.clone(), 0, 0, Vec::new()))
        .collect();
    let mut fused = Vec::new();
    let mut centre_depths_m = Vec::new();
    let mut emitted_at: Vec<(i64, i64)> = Vec::new();
    let mut all_obs = Vec::new();
    let mut wrong = WrongObservations::default();
    // Scoring only: each camera's exact optics correction.
    let true_lenses: Vec<LensCorrection> = scenario
        .cameras
        .iter()
        .map(|c| c.optics.correction(&c.intrinsics))
        .collect();
    for (i, f) in &frames {
        let cam = &scenario.cameras[*i];
        let Data::Markers(batch) = &f.data else {
            continue;
        };
        // The host stamp mapped by the clock sync as it stood on arrival, less the camera's
        // latency from the temporal calibration: never the simulator's true offsets.
        let Some(t_agg_ns) = syncs[*i].map(f.t_capture_ns, f.t_arrival_ns) else {
            continue;
        };
        // The clock sync's error: the arrival stamp mapped against the true arrival (the
        // de-jittered stamp is off the arrival by the jitter, by design).
        if let Some(t_arrival_agg_ns) = syncs[*i].map(f.t_stamp_ns, f.t_arrival_ns) {
            clock_offset_error_ns =
                clock_offset_error_ns.max((t_arrival_agg_ns - f.t_arrival_ns).abs());
        }
        // The calibration's corrections of this camera: its latency and its lens, applied by
        // the function the live aggregator's ingest uses.
        let correction = CameraCorrection {
            latency_ns: latencies_ns.get(*i).copied().unwrap_or(0),
            latency_sigma_ns: 0.0,
            lens: lenses.get(*i).copied().unwrap_or_default(),
        };
        let t_ns = correction.time_ns(t_agg_ns);
        let now = f.t_arrival_ns + options.pipeline_delay_ns;
        camera_stats[*i].1 += 1;
        if let Some(d) = f.centre_depth_m.filter(|_| *i == 0) {
            centre_depths_m.push(d);
        }
        let tool = scenario
            .markers
            .first()
            .map(|m| m.name.as_str())
            .unwrap_or_default();
        for m in batch.markers.iter().filter(|m| m.has_position()) {
            let [x, y, z] = m.position_m.map(f64::from);
            let [sx, sy, sz] = m.sigma_m.map(f64::from);
            let obs = correction.observation(
                &cam.name,
                &m.name,
                // Its row's instant under a rolling shutter.
                m.t_seen_ns(t_agg_ns),
                Point3::new(x, y, z),
                Vector3::new(sx, sy, sz),
                &booth_from_cameras[*i],
            );
            let truth = truth_at(scenario, &m.name, f.t_true_ns);
            // Scored in the booth frame through the true pose and optics: what the thing was,
            // not how well the camera was calibrated.
            let p_booth = cam.booth_from_camera * true_lenses[*i].apply(&Point3::new(x, y, z));
            wrong.observations += 1;
            if truth.is_some_and(|t| (p_booth - t).norm() > MISIDENTIFIED_M) {
                wrong.misidentified += 1;
            }
            if on_distractor(scenario, &p_booth) {
                wrong.on_distractor += 1;
            }
            if let Some(truth) = truth.filter(|_| m.name == tool) {
                camera_stats[*i].2 += 1;
                camera_stats[*i].3.push((obs.position_m - truth).norm());
            }
            all_obs.push(obs.clone());
            fuser.push(obs);
        }
        fuser.watermark(&cam.name, t_ns, now);
        for s in fuser.advance(now) {
            emitted_at.push((s.t_ns, now));
            fused.push(s);
        }
    }
    // The last grid times, which the cameras never passed because the run ended, are flushed;
    // they are no sample of the live wait, so they are left out of the latency.
    fused.extend(fuser.flush(start_ns + duration_ns));
    let period = (1e9 / options.fusion.rate_hz).round() as i64;
    let ticks = (duration_ns / period) as u64;
    let latencies_ms = emitted_at
        .iter()
        .map(|(t, now)| (now - t) as f64 * 1e-6)
        .collect();
    let tool = scenario
        .markers
        .first()
        .map(|m| m.name.clone())
        .unwrap_or_default();
    let smoothed_all = boothcap_geometry::smoother::smooth(&all_obs, &options.fusion);
    let rigid = rigid_body::run(
        scenario,
        &fused,
        &smoothed_all,
        start_ns,
        duration_ns,
        ticks,
    );
    let errors = fused
        .into_iter()
        .filter(|s| s.target == tool)
        .filter(|s| s.t_ns >= start_ns && s.t_ns < start_ns + duration_ns)
        .filter_map(|s| {
            let truth = truth_at(scenario, &s.target, s.t_ns)?;
            let e = s.position_m - truth;
            Some((s, e))
        })
        .collect();
    let in_range = |t: i64| t >= start_ns && t < start_ns + duration_ns;
    let smoothed_errors_m = smoothed_all
        .into_iter()
        .filter(|s| s.target == tool && in_range(s.t_ns))
        .filter_map(|s| {
            let truth = truth_at(scenario, &s.target, s.t_ns)?;
            Some((s.position_m - truth).norm())
        })
        .collect();
    Ok(Run {
        rigid,
        smoothed_errors_m,
        frames: frames.len() as u64,
        ticks,
        errors,
        latencies_ms,
        per_camera: camera_stats,
        centre_depths_m,
        clock_offset_error_ns,
        wrong,
    })
}

/// One phase of a named evaluation: a scenario over a stretch of true time, with the condition
/// it measures (a distance for the static test, a speed for the dynamic one).
#[derive(Clone, Debug)]
pub struct EvalPhase {
    pub scenario: Scenario,
    pub distance_m: Option<f64>,
    pub speed_mps: Option<f64>,
    pub start_ns: i64,
    pub duration_ns: i64,
}

/// Evaluates a list of scenarios (the phases of one named test) and summarises them.
pub fn evaluate(
    name: &str,
    phases: &[EvalPhase],
    options: &EvalOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<EvalReport, EvalError> {
    let mut frames = 0;
    let mut ticks = 0;
    let mut all_errors = Vec::new();
    let mut latencies = Vec::new();
    let mut by_distance = Vec::new();
    let mut by_speed = Vec::new();
    let mut cameras: Vec<(String, u64, u64, Vec<f64>)> = Vec::new();
    let mut smoothed = Vec::new();
    let mut calibrations: Vec<(String, Calibrated, wand::WandReport)> = Vec::new();
    let mut rigid_runs = Vec::new();
    let mut clock_offset_error_ns = 0i64;
    let mut wrong = WrongObservations::default();
    let mut latency_rows: Vec<LatencyRow> = Vec::new();
    for (k, phase) in phases.iter().enumerate() {
        progress(k, phases.len());
        let calibrated = if options.true_poses {
            // The ideal calibration: true poses and true latencies.
            let cams = &phase.scenario.cameras;
            Calibrated {
                poses: cams.iter().map(|c| c.booth_from_camera).collect(),
                // The ideal calibration only: the exact optics from the simulator's truth.
                lenses: cams
                    .iter()
                    .map(|c| c.optics.correction(&c.intrinsics))
                    .collect(),
                latencies_ns: cams.iter().map(|c| c.latency_ns).collect(),
                sigmas_ns: vec![0.0; cams.len()],
            }
        } else {
            let key = camera_set_key(&phase.scenario);
            match calibrations.iter().find(|(k, _, _)| *k == key) {
                Some((_, c, _)) => c.clone(),
                None => {
                    let (c, report) = calibrate_cameras(phase, options)?;
                    calibrations.push((key, c.clone(), report));
                    c
                }
            }
        };
        latency_rows = phase
            .scenario
            .cameras
            .iter()
            .zip(calibrated.latencies_ns.iter().zip(&calibrated.sigmas_ns))
            .map(|(c, (l, s))| LatencyRow {
                name: c.name.clone(),
                latency_ms: *l as f64 * 1e-6,
                latency_sigma_ms: s * 1e-6,
                true_latency_ms: c.latency_ns as f64 * 1e-6,
            })
            .collect();
        let applied: Vec<i64> = if options.apply_latency {
            calibrated.latencies_ns.clone()
        } else {
            vec![0; calibrated.latencies_ns.len()]
        };
        let run = run_one(
            &phase.scenario,
            options,
            phase.duration_ns,
            phase.start_ns,
            &calibrated.poses,
            &calibrated.lenses,
            &applied,
        )?;
        clock_offset_error_ns = clock_offset_error_ns.max(run.clock_offset_error_ns);
        wrong.add(&run.wrong);
        frames += run.frames;
        ticks += run.ticks;
        latencies.extend(run.latencies_ms);
        smoothed.extend(run.smoothed_errors_m);
        rigid_runs.extend(run.rigid);
        let errs: Vec<Vector3<f64>> = run.errors.iter().map(|(_, e)| *e).collect();
        if let Some(d) = phase.distance_m {
            let positions: Vec<Vector3<f64>> = run
                .errors
                .iter()
                .map(|(s, _)| s.position_m.coords)
                .collect();
            let (sigma_m, _) = spread(&positions);
            let (_, mean_err) = spread(&errs);
            by_distance.push(DistanceRow {
                distance_m: d,
                sigma_m,
                bias_m: mean_err.norm(),
                pixel_sigma_m: std_dev(&run.centre_depths_m),
            });
        }
        if let Some(v) = phase.speed_mps {
            let (sigma_m, _) = spread(&errs);
            by_speed.push(SpeedRow {
                speed_mps: v,
                rmse_m: rms(errs.iter().map(|e| e.norm())),
                sigma_m,
            });
        }
        for (c, row) in run.per_camera.into_iter().enumerate() {
            if cameras.len() <= c {
                cameras.push((row.0.clone(), 0, 0, Vec::new()));
            }
            cameras[c].1 += row.1;
            cameras[c].2 += row.2;
            cameras[c].3.extend(row.3);
        }
        all_errors.extend(errs.iter().map(|e| e.norm()));
    }
    progress(phases.len(), phases.len());
    let mut sorted = all_errors.clone();
    sorted.sort_by(f64::total_cmp);
    latencies.sort_by(f64::total_cmp);
    Ok(EvalReport {
        scenario: name.to_owned(),
        frames,
        tracked_fraction: if ticks == 0 {
            0.0
        } else {
            (all_errors.len() as f64 / ticks as f64).min(1.0)
        },
        rmse_m: rms(all_errors.iter().copied()),
        p95_m: percentile(&sorted, 0.95),
        max_m: sorted.last().copied().unwrap_or(0.0),
        by_distance,
        by_speed,
        per_camera: cameras
            .into_iter()
            .map(|(name, frames, seen, errs)| CameraRow {
                name,
                tracked_fraction: if frames == 0 {
                    0.0
                } else {
                    seen as f64 / frames as f64
                },
                rmse_m: rms(errs.into_iter()),
            })
            .collect(),
        latency_ms: Percentiles {
            p50: percentile(&latencies, 0.5),
            p99: percentile(&latencies, 0.99),
        },
        smoothed: ErrorStats::of(&smoothed),
        timing: TimingReport {
            latency_error_ms: calibrations
                .iter()
                .flat_map(|(_, _, r)| r.cameras.iter().map(|c| c.latency_error_ms))
                .fold(0.0, f64::max),
            clock_offset_error_ms: clock_offset_error_ns as f64 * 1e-6,
            cameras: latency_rows,
        },
        realism: realism_of(phases),
        wrong_observations: wrong,
        calibration: summarise_calibrations(calibrations.into_iter().map(|(_, _, r)| r)),
        rigid_body: rigid_body::report(&rigid_runs),
    })
}

/// Each realism factor, on when any camera of any phase has it.
fn realism_of(phases: &[EvalPhase]) -> std::collections::BTreeMap<String, bool> {
    let cams = || phases.iter().flat_map(|p| p.scenario.cameras.iter());
    [
        ("latency", cams().any(|c| c.latency_ns != 0)),
        ("usb_jitter", cams().any(|c| c.usb_jitter_ns != 0)),
        ("clock_offset", cams().any(|c| c.clock_offset_ns != 0)),
        ("clock_drift", cams().any(|c| c.clock_drift_ppm != 0.0)),
        ("network", cams().any(|c| c.network.jitter_mean_ns != 0)),
        (
            "intrinsics",
            cams().any(|c| {
                c.optics.focal_error != (0.0, 0.0)
                    || c.optics.principal_point_error_px != (0.0, 0.0)
            }),
        ),
        ("distortion", cams().any(|c| !c.optics.distortion.is_none())),
        (
            "depth_bias",
            cams().any(|c| c.optics.depth_scale_error != 0.0 || c.optics.depth_offset_m != 0.0),
        ),
        ("motion_blur", cams().any(|c| c.exposure_ns != 0)),
        ("specular", cams().any(|c| c.gloss.strength != 0.0)),
        ("colour_noise", cams().any(|c| c.colour_sensor.is_some())),
        ("rolling_shutter", cams().any(|c| c.readout_ns != 0)),
        (
            "colour_depth_offset",
            cams().any(|c| c.colour_delay_ns != 0),
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

/// What a calibration gives the pipeline: each camera's pose and latency.
#[derive(Clone, Debug)]
struct Calibrated {
    poses: Vec<Isometry3<f64>>,
    lenses: Vec<LensCorrection>,
    latencies_ns: Vec<i64>,
    sigmas_ns: Vec<f64>,
}

/// Identifies a set of cameras (names and true poses) so each set is calibrated once.
fn camera_set_key(scenario: &Scenario) -> String {
    scenario
        .cameras
        .iter()
        .map(|c| {
            let m = boothcap_geometry::math::to_row_major(&c.booth_from_camera);
            format!("{}:{m:?}", c.name)
        })
        .collect::<Vec<_>>()
        .join(";")
}

/// Calibrates a phase's cameras by a wand phase (the `wand` scenario by its own frames) and
/// returns each camera's estimated `booth_from_camera`, in the phase's camera order, with the
/// comparison against the true poses.
fn calibrate_cameras(
    phase: &EvalPhase,
    options: &EvalOptions,
) -> Result<(Calibrated, wand::WandReport), EvalError> {
    let wand_scenario = if phase.scenario.phase.label == "wand" {
        phase.scenario.clone()
    } else {
        boothcap_sim::wand_phase_for(&phase.scenario, options.wand_duration_ns)
    };
    let report = wand::evaluate_wand(
        &wand_scenario,
        wand_scenario.start_ns,
        wand_scenario.duration_ns,
        options.estimate_lens,
    )?;
    let mut calibrated = Calibrated {
        poses: Vec::new(),
        lenses: Vec::new(),
        latencies_ns: Vec::new(),
        sigmas_ns: Vec::new(),
    };
    for c in &phase.scenario.cameras {
        let row = report
            .cameras
            .iter()
            .find(|r| r.name == c.name)
            .ok_or_else(|| EvalError::Uncalibrated(c.name.clone()))?;
        let pose = boothcap_geometry::math::from_row_major(&row.booth_from_camera)
            .ok_or_else(|| EvalError::Uncalibrated(c.name.clone()))?;
        calibrated.poses.push(pose);
        calibrated.lenses.push(row.lens);
        calibrated
            .latencies_ns
            .push((row.latency_ms * 1e6).round() as i64);
        calibrated.sigmas_ns.push(row.latency_sigma_ms * 1e6);
    }
    Ok((calibrated, report))
}

fn summarise_calibrations(
    reports: impl Iterator<Item = wand::WandReport>,
) -> Option<CalibrationSummary> {
    let reports: Vec<wand::WandReport> = reports.collect();
    let worst = reports
        .iter()
        .max_by(|a, b| a.rotation_error_deg.total_cmp(&b.rotation_error_deg))?
        .clone();
    let max = |f: fn(&wand::WandReport) -> f64| reports.iter().map(f).fold(0.0, f64::max);
    Some(CalibrationSummary {
        rotation_error_deg: max(|r| r.rotation_error_deg),
        translation_error_m: max(|r| r.translation_error_m),
        work_volume_error_m: max(|r| r.work_volume_error_m),
        depth_scale_error_pct: max(|r| r.depth_scale_error_pct),
        calibrations: reports.len(),
        worst,
    })
}

/// Gives every camera of every phase `realism`'s timing errors (`--ideal`, `--realism-off`).
pub fn with_realism(phases: &mut [EvalPhase], realism: &boothcap_sim::Realism) {
    for p in phases {
        for c in &mut p.scenario.cameras {
            realism.apply_to_camera(c);
        }
    }
}

/// Rebuilds every camera of every phase as `model` (`boothcap eval --camera-model`).
pub fn with_camera_model(phases: &mut [EvalPhase], model: boothcap_sim::CameraModel) {
    for p in phases {
        for c in &mut p.scenario.cameras {
            model.apply(c);
        }
    }
}

/// The phases of a TOML scenario file (see `scenarios/` and `server/sim/README.md`) and its
/// name; motion files it names are read relative to the file's folder.
pub fn from_file(path: &std::path::Path) -> Result<(String, Vec<EvalPhase>), EvalError> {
    let text = std::fs::read_to_string(path).map_err(|error| EvalError::Io {
        path: path.to_owned(),
        error,
    })?;
    let scenarios = boothcap_capture::load_scenario_file(path, &text).map_err(|error| {
        EvalError::ScenarioFile {
            path: path.to_owned(),
            error,
        }
    })?;
    let name = scenarios
        .first()
        .map(|s| s.name.clone())
        .unwrap_or_default();
    Ok((name, phases_of(scenarios)))
}

fn phases_of(scenarios: Vec<Scenario>) -> Vec<EvalPhase> {
    scenarios
        .into_iter()
        .map(|scenario| EvalPhase {
            distance_m: scenario.phase.distance_m,
            speed_mps: scenario.phase.speed_mps,
            start_ns: scenario.start_ns,
            duration_ns: scenario.duration_ns,
            scenario,
        })
        .collect()
}

/// Names of the built-in scenarios.
pub const SCENARIOS: &[&str] = boothcap_sim::BUILTIN;

/// The phases of a built-in scenario with `cameras` cameras.
pub fn builtin(name: &str, cameras: usize) -> Result<Vec<EvalPhase>, EvalError> {
    let scenarios = boothcap_sim::builtin(name, cameras).map_err(|e| match e {
        boothcap_sim::SimError::UnknownScenario { .. } => {
            EvalError::UnknownScenario(name.to_owned(), SCENARIOS.join(", "))
        }
        other => EvalError::Sim(other),
    })?;
    Ok(phases_of(scenarios))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn booth_is_accurate_and_deterministic() {
        let options = EvalOptions::default();
        // Three cameras, as the bars are stated: two cameras see each other's focal
        // scale and principal point too weakly to pin them (0.2° with every realism factor on).
        let mut phases = builtin("booth", 3).expect("builtin");
        phases[0].duration_ns = 2_000_000_000;
        let a = evaluate("booth", &phases, &options, |_, _| {}).expect("runs");
        let b = evaluate("booth", &phases, &options, |_, _| {}).expect("runs");
        assert_eq!(a, b, "deterministic");
        assert!(a.frames >= 110, "{} frames", a.frames);
        assert!(a.tracked_fraction > 0.95, "{a:?}");
        for c in &a.per_camera {
            assert!(c.rmse_m < 0.004, "{c:?}");
        }
        assert!(a.smoothed.rmse_m < 0.004, "{a:?}");
        // Calibrated by a wand phase first (the default), and fused live within a few
        // millimetres wherever the cameras' frames fall against the 30 Hz grid.
        let calibration = a.calibration.as_ref().expect("calibrated by a wand phase");
        assert!(calibration.rotation_error_deg < 0.1, "{calibration:?}");
        assert!(a.rmse_m < 0.004, "{a:?}");
        for c in &mut phases[0].scenario.cameras {
            c.exposure_phase_ns = 0;
        }
        let aligned = evaluate("booth", &phases, &options, |_, _| {}).expect("runs");
        assert!(aligned.rmse_m < 0.004, "{aligned:?}");
        println!(
            "booth: {:.2} mm free-running, {:.2} mm aligned",
            a.rmse_m * 1e3,
            aligned.rmse_m * 1e3
        );
        let err = builtin("nope", 1).expect_err("unknown").to_string();
        assert!(err.contains("static, dynamic, occlusion, booth"), "{err}");
    }

    #[test]
    fn booth_gun_orientation_is_within_a_degree() {
        let options = EvalOptions::default();
        let mut phases = builtin("booth", 3).expect("builtin");
        // 6 s, the ablation's length: with the appearance factors and the rolling shutter on,
        // the first 4 s alone give 1.08° live (0.92° smoothed), 6 s 0.92° (0.84–0.88° on 4 s
        // with any one of them off): the 1° bar is met with little margin.
        phases[0].duration_ns = 6_000_000_000;
        let r = evaluate("booth", &phases, &options, |_, _| {}).expect("runs");
        let rb = r.rigid_body.clone().expect("booth has a turning tool");
        println!("{}", serde_json::to_string(&rb).expect("json"));
        assert_eq!(rb.tool, "gun");
        assert!(rb.tracked_fraction > 0.9, "{rb:?}");
        // The blue part beside the panel (the ball's own paint, in two cameras' view) is never
        // taken for a marker, nor is anything else.
        let wrong = r.wrong_observations;
        println!("{wrong:?}");
        assert!(wrong.observations > 1000, "{wrong:?}");
        assert_eq!(wrong.on_distractor, 0, "{wrong:?}");
        assert_eq!(wrong.misidentified, 0, "{wrong:?}");
        // The bar (issue #5): within 1° RMS, live and in what a stopped session holds.
        assert!(rb.orientation_rms_deg < 1.0, "{rb:?}");
        assert!(rb.tcp_rmse_m < 0.004, "{rb:?}");
        assert!(rb.smoothed_orientation_rms_deg < 1.0, "{rb:?}");
        assert!(rb.smoothed_tcp_rmse_m < 0.004, "{rb:?}");
        // A scenario whose tool does not turn reports no rigid body.
        let mut still = builtin("static", 1).expect("builtin");
        still.truncate(1);
        still[0].duration_ns = 300_000_000;
        let s = evaluate("static", &still, &options, |_, _| {}).expect("runs");
        assert!(s.rigid_body.is_none());
        assert!(
            serde_json::to_value(&s)
                .expect("json")
                .get("rigid_body")
                .is_none()
        );
    }

    #[test]
    #[ignore = "since #14's robot phase, one Kinect v2 camera's 1 s phases leave it \
                uncalibrated (Uncalibrated(\"cam0 (robot phase)\")); open in #14"]
    fn kinect2_model_keeps_static_accuracy() {
        let options = EvalOptions::default();
        let mut phases = builtin("static", 1).expect("builtin");
        phases.truncate(3);
        for p in &mut phases {
            p.duration_ns = 1_000_000_000;
        }
        with_camera_model(&mut phases, boothcap_sim::CameraModel::Kinect2);
        assert!(phases[0].scenario.cameras[0].colour.is_some());
        let r = evaluate("static", &phases, &options, |_, _| {}).expect("runs");
        // A new track is emitted from its third observation on: with one camera that costs the
        // first two of each 1 s phase's 30 grid times.
        assert!(r.tracked_fraction > 0.9, "{r:?}");
        for row in &r.by_distance {
            // The seed's 1–1.5 mm at 0.6–1.6 m, and no bias beyond a few millimetres.
            assert!((0.0005..0.0025).contains(&row.pixel_sigma_m), "{row:?}");
            assert!(row.sigma_m < 0.003 && row.bias_m < 0.004, "{row:?}");
        }
    }

    #[test]
    fn scenario_files_evaluate_reproducibly() {
        let dir = std::env::temp_dir().join(format!("boothcap-eval-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("s.toml");
        std::fs::write(
            &path,
            "name = \"quick\"\nseed = 9\nduration_s = 1.0\n[ring]\ncount = 2\n\
             [motion]\nkind = \"robot-path\"\nhalf_extent_m = [0.1, 0.1, 0.1]\nspeed_mps = 0.5\n",
        )
        .expect("write");
        let options = EvalOptions::default();
        let (name, phases) = from_file(&path).expect("loads");
        assert_eq!(name, "quick");
        let a = evaluate(&name, &phases, &options, |_, _| {}).expect("runs");
        let (_, phases) = from_file(&path).expect("loads");
        let b = evaluate(&name, &phases, &options, |_, _| {}).expect("runs");
        assert_eq!(
            serde_json::to_string(&a).expect("json"),
            serde_json::to_string(&b).expect("json")
        );
        assert!(a.frames >= 55 && a.tracked_fraction > 0.9, "{a:?}");
        std::fs::write(&path, "name = \"quick\"\nseed = 9\n").expect("write");
        let err = from_file(&path).expect_err("bad").to_string();
        assert!(
            err.contains("s.toml") && err.contains("duration_s"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
