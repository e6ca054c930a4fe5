//! Queries of the `calibrations` table.

use sqlx::Row;

use super::{CalibrationRow, Storage, StorageError};

fn calibration_from_row(row: &sqlx::sqlite::SqliteRow) -> Result<CalibrationRow, sqlx::Error> {
    Ok(CalibrationRow {
        id: row.try_get("id")?,
        created_at_ns: row.try_get("created_at_ns")?,
        kind: row.try_get("kind")?,
        body: row.try_get("body")?,
        active: row.try_get::<i64, _>("active")? != 0,
    })
}

impl Storage {
    /// Stores a calibration record (not active); returns its id.
    pub async fn insert_calibration(
        &self,
        created_at_ns: i64,
        kind: &str,
        body: &str,
    ) -> Result<i64, StorageError> {
        let done = sqlx::query(
            "INSERT INTO calibrations (created_at_ns, kind, body, active) VALUES (?, ?, ?, 0)",
        )
        .bind(created_at_ns)
        .bind(kind)
        .bind(body)
        .execute(&self.pool)
        .await?;
        Ok(done.last_insert_rowid())
    }

    /// Every calibration, newest first.
    pub async fn calibrations(&self) -> Result<Vec<CalibrationRow>, StorageError> {
        let rows = sqlx::query(
            "SELECT id, created_at_ns, kind, body, active FROM calibrations ORDER BY id DESC",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(calibration_from_row)
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// One calibration.
    pub async fn calibration(&self, id: i64) -> Result<Option<CalibrationRow>, StorageError> {
        let row = sqlx::query(
            "SELECT id, created_at_ns, kind, body, active FROM calibrations WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.as_ref().map(calibration_from_row).transpose()?)
    }

    /// The active calibration, if any.
    pub async fn active_calibration(&self) -> Result<Option<CalibrationRow>, StorageError> {
        let row = sqlx::query(
            "SELECT id, created_at_ns, kind, body, active FROM calibrations WHERE active = 1 \
             ORDER BY id DESC LIMIT 1",
        )
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.as_ref().map(calibration_from_row).transpose()?)
    }

    /// Leaves no calibration active (a start that is told to begin uncalibrated).
    pub async fn deactivate_calibrations(&self) -> Result<(), StorageError> {
        sqlx::query("UPDATE calibrations SET active = 0")
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Makes calibration `id` the only active one; false when there is no such calibration.
    pub async fn activate_calibration(&self, id: i64) -> Result<bool, StorageError> {
        // One statement, so it takes the write lock at once and waits out the batching writer
        // (busy_timeout). A transaction that read first and wrote second could not upgrade its
        // snapshot after the writer had committed, and failed with "database is locked".
        let done = sqlx::query(
            "UPDATE calibrations SET active = (id = ?) \
             WHERE EXISTS (SELECT 1 FROM calibrations WHERE id = ?)",
        )
        .bind(id)
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() > 0)
    }
}
