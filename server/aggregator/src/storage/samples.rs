//! Queries of a session's fused samples (`samples`, and `sample_blocks` through
//! `crate::sample_blocks`): the path, packing, replacing them.

use boothcap_formats::PathSample;
use boothcap_geometry::fusion::FusedSample;
use sqlx::Row;

use super::{Storage, StorageError};

impl Storage {
    /// The fused path of a session, in time order (then by target): from its sample blocks
    /// when it has them (a stopped session; `crate::sample_blocks`), from its rows otherwise.
    pub async fn path(&self, id: i64) -> Result<Vec<PathSample>, StorageError> {
        if let Some(path) = self.path_from_blocks(id).await? {
            return Ok(path);
        }
        self.path_from_rows(id).await
    }

    /// The path from the session's sample blocks; `None` when it has none, or when they do not
    /// hold as many samples as its rows (never expected: every write of rows deletes them).
    pub(crate) async fn path_from_blocks(
        &self,
        id: i64,
    ) -> Result<Option<Vec<PathSample>>, StorageError> {
        let blocks = sqlx::query(
            "SELECT target, count, data FROM sample_blocks WHERE session_id = ? \
             ORDER BY target, first_t_ns",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?;
        if blocks.is_empty() {
            return Ok(None);
        }
        let mut out = Vec::new();
        for b in &blocks {
            let target: &str = b.try_get(0)?;
            let count: i64 = b.try_get(1)?;
            let data: &[u8] = b.try_get(2)?;
            if let Err(e) =
                crate::sample_blocks::decode(target, count.max(0) as usize, data, &mut out)
            {
                tracing::warn!("session {id}: {e}; reading its sample rows instead");
                return Ok(None);
            }
        }
        let rows: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM samples WHERE session_id = ?")
            .bind(id)
            .fetch_one(&self.pool)
            .await?;
        if rows != out.len() as i64 {
            tracing::warn!(
                "session {id}: its sample blocks hold {} samples and its rows {rows}; reading \
                 the rows",
                out.len()
            );
            return Ok(None);
        }
        // Stable, and each target's run is already in time order.
        out.sort_by_key(|s| s.t_ns);
        Ok(Some(out))
    }

    /// Packs a session's sample rows into blocks (in place of any it had), so its exports read
    /// them fast; for a stopped session whose live samples were kept.
    pub async fn pack_samples(&self, id: i64) -> Result<(), StorageError> {
        // Read and written in one transaction: rows written meanwhile by anyone else make the
        // write fail (WAL snapshot) rather than leave blocks of the older rows.
        let mut tx = self.pool.begin().await?;
        let path = rows_path(&mut *tx, id).await?;
        write_blocks(&mut tx, id, &path).await?;
        tx.commit().await?;
        Ok(())
    }

    /// The path from the session's sample rows alone (what its blocks, when it has them, hold).
    pub async fn path_from_rows(&self, id: i64) -> Result<Vec<PathSample>, StorageError> {
        rows_path(&self.pool, id).await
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
        // The statistics were of the old samples.
        sqlx::query("UPDATE sessions SET stats = NULL WHERE id = ?")
            .bind(session_id)
            .execute(&mut *tx)
            .await?;
        insert_samples(&mut tx, session_id, samples).await?;
        let path: Vec<PathSample> = samples.iter().map(path_sample).collect();
        write_blocks(&mut tx, session_id, &path).await?;
        tx.commit().await?;
        Ok(())
    }
}

/// Rows per multi-row INSERT: 64 rows of at most 15 values stay under SQLite's oldest limit of
/// 999 bound parameters.
pub(super) const ROWS_PER_INSERT: usize = 64;

pub(super) async fn insert_samples(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    session_id: i64,
    samples: &[FusedSample],
) -> Result<(), sqlx::Error> {
    let rows: Vec<(i64, &FusedSample)> = samples.iter().map(|s| (session_id, s)).collect();
    insert_sample_rows(tx, &rows).await
}

/// A session's path from its sample rows, in time order (then by target).
pub(super) async fn rows_path<'e>(
    exec: impl sqlx::SqliteExecutor<'e>,
    id: i64,
) -> Result<Vec<PathSample>, StorageError> {
    // In primary-key order (no sort in SQLite), then merged into time order here.
    let rows = sqlx::query(
        "SELECT target, t_ns, x_m, y_m, z_m, qw, qx, qy, qz, speed_mps, views, residual_m, \
         predicted FROM samples WHERE session_id = ? ORDER BY target, t_ns",
    )
    .bind(id)
    .fetch_all(exec)
    .await?;

    let mut out = rows
        .iter()
        .map(|r| {
            // By column index: the names are looked up per row otherwise.
            let q: [Option<f64>; 4] = [r.try_get(5)?, r.try_get(6)?, r.try_get(7)?, r.try_get(8)?];
            let views: &str = r.try_get(10)?;
            Ok(PathSample {
                t_ns: r.try_get(1)?,
                target: r.try_get(0)?,
                position_m: [r.try_get(2)?, r.try_get(3)?, r.try_get(4)?],
                orientation: match q {
                    [Some(w), Some(x), Some(y), Some(z)] => Some([w, x, y, z]),
                    _ => None,
                },
                speed_mps: r.try_get(9)?,
                views: views
                    .split(';')
                    .filter(|v| !v.is_empty())
                    .map(str::to_owned)
                    .collect(),
                residual_m: r.try_get(11)?,
                predicted: r.try_get::<i64, _>(12)? != 0,
            })
        })
        .collect::<Result<Vec<_>, sqlx::Error>>()?;
    // Stable, and each target's run is already in time order.
    out.sort_by_key(|s| s.t_ns);
    Ok(out)
}

