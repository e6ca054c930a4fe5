//! Queries of the `sessions` table (and the calibration a session recorded).

use boothcap_geometry::path::PathPoint;
use sqlx::Row;

use super::{
    NewSession, SESSION_COLUMNS, Session, SessionStats, Storage, StorageError, TargetTrack, rfc3339,
};

/// A session row and its cached statistics (`None` when they are still to be computed).
fn session_from_row(
    row: &sqlx::sqlite::SqliteRow,
) -> Result<(Session, Option<SessionStats>), sqlx::Error> {
    let started_at_ns: i64 = row.try_get("started_at_ns")?;
    let stopped_at_ns: Option<i64> = row.try_get("stopped_at_ns")?;
    let end = stopped_at_ns.unwrap_or_else(crate::now_ns);
    let stats: Option<String> = row.try_get("stats")?;
    let cached: Option<SessionStats> = stats.and_then(|j| serde_json::from_str(&j).ok());
    let session = Session {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        operator: row.try_get("operator")?,
        part: row.try_get("part")?,
        notes: row.try_get("notes")?,
        status: row
            .try_get::<String, _>("status")?
            .parse()
            .map_err(|e: String| sqlx::Error::Decode(e.into()))?,
        started_at: rfc3339(started_at_ns),
        stopped_at: stopped_at_ns.map(rfc3339),
        started_at_ns,
        stopped_at_ns,
        samples: row.try_get("samples")?,
        duration_s: (end - started_at_ns).max(0) as f64 * 1e-9,
        calibration_id: row.try_get("calibration_id")?,
        stats_cached: cached.is_some(),
        stats: cached.clone().unwrap_or_default(),
    };
    Ok((session, cached))
}

impl Storage {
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
            "INSERT INTO sessions (name, operator, part, notes, status, started_at_ns, calibration, \
             calibration_id) VALUES (?, ?, ?, ?, 'recording', ?, ?, ?)",
        )
        .bind(&new.name)
        .bind(&new.operator)
        .bind(&new.part)
        .bind(&new.notes)
        .bind(started_at_ns)
        .bind(&new.calibration_json)
        .bind(new.calibration_id)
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
        match row.as_ref().map(session_from_row).transpose()? {
            Some((session, _)) => Ok(Some(session)),
            None => Ok(None),
        }
    }

    pub async fn recording_session(&self) -> Result<Option<Session>, StorageError> {
        let row = sqlx::query(&format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s WHERE s.status = 'recording'"
        ))
        .fetch_optional(&self.pool)
        .await?;
        match row.as_ref().map(session_from_row).transpose()? {
            Some((session, _)) => Ok(Some(session)),
            None => Ok(None),
        }
    }

    /// All sessions, newest first.
    pub async fn sessions(&self) -> Result<Vec<Session>, StorageError> {
        let rows = sqlx::query(&format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s ORDER BY s.started_at_ns DESC, s.id DESC"
        ))
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        for row in &rows {
            out.push(session_from_row(row)?.0);
        }
        Ok(out)
    }

    /// A session's stored samples per target, in name order, each in time order (what its
    /// statistics are computed from, by `crate::stats`).
    pub async fn target_tracks(&self, session_id: i64) -> Result<Vec<TargetTrack>, StorageError> {
        let rows = sqlx::query(
            "SELECT target, t_ns, x_m, y_m, z_m, speed_mps, predicted FROM samples \
             WHERE session_id = ? ORDER BY target, t_ns",
        )
        .bind(session_id)
        .fetch_all(&self.pool)
        .await?;
        // Per target: points (bridged = predicted) and speeds.
        let mut targets: Vec<TargetTrack> = Vec::new();
        for r in &rows {
            let target: String = r.try_get("target")?;
            if targets.last().is_none_or(|t| t.target != target) {
                targets.push(TargetTrack {
                    target,
                    points: Vec::new(),
                    speeds_mps: Vec::new(),
                });
            }
            let Some(TargetTrack {
                points,
                speeds_mps: speeds,
                ..
            }) = targets.last_mut()
            else {
                continue;
            };
            let mut p = PathPoint::new(
                r.try_get("t_ns")?,
                boothcap_geometry::math::Point3::new(
                    r.try_get("x_m")?,
                    r.try_get("y_m")?,
                    r.try_get("z_m")?,
                ),
            );
            p.bridged = r.try_get::<i64, _>("predicted")? != 0;
            points.push(p);
            speeds.push(r.try_get("speed_mps")?);
        }
        Ok(targets)
    }

    /// Caches a session's statistics; `replace` overwrites what is there (after a re-fuse),
    /// otherwise only missing statistics are filled in.
    pub async fn store_stats(
        &self,
        session_id: i64,
        stats: &SessionStats,
        replace: bool,
    ) -> Result<(), StorageError> {
        let json = serde_json::to_string(stats).unwrap_or_default();
        let sql = if replace {
            "UPDATE sessions SET stats = ? WHERE id = ?"
        } else {
            "UPDATE sessions SET stats = ? WHERE id = ? AND stats IS NULL"
        };
        sqlx::query(sql)
            .bind(json)
            .bind(session_id)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Deletes a session that is not recording; returns whether one was deleted.
    pub async fn delete_session(&self, id: i64) -> Result<bool, StorageError> {
        let done = sqlx::query("DELETE FROM sessions WHERE id = ? AND status != 'recording'")
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(done.rows_affected() > 0)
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

    /// Points a stopped session at another calibration: its id and the poses (`calibration`
    /// JSON) that re-fusing and the exports use.
    pub async fn set_session_calibration(
        &self,
        session_id: i64,
        calibration_id: i64,
        calibration_json: &str,
    ) -> Result<(), StorageError> {
        sqlx::query(
            "UPDATE sessions SET calibration_id = ?, calibration = ? \
             WHERE id = ? AND status != 'recording'",
        )
        .bind(calibration_id)
        .bind(calibration_json)
        .bind(session_id)
        .execute(&self.pool)
        .await?;
        Ok(())
    }
}
