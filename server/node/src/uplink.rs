//! The uplink: a WebSocket client to the aggregator that reconnects with backoff, answers clock
//! pings, and keeps every marker batch in a bounded backlog (in memory, and on disk when
//! configured) until the aggregator acknowledges it, resending the backlog after each reconnect.
//! Marker batches go out in sequence order at a bounded rate, so a long backlog is resent without
//! tripping the aggregator's rate limit. Clouds and previews are best effort.

use std::path::PathBuf;
use std::time::Duration;

use boothcap_protocol::{Control, Data, Hello, NodeConfig};
use futures_util::{SinkExt, StreamExt};
use tokio::sync::mpsc;
use tokio_tungstenite::Connector;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_util::sync::CancellationToken;

use crate::backlog::Backlog;

/// Uplink settings.
#[derive(Clone, Debug)]
pub struct UplinkConfig {
    /// `ws://HOST:PORT` (the `/ws/ingest` path is added when missing).
    pub url: String,
    pub token: Option<String>,
    /// Most unacknowledged marker batches kept; past it the oldest are dropped (and counted).
    pub max_backlog: usize,
    /// Mirror the backlog to `DIR/backlog.bin`, so a restarted node resends it.
    pub backlog_dir: Option<PathBuf>,
    /// Most marker batches sent per second (live and resent together); keep it under the
    /// aggregator's per-node limit (400 by default).
    pub max_send_rate_hz: f64,
    /// The tracking configuration in use, shared with capture: reported to the aggregator after
    /// each connect, and replaced by a `Config` the aggregator pushes (once it checks). `None`
    /// ignores pushed configs (a synthetic load generator has no tracker).
    pub node_config: Option<std::sync::Arc<tokio::sync::watch::Sender<NodeConfig>>>,
    /// TLS client settings for a `wss://` URL; `None` trusts the webpki roots only.
    pub tls: Option<std::sync::Arc<rustls::ClientConfig>>,
}

impl UplinkConfig {
    pub fn new(url: &str) -> Self {
        Self {
            url: url.to_owned(),
            token: None,
            // Ten minutes of 30 fps frames.
            max_backlog: 18_000,
            backlog_dir: None,
            max_send_rate_hz: 300.0,
            node_config: None,
            tls: None,
        }
    }
}

/// Counters of the uplink, for tests and logs.
#[derive(Clone, Debug, Default)]
pub struct UplinkStats {
    pub connects: u64,
    pub resent: u64,
    pub backlog_dropped: u64,
    pub acked_seq: Option<u64>,
    /// Why the last connection attempt failed or the last connection ended (`None` while
    /// connected), e.g. a certificate that does not verify.
    pub last_error: Option<String>,
}

/// The node's clock, shared with the capture side.
pub type Clock = std::sync::Arc<dyn Fn() -> i64 + Send + Sync>;

fn ingest_url(url: &str) -> String {
    let trimmed = url.trim_end_matches('/');
    if trimmed.ends_with("/ws/ingest") {
        trimmed.to_owned()
    } else {
        format!("{trimmed}/ws/ingest")
    }
}

/// A failed connect in words; a certificate that does not verify says so and how to fix it.
fn connect_error(e: tokio_tungstenite::tungstenite::Error) -> String {
    use tokio_tungstenite::tungstenite::Error;
    // tokio-rustls reports handshake failures as I/O errors wrapping the rustls error.
    let tls = match &e {
        Error::Tls(t) => Some(t.to_string()),
        Error::Io(io) => io
            .get_ref()
            .and_then(|inner| inner.downcast_ref::<rustls::Error>())
            .map(|r| r.to_string()),
        _ => None,
    };
    match tls {
        Some(why) => format!(
            "TLS: {why} (is the aggregator's certificate, or its CA given with --ca, trusted \
             here?)"
        ),
        None => e.to_string(),
    }
}

enum Ended {
    Shutdown,
    /// The connection dropped or was closed; reconnect.
    Lost(String),
    /// The aggregator closed it as going away (its orderly shutdown or restart); reconnect.
    Away(String),
}

