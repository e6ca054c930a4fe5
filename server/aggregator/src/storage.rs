//! SQLite storage: the only module that writes SQL.
//!
//! One batching writer task owns all writes of live data (frames, observations, fused samples,
//! acknowledgements), so a recording's rows go to disk in few transactions and the node's
//! acknowledgements follow their rows' commit. Reads and rare writes (sessions) use the pool.

use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use boothcap_formats::PathSample;
use boothcap_geometry::fusion::FusedSample;
use boothcap_protocol::MarkerSample;
use serde::Serialize;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Row, SqlitePool};
use thiserror::Error;
use tokio::sync::{mpsc, oneshot, watch};

/// Why a storage operation failed.
#[derive(Debug, Error)]
pub enum StorageError {
    #[error("cannot create data dir {path}: {source}")]
    DataDir {
        path: String,
        source: std::io::Error,
    },
    #[error("database error: {0}")]
    Sql(#[from] sqlx::Error),
    #[error("migration failed: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("another session is recording")]
    AlreadyRecording,
    #[error("the storage writer has stopped")]
    WriterGone,
}

/// A session as the REST API shows it.
#[derive(Clone, Debug, Serialize)]
pub struct Session {
    pub id: i64,
    pub name: String,
    pub operator: Option<String>,
    pub part: Option<String>,
    pub notes: Option<String>,
    pub status: String,
    pub started_at: String,
    pub stopped_at: Option<String>,
    pub started_at_ns: i64,
    pub stopped_at_ns: Option<i64>,
    pub samples: i64,
    pub duration_s: f64,
    pub calibration_id: Option<i64>,
}

/// What a new session says of itself.
#[derive(Clone, Debug, Default)]
pub struct NewSession {
    pub name: String,
    pub operator: Option<String>,
    pub part: Option<String>,
    pub notes: Option<String>,
    pub calibration_json: Option<String>,
}

/// A stored raw observation (camera frame, aggregator time).
#[derive(Clone, Debug)]
pub struct RawObservation {
    pub node: String,
    pub t_ns: i64,
    pub marker: String,
    pub position_m: [f64; 3],
    pub sigma_m: [f64; 3],
}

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
    /// Fused samples of a recording.
    Samples {
        session_id: i64,
        samples: Vec<FusedSample>,
    },
    /// Acknowledge `seq` of a node once everything queued before it is committed.
    Ack {
        node: Arc<str>,
        seq: u64,
        to: Arc<watch::Sender<u64>>,
    },
    /// Answer once everything queued before it is committed.
    Flush(oneshot::Sender<()>),
}

/// Formats ns since the epoch as RFC 3339 UTC with milliseconds.
pub fn rfc3339(t_ns: i64) -> String {
    let t = std::time::UNIX_EPOCH + Duration::from_nanos(t_ns.max(0) as u64);
    humantime::format_rfc3339_millis(t).to_string()
}

/// The database pool and its queries.
#[derive(Clone, Debug)]
pub struct Storage {
    pool: SqlitePool,
}

const SESSION_COLUMNS: &str = "s.id, s.name, s.operator, s.part, s.notes, s.status, \
     s.started_at_ns, s.stopped_at_ns, s.calibration_id, \
     (SELECT COUNT(*) FROM samples x WHERE x.session_id = s.id) AS samples";

fn session_from_row(row: &sqlx::sqlite::SqliteRow) -> Result<Session, sqlx::Error> {
    let started_at_ns: i64 = row.try_get("started_at_ns")?;
    let stopped_at_ns: Option<i64> = row.try_get("stopped_at_ns")?;
    let end = stopped_at_ns.unwrap_or_else(crate::now_ns);
    Ok(Session {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        operator: row.try_get("operator")?,
        part: row.try_get("part")?,
        notes: row.try_get("notes")?,
        status: row.try_get("status")?,
        started_at: rfc3339(started_at_ns),
        stopped_at: stopped_at_ns.map(rfc3339),
        started_at_ns,
        stopped_at_ns,
        samples: row.try_get("samples")?,
        duration_s: (end - started_at_ns).max(0) as f64 * 1e-9,
        calibration_id: row.try_get("calibration_id")?,
    })
}

