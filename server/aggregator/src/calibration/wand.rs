//! Marker-wand runs: while the user waves the marker, ingest offers every marker batch to the
//! run through a bounded channel (`try_send`: a busy collector drops batches, ingest never
//! waits); the collector task keeps each camera's camera-frame observations in aggregator time.
//! On stop, [`boothcap_geometry::wand::calibrate_wand`] aligns them in time (interpolated onto a
//! common grid), chains the cameras to the reference (RANSAC + Umeyama) and refines all poses
//! jointly. The poses are put in the booth frame through the reference camera's pose in use (its
//! active calibration, or its pose hint), or the reference camera's own frame when it has none.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};

use boothcap_geometry::fusion::Observation;
use boothcap_geometry::math::{Isometry3, Matrix3, Point3, Vector3};
use boothcap_geometry::wand::{WandOptions, calibrate_wand};
use boothcap_protocol::check_name;
use serde::Serialize;
use tokio::sync::mpsc;

use super::{CalibrationError, CameraStat, NewRecord, Record, lock, record, store};
use crate::{AppState, now_ns};

/// Batches the collector may lag behind before ingest drops them (about 10 s of three cameras).
pub(super) const WAND_QUEUE: usize = 1024;
/// Most observations one wand run keeps (about 10 minutes of three 30 fps cameras).
const MAX_RUN_OBSERVATIONS: usize = 60_000;
/// Two cameras' observations within this of each other count as seen together, ns.
const ALIGN_NS: i64 = 20_000_000;
/// Fewest time-aligned observations per camera before a run is solved.
const MIN_OBSERVATIONS: usize = 30;
/// The longest gap in a camera's track that the solver fits across, ns.
const MAX_GAP_NS: i64 = 150_000_000;
/// Live coverage: cells of this size, out of a cube of `COVERAGE_CELLS`³ of them (0.8 m).
const COVERAGE_CELL_M: f64 = 0.2;
const COVERAGE_CELLS: usize = 4;

/// State of a wand run, as `GET /api/calibrations/wand` names it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    Idle,
    Collecting,
    Done,
    Failed,
}

/// One camera-frame observation of the wand marker.
#[derive(Clone, Copy, Debug)]
pub(super) struct WandObs {
    t_ns: i64,
    position_m: [f32; 3],
    sigma_m: [f32; 3],
}

/// A wand run: what it collects and how it ended.
#[derive(Debug)]
pub(super) struct WandRun {
    pub(super) state: RunState,
    pub(super) started_ns: i64,
    /// Aggregator time the collection ended (stop or cancel).
    pub(super) ended_ns: Option<i64>,
    pub(super) marker: Option<String>,
    pub(super) reference: Option<String>,
    pub(super) tracks: BTreeMap<String, Vec<WandObs>>,
    pub(super) total: usize,
    pub(super) dropped: usize,
    pub(super) error: Option<String>,
    pub(super) result: Option<Record>,
}

