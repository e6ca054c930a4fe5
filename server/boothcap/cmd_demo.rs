//! `boothcap demo`: the aggregator and a simulated booth of camera nodes in one process, over
//! real loopback WebSockets, on an embedded SQLite file.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use tokio_util::sync::CancellationToken;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address of the dashboard and API.
    #[arg(long, env = "BOOTHCAP_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Simulated camera nodes.
    #[arg(long, env = "BOOTHCAP_NODES", default_value_t = 3)]
    pub nodes: usize,
    /// Camera model of the simulated cameras: vga (registered 640×480, the default),
    /// kinect2-registered or kinect2 (1920×1080 colour, 512×424 depth, at what the machine
    /// sustains).
    #[arg(long, env = "BOOTHCAP_CAMERA_MODEL")]
    pub camera_model: Option<boothcap_sim::CameraModel>,
    /// Folder for the SQLite database (created when missing).
    #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
    pub data_dir: PathBuf,
    /// Serve the dashboard from this folder instead of the embedded copy.
    #[arg(long, env = "BOOTHCAP_WEB_DIR")]
    pub web_dir: Option<PathBuf>,
    /// Bearer token (needed only off loopback).
    #[arg(long, env = "BOOTHCAP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// TOML settings file ([demo] table; flags and env override it).
    #[arg(long, env = "BOOTHCAP_CONFIG")]
    pub config: Option<PathBuf>,
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=8).contains(&args.nodes),
        "--nodes must be 1 to 8, got {}",
        args.nodes
    );
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let addr = listener.local_addr()?;
    let shutdown = crate::shutdown::on_signal();
    let mut config = boothcap_aggregator::Config::new(args.data_dir.clone());
    config.web_dir = args.web_dir.clone();
    config.token = args.token.clone().filter(|t| !t.is_empty());
    // The simulated gun is a tool, so the dashboard shows its pose.
    config.tools = boothcap_sim::demo_booth(args.nodes)
        .tool_definition()
        .into_iter()
        .collect();
    let aggregator = tokio::spawn(boothcap_aggregator::run(config, listener, shutdown.clone()));
    let nodes_stop = CancellationToken::new();
    let mut nodes = Vec::new();
    for i in 0..args.nodes {
        let mut options = boothcap_node::NodeOptions::new(
            &format!("cam{}", i + 1),
            &format!("ws://{addr}"),
            &format!("sim:demo:{i}"),
        );
        options.sim_cameras = args.nodes;
        options.sim_camera_model = args.camera_model;
        options.token = args.token.clone().filter(|t| !t.is_empty());
        nodes.push(tokio::spawn(boothcap_node::run(
            options,
            nodes_stop.clone(),
        )));
    }
    println!("boothcap demo: {} simulated cameras", args.nodes);
    println!("dashboard: http://{addr}/");
    println!("data: {}", args.data_dir.display());
    println!("press Ctrl-C to stop");
    let result = aggregator.await;
    nodes_stop.cancel();
    for n in nodes {
        if let Ok(Err(e)) = n.await {
            tracing::error!("node: {e}");
        }
    }
    result.context("aggregator task failed")??;
    Ok(())
}