impl Storage {
    /// Opens (creating when missing) `boothcap.sqlite` in `data_dir`, in WAL mode, and migrates it.
    pub async fn open(data_dir: &Path) -> Result<Self, StorageError> {
        std::fs::create_dir_all(data_dir).map_err(|source| StorageError::DataDir {
            path: data_dir.display().to_string(),
            source,
        })?;
        let path = data_dir.join("boothcap.sqlite");
        let options = SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // In WAL mode NORMAL loses nothing on a process crash, only on power loss.
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(5));
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await?;
        sqlx::migrate!("../../migrations").run(&pool).await?;
        Ok(Self { pool })
    }

    /// Marks sessions left `recording` by a crash as `interrupted`; returns their ids and start
    /// times, so data captured before the crash that nodes resend can still join them.
    pub async fn recover_interrupted(&self) -> Result<Vec<(i64, i64)>, StorageError> {
        let rows = sqlx::query(
            "UPDATE sessions SET status = 'interrupted', stopped_at_ns = COALESCE( \
               (SELECT MAX(t_ns) FROM samples x WHERE x.session_id = sessions.id), started_at_ns) \
             WHERE status = 'recording' RETURNING id, started_at_ns",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| Ok((r.try_get("id")?, r.try_get("started_at_ns")?)))
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// Deletes every stopped or interrupted session that ended before `before_ns`; returns their
    /// ids (data retention).
    pub async fn delete_sessions_ended_before(
        &self,
        before_ns: i64,
    ) -> Result<Vec<i64>, StorageError> {
        let rows = sqlx::query(
            "DELETE FROM sessions WHERE status != 'recording' \
             AND COALESCE(stopped_at_ns, started_at_ns) < ? RETURNING id",
        )
        .bind(before_ns)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| r.try_get("id"))
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    pub async fn create_session(
        &self,
        new: &NewSession,
        started_at_ns: i64,
    ) -> Result<Session, StorageError> {
        let result = sqlx::query(
            "INSERT INTO sessions (name, operator, part, notes, status, started_at_ns, calibration) \
             VALUES (?, ?, ?, ?, 'recording', ?, ?)",
        )
        .bind(&new.name)
        .bind(&new.operator)
        .bind(&new.part)
        .bind(&new.notes)
        .bind(started_at_ns)
        .bind(&new.calibration_json)
        .execute(&self.pool)
        .await;
        let id = match result {
            Ok(done) => done.last_insert_rowid(),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                return Err(StorageError::AlreadyRecording);
            }
            Err(e) => return Err(e.into()),
        };
        self.session(id)
            .await?
            .ok_or(StorageError::Sql(sqlx::Error::RowNotFound))
    }

    pub async fn stop_session(&self, id: i64, stopped_at_ns: i64) -> Result<(), StorageError> {
        sqlx::query(
            "UPDATE sessions SET status = 'stopped', stopped_at_ns = ? \
             WHERE id = ? AND status = 'recording'",
        )
        .bind(stopped_at_ns)
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    pub async fn session(&self, id: i64) -> Result<Option<Session>, StorageError> {
        let row = sqlx::query(&format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s WHERE s.id = ?"
        ))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.as_ref().map(session_from_row).transpose()?)
    }

    pub async fn recording_session(&self) -> Result<Option<Session>, StorageError> {
        let row = sqlx::query(&format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s WHERE s.status = 'recording'"
        ))
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.as_ref().map(session_from_row).transpose()?)
    }

    /// All sessions, newest first.
    pub async fn sessions(&self) -> Result<Vec<Session>, StorageError> {
        let rows = sqlx::query(&format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s ORDER BY s.started_at_ns DESC, s.id DESC"
        ))
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .iter()
            .map(session_from_row)
            .collect::<Result<_, _>>()?)
    }

    /// Deletes a session that is not recording; returns whether one was deleted.
    pub async fn delete_session(&self, id: i64) -> Result<bool, StorageError> {
        let done = sqlx::query("DELETE FROM sessions WHERE id = ? AND status != 'recording'")
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(done.rows_affected() > 0)
    }

    /// The fused path of a session, in time order.
    pub async fn path(&self, id: i64) -> Result<Vec<PathSample>, StorageError> {
        let rows = sqlx::query(
            "SELECT target, t_ns, x_m, y_m, z_m, qw, qx, qy, qz, speed_mps, views, residual_m, \
             predicted FROM samples WHERE session_id = ? ORDER BY t_ns, target",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let q: [Option<f64>; 4] = [
                    r.try_get("qw")?,
                    r.try_get("qx")?,
                    r.try_get("qy")?,
                    r.try_get("qz")?,
                ];
                let views: String = r.try_get("views")?;
                Ok(PathSample {
                    t_ns: r.try_get("t_ns")?,
                    target: r.try_get("target")?,
                    position_m: [r.try_get("x_m")?, r.try_get("y_m")?, r.try_get("z_m")?],
                    orientation: match q {
                        [Some(w), Some(x), Some(y), Some(z)] => Some([w, x, y, z]),
                        _ => None,
                    },
                    speed_mps: r.try_get("speed_mps")?,
                    views: views
                        .split(';')
                        .filter(|v| !v.is_empty())
                        .map(str::to_owned)
                        .collect(),
                    residual_m: r.try_get("residual_m")?,
                    predicted: r.try_get::<i64, _>("predicted")? != 0,
                })
            })
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// The events of a session (`spray_on`, `spray_off`, ...), in time order: `(t_ns, kind)`.
    pub async fn events(&self, session_id: i64) -> Result<Vec<(i64, String)>, StorageError> {
        let rows =
            sqlx::query("SELECT t_ns, kind FROM events WHERE session_id = ? ORDER BY t_ns, id")
                .bind(session_id)
                .fetch_all(&self.pool)
                .await?;
        rows.iter()
            .map(|r| Ok((r.try_get("t_ns")?, r.try_get("kind")?)))
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// Sequence numbers of the frames a node delivered during a session, ascending.
    pub async fn frame_seqs(&self, session_id: i64, node: &str) -> Result<Vec<u64>, StorageError> {
        let rows =
            sqlx::query("SELECT seq FROM frames WHERE session_id = ? AND node = ? ORDER BY seq")
                .bind(session_id)
                .bind(node)
                .fetch_all(&self.pool)
                .await?;
        rows.iter()
            .map(|r| r.try_get::<i64, _>("seq").map(|s| s as u64))
            .collect::<Result<_, _>>()
            .map_err(StorageError::from)
    }

    /// `(seq, t_ns)` of the frames a node delivered during a session (aggregator time), by seq.
    pub async fn frames(
        &self,
        session_id: i64,
        node: &str,
    ) -> Result<Vec<(u64, i64)>, StorageError> {
        let rows = sqlx::query(
            "SELECT seq, t_ns FROM frames WHERE session_id = ? AND node = ? ORDER BY seq",
        )
        .bind(session_id)
        .bind(node)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| Ok((r.try_get::<i64, _>("seq")? as u64, r.try_get("t_ns")?)))
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// Raw observations of a session with depth, in aggregator time order, for re-fusing.
    pub async fn raw_observations(
        &self,
        session_id: i64,
    ) -> Result<Vec<RawObservation>, StorageError> {
        let rows = sqlx::query(
            "SELECT o.node, f.t_ns, o.marker, o.x_m, o.y_m, o.z_m, o.sx_m, o.sy_m, o.sz_m \
             FROM observations o JOIN frames f \
               ON f.session_id = o.session_id AND f.node = o.node AND f.seq = o.seq \
             WHERE o.session_id = ? AND o.x_m IS NOT NULL ORDER BY f.t_ns",
        )
        .bind(session_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(RawObservation {
                    node: r.try_get("node")?,
                    t_ns: r.try_get("t_ns")?,
                    marker: r.try_get("marker")?,
                    position_m: [r.try_get("x_m")?, r.try_get("y_m")?, r.try_get("z_m")?],
                    sigma_m: [r.try_get("sx_m")?, r.try_get("sy_m")?, r.try_get("sz_m")?],
                })
            })
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// The `booth_from_camera` poses a session was recorded with (JSON), if stored.
    pub async fn session_calibration(
        &self,
        session_id: i64,
    ) -> Result<Option<String>, StorageError> {
        let row = sqlx::query("SELECT calibration FROM sessions WHERE id = ?")
            .bind(session_id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| r.try_get("calibration")).transpose()?.flatten())
    }

    /// Replaces a session's fused samples in one transaction.
    pub async fn replace_samples(
        &self,
        session_id: i64,
        samples: &[FusedSample],
    ) -> Result<(), StorageError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("DELETE FROM samples WHERE session_id = ?")
            .bind(session_id)
            .execute(&mut *tx)
            .await?;
        insert_samples(&mut tx, session_id, samples).await?;
        tx.commit().await?;
        Ok(())
    }

    /// The highest durable marker-batch sequence number of a node.
    pub async fn durable_seq(&self, node: &str) -> Result<Option<u64>, StorageError> {
        let row = sqlx::query("SELECT durable_seq FROM node_seqs WHERE node = ?")
            .bind(node)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row
            .map(|r| r.try_get::<i64, _>("durable_seq"))
            .transpose()?
            .map(|s| s as u64))
    }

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
            WriteOp::Frame { .. } | WriteOp::Samples { .. } => {}
        }
    }
}

