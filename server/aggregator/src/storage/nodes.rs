//! Queries of `node_seqs` and `node_runs`: the durable sequence numbers of each node (run).

use sqlx::Row;

use super::{Storage, StorageError};

impl Storage {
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

    /// The highest durable marker-batch sequence number of one run of a node (its boot id) and
    /// when it was stored (aggregator clock, ns).
    pub async fn durable_run(
        &self,
        node: &str,
        boot_id: &str,
    ) -> Result<Option<(u64, i64)>, StorageError> {
        let row = sqlx::query(
            "SELECT durable_seq, updated_ns FROM node_runs WHERE node = ? AND boot_id = ?",
        )
        .bind(node)
        .bind(boot_id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(match row {
            Some(r) => Some((
                r.try_get::<i64, _>("durable_seq")? as u64,
                r.try_get::<i64, _>("updated_ns")?,
            )),
            None => None,
        })
    }

    /// Forgets all but the `keep` most recent runs of a node, so boot ids a node (or an
    /// impostor) makes up cannot grow the table without bound.
    pub async fn prune_runs(&self, node: &str, keep: u32) -> Result<u64, StorageError> {
        let done = sqlx::query(
            "DELETE FROM node_runs WHERE node = ? AND boot_id NOT IN \
             (SELECT boot_id FROM node_runs WHERE node = ? ORDER BY updated_ns DESC LIMIT ?)",
        )
        .bind(node)
        .bind(node)
        .bind(keep)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected())
    }
}
