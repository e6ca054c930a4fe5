//! Calibrations: stored records with history, the active calibration (the poses ingest and
//! fusion use, owned here), marker-wand runs ([`wand`]), robot reference points and the robot
//! frame ([`robot`]), the floor fit and ICP refinement ([`cloud`]), moved-camera flags.
//!
//! The service the REST routes (`crate::http::calibrations`), start-up ([`restore`]) and the
//! fusion task use alike; its operations return [`CalibrationError`], never an HTTP type.

pub mod cloud;
pub mod robot;
pub mod wand;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use boothcap_geometry::camera_correction::CameraCorrection;
use boothcap_geometry::fusion::{FusedSample, Observation};
use boothcap_geometry::math::{Isometry3, Point3, RowMajor4, from_row_major, to_row_major};
use boothcap_geometry::wand::WandCalibration;
use boothcap_protocol::MarkerSample;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use tokio::sync::mpsc;

use crate::moved::{MovedDetector, MovedOptions};
use crate::storage::{CalibrationRow, StorageError, rfc3339};
use crate::{AggregatorError, AppState, now_ns};

use robot::RobotPoint;
use wand::{WandInput, WandRun};

/// How far behind a fused sample's time the cameras are compared, ns.
const MOVED_LAG_NS: i64 = 100_000_000;

/// Why a calibration operation failed; `crate::error` maps each to its status.
#[derive(Debug, Error)]
pub enum CalibrationError {
    /// No record with this id (404).
    #[error("no calibration {0}")]
    NotFound(i64),
    /// A session records, so the poses must stay (409).
    #[error("session {0} is recording; stop it before applying a calibration")]
    Recording(i64),
    /// The operation does not fit the current state, e.g. a wand run is collecting (409).
    #[error("{0}")]
    Conflict(String),
    /// The request names something that does not exist or is malformed (400).
    #[error("{0}")]
    Invalid(String),
    /// The data cannot be solved as asked (422).
    #[error("{0}")]
    Unsolvable(String),
    /// A robot-frame fit over the RMS limit, with the residuals to show (422).
    #[error("{message}")]
    RobotFitRefused {
        message: String,
        rms_m: f64,
        residuals_m: Vec<f64>,
    },
    /// A solver task failed (500).
    #[error("{0}")]
    Internal(String),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// Per-camera figures of a calibration.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct CameraStat {
    pub name: String,
    pub rms_residual_m: Option<f64>,
    pub observations: usize,
    pub coverage: f64,
}

/// A calibration record as the API shows it.
#[derive(Clone, Debug, Serialize, PartialEq, utoipa::ToSchema)]
pub struct Record {
    pub id: i64,
    pub created_at: String,
    pub kind: String,
    pub active: bool,
    pub reference: Option<String>,
    /// Per camera, what the solve saw (observations, residuals).
    pub cameras: Vec<CameraStat>,
    /// `booth_from_camera` per camera, row-major 4×4.
    #[schema(value_type = BTreeMap<String, Vec<Vec<f64>>>)]
    pub poses: BTreeMap<String, RowMajor4>,
    /// `robot_from_booth`, row-major 4×4.
    #[schema(value_type = Option<Vec<Vec<f64>>>)]
    pub robot_from_booth: Option<RowMajor4>,
    pub robot_rms_m: Option<f64>,
    /// Per camera, what is taken out of its measurements before its pose: latency against the
    /// reference camera (ns, with σ) and lens correction. A camera missing here (every camera of
    /// a record from before temporal calibration) has none.
    #[schema(value_type = Object)]
    pub corrections: BTreeMap<String, CameraCorrection>,
}

/// What the `calibrations.body` column holds (`cameras` is the poses, as the schema says).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Body {
    cameras: BTreeMap<String, RowMajor4>,
    #[serde(default)]
    reference: Option<String>,
    #[serde(default)]
    camera_stats: Vec<CameraStat>,
    #[serde(default)]
    robot_from_booth: Option<RowMajor4>,
    #[serde(default)]
    robot_rms_m: Option<f64>,
    /// Absent in records from before temporal calibration: no latency, identity lens.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    corrections: BTreeMap<String, CameraCorrection>,
}

