//! Keeping the service healthy: the storage and disk status shown on `/healthz`, the periodic
//! free-space check with its low-disk warning, and data retention (deleting old sessions).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

use serde::Serialize;

use crate::{AppState, now_ns};

/// What `/healthz` says beyond `"status"`.
#[derive(Clone, Debug, Default, Serialize, utoipa::ToSchema)]
pub struct HealthView {
    /// The last storage failure still in force (commits are being retried), if any.
    pub storage_error: Option<String>,
    /// Write operations the database rejected (logged and skipped) since start-up.
    pub storage_rejected_ops: u64,
    /// Free space for the data dir, MB (`null` where it cannot be read).
    pub disk_free_mb: Option<u64>,
    /// True while free space is under the low-disk threshold.
    pub low_disk: bool,
}

/// Shared health of the aggregator, written by the storage writer and the disk check.
#[derive(Debug, Default)]
pub struct Health {
    view: Mutex<HealthView>,
    /// When the current storage failure started and when it was last logged (ns).
    failing_since: Mutex<Option<(i64, i64)>>,
}

/// How often a failure that goes on is logged again.
const RELOG_NS: i64 = 30_000_000_000;

impl Health {
    pub fn view(&self) -> HealthView {
        self.view.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Whether everything is fine (no storage failure, enough disk).
    pub fn ok(&self) -> bool {
        let v = self.view();
        v.storage_error.is_none() && !v.low_disk
    }

    /// A commit failed and is being retried.
    pub fn storage_failing(&self, message: &str) {
        let now = now_ns();
        let mut since = self.failing_since.lock().unwrap_or_else(|e| e.into_inner());
        let log = match *since {
            None => {
                *since = Some((now, now));
                true
            }
            Some((start, logged)) if now - logged >= RELOG_NS => {
                *since = Some((start, now));
                true
            }
            Some(_) => false,
        };
        if log {
            tracing::error!("{message}");
        }
        self.view
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .storage_error = Some(message.into());
    }

    /// The database refused one operation; it was skipped.
    pub fn storage_rejected(&self, message: &str) {
        tracing::error!("storage rejected and skipped {message}");
        self.view
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .storage_rejected_ops += 1;
    }

    /// A commit went through.
    pub fn storage_ok(&self) {
        let mut since = self.failing_since.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((start, _)) = since.take() {
            tracing::info!(
                "storage works again after {:.1} s of failed commits",
                (now_ns() - start) as f64 * 1e-9
            );
            self.view
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .storage_error = None;
        }
    }

    fn set_disk(&self, free_mb: Option<u64>, low: bool) {
        let mut v = self.view.lock().unwrap_or_else(|e| e.into_inner());
        v.disk_free_mb = free_mb;
        v.low_disk = low;
    }
}

/// Free bytes for unprivileged writers on the file system holding `path`.
pub fn free_bytes(path: &std::path::Path) -> Option<u64> {
    let s = rustix::fs::statvfs(path).ok()?;
    Some(s.f_bavail.saturating_mul(s.f_frsize))
}

/// Checks free space every 10 s (warning when it falls under `low_disk_mb`) and, with a
/// retention set, deletes sessions that ended more than that long ago, once an hour.
pub async fn run(state: AppState) {
    let data_dir: PathBuf = state.config.data_dir.clone();
    let low_mb = state.config.low_disk_mb;
    let mut tick = tokio::time::interval(Duration::from_secs(10));
    let mut last_retention: Option<tokio::time::Instant> = None;
    let mut was_low = false;
    loop {
        tokio::select! {
            _ = state.shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        let free_mb = free_bytes(&data_dir).map(|b| b / (1024 * 1024));
        let low = free_mb.is_some_and(|f| f < low_mb);
        if low && !was_low {
            tracing::warn!(
                "low disk: {} MB free for {} (warning below {low_mb} MB); recordings stop being \
                 stored when it is full",
                free_mb.unwrap_or(0),
                data_dir.display()
            );
        } else if !low && was_low {
            tracing::info!("disk space is fine again: {} MB free", free_mb.unwrap_or(0));
        }
        was_low = low;
        state.health.set_disk(free_mb, low);

        if let Some(days) = state.config.retention_days {
            let due = last_retention.is_none_or(|t| t.elapsed() >= Duration::from_secs(3600));
            if due {
                last_retention = Some(tokio::time::Instant::now());
                retention(&state, days).await;
            }
        }
    }
}

/// Deletes stopped and interrupted sessions that ended more than `days` ago.
pub async fn retention(state: &AppState, days: f64) {
    let cutoff = now_ns() - (days * 86_400e9) as i64;
    match state.storage.delete_sessions_ended_before(cutoff).await {
        Ok(ids) if !ids.is_empty() => {
            tracing::info!(
                "retention: deleted {} session(s) that ended more than {days} days ago: {ids:?}",
                ids.len()
            );
        }
        Ok(_) => {}
        Err(e) => tracing::error!("retention: {e}"),
    }
}
