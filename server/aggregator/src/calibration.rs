//! Calibrations: stored records with history, the active calibration (the poses ingest and
//! fusion use), marker-wand runs, robot reference points, moved-camera flags, and the
//! `/api/calibrations` routes.
//!
//! A wand run collects while the user waves the marker: ingest offers every marker batch to the
//! run through a bounded channel (`try_send`: a busy collector drops batches, ingest never
//! waits); the collector keeps each camera's camera-frame observations in aggregator time. On
//! stop, [`boothcap_geometry::wand::calibrate_wand`] aligns them in time (interpolated onto a
//! common grid), chains the cameras to the reference (RANSAC + Umeyama) and refines all poses
//! jointly. The poses are put in the booth frame through the reference camera's pose in use (its
//! active calibration, or its pose hint), or the reference camera's own frame when it has none.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use axum::Router;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::{Json, response::IntoResponse, response::Response};
use boothcap_geometry::fusion::{FusedSample, Observation};
use boothcap_geometry::math::{
    Isometry3, Matrix3, Point3, RowMajor4, Translation3, UnitQuaternion, Vector3, from_row_major,
    to_row_major,
};
use boothcap_geometry::wand::{WandCalibration, WandOptions, calibrate_wand};
use boothcap_protocol::{MarkerSample, check_name};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;

use crate::error::{ApiError, ApiPath};
use crate::moved::{MovedDetector, MovedOptions};
use crate::storage::{CalibrationRow, rfc3339};
use crate::{AggregatorError, AppState, now_ns};

/// Batches the collector may lag behind before ingest drops them (about 10 s of three cameras).
const WAND_QUEUE: usize = 1024;
/// Most observations one wand run keeps (about 10 minutes of three 30 fps cameras).
const MAX_RUN_OBSERVATIONS: usize = 60_000;
/// Two cameras' observations within this of each other count as seen together, ns.
const ALIGN_NS: i64 = 20_000_000;
/// Fewest time-aligned observations per camera before a run is solved.
const MIN_OBSERVATIONS: usize = 30;
/// Live coverage: cells of this size, out of a cube of `COVERAGE_CELLS`³ of them (0.8 m).
const COVERAGE_CELL_M: f64 = 0.2;
const COVERAGE_CELLS: usize = 4;
/// How far behind a fused sample's time the cameras are compared, ns.
const MOVED_LAG_NS: i64 = 100_000_000;
/// A robot reference point takes the marker's fused position only if it is this recent, ns.
const FRESH_FUSED_NS: i64 = 500_000_000;

/// Per-camera figures of a calibration.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CameraStat {
    pub name: String,
    pub rms_residual_m: Option<f64>,
    pub observations: usize,
    pub coverage: f64,
}

/// A calibration record as the API shows it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Record {
    pub id: i64,
    pub created_at: String,
    pub kind: String,
    pub active: bool,
    pub reference: Option<String>,
    pub cameras: Vec<CameraStat>,
    /// `booth_from_camera` per camera, row-major 4×4.
    pub poses: BTreeMap<String, RowMajor4>,
    pub robot_from_booth: Option<RowMajor4>,
    pub robot_rms_m: Option<f64>,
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
}