impl Record {
    /// The record a stored row holds.
    pub fn from_row(row: &CalibrationRow) -> Self {
        let body: Body = serde_json::from_str(&row.body).unwrap_or_default();
        Self {
            id: row.id,
            created_at: rfc3339(row.created_at_ns),
            kind: row.kind.clone(),
            active: row.active,
            reference: body.reference,
            cameras: body.camera_stats,
            poses: body.cameras,
            robot_from_booth: body.robot_from_booth,
            robot_rms_m: body.robot_rms_m,
            corrections: body.corrections,
        }
    }

    fn poses(&self) -> BTreeMap<String, Isometry3<f64>> {
        self.poses
            .iter()
            .filter_map(|(n, m)| Some((n.clone(), from_row_major(m)?)))
            .collect()
    }
}

/// A calibration to store: what a run, a file or a solve produced.
#[derive(Clone, Debug)]
pub struct NewRecord {
    pub kind: &'static str,
    pub reference: Option<String>,
    pub cameras: Vec<CameraStat>,
    pub poses: BTreeMap<String, Isometry3<f64>>,
    pub robot_from_booth: Option<Isometry3<f64>>,
    pub robot_rms_m: Option<f64>,
    /// Per camera latency and lens correction (cameras without any are left out).
    pub corrections: BTreeMap<String, CameraCorrection>,
}

impl NewRecord {
    /// The record of a solved wand run against `reference`: `poses` and `corrections` (those to
    /// keep for cameras the run did not see) with each solved camera put in the booth frame
    /// through `booth_from_reference`, its latency the run's time offset plus
    /// `reference_latency_ns` (the reference's own, when an earlier calibration knew it), its lens
    /// correction the run's, and the run's statistics per camera.
    pub fn from_wand(
        cal: &WandCalibration,
        reference: &str,
        booth_from_reference: &Isometry3<f64>,
        reference_latency_ns: i64,
        mut poses: BTreeMap<String, Isometry3<f64>>,
        mut corrections: BTreeMap<String, CameraCorrection>,
    ) -> Self {
        for c in &cal.cameras {
            poses.insert(
                c.name.clone(),
                booth_from_reference * c.reference_from_camera,
            );
            let mut correction = CameraCorrection::from_wand(c);
            correction.latency_ns = correction.latency_ns.saturating_add(reference_latency_ns);
            corrections.insert(c.name.clone(), correction);
        }
        Self {
            kind: "wand",
            reference: Some(reference.to_owned()),
            cameras: cal
                .cameras
                .iter()
                .map(|c| CameraStat {
                    name: c.name.clone(),
                    rms_residual_m: Some(c.rms_residual_m),
                    observations: c.observations,
                    coverage: c.coverage,
                })
                .collect(),
            poses,
            robot_from_booth: None,
            robot_rms_m: None,
            corrections,
        }
    }

    fn body(&self) -> String {
        serde_json::to_string(&Body {
            cameras: self
                .poses
                .iter()
                .map(|(n, p)| (n.clone(), to_row_major(p)))
                .collect(),
            reference: self.reference.clone(),
            camera_stats: self.cameras.clone(),
            robot_from_booth: self.robot_from_booth.as_ref().map(to_row_major),
            robot_rms_m: self.robot_rms_m,
            corrections: self.corrections.clone(),
        })
        .unwrap_or_default()
    }
}

/// The active calibration's identity and robot frame (its poses are in `Inner::calibration`).
#[derive(Clone, Debug, Default)]
struct Active {
    id: Option<i64>,
    robot_from_booth: Option<Isometry3<f64>>,
}

