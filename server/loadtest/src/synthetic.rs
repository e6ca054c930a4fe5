//! Synthetic capture nodes: cheap marker batches (and optional clouds) at a fixed rate, sent
//! through the node's real uplink (backlog, acks, resend) over a real WebSocket, with a record
//! of every sequence number produced so a test can compare it with what was stored.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use boothcap_node::uplink::{self, UplinkConfig, UplinkStats};
use boothcap_protocol::{
    CameraInfo, CloudMsg, Data, Hello, MarkerBatch, MarkerSample, protocol_version,
};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// Nanoseconds since the Unix epoch (the synthetic nodes' clock is the host's).
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// How one synthetic node behaves.
#[derive(Clone, Debug)]
pub struct SyntheticOptions {
    pub name: String,
    /// `ws://HOST:PORT` of the aggregator.
    pub url: String,
    pub token: Option<String>,
    /// Marker batches per second.
    pub rate_hz: f64,
    /// Points of a cloud sent once a second (0: no clouds).
    pub cloud_points: usize,
    /// Index of this camera on a ring around the work volume (sets its pose).
    pub index: usize,
    /// Cameras on the ring.
    pub cameras: usize,
    pub backlog_dir: Option<PathBuf>,
    /// TLS client settings for a `wss://` URL (`None`: the webpki roots).
    pub tls: Option<Arc<rustls::ClientConfig>>,
}

impl SyntheticOptions {
    pub fn new(name: &str, url: &str, index: usize, cameras: usize) -> Self {
        Self {
            name: name.to_owned(),
            url: url.to_owned(),
            token: None,
            rate_hz: 30.0,
            cloud_points: 0,
            index,
            cameras: cameras.max(1),
            backlog_dir: None,
            tls: None,
        }
    }
}

/// The marker's position in the booth frame at `t_ns`: a slow Lissajous figure.
pub fn marker_in_booth(t_ns: i64) -> [f64; 3] {
    let t = t_ns as f64 * 1e-9;
    [
        0.3 * (1.1 * t).sin(),
        0.2 * (1.7 * t).sin(),
        1.0 + 0.1 * (0.7 * t).sin(),
    ]
}

/// Where camera `index` of `cameras` sits in the booth (its pose is this translation, no
/// rotation: cheap, and fusion does not care).
fn camera_in_booth(index: usize, cameras: usize) -> [f64; 3] {
    let a = std::f64::consts::TAU * index as f64 / cameras as f64;
    [2.0 * a.cos(), 2.0 * a.sin(), 1.5]
}

/// A running synthetic node.
#[derive(Debug)]
pub struct SyntheticNode {
    pub name: String,
    go: watch::Sender<bool>,
    end_capture: CancellationToken,
    produced: Arc<Mutex<Vec<(u64, i64)>>>,
    stats: watch::Receiver<UplinkStats>,
    generator: JoinHandle<()>,
    uplink: JoinHandle<()>,
}

