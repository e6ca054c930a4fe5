//! SQLite storage: the only module that writes SQL. The pool and its row types here; the
//! queries per table in the submodules (`sessions`, `samples`, `frames`, `events`,
//! `calibrations`, `nodes`, `tools`, `access`, `meshes`), and the batching writer task in [`writer`].
//!
//! One batching writer task owns all writes of live data (frames, observations, fused samples,
//! cloud keyframes, acknowledgements), so a recording's rows go to disk in few transactions and the node's
//! acknowledgements follow their rows' commit. Reads and rare writes (sessions) use the pool.

mod access;
mod calibrations;
mod events;
mod frames;
mod meshes;
mod nodes;
mod samples;
mod sessions;
mod tools;
mod writer;

pub use access::{AuditRow, TokenRow};
pub use meshes::StoredMesh;
pub use writer::WriteOp;

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use boothcap_formats::SessionEvent;
use boothcap_geometry::path::PathPoint;
use serde::{Deserialize, Serialize};
use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use thiserror::Error;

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

/// Where a session is in its life: `recording` until stopped; `interrupted` when the
/// aggregator stopped without stopping it (recovered at the next start).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SessionStatus {
    Recording,
    Stopped,
    Interrupted,
}

impl SessionStatus {
    /// The name stored in the `sessions.status` column and shown by the API.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Recording => "recording",
            Self::Stopped => "stopped",
            Self::Interrupted => "interrupted",
        }
    }
}

impl std::fmt::Display for SessionStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for SessionStatus {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "recording" => Ok(Self::Recording),
            "stopped" => Ok(Self::Stopped),
            "interrupted" => Ok(Self::Interrupted),
            other => Err(format!("unknown session status {other:?}")),
        }
    }
}

/// A session as the REST API shows it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct Session {
    pub id: i64,
    pub name: String,
    pub operator: Option<String>,
    pub part: Option<String>,
    pub notes: Option<String>,
    pub status: SessionStatus,
    pub started_at: String,
    pub stopped_at: Option<String>,
    pub started_at_ns: i64,
    pub stopped_at_ns: Option<i64>,
    pub samples: i64,
    pub duration_s: f64,
    pub calibration_id: Option<i64>,
    /// Statistics of the session's main target (see [`SessionStats`]): the stored ones, or
    /// the defaults until `crate::sessions` computes them.
    #[serde(flatten)]
    pub stats: SessionStats,
    /// Whether `stats` are the stored ones.
    #[serde(skip)]
    #[schema(ignore)]
    pub stats_cached: bool,
}

/// A session's stored samples of one target, in time order: positions (bridged = predicted)
/// and speeds.
#[derive(Clone, Debug, Default)]
pub struct TargetTrack {
    pub target: String,
    pub points: Vec<PathPoint>,
    pub speeds_mps: Vec<f64>,
}

/// Statistics of a session's path, of its main target: the one seen in the most samples (the
/// trigger marker only when there is no other).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SessionStats {
    /// The main target, `null` while the session has no samples.
    pub target: Option<String>,
    pub tracked_fraction: f64,
    pub path_length_m: f64,
    pub mean_speed_mps: f64,
    pub max_speed_mps: f64,
}

/// A stored event as the REST API shows it.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct EventRow {
    pub id: i64,
    pub t_ns: i64,
    /// Seconds from the session start.
    pub t_s: f64,
    pub kind: String,
    /// `trigger` (derived from the trigger marker) or `api` (posted).
    pub source: String,
}

impl EventRow {
    pub fn event(&self) -> SessionEvent {
        SessionEvent {
            t_ns: self.t_ns,
            kind: self.kind.clone(),
            source: self.source.clone(),
        }
    }
}

/// A stored cloud keyframe: points in the camera frame (the wire's quantised layout) and the
/// pose the camera had.
#[derive(Clone, Debug, PartialEq)]
pub struct Keyframe {
    pub node: String,
    pub t_ns: i64,
    pub quantum_m: f64,
    pub count: usize,
    /// `count` times i16 x, y, z (quanta, little-endian) and u8 r, g, b.
    pub points: Vec<u8>,
    pub booth_from_camera: Option<[[f64; 4]; 4]>,
}

/// Bytes of one point in a keyframe blob.
pub const KEYFRAME_POINT_BYTES: usize = 9;

/// What a new session says of itself.
#[derive(Clone, Debug, Default)]
pub struct NewSession {
    pub name: String,
    pub operator: Option<String>,
    pub part: Option<String>,
    pub notes: Option<String>,
    pub calibration_json: Option<String>,
    /// The active calibration record's id (`calibrations.id`), when there is one.
    pub calibration_id: Option<i64>,
}

/// A stored calibration row (its body is the record's JSON without id, time, kind and flag).
#[derive(Clone, Debug)]
pub struct CalibrationRow {
    pub id: i64,
    pub created_at_ns: i64,
    pub kind: String,
    pub body: String,
    pub active: bool,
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

/// Formats ns since the epoch as RFC 3339 UTC with milliseconds.
pub fn rfc3339(t_ns: i64) -> String {
    boothcap_formats::date::rfc3339_millis(t_ns)
}

/// The database pool and its queries.
#[derive(Clone, Debug)]
pub struct Storage {
    pool: SqlitePool,
}

const SESSION_COLUMNS: &str = "s.id, s.name, s.operator, s.part, s.notes, s.status, \
     s.started_at_ns, s.stopped_at_ns, s.calibration_id, s.stats, \
     (SELECT COUNT(*) FROM samples x WHERE x.session_id = s.id) AS samples";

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

    /// Closes the pool and waits until every connection is closed: a short-lived process (the
    /// CLI) calls it before it exits, so its connections end cleanly rather than mid-flight.
    pub async fn close(self) {
        self.pool.close().await;
    }

    /// Fault injection for tests: caps the database at its current size plus `extra_pages` on
    /// every pooled connection (`PRAGMA max_page_count`), so writes past it fail with
    /// SQLITE_FULL just as on a full disk; `None` lifts the cap. Returns the current page count.
    #[doc(hidden)]
    pub async fn limit_pages_for_tests(
        &self,
        extra_pages: Option<u64>,
    ) -> Result<u64, StorageError> {
        // Holding every connection at once reaches each one (the pragma is per connection).
        let mut conns = Vec::new();
        for _ in 0..self.pool.options().get_max_connections() {
            conns.push(self.pool.acquire().await?);
        }
        let pages: i64 = sqlx::query_scalar("PRAGMA page_count")
            .fetch_one(&mut *conns[0])
            .await?;
        // SQLite's largest page count: no cap.
        let cap = extra_pages.map_or(4_294_967_294, |extra| pages as u64 + extra);
        for conn in &mut conns {
            sqlx::query(&format!("PRAGMA max_page_count = {cap}"))
                .execute(&mut **conn)
                .await?;
        }
        Ok(pages as u64)
    }
}