/// Runs until `shutdown` or until `rx` closes and the backlog is acknowledged (or 5 s pass).
pub async fn run(
    config: UplinkConfig,
    hello: Hello,
    clock: Clock,
    mut rx: mpsc::Receiver<Data>,
    shutdown: CancellationToken,
    stats: tokio::sync::watch::Sender<UplinkStats>,
) {
    let mut backlog = match &config.backlog_dir {
        Some(dir) => match Backlog::on_disk(dir, config.max_backlog) {
            Ok(b) => {
                if !b.is_empty() {
                    tracing::info!(
                        "node {}: {} unacknowledged batches from a previous run in {}",
                        hello.node,
                        b.len(),
                        dir.display()
                    );
                }
                b
            }
            Err(e) => {
                tracing::error!(
                    "node {}: backlog dir {}: {e}; keeping the backlog in memory only",
                    hello.node,
                    dir.display()
                );
                Backlog::in_memory(config.max_backlog)
            }
        },
        None => Backlog::in_memory(config.max_backlog),
    };
    let mut backoff = Duration::from_millis(200);
    let mut input_done = false;
    loop {
        if shutdown.is_cancelled() {
            return;
        }
        match session(
            &config,
            &hello,
            &clock,
            &mut rx,
            &mut backlog,
            &mut input_done,
            &shutdown,
            &stats,
        )
        .await
        {
            Ok(Ended::Shutdown) => return,
            Ok(Ended::Lost(why)) => {
                tracing::warn!("node {}: connection lost: {why}", hello.node);
                stats.send_modify(|s| s.last_error = Some(why));
                backoff = Duration::from_millis(200);
            }
            Ok(Ended::Away(why)) => {
                tracing::info!("node {}: {why}; reconnecting", hello.node);
                stats.send_modify(|s| s.last_error = Some(why));
                backoff = Duration::from_millis(200);
            }
            Err(why) => {
                tracing::warn!(
                    "node {}: cannot connect to {}: {why}",
                    hello.node,
                    config.url
                );
                stats.send_modify(|s| s.last_error = Some(why));
            }
        }
        if input_done && backlog.is_empty() {
            return;
        }
        // While waiting, keep taking frames so capture never blocks, holding marker batches.
        let wait = tokio::time::sleep(backoff);
        tokio::pin!(wait);
        loop {
            tokio::select! {
                _ = &mut wait => break,
                _ = shutdown.cancelled() => return,
                data = rx.recv(), if !input_done => match data {
                    Some(d) => {
                        hold(&mut backlog, d, &stats);
                    }
                    None => input_done = true,
                },
            }
        }
        backoff = (backoff * 2).min(Duration::from_secs(5));
    }
}

/// Keeps a marker batch in the backlog; returns the encoded message of anything else.
fn hold(
    backlog: &mut Backlog,
    data: Data,
    stats: &tokio::sync::watch::Sender<UplinkStats>,
) -> Option<Vec<u8>> {
    let bytes = data.encode();
    match &data {
        Data::Markers(b) => {
            let before = backlog.dropped;
            backlog.push(b.seq, bytes);
            if backlog.dropped > before {
                stats.send_modify(|s| s.backlog_dropped = backlog.dropped);
            }
            None
        }
        _ => Some(bytes),
    }
}

