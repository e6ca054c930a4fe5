//! `/ws/live`: node states, fused samples, the spray state, previews and clouds for dashboards
//! and other programs.
//!
//! Two bounded broadcast channels: events (samples, node states, sessions) and media (previews,
//! clouds). A slow subscriber skips what it missed; it never slows ingest, and media are the
//! first to go because their channel is small.

use std::time::Duration;

use axum::body::Bytes;
use axum::extract::State;
use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use tokio::sync::broadcast;

use crate::AppState;

/// One message for live subscribers.
#[derive(Clone, Debug)]
pub enum LiveMsg {
    Text(Utf8Bytes),
    Binary(Bytes),
}

/// The broadcast channels.
#[derive(Debug)]
pub struct LiveHub {
    events: broadcast::Sender<LiveMsg>,
    media: broadcast::Sender<LiveMsg>,
    /// The last `{"type":"spray"}` event, sent to each new subscriber too.
    spray: std::sync::Mutex<String>,
    /// Live clients connected now (bounded by `Config::max_live_clients`).
    pub clients: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl Default for LiveHub {
    fn default() -> Self {
        Self::new()
    }
}

impl LiveHub {
    pub fn new() -> Self {
        Self {
            events: broadcast::channel(2048).0,
            media: broadcast::channel(16).0,
            spray: std::sync::Mutex::new(crate::spray::spray_json(false, None)),
            clients: Default::default(),
        }
    }

    /// Publishes the spray state (`crate::spray::spray_json`) and keeps it for new subscribers.
    pub fn spray(&self, json: String) {
        *self.spray.lock().unwrap_or_else(|e| e.into_inner()) = json.clone();
        self.event(json);
    }

    fn spray_now(&self) -> String {
        self.spray.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Publishes a JSON text event (no subscriber is fine).
    pub fn event(&self, json: String) {
        let _ = self.events.send(LiveMsg::Text(json.into()));
    }

    /// Publishes a binary media frame (no subscriber is fine).
    pub fn media(&self, bytes: Vec<u8>) {
        let _ = self.media.send(LiveMsg::Binary(bytes.into()));
    }

    pub fn has_subscribers(&self) -> bool {
        self.events.receiver_count() > 0
    }
}

/// The `{"type":"nodes"}` event.
pub fn nodes_json(state: &AppState) -> String {
    let nodes = state.node_views();
    serde_json::json!({"type": "nodes", "nodes": nodes}).to_string()
}

/// The `{"type":"session"}` event for the current recording.
pub async fn session_json(state: &AppState) -> String {
    let session = match crate::sessions::recording_session(state).await {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("reading the recording session: {e}");
            None
        }
    };
    serde_json::json!({"type": "session", "session": session}).to_string()
}

/// Publishes node states once a second, and forgets nodes disconnected too long (their
/// status, preview and cloud), so names that come and go hold no memory.
pub async fn node_ticker(state: AppState) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let after_ns = (state.config.forget_nodes_after_s * 1e9).clamp(0.0, i64::MAX as f64) as i64;
    loop {
        tick.tick().await;
        for name in state.registry.forget_stale(crate::now_ns(), after_ns) {
            tracing::info!("forgetting node {name}: disconnected for a while");
            state.calibrations.clouds.forget(&name);
        }
        if state.live.has_subscribers() {
            state.live.event(nodes_json(&state));
        }
    }
}

/// A send to a live client that takes longer than this drops the client: one that stopped
/// reading would otherwise pin a message (and its socket buffers) for ever.
const SEND_TIMEOUT: Duration = Duration::from_secs(10);

/// Counts a live client for as long as it is held.
struct ClientSlot(std::sync::Arc<std::sync::atomic::AtomicUsize>);

impl Drop for ClientSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

pub async fn handler(State(state): State<AppState>, ws: WebSocketUpgrade) -> Response {
    use axum::response::IntoResponse;
    let clients = state.live.clients.clone();
    let max = state.config.max_live_clients;
    if clients.fetch_add(1, std::sync::atomic::Ordering::SeqCst) >= max {
        clients.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
        return (
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            axum::Json(serde_json::json!({"error": format!(
                "{max} live clients are connected, the most allowed (--max-live-clients)")})),
        )
            .into_response();
    }
    let slot = ClientSlot(clients);
    ws.max_message_size(64 * 1024)
        .on_upgrade(move |socket| async move {
            serve(state, socket).await;
            drop(slot);
        })
}

async fn serve(state: AppState, mut socket: WebSocket) {
    let mut events = state.live.events.subscribe();
    let mut media = state.live.media.subscribe();
    let hello =
        serde_json::json!({"type": "hello", "protocol": boothcap_protocol::protocol_version()});
    let first = [
        hello.to_string(),
        nodes_json(&state),
        session_json(&state).await,
        state.live.spray_now(),
    ];
    for text in first {
        match tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Text(text.into()))).await {
            Ok(Ok(())) => {}
            _ => return,
        }
    }
    loop {
        let msg = tokio::select! {
            _ = state.shutdown.cancelled() => break,
            m = events.recv() => m,
            m = media.recv() => m,
            incoming = socket.recv() => match incoming {
                // Live clients only listen; anything they send is ignored, a close ends it.
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => continue,
            },
        };
        let out = match msg {
            Ok(LiveMsg::Text(t)) => Message::Text(t),
            Ok(LiveMsg::Binary(b)) => Message::Binary(b),
            Err(broadcast::error::RecvError::Lagged(_)) => continue,
            Err(broadcast::error::RecvError::Closed) => break,
        };
        match tokio::time::timeout(SEND_TIMEOUT, socket.send(out)).await {
            Ok(Ok(())) => {}
            Ok(Err(_)) => break,
            Err(_) => {
                tracing::info!("dropping a live client that stopped reading");
                return;
            }
        }
    }
    let _ = tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Close(None))).await;
}
