//! `/ws/ingest`: one WebSocket per capture node.
//!
//! The node says hello; the aggregator welcomes it with the node's durable sequence number, pings
//! it for clock sync, maps every batch to aggregator time and the booth frame, hands it to fusion
//! and (while recording) to storage, and acknowledges each batch once storage has committed it.
//! While recording, about one cloud a second is also kept as the camera's keyframe.
//! Anything malformed closes the connection with a reason; nothing a node sends can panic this.

use std::sync::Arc;
use std::time::Duration;

use axum::Extension;
use axum::extract::State;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use boothcap_geometry::camera_correction::CameraCorrection;
use boothcap_geometry::lens_correction::LensCorrection;
use boothcap_geometry::math::from_row_major;
use boothcap_protocol::live::{live_cloud, live_preview};
use boothcap_protocol::{
    Control, Data, Hello, MAX_MESSAGE_BYTES, Welcome, check_name, check_version, protocol_version,
};
use tokio::sync::watch;

use crate::access::Principal;
use crate::clock::ClockSync;
use crate::pipeline::{FusionInput, to_booth};
use crate::storage::{KEYFRAME_POINT_BYTES, Keyframe, WriteOp};
use crate::{AppState, now_ns};

/// Close codes (RFC 6455 §7.4.1).
const CLOSE_GOING_AWAY: u16 = 1001;
const CLOSE_PROTOCOL: u16 = 1002;
const CLOSE_INVALID: u16 = 1007;
const CLOSE_POLICY: u16 = 1008;
const CLOSE_TRY_AGAIN: u16 = 1013;

/// Data held back until the first clock-sync exchange completes: at most this many messages,
/// this many bytes, and this long after the hello; past any of them the connection is closed.
const MAX_UNSYNCED: usize = 4096;
const MAX_UNSYNCED_BYTES: usize = 8 * 1024 * 1024;
const SYNC_TIMEOUT: Duration = Duration::from_secs(10);
const HELLO_TIMEOUT: Duration = Duration::from_secs(10);
/// At most one cloud keyframe per camera in this time (clouds arrive at about 1 Hz).
const KEYFRAME_PERIOD_NS: i64 = 900_000_000;
/// Runs (boot ids) of a node whose high-water marks are kept; older ones are forgotten.
const KEEP_RUNS: u32 = 8;

/// Seconds to nanoseconds, saturating.
fn secs_to_ns(s: f64) -> i64 {
    (s * 1e9).clamp(0.0, i64::MAX as f64) as i64
}

pub async fn handler(
    State(state): State<AppState>,
    Extension(principal): Extension<Principal>,
    ws: WebSocketUpgrade,
) -> Response {
    ws.max_message_size(MAX_MESSAGE_BYTES)
        .max_frame_size(MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| serve(state, principal, socket))
}

/// Why a connection ended, as told to the node in the close frame.
pub(crate) struct Close {
    code: u16,
    pub(crate) reason: String,
}

impl Close {
    fn new(code: u16, reason: impl Into<String>) -> Self {
        Self {
            code,
            reason: reason.into(),
        }
    }
}

/// A cloud with a camera's lens correction applied to every point, quantised again.
fn corrected_cloud(
    cloud: &boothcap_protocol::CloudMsg,
    correction: &boothcap_geometry::camera_correction::CameraCorrection,
) -> boothcap_protocol::CloudMsg {
    boothcap_protocol::CloudMsg::quantise(
        cloud.seq,
        cloud.t_capture_ns,
        cloud.quantum_m,
        cloud.points.iter().map(|p| {
            let [x, y, z] = cloud.position_m(p).map(f64::from);
            let c = correction.point(&boothcap_geometry::math::Point3::new(x, y, z));
            ([c.x as f32, c.y as f32, c.z as f32], p.rgb)
        }),
    )
}

async fn close(socket: &mut WebSocket, close: Close) {
    let mut reason = close.reason;
    // A close frame's reason has room for 123 bytes.
    while reason.len() > 123 {
        reason.pop();
    }
    let _ = socket
        .send(Message::Close(Some(CloseFrame {
            code: close.code,
            reason: reason.into(),
        })))
        .await;
}

