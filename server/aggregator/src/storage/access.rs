//! Queries of the `tokens` and `audit` tables (named tokens and who-did-what).

use serde::Serialize;
use sqlx::Row;

use super::{Storage, StorageError};

/// A stored token (never its secret: only the secret's hash is stored, and never shown).
#[derive(Clone, Debug, Serialize, PartialEq, utoipa::ToSchema)]
pub struct TokenRow {
    pub name: String,
    pub role: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nodes: Option<Vec<String>>,
    pub created_ns: i64,
    pub last_used_ns: Option<i64>,
    pub revoked_ns: Option<i64>,
}

/// One audit entry.
#[derive(Clone, Debug, Serialize, PartialEq, utoipa::ToSchema)]
pub struct AuditRow {
    pub id: i64,
    pub t_ns: i64,
    pub actor: String,
    pub role: String,
    pub action: String,
    pub status: i64,
    pub peer: String,
}

/// The last use of a token is written at most this often, ns.
const LAST_USE_RESOLUTION_NS: i64 = 60_000_000_000;

fn token_row(row: &sqlx::sqlite::SqliteRow) -> Result<TokenRow, StorageError> {
    let nodes: Option<String> = row.try_get("nodes")?;
    Ok(TokenRow {
        name: row.try_get("name")?,
        role: row.try_get("role")?,
        nodes: nodes.and_then(|n| serde_json::from_str(&n).ok()),
        created_ns: row.try_get("created_ns")?,
        last_used_ns: row.try_get("last_used_ns")?,
        revoked_ns: row.try_get("revoked_ns")?,
    })
}

const TOKEN_COLUMNS: &str = "name, role, nodes, created_ns, last_used_ns, revoked_ns";

impl Storage {
    /// Stores a new token; `Ok(false)` when the name is taken (revoked names stay taken).
    pub async fn create_token(
        &self,
        name: &str,
        role: &str,
        nodes: Option<&[String]>,
        secret_sha256: &str,
        now_ns: i64,
    ) -> Result<bool, StorageError> {
        let nodes = nodes.map(|n| serde_json::to_string(n).unwrap_or_default());
        let done = sqlx::query(
            "INSERT OR IGNORE INTO tokens (name, role, nodes, secret_sha256, created_ns) \
             VALUES (?, ?, ?, ?, ?)",
        )
        .bind(name)
        .bind(role)
        .bind(nodes)
        .bind(secret_sha256)
        .bind(now_ns)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    /// Every token, revoked ones too, by name.
    pub async fn tokens(&self) -> Result<Vec<TokenRow>, StorageError> {
        let rows = sqlx::query(&format!("SELECT {TOKEN_COLUMNS} FROM tokens ORDER BY name"))
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(token_row).collect()
    }

    /// Whether any token is live (then every request needs one).
    pub async fn has_live_tokens(&self) -> Result<bool, StorageError> {
        let row = sqlx::query("SELECT EXISTS (SELECT 1 FROM tokens WHERE revoked_ns IS NULL)")
            .fetch_one(&self.pool)
            .await?;
        Ok(row.try_get::<i64, _>(0)? != 0)
    }

    /// The live token with this secret hash, its last use noted (to the minute).
    pub async fn use_token(
        &self,
        secret_sha256: &str,
        now_ns: i64,
    ) -> Result<Option<TokenRow>, StorageError> {
        let row = sqlx::query(&format!(
            "SELECT {TOKEN_COLUMNS} FROM tokens WHERE secret_sha256 = ? AND revoked_ns IS NULL"
        ))
        .bind(secret_sha256)
        .fetch_optional(&self.pool)
        .await?;
        let Some(token) = row.as_ref().map(token_row).transpose()? else {
            return Ok(None);
        };
        if token
            .last_used_ns
            .is_none_or(|t| now_ns - t >= LAST_USE_RESOLUTION_NS)
        {
            sqlx::query("UPDATE tokens SET last_used_ns = ? WHERE name = ?")
                .bind(now_ns)
                .bind(&token.name)
                .execute(&self.pool)
                .await?;
        }
        Ok(Some(token))
    }

    /// The live token named `name`.
    pub async fn live_token(&self, name: &str) -> Result<Option<TokenRow>, StorageError> {
        let row = sqlx::query(&format!(
            "SELECT {TOKEN_COLUMNS} FROM tokens WHERE name = ? AND revoked_ns IS NULL"
        ))
        .bind(name)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(token_row).transpose()
    }

    /// Revokes a live token; `Ok(false)` when there is none by that name.
    pub async fn revoke_token(&self, name: &str, now_ns: i64) -> Result<bool, StorageError> {
        let done =
            sqlx::query("UPDATE tokens SET revoked_ns = ? WHERE name = ? AND revoked_ns IS NULL")
                .bind(now_ns)
                .bind(name)
                .execute(&self.pool)
                .await?;
        Ok(done.rows_affected() == 1)
    }

    /// Appends one audit entry.
    pub async fn audit(
        &self,
        t_ns: i64,
        actor: &str,
        role: &str,
        action: &str,
        status: u16,
        peer: &str,
    ) -> Result<(), StorageError> {
        sqlx::query(
            "INSERT INTO audit (t_ns, actor, role, action, status, peer) VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(t_ns)
        .bind(actor)
        .bind(role)
        .bind(action)
        .bind(i64::from(status))
        .bind(peer)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Audit entries, newest first: at most `limit`, older than entry `before_id` if given.
    pub async fn audit_log(
        &self,
        limit: i64,
        before_id: Option<i64>,
    ) -> Result<Vec<AuditRow>, StorageError> {
        let rows = sqlx::query(
            "SELECT id, t_ns, actor, role, action, status, peer FROM audit WHERE id < ? \
             ORDER BY id DESC LIMIT ?",
        )
        .bind(before_id.unwrap_or(i64::MAX))
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                Ok(AuditRow {
                    id: row.try_get("id")?,
                    t_ns: row.try_get("t_ns")?,
                    actor: row.try_get("actor")?,
                    role: row.try_get("role")?,
                    action: row.try_get("action")?,
                    status: row.try_get("status")?,
                    peer: row.try_get("peer")?,
                })
            })
            .collect()
    }
}