#[allow(clippy::too_many_arguments)]
async fn session(
    config: &UplinkConfig,
    hello: &Hello,
    clock: &Clock,
    rx: &mut mpsc::Receiver<Data>,
    backlog: &mut Backlog,
    input_done: &mut bool,
    shutdown: &CancellationToken,
    stats: &tokio::sync::watch::Sender<UplinkStats>,
) -> Result<Ended, String> {
    let mut request = ingest_url(&config.url)
        .into_client_request()
        .map_err(|e| format!("bad aggregator URL {:?}: {e}", config.url))?;
    if let Some(token) = &config.token {
        let value = HeaderValue::from_str(&format!("Bearer {token}"))
            .map_err(|_| "the token holds characters not allowed in a header".to_owned())?;
        request.headers_mut().insert("authorization", value);
    }
    let ws_config =
        WebSocketConfig::default().max_message_size(Some(boothcap_protocol::MAX_MESSAGE_BYTES));
    // The URL's scheme alone decides: a wss:// aggregator is verified or not used at all.
    let connector = if crate::tls::is_tls_url(&config.url) {
        let tls = match &config.tls {
            Some(tls) => tls.clone(),
            None => crate::tls::client_config(None).map_err(|e| e.to_string())?,
        };
        Connector::Rustls(tls)
    } else {
        Connector::Plain
    };
    let connect = tokio_tungstenite::connect_async_tls_with_config(
        request,
        Some(ws_config),
        true,
        Some(connector),
    );
    let (mut ws, _) = tokio::time::timeout(Duration::from_secs(5), connect)
        .await
        .map_err(|_| "timed out".to_owned())?
        .map_err(connect_error)?;
    ws.send(Message::text(Control::Hello(hello.clone()).to_json()))
        .await
        .map_err(|e| e.to_string())?;
    // The welcome says what is already durable, so only the rest is resent, and which minor
    // version the aggregator reads (a 1.1 one gets marker batches without time offsets).
    let welcome = tokio::time::timeout(Duration::from_secs(5), ws.next())
        .await
        .map_err(|_| "no welcome within 5 s".to_owned())?;
    let peer_minor = match welcome {
        Some(Ok(Message::Text(t))) => match Control::from_json(&t) {
            Ok(Control::Welcome(w)) => {
                if let Some(d) = w.durable_seq {
                    backlog.prune(d);
                }
                boothcap_protocol::minor_version(&w.protocol)
            }
            other => return Err(format!("expected a welcome, got {other:?}")),
        },
        Some(Ok(Message::Close(frame))) => {
            return Err(format!(
                "refused: {}",
                frame.map(|f| f.reason.to_string()).unwrap_or_default()
            ));
        }
        other => return Err(format!("expected a welcome, got {other:?}")),
    };
    stats.send_modify(|s| {
        s.connects += 1;
        s.last_error = None;
    });
    if let Some(current) = &config.node_config {
        let echo = Control::Config(current.borrow().clone());
        ws.send(Message::text(echo.to_json()))
            .await
            .map_err(|e| e.to_string())?;
    }
    tracing::info!(
        "node {}: connected, resending {} batches",
        hello.node,
        backlog.len()
    );
    // Marker batches go out in sequence order from the backlog: the aggregator treats a batch
    // at or below the highest it accepted as a duplicate, so a live batch must never overtake a
    // resent one. A token bucket bounds the rate.
    let resend_until = backlog.after(None).last().map(|(s, _)| *s);
    let mut sent_upto: Option<u64> = None;
    let rate = config.max_send_rate_hz.max(1.0);
    let burst = (rate / 4.0).max(1.0);
    let mut tokens = burst;
    let mut refilled = tokio::time::Instant::now();
    let mut drain_deadline: Option<tokio::time::Instant> = None;
    loop {
        let now = tokio::time::Instant::now();
        tokens = (tokens + now.duration_since(refilled).as_secs_f64() * rate).min(burst);
        refilled = now;
        let mut sent = 0u64;
        let mut resent = 0u64;
        for (seq, bytes) in backlog.after(sent_upto) {
            if tokens < 1.0 {
                break;
            }
            tokens -= 1.0;
            let bytes = boothcap_protocol::binary::for_peer(bytes, peer_minor).into_owned();
            ws.feed(Message::binary(bytes))
                .await
                .map_err(|e| e.to_string())?;
            sent_upto = Some(*seq);
            sent += 1;
            if resend_until.is_some_and(|r| *seq <= r) {
                resent += 1;
            }
        }
        if sent > 0 {
            ws.flush().await.map_err(|e| e.to_string())?;
        }
        if resent > 0 {
            stats.send_modify(|s| s.resent += resent);
        }
        let behind = backlog.after(sent_upto).next().is_some();
        if *input_done && backlog.is_empty() {
            let _ = ws.close(None).await;
            return Ok(Ended::Shutdown);
        }
        if *input_done && drain_deadline.is_none() {
            drain_deadline = Some(tokio::time::Instant::now() + Duration::from_secs(5));
        }
        let deadline = drain_deadline
            .unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            _ = shutdown.cancelled() => {
                let _ = ws.close(None).await;
                return Ok(Ended::Shutdown);
            }
            _ = tokio::time::sleep_until(deadline) => {
                let _ = ws.close(None).await;
                return Ok(Ended::Shutdown);
            }
            // Out of tokens with batches waiting: come back when the next one is due.
            _ = tokio::time::sleep(Duration::from_secs_f64(1.0 / rate)), if behind => {}
            data = rx.recv(), if !*input_done => match data {
                Some(d) => {
                    if let Some(bytes) = hold(backlog, d, stats) {
                        ws.send(Message::binary(bytes)).await.map_err(|e| e.to_string())?;
                    }
                }
                None => *input_done = true,
            },
            incoming = ws.next() => match incoming {
                Some(Ok(Message::Text(t))) => match Control::from_json(&t) {
                    Ok(Control::Ping { id, t_agg_ns }) => {
                        let pong = Control::Pong { id, t_agg_ns, t_node_ns: clock() };
                        ws.send(Message::text(pong.to_json())).await.map_err(|e| e.to_string())?;
                    }
                    Ok(Control::Ack { seq }) => {
                        backlog.prune(seq);
                        stats.send_modify(|s| s.acked_seq = Some(seq));
                    }
                    Ok(Control::Config(pushed)) => {
                        let answer = match (&config.node_config, boothcap_capture::parse_config(&pushed)) {
                            (None, _) => Control::Error { reason: "this node takes no config".into() },
                            (Some(_), Err(reason)) => {
                                tracing::warn!("node {}: refusing a config: {reason}", hello.node);
                                Control::Error { reason }
                            }
                            (Some(current), Ok(_)) => {
                                tracing::info!("node {}: new config: markers {:?}", hello.node, pushed.markers);
                                current.send_replace(pushed.clone());
                                // The echo tells the aggregator what is in use now.
                                Control::Config(pushed)
                            }
                        };
                        ws.send(Message::text(answer.to_json())).await.map_err(|e| e.to_string())?;
                    }
                    Ok(Control::Error { reason }) => tracing::warn!("aggregator says: {reason}"),
                    Ok(other) => tracing::debug!("ignoring {other:?}"),
                    Err(e) => tracing::warn!("node {}: {e}", hello.node),
                },
                Some(Ok(Message::Close(frame))) => {
                    let away = frame.as_ref().is_some_and(|f| f.code == CloseCode::Away);
                    let why = format!(
                        "closed by the aggregator: {}",
                        frame.map(|f| f.reason.to_string()).unwrap_or_default()
                    );
                    return Ok(if away { Ended::Away(why) } else { Ended::Lost(why) });
                }
                Some(Ok(_)) => {}
                Some(Err(e)) => return Ok(Ended::Lost(e.to_string())),
                None => return Ok(Ended::Lost("connection closed".into())),
            }
        }
    }
}
