//! `boothcap aggregator`: the central service.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on; a non-loopback address needs a token.
    #[arg(long, env = "BOOTHCAP_LISTEN", default_value = "127.0.0.1:8080",
          value_parser = parse_listen)]
    pub listen: SocketAddr,
    /// Folder for the SQLite database (created when missing).
    #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
    pub data_dir: PathBuf,
    /// Bearer token required on /api and /ws.
    #[arg(long, env = "BOOTHCAP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Serve the dashboard from this folder instead of the embedded copy.
    #[arg(long, env = "BOOTHCAP_WEB_DIR")]
    pub web_dir: Option<PathBuf>,
    /// Camera poses: JSON {"cameras": {"<node>": [[4x4 row-major booth_from_camera]]}}.
    #[arg(long, env = "BOOTHCAP_CALIBRATION")]
    pub calibration: Option<PathBuf>,
    /// Delete stopped and interrupted sessions that ended more than N days ago (checked hourly).
    #[arg(long, env = "BOOTHCAP_RETENTION_DAYS")]
    pub retention_days: Option<f64>,
    /// Warn (log and /healthz) when the data dir's disk has less free space than this, MB.
    #[arg(long, env = "BOOTHCAP_LOW_DISK_MB", default_value_t = 1024)]
    pub low_disk_mb: u64,
    /// A tool (rigid body), repeatable: NAME:MARKER=x,y,z;MARKER=x,y,z;MARKER=x,y,z[;tcp=x,y,z]
    /// with tool-frame metres; stored over a tool of the same name at start-up.
    #[arg(long = "tool", env = "BOOTHCAP_TOOLS", value_delimiter = '|', value_parser = parse_tool)]
    pub tools: Vec<boothcap_geometry::rigid_body::ToolDefinition>,
    /// Serve HTTPS and WSS with this PEM certificate chain (needs --tls-key).
    #[arg(long, env = "BOOTHCAP_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, env = "BOOTHCAP_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Allow this origin (e.g. https://cell-pc:8443) by CORS, repeatable; none: no CORS headers.
    #[arg(long = "cors-origin", alias = "cors-origins", env = "BOOTHCAP_CORS_ORIGINS",
          value_delimiter = ',', value_parser = parse_origin)]
    pub cors_origins: Vec<String>,
    /// Folder of the robot models (URDFs, UR YAML files) that robot checks name.
    #[arg(long, env = "BOOTHCAP_ROBOTS_DIR", default_value = boothcap_aggregator::robot_check::DEFAULT_ROBOTS_DIR)]
    pub robots_dir: PathBuf,
    /// Refuse (and disconnect) a marker batch whose sequence number runs this far ahead of the
    /// last one of the same node run, beyond 400 a second since then.
    #[arg(long, env = "BOOTHCAP_MAX_SEQ_JUMP", default_value_t = 100_000)]
    pub max_seq_jump: u64,
    /// Refuse (and count) data stamped more than this far ahead of the aggregator's clock, s.
    #[arg(long, env = "BOOTHCAP_CLOCK_TOLERANCE_S", default_value_t = 5.0)]
    pub clock_tolerance_s: f64,
    /// Refuse (and count) data captured longer ago than this, s (cover a resent backlog).
    #[arg(long, env = "BOOTHCAP_MAX_CAPTURE_AGE_S", default_value_t = 86_400.0)]
    pub max_capture_age_s: f64,
    /// Most node names kept at once; a new one past it replaces the longest-disconnected node.
    #[arg(long, env = "BOOTHCAP_MAX_NODES", default_value_t = 64)]
    pub max_nodes: usize,
    /// Forget a disconnected node (status, preview, cloud) after this many seconds.
    #[arg(long, env = "BOOTHCAP_FORGET_NODES_AFTER_S", default_value_t = 600.0)]
    pub forget_nodes_after_s: f64,
    /// Most /ws/live clients at once; more get 503.
    #[arg(long, env = "BOOTHCAP_MAX_LIVE_CLIENTS", default_value_t = 32)]
    pub max_live_clients: usize,
    /// Most rows an export's resampling may make (targets × span × resample_hz); a request for
    /// more is refused with 400 before any row is made.
    #[arg(long, env = "BOOTHCAP_MAX_RESAMPLED_ROWS",
          default_value_t = boothcap_aggregator::export::DEFAULT_MAX_RESAMPLED_ROWS)]
    pub max_resampled_rows: u64,
    /// A host name (or address) the aggregator is reached by, repeatable; requests naming any
    /// other Host than these, loopback and the listen address are refused (DNS rebinding).
    #[arg(long = "public-name", alias = "public-names", env = "BOOTHCAP_PUBLIC_NAMES",
          value_delimiter = ',', value_parser = parse_public_name)]
    pub public_names: Vec<String>,
    /// Close a connection that has not sent a request's headers this many seconds after opening
    /// or after its previous answer.
    #[arg(long, env = "BOOTHCAP_HEADER_TIMEOUT_S", default_value_t = 10.0)]
    pub header_timeout_s: f64,
    /// Close a connection (WebSockets too) that moved no byte for this many seconds while no
    /// request was in hand, and a request whose body stalls that long.
    #[arg(long, env = "BOOTHCAP_IDLE_TIMEOUT_S", default_value_t = 60.0)]
    pub idle_timeout_s: f64,
    /// Most open connections; keep it below the file limit (LimitNOFILE). Past it the oldest
    /// connection that has not sent a request is closed, or the new one.
    #[arg(long, env = "BOOTHCAP_MAX_CONNECTIONS", default_value_t = 512)]
    pub max_connections: usize,
    /// TOML settings file ([aggregator] table; flags and env override it).
    #[arg(long, env = "BOOTHCAP_CONFIG")]
    pub config: Option<PathBuf>,
}

