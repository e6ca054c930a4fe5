//! The boothcap aggregator: ingest from capture nodes, clock sync, booth-frame transforms,
//! fusion, sessions in SQLite, the REST API, the live WebSocket and the embedded dashboard.
//!
//! Built as `app(state) -> Router` for tests and `run(config, listener, shutdown)` for the binary.

pub mod access;
pub mod auth;
pub mod bench;
pub mod calibration;
pub mod clock;
pub mod cors;
pub mod error;
pub mod events;
pub mod export;
pub mod guard;
pub mod http;
pub mod ingest;
pub mod live;
pub mod maintenance;
pub mod markers;
pub mod meshes;
pub mod moved;
pub mod pipeline;
pub mod program_export;
pub mod registry;
pub mod robot_check;
pub mod sample_blocks;
pub mod serve;
pub mod sessions;
pub mod spray;
pub mod stats;
pub mod storage;
pub mod tls;
pub mod tools;
pub mod web;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use boothcap_geometry::camera_correction::CameraCorrection;
use boothcap_geometry::fusion::FusionConfig;
use boothcap_geometry::math::Isometry3;
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

pub use http::app;
pub use sessions::Recording;
pub use storage::{Storage, StorageError};

/// Nanoseconds since the Unix epoch on the aggregator's clock, the time base of fusion.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Why the aggregator could not start or stopped with an error.
#[derive(Debug, Error)]
pub enum AggregatorError {
    #[error(transparent)]
    Storage(#[from] StorageError),
    #[error("--token: {0}")]
    BadToken(String),
    #[error(
        "refusing to listen on {0} without a token: set --token or BOOTHCAP_TOKEN, or create one \
         with `boothcap token create`"
    )]
    TokenRequired(SocketAddr),
    #[error("start-up: {0}")]
    Startup(#[source] calibration::CalibrationError),
    #[error("calibration file {path}: {why}")]
    Calibration { path: String, why: String },
    #[error(transparent)]
    Tls(#[from] tls::TlsError),
    #[error("{0}")]
    Cors(String),
    #[error("server error: {0}")]
    Io(#[from] std::io::Error),
}

/// Everything the aggregator is configured with.
#[derive(Clone, Debug)]
pub struct Config {
    pub data_dir: PathBuf,
    /// Bearer token for `/api` and `/ws`; required off loopback.
    pub token: Option<String>,
    /// Serve the dashboard from this folder instead of the embedded copy (for editing).
    pub web_dir: Option<PathBuf>,
    /// JSON file `{"cameras": {"<node>": [[4×4 row-major booth_from_camera]]}}`.
    pub calibration_file: Option<PathBuf>,
    pub fusion: FusionConfig,
    /// Maximum data messages per second per node before its connection is closed.
    pub max_node_rate_hz: f64,
    /// Delete stopped and interrupted sessions that ended more than this many days ago.
    pub retention_days: Option<f64>,
    /// Warn (log and `/healthz`) when the data dir's disk has less free space than this, MB.
    pub low_disk_mb: u64,
    /// Use the poses nodes announce in their hello for nodes the calibration does not cover.
    pub pose_hints: bool,
    /// Start with no camera poses, ignoring the data dir's active calibration (`--uncalibrated`).
    pub uncalibrated: bool,
    /// Stored and applied at start-up unless the active calibration already covers its cameras
    /// (the demo's start-up wand phase).
    pub initial_calibration: Option<calibration::NewRecord>,
    /// Set while a wand run collects (the demo's simulated painter waves the wand then).
    pub wand_signal: Option<Arc<std::sync::atomic::AtomicBool>>,
    /// Tools (rigid bodies) defined at start-up (`--tool`), stored over any of the same name.
    pub tools: Vec<boothcap_geometry::rigid_body::ToolDefinition>,
    /// Serve HTTPS and WSS with this certificate and key (`--tls-cert`, `--tls-key`).
    pub tls: Option<tls::TlsFiles>,
    /// Origins allowed by CORS (`--cors-origin`); empty: no CORS headers at all.
    pub cors_origins: Vec<String>,
    /// The robot models' folder (`--robots-dir`): URDFs and UR YAML files.
    pub robots_dir: PathBuf,
    /// The robot cell a robot check uses when the request names none (the demo sets one).
    pub robot_cell: Option<robot_check::CellDefaults>,
    /// How far a marker batch's sequence number may run ahead of the last one accepted from the
    /// same node run, beyond `max_node_rate_hz` times the seconds since (`--max-seq-jump`);
    /// further is refused as forged and the connection closed.
    pub max_seq_jump: u64,
    /// Capture times (and pong times) mapped to aggregator time may be at most this far ahead of
    /// its clock, seconds (`--clock-tolerance-s`); later ones are refused and counted.
    pub clock_tolerance_s: f64,
    /// Capture times older than this are refused and counted, seconds (`--max-capture-age-s`);
    /// it must cover a node's backlog resent after an outage.
    pub max_capture_age_s: f64,
    /// Most node names known at once (`--max-nodes`): a new name past it replaces the node
    /// disconnected longest ago, or is refused while all are connected.
    pub max_nodes: usize,
    /// Forget a disconnected node (its status, preview and cloud) after this many seconds
    /// (`--forget-nodes-after-s`).
    pub forget_nodes_after_s: f64,
    /// Most `/ws/live` clients at once (`--max-live-clients`); more get 503.
    pub max_live_clients: usize,
    /// Most rows an export's resampling may make (`--max-resampled-rows`): targets × span ×
    /// `resample_hz`; more is refused with 400 before any row is made.
    pub max_resampled_rows: u64,
    /// Host names (or addresses) this aggregator is reached by besides loopback and its listen
    /// address (`--public-name`); a request naming another `Host` is refused (DNS rebinding).
    pub public_names: Vec<String>,
    /// The address the server listens on; [`Server::bind`] fills it in from the listener.
    pub listen_addr: Option<SocketAddr>,
    /// A connection must send a request's headers within this many seconds of opening or of
    /// its previous response, else it is closed (`--header-timeout-s`).
    pub header_timeout_s: f64,
    /// A connection with no byte read or written for this many seconds while no request is in
    /// hand (WebSockets included), or a request body stalled that long, is closed
    /// (`--idle-timeout-s`).
    pub idle_timeout_s: f64,
    /// Most open connections (`--max-connections`), kept below the file limit: past it the
    /// oldest connection that has not sent a request yet is closed, or the new one is.
    pub max_connections: usize,
}

impl Config {
    pub fn new(data_dir: PathBuf) -> Self {
        Self {
            data_dir,
            token: None,
            web_dir: None,
            calibration_file: None,
            fusion: FusionConfig::default(),
            max_node_rate_hz: 400.0,
            retention_days: None,
            low_disk_mb: 1024,
            pose_hints: true,
            uncalibrated: false,
            initial_calibration: None,
            wand_signal: None,
            tools: Vec::new(),
            tls: None,
            cors_origins: Vec::new(),
            robots_dir: robot_check::default_robots_dir(),
            robot_cell: None,
            max_seq_jump: 100_000,
            clock_tolerance_s: 5.0,
            max_capture_age_s: 86_400.0,
            max_nodes: 64,
            forget_nodes_after_s: 600.0,
            max_live_clients: 32,
            max_resampled_rows: export::DEFAULT_MAX_RESAMPLED_ROWS,
            public_names: Vec::new(),
            listen_addr: None,
            header_timeout_s: 10.0,
            idle_timeout_s: 60.0,
            max_connections: 512,
        }
    }
}

/// Shared state of a running aggregator.
#[derive(Clone, Debug)]
pub struct AppState(pub Arc<Inner>);

#[derive(Debug)]
pub struct Inner {
    pub config: Config,
    pub storage: Storage,
    pub writer: mpsc::Sender<storage::WriteOp>,
    pub registry: registry::Registry,
    /// The active calibration's poses, wand runs, robot points, moved-camera flags.
    pub calibrations: calibration::Calibrations,
    /// The running recording and the sessions a crash interrupted.
    pub sessions: sessions::Sessions,
    pub fusion: mpsc::Sender<pipeline::FusionInput>,
    pub live: live::LiveHub,
    pub shutdown: CancellationToken,
    pub health: Arc<maintenance::Health>,
    /// The marker list pushed to every node (`/api/markers`).
    pub markers: markers::MarkerConfig,
    /// Tools (rigid bodies): definitions, pivot runs.
    pub tools: tools::ToolsState,
    /// Dashboard logins and the failed-login limiter.
    pub access: access::Access,
}

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// The pose used for a node: a calibration first, the node's own hint second.
    pub fn booth_from_camera(&self, node: &str) -> Option<Isometry3<f64>> {
        self.calibrations.pose(node).or_else(|| {
            self.config
                .pose_hints
                .then(|| self.registry.hint(node))
                .flatten()
        })
    }

    /// What ingest takes out of `node`'s measurements before its pose: the active calibration's
    /// latency and lens correction when the calibration places the node, the node's announced
    /// correction while its pose hint is used, none otherwise.
    pub fn correction_of(&self, node: &str) -> CameraCorrection {
        if self.calibrations.pose(node).is_some() {
            return self.calibrations.correction(node);
        }
        if !self.config.pose_hints || self.registry.hint(node).is_none() {
            return CameraCorrection::NONE;
        }
        self.registry
            .correction_hint(node)
            .unwrap_or(CameraCorrection::NONE)
    }

    /// The pose used for a registry entry (for use inside registry callbacks, which hold its lock).
    pub fn pose_of(&self, entry: &registry::NodeEntry) -> Option<Isometry3<f64>> {
        self.calibrations.pose(&entry.name).or(entry
            .booth_from_camera_hint
            .filter(|_| self.config.pose_hints))
    }

    /// Installs `booth_from_camera` poses (e.g. from a simulator that knows them).
    pub fn set_calibration(&self, poses: BTreeMap<String, Isometry3<f64>>) {
        self.calibrations.set_poses(poses);
    }
}

fn load_calibration(
    path: &std::path::Path,
) -> Result<calibration::CalibrationFile, AggregatorError> {
    let err = |why: String| AggregatorError::Calibration {
        path: path.display().to_string(),
        why,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    calibration::CalibrationFile::parse(&text).map_err(err)
}

/// Running background tasks of an aggregator.
#[derive(Debug)]
pub struct Tasks {
    fusion: tokio::task::JoinHandle<()>,
    writer: tokio::task::JoinHandle<()>,
    ticker: tokio::task::JoinHandle<()>,
    maintenance: tokio::task::JoinHandle<()>,
}

/// Opens storage, recovers interrupted sessions and starts the background tasks.
pub async fn start(
    config: Config,
    shutdown: CancellationToken,
) -> Result<(AppState, Tasks), AggregatorError> {
    cors::layer(&config.cors_origins).map_err(AggregatorError::Cors)?;
    let calibration_file = match &config.calibration_file {
        Some(path) => Some(load_calibration(path)?),
        None => None,
    };
    let storage = Storage::open(&config.data_dir).await?;
    let recovered = storage.recover_interrupted().await?;
    for tool in &config.tools {
        storage.put_tool(tool).await?;
    }
    let tools = tools::ToolsState::new(storage.tools().await?);
    let started_ns = now_ns();
    if !recovered.is_empty() {
        tracing::warn!(
            "marked {} session(s) interrupted by a crash as 'interrupted': {:?}; data the nodes \
             still hold from before now joins them",
            recovered.len(),
            recovered.iter().map(|(id, _)| id).collect::<Vec<_>>()
        );
    }
    let backfill = recovered
        .iter()
        .map(|&(session_id, start_ns)| Recording {
            session_id,
            start_ns,
            stop_ns: Some(started_ns),
        })
        .collect();
    let health = Arc::new(maintenance::Health::default());
    let (writer, writer_task) = storage.spawn_writer(8192, health.clone());
    let (fusion_tx, fusion_rx) = mpsc::channel(4096);
    let state = AppState(Arc::new(Inner {
        fusion: fusion_tx,
        config: config.clone(),
        storage,
        writer,
        registry: registry::Registry::default(),
        calibrations: calibration::Calibrations::start(config.wand_signal.clone()),
        sessions: sessions::Sessions::new(backfill),
        live: live::LiveHub::new(),
        shutdown: shutdown.clone(),
        health,
        markers: markers::MarkerConfig::load(&config.data_dir),
        tools,
        access: access::Access::default(),
    }));
    calibration::restore(
        &state,
        calibration_file,
        config.initial_calibration.clone(),
        config.uncalibrated,
    )
    .await?;
    let fusion = tokio::spawn(pipeline::fusion_task(state.clone(), fusion_rx));
    let ticker = tokio::spawn(live::node_ticker(state.clone()));
    if let Some(days) = config.retention_days {
        maintenance::retention(&state, days).await;
    }
    let maintenance = tokio::spawn(maintenance::run(state.clone()));
    Ok((
        state,
        Tasks {
            fusion,
            writer: writer_task,
            ticker,
            maintenance,
        },
    ))
}

/// Serves until `shutdown`, then stops a running recording cleanly and flushes storage.
pub async fn run(
    config: Config,
    listener: TcpListener,
    shutdown: CancellationToken,
) -> Result<(), AggregatorError> {
    Server::bind(config, listener, shutdown)
        .await?
        .serve()
        .await
}

/// The socket an aggregator serves on: plain HTTP, or TLS-terminated.
#[derive(Debug)]
enum Listening {
    Plain(TcpListener),
    Tls(tls::TlsListener),
}

/// A started aggregator (storage open, tasks running) that is about to serve: [`run`] in two
/// steps, so an in-process test can reach its state (e.g. its storage) while it serves.
#[derive(Debug)]
pub struct Server {
    state: AppState,
    tasks: Tasks,
    listening: Listening,
    addr: SocketAddr,
    shutdown: CancellationToken,
}

impl Server {
    /// Checks the settings (token off loopback, TLS files, CORS origins) and starts everything
    /// but the HTTP server.
    pub async fn bind(
        mut config: Config,
        listener: TcpListener,
        shutdown: CancellationToken,
    ) -> Result<Self, AggregatorError> {
        let addr = listener.local_addr()?;
        config.listen_addr = Some(addr);
        if let Some(token) = &config.token {
            access::check_secret(token).map_err(|e| AggregatorError::BadToken(e.to_string()))?;
        }
        if config.token.is_none() && !addr.ip().is_loopback() {
            // Named tokens (`boothcap token create`) will do instead of --token.
            let storage = Storage::open(&config.data_dir).await?;
            if !storage.has_live_tokens().await? {
                return Err(AggregatorError::TokenRequired(addr));
            }
        }
        // A bad certificate or key stops start-up before anything else is opened.
        let listening = match config.tls.as_ref().map(tls::server_config) {
            None => Listening::Plain(listener),
            Some(tls_config) => Listening::Tls(tls::TlsListener::new(listener, tls_config?)?),
        };
        let (state, tasks) = start(config, shutdown.clone()).await?;
        Ok(Self {
            state,
            tasks,
            listening,
            addr,
            shutdown,
        })
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serves until `shutdown`, then stops a running recording cleanly and flushes storage:
    /// the one graceful-shutdown path, for plain HTTP and TLS alike.
    pub async fn serve(self) -> Result<(), AggregatorError> {
        let Self {
            state,
            tasks,
            listening,
            addr,
            shutdown,
        } = self;
        let app = app(state.clone());
        let stopping = {
            let state = state.clone();
            async move {
                shutdown.cancelled().await;
                state.registry.cancel_all();
            }
        };
        let limits = serve::Limits::from_config(&state.config);
        let drain = std::time::Duration::from_secs(3);
        match listening {
            Listening::Plain(listener) => {
                tracing::info!("aggregator listening on http://{addr}");
                serve::serve(listener, app, limits, stopping, drain).await;
            }
            Listening::Tls(listener) => {
                tracing::info!("aggregator listening on https://{addr} (wss:// for WebSockets)");
                serve::serve(listener, app, limits, stopping, drain).await;
            }
        }
        close(state, tasks).await;
        Ok(())
    }
}

/// Ends a running recording as `stopped`, then lets the writer commit everything queued.
pub async fn close(state: AppState, tasks: Tasks) {
    if let Some(rec) = state.sessions.recording() {
        tracing::info!("shutting down: stopping session {}", rec.session_id);
    }
    if let Err(e) = sessions::stop_recording(&state, None).await {
        tracing::error!("stopping the recording at shutdown: {e}");
    }
    tasks.ticker.abort();
    tasks.maintenance.abort();
    tasks.fusion.abort();
    let (done, wait) = tokio::sync::oneshot::channel();
    if state
        .writer
        .send(storage::WriteOp::Flush(done))
        .await
        .is_ok()
    {
        let _ = wait.await;
    }
    drop(state);
    // The writer ends when the last sender (held by the state) is gone.
    let _ = tokio::time::timeout(std::time::Duration::from_secs(3), tasks.writer).await;
}
