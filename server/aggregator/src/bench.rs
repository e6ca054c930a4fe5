//! Storage benchmarks behind `boothcap bench ingest` and `boothcap bench export`: sustained
//! writes of fused samples and raw observations through the real batching writer into a real
//! SQLite file, and a one-hour session exported as CSV.
//!
//! Inputs are synthetic but shaped like a recording: a marker moving on a circle at 0.5 m/s,
//! seen by every camera at 30 fps, fused on a 30 Hz grid.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use boothcap_formats::Format;
use boothcap_geometry::fusion::FusedSample;
use boothcap_geometry::math::{Point3, Vector3};
use boothcap_protocol::MarkerSample;
use serde::Serialize;
use tokio::sync::{mpsc, oneshot, watch};

use crate::export::{ExportOptions, SessionData, render};
use crate::storage::{NewSession, Storage, StorageError, WriteOp};

/// Grid and frame period of the synthetic recording, ns (30 Hz).
const PERIOD_NS: i64 = 33_333_333;
const T0_NS: i64 = 1_700_000_000_000_000_000;

/// Fused samples on a 0.5 m/s circle, one per grid step from `k0`.
fn fused(target: &str, k0: i64, n: i64) -> Vec<FusedSample> {
    (k0..k0 + n)
        .map(|k| {
            let t_s = k as f64 / 30.0;
            let a = t_s * 0.5 / 0.4;
            FusedSample {
                t_ns: T0_NS + k * PERIOD_NS,
                target: target.to_owned(),
                position_m: Point3::new(0.4 * a.cos(), 0.4 * a.sin(), 1.2),
                velocity_mps: Vector3::new(-0.5 * a.sin(), 0.5 * a.cos(), 0.0),
                orientation: None,
                views: vec!["cam0".into(), "cam1".into(), "cam2".into()],
                residual_m: 0.0012,
                predicted: false,
            }
        })
        .collect()
}

fn marker(name: &str, k: i64) -> MarkerSample {
    let t = k as f32 / 30.0;
    MarkerSample {
        name: name.to_owned(),
        flags: 1,
        u_px: 320.0 + 100.0 * t.sin(),
        v_px: 240.0 + 80.0 * t.cos(),
        area_px: 180,
        position_m: [0.3 * t.sin(), 0.2 * t.cos(), 2.1],
        sigma_m: [0.0012, 0.0012, 0.0031],
        t_offset_ns: 0,
    }
}

/// What `boothcap bench ingest` measured.
#[derive(Clone, Debug, Serialize)]
pub struct IngestReport {
    /// Fused samples alone, one writer op per grid step (as the live fusion task sends them).
    pub fused_samples: usize,
    pub fused_s: f64,
    pub fused_samples_per_s: f64,
    /// A recording's mix: per camera frame one frame row, its observations and an ack; per
    /// grid step one fused sample per target.
    pub cameras: usize,
    pub markers_per_frame: usize,
    pub frames: usize,
    pub observations: usize,
    pub mixed_fused_samples: usize,
    pub mixed_s: f64,
    /// Observations and fused samples written per second in the mix.
    pub mixed_samples_per_s: f64,
    pub frames_per_s: f64,
    /// How many times faster than a live booth of `cameras` 30 fps cameras the mix was written.
    pub realtime_factor: f64,
}

async fn flush(writer: &mpsc::Sender<WriteOp>) -> Result<(), StorageError> {
    let (done, wait) = oneshot::channel();
    writer
        .send(WriteOp::Flush(done))
        .await
        .map_err(|_| StorageError::WriterGone)?;
    wait.await.map_err(|_| StorageError::WriterGone)
}