impl Args {
    pub fn config(&self) -> boothcap_aggregator::Config {
        let mut config = boothcap_aggregator::Config::new(self.data_dir.clone());
        config.token = self.token.clone().filter(|t| !t.is_empty());
        config.web_dir = self.web_dir.clone();
        config.calibration_file = self.calibration.clone();
        config.retention_days = self.retention_days;
        config.low_disk_mb = self.low_disk_mb;
        config.tools = self.tools.clone();
        config.tls = tls_files(&self.tls_cert, &self.tls_key);
        config.cors_origins = self.cors_origins.clone();
        config.robots_dir = self.robots_dir.clone();
        config.max_seq_jump = self.max_seq_jump;
        config.clock_tolerance_s = self.clock_tolerance_s;
        config.max_capture_age_s = self.max_capture_age_s;
        config.max_nodes = self.max_nodes;
        config.forget_nodes_after_s = self.forget_nodes_after_s;
        config.max_live_clients = self.max_live_clients;
        config.max_resampled_rows = self.max_resampled_rows;
        config.public_names = self.public_names.clone();
        config.header_timeout_s = self.header_timeout_s;
        config.idle_timeout_s = self.idle_timeout_s;
        config.max_connections = self.max_connections;
        config
    }
}

/// A listen address, `IP:PORT` or `HOST:PORT` (`localhost:8080`), resolved once at start-up;
/// of a name's addresses the first IPv4 one is taken (the one browsers try for `localhost`).
pub fn parse_listen(text: &str) -> Result<SocketAddr, String> {
    use std::net::ToSocketAddrs;
    if let Ok(addr) = text.parse() {
        return Ok(addr);
    }
    let addrs: Vec<SocketAddr> = text
        .to_socket_addrs()
        .map_err(|e| format!("{text:?} is not IP:PORT or HOST:PORT ({e})"))?
        .collect();
    addrs
        .iter()
        .find(|a| a.is_ipv4())
        .or(addrs.first())
        .copied()
        .ok_or_else(|| format!("{text:?} resolves to no address"))
}

/// The TLS files when both are given (clap makes each require the other).
pub fn tls_files(
    cert: &Option<PathBuf>,
    key: &Option<PathBuf>,
) -> Option<boothcap_aggregator::tls::TlsFiles> {
    match (cert, key) {
        (Some(cert_pem), Some(key_pem)) => Some(boothcap_aggregator::tls::TlsFiles {
            cert_pem: cert_pem.clone(),
            key_pem: key_pem.clone(),
        }),
        _ => None,
    }
}

fn parse_origin(text: &str) -> Result<String, String> {
    boothcap_aggregator::cors::parse_origin(text).map(|_| text.to_owned())
}

fn parse_public_name(text: &str) -> Result<String, String> {
    boothcap_aggregator::guard::parse_public_name(text)
}

fn parse_tool(text: &str) -> Result<boothcap_geometry::rigid_body::ToolDefinition, String> {
    boothcap_aggregator::tools::parse_tool_flag(text)
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    if let Some(days) = args.retention_days {
        anyhow::ensure!(
            days.is_finite() && days > 0.0,
            "--retention-days must be a positive number of days, got {days}"
        );
    }
    for (flag, secs) in [
        ("--header-timeout-s", args.header_timeout_s),
        ("--idle-timeout-s", args.idle_timeout_s),
    ] {
        anyhow::ensure!(
            secs.is_finite() && secs > 0.0,
            "{flag} must be a positive number of seconds, got {secs}"
        );
    }
    anyhow::ensure!(
        args.max_connections > 0,
        "--max-connections must be at least 1"
    );
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let shutdown = crate::shutdown::on_signal();
    boothcap_aggregator::run(args.config(), listener, shutdown).await?;
    Ok(())
}