impl Record {
    fn from_row(row: &CalibrationRow) -> Self {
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
}

impl NewRecord {
    /// The record of a solved wand run against `reference`: `poses` (the poses to keep for
    /// cameras the run did not see) with each solved camera put in the booth frame through
    /// `booth_from_reference`, and the run's statistics per camera.
    pub fn from_wand(
        cal: &WandCalibration,
        reference: &str,
        booth_from_reference: &Isometry3<f64>,
        mut poses: BTreeMap<String, Isometry3<f64>>,
    ) -> Self {
        for c in &cal.cameras {
            poses.insert(
                c.name.clone(),
                booth_from_reference * c.reference_from_camera,
            );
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

/// State of a wand run, as `GET /api/calibrations/wand` names it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    Idle,
    Collecting,
    Done,
    Failed,
}

/// One camera-frame observation of the wand marker.
#[derive(Clone, Copy, Debug)]
struct WandObs {
    t_ns: i64,
    position_m: [f32; 3],
    sigma_m: [f32; 3],
}

#[derive(Debug)]
struct WandRun {
    state: RunState,
    started_ns: i64,
    /// Aggregator time the collection ended (stop or cancel).
    ended_ns: Option<i64>,
    marker: Option<String>,
    reference: Option<String>,
    tracks: BTreeMap<String, Vec<WandObs>>,
    total: usize,
    dropped: usize,
    error: Option<String>,
    result: Option<Record>,
}

impl WandRun {
    fn idle() -> Self {
        Self {
            state: RunState::Idle,
            started_ns: 0,
            ended_ns: None,
            marker: None,
            reference: None,
            tracks: BTreeMap::new(),
            total: 0,
            dropped: 0,
            error: None,
            result: None,
        }
    }
}

/// A marker batch offered to the wand run.
#[derive(Debug)]
struct WandInput {
    node: Arc<str>,
    t_ns: i64,
    markers: Vec<(String, [f32; 3], [f32; 3])>,
}

/// A robot reference point: the marker's fused booth position and the robot's coordinates.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct RobotPoint {
    pub booth_m: [f64; 3],
    pub robot_m: [f64; 3],
}

/// Calibration state of a running aggregator.
#[derive(Debug)]
pub struct Calibrations {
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
    pub clouds: crate::cloud_calibration::LatestClouds,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Calibrations {
    /// Creates the state and spawns the wand collector (it ends with the last sender).
    pub fn start(wand_signal: Option<Arc<AtomicBool>>) -> Self {
        let (wand_tx, rx) = mpsc::channel(WAND_QUEUE);
        let run = Arc::new(Mutex::new(WandRun::idle()));
        tokio::spawn(collect(run.clone(), rx));
        Self {
            active: RwLock::new(Active::default()),
            collecting: AtomicBool::new(false),
            run,
            wand_tx,
            wand_signal,
            robot_points: Mutex::new(Vec::new()),
            latest_fused: Mutex::new(BTreeMap::new()),
            moved: Mutex::new(MovedDetector::new(MovedOptions::default())),
            clouds: crate::cloud_calibration::LatestClouds::default(),
        }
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
        let markers: Vec<(String, [f32; 3], [f32; 3])> = markers
            .iter()
            .filter(|m| m.has_position())
            .map(|m| (m.name.clone(), m.position_m, m.sigma_m))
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

/// The collector: appends offered batches to the run while it collects.
async fn collect(run: Arc<Mutex<WandRun>>, mut rx: mpsc::Receiver<WandInput>) {
    while let Some(input) = rx.recv().await {
        let mut run = lock(&run);
        if run.state != RunState::Collecting || input.t_ns < run.started_ns {
            continue;
        }
        let Some(marker) = run.marker.clone() else {
            continue;
        };
        for (name, position_m, sigma_m) in input.markers {
            if name != marker {
                continue;
            }
            if run.total >= MAX_RUN_OBSERVATIONS {
                run.dropped += 1;
                continue;
            }
            run.total += 1;
            run.tracks
                .entry(input.node.to_string())
                .or_default()
                .push(WandObs {
                    t_ns: input.t_ns,
                    position_m,
                    sigma_m,
                });
        }
    }
}

/// Per camera, which of its observations another camera saw within [`ALIGN_NS`] (nearest in
/// time); tracks must be sorted by time.
fn aligned(tracks: &BTreeMap<String, Vec<WandObs>>) -> BTreeMap<String, Vec<bool>> {
    tracks
        .iter()
        .map(|(name, track)| {
            let flags = track
                .iter()
                .map(|o| {
                    tracks.iter().filter(|(n, _)| *n != name).any(|(_, other)| {
                        let i = other.partition_point(|x| x.t_ns < o.t_ns);
                        let near = |j: usize| {
                            other
                                .get(j)
                                .is_some_and(|x| (x.t_ns - o.t_ns).abs() <= ALIGN_NS)
                        };
                        near(i) || (i > 0 && near(i - 1))
                    })
                })
                .collect();
            (name.clone(), flags)
        })
        .collect()
}

/// Live progress per camera: time-aligned observations and the fraction of the
/// `COVERAGE_CELLS`³ cells of `COVERAGE_CELL_M` (a 0.8 m cube, the shared volume's nominal
/// size) they visited, counted in the camera's own frame (the poses are not known yet).
fn progress(tracks: &BTreeMap<String, Vec<WandObs>>) -> Vec<CameraStat> {
    let flags = aligned(tracks);
    tracks
        .iter()
        .map(|(name, track)| {
            let mut cells = BTreeSet::new();
            let mut n = 0;
            for (o, ok) in track.iter().zip(&flags[name]) {
                if !ok {
                    continue;
                }
                n += 1;
                let c = o
                    .position_m
                    .map(|v| (f64::from(v) / COVERAGE_CELL_M).floor() as i64);
                cells.insert(c);
            }
            CameraStat {
                name: name.clone(),
                rms_residual_m: None,
                observations: n,
                coverage: (cells.len() as f64 / COVERAGE_CELLS.pow(3) as f64).min(1.0),
            }
        })
        .collect()
}

pub(crate) fn unprocessable(message: impl Into<String>) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message)
}

pub(crate) fn internal(message: impl Into<String>) -> ApiError {
    ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, message)
}

/// An optional JSON object body (empty means `{}`) with only the `allowed` fields.
pub(crate) fn body(
    bytes: &Bytes,
    allowed: &[&str],
) -> Result<serde_json::Map<String, serde_json::Value>, ApiError> {
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(serde_json::Map::new());
    }
    let value: serde_json::Value = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::bad_request(format!("invalid request body: {e}")))?;
    let serde_json::Value::Object(map) = value else {
        return Err(ApiError::bad_request(
            "invalid request body: expected a JSON object",
        ));
    };
    if let Some(k) = map.keys().find(|k| !allowed.contains(&k.as_str())) {
        return Err(ApiError::bad_request(format!(
            "unknown field `{k}`; expected one of: {}",
            allowed.join(", ")
        )));
    }
    Ok(map)
}