impl SyntheticNode {
    /// Connects (the uplink says hello and answers clock pings) but produces nothing until
    /// [`SyntheticNode::begin`]. `shutdown` ends the uplink at once, without draining.
    pub fn start(options: SyntheticOptions, shutdown: CancellationToken) -> Self {
        let c = camera_in_booth(options.index, options.cameras);
        let booth_from_camera = [
            [1.0, 0.0, 0.0, c[0]],
            [0.0, 1.0, 0.0, c[1]],
            [0.0, 0.0, 1.0, c[2]],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let hello = Hello {
            protocol: protocol_version(),
            node: options.name.clone(),
            camera: CameraInfo {
                model: "synthetic".into(),
                width: 640,
                height: 480,
                fx: 525.0,
                fy: 525.0,
                cx: 319.5,
                cy: 239.5,
                depth_registered: true,
            },
            markers: vec!["blue".into()],
            booth_from_camera: Some(booth_from_camera),
            correction_hint: None,
            boot_id: Some(boothcap_node::backlog::new_boot_id(
                (now_ns() / 1_000).max(1) as u64,
            )),
        };
        let mut config = UplinkConfig::new(&options.url);
        config.token = options.token.clone();
        config.backlog_dir = options.backlog_dir.clone();
        config.tls = options.tls.clone();
        // Room for the resend after a reconnect on top of the live rate.
        config.max_send_rate_hz = (options.rate_hz * 1.5).max(300.0);
        let name = options.name.clone();
        let (tx, rx) = mpsc::channel(256);
        let (stats_tx, stats) = watch::channel(UplinkStats::default());
        let clock: uplink::Clock = Arc::new(now_ns);
        let uplink = tokio::spawn(uplink::run(config, hello, clock, rx, shutdown, stats_tx));
        let (go, go_rx) = watch::channel(false);
        let end_capture = CancellationToken::new();
        let produced = Arc::new(Mutex::new(Vec::new()));
        let generator = tokio::spawn(generate(
            options,
            c,
            tx,
            go_rx,
            end_capture.clone(),
            produced.clone(),
        ));
        Self {
            name,
            go,
            end_capture,
            produced,
            stats,
            generator,
            uplink,
        }
    }

    /// Starts producing marker batches (and clouds).
    pub fn begin(&self) {
        let _ = self.go.send(true);
    }

    /// Stops producing; the uplink then sends what is left and ends once it is acknowledged.
    pub fn end_capture(&self) {
        self.end_capture.cancel();
    }

    /// Waits for the generator and the uplink to end.
    pub async fn join(self) -> Vec<(u64, i64)> {
        let produced = self.produced.clone();
        let _ = self.generator.await;
        let _ = self.uplink.await;
        produced.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Ends the node abruptly, as a crash would (nothing is drained).
    pub fn abort(&self) {
        self.generator.abort();
        self.uplink.abort();
    }

    /// `(seq, t_capture_ns)` of every marker batch produced so far.
    pub fn produced(&self) -> Vec<(u64, i64)> {
        self.produced
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The uplink's counters as they change; still readable after [`Self::join`].
    pub fn stats_watch(&self) -> watch::Receiver<UplinkStats> {
        self.stats.clone()
    }

    pub fn stats(&self) -> UplinkStats {
        self.stats.borrow().clone()
    }
}

async fn generate(
    options: SyntheticOptions,
    camera_in_booth: [f64; 3],
    tx: mpsc::Sender<Data>,
    mut go: watch::Receiver<bool>,
    end: CancellationToken,
    produced: Arc<Mutex<Vec<(u64, i64)>>>,
) {
    tokio::select! {
        _ = end.cancelled() => return,
        r = go.wait_for(|g| *g) => if r.is_err() { return },
    }
    let period = Duration::from_secs_f64(1.0 / options.rate_hz.max(0.1));
    // Cameras are not synchronised: each starts at its own phase of the frame period.
    let phase = period.mul_f64((options.index as f64 * 0.618_034).fract());
    tokio::time::sleep(phase).await;
    let mut frames = tokio::time::interval(period);
    frames.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut clouds = tokio::time::interval(Duration::from_secs(1));
    clouds.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let cloud_template = cloud_points(options.cloud_points, options.index);
    // Sequence numbers start at the start time in µs, as a real node's do.
    let mut seq = (now_ns() / 1_000).max(1) as u64;
    loop {
        let cloud = tokio::select! {
            _ = end.cancelled() => return,
            _ = frames.tick() => false,
            _ = clouds.tick(), if !cloud_template.is_empty() => true,
        };
        let t = now_ns();
        let data = if cloud {
            Data::Cloud(CloudMsg {
                seq,
                t_capture_ns: t,
                quantum_m: 0.002,
                points: cloud_template.clone(),
            })
        } else {
            let b = marker_in_booth(t);
            let p = [
                (b[0] - camera_in_booth[0]) as f32,
                (b[1] - camera_in_booth[1]) as f32,
                (b[2] - camera_in_booth[2]) as f32,
            ];
            seq += 1;
            produced
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push((seq, t));
            Data::Markers(MarkerBatch {
                seq,
                t_capture_ns: t,
                markers: vec![MarkerSample {
                    name: "blue".into(),
                    flags: 1,
                    u_px: 320.0,
                    v_px: 240.0,
                    area_px: 300,
                    position_m: p,
                    sigma_m: [0.001; 3],
                    t_offset_ns: 0,
                }],
            })
        };
        if tx.send(data).await.is_err() {
            return;
        }
    }
}

/// A fixed cloud of `n` points on a sphere of 1 m around the camera, in 2 mm quanta.
fn cloud_points(n: usize, index: usize) -> Vec<boothcap_protocol::CloudPoint> {
    (0..n)
        .map(|i| {
            let a = i as f64 * 2.399_963 + index as f64;
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let q = |v: f64| (v / 0.002).round() as i16;
            boothcap_protocol::CloudPoint {
                xyz: [q(r * a.cos()), q(r * a.sin()), q(z)],
                rgb: [(i % 251) as u8, 128, 200],
            }
        })
        .collect()
}
