//! `boothcap demo`: the aggregator and a simulated booth of camera nodes in one process, over
//! real loopback WebSockets, on an embedded SQLite file.
//!
//! Calibrated by default: a calibration kept in the data dir is used again, or a start-up wand
//! phase is simulated faster than real time (the booth's cameras render and track a marker
//! waved through the work volume, in process, and the wand solver runs on what they saw).
//! `--uncalibrated` starts with the cameras' poses unknown. Either way the simulated painter
//! waves the wand while a wand calibration collects, so one can be run from the dashboard.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use boothcap_aggregator::calibration::{CameraStat, NewRecord};
use boothcap_geometry::camera_correction::CameraCorrection;

use anyhow::Context;
use tokio_util::sync::CancellationToken;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address of the dashboard and API.
    #[arg(long, env = "BOOTHCAP_LISTEN", default_value = "127.0.0.1:8080",
          value_parser = crate::cmd_aggregator::parse_listen)]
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
    /// Start with the cameras' poses unknown (ignoring a calibration in the data dir), to
    /// calibrate them with the wand from the dashboard or REST.
    #[arg(long, env = "BOOTHCAP_UNCALIBRATED")]
    pub uncalibrated: bool,
    /// Serve HTTPS and WSS with this PEM certificate chain (needs --tls-key); the simulated
    /// nodes trust the certificates in it and connect to wss://localhost:PORT on loopback.
    #[arg(long, env = "BOOTHCAP_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, env = "BOOTHCAP_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Folder of the robot models that robot checks name.
    #[arg(long, env = "BOOTHCAP_ROBOTS_DIR", default_value = boothcap_aggregator::robot_check::DEFAULT_ROBOTS_DIR)]
    pub robots_dir: PathBuf,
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
    // Refused settings are reported before the start-up wand phase, not after it.
    anyhow::ensure!(
        addr.ip().is_loopback() || args.token.as_deref().is_some_and(|t| !t.is_empty()),
        "listening on {addr} (not loopback) needs --token (or BOOTHCAP_TOKEN)"
    );
    let shutdown = crate::shutdown::on_signal();
    let mut config = boothcap_aggregator::Config::new(args.data_dir.clone());
    config.web_dir = args.web_dir.clone();
    config.token = args.token.clone().filter(|t| !t.is_empty());
    config.tls = crate::cmd_aggregator::tls_files(&args.tls_cert, &args.tls_key);
    // The nodes in this process reach the aggregator by the name its certificate most likely has.
    let node_url = match &config.tls {
        Some(_) if addr.ip().is_loopback() || addr.ip().is_unspecified() => {
            format!("wss://localhost:{}", addr.port())
        }
        Some(_) => format!("wss://{addr}"),
        None => format!("ws://{addr}"),
    };
    // The demo's poses come from its calibration, never from the simulator's hints.
    config.pose_hints = false;
    config.uncalibrated = args.uncalibrated;
    let wand_signal = Arc::new(AtomicBool::new(false));
    config.wand_signal = Some(wand_signal.clone());
    let names: Vec<String> = (0..args.nodes).map(|i| format!("cam{}", i + 1)).collect();
    if !args.uncalibrated {
        let kept = boothcap_aggregator::Storage::open(&args.data_dir)
            .await?
            .active_calibration()
            .await?
            .and_then(|r| serde_json::from_str::<serde_json::Value>(&r.body).ok())
            .is_some_and(|body| names.iter().all(|n| body["cameras"].get(n).is_some()));
        if !kept {
            let (nodes, model) = (args.nodes, args.camera_model);
            let started = Instant::now();
            let record = tokio::task::spawn_blocking(move || startup_wand(nodes, model))
                .await
                .context("start-up wand phase")??;
            tracing::info!(
                "start-up wand phase: {:.0} s of simulated waving calibrated {} cameras in {:.1} s",
                STARTUP_WAND_NS as f64 * 1e-9,
                record.cameras.len(),
                started.elapsed().as_secs_f64()
            );
            config.initial_calibration = Some(record);
        }
    }
    // The simulated gun is a tool, so the dashboard shows its pose.
    let mut scenario = boothcap_sim::demo_booth(args.nodes);
    config.tools = scenario.tool_definition().into_iter().collect();
    config.robots_dir = args.robots_dir.clone();
    config.robot_cell = Some(demo_robot_cell());
    // The aggregator checks its settings and opens its database before anything is announced.
    let server = boothcap_aggregator::Server::bind(config, listener, shutdown.clone()).await?;
    let aggregator = tokio::spawn(server.serve());
    let nodes_stop = CancellationToken::new();
    let mut nodes = Vec::new();
    if let Some(model) = args.camera_model {
        model.apply_all(std::slice::from_mut(&mut scenario));
    }
    let wand = wand_motion(args.nodes)?;
    for (i, name) in names.iter().enumerate() {
        let mut options = boothcap_node::NodeOptions::new(name, &node_url, "sim:demo");
        options.ca_pem = args.tls_cert.clone();
        options.sim_cameras = args.nodes;
        options.token = args.token.clone().filter(|t| !t.is_empty());
        let source = boothcap_node::source::SimSource::new(scenario.clone(), i)?
            .with_pose_hint(false)
            .with_wand_phase(wand.clone(), wand_signal.clone())?;
        nodes.push(tokio::spawn(boothcap_node::run_with_source(
            options,
            Box::new(source),
            nodes_stop.clone(),
            None,
        )));
    }
    // The banner is for a person at a terminal: if whoever reads stdout has gone away, the demo
    // keeps running (println! would panic on the closed pipe).
    let banner = format!(
        "boothcap demo: {} simulated cameras, {}\ndashboard: {}://{addr}/\ndata: {}\n\
         press Ctrl-C to stop\n",
        args.nodes,
        if args.uncalibrated {
            "uncalibrated (calibrate them with the wand from the dashboard)"
        } else {
            "calibrated"
        },
        if args.tls_cert.is_some() {
            "https"
        } else {
            "http"
        },
        args.data_dir.display()
    );
    {
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        let _ = out.write_all(banner.as_bytes()).and_then(|()| out.flush());
    }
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

