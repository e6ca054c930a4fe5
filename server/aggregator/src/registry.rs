//! The node registry: who is connected, how fast frames arrive, clock offsets, drops, previews.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;

use boothcap_geometry::math::{Isometry3, to_row_major};
use boothcap_protocol::{CameraInfo, NodeConfig};
use bytes::Bytes;
use serde::Serialize;
use tokio_util::sync::CancellationToken;

/// Window over which `fps` is measured, ns.
const FPS_WINDOW_NS: i64 = 2_000_000_000;
/// A node that has not seen its marker for this long is shown as not tracking, ns.
const TRACKING_TIMEOUT_NS: i64 = 1_000_000_000;

/// What the aggregator knows of one node.
#[derive(Debug)]
pub struct NodeEntry {
    pub name: String,
    pub connected: bool,
    pub conn_id: u64,
    pub cancel: CancellationToken,
    pub camera: CameraInfo,
    pub markers: Vec<String>,
    /// Pose announced by the node (simulator ground truth or its own calibration file).
    pub booth_from_camera_hint: Option<Isometry3<f64>>,
    /// Latency and lens correction announced with the pose (simulator ground truth).
    pub correction_hint: Option<boothcap_geometry::camera_correction::CameraCorrection>,
    pub clock_offset_ns: Option<i64>,
    pub rtt_ns: Option<i64>,
    arrivals_ns: VecDeque<i64>,
    pub latency_ms: f64,
    pub drops: u64,
    pub frames: u64,
    pub last_seq: Option<u64>,
    pub last_marker_ns: Option<i64>,
    pub last_seen_ns: i64,
    pub last_preview: Option<Bytes>,
    /// The tracking configuration the node last reported (its echo of a `Config`).
    pub config: Option<NodeConfig>,
    /// The boot id of the connected run (protocol 1.1), if the node sent one.
    pub boot_id: Option<String>,
    /// What was refused from this name (kept across reconnects).
    pub refused: Refused,
}

/// Counts of what the aggregator refused from a node name, for `/api/nodes` and the dashboard.
#[derive(Clone, Debug, Default, Serialize, utoipa::ToSchema)]
pub struct Refused {
    /// Marker batches whose sequence number jumped too far ahead (the connection was closed).
    pub seq: u64,
    /// Data messages whose capture time, mapped to aggregator time, was outside the window.
    pub time: u64,
    /// Pongs that would have moved the clock estimate too far, or overflowed.
    pub pongs: u64,
    /// The last refusal in words.
    pub last: Option<String>,
}

/// A node as `/api/nodes` shows it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct NodeView {
    pub name: String,
    pub connected: bool,
    pub fps: f64,
    pub latency_ms: f64,
    pub clock_offset_ms: Option<f64>,
    pub rtt_ms: Option<f64>,
    pub drops: u64,
    pub frames: u64,
    pub tracking: bool,
    /// The camera's model and intrinsics, as its hello gave them (`protocol::CameraInfo`).
    #[schema(value_type = Object)]
    pub camera: CameraInfo,
    pub markers: Vec<String>,
    pub booth_from_camera: Option<[[f64; 4]; 4]>,
    /// Whether the active calibration has a pose for this node (filled by `AppState::node_views`).
    pub calibrated: bool,
    /// Whether its observations have stopped agreeing with the other cameras'.
    pub moved: bool,
    /// Its median distance from the nearest other camera's view of a marker over the last
    /// second, metres (`null` when no other camera saw the same marker then).
    pub calibration_residual_m: Option<f64>,
    /// The camera's latency the active calibration takes out of its stamps (its wand time
    /// offset against the reference camera), ms; `null` while uncalibrated.
    pub calibration_latency_ms: Option<f64>,
    /// Standard deviation of `calibration_latency_ms` from the wand solve, ms (0 when not
    /// estimated, e.g. a calibration file without it).
    pub calibration_latency_sigma_ms: Option<f64>,
    /// What was refused from this node name (forged sequence numbers, capture times).
    pub refused: Refused,
}

/// All nodes, by name.
#[derive(Debug, Default)]
pub struct Registry {
    nodes: Mutex<BTreeMap<String, NodeEntry>>,
    next_conn: std::sync::atomic::AtomicU64,
}

