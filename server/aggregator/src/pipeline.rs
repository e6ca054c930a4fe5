//! The live fusion task: booth-frame observations in, fused samples out to live clients and,
//! during a recording, to storage.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use boothcap_geometry::camera_correction::CameraCorrection;
use boothcap_geometry::fusion::{FusedSample, Fuser, Observation};
use boothcap_geometry::math::{Isometry3, Point3, Vector3};
use boothcap_protocol::MarkerSample;
use tokio::sync::{mpsc, oneshot};

use crate::storage::WriteOp;
use crate::{AppState, now_ns};

/// Input of the fusion task.
#[derive(Debug)]
pub enum FusionInput {
    /// One camera frame, in aggregator time, with its observations in the booth frame.
    Frame {
        node: Arc<str>,
        t_ns: i64,
        observations: Vec<Observation>,
        /// Whether the frame detected the trigger marker (with or without depth).
        trigger_seen: bool,
    },
    /// Answer once every sample up to `until_ns` has been emitted and queued for storage.
    Drain {
        until_ns: i64,
        done: oneshot::Sender<()>,
    },
}

/// Turns a node's marker samples (camera frame, stamped `t_ns` in aggregator time) into
/// booth-frame observations through the camera's calibrated `correction` (latency and lens) and
/// pose; samples without depth are skipped, and so is everything from a camera with no pose yet.
pub fn to_booth(
    node: &str,
    t_ns: i64,
    markers: &[MarkerSample],
    booth_from_camera: Option<&Isometry3<f64>>,
    correction: &CameraCorrection,
) -> Vec<Observation> {
    let Some(pose) = booth_from_camera else {
        return Vec::new();
    };
    markers
        .iter()
        .filter(|m| m.has_position())
        .map(|m| {
            let [x, y, z] = m.position_m.map(f64::from);
            let [sx, sy, sz] = m.sigma_m.map(f64::from);
            correction.observation(
                node,
                &m.name,
                // When the ball was seen: its row's instant under a rolling shutter.
                m.t_seen_ns(t_ns),
                Point3::new(x, y, z),
                Vector3::new(sx, sy, sz),
                pose,
            )
        })
        .collect()
}

/// The poses and corrections a session was recorded with, from its stored calibration JSON
/// (a session stored before temporal calibration has no corrections: none are applied).
pub fn session_cameras(json: Option<&str>) -> BTreeMap<String, (Isometry3<f64>, CameraCorrection)> {
    let Some(v) = json.and_then(|j| serde_json::from_str::<serde_json::Value>(j).ok()) else {
        return BTreeMap::new();
    };
    let corrections: BTreeMap<String, CameraCorrection> = v
        .get("corrections")
        .cloned()
        .and_then(|c| serde_json::from_value(c).ok())
        .unwrap_or_default();
    v.get("cameras")
        .cloned()
        .and_then(|c| serde_json::from_value::<BTreeMap<String, [[f64; 4]; 4]>>(c).ok())
        .unwrap_or_default()
        .into_iter()
        .filter_map(|(name, m)| {
            let pose = boothcap_geometry::math::from_row_major(&m)?;
            let correction = corrections.get(&name).copied().unwrap_or_default();
            Some((name, (pose, correction)))
        })
        .collect()
}

/// The JSON text of a fused sample on `/ws/live`.
pub fn sample_json(s: &FusedSample) -> String {
    let mut v = serde_json::json!({
        "type": "sample",
        "t_ns": s.t_ns,
        "target": s.target,
        "x_m": s.position_m.x,
        "y_m": s.position_m.y,
        "z_m": s.position_m.z,
        "speed_mps": s.speed_mps(),
        "views": s.views,
        "residual_m": s.residual_m,
        "predicted": s.predicted,
    });
    if let Some(q) = s.orientation {
        v["q"] = serde_json::json!([q.w, q.i, q.j, q.k]);
    }
    v.to_string()
}

/// Each camera's frame period, estimated from its frame times, to say how far past its latest
/// frame it has certainly delivered everything: the next frame cannot be captured before about
/// one period later. Telling the fuser so lets a grid time go out as soon as no camera can still
/// send something before it, instead of waiting for every camera's first frame after it (up to a
/// whole period, 33 ms at 30 fps, with unsynchronised cameras). A frame that comes much earlier
/// than its period says is late for live fusion only; it is stored raw like every frame and
/// used when the session is re-fused at its stop.
#[derive(Debug, Default)]
struct FramePeriods {
    by_node: std::collections::HashMap<Arc<str>, NodePeriod>,
}