impl WandRun {
    pub(super) fn idle() -> Self {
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
pub(super) struct WandInput {
    pub(super) node: Arc<str>,
    pub(super) t_ns: i64,
    /// Name, position, σ and the instant the marker was seen (aggregator clock).
    pub(super) markers: Vec<(String, [f32; 3], [f32; 3], i64)>,
}

/// The collector: appends offered batches to the run while it collects.
pub(super) async fn collect(run: Arc<Mutex<WandRun>>, mut rx: mpsc::Receiver<WandInput>) {
    while let Some(input) = rx.recv().await {
        let mut run = lock(&run);
        if run.state != RunState::Collecting || input.t_ns < run.started_ns {
            continue;
        }
        let Some(marker) = run.marker.clone() else {
            continue;
        };
        for (name, position_m, sigma_m, seen_ns) in input.markers {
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
                    t_ns: seen_ns,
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

/// A wand run as `GET /api/calibrations/wand` shows it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct WandView {
    pub state: RunState,
    /// Seconds collected so far (or in all, once stopped).
    pub elapsed_s: f64,
    pub marker: Option<String>,
    pub reference: Option<String>,
    /// Per camera: observations another camera saw at about the same time, and coverage.
    pub cameras: Vec<WandCamera>,
    /// Observations dropped over the run's cap.
    pub dropped: usize,
    /// Why the solve failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The record the solve stored.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub result: Option<Record>,
}

/// One camera's progress in a wand run.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct WandCamera {
    pub name: String,
    pub observations: usize,
    /// Share of the shared volume's cells visited, 0 to 1.
    pub coverage: f64,
}

/// The run as `GET /api/calibrations/wand` shows it.
fn run_view(run: &WandRun) -> WandView {
    let end = match run.state {
        RunState::Collecting => now_ns(),
        _ => run.ended_ns.unwrap_or(run.started_ns),
    };
    let mut tracks = run.tracks.clone();
    for t in tracks.values_mut() {
        t.sort_by_key(|o| o.t_ns);
    }
    let cameras = progress(&tracks)
        .into_iter()
        .map(|c| WandCamera {
            name: c.name,
            observations: c.observations,
            coverage: c.coverage,
        })
        .collect();
    WandView {
        state: run.state,
        elapsed_s: if run.state == RunState::Idle {
            0.0
        } else {
            (end - run.started_ns).max(0) as f64 * 1e-9
        },
        marker: run.marker.clone(),
        reference: run.reference.clone(),
        cameras,
        dropped: run.dropped,
        error: run.error.clone(),
        result: run.result.clone(),
    }
}

/// The current (or last) run.
pub fn view(state: &AppState) -> WandView {
    run_view(&lock(&state.calibrations.run))
}

/// Starts a run tracking `marker` (the first marker of a connected node when `None`) against
/// `reference` (chosen at the stop when `None`); returns the run.
pub fn start(
    state: &AppState,
    b_marker: Option<String>,
    b_reference: Option<String>,
) -> Result<WandView, CalibrationError> {
    let nodes = state.registry.views(now_ns(), |_| None);
    let connected: Vec<&crate::registry::NodeView> = nodes.iter().filter(|n| n.connected).collect();
    let marker = match b_marker {
        Some(m) => {
            check_name("field `marker`", &m).map_err(CalibrationError::Invalid)?;
            if !connected.is_empty() && !connected.iter().any(|n| n.markers.contains(&m)) {
                return Err(CalibrationError::Invalid(format!(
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
            check_name("field `reference`", &r).map_err(CalibrationError::Invalid)?;
            if !nodes.iter().any(|n| n.name == r) {
                return Err(CalibrationError::Invalid(format!(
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
        return Err(CalibrationError::Conflict(
            "a wand run is collecting; stop or cancel it first".to_owned(),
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
    Ok(run_view(&run))
}

/// Cancels the run (collecting or not); returns the idle run.
pub fn cancel(state: &AppState) -> WandView {
    let mut run = lock(&state.calibrations.run);
    state.calibrations.set_collecting(false);
    *run = WandRun::idle();
    run_view(&run)
}

/// Ends collection and solves; the record is stored, not applied.
pub async fn stop(state: &AppState) -> Result<Record, CalibrationError> {
    let (tracks, marker, reference) = {
        let mut run = lock(&state.calibrations.run);
        if run.state != RunState::Collecting {
            return Err(CalibrationError::Conflict(
                "no wand run is collecting; start one first".to_owned(),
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
    let result = solve(state, tracks, &marker, reference).await;
    let mut run = lock(&state.calibrations.run);
    match result {
        Ok(rec) => {
            run.state = RunState::Done;
            run.result = Some(rec.clone());
            Ok(rec)
        }
        Err(e) => {
            run.state = RunState::Failed;
            run.error = Some(e.to_string());
            Err(e)
        }
    }
}

async fn solve(
    state: &AppState,
    tracks: BTreeMap<String, Vec<WandObs>>,
    marker: &str,
    reference: Option<String>,
) -> Result<Record, CalibrationError> {
    let stats = progress(&tracks);
    // Every connected node that tracks the marker must have seen it with another camera.
    let nodes = state.registry.views(now_ns(), |_| None);
    for n in nodes
        .iter()
        .filter(|n| n.connected && n.markers.iter().any(|m| m == marker))
    {
        if !stats.iter().any(|s| s.name == n.name && s.observations > 0) {
            return Err(CalibrationError::Unsolvable(format!(
                "camera {:?} never saw the marker {marker:?} while another camera did: wave it \
                 where that camera sees it too",
                n.name
            )));
        }
    }
    if stats.len() < 2 {
        return Err(CalibrationError::Unsolvable(format!(
            "too few cameras saw the marker {marker:?}: {} (need 2)",
            stats.len()
        )));
    }
    if let Some(s) = stats.iter().find(|s| s.observations < MIN_OBSERVATIONS) {
        return Err(CalibrationError::Unsolvable(format!(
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
        return Err(CalibrationError::Unsolvable(format!(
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
    // Poses, time offsets and lens corrections together (the observations are as the cameras
    // sent them: no correction of an earlier calibration is in them).
    let mut options = WandOptions {
        estimate_lens: true,
        ..WandOptions::new(&reference)
    };
    // A node that falls behind (a loaded host) skips frames, and a quarter of a run's
    // intervals were measured 100–300 ms on a loaded 2-core machine, where a track fit may
    // span no gap over 70 ms: up to four of the slowest camera's median frame intervals are
    // spanned, at most 150 ms (the fit's bias across that at the wand's speed is well under a
    // millimetre).
    if let Some(period_ns) = tracks.values().filter_map(|t| median_interval_ns(t)).max() {
        options.max_gap_ns = options.max_gap_ns.max((period_ns * 4).min(MAX_GAP_NS));
    }
    let cal = tokio::task::spawn_blocking(move || calibrate_wand(&observations, &options))
        .await
        .map_err(|e| CalibrationError::Internal(format!("wand solver panicked: {e}")))?
        .map_err(|e| CalibrationError::Unsolvable(e.to_string()))?;
    // The booth frame: through the reference camera's pose in use, else its own frame. The
    // wand sees neither the frame's scale (it holds the reference's depth scale at 1) nor the
    // reference's own latency; the reference's correction in use, when an earlier calibration
    // knew them (the demo's robot phase), carries both over.
    let booth_from_reference = state
        .booth_from_camera(&reference)
        .unwrap_or_else(Isometry3::identity);
    let reference_correction = state.correction_of(&reference);
    let cal = cal.scaled(reference_correction.lens.depth_scale);
    let poses = state.calibrations.poses();
    let new = NewRecord::from_wand(
        &cal,
        &reference,
        &booth_from_reference,
        reference_correction.latency_ns,
        poses,
        state.calibrations.corrections(),
    );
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

/// The median interval between a camera's successive observations, ns (`None` for fewer than
/// two).
fn median_interval_ns(track: &[WandObs]) -> Option<i64> {
    let mut d: Vec<i64> = track
        .windows(2)
        .map(|w| w[1].t_ns - w[0].t_ns)
        .filter(|d| *d > 0)
        .collect();
    d.sort_unstable();
    d.get(d.len() / 2).copied()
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
}
