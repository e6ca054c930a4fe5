//! `boothcap node`: one camera host's capture node.

use boothcap_vision::MarkerSpec;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The aggregator, e.g. ws://192.168.1.10:8080.
    #[arg(long, env = "BOOTHCAP_AGGREGATOR")]
    pub aggregator: String,
    /// This node's name (letters, digits, '-', '_', '.').
    #[arg(long, env = "BOOTHCAP_NAME")]
    pub name: String,
    /// Frame source: sim, sim:K (camera K of the simulated booth).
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
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    let mut options = boothcap_node::NodeOptions::new(&args.name, &args.aggregator, &args.source);
    options.sim_cameras = args.sim_cameras;
    options.sim_camera_model = args.camera_model;
    options.markers = args.markers;
    options.token = args.token.filter(|t| !t.is_empty());
    let shutdown = crate::shutdown::on_signal();
    boothcap_node::run(options, shutdown).await?;
    Ok(())
}