async fn serve(state: AppState, principal: Principal, mut socket: WebSocket) {
    let hello = match tokio::time::timeout(HELLO_TIMEOUT, read_hello(&mut socket)).await {
        Ok(Ok(hello)) => hello,
        Ok(Err(c)) => {
            tracing::warn!("ingest connection refused: {}", c.reason);
            return close(&mut socket, c).await;
        }
        Err(_) => {
            return close(
                &mut socket,
                Close::new(CLOSE_POLICY, "no hello within 10 s"),
            )
            .await;
        }
    };
    if !principal.may_ingest_as(&hello.node) {
        let why = format!(
            "token {:?} ({}) may not stream as node {:?}",
            principal.name,
            principal.role.as_str(),
            hello.node
        );
        tracing::warn!("ingest connection refused: {why}");
        return close(&mut socket, Close::new(CLOSE_POLICY, why)).await;
    }
    let node: Arc<str> = hello.node.as_str().into();
    let hint = hello.booth_from_camera.as_ref().and_then(from_row_major);
    let (conn_id, cancel) = match state.registry.connect(
        &node,
        hello.camera.clone(),
        hello.markers.clone(),
        hint,
        hello.boot_id.as_deref(),
        now_ns(),
        state.config.max_nodes,
    ) {
        Ok((conn_id, cancel, evicted)) => {
            if let Some(old) = evicted {
                tracing::info!("forgetting node {old} to make room for {node}");
                state.calibrations.clouds.forget(&old);
            }
            (conn_id, cancel)
        }
        Err(why) => {
            tracing::warn!("node {node} refused: {why}");
            return close(&mut socket, Close::new(CLOSE_TRY_AGAIN, why)).await;
        }
    };
    let correction_hint = hello.correction_hint.map(|h| CameraCorrection {
        latency_ns: h.latency_ns,
        latency_sigma_ns: 0.0,
        lens: LensCorrection {
            a_x: h.lens[0],
            b_x: h.lens[1],
            a_y: h.lens[2],
            b_y: h.lens[3],
            depth_scale: h.lens[4],
            depth_offset_m: h.lens[5],
        },
    });
    state
        .registry
        .with(&node, conn_id, |n| n.correction_hint = correction_hint);
    tracing::info!("node {node} connected ({})", hello.camera.model);
    let boot_id = hello.boot_id.as_deref().map(Arc::<str>::from);
    let mut conn = Connection::new(state.clone(), node.clone(), conn_id, boot_id).await;
    let welcome = Control::Welcome(Welcome {
        protocol: protocol_version(),
        durable_seq: conn.durable_seq,
    });
    let result = if socket
        .send(Message::Text(welcome.to_json().into()))
        .await
        .is_err()
    {
        Ok(())
    } else {
        conn.run(&mut socket, &cancel).await
    };
    state.registry.disconnect(&node, conn_id, now_ns());
    match result {
        Ok(()) => tracing::info!("node {node} disconnected"),
        Err(c) => {
            // Our own shutdown is no fault of the node's: a clean stop logs no warning.
            if c.code == CLOSE_GOING_AWAY {
                tracing::info!("node {node}: closing connection: {}", c.reason);
            } else {
                tracing::warn!("node {node}: closing connection: {}", c.reason);
            }
            close(&mut socket, c).await;
        }
    }
}

async fn read_hello(socket: &mut WebSocket) -> Result<Hello, Close> {
    let text = match socket.recv().await {
        Some(Ok(Message::Text(t))) => t,
        Some(Ok(Message::Binary(_))) => {
            return Err(Close::new(
                CLOSE_PROTOCOL,
                "expected a hello message first, got binary data",
            ));
        }
        _ => return Err(Close::new(CLOSE_PROTOCOL, "expected a hello message first")),
    };
    parse_hello(&text)
}