async fn insert_samples(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    session_id: i64,
    samples: &[FusedSample],
) -> Result<(), sqlx::Error> {
    for s in samples {
        let q = s.orientation.map(|q| [q.w, q.i, q.j, q.k]);
        sqlx::query(
            "INSERT OR REPLACE INTO samples (session_id, target, t_ns, x_m, y_m, z_m, \
             qw, qx, qy, qz, speed_mps, views, residual_m, predicted) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(session_id)
        .bind(&s.target)
        .bind(s.t_ns)
        .bind(s.position_m.x)
        .bind(s.position_m.y)
        .bind(s.position_m.z)
        .bind(q.map(|q| q[0]))
        .bind(q.map(|q| q[1]))
        .bind(q.map(|q| q[2]))
        .bind(q.map(|q| q[3]))
        .bind(s.speed_mps())
        .bind(s.views.join(";"))
        .bind(s.residual_m)
        .bind(i64::from(s.predicted))
        .execute(&mut **tx)
        .await?;
    }
    Ok(())
}

async fn commit(pool: &SqlitePool, batch: &[WriteOp]) -> Result<(), sqlx::Error> {
    let mut tx = pool.begin().await?;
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
                let fresh = sqlx::query(
                    "INSERT OR IGNORE INTO frames (session_id, node, seq, t_capture_ns, t_ns, markers) \
                     VALUES (?, ?, ?, ?, ?, ?)",
                )
                .bind(session_id)
                .bind(node.as_ref())
                .bind(*seq as i64)
                .bind(t_capture_ns)
                .bind(t_ns)
                .bind(markers.len() as i64)
                .execute(&mut *tx)
                .await?
                .rows_affected()
                    > 0;
                if !fresh {
                    continue;
                }
                for (idx, m) in markers.iter().enumerate() {
                    let pos = m.has_position();
                    let opt = |v: f32| pos.then_some(f64::from(v));
                    sqlx::query(
                        "INSERT OR IGNORE INTO observations (session_id, node, seq, idx, marker, flags, \
                         u_px, v_px, area_px, x_m, y_m, z_m, sx_m, sy_m, sz_m) \
                         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    )
                    .bind(session_id)
                    .bind(node.as_ref())
                    .bind(*seq as i64)
                    .bind(idx as i64)
                    .bind(&m.name)
                    .bind(i64::from(m.flags))
                    .bind(f64::from(m.u_px))
                    .bind(f64::from(m.v_px))
                    .bind(i64::from(m.area_px))
                    .bind(opt(m.position_m[0]))
                    .bind(opt(m.position_m[1]))
                    .bind(opt(m.position_m[2]))
                    .bind(opt(m.sigma_m[0]))
                    .bind(opt(m.sigma_m[1]))
                    .bind(opt(m.sigma_m[2]))
                    .execute(&mut *tx)
                    .await?;
                }
            }
            WriteOp::Samples {
                session_id,
                samples,
            } => insert_samples(&mut tx, *session_id, samples).await?,
            WriteOp::Ack { node, seq, .. } => {
                sqlx::query(
                    "INSERT INTO node_seqs (node, durable_seq) VALUES (?, ?) \
                     ON CONFLICT(node) DO UPDATE SET durable_seq = MAX(durable_seq, excluded.durable_seq)",
                )
                .bind(node.as_ref())
                .bind(*seq as i64)
                .execute(&mut *tx)
                .await?;
            }
            WriteOp::Flush(_) => {}
        }
    }
    tx.commit().await
}
