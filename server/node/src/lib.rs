//! The boothcap capture node: a frame source, the tracker pipeline and the uplink to the
//! aggregator. Capture runs on its own thread (it is CPU-bound); the uplink is async.

pub mod backlog;
#[cfg(feature = "kinect")]
pub mod kinect;
pub mod pipe;
pub mod record;
pub mod replay;
pub mod source;
pub mod tls;
pub mod uplink;

use std::sync::Arc;

use boothcap_geometry::math::to_row_major;
use boothcap_protocol::{CameraInfo, Hello, check_name, protocol_version};
use boothcap_vision::MarkerSpec;
use thiserror::Error;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

pub use boothcap_capture::{Capture, CaptureConfig};
pub use replay::ReplaySource;
pub use source::{FrameSource, SourceError, SourceInfo};
pub use uplink::{UplinkConfig, UplinkStats};

/// Why a node could not start.
#[derive(Debug, Error)]
pub enum NodeError {
    #[error("{0}")]
    Source(#[from] SourceError),
    #[error("invalid node name: {0}")]
    Name(String),
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    #[error("no markers to track: pass --marker or use a source that suggests them")]
    NoMarkers,
}

/// Everything a node is configured with.
#[derive(Clone, Debug)]
pub struct NodeOptions {
    pub name: String,
    pub aggregator_url: String,
    pub token: Option<String>,
    /// `sim`, `sim:K`, `replay:PATH`, `pipe:CMD`, `kinect[:INDEX][:raw]` (see [`source::open`]).
    pub source: String,
    /// Cameras of the simulated booth for `sim:K` sources.
    pub sim_cameras: usize,
    /// Camera model of `sim` sources (`--camera-model`); `None` keeps the scenario's own.
    pub sim_camera_model: Option<boothcap_sim::CameraModel>,
    /// Markers to track; empty means the source's suggestion.
    pub markers: Vec<MarkerSpec>,
    pub capture: CaptureConfig,
    pub max_backlog: usize,
    /// Write every frame the source delivers to this (new or empty) folder, for `replay:`.
    pub record_frames: Option<std::path::PathBuf>,
    /// Keep the backlog of unacknowledged marker batches on disk here too.
    pub backlog_dir: Option<std::path::PathBuf>,
    /// PEM certificates trusted besides the webpki roots for a `wss://` aggregator (`--ca`).
    pub ca_pem: Option<std::path::PathBuf>,
}

impl NodeOptions {
    pub fn new(name: &str, aggregator_url: &str, source: &str) -> Self {
        Self {
            name: name.to_owned(),
            aggregator_url: aggregator_url.to_owned(),
            token: None,
            source: source.to_owned(),
            sim_cameras: 3,
            sim_camera_model: None,
            markers: Vec::new(),
            capture: CaptureConfig::default(),
            // Ten minutes of 30 fps frames.
            max_backlog: 18_000,
            record_frames: None,
            backlog_dir: None,
            ca_pem: None,
        }
    }
}

/// A running node's observable state.
#[derive(Debug, Clone)]
pub struct NodeHandle {
    pub stats: watch::Receiver<UplinkStats>,
}

/// Opens the source and runs capture and uplink until `shutdown` (or a finite source ends).
pub async fn run(options: NodeOptions, shutdown: CancellationToken) -> Result<(), NodeError> {
    let source = source::open_with_model(
        &options.source,
        options.sim_cameras,
        options.sim_camera_model,
    )?;
    run_with_source(options, source, shutdown, None).await
}

/// Like [`run`] with a source opened by the caller; `stats` receives the uplink's counters.
pub async fn run_with_source(
    options: NodeOptions,
    mut source: Box<dyn FrameSource>,
    shutdown: CancellationToken,
    stats: Option<watch::Sender<UplinkStats>>,
) -> Result<(), NodeError> {
    check_name("node name", &options.name).map_err(NodeError::Name)?;
    // A bad CA file is a start-up error, not a retry loop.
    let tls = tls::client_config(options.ca_pem.as_deref())?;
    let info = source.info();
    let markers = if options.markers.is_empty() {
        info.markers.clone()
    } else {
        options.markers.clone()
    };
    if markers.is_empty() {
        return Err(NodeError::NoMarkers);
    }
    // Sequence numbers are per run (boot id); a run starts at the node's start time in µs, so
    // they also keep increasing across restarts for an aggregator that predates boot ids.
    let (boot_id, first_seq) = backlog::run_identity(
        options.backlog_dir.as_deref(),
        (source::system_now_ns() / 1_000).max(1) as u64,
    );
    let mut capture = Capture::new(markers, info.intrinsics, options.capture.clone(), first_seq);
    let recorder = match &options.record_frames {
        Some(dir) if !info.depth_registered => {
            return Err(NodeError::Source(source::SourceError::Replay {
                path: dir.clone(),
                why: "recording frames of a depth camera not registered to colour is not \
                      supported yet"
                    .into(),
            }));
        }
        Some(dir) => Some(record::FrameRecorder::start(dir, &info.intrinsics)?),
        None => None,
    };
    if let Some(depth_camera) = info.depth_camera {
        capture = capture.with_depth_camera(depth_camera);
    }
    capture = capture
        .with_distortion(info.distortion)
        .with_readout(info.colour_readout_ns);
    let hello = Hello {
        protocol: protocol_version(),
        node: options.name.clone(),
        camera: CameraInfo {
            model: info.model.clone(),
            width: info.intrinsics.width,
            height: info.intrinsics.height,
            fx: info.intrinsics.fx,
            fy: info.intrinsics.fy,
            cx: info.intrinsics.cx,
            cy: info.intrinsics.cy,
            depth_registered: info.depth_registered,
        },
        markers: capture.marker_names(),
        booth_from_camera: info.booth_from_camera.as_ref().map(to_row_major),
        correction_hint: info
            .correction_hint
            .map(|c| boothcap_protocol::CorrectionHint {
                latency_ns: c.latency_ns,
                lens: c.lens.to_array(),
            }),
        boot_id: Some(boot_id),
    };
    let node_config = Arc::new(watch::channel(capture.node_config()).0);
    let mut pushed = node_config.subscribe();
    let (tx, rx) = mpsc::channel(256);
    let clock_source = source::system_now_ns;
    let offset_ns = source.now_ns() - clock_source();
    let clock: uplink::Clock = Arc::new(move || source::system_now_ns() + offset_ns);
    let stop = shutdown.clone();
    let name = options.name.clone();
    let capture_thread = std::thread::Builder::new()
        .name(format!("capture-{name}"))
        .spawn(move || {
            while !stop.is_cancelled() {
                // The uplink checked a pushed config before sharing it; apply it between frames.
                if pushed.has_changed().unwrap_or(false) {
                    let config = pushed.borrow_and_update().clone();
                    if let Err(e) = capture.apply(&config) {
                        tracing::warn!("node {name}: config not applied: {e}");
                    }
                }
                match source.next_frame() {
                    Ok(Some(frame)) => {
                        if let Some(r) = &recorder {
                            r.record(&frame);
                        }
                        for data in capture.process(&frame) {
                            if tx.blocking_send(data).is_err() {
                                return;
                            }
                        }
                    }
                    Ok(None) => return,
                    Err(e) => {
                        tracing::error!("node {name}: source failed: {e}");
                        return;
                    }
                }
            }
        })
        .map_err(|e| {
            NodeError::Source(SourceError::Spec {
                spec: options.source.clone(),
                why: format!("cannot start the capture thread: {e}"),
            })
        })?;
    let stats = stats.unwrap_or_else(|| watch::channel(UplinkStats::default()).0);
    let mut config = UplinkConfig::new(&options.aggregator_url);
    config.token = options.token.clone();
    config.max_backlog = options.max_backlog;
    config.backlog_dir = options.backlog_dir.clone();
    config.node_config = Some(node_config);
    config.tls = Some(tls);
    uplink::run(config, hello, clock, rx, shutdown.clone(), stats).await;
    shutdown.cancel();
    let _ = tokio::task::spawn_blocking(move || capture_thread.join()).await;
    Ok(())
}
