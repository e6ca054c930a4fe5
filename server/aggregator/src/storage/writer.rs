//! The batching writer task: the one owner of live writes (frames, observations, samples,
//! cloud keyframes, trigger events, acks), committing in few transactions and raising each
//! node's ack watch only after the commit that holds its rows.
use std::sync::Arc;
use std::time::Duration;

use boothcap_geometry::fusion::FusedSample;
use boothcap_protocol::MarkerSample;
use sqlx::SqlitePool;
use tokio::sync::{mpsc, oneshot, watch};

use super::samples::{ROWS_PER_INSERT, insert_sample_rows};
use super::{Keyframe, Storage};

/// One raw observation row: session, node, seq, index in its batch, the sample.
type ObservationRow<'a> = (i64, &'a str, u64, usize, &'a MarkerSample);

/// A batch of live data for the writer.
#[derive(Debug)]
pub enum WriteOp {
    /// One camera frame of a recording, with its raw observations.
    Frame {
        session_id: i64,
        node: Arc<str>,
        seq: u64,
        t_capture_ns: i64,
        t_ns: i64,
        markers: Vec<MarkerSample>,
    },
    /// A cloud keyframe of a recording (best effort: sent with `try_send`, never waited for).
    Cloud {
        session_id: i64,
        keyframe: Keyframe,
        t_capture_ns: i64,
    },
    /// Fused samples of a recording.
    Samples {
        session_id: i64,
        samples: Vec<FusedSample>,
    },
    /// Acknowledge `seq` of a node once everything queued before it is committed.
    Ack {
        node: Arc<str>,
        /// The node's boot id (protocol 1.1); `None` for a 1.0 node (one mark per node).
        run: Option<Arc<str>>,
        seq: u64,
        to: Arc<watch::Sender<u64>>,
    },
    /// A spray event of a recording found live from the trigger marker (`crate::spray`). Stored
    /// only while the session still records: the final derivation at its stop replaces the live
    /// ones, and an event queued late must not come back after it.
    TriggerEvent {
        session_id: i64,
        t_ns: i64,
        kind: &'static str,
    },
    /// Answer once everything queued before it is committed.
    Flush(oneshot::Sender<()>),
}
impl Storage {
    /// Starts the batching writer; it ends when every sender is dropped, after a last commit.
    pub fn spawn_writer(
        &self,
        capacity: usize,
        health: Arc<crate::maintenance::Health>,
    ) -> (mpsc::Sender<WriteOp>, tokio::task::JoinHandle<()>) {
        let (tx, rx) = mpsc::channel(capacity);
        let pool = self.pool.clone();
        let handle = tokio::spawn(writer(pool, rx, health));
        (tx, handle)
    }
}

/// Longest time a row waits in memory before its commit.
const BATCH_WINDOW: Duration = Duration::from_millis(50);
const BATCH_OPS: usize = 2048;

async fn writer(
    pool: SqlitePool,
    mut rx: mpsc::Receiver<WriteOp>,
    health: Arc<crate::maintenance::Health>,
) {
    let mut batch: Vec<WriteOp> = Vec::new();
    loop {
        let Some(first) = rx.recv().await else { break };
        batch.push(first);
        let deadline = tokio::time::Instant::now() + BATCH_WINDOW;
        while batch.len() < BATCH_OPS {
            match tokio::time::timeout_at(deadline, rx.recv()).await {
                Ok(Some(op)) => batch.push(op),
                Ok(None) | Err(_) => break,
            }
        }
        commit_with_retry(&pool, &mut batch, &health).await;
    }
    if !batch.is_empty() {
        commit_with_retry(&pool, &mut batch, &health).await;
    }
}

/// Whether a failed commit may succeed later as it is (a busy or locked database, a full disk,
/// an I/O error), as opposed to an operation the database rejects (a constraint, a type).
fn is_transient(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Database(d) => {
            let code = d.code().and_then(|c| c.parse::<i32>().ok()).unwrap_or(0) & 0xff;
            // SQLITE_BUSY, LOCKED, IOERR, FULL, CANTOPEN, PROTOCOL.
            matches!(code, 5 | 6 | 10 | 13 | 14 | 15)
        }
        sqlx::Error::Io(_) | sqlx::Error::PoolTimedOut | sqlx::Error::WorkerCrashed => true,
        _ => false,
    }
}