/// An optional string field (`null` counts as missing).
fn text_field(
    map: &serde_json::Map<String, serde_json::Value>,
    name: &str,
) -> Result<Option<String>, ApiError> {
    match map.get(name) {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(serde_json::Value::String(s)) => Ok(Some(s.clone())),
        Some(other) => Err(ApiError::bad_request(format!(
            "field `{name}` must be a string, got {other}"
        ))),
    }
}

/// Stores a record (not active) and returns it.
pub async fn store(state: &AppState, new: &NewRecord) -> Result<Record, ApiError> {
    let id = state
        .storage
        .insert_calibration(now_ns(), new.kind, &new.body())
        .await?;
    record(state, id).await
}

pub(crate) async fn record(state: &AppState, id: i64) -> Result<Record, ApiError> {
    state
        .storage
        .calibration(id)
        .await?
        .map(|r| Record::from_row(&r))
        .ok_or_else(|| ApiError::not_found(format!("no calibration {id}")))
}

/// Makes record `id` active: its poses are used by ingest and fusion from the next frame on.
/// Refused while a session records (its frames must keep the poses it started with).
pub async fn apply(state: &AppState, id: i64) -> Result<Record, ApiError> {
    let _guard = state.session_lock.lock().await;
    if let Some(rec) = *state.recording.borrow() {
        return Err(ApiError::conflict(format!(
            "session {} is recording; stop it before applying a calibration",
            rec.session_id
        )));
    }
    let rec = record(state, id).await?;
    if !state.storage.activate_calibration(id).await? {
        return Err(ApiError::not_found(format!("no calibration {id}")));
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

/// Puts a record's poses and robot frame in use and clears the moved flags.
fn install(state: &AppState, rec: &Record) {
    state.set_calibration(rec.poses());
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
    file: Option<BTreeMap<String, Isometry3<f64>>>,
    initial: Option<NewRecord>,
    uncalibrated: bool,
) -> Result<(), AggregatorError> {
    let err = |e: ApiError| AggregatorError::Startup(e.message);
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
    let same_poses = |rec: &Record, poses: &BTreeMap<String, Isometry3<f64>>| {
        let mine = rec.poses();
        mine.len() == poses.len()
            && poses.iter().all(|(n, p)| {
                mine.get(n)
                    .is_some_and(|q| (p.to_homogeneous() - q.to_homogeneous()).abs().max() < 1e-9)
            })
    };
    if let Some(poses) = file {
        let id = match active.filter(|a| a.kind == "file" && same_poses(a, &poses)) {
            Some(a) => a.id,
            None => {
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

/// The `/api/calibrations` routes (mounted behind the token check).
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/api/calibrations", get(list))
        .route("/api/calibrations/wand", get(wand_view))
        .route("/api/calibrations/wand/start", post(wand_start))
        .route("/api/calibrations/wand/stop", post(wand_stop))
        .route("/api/calibrations/wand/cancel", post(wand_cancel))
        .route(
            "/api/calibrations/robot/points",
            get(robot_points)
                .post(robot_point_add)
                .delete(robot_points_clear),
        )
        .route("/api/calibrations/robot/solve", post(robot_solve))
        .route(
            "/api/calibrations/floor",
            post(crate::cloud_calibration::floor),
        )
        .route(
            "/api/calibrations/{id}/refine",
            post(crate::cloud_calibration::refine),
        )
        .route("/api/calibrations/{id}", get(get_one))
        .route("/api/calibrations/{id}/apply", post(apply_one))
}

async fn list(State(state): State<AppState>) -> Result<Json<Vec<Record>>, ApiError> {
    let rows = state.storage.calibrations().await?;
    Ok(Json(rows.iter().map(Record::from_row).collect()))
}

async fn get_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Record>, ApiError> {
    record(&state, id).await.map(Json)
}

async fn apply_one(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Record>, ApiError> {
    apply(&state, id).await.map(Json)
}

fn run_view(run: &WandRun) -> serde_json::Value {
    let end = match run.state {
        RunState::Collecting => now_ns(),
        _ => run.ended_ns.unwrap_or(run.started_ns),
    };
    let mut tracks = run.tracks.clone();
    for t in tracks.values_mut() {
        t.sort_by_key(|o| o.t_ns);
    }
    let cameras: Vec<serde_json::Value> = progress(&tracks)
        .into_iter()
        .map(|c| {
            serde_json::json!({
                "name": c.name, "observations": c.observations, "coverage": c.coverage,
            })
        })
        .collect();
    let mut v = serde_json::json!({
        "state": run.state,
        "elapsed_s": if run.state == RunState::Idle { 0.0 } else { (end - run.started_ns).max(0) as f64 * 1e-9 },
        "marker": run.marker,
        "reference": run.reference,
        "cameras": cameras,
        "dropped": run.dropped,
    });
    if let Some(e) = &run.error {
        v["error"] = serde_json::json!(e);
    }
    if let Some(r) = &run.result {
        v["result"] = serde_json::json!(r);
    }
    v
}

async fn wand_view(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(run_view(&lock(&state.calibrations.run)))
}

async fn wand_start(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    let b = body(&bytes, &["marker", "reference"])?;
    let (b_marker, b_reference) = (text_field(&b, "marker")?, text_field(&b, "reference")?);
    let nodes = state.registry.views(now_ns(), |_| None);
    let connected: Vec<&crate::registry::NodeView> = nodes.iter().filter(|n| n.connected).collect();
    let marker = match b_marker {
        Some(m) => {
            check_name("field `marker`", &m).map_err(ApiError::bad_request)?;
            if !connected.is_empty() && !connected.iter().any(|n| n.markers.contains(&m)) {
                return Err(ApiError::bad_request(format!(
                    "field `marker`: no connected node tracks a marker {m:?}"
                )));
            }
            m
        }
        None => connected
            .iter()
            .find_map(|n| n.markers.first().cloned())
            .unwrap_or_else(|| "blue".to_owned()),
    };
    let reference = match b_reference {
        Some(r) => {
            check_name("field `reference`", &r).map_err(ApiError::bad_request)?;
            if !nodes.iter().any(|n| n.name == r) {
                return Err(ApiError::bad_request(format!(
                    "field `reference`: no node named {r:?} (known: {})",
                    nodes
                        .iter()
                        .map(|n| n.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            Some(r)
        }
        None => None,
    };
    let mut run = lock(&state.calibrations.run);
    if run.state == RunState::Collecting {
        return Err(ApiError::conflict(
            "a wand run is collecting; stop or cancel it first",
        ));
    }
    *run = WandRun {
        state: RunState::Collecting,
        started_ns: now_ns(),
        marker: Some(marker),
        reference,
        ..WandRun::idle()
    };
    state.calibrations.set_collecting(true);
    tracing::info!(
        "wand run started: marker {:?}, reference {:?}",
        run.marker,
        run.reference
    );
    Ok((StatusCode::CREATED, Json(run_view(&run))))
}

async fn wand_cancel(State(state): State<AppState>) -> Json<serde_json::Value> {
    let mut run = lock(&state.calibrations.run);
    state.calibrations.set_collecting(false);
    *run = WandRun::idle();
    Json(run_view(&run))
}

/// Ends collection and solves; the record is stored, not applied.
async fn wand_stop(State(state): State<AppState>) -> Result<Response, ApiError> {
    let (tracks, marker, reference) = {
        let mut run = lock(&state.calibrations.run);
        if run.state != RunState::Collecting {
            return Err(ApiError::conflict(
                "no wand run is collecting; start one first",
            ));
        }
        state.calibrations.set_collecting(false);
        run.ended_ns = Some(now_ns());
        for t in run.tracks.values_mut() {
            t.sort_by_key(|o| o.t_ns);
        }
        (
            run.tracks.clone(),
            run.marker.clone().unwrap_or_default(),
            run.reference.clone(),
        )
    };
    let result = solve(&state, tracks, &marker, reference).await;
    let mut run = lock(&state.calibrations.run);
    match result {
        Ok(rec) => {
            run.state = RunState::Done;
            run.result = Some(rec.clone());
            Ok(Json(rec).into_response())
        }
        Err(e) => {
            run.state = RunState::Failed;
            run.error = Some(e.message.clone());
            Err(e)
        }
    }
}

async fn solve(
    state: &AppState,
    tracks: BTreeMap<String, Vec<WandObs>>,
    marker: &str,
    reference: Option<String>,
) -> Result<Record, ApiError> {
    let stats = progress(&tracks);
    // Every connected node that tracks the marker must have seen it with another camera.
    let nodes = state.registry.views(now_ns(), |_| None);
    for n in nodes
        .iter()
        .filter(|n| n.connected && n.markers.iter().any(|m| m == marker))
    {
        if !stats.iter().any(|s| s.name == n.name && s.observations > 0) {
            return Err(unprocessable(format!(
                "camera {:?} never saw the marker {marker:?} while another camera did: wave it \
                 where that camera sees it too",
                n.name
            )));
        }
    }
    if stats.len() < 2 {
        return Err(unprocessable(format!(
            "too few cameras saw the marker {marker:?}: {} (need 2)",
            stats.len()
        )));
    }
    if let Some(s) = stats.iter().find(|s| s.observations < MIN_OBSERVATIONS) {
        return Err(unprocessable(format!(
            "too few observations: camera {:?} saw the marker with another camera {} times \
             (need {MIN_OBSERVATIONS}): wave it longer",
            s.name, s.observations
        )));
    }
    let active_reference = {
        let active_id = state.calibrations.active_id();
        match active_id {
            Some(id) => record(state, id).await.ok().and_then(|r| r.reference),
            None => None,
        }
    };
    let reference = reference
        .or(active_reference.filter(|r| tracks.contains_key(r)))
        .or_else(|| tracks.keys().next().cloned())
        .unwrap_or_default();
    if !tracks.contains_key(&reference) {
        return Err(unprocessable(format!(
            "the reference camera {reference:?} never saw the marker"
        )));
    }
    let observations: Vec<Observation> = tracks
        .iter()
        .flat_map(|(name, track)| {
            track.iter().map(move |o| {
                let [x, y, z] = o.position_m.map(f64::from);
                let [sx, sy, sz] = o.sigma_m.map(f64::from);
                Observation {
                    camera: name.clone(),
                    target: marker.to_owned(),
                    t_ns: o.t_ns,
                    position_m: Point3::new(x, y, z),
                    cov_m2: Matrix3::from_diagonal(&Vector3::new(sx * sx, sy * sy, sz * sz)),
                }
            })
        })
        .collect();
    let options = WandOptions::new(&reference);
    let cal = tokio::task::spawn_blocking(move || calibrate_wand(&observations, &options))
        .await
        .map_err(|e| internal(format!("wand solver panicked: {e}")))?
        .map_err(|e| unprocessable(e.to_string()))?;
    // The booth frame: through the reference camera's pose in use, else its own frame.
    let booth_from_reference = state
        .booth_from_camera(&reference)
        .unwrap_or_else(Isometry3::identity);
    let poses: BTreeMap<String, Isometry3<f64>> = state
        .calibration
        .read()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    let new = NewRecord::from_wand(&cal, &reference, &booth_from_reference, poses);
    let rec = store(state, &new).await?;
    tracing::info!(
        "wand calibration {} against {reference}: {}",
        rec.id,
        new.cameras
            .iter()
            .map(|c| format!(
                "{} rms {:.2} mm, {} steps, coverage {:.2}",
                c.name,
                c.rms_residual_m.unwrap_or(0.0) * 1e3,
                c.observations,
                c.coverage
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    Ok(rec)
}

fn points_json(points: &[RobotPoint]) -> serde_json::Value {
    serde_json::json!({ "points": points })
}

async fn robot_points(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(points_json(&lock(&state.calibrations.robot_points)))
}

async fn robot_point_add(
    State(state): State<AppState>,
    bytes: Bytes,
) -> Result<(StatusCode, Json<serde_json::Value>), ApiError> {
    let b = body(&bytes, &["robot_m", "robot_mm", "marker"])?;
    let robot_m = robot_coordinates(&b)?;
    let marker = text_field(&b, "marker")?.unwrap_or_else(|| "blue".to_owned());
    check_name("field `marker`", &marker).map_err(ApiError::bad_request)?;
    let latest = lock(&state.calibrations.latest_fused).get(&marker).copied();
    let booth = match latest {
        Some((t, p)) if now_ns() - t <= FRESH_FUSED_NS => p,
        _ => {
            return Err(unprocessable(format!(
                "the marker {marker:?} is not seen now: hold it where the cameras see it"
            )));
        }
    };
    let mut points = lock(&state.calibrations.robot_points);
    points.push(RobotPoint {
        booth_m: [booth.x, booth.y, booth.z],
        robot_m,
    });
    Ok((StatusCode::CREATED, Json(points_json(&points))))
}

/// Farthest a robot point may lie from the robot's base, m: further is millimetres typed as
/// metres (no paint robot reaches 10 m).
pub const MAX_ROBOT_COORDINATE_M: f64 = 10.0;

/// A robot point's coordinates in metres, from `robot_m` or `robot_mm` (exactly one).
fn robot_coordinates(b: &serde_json::Map<String, serde_json::Value>) -> Result<[f64; 3], ApiError> {
    let given = |k: &str| b.get(k).filter(|v| !v.is_null());
    let (field, value, scale) = match (given("robot_m"), given("robot_mm")) {
        (Some(v), None) => ("robot_m", v, 1.0),
        (None, Some(v)) => ("robot_mm", v, 1e-3),
        (None, None) => {
            return Err(ApiError::bad_request(
                "field `robot_m` ([x, y, z] in metres) or `robot_mm` (in millimetres) is missing",
            ));
        }
        (Some(_), Some(_)) => {
            return Err(ApiError::bad_request(
                "give one of `robot_m` and `robot_mm`, not both",
            ));
        }
    };
    let unit = if scale == 1.0 {
        "metres"
    } else {
        "millimetres"
    };
    let xyz = serde_json::from_value::<[f64; 3]>(value.clone())
        .ok()
        .filter(|m| m.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            ApiError::bad_request(format!(
                "field `{field}` must be [x, y, z], three numbers in {unit}, got {value}"
            ))
        })?;
    let robot_m = xyz.map(|x| x * scale);
    if robot_m.iter().any(|x| x.abs() > MAX_ROBOT_COORDINATE_M) {
        let hint = if scale == 1.0 {
            " — that looks like millimetres: send them as `robot_mm`, or divide by 1000"
        } else {
            ""
        };
        return Err(ApiError::bad_request(format!(
            "field `{field}`: {value} is more than {MAX_ROBOT_COORDINATE_M} m from the robot's \
             base{hint}"
        )));
    }
    Ok(robot_m)
}

async fn robot_points_clear(State(state): State<AppState>) -> Json<serde_json::Value> {
    let mut points = lock(&state.calibrations.robot_points);
    points.clear();
    Json(points_json(&points))
}

/// A robot-frame fit: `robot_from_booth`, its RMS residual and each point's residual, m.
#[derive(Clone, Debug)]
pub struct RobotFit {
    pub robot_from_booth: Isometry3<f64>,
    pub rms_m: f64,
    pub residuals_m: Vec<f64>,
}

/// The RMS residual past which a robot-frame fit is refused unless forced, m.
pub const MAX_ROBOT_RMS_M: f64 = 0.005;

/// `robot_from_booth` from point pairs (Umeyama, no scale) and its residuals, or why not.
pub fn solve_robot(points: &[RobotPoint]) -> Result<RobotFit, String> {
    if points.len() < 3 {
        return Err(format!(
            "need at least 3 robot points, have {}",
            points.len()
        ));
    }
    let booth: Vec<Point3<f64>> = points.iter().map(|p| Point3::from(p.booth_m)).collect();
    let robot: Vec<Point3<f64>> = points.iter().map(|p| Point3::from(p.robot_m)).collect();
    // Non-collinear: the points' spread across their main direction must be a few millimetres.
    let mean = booth.iter().map(|p| p.coords).sum::<Vector3<f64>>() / booth.len() as f64;
    let cov = booth
        .iter()
        .map(|p| (p.coords - mean) * (p.coords - mean).transpose())
        .sum::<Matrix3<f64>>()
        / booth.len() as f64;
    let mut ev: Vec<f64> = cov.symmetric_eigen().eigenvalues.iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    if ev[1].max(0.0).sqrt() < 0.005 {
        return Err(
            "the robot points are (nearly) on one line: add one off the line they make".to_owned(),
        );
    }
    let fit =
        boothcap_geometry::rigid::umeyama(&booth, &robot, false).map_err(|e| e.to_string())?;
    let robot_from_booth = Isometry3::from_parts(
        Translation3::from(fit.translation),
        UnitQuaternion::from_rotation_matrix(&fit.rotation),
    );
    let residuals_m: Vec<f64> = booth
        .iter()
        .zip(&robot)
        .map(|(b, r)| (robot_from_booth * b - r).norm())
        .collect();
    let rms_m = (residuals_m.iter().map(|r| r * r).sum::<f64>() / residuals_m.len() as f64).sqrt();
    Ok(RobotFit {
        robot_from_booth,
        rms_m,
        residuals_m,
    })
}

/// Options of `POST /api/calibrations/robot/solve` (query or JSON body).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SolveOptions {
    /// Apply the fit even when its RMS residual is over [`MAX_ROBOT_RMS_M`].
    #[serde(default)]
    force: bool,
}

async fn robot_solve(
    State(state): State<AppState>,
    query: axum::extract::Query<std::collections::HashMap<String, String>>,
    bytes: Bytes,
) -> Result<Json<serde_json::Value>, ApiError> {
    let force_query = match query.get("force").map(String::as_str) {
        None | Some("false") | Some("0") => false,
        Some("true") | Some("1") => true,
        Some(other) => {
            return Err(ApiError::bad_request(format!(
                "query `force` must be true or false, got {other:?}"
            )));
        }
    };
    let options: SolveOptions = if bytes.iter().all(u8::is_ascii_whitespace) {
        SolveOptions::default()
    } else {
        serde_json::from_slice(&bytes).map_err(|e| {
            ApiError::bad_request(format!(
                "body: {e} (expected nothing or {{\"force\": true}})"
            ))
        })?
    };
    let force = force_query || options.force;
    let points = lock(&state.calibrations.robot_points).clone();
    let fit = solve_robot(&points).map_err(unprocessable)?;
    let (robot_from_booth, rms) = (fit.robot_from_booth, fit.rms_m);
    if rms > MAX_ROBOT_RMS_M && !force {
        return Err(unprocessable(format!(
            "the robot points fit with an RMS residual of {:.1} mm, over {:.0} mm: check the \
             worst points (residuals per point in `residuals_m`; millimetres typed as metres?), \
             re-take them, or apply anyway with ?force=true",
            rms * 1e3,
            MAX_ROBOT_RMS_M * 1e3
        ))
        .with("rms_m", serde_json::json!(rms))
        .with("residuals_m", serde_json::json!(fit.residuals_m)));
    }
    if let Some(rec) = *state.recording.borrow() {
        return Err(ApiError::conflict(format!(
            "session {} is recording; stop it before applying a calibration",
            rec.session_id
        )));
    }
    let active = match state.calibrations.active_id() {
        Some(id) => Some(record(&state, id).await?),
        None => None,
    };
    let new = NewRecord {
        kind: "robot",
        reference: active.as_ref().and_then(|a| a.reference.clone()),
        cameras: active
            .as_ref()
            .map(|a| a.cameras.clone())
            .unwrap_or_default(),
        poses: state
            .calibration
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone(),
        robot_from_booth: Some(robot_from_booth),
        robot_rms_m: Some(rms),
    };
    let rec = store(&state, &new).await?;
    tracing::info!(
        "robot frame from {} points: rms {:.2} mm{}",
        points.len(),
        rms * 1e3,
        if rms > MAX_ROBOT_RMS_M {
            " (forced)"
        } else {
            ""
        }
    );
    let applied = apply(&state, rec.id).await?;
    let mut v = serde_json::to_value(&applied)
        .map_err(|e| internal(format!("robot record as JSON: {e}")))?;
    v["residuals_m"] = serde_json::json!(fit.residuals_m);
    Ok(Json(v))
}

impl AppState {
    /// Every node as `/api/nodes` and `/ws/live` show it, with its calibration state.
    pub fn node_views(&self) -> Vec<crate::registry::NodeView> {
        let mut views = self.registry.views(now_ns(), |n| self.pose_of(n));
        let calibrated: BTreeSet<String> = self
            .calibration
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .keys()
            .cloned()
            .collect();
        for v in &mut views {
            v.calibrated = calibrated.contains(&v.name);
            let (moved, residual) = self.calibrations.moved(&v.name);
            v.moved = moved;
            v.calibration_residual_m = residual;
        }
        views
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t_ms: i64, x: f32) -> WandObs {
        WandObs {
            t_ns: t_ms * 1_000_000,
            position_m: [x, 0.0, 1.5],
            sigma_m: [0.001; 3],
        }
    }

    #[test]
    fn progress_counts_only_observations_another_camera_saw_at_about_the_same_time() {
        let mut tracks = BTreeMap::new();
        // cam1 at 0, 33, 66, ...; cam2 at 10, 43, ... but only for the first 5 frames.
        tracks.insert(
            "cam1".to_owned(),
            (0..10).map(|k| obs(k * 33, 0.25 * k as f32)).collect(),
        );
        tracks.insert(
            "cam2".to_owned(),
            (0..5).map(|k| obs(10 + k * 33, 0.1)).collect(),
        );
        let p = progress(&tracks);
        assert_eq!(p[0].name, "cam1");
        // cam1's frames 0..=4 have a cam2 frame within 20 ms (frame 5 at 165 ms is 23 ms from
        // cam2's last, at 142 ms).
        assert_eq!(p[0].observations, 5);
        assert_eq!(p[1].observations, 5);
        // cam1's aligned frames are at x = 0, 0.25, 0.5, 0.75, 1.0: cells 0, 1, 2, 3, 5 of 0.2 m.
        assert!((p[0].coverage - 5.0 / 64.0).abs() < 1e-12, "{p:?}");
        assert!((p[1].coverage - 1.0 / 64.0).abs() < 1e-12);
    }

    #[test]
    fn robot_frame_from_points_recovers_a_known_transform_and_refuses_a_line() {
        let robot_from_booth = Isometry3::from_parts(
            Translation3::new(1.5, -0.3, 0.8),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0),
        );
        let booth = [
            [0.0, 0.0, 1.0],
            [0.5, 0.0, 1.2],
            [0.0, 0.4, 1.1],
            [0.3, 0.3, 1.6],
        ];
        let points: Vec<RobotPoint> = booth
            .iter()
            .map(|b| RobotPoint {
                booth_m: *b,
                robot_m: (robot_from_booth * Point3::from(*b)).coords.into(),
            })
            .collect();
        let fit = solve_robot(&points).expect("solves");
        let (est, rms) = (fit.robot_from_booth, fit.rms_m);
        assert_eq!(fit.residuals_m.len(), points.len());
        assert!(rms < 1e-9);
        let err = est.inverse() * robot_from_booth;
        assert!(err.translation.vector.norm() < 1e-9 && err.rotation.angle() < 1e-9);
        assert!(
            solve_robot(&points[..2])
                .unwrap_err()
                .contains("at least 3")
        );
        let line: Vec<RobotPoint> = (0..4)
            .map(|k| RobotPoint {
                booth_m: [0.1 * k as f64, 0.0, 1.0],
                robot_m: [0.0, 0.1 * k as f64, 0.0],
            })
            .collect();
        assert!(solve_robot(&line).unwrap_err().contains("one line"));
    }
}