impl Registry {
    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, NodeEntry>> {
        // A panic while holding this lock would be a bug elsewhere; the map itself stays valid.
        self.nodes.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Registers a connection; a previous connection of the same name is cancelled (it is
    /// presumed dead: a node reconnects after a cut faster than TCP notices the old socket).
    /// A new name when `max_names` are known takes the place of the disconnected node seen
    /// longest ago (returned, to free what else is kept of it); with every one connected, it is
    /// refused.
    #[allow(clippy::too_many_arguments)]
    pub fn connect(
        &self,
        name: &str,
        camera: CameraInfo,
        markers: Vec<String>,
        hint: Option<Isometry3<f64>>,
        boot_id: Option<&str>,
        now_ns: i64,
        max_names: usize,
    ) -> Result<(u64, CancellationToken, Option<String>), String> {
        let conn_id = self
            .next_conn
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let cancel = CancellationToken::new();
        let mut nodes = self.lock();
        let mut evicted = None;
        if !nodes.contains_key(name) && nodes.len() >= max_names {
            let oldest = nodes
                .values()
                .filter(|n| !n.connected)
                .min_by_key(|n| n.last_seen_ns)
                .map(|n| n.name.clone());
            match oldest {
                Some(old) => {
                    nodes.remove(&old);
                    evicted = Some(old);
                }
                None => {
                    return Err(format!(
                        "{max_names} nodes are connected, the most this aggregator keeps \
                         (--max-nodes)"
                    ));
                }
            }
        }
        let previous = nodes.remove(name);
        if let Some(prev) = &previous {
            prev.cancel.cancel();
        }
        // The last sequence number counts drops within a run only: another run (or a 1.0 node's
        // restart) starts numbering elsewhere.
        let (drops, frames, last_seq, refused) = previous
            .map(|p| {
                let same_run = p.boot_id.is_some() && p.boot_id.as_deref() == boot_id;
                (
                    p.drops,
                    p.frames,
                    p.last_seq.filter(|_| same_run),
                    p.refused,
                )
            })
            .unwrap_or_default();
        nodes.insert(
            name.to_owned(),
            NodeEntry {
                name: name.to_owned(),
                connected: true,
                conn_id,
                cancel: cancel.clone(),
                camera,
                markers,
                booth_from_camera_hint: hint,
                correction_hint: None,
                clock_offset_ns: None,
                rtt_ns: None,
                arrivals_ns: VecDeque::new(),
                latency_ms: 0.0,
                drops,
                frames,
                last_seq,
                last_marker_ns: None,
                last_seen_ns: now_ns,
                last_preview: None,
                config: None,
                boot_id: boot_id.map(str::to_owned),
                refused,
            },
        );
        Ok((conn_id, cancel, evicted))
    }

    /// Marks a connection closed, unless a newer one of the same name has taken over. Its
    /// preview is freed at once (the dashboard shows a disconnected camera without one).
    pub fn disconnect(&self, name: &str, conn_id: u64, now_ns: i64) {
        if let Some(n) = self.lock().get_mut(name).filter(|n| n.conn_id == conn_id) {
            n.connected = false;
            n.last_seen_ns = now_ns;
            n.last_preview = None;
            n.arrivals_ns = VecDeque::new();
        }
    }

    /// Forgets nodes disconnected for longer than `after_ns`; returns their names.
    pub fn forget_stale(&self, now_ns: i64, after_ns: i64) -> Vec<String> {
        let mut nodes = self.lock();
        let stale: Vec<String> = nodes
            .values()
            .filter(|n| !n.connected && now_ns.saturating_sub(n.last_seen_ns) > after_ns)
            .map(|n| n.name.clone())
            .collect();
        for name in &stale {
            nodes.remove(name);
        }
        stale
    }

    /// How many names are known (connected or remembered).
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.lock().is_empty()
    }

    /// Runs `f` on the node's entry if `conn_id` is still its current connection.
    pub fn with<R>(
        &self,
        name: &str,
        conn_id: u64,
        f: impl FnOnce(&mut NodeEntry) -> R,
    ) -> Option<R> {
        let mut nodes = self.lock();
        let n = nodes.get_mut(name)?;
        (n.conn_id == conn_id).then(|| f(n))
    }

    /// Notes a marker batch that arrived at `now_ns`, captured at `t_capture_agg_ns`.
    pub fn frame(
        &self,
        name: &str,
        conn_id: u64,
        seq: u64,
        t_capture_agg_ns: Option<i64>,
        saw_marker: bool,
        now_ns: i64,
    ) {
        self.with(name, conn_id, |n| {
            n.frames += 1;
            n.last_seen_ns = now_ns;
            if let Some(last) = n.last_seq.filter(|last| seq > last.saturating_add(1)) {
                n.drops = n.drops.saturating_add(seq - last - 1);
            }
            n.last_seq = Some(n.last_seq.map_or(seq, |l| l.max(seq)));
            n.arrivals_ns.push_back(now_ns);
            while n
                .arrivals_ns
                .front()
                .is_some_and(|t| now_ns - t > FPS_WINDOW_NS)
            {
                n.arrivals_ns.pop_front();
            }
            if let Some(t) = t_capture_agg_ns {
                let latency_ms = (now_ns - t) as f64 * 1e-6;
                // A short exponential average: steady to read, quick to show a change.
                n.latency_ms += 0.1 * (latency_ms - n.latency_ms);
            }
            if saw_marker {
                n.last_marker_ns = Some(now_ns);
            }
        });
    }

    /// Snapshot of every node for the API; `pose` gives the pose in use for a node.
    pub fn views(
        &self,
        now_ns: i64,
        pose: impl Fn(&NodeEntry) -> Option<Isometry3<f64>>,
    ) -> Vec<NodeView> {
        self.lock()
            .values()
            .map(|n| {
                let in_window = n
                    .arrivals_ns
                    .iter()
                    .filter(|t| now_ns - **t <= FPS_WINDOW_NS)
                    .count();
                let span_ns =
                    FPS_WINDOW_NS.min(now_ns - n.arrivals_ns.front().copied().unwrap_or(now_ns));
                let fps = if n.connected && in_window > 1 && span_ns > 0 {
                    // Frames per second over the window, counting intervals between arrivals.
                    (in_window - 1) as f64 / (span_ns as f64 * 1e-9)
                } else {
                    0.0
                };
                NodeView {
                    name: n.name.clone(),
                    connected: n.connected,
                    fps: (fps * 10.0).round() / 10.0,
                    latency_ms: (n.latency_ms * 100.0).round() / 100.0,
                    clock_offset_ms: n.clock_offset_ns.map(|o| o as f64 * 1e-6),
                    rtt_ms: n.rtt_ns.map(|o| o as f64 * 1e-6),
                    drops: n.drops,
                    frames: n.frames,
                    tracking: n.connected
                        && n.last_marker_ns
                            .is_some_and(|t| now_ns - t <= TRACKING_TIMEOUT_NS),
                    camera: n.camera.clone(),
                    markers: n.markers.clone(),
                    booth_from_camera: pose(n).map(|p| to_row_major(&p)),
                    calibrated: false,
                    moved: false,
                    calibration_residual_m: None,
                    calibration_latency_ms: None,
                    calibration_latency_sigma_ms: None,
                    refused: n.refused.clone(),
                }
            })
            .collect()
    }

    /// The pose hint of a node, if connected with one.
    /// Every node's name, connection state and last reported configuration.
    pub fn configs(&self) -> Vec<(String, bool, Option<NodeConfig>)> {
        self.lock()
            .values()
            .map(|n| (n.name.clone(), n.connected, n.config.clone()))
            .collect()
    }

    pub fn hint(&self, name: &str) -> Option<Isometry3<f64>> {
        self.lock().get(name).and_then(|n| n.booth_from_camera_hint)
    }

    /// The latency and lens correction a node announced with its pose hint, if any.
    pub fn correction_hint(
        &self,
        name: &str,
    ) -> Option<boothcap_geometry::camera_correction::CameraCorrection> {
        self.lock().get(name).and_then(|n| n.correction_hint)
    }

    /// Names of the nodes connected now.
    pub fn connected(&self) -> Vec<String> {
        self.lock()
            .values()
            .filter(|n| n.connected)
            .map(|n| n.name.clone())
            .collect()
    }

    /// Cancels every connection (shutdown).
    pub fn cancel_all(&self) {
        for n in self.lock().values() {
            n.cancel.cancel();
        }
    }
}

impl Registry {
    /// The latest preview JPEG of a node.
    pub fn preview(&self, name: &str) -> Option<Bytes> {
        self.lock().get(name).and_then(|n| n.last_preview.clone())
    }
}