/// Writes `fused_samples` fused samples, then `seconds` of a `cameras`-camera recording with two
/// markers, through the batching writer into a fresh database in `dir`.
pub async fn ingest(
    dir: &Path,
    fused_samples: usize,
    seconds: f64,
    cameras: usize,
) -> Result<IngestReport, StorageError> {
    let storage = Storage::open(dir).await?;
    let health = std::sync::Arc::new(crate::maintenance::Health::default());
    let (writer, task) = storage.spawn_writer(8192, health);

    let session = storage
        .create_session(
            &NewSession {
                name: "bench fused".into(),
                ..NewSession::default()
            },
            T0_NS,
        )
        .await?;
    let start = Instant::now();
    for k in 0..fused_samples as i64 {
        writer
            .send(WriteOp::Samples {
                session_id: session.id,
                samples: fused("blue", k, 1),
            })
            .await
            .map_err(|_| StorageError::WriterGone)?;
    }
    flush(&writer).await?;
    let fused_s = start.elapsed().as_secs_f64();
    storage.stop_session(session.id, T0_NS).await?;

    let session = storage
        .create_session(
            &NewSession {
                name: "bench mixed".into(),
                ..NewSession::default()
            },
            T0_NS,
        )
        .await?;
    let steps = (seconds * 30.0).round() as i64;
    let nodes: Vec<Arc<str>> = (0..cameras).map(|i| format!("cam{i}").into()).collect();
    let acks: Vec<Arc<watch::Sender<u64>>> = nodes
        .iter()
        .map(|_| Arc::new(watch::channel(0).0))
        .collect();
    let markers_per_frame = 2;
    let start = Instant::now();
    for k in 0..steps {
        for (i, node) in nodes.iter().enumerate() {
            let seq = 1_000_000 + k as u64;
            writer
                .send(WriteOp::Frame {
                    session_id: session.id,
                    node: node.clone(),
                    seq,
                    t_capture_ns: T0_NS + k * PERIOD_NS + i as i64 * 3_000_000,
                    t_ns: T0_NS + k * PERIOD_NS + i as i64 * 3_000_000,
                    markers: vec![marker("blue", k), marker("trigger", k)],
                })
                .await
                .map_err(|_| StorageError::WriterGone)?;
            writer
                .send(WriteOp::Ack {
                    node: node.clone(),
                    run: None,
                    seq,
                    to: acks[i].clone(),
                })
                .await
                .map_err(|_| StorageError::WriterGone)?;
        }
        let mut samples = fused("blue", k, 1);
        samples.extend(fused("trigger", k, 1));
        writer
            .send(WriteOp::Samples {
                session_id: session.id,
                samples,
            })
            .await
            .map_err(|_| StorageError::WriterGone)?;
    }
    flush(&writer).await?;
    let mixed_s = start.elapsed().as_secs_f64();
    storage
        .stop_session(session.id, T0_NS + steps * PERIOD_NS)
        .await?;
    drop(writer);
    let _ = task.await;

    let frames = steps as usize * cameras;
    let observations = frames * markers_per_frame;
    let mixed_fused = steps as usize * 2;
    Ok(IngestReport {
        fused_samples,
        fused_s,
        fused_samples_per_s: fused_samples as f64 / fused_s.max(1e-9),
        cameras,
        markers_per_frame,
        frames,
        observations,
        mixed_fused_samples: mixed_fused,
        mixed_s,
        mixed_samples_per_s: (observations + mixed_fused) as f64 / mixed_s.max(1e-9),
        frames_per_s: frames as f64 / mixed_s.max(1e-9),
        realtime_factor: seconds / mixed_s.max(1e-9),
    })
}

/// Why a benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Storage(#[from] StorageError),
    #[error("export: {0}")]
    Export(String),
}

/// What `boothcap bench export` measured (medians over the runs).
#[derive(Clone, Debug, Serialize)]
pub struct ExportReport {
    pub samples: usize,
    pub runs: usize,
    /// Reading the session's samples from SQLite.
    pub load_ms: f64,
    /// Writing the CSV from them.
    pub render_ms: f64,
    /// `export_session` as the REST handler and `boothcap export` call it: load and render.
    pub total_ms: f64,
    pub csv_bytes: usize,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Stores a stopped session of `samples` fused samples in a fresh database in `dir`, then
/// times its CSV export `runs` times.
pub async fn export(dir: &Path, samples: usize, runs: usize) -> Result<ExportReport, BenchError> {
    let storage = Storage::open(dir).await?;
    let session = storage
        .create_session(
            &NewSession {
                name: "bench export".into(),
                ..NewSession::default()
            },
            T0_NS,
        )
        .await?;
    storage
        .replace_samples(session.id, &fused("blue", 0, samples as i64))
        .await?;
    storage
        .stop_session(session.id, T0_NS + samples as i64 * PERIOD_NS)
        .await?;
    let options = ExportOptions::parse([("format", Format::Csv.name())])
        .map_err(|e| BenchError::Export(e.to_string()))?;
    // The statistics are computed once when a session stops, not by its exports.
    let stored = storage
        .session(session.id)
        .await?
        .ok_or(StorageError::Sql(sqlx::Error::RowNotFound))?;
    let (mut load, mut rend, mut total) = (Vec::new(), Vec::new(), Vec::new());
    let mut bytes = 0;
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        let body = crate::export::export_session(&storage, session.id, &options, None)
            .await
            .map_err(|e| BenchError::Export(e.to_string()))?
            .map(crate::export::Prepared::into_bytes)
            .transpose()
            .map_err(|e| BenchError::Export(e.to_string()))?
            .unwrap_or_default();
        total.push(t.elapsed().as_secs_f64() * 1e3);
        bytes = body.len();

        let t = Instant::now();
        let path = storage.path(session.id).await?;
        load.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let data = SessionData {
            samples: path,
            ..SessionData::default()
        };
        render(&stored, data, &options, None).map_err(|e| BenchError::Export(e.to_string()))?;
        rend.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(ExportReport {
        samples,
        runs: runs.max(1),
        load_ms: median(&mut load),
        render_ms: median(&mut rend),
        total_ms: median(&mut total),
        csv_bytes: bytes,
    })
}
