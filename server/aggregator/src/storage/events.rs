//! Queries of the `events` table.

use sqlx::Row;

use super::{EventRow, Storage, StorageError};

impl Storage {
    /// The events of a session (`spray_on`, `spray_off`, ...), in time order; `t_s` counts from
    /// `started_at_ns`.
    pub async fn events(
        &self,
        session_id: i64,
        started_at_ns: i64,
    ) -> Result<Vec<EventRow>, StorageError> {
        let rows = sqlx::query(
            "SELECT id, t_ns, kind, source FROM events WHERE session_id = ? ORDER BY t_ns, id",
        )
        .bind(session_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let t_ns: i64 = r.try_get("t_ns")?;
                Ok(EventRow {
                    id: r.try_get("id")?,
                    t_ns,
                    t_s: (t_ns - started_at_ns) as f64 * 1e-9,
                    kind: r.try_get("kind")?,
                    source: r.try_get("source")?,
                })
            })
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// Adds an event; returns its id.
    pub async fn add_event(
        &self,
        session_id: i64,
        t_ns: i64,
        kind: &str,
        source: &str,
    ) -> Result<i64, StorageError> {
        let done =
            sqlx::query("INSERT INTO events (session_id, t_ns, kind, source) VALUES (?, ?, ?, ?)")
                .bind(session_id)
                .bind(t_ns)
                .bind(kind)
                .bind(source)
                .execute(&self.pool)
                .await?;
        Ok(done.last_insert_rowid())
    }

    /// Replaces the events a session's trigger marker gave, `(t_ns, kind)`, in one transaction;
    /// posted events stay.
    pub async fn replace_trigger_events(
        &self,
        session_id: i64,
        events: &[(i64, &str)],
    ) -> Result<(), StorageError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("DELETE FROM events WHERE session_id = ? AND source = 'trigger'")
            .bind(session_id)
            .execute(&mut *tx)
            .await?;
        for (t_ns, kind) in events {
            sqlx::query(
                "INSERT INTO events (session_id, t_ns, kind, source) VALUES (?, ?, ?, 'trigger')",
            )
            .bind(session_id)
            .bind(t_ns)
            .bind(kind)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }
}