/// What an operation is, for an error message.
fn describe(op: &WriteOp) -> String {
    match op {
        WriteOp::Frame {
            session_id,
            node,
            seq,
            ..
        } => format!("frame {seq} of node {node} in session {session_id}"),
        WriteOp::Samples {
            session_id,
            samples,
        } => format!("{} fused samples of session {session_id}", samples.len()),
        WriteOp::Ack { node, seq, .. } => format!("durable seq {seq} of node {node}"),
        WriteOp::TriggerEvent {
            session_id,
            t_ns,
            kind,
        } => format!("live event {kind} at {t_ns} of session {session_id}"),
        _ => "a write".to_owned(),
    }
}

/// Commits a batch. A transient failure is retried (with backoff) until it succeeds, and is
/// reported on `/healthz` meanwhile: nothing is acknowledged, so nodes keep their backlogs and
/// the queue's bound makes ingest wait. A rejected operation is isolated by committing the batch
/// one operation at a time; what the database still rejects is logged, counted and skipped, so
/// one bad row (e.g. for a session deleted meanwhile) cannot stall every node forever.
async fn commit_with_retry(
    pool: &SqlitePool,
    batch: &mut Vec<WriteOp>,
    health: &crate::maintenance::Health,
) {
    let mut delay = Duration::from_millis(100);
    loop {
        match commit(pool, batch).await {
            Ok(()) => {
                health.storage_ok();
                break;
            }
            Err(e) if is_transient(&e) => {
                health.storage_failing(&format!(
                    "storage commit of {} ops failed, retrying: {e}",
                    batch.len()
                ));
                tokio::time::sleep(delay).await;
                delay = (delay * 2).min(Duration::from_secs(5));
            }
            Err(e) => {
                tracing::error!(
                    "storage commit of {} ops rejected ({e}); committing them one by one",
                    batch.len()
                );
                for op in batch.iter() {
                    let mut delay = Duration::from_millis(100);
                    loop {
                        match commit(pool, std::slice::from_ref(op)).await {
                            Ok(()) => break,
                            Err(e) if is_transient(&e) => {
                                health.storage_failing(&format!(
                                    "storage commit failed, retrying: {e}"
                                ));
                                tokio::time::sleep(delay).await;
                                delay = (delay * 2).min(Duration::from_secs(5));
                            }
                            Err(e) => {
                                health.storage_rejected(&format!("{}: {e}", describe(op)));
                                break;
                            }
                        }
                    }
                }
                health.storage_ok();
                break;
            }
        }
    }
    // Acknowledge and answer flushes only after the commit.
    for op in batch.drain(..) {
        match op {
            WriteOp::Ack { seq, to, .. } => {
                to.send_if_modified(|v| {
                    let newer = seq > *v;
                    if newer {
                        *v = seq;
                    }
                    newer
                });
            }
            WriteOp::Flush(done) => {
                let _ = done.send(());
            }
            WriteOp::Frame { .. }
            | WriteOp::Samples { .. }
            | WriteOp::Cloud { .. }
            | WriteOp::TriggerEvent { .. } => {}
        }
    }
}