/// Frame intervals kept per node for the period estimate.
const PERIOD_WINDOW: usize = 15;

#[derive(Debug, Default)]
struct NodePeriod {
    last_t_ns: Option<i64>,
    /// The latest frame intervals, ns, oldest first.
    intervals_ns: std::collections::VecDeque<i64>,
}

impl FramePeriods {
    /// How far past `t_ns` the node's watermark may go.
    fn lead_ns(&mut self, node: &Arc<str>, t_ns: i64) -> i64 {
        let entry = self.by_node.entry(node.clone()).or_default();
        if let Some(last) = entry.last_t_ns {
            let dt = t_ns - last;
            if dt > 0 && dt < 1_000_000_000 {
                if entry.intervals_ns.len() == PERIOD_WINDOW {
                    entry.intervals_ns.pop_front();
                }
                entry.intervals_ns.push_back(dt);
            }
        }
        entry.last_t_ns = Some(entry.last_t_ns.map_or(t_ns, |l| l.max(t_ns)));
        // The median of the recent intervals: capture jitter makes single intervals short (a
        // late frame, then one on time) and dropped frames make them long; neither moves it.
        let mut sorted: Vec<i64> = entry.intervals_ns.iter().copied().collect();
        if sorted.is_empty() {
            return 0;
        }
        sorted.sort_unstable();
        let period_ns = sorted[sorted.len() / 2];
        // Three quarters of a period leaves room for capture jitter; never more than 50 ms.
        (period_ns * 3 / 4).min(50_000_000)
    }
}

/// Runs until the input channel closes.
pub async fn fusion_task(state: AppState, mut rx: mpsc::Receiver<FusionInput>) {
    let mut fuser = Fuser::new(state.config.fusion.clone());
    let mut tools = state.tools.stage();
    let mut periods = FramePeriods::default();
    let mut spray = crate::spray::LiveSpray::default();
    let max_wait_ns = state.config.fusion.max_wait_ns;
    let mut drains: Vec<(i64, i64, oneshot::Sender<()>)> = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_millis(5));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            input = rx.recv() => match input {
                Some(FusionInput::Frame { node, t_ns, observations, trigger_seen }) => {
                    let now = now_ns();
                    let recording = state.sessions.recording();
                    let out = spray.frame(recording, t_ns, trigger_seen);
                    publish_spray(&state, &spray, out).await;
                    state.calibrations.observe(&observations);
                    for o in observations {
                        fuser.push(o);
                    }
                    let lead_ns = periods.lead_ns(&node, t_ns);
                    fuser.watermark(&node, t_ns + lead_ns, now);
                    let out = fuser.advance(now);
                    route(&state, &mut tools, out).await;
                }
                Some(FusionInput::Drain { until_ns, done }) => {
                    drains.push((until_ns, now_ns() + max_wait_ns + 20_000_000, done));
                }
                None => break,
            },
            _ = tick.tick() => {
                let now = now_ns();
                let out = fuser.advance(now);
                route(&state, &mut tools, out).await;
            }
        }
        if !drains.is_empty() {
            let now = now_ns();
            let mut keep = Vec::new();
            for (until_ns, deadline, done) in drains.drain(..) {
                let passed = fuser.next_tick_ns().is_none_or(|t| t > until_ns);
                if passed || now >= deadline {
                    if !passed {
                        let out = fuser.flush(until_ns);
                        route(&state, &mut tools, out).await;
                    }
                    let _ = done.send(());
                } else {
                    keep.push((until_ns, deadline, done));
                }
            }
            drains = keep;
        }
    }
}

/// Tells `/ws/live` of spray state changes and queues a recording's live trigger events for
/// storage (behind its samples, so a stop's flush commits them before the final derivation
/// replaces them).
async fn publish_spray(
    state: &AppState,
    spray: &crate::spray::LiveSpray,
    out: crate::spray::SprayOutput,
) {
    if !out.changes.is_empty() {
        let (on, t_ns) = spray.state();
        state.live.spray(crate::spray::spray_json(on, t_ns));
    }
    for (session_id, t_ns, on) in out.events {
        tracing::info!(
            "session {session_id}: {} (trigger, live)",
            crate::spray::kind(on)
        );
        let _ = state
            .writer
            .send(WriteOp::TriggerEvent {
                session_id,
                t_ns,
                kind: crate::spray::kind(on),
            })
            .await;
    }
}

