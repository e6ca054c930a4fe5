//! Queries of the raw data: `frames`, `observations` and `cloud_keyframes`.

use boothcap_geometry::trigger::TriggerFrame;
use sqlx::Row;

use super::{Keyframe, RawObservation, Storage, StorageError};

impl Storage {
    /// Every stored camera frame of a session: its node, its stamp in aggregator time (as sent,
    /// before any calibrated latency) and whether it detected
    /// `marker` (with or without depth).
    pub async fn trigger_frames(
        &self,
        session_id: i64,
        marker: &str,
    ) -> Result<Vec<(String, TriggerFrame)>, StorageError> {
        let rows = sqlx::query(
            "SELECT f.node, f.t_ns, EXISTS (SELECT 1 FROM observations o WHERE o.session_id = f.session_id \
               AND o.node = f.node AND o.seq = f.seq AND o.marker = ?) AS seen \
             FROM frames f WHERE f.session_id = ? ORDER BY f.t_ns",
        )
        .bind(marker)
        .bind(session_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok((
                    r.try_get("node")?,
                    TriggerFrame {
                        t_ns: r.try_get("t_ns")?,
                        seen: r.try_get::<i64, _>("seen")? != 0,
                    },
                ))
            })
            .collect::<Result<_, sqlx::Error>>()
            .map_err(StorageError::from)
    }

    /// The cloud keyframes of a session, in time order (then by node).
    pub async fn keyframes(&self, session_id: i64) -> Result<Vec<Keyframe>, StorageError> {
        let rows = sqlx::query(
            "SELECT node, t_ns, quantum_m, count, points, booth_from_camera FROM cloud_keyframes \
             WHERE session_id = ? ORDER BY t_ns, node",
        )
        .bind(session_id)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let pose: Option<String> = r.try_get("booth_from_camera")?;
                Ok(Keyframe {
                    node: r.try_get("node")?,
                    t_ns: r.try_get("t_ns")?,
                    quantum_m: r.try_get("quantum_m")?,
                    count: r.try_get::<i64, _>("count")?.max(0) as usize,
                    points: r.try_get("points")?,
                    booth_from_camera: pose.and_then(|j| serde_json::from_str(&j).ok()),
                })
            })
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
}