async fn commit(pool: &SqlitePool, batch: &[WriteOp]) -> Result<(), sqlx::Error> {
    let mut frames: Vec<(i64, &str, u64, i64, i64, usize)> = Vec::new();
    let mut observations: Vec<ObservationRow<'_>> = Vec::new();
    let mut samples: Vec<(i64, &FusedSample)> = Vec::new();
    let mut acks: Vec<(&str, &Option<Arc<str>>, u64)> = Vec::new();
    let mut clouds = Vec::new();
    let mut events: Vec<(i64, i64, &str)> = Vec::new();
    for op in batch {
        match op {
            WriteOp::Frame {
                session_id,
                node,
                seq,
                t_capture_ns,
                t_ns,
                markers,
            } => {
                frames.push((*session_id, node, *seq, *t_capture_ns, *t_ns, markers.len()));
                // A resent frame's rows have the keys of the stored ones and are ignored.
                for (idx, m) in markers.iter().enumerate() {
                    observations.push((*session_id, node, *seq, idx, m));
                }
            }
            WriteOp::Samples {
                session_id,
                samples: s,
            } => samples.extend(s.iter().map(|s| (*session_id, s))),
            WriteOp::Cloud {
                session_id,
                keyframe,
                t_capture_ns,
            } => clouds.push((*session_id, keyframe, *t_capture_ns)),
            // Only a node's highest sequence number in the batch matters.
            WriteOp::Ack { node, run, seq, .. } => {
                match acks.iter_mut().find(|(n, r, _)| *n == &**node && *r == run) {
                    Some(a) => a.2 = a.2.max(*seq),
                    None => acks.push((node, run, *seq)),
                }
            }
            WriteOp::TriggerEvent {
                session_id,
                t_ns,
                kind,
            } => events.push((*session_id, *t_ns, kind)),
            WriteOp::Flush(_) => {}
        }
    }
    let mut tx = pool.begin().await?;
    for chunk in frames.chunks(ROWS_PER_INSERT) {
        let mut qb = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
            "INSERT OR IGNORE INTO frames (session_id, node, seq, t_capture_ns, t_ns, markers) ",
        );
        qb.push_values(chunk, |mut b, f| {
            b.push_bind(f.0)
                .push_bind(f.1)
                .push_bind(f.2 as i64)
                .push_bind(f.3)
                .push_bind(f.4)
                .push_bind(f.5 as i64);
        });
        qb.build().execute(&mut *tx).await?;
    }
    for chunk in observations.chunks(ROWS_PER_INSERT) {
        let mut qb = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
            "INSERT OR IGNORE INTO observations (session_id, node, seq, idx, marker, flags, \
             u_px, v_px, area_px, x_m, y_m, z_m, sx_m, sy_m, sz_m) ",
        );
        qb.push_values(chunk, |mut b, (session_id, node, seq, idx, m)| {
            let pos = m.has_position();
            let opt = |v: f32| pos.then_some(f64::from(v));
            b.push_bind(*session_id)
                .push_bind(*node)
                .push_bind(*seq as i64)
                .push_bind(*idx as i64)
                .push_bind(m.name.as_str())
                .push_bind(i64::from(m.flags))
                .push_bind(f64::from(m.u_px))
                .push_bind(f64::from(m.v_px))
                .push_bind(i64::from(m.area_px))
                .push_bind(opt(m.position_m[0]))
                .push_bind(opt(m.position_m[1]))
                .push_bind(opt(m.position_m[2]))
                .push_bind(opt(m.sigma_m[0]))
                .push_bind(opt(m.sigma_m[1]))
                .push_bind(opt(m.sigma_m[2]));
        });
        qb.build().execute(&mut *tx).await?;
    }
    insert_sample_rows(&mut tx, &samples).await?;
    for (session_id, k, t_capture_ns) in clouds {
        let pose = k
            .booth_from_camera
            .map(|m| serde_json::to_string(&m).unwrap_or_default());
        sqlx::query(
            "INSERT OR IGNORE INTO cloud_keyframes (session_id, node, t_ns, t_capture_ns, \
             quantum_m, count, points, booth_from_camera) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(session_id)
        .bind(&k.node)
        .bind(k.t_ns)
        .bind(t_capture_ns)
        .bind(k.quantum_m)
        .bind(k.count as i64)
        .bind(&k.points)
        .bind(pose)
        .execute(&mut *tx)
        .await?;
    }
    for (session_id, t_ns, kind) in events {
        sqlx::query(
            "INSERT INTO events (session_id, t_ns, kind, source) SELECT ?, ?, ?, 'trigger' \
             WHERE EXISTS (SELECT 1 FROM sessions WHERE id = ? AND status = 'recording')",
        )
        .bind(session_id)
        .bind(t_ns)
        .bind(kind)
        .bind(session_id)
        .execute(&mut *tx)
        .await?;
    }
    let now = crate::now_ns();
    for (node, run, seq) in acks {
        match run {
            None => {
                sqlx::query(
                    "INSERT INTO node_seqs (node, durable_seq) VALUES (?, ?) \
                     ON CONFLICT(node) DO UPDATE SET \
                     durable_seq = MAX(durable_seq, excluded.durable_seq)",
                )
                .bind(node)
                .bind(seq as i64)
                .execute(&mut *tx)
                .await?;
            }
            Some(run) => {
                sqlx::query(
                    "INSERT INTO node_runs (node, boot_id, durable_seq, updated_ns) \
                     VALUES (?, ?, ?, ?) ON CONFLICT(node, boot_id) DO UPDATE SET \
                     durable_seq = MAX(durable_seq, excluded.durable_seq), \
                     updated_ns = excluded.updated_ns",
                )
                .bind(node)
                .bind(&**run)
                .bind(seq as i64)
                .bind(now)
                .execute(&mut *tx)
                .await?;
            }
        }
    }
    tx.commit().await
}