/// Parses and checks a node's hello (version, names, camera, markers, pose). Pure, so the
/// fuzz target `wire_control` can run it through [`crate::http::fuzzing`].
pub(crate) fn parse_hello(text: &str) -> Result<Hello, Close> {
    let hello = match Control::from_json(text) {
        Ok(Control::Hello(h)) => h,
        Ok(_) => return Err(Close::new(CLOSE_PROTOCOL, "expected a hello message first")),
        Err(e) => return Err(Close::new(CLOSE_INVALID, e)),
    };
    check_version(&hello.protocol).map_err(|e| Close::new(CLOSE_PROTOCOL, e))?;
    check_name("node name", &hello.node).map_err(|e| Close::new(CLOSE_INVALID, e))?;
    if let Some(boot_id) = &hello.boot_id {
        check_name("boot id", boot_id).map_err(|e| Close::new(CLOSE_INVALID, e))?;
    }
    let c = &hello.camera;
    let finite_positive = |v: f64| v.is_finite() && v > 0.0;
    if c.width == 0 || c.height == 0 || c.width > 8192 || c.height > 8192 {
        return Err(Close::new(
            CLOSE_INVALID,
            "camera width and height must be 1 to 8192",
        ));
    }
    if !(finite_positive(c.fx) && finite_positive(c.fy) && c.cx.is_finite() && c.cy.is_finite()) {
        return Err(Close::new(
            CLOSE_INVALID,
            "camera intrinsics must be finite, fx and fy positive",
        ));
    }
    if hello.markers.len() > 64 {
        return Err(Close::new(CLOSE_INVALID, "at most 64 markers per node"));
    }
    for m in &hello.markers {
        check_name("marker name", m).map_err(|e| Close::new(CLOSE_INVALID, e))?;
    }
    if hello
        .booth_from_camera
        .as_ref()
        .is_some_and(|m| from_row_major(m).is_none())
    {
        return Err(Close::new(
            CLOSE_INVALID,
            "booth_from_camera is not a rigid 4x4 transform",
        ));
    }
    Ok(hello)
}

/// A token bucket over data messages.
struct RateLimit {
    rate_hz: f64,
    tokens: f64,
    last: tokio::time::Instant,
}

