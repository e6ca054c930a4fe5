//! Queries of the `session_meshes` table: the part's mesh attached to a session.

use sqlx::Row;

use super::{Storage, StorageError};

/// A session's mesh as stored: the file as uploaded and what it holds.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredMesh {
    pub session_id: i64,
    /// `stl`, `ply` or `obj`.
    pub format: String,
    pub data: Vec<u8>,
    pub vertices: i64,
    pub triangles: i64,
    pub uploaded_ns: i64,
}

impl Storage {
    /// Attaches `mesh` to its session, replacing the one it had.
    pub async fn put_mesh(&self, mesh: &StoredMesh) -> Result<(), StorageError> {
        sqlx::query(
            "INSERT INTO session_meshes (session_id, format, data, vertices, triangles, uploaded_ns) \
             VALUES (?, ?, ?, ?, ?, ?) \
             ON CONFLICT (session_id) DO UPDATE SET format = excluded.format, \
             data = excluded.data, vertices = excluded.vertices, \
             triangles = excluded.triangles, uploaded_ns = excluded.uploaded_ns",
        )
        .bind(mesh.session_id)
        .bind(&mesh.format)
        .bind(&mesh.data)
        .bind(mesh.vertices)
        .bind(mesh.triangles)
        .bind(mesh.uploaded_ns)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// The session's mesh, if one is attached.
    pub async fn mesh(&self, session_id: i64) -> Result<Option<StoredMesh>, StorageError> {
        let row = sqlx::query(
            "SELECT format, data, vertices, triangles, uploaded_ns FROM session_meshes \
             WHERE session_id = ?",
        )
        .bind(session_id)
        .fetch_optional(&self.pool)
        .await?;
        row.map(|r| {
            Ok(StoredMesh {
                session_id,
                format: r.try_get("format")?,
                data: r.try_get("data")?,
                vertices: r.try_get("vertices")?,
                triangles: r.try_get("triangles")?,
                uploaded_ns: r.try_get("uploaded_ns")?,
            })
        })
        .transpose()
        .map_err(|e: sqlx::Error| e.into())
    }
}
