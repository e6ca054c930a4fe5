//! `boothcap node`: one camera host's capture node.

use boothcap_vision::MarkerSpec;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The aggregator, e.g. ws://192.168.1.10:8080, or wss://HOST:PORT for one serving TLS.
    #[arg(long, env = "BOOTHCAP_AGGREGATOR")]
    pub aggregator: String,
    /// This node's name (letters, digits, '-', '_', '.').
    #[arg(long, env = "BOOTHCAP_NAME")]
    pub name: String,
    /// Frame source: sim, sim:K (camera K of the simulated booth), sim:SCENARIO[@PHASE][:K],
    /// replay:PATH (a TUM RGB-D folder, a PCL TIFF sequence, or a --record-frames folder).
    #[arg(long, env = "BOOTHCAP_SOURCE", default_value = "sim")]
    pub source: String,
    /// Cameras in the simulated booth (for sim:K).
    #[arg(long, env = "BOOTHCAP_SIM_CAMERAS", default_value_t = 3)]
    pub sim_cameras: usize,
    /// Camera model of a sim source: vga (registered 640×480), kinect2-registered (512×424)
    /// or kinect2 (1920×1080 colour and 512×424 depth, 5.2 cm apart); default the scenario's own.
    #[arg(long, env = "BOOTHCAP_CAMERA_MODEL")]
    pub camera_model: Option<boothcap_sim::CameraModel>,
    /// Marker to track, e.g. name=blue,h=100..130,s=100..255,v=80..255,radius_m=0.02 (repeatable).
    #[arg(long = "marker", env = "BOOTHCAP_MARKERS", value_delimiter = ';')]
    pub markers: Vec<MarkerSpec>,
    /// Bearer token of the aggregator.
    #[arg(long, env = "BOOTHCAP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Also write every frame the source delivers to this new (or empty) folder, as a PCL TIFF
    /// sequence that replay:DIR plays back.
    #[arg(long, env = "BOOTHCAP_RECORD_FRAMES")]
    pub record_frames: Option<std::path::PathBuf>,
    /// Keep unacknowledged marker batches in this folder too, so a restart resends them.
    #[arg(long, env = "BOOTHCAP_BACKLOG_DIR")]
    pub backlog_dir: Option<std::path::PathBuf>,
    /// Most unacknowledged marker batches kept (the oldest are dropped past it).
    #[arg(long, env = "BOOTHCAP_MAX_BACKLOG", default_value_t = 18_000)]
    pub max_backlog: usize,
    /// PEM certificate(s) of a private CA to trust for a wss:// aggregator, besides the webpki roots.
    #[arg(long, env = "BOOTHCAP_CA")]
    pub ca: Option<std::path::PathBuf>,
    /// TOML settings file ([node] table; flags and env override it).
    #[arg(long, env = "BOOTHCAP_CONFIG")]
    pub config: Option<std::path::PathBuf>,
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    let mut options = boothcap_node::NodeOptions::new(&args.name, &args.aggregator, &args.source);
    options.sim_cameras = args.sim_cameras;
    options.sim_camera_model = args.camera_model;
    options.markers = args.markers;
    options.token = args.token.filter(|t| !t.is_empty());
    options.record_frames = args.record_frames;
    options.backlog_dir = args.backlog_dir;
    anyhow::ensure!(args.max_backlog >= 1, "--max-backlog must be at least 1");
    options.max_backlog = args.max_backlog;
    anyhow::ensure!(
        args.ca.is_none() || boothcap_node::tls::is_tls_url(&args.aggregator),
        "--ca is for a wss:// aggregator, but --aggregator is {:?}",
        args.aggregator
    );
    options.ca_pem = args.ca;
    let shutdown = crate::shutdown::on_signal();
    boothcap_node::run(options, shutdown).await?;
    Ok(())
}