/// A fused sample as a `samples` row holds it (and as `Storage::path` gives it back).
pub(super) fn path_sample(s: &FusedSample) -> PathSample {
    PathSample {
        t_ns: s.t_ns,
        target: s.target.clone(),
        position_m: [s.position_m.x, s.position_m.y, s.position_m.z],
        orientation: s.orientation.map(|q| [q.w, q.i, q.j, q.k]),
        speed_mps: s.speed_mps(),
        views: s.views.clone(),
        residual_m: s.residual_m,
        predicted: s.predicted,
    }
}

/// Writes a session's samples (`path`, any order) as sample blocks, in place of those it had.
pub(super) async fn write_blocks(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    session_id: i64,
    path: &[PathSample],
) -> Result<(), sqlx::Error> {
    sqlx::query("DELETE FROM sample_blocks WHERE session_id = ?")
        .bind(session_id)
        .execute(&mut **tx)
        .await?;
    let mut by_target: std::collections::BTreeMap<&str, Vec<&PathSample>> = Default::default();
    for s in path {
        by_target.entry(&s.target).or_default().push(s);
    }
    for (target, mut samples) in by_target {
        // As the rows' key orders them; a repeated time keeps the last, as INSERT OR REPLACE.
        samples.sort_by_key(|s| s.t_ns);
        samples.reverse();
        samples.dedup_by_key(|s| s.t_ns);
        samples.reverse();
        for chunk in samples.chunks(crate::sample_blocks::BLOCK_SAMPLES) {
            let views: Vec<String> = chunk.iter().map(|s| s.views.join(";")).collect();
            let data = crate::sample_blocks::encode(chunk.iter().zip(&views).map(|(s, v)| {
                crate::sample_blocks::BlockSample {
                    t_ns: s.t_ns,
                    position_m: s.position_m,
                    orientation: s.orientation,
                    speed_mps: s.speed_mps,
                    residual_m: s.residual_m,
                    predicted: s.predicted,
                    views: v,
                }
            }));
            sqlx::query(
                "INSERT INTO sample_blocks (session_id, target, first_t_ns, count, data) \
                 VALUES (?, ?, ?, ?, ?)",
            )
            .bind(session_id)
            .bind(target)
            .bind(chunk[0].t_ns)
            .bind(chunk.len() as i64)
            .bind(data)
            .execute(&mut **tx)
            .await?;
        }
    }
    Ok(())
}

/// Inserts fused samples, many rows per statement (one statement per row costs a round trip to
/// SQLite's thread each, which bounded ingest at a few tens of thousands of rows a second).
/// Drops the sessions' sample blocks: they would no longer be the rows.
pub(super) async fn insert_sample_rows(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    rows: &[(i64, &FusedSample)],
) -> Result<(), sqlx::Error> {
    let mut sessions: Vec<i64> = rows.iter().map(|r| r.0).collect();
    sessions.sort_unstable();
    sessions.dedup();
    for session_id in sessions {
        sqlx::query("DELETE FROM sample_blocks WHERE session_id = ?")
            .bind(session_id)
            .execute(&mut **tx)
            .await?;
    }
    for chunk in rows.chunks(ROWS_PER_INSERT) {
        let mut qb = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
            "INSERT OR REPLACE INTO samples (session_id, target, t_ns, x_m, y_m, z_m, \
             qw, qx, qy, qz, speed_mps, views, residual_m, predicted) ",
        );
        qb.push_values(chunk, |mut b, (session_id, s)| {
            let q = s.orientation.map(|q| [q.w, q.i, q.j, q.k]);
            b.push_bind(*session_id)
                .push_bind(s.target.as_str())
                .push_bind(s.t_ns)
                .push_bind(s.position_m.x)
                .push_bind(s.position_m.y)
                .push_bind(s.position_m.z)
                .push_bind(q.map(|q| q[0]))
                .push_bind(q.map(|q| q[1]))
                .push_bind(q.map(|q| q[2]))
                .push_bind(q.map(|q| q[3]))
                .push_bind(s.speed_mps())
                .push_bind(s.views.join(";"))
                .push_bind(s.residual_m)
                .push_bind(i64::from(s.predicted));
        });
        qb.build().execute(&mut **tx).await?;
    }
    Ok(())
}