impl RateLimit {
    fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            tokens: rate_hz * 2.0,
            last: tokio::time::Instant::now(),
        }
    }
    fn allow(&mut self) -> bool {
        let now = tokio::time::Instant::now();
        let dt = now.duration_since(self.last).as_secs_f64();
        self.last = now;
        self.tokens = (self.tokens + dt * self.rate_hz).min(self.rate_hz * 2.0);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

struct Connection {
    state: AppState,
    node: Arc<str>,
    conn_id: u64,
    clock: ClockSync,
    pings: Vec<(u64, i64)>,
    next_ping: u64,
    durable_seq: Option<u64>,
    /// The node's boot id: sequence numbers count per (node, boot id). `None` for a 1.0 node.
    boot_id: Option<Arc<str>>,
    /// Highest sequence number accepted on this connection (duplicates are re-acknowledged only).
    accepted_seq: Option<u64>,
    /// When `accepted_seq` last grew (aggregator clock, ns), for the sequence window.
    accepted_at_ns: i64,
    acks: Arc<watch::Sender<u64>>,
    unsynced: Vec<Data>,
    /// Bytes of the messages in `unsynced`, as received.
    unsynced_bytes: usize,
    /// When the connection was welcomed, for [`SYNC_TIMEOUT`].
    started: tokio::time::Instant,
    rate: RateLimit,
    /// Aggregator time of the last cloud kept as a keyframe.
    last_keyframe_ns: Option<i64>,
    /// The configuration the node last reported; None before its first report.
    reported: Option<boothcap_protocol::NodeConfig>,
    /// A configuration waiting to be sent to the node.
    push: Option<boothcap_protocol::NodeConfig>,
}

impl Connection {
    async fn new(state: AppState, node: Arc<str>, conn_id: u64, boot_id: Option<Arc<str>>) -> Self {
        let durable = match &boot_id {
            Some(run) => {
                if let Err(e) = state.storage.prune_runs(&node, KEEP_RUNS).await {
                    tracing::error!("pruning old runs of {node}: {e}");
                }
                state.storage.durable_run(&node, run).await
            }
            None => state
                .storage
                .durable_seq(&node)
                .await
                .map(|s| s.map(|s| (s, now_ns()))),
        };
        let (durable_seq, accepted_at_ns) = match durable {
            Ok(Some((seq, at_ns))) => (Some(seq), at_ns),
            Ok(None) => (None, now_ns()),
            Err(e) => {
                tracing::error!("reading durable seq of {node}: {e}");
                (None, now_ns())
            }
        };
        let rate = RateLimit::new(state.config.max_node_rate_hz);
        Self {
            state,
            node,
            conn_id,
            clock: ClockSync::default(),
            pings: Vec::new(),
            next_ping: 0,
            durable_seq,
            boot_id,
            accepted_seq: durable_seq,
            accepted_at_ns,
            acks: Arc::new(watch::channel(durable_seq.unwrap_or(0)).0),
            unsynced: Vec::new(),
            unsynced_bytes: 0,
            started: tokio::time::Instant::now(),
            rate,
            last_keyframe_ns: None,
            reported: None,
            push: None,
        }
    }

    async fn run(
        &mut self,
        socket: &mut WebSocket,
        cancel: &tokio_util::sync::CancellationToken,
    ) -> Result<(), Close> {
        let mut acks = self.acks.subscribe();
        // The configured markers: pushed when the node reports something else (its first
        // report comes right after the welcome) and whenever they change.
        let mut markers = self.state.markers.subscribe();
        markers.mark_unchanged();
        let shutdown = self.state.shutdown.clone();
        // Quick pings first for an early offset, then one a second to follow drift.
        let mut ping_timer = tokio::time::interval(Duration::from_millis(100));
        loop {
            if let Some(config) = self.push.take() {
                tracing::info!("node {}: pushing markers {:?}", self.node, config.markers);
                let msg = Control::Config(config);
                if socket
                    .send(Message::Text(msg.to_json().into()))
                    .await
                    .is_err()
                {
                    return Ok(());
                }
            }
            tokio::select! {
                _ = shutdown.cancelled() => {
                    return Err(Close::new(CLOSE_GOING_AWAY, "aggregator shutting down"));
                }
                changed = markers.changed() => {
                    if changed.is_ok() {
                        let specs = markers.borrow_and_update().clone();
                        if let (Some(specs), Some(reported)) = (specs, &self.reported) {
                            self.push = crate::markers::push_for(&specs, Some(reported));
                        }
                    }
                }
                _ = cancel.cancelled() => {
                    // Shutdown cancels every connection too; say which it was.
                    if shutdown.is_cancelled() {
                        return Err(Close::new(CLOSE_GOING_AWAY, "aggregator shutting down"));
                    }
                    return Err(Close::new(CLOSE_POLICY, "replaced by a newer connection of this node"));
                }
                _ = ping_timer.tick() => {
                    if self.clock.offset_ns().is_none() && self.started.elapsed() > SYNC_TIMEOUT {
                        return Err(Close::new(CLOSE_POLICY, format!(
                            "clock sync did not complete within {} s: answer pings",
                            SYNC_TIMEOUT.as_secs())));
                    }
                    if self.next_ping == 10 {
                        ping_timer = tokio::time::interval(Duration::from_secs(1));
                        ping_timer.tick().await;
                    }
                    let t_agg_ns = now_ns();
                    let id = self.next_ping;
                    self.next_ping += 1;
                    self.pings.push((id, t_agg_ns));
                    if self.pings.len() > 16 {
                        self.pings.remove(0);
                    }
                    let ping = Control::Ping { id, t_agg_ns };
                    if socket.send(Message::Text(ping.to_json().into())).await.is_err() {
                        return Ok(());
                    }
                }
                changed = acks.changed() => {
                    if changed.is_err() {
                        return Ok(());
                    }
                    let seq = *acks.borrow_and_update();
                    let ack = Control::Ack { seq };
                    if socket.send(Message::Text(ack.to_json().into())).await.is_err() {
                        return Ok(());
                    }
                }
                incoming = socket.recv() => match incoming {
                    Some(Ok(Message::Text(text))) => self.control(&text).await?,
                    Some(Ok(Message::Binary(bytes))) => {
                        if !self.rate.allow() {
                            return Err(Close::new(CLOSE_POLICY, format!(
                                "rate limit of {} messages/s exceeded", self.state.config.max_node_rate_hz)));
                        }
                        let data = Data::decode(&bytes)
                            .map_err(|e| Close::new(CLOSE_INVALID, format!("bad data message: {e}")))?;
                        if self.clock.offset_ns().is_none() {
                            self.unsynced_bytes += bytes.len();
                            if self.unsynced.len() >= MAX_UNSYNCED
                                || self.unsynced_bytes > MAX_UNSYNCED_BYTES
                                || self.started.elapsed() > SYNC_TIMEOUT
                            {
                                return Err(Close::new(CLOSE_POLICY, format!(
                                    "clock sync did not complete: answer pings (no data is \
                                     held past {} messages, {} MiB or {} s before it)",
                                    MAX_UNSYNCED, MAX_UNSYNCED_BYTES >> 20, SYNC_TIMEOUT.as_secs())));
                            }
                            self.unsynced.push(data);
                        } else {
                            self.data(data).await?;
                        }
                    }
                    Some(Ok(Message::Close(_))) | None => return Ok(()),
                    Some(Ok(_)) => {}
                    Some(Err(e)) => {
                        return Err(Close::new(CLOSE_PROTOCOL, format!("websocket error: {e}")));
                    }
                }
            }
        }
    }

    async fn control(&mut self, text: &str) -> Result<(), Close> {
        match Control::from_json(text).map_err(|e| Close::new(CLOSE_INVALID, e))? {
            Control::Pong {
                id,
                t_agg_ns,
                t_node_ns,
            } => {
                let Some(pos) = self
                    .pings
                    .iter()
                    .position(|(i, t)| *i == id && *t == t_agg_ns)
                else {
                    return Err(Close::new(
                        CLOSE_INVALID,
                        format!("pong {id} answers no ping"),
                    ));
                };
                self.pings.remove(pos);
                let tolerance_ns = secs_to_ns(self.state.config.clock_tolerance_s);
                if let Err(e) = self
                    .clock
                    .observe(t_agg_ns, t_node_ns, now_ns(), tolerance_ns)
                {
                    let why = format!("pong {id} refused: {e}");
                    tracing::warn!("node {}: {why}", self.node);
                    self.state.registry.with(&self.node, self.conn_id, |n| {
                        n.refused.pongs += 1;
                        n.refused.last = Some(why);
                    });
                    return Ok(());
                }
                let (offset, rtt) = (self.clock.offset_ns(), self.clock.rtt_ns());
                self.state.registry.with(&self.node, self.conn_id, |n| {
                    n.clock_offset_ns = offset;
                    n.rtt_ns = rtt;
                });
                self.unsynced_bytes = 0;
                for data in std::mem::take(&mut self.unsynced) {
                    self.data(data).await?;
                }
                Ok(())
            }
            Control::Config(reported) => {
                // The node's report of what it tracks (after connecting, and after each push).
                if let Some(specs) = self.state.markers.get() {
                    self.push = crate::markers::push_for(&specs, Some(&reported));
                }
                let names = reported
                    .markers
                    .iter()
                    .filter_map(|t| t.parse::<boothcap_vision::MarkerSpec>().ok())
                    .map(|s| s.name)
                    .collect::<Vec<_>>();
                self.reported = Some(reported.clone());
                self.state.registry.with(&self.node, self.conn_id, |n| {
                    if !names.is_empty() {
                        n.markers = names;
                    }
                    n.config = Some(reported);
                });
                Ok(())
            }
            Control::Error { reason } => {
                tracing::warn!("node {} reports: {reason}", self.node);
                Ok(())
            }
            Control::Hello(_) => Err(Close::new(CLOSE_PROTOCOL, "hello sent twice")),
            other => Err(Close::new(
                CLOSE_PROTOCOL,
                format!(
                    "unexpected control message from a node: {}",
                    other.to_json()
                ),
            )),
        }
    }

    /// Maps a capture time to aggregator time, or says why it is refused: it must lie between
    /// `max_capture_age_s` ago (a resent backlog is old) and `clock_tolerance_s` ahead.
    fn capture_time(&self, t_capture_ns: i64, now: i64) -> Result<i64, String> {
        let config = &self.state.config;
        let Some(t_ns) = self.clock.to_aggregator_ns(t_capture_ns) else {
            return Err(format!(
                "capture time {t_capture_ns} ns cannot be mapped to aggregator time"
            ));
        };
        let ahead_s = (t_ns as f64 - now as f64) * 1e-9;
        if ahead_s > config.clock_tolerance_s {
            return Err(format!(
                "capture time {ahead_s:.1} s ahead of the aggregator's clock (at most {} s)",
                config.clock_tolerance_s
            ));
        }
        if -ahead_s > config.max_capture_age_s {
            return Err(format!(
                "capture time {:.0} s in the past (at most {} s)",
                -ahead_s, config.max_capture_age_s
            ));
        }
        Ok(t_ns)
    }

    /// Counts a data message refused for its time.
    fn refuse_time(&self, what: &str, why: String) {
        tracing::warn!("node {}: {what} refused: {why}", self.node);
        self.state.registry.with(&self.node, self.conn_id, |n| {
            n.refused.time += 1;
            n.refused.last = Some(format!("{what}: {why}"));
        });
    }

    /// Checks a new marker-batch sequence number against the last accepted one of this run: a
    /// node cannot have made more than `max_node_rate_hz` batches a second since (plus a fixed
    /// window for backlog drops). A 1.0 node (no boot id) numbers each start from its clock in
    /// µs, so its numbers only have to stay under the time now in µs plus a day.
    fn check_seq(&self, seq: u64, now: i64) -> Result<(), Close> {
        let config = &self.state.config;
        let allowed = match (&self.boot_id, self.accepted_seq) {
            (Some(_), None) => return Ok(()),
            (Some(_), Some(last)) => {
                let elapsed_s = (now.saturating_sub(self.accepted_at_ns)).max(0) as f64 * 1e-9;
                let jump = seq.saturating_sub(last);
                let allowed = config
                    .max_seq_jump
                    .saturating_add((config.max_node_rate_hz.max(1.0) * elapsed_s) as u64);
                if jump <= allowed {
                    return Ok(());
                }
                format!(
                    "sequence number {seq} is {jump} ahead of the last accepted {last} of this \
                     run, more than the {allowed} allowed"
                )
            }
            (None, _) => {
                let limit = (now.max(0) as u64 / 1_000).saturating_add(86_400_000_000);
                if seq <= limit {
                    return Ok(());
                }
                format!("sequence number {seq} is past the time now in µs plus a day")
            }
        };
        self.state.registry.with(&self.node, self.conn_id, |n| {
            n.refused.seq += 1;
            n.refused.last = Some(allowed.clone());
        });
        Err(Close::new(CLOSE_POLICY, format!("refused: {allowed}")))
    }

    async fn data(&mut self, data: Data) -> Result<(), Close> {
        let now = now_ns();
        let state = &self.state;
        match data {
            Data::Markers(batch) => {
                let seq = batch.seq;
                if self.accepted_seq.is_some_and(|a| seq <= a) {
                    // A resend of something already durable or queued: acknowledge it again.
                    self.ack(seq).await;
                    return Ok(());
                }
                self.check_seq(seq, now)?;
                self.accepted_seq = Some(seq);
                self.accepted_at_ns = now;
                let t_ns = match self.capture_time(batch.t_capture_ns, now) {
                    Ok(t) => t,
                    Err(why) => {
                        self.refuse_time(&format!("marker batch {seq}"), why);
                        // Refused for good: acknowledged so the node does not resend it.
                        self.ack(seq).await;
                        return Ok(());
                    }
                };
                let saw_marker = batch.markers.iter().any(|m| m.has_position());
                state
                    .registry
                    .frame(&self.node, self.conn_id, seq, Some(t_ns), saw_marker, now);
                state.calibrations.offer(&self.node, t_ns, &batch.markers);
                let pose = state.booth_from_camera(&self.node);
                // The active calibration's latency and lens correction of this camera (none for
                // a pose hint): the stored frame keeps the stamp and positions as sent, so a
                // session can be fused again with another calibration's.
                let correction = state.correction_of(&self.node);
                let observations =
                    to_booth(&self.node, t_ns, &batch.markers, pose.as_ref(), &correction);
                let trigger_seen = batch
                    .markers
                    .iter()
                    .any(|m| m.name == crate::events::TRIGGER_MARKER);
                if let Some(rec) = state.sessions.session_for(t_ns) {
                    let _ = state
                        .writer
                        .send(WriteOp::Frame {
                            session_id: rec.session_id,
                            node: self.node.clone(),
                            seq,
                            t_capture_ns: batch.t_capture_ns,
                            t_ns,
                            markers: batch.markers,
                        })
                        .await;
                }
                let _ = state
                    .fusion
                    .send(FusionInput::Frame {
                        node: self.node.clone(),
                        t_ns: correction.time_ns(t_ns),
                        observations,
                        trigger_seen,
                    })
                    .await;
                self.ack(seq).await;
            }
            Data::Cloud(cloud) => {
                let pose = state.booth_from_camera(&self.node);
                // Lens-corrected like the markers: the keyframe, the floor fit, ICP and the
                // live view all get the corrected camera-frame points.
                let correction = state.correction_of(&self.node);
                let cloud = if correction.lens.is_identity() {
                    cloud
                } else {
                    corrected_cloud(&cloud, &correction)
                };
                let t_ns = match self.capture_time(cloud.t_capture_ns, now) {
                    Ok(t) => t,
                    Err(why) => {
                        self.refuse_time("cloud", why);
                        return Ok(());
                    }
                };
                self.keyframe(&cloud, t_ns, pose.as_ref());
                self.state
                    .calibrations
                    .clouds
                    .keep(&self.node, t_ns, &cloud);
                let Some(pose) = pose else {
                    return Ok(());
                };
                let points: Vec<([f32; 3], [u8; 3])> = cloud
                    .points
                    .iter()
                    .map(|p| {
                        let [x, y, z] = cloud.position_m(p).map(f64::from);
                        let b = pose * boothcap_geometry::math::Point3::new(x, y, z);
                        ([b.x as f32, b.y as f32, b.z as f32], p.rgb)
                    })
                    .collect();
                self.state.live.media(live_cloud(&self.node, &points));
            }
            Data::Preview(preview) => {
                if let Err(why) = self.capture_time(preview.t_capture_ns, now) {
                    self.refuse_time("preview", why);
                    return Ok(());
                }
                state.live.media(live_preview(&self.node, &preview.jpeg));
                let jpeg = axum::body::Bytes::from(preview.jpeg);
                state.registry.with(&self.node, self.conn_id, |n| {
                    n.last_preview = Some(jpeg);
                });
            }
        }
        Ok(())
    }

    /// Keeps a cloud as this camera's keyframe of the recording, at most one per
    /// [`KEYFRAME_PERIOD_NS`]. Best effort: when the writer's queue is full the cloud is dropped,
    /// so clouds never hold up marker data.
    fn keyframe(
        &mut self,
        cloud: &boothcap_protocol::CloudMsg,
        t_ns: i64,
        pose: Option<&boothcap_geometry::math::Isometry3<f64>>,
    ) {
        let recording = self.state.sessions.recording();
        let Some(rec) = recording.filter(|r| r.covers(t_ns)) else {
            return;
        };
        if self
            .last_keyframe_ns
            .is_some_and(|last| t_ns - last < KEYFRAME_PERIOD_NS)
        {
            return;
        }
        let mut points = Vec::with_capacity(cloud.points.len() * KEYFRAME_POINT_BYTES);
        for p in &cloud.points {
            for v in p.xyz {
                points.extend_from_slice(&v.to_le_bytes());
            }
            points.extend_from_slice(&p.rgb);
        }
        let op = WriteOp::Cloud {
            session_id: rec.session_id,
            keyframe: Keyframe {
                node: self.node.to_string(),
                t_ns,
                quantum_m: f64::from(cloud.quantum_m),
                count: cloud.points.len(),
                points,
                booth_from_camera: pose.map(boothcap_geometry::math::to_row_major),
            },
            t_capture_ns: cloud.t_capture_ns,
        };
        match self.state.writer.try_send(op) {
            Ok(()) => self.last_keyframe_ns = Some(t_ns),
            Err(_) => tracing::debug!("node {}: writer busy, cloud keyframe dropped", self.node),
        }
    }

    /// Queues an acknowledgement behind everything this connection has queued for storage.
    async fn ack(&self, seq: u64) {
        let _ = self
            .state
            .writer
            .send(WriteOp::Ack {
                node: self.node.clone(),
                run: self.boot_id.clone(),
                seq,
                to: self.acks.clone(),
            })
            .await;
    }
}