/// Simulated length of the start-up wand phase, ns.
const STARTUP_WAND_NS: i64 = 10_000_000_000;

/// The path the painter waves the wand along: the `wand` scenario's, through the work volume.
fn wand_motion(cameras: usize) -> anyhow::Result<boothcap_sim::Motion> {
    Ok(boothcap_sim::builtin("wand", cameras)?
        .into_iter()
        .next()
        .context("the wand scenario has a phase")?
        .motion)
}

/// The start-up wand phase: the demo booth's cameras render and track the wand for
/// [`STARTUP_WAND_NS`] of simulated time (as fast as the machine goes, every camera on its own
/// thread), the wand solver calibrates their poses, latencies and lens corrections against the
/// first, and a simulated robot phase before it (the ball on a robot's flange, its controller's
/// TCP log) puts them in the booth (robot) frame, on its scale and clock: `eval`'s
/// `evaluate_wand`, whose scoring against the simulator's truth is only logged.
fn startup_wand(
    cameras: usize,
    model: Option<boothcap_sim::CameraModel>,
) -> anyhow::Result<NewRecord> {
    let mut scenario = boothcap_sim::booth(cameras);
    if let Some(model) = model {
        model.apply_all(std::slice::from_mut(&mut scenario));
    }
    // The same cameras as the demo's live nodes, with every realism factor on.
    scenario.motion = wand_motion(cameras)?;
    // Simulator camera `cam{i}` is demo node `cam{i+1}`.
    let node_name = |sim: &str| -> String {
        sim.strip_prefix("cam")
            .and_then(|k| k.parse::<usize>().ok())
            .map(|k| format!("cam{}", k + 1))
            .unwrap_or_else(|| sim.to_owned())
    };
    let report =
        boothcap_eval::wand::evaluate_wand(&scenario, scenario.start_ns, STARTUP_WAND_NS, true)?;
    tracing::info!(
        "start-up wand phase against the simulator's truth: worst {:.3}°, {:.2} mm in the work \
         volume, latency {:.2} ms off",
        report.rotation_error_deg,
        report.work_volume_error_m * 1e3,
        report.latency_error_ms
    );
    let mut record = NewRecord {
        kind: "wand",
        reference: Some(node_name(&report.reference)),
        cameras: Vec::new(),
        poses: BTreeMap::new(),
        robot_from_booth: None,
        robot_rms_m: None,
        corrections: BTreeMap::new(),
    };
    for row in &report.cameras {
        let name = node_name(&row.name);
        let pose = boothcap_geometry::math::from_row_major(&row.booth_from_camera)
            .with_context(|| format!("start-up wand phase: {name}'s pose is not rigid"))?;
        record.cameras.push(CameraStat {
            name: name.clone(),
            rms_residual_m: Some(row.rms_residual_m),
            observations: row.observations,
            coverage: row.coverage,
        });
        record.poses.insert(name.clone(), pose);
        record.corrections.insert(
            name,
            CameraCorrection {
                latency_ns: (row.latency_ms * 1e6).round() as i64,
                latency_sigma_ns: row.latency_sigma_ms * 1e6,
                lens: row.lens,
            },
        );
    }
    Ok(record)
}

/// The demo booth's robot: an ABB IRB 52 (the paint robot, 1.45 m reach) standing on the floor
/// 1.1 m behind the work centre, facing it along the booth's +x (the direction the gun
/// sprays), holding the gun 0.2 m out of its flange with the spray axis tilted 30° off the
/// flange axis (as paint guns are mounted), so the wrist stays clear of its singularity.
pub fn demo_robot_cell() -> boothcap_aggregator::robot_check::CellDefaults {
    use boothcap_geometry::math::{Isometry3, Translation3, UnitQuaternion};
    boothcap_aggregator::robot_check::CellDefaults {
        robot: "irb52_7_145".to_owned(),
        frame_from_base: Isometry3::from_parts(
            Translation3::new(
                DEMO_ROBOT_BASE_M[0],
                DEMO_ROBOT_BASE_M[1],
                DEMO_ROBOT_BASE_M[2],
            ),
            UnitQuaternion::identity(),
        ),
        // The gun's forward (tool x) becomes the flange's z turned 30° towards its x.
        flange_from_tcp: Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.2),
            UnitQuaternion::from_euler_angles(0.0, (-60f64).to_radians(), 0.0),
        ),
    }
}

/// Where the demo robot's base stands in the booth frame, metres.
pub const DEMO_ROBOT_BASE_M: [f64; 3] = [-1.1, 0.0, 0.0];