async fn route(
    state: &AppState,
    tools: &mut crate::tools::ToolsStage,
    mut samples: Vec<FusedSample>,
) {
    if samples.is_empty() {
        return;
    }
    state.calibrations.fused(&samples);
    // Each defined tool's pose joins its tick's marker samples.
    tools.run(&state.tools, &mut samples);
    for s in &samples {
        state.live.event(sample_json(s));
    }
    let recording = state.sessions.recording();
    if let Some(rec) = recording {
        let mine: Vec<FusedSample> = samples.into_iter().filter(|s| rec.covers(s.t_ns)).collect();
        if !mine.is_empty() {
            // Awaiting here (not dropping) is deliberate: a recording's samples are never dropped.
            let _ = state
                .writer
                .send(WriteOp::Samples {
                    session_id: rec.session_id,
                    samples: mine,
                })
                .await;
        }
    }
}

/// Re-fuses a session from its raw observations with the offline smoother and the poses and
/// corrections it was recorded with, replacing its fused samples; returns how many samples it now has.
pub async fn refuse(state: &AppState, session_id: i64) -> Result<usize, crate::StorageError> {
    let Some(session) = state.storage.session(session_id).await? else {
        return Ok(0);
    };
    let cameras = session_cameras(
        state
            .storage
            .session_calibration(session_id)
            .await?
            .as_deref(),
    );
    let raw = state.storage.raw_observations(session_id).await?;
    let config = state.config.fusion.clone();
    let start_ns = session.started_at_ns;
    let stop_ns = session.stopped_at_ns.unwrap_or(i64::MAX);
    let smoothed = tokio::task::spawn_blocking(move || {
        // Only what lies in the session's span: one observation far outside it (a node's clock
        // gone wrong) would make the smoother's time grid, and its memory, span the gap.
        let observations: Vec<Observation> = raw
            .iter()
            .filter(|r| r.t_ns >= start_ns && r.t_ns <= stop_ns)
            .filter_map(|r| {
                let (pose, correction) = cameras.get(&r.node)?;
                let [x, y, z] = r.position_m;
                let [sx, sy, sz] = r.sigma_m;
                Some(correction.observation(
                    &r.node,
                    &r.marker,
                    r.t_ns,
                    Point3::new(x, y, z),
                    Vector3::new(sx, sy, sz),
                    pose,
                ))
            })
            .collect();
        boothcap_geometry::smoother::smooth(&observations, &config)
            .into_iter()
            .filter(|s| s.t_ns >= start_ns && s.t_ns <= stop_ns)
            .collect::<Vec<_>>()
    })
    .await
    .unwrap_or_default();
    if smoothed.is_empty() {
        // Nothing to re-fuse from (no raw data or no poses): keep the live samples.
        return Ok(0);
    }
    let mut smoothed = smoothed;
    crate::tools::add_to_refused(&state.tools, &mut smoothed);
    state.storage.replace_samples(session_id, &smoothed).await?;
    Ok(smoothed.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn period_estimate_ignores_jitter_and_dropped_frames() {
        let mut periods = FramePeriods::default();
        let node: Arc<str> = Arc::from("cam1");
        let period_ns = 33_333_333;
        let mut lead = 0;
        for k in 0..60i64 {
            // Every fifth frame 12 ms late (so the next interval is 12 ms short), and every
            // seventh frame dropped.
            if k % 7 == 6 {
                continue;
            }
            let jitter_ns = if k % 5 == 0 { 12_000_000 } else { 0 };
            lead = periods.lead_ns(&node, k * period_ns + jitter_ns);
        }
        assert_eq!(lead, period_ns * 3 / 4, "the lead follows the true period");
        // A faster camera is followed once most of the window says so.
        let fast: Arc<str> = Arc::from("cam2");
        for k in 0..20i64 {
            lead = periods.lead_ns(&fast, k * 16_666_667);
        }
        assert_eq!(lead, 16_666_667 * 3 / 4);
    }
}
