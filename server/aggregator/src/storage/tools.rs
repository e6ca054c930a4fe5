//! Queries of the `tools` table.

use serde::{Deserialize, Serialize};
use sqlx::Row;

use super::{Storage, StorageError};

/// A stored tool's JSON columns (the REST contract's shapes).
#[derive(Serialize, Deserialize)]
struct ToolMarkerRow {
    marker: String,
    tool_m: [f64; 3],
}

impl Storage {
    /// Every stored tool (rigid body), by name.
    pub async fn tools(
        &self,
    ) -> Result<Vec<boothcap_geometry::rigid_body::ToolDefinition>, StorageError> {
        use boothcap_geometry::math::{Point3, Vector3};
        use boothcap_geometry::rigid_body::{ToolDefinition, ToolMarker};
        let rows = sqlx::query(
            "SELECT name, markers, tcp_tool_m, pivot_rms_m, tcp_quat_wxyz FROM tools \
                 ORDER BY name",
        )
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::new();
        for row in rows {
            let name: String = row.try_get("name")?;
            let markers: String = row.try_get("markers")?;
            let tcp: String = row.try_get("tcp_tool_m")?;
            let parsed = serde_json::from_str::<Vec<ToolMarkerRow>>(&markers)
                .ok()
                .zip(serde_json::from_str::<[f64; 3]>(&tcp).ok());
            let Some((markers, tcp)) = parsed else {
                tracing::warn!("stored tool {name:?} is not readable; skipped");
                continue;
            };
            let markers = markers
                .into_iter()
                .map(|m| ToolMarker {
                    marker: m.marker,
                    tool_m: Point3::from(m.tool_m),
                })
                .collect();
            match ToolDefinition::new(name.clone(), markers, Vector3::from(tcp)) {
                Ok(mut tool) => {
                    tool.pivot_rms_m = row.try_get("pivot_rms_m")?;
                    let quat: Option<String> = row.try_get("tcp_quat_wxyz")?;
                    if let Some(q) = quat {
                        match serde_json::from_str::<[f64; 4]>(&q) {
                            Ok([w, x, y, z])
                                if [w, x, y, z].iter().all(|c| c.is_finite())
                                    && (w * w + x * x + y * y + z * z) > 1e-12 =>
                            {
                                tool.tool_from_tcp =
                                    boothcap_geometry::math::UnitQuaternion::from_quaternion(
                                        boothcap_geometry::math::Quaternion::new(w, x, y, z),
                                    );
                            }
                            _ => {
                                tracing::warn!(
                                    "stored tool {name:?}: TCP orientation {q:?} is not a \
                                     quaternion; identity used"
                                );
                            }
                        }
                    }
                    out.push(tool);
                }
                Err(e) => tracing::warn!("stored tool {name:?}: {e}; skipped"),
            }
        }
        Ok(out)
    }

    /// Stores (inserting or replacing) a tool.
    pub async fn put_tool(
        &self,
        tool: &boothcap_geometry::rigid_body::ToolDefinition,
    ) -> Result<(), StorageError> {
        let markers: Vec<ToolMarkerRow> = tool
            .markers
            .iter()
            .map(|m| ToolMarkerRow {
                marker: m.marker.clone(),
                tool_m: [m.tool_m.x, m.tool_m.y, m.tool_m.z],
            })
            .collect();
        let tcp = [tool.tcp_tool_m.x, tool.tcp_tool_m.y, tool.tcp_tool_m.z];
        let q = tool.tool_from_tcp;
        let quat = [q.w, q.i, q.j, q.k];
        sqlx::query(
            "INSERT OR REPLACE INTO tools (name, markers, tcp_tool_m, pivot_rms_m, updated_at_ns, \
             tcp_quat_wxyz) VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(&tool.name)
        .bind(serde_json::to_string(&markers).unwrap_or_default())
        .bind(serde_json::to_string(&tcp).unwrap_or_default())
        .bind(tool.pivot_rms_m)
        .bind(crate::now_ns())
        .bind(serde_json::to_string(&quat).unwrap_or_default())
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Deletes a tool; returns whether there was one.
    pub async fn delete_tool(&self, name: &str) -> Result<bool, StorageError> {
        let done = sqlx::query("DELETE FROM tools WHERE name = ?")
            .bind(name)
            .execute(&self.pool)
            .await?;
        Ok(done.rows_affected() > 0)
    }
}