/// Calibration state of a running aggregator.
#[derive(Debug)]
pub struct Calibrations {
    /// `booth_from_camera` per node: the active calibration's poses.
    poses: RwLock<BTreeMap<String, Isometry3<f64>>>,
    /// The active calibration's latency and lens correction per node (none for a node missing).
    corrections: RwLock<BTreeMap<String, CameraCorrection>>,
    active: RwLock<Active>,
    collecting: AtomicBool,
    run: Arc<Mutex<WandRun>>,
    wand_tx: mpsc::Sender<WandInput>,
    /// Set while a run collects, for a simulator that waves the wand only then (the demo).
    wand_signal: Option<Arc<AtomicBool>>,
    robot_points: Mutex<Vec<RobotPoint>>,
    /// The latest fused (not predicted) position of each target: (t_ns, booth position).
    latest_fused: Mutex<BTreeMap<String, (i64, Point3<f64>)>>,
    moved: Mutex<MovedDetector>,
    /// The latest cloud of each camera, for the floor fit and ICP refinement.
    pub clouds: cloud::LatestClouds,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Calibrations {
    /// Creates the state and spawns the wand collector (it ends with the last sender).
    pub fn start(wand_signal: Option<Arc<AtomicBool>>) -> Self {
        let (wand_tx, rx) = mpsc::channel(wand::WAND_QUEUE);
        let run = Arc::new(Mutex::new(WandRun::idle()));
        tokio::spawn(wand::collect(run.clone(), rx));
        Self {
            poses: RwLock::new(BTreeMap::new()),
            corrections: RwLock::new(BTreeMap::new()),
            active: RwLock::new(Active::default()),
            collecting: AtomicBool::new(false),
            run,
            wand_tx,
            wand_signal,
            robot_points: Mutex::new(Vec::new()),
            latest_fused: Mutex::new(BTreeMap::new()),
            moved: Mutex::new(MovedDetector::new(MovedOptions::default())),
            clouds: cloud::LatestClouds::default(),
        }
    }

    /// The poses in use, `booth_from_camera` per node.
    pub fn poses(&self) -> BTreeMap<String, Isometry3<f64>> {
        self.poses.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// The pose in use for `node`, when the calibration has one.
    pub fn pose(&self, node: &str) -> Option<Isometry3<f64>> {
        self.poses
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(node)
            .copied()
    }

    /// Installs `booth_from_camera` poses.
    pub fn set_poses(&self, poses: BTreeMap<String, Isometry3<f64>>) {
        *self.poses.write().unwrap_or_else(|e| e.into_inner()) = poses;
    }

    /// The corrections in use, per node.
    pub fn corrections(&self) -> BTreeMap<String, CameraCorrection> {
        self.corrections
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// What ingest takes out of `node`'s measurements before its pose: the active calibration's
    /// latency and lens correction for it (none when it has no entry).
    pub fn correction(&self, node: &str) -> CameraCorrection {
        self.corrections
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(node)
            .copied()
            .unwrap_or_default()
    }

    /// Installs per-node corrections (with the poses they belong to).
    pub fn set_corrections(&self, corrections: BTreeMap<String, CameraCorrection>) {
        *self.corrections.write().unwrap_or_else(|e| e.into_inner()) = corrections;
    }

    /// The active calibration's id.
    pub fn active_id(&self) -> Option<i64> {
        self.active.read().unwrap_or_else(|e| e.into_inner()).id
    }

    /// The active robot frame, when one is calibrated.
    pub fn robot_from_booth(&self) -> Option<Isometry3<f64>> {
        self.active
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .robot_from_booth
    }

    /// Offers a node's marker batch (camera frame, aggregator time) to a collecting wand run.
    /// Never waits: when the collector is behind, the batch is dropped (and counted).
    pub fn offer(&self, node: &Arc<str>, t_ns: i64, markers: &[MarkerSample]) {
        if !self.collecting.load(Ordering::Relaxed) {
            return;
        }
        // Each marker at the instant it was seen (its row's, under a rolling shutter).
        let markers: Vec<(String, [f32; 3], [f32; 3], i64)> = markers
            .iter()
            .filter(|m| m.has_position())
            .map(|m| (m.name.clone(), m.position_m, m.sigma_m, m.t_seen_ns(t_ns)))
            .collect();
        if markers.is_empty() {
            return;
        }
        let input = WandInput {
            node: node.clone(),
            t_ns,
            markers,
        };
        if self.wand_tx.try_send(input).is_err() {
            lock(&self.run).dropped += 1;
        }
    }

    /// Notes a frame's booth-frame observations for moved-camera detection.
    pub fn observe(&self, observations: &[Observation]) {
        let mut moved = lock(&self.moved);
        for o in observations {
            moved.observation(&o.camera, &o.target, o.t_ns, o.position_m);
        }
    }

    /// Notes fused samples: the latest position per target (for robot points) and a moved-camera
    /// evaluation at each sample's time.
    pub fn fused(&self, samples: &[FusedSample]) {
        if samples.is_empty() {
            return;
        }
        {
            let mut latest = lock(&self.latest_fused);
            for s in samples.iter().filter(|s| !s.predicted) {
                latest.insert(s.target.clone(), (s.t_ns, s.position_m));
            }
        }
        // Evaluated a little behind the fused time: a grid time goes out before every camera's
        // next frame after it is in (the fuser leads each camera's watermark), and comparing
        // needs each camera's frames on both sides of the time.
        let mut moved = lock(&self.moved);
        for s in samples.iter().filter(|s| !s.predicted) {
            moved.evaluate(&s.target, s.t_ns - MOVED_LAG_NS);
        }
    }

    /// Whether a camera is flagged as moved, and its residual against the other cameras.
    pub fn moved(&self, camera: &str) -> (bool, Option<f64>) {
        let m = lock(&self.moved);
        (m.moved(camera), m.residual_m(camera))
    }

    fn set_collecting(&self, on: bool) {
        self.collecting.store(on, Ordering::Relaxed);
        if let Some(signal) = &self.wand_signal {
            signal.store(on, Ordering::Relaxed);
        }
    }
}

/// Every record, newest first.
pub async fn list(state: &AppState) -> Result<Vec<Record>, CalibrationError> {
    let rows = state.storage.calibrations().await?;
    Ok(rows.iter().map(Record::from_row).collect())
}

/// Stores a record (not active) and returns it.
pub async fn store(state: &AppState, new: &NewRecord) -> Result<Record, CalibrationError> {
    let id = state
        .storage
        .insert_calibration(now_ns(), new.kind, &new.body())
        .await?;
    record(state, id).await
}

/// Record `id`.
pub async fn record(state: &AppState, id: i64) -> Result<Record, CalibrationError> {
    state
        .storage
        .calibration(id)
        .await?
        .map(|r| Record::from_row(&r))
        .ok_or(CalibrationError::NotFound(id))
}

/// Makes record `id` active: its poses are used by ingest and fusion from the next frame on.
/// Refused while a session records (its frames must keep the poses it started with).
pub async fn apply(state: &AppState, id: i64) -> Result<Record, CalibrationError> {
    let _guard = state.sessions.lock().await;
    refuse_while_recording(state)?;
    let rec = record(state, id).await?;
    if !state.storage.activate_calibration(id).await? {
        return Err(CalibrationError::NotFound(id));
    }
    install(state, &rec);
    tracing::info!(
        "calibration {id} ({}) applied: {} camera(s){}",
        rec.kind,
        rec.poses.len(),
        if rec.robot_from_booth.is_some() {
            ", robot frame"
        } else {
            ""
        }
    );
    record(state, id).await
}

/// A calibration is not applied while a session records (its frames keep the poses it
/// started with).
pub fn refuse_while_recording(state: &AppState) -> Result<(), CalibrationError> {
    match state.sessions.recording() {
        Some(rec) => Err(CalibrationError::Recording(rec.session_id)),
        None => Ok(()),
    }
}

/// The active record, if any.
pub async fn active_record(state: &AppState) -> Result<Option<Record>, CalibrationError> {
    match state.calibrations.active_id() {
        Some(id) => Ok(Some(record(state, id).await?)),
        None => Ok(None),
    }
}

/// Puts a record's poses, corrections and robot frame in use and clears the moved flags.
fn install(state: &AppState, rec: &Record) {
    state.calibrations.set_poses(rec.poses());
    state.calibrations.set_corrections(rec.corrections.clone());
    *state
        .calibrations
        .active
        .write()
        .unwrap_or_else(|e| e.into_inner()) = Active {
        id: Some(rec.id),
        robot_from_booth: rec.robot_from_booth.as_ref().and_then(from_row_major),
    };
    lock(&state.calibrations.moved).reset();
}

/// At start-up: the `--calibration` file becomes a `file` record (unless it is the active one
/// already); otherwise the active record is used again; with `initial` (the demo's start-up
/// wand phase) when no active record covers its cameras, that is stored and applied.
/// `uncalibrated` starts with no poses at all (the history is kept, nothing active).
pub async fn restore(
    state: &AppState,
    file: Option<CalibrationFile>,
    initial: Option<NewRecord>,
    uncalibrated: bool,
) -> Result<(), AggregatorError> {
    let err = AggregatorError::Startup;
    if uncalibrated {
        state.storage.deactivate_calibrations().await?;
        tracing::info!("starting uncalibrated: no camera poses until a calibration is applied");
        return Ok(());
    }
    let active = state
        .storage
        .active_calibration()
        .await?
        .map(|r| Record::from_row(&r));
    let same_file = |rec: &Record, file: &CalibrationFile| {
        let mine = rec.poses();
        mine.len() == file.poses.len()
            && file.poses.iter().all(|(n, p)| {
                mine.get(n)
                    .is_some_and(|q| (p.to_homogeneous() - q.to_homogeneous()).abs().max() < 1e-9)
            })
            && rec.corrections == file.corrections
    };
    if let Some(file) = file {
        let id = match active.filter(|a| a.kind == "file" && same_file(a, &file)) {
            Some(a) => a.id,
            None => {
                let CalibrationFile { poses, corrections } = file;
                let new = NewRecord {
                    kind: "file",
                    reference: None,
                    cameras: poses
                        .keys()
                        .map(|n| CameraStat {
                            name: n.clone(),
                            rms_residual_m: None,
                            observations: 0,
                            coverage: 0.0,
                        })
                        .collect(),
                    poses,
                    robot_from_booth: None,
                    robot_rms_m: None,
                    corrections,
                };
                store(state, &new).await.map_err(err)?.id
            }
        };
        let rec = apply(state, id).await.map_err(err)?;
        tracing::info!("calibration file loaded as calibration {}", rec.id);
        return Ok(());
    }
    if let Some(new) = initial {
        let covers = active
            .as_ref()
            .is_some_and(|a| new.poses.keys().all(|n| a.poses.contains_key(n)));
        if let (true, Some(a)) = (covers, &active) {
            install(state, a);
            tracing::info!(
                "reusing calibration {} ({}) kept in the data dir from an earlier start",
                a.id,
                a.kind
            );
            return Ok(());
        }
        let rec = store(state, &new).await.map_err(err)?;
        apply(state, rec.id).await.map_err(err)?;
        tracing::info!(
            "stored and applied calibration {} ({}): {}",
            rec.id,
            rec.kind,
            rec.cameras
                .iter()
                .map(|c| format!(
                    "{} rms {:.2} mm, {} observations",
                    c.name,
                    c.rms_residual_m.unwrap_or(0.0) * 1e3,
                    c.observations
                ))
                .collect::<Vec<_>>()
                .join("; ")
        );
        return Ok(());
    }
    if let Some(a) = active {
        install(state, &a);
        tracing::info!("using calibration {} ({})", a.id, a.kind);
    }
    Ok(())
}

/// A `--calibration` file: `{"cameras": {name: 4×4 booth_from_camera}, "corrections"?: {name:
/// {"latency_ns"?, "latency_sigma_ns"?, "lens"?}}}` (the same `corrections` a record shows, so a
/// record's JSON is a calibration file; files without them have no latency and an identity lens).
#[derive(Clone, Debug, Default)]
pub struct CalibrationFile {
    pub poses: BTreeMap<String, Isometry3<f64>>,
    pub corrections: BTreeMap<String, CameraCorrection>,
}

impl CalibrationFile {
    /// Parses the file's text; the error says which camera or field is wrong.
    pub fn parse(text: &str) -> Result<Self, String> {
        #[derive(Deserialize)]
        struct File {
            cameras: BTreeMap<String, serde_json::Value>,
            #[serde(default)]
            corrections: BTreeMap<String, CameraCorrection>,
        }
        let file: File = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let poses = file
            .cameras
            .into_iter()
            .map(|(name, m)| {
                serde_json::from_value::<RowMajor4>(m)
                    .ok()
                    .and_then(|m| from_row_major(&m))
                    .map(|iso| (name.clone(), iso))
                    .ok_or_else(|| format!("camera {name:?}: not a rigid 4×4 transform"))
            })
            .collect::<Result<BTreeMap<_, _>, String>>()?;
        if let Some(name) = file.corrections.keys().find(|n| !poses.contains_key(*n)) {
            return Err(format!(
                "corrections: camera {name:?} has no pose in `cameras`"
            ));
        }
        Ok(Self {
            poses,
            corrections: file.corrections,
        })
    }
}

impl AppState {
    /// Every node as `/api/nodes` and `/ws/live` show it, with its calibration state.
    pub fn node_views(&self) -> Vec<crate::registry::NodeView> {
        let mut views = self.registry.views(now_ns(), |n| self.pose_of(n));
        let calibrated: BTreeSet<String> = self.calibrations.poses().into_keys().collect();
        let corrections = self.calibrations.corrections();
        for v in &mut views {
            v.calibrated = calibrated.contains(&v.name);
            if v.calibrated {
                let c = corrections.get(&v.name).copied().unwrap_or_default();
                v.calibration_latency_ms = Some(c.latency_ns as f64 * 1e-6);
                v.calibration_latency_sigma_ms = Some(c.latency_sigma_ns * 1e-6);
            }
            let (moved, residual) = self.calibrations.moved(&v.name);
            v.moved = moved;
            v.calibration_residual_m = residual;
        }
        views
    }
}
