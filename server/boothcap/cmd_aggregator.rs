//! `boothcap aggregator`: the central service.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on; a non-loopback address needs a token.
    #[arg(long, env = "BOOTHCAP_LISTEN", default_value = "127.0.0.1:8080")]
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
}

impl Args {
    pub fn config(&self) -> boothcap_aggregator::Config {
        let mut config = boothcap_aggregator::Config::new(self.data_dir.clone());
        config.token = self.token.clone().filter(|t| !t.is_empty());
        config.web_dir = self.web_dir.clone();
        config.calibration_file = self.calibration.clone();
        config
    }
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let shutdown = crate::shutdown::on_signal();
    boothcap_aggregator::run(args.config(), listener, shutdown).await?;
    Ok(())
}
