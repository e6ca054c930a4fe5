//! `boothcap bench tracker`: medians of the tracker's hot paths on fixed synthetic inputs, single
//! thread (see `boothcap_vision::bench`); `--dump DIR` writes those inputs for the peer scripts in
//! `bench/`. `boothcap bench ingest` and `bench export`: storage throughput through the real
//! writer and a one-hour CSV export (see `boothcap_aggregator::bench`), in a scratch database.

use std::path::{Path, PathBuf};

use anyhow::Context;
use boothcap_vision::bench;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Full-frame detection and windowed tracking on 1920×1080 BGRA, and the cloud step on a
    /// 512×424 depth map (deproject, crop, 2 cm voxels).
    Tracker(TrackerArgs),
    /// Sustained writes into SQLite through the batching writer: fused samples alone, then a
    /// recording's mix of frames, observations, acks and fused samples.
    Ingest(IngestArgs),
    /// A one-hour session (108,000 fused samples at 30 Hz) exported as CSV.
    Export(ExportArgs),
    /// The hand-held scan's TSDF integration and marching cubes, timed and scored, with the
    /// inputs written for `bench/tsdf_vs_open3d.py` (Open3D on the same frames and poses).
    Tsdf(crate::cmd_bench_tsdf::TsdfArgs),
}

#[derive(Debug, clap::Args)]
pub struct IngestArgs {
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Fused samples of the first part.
    #[arg(long, env = "BOOTHCAP_BENCH_SAMPLES", default_value_t = 108_000)]
    pub samples: usize,
    /// Simulated seconds of the recording mix.
    #[arg(long, env = "BOOTHCAP_BENCH_SECONDS", default_value_t = 600.0)]
    pub seconds: f64,
    /// Cameras of the recording mix (two markers each).
    #[arg(long, env = "BOOTHCAP_BENCH_CAMERAS", default_value_t = 3)]
    pub cameras: usize,
    /// Scratch folder for the database (emptied first; a temporary folder when missing).
    #[arg(long, env = "BOOTHCAP_BENCH_DIR")]
    pub dir: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Fused samples of the session (108,000 is one hour at 30 Hz).
    #[arg(long, env = "BOOTHCAP_BENCH_SAMPLES", default_value_t = 108_000)]
    pub samples: usize,
    /// Timed exports (the median is reported).
    #[arg(long, env = "BOOTHCAP_BENCH_REPS", default_value_t = 5)]
    pub reps: usize,
    /// Scratch folder for the database (emptied first; a temporary folder when missing).
    #[arg(long, env = "BOOTHCAP_BENCH_DIR")]
    pub dir: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct TrackerArgs {
    /// Print one JSON object on stdout (medians in milliseconds).
    #[arg(long)]
    pub json: bool,
    /// Timed runs of each step (windowed tracking runs five times as many).
    #[arg(long, env = "BOOTHCAP_BENCH_REPS", default_value_t = 50)]
    pub reps: usize,
    /// Write the inputs to this folder (frame_bgra.npy, depth_u16.npy, inputs.json) for peers.
    #[arg(long)]
    pub dump: Option<PathBuf>,
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    match args.what {
        What::Tracker(a) => tracker(a),
        What::Ingest(a) => ingest(a).await,
        What::Export(a) => export(a).await,
        What::Tsdf(a) => crate::cmd_bench_tsdf::run(a),
    }
}

/// A fresh scratch folder: `dir` emptied, or a new one under the system's temporary folder.
fn scratch(dir: Option<&Path>, what: &str) -> anyhow::Result<PathBuf> {
    let dir = dir.map(Path::to_path_buf).unwrap_or_else(|| {
        std::env::temp_dir().join(format!("boothcap-bench-{what}-{}", std::process::id()))
    });
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("cannot empty {}", dir.display()))?;
    }
    Ok(dir)
}

async fn ingest(args: IngestArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.cameras > 0, "--cameras must be at least 1");
    anyhow::ensure!(
        args.seconds.is_finite() && args.seconds > 0.0,
        "--seconds must be a positive number"
    );
    let dir = scratch(args.dir.as_deref(), "ingest")?;
    if !args.json {
        eprintln!(
            "writing {} fused samples, then {} s of {} cameras into {}…",
            args.samples,
            args.seconds,
            args.cameras,
            dir.display()
        );
    }
    let report =
        boothcap_aggregator::bench::ingest(&dir, args.samples, args.seconds, args.cameras).await;
    let _ = std::fs::remove_dir_all(&dir);
    let r = report?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "fused samples alone    {:>9} in {:6.3} s  {:>10.0} samples/s",
            r.fused_samples, r.fused_s, r.fused_samples_per_s
        );
        println!(
            "recording mix          {:>9} observations + {} fused samples from {} frames in {:.3} s",
            r.observations, r.mixed_fused_samples, r.frames, r.mixed_s
        );
        println!(
            "                       {:>10.0} samples/s, {:.0} frames/s, {:.0}× real time",
            r.mixed_samples_per_s, r.frames_per_s, r.realtime_factor
        );
    }
    Ok(())
}

async fn export(args: ExportArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.samples > 0, "--samples must be at least 1");
    let dir = scratch(args.dir.as_deref(), "export")?;
    if !args.json {
        eprintln!(
            "storing a session of {} fused samples, then exporting it as CSV {} times…",
            args.samples, args.reps
        );
    }
    let report = boothcap_aggregator::bench::export(&dir, args.samples, args.reps).await;
    let _ = std::fs::remove_dir_all(&dir);
    let r = report?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "CSV export of {} samples ({} bytes): {:.1} ms (load {:.1} ms, render {:.1} ms), median of {}",
            r.samples, r.csv_bytes, r.total_ms, r.load_ms, r.render_ms, r.runs
        );
    }
    Ok(())
}

fn tracker(args: TrackerArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.reps > 0, "--reps must be at least 1");
    let inputs = bench::inputs();
    if let Some(dir) = &args.dump {
        dump(dir, &inputs)?;
    }
    let json = args.json;
    let t = bench::run(&inputs, args.reps, |step| {
        if !json {
            eprintln!("timing {step} ({} runs)…", args.reps);
        }
    })?;
    if json {
        println!("{}", serde_json::to_string(&t)?);
    } else {
        println!(
            "full-frame detection (1920×1080 BGRA)  {:8.3} ms",
            t.full_frame_ms
        );
        println!(
            "  dense threshold, for reference        {:8.3} ms",
            t.full_frame_dense_ms
        );
        println!(
            "windowed tracking of the next frame    {:8.3} ms",
            t.window_ms
        );
        println!(
            "cloud step (512×424 → {} voxels of 2 cm) {:8.3} ms",
            t.cloud_voxels, t.cloud_ms
        );
        println!(
            "  three separate steps, for reference   {:8.3} ms",
            t.cloud_three_step_ms
        );
    }
    Ok(())
}

/// A NumPy `.npy` file (format 1.0) holding one C-ordered array.
pub(crate) fn npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({},), }}",
        dims.join(", ")
    );
    // The header is padded with spaces so the data starts on a 64-byte boundary.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

fn dump(dir: &Path, inputs: &bench::Inputs) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let write = |name: &str, bytes: &[u8]| {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
    };
    let (w, h) = (inputs.width as usize, inputs.height as usize);
    write(
        "frame_bgra.npy",
        &npy("|u1", &[h, w, 4], &inputs.frame_bgra),
    )?;
    let d = &inputs.depth;
    let depth_bytes: Vec<u8> = d.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write(
        "depth_u16.npy",
        &npy("<u2", &[d.height as usize, d.width as usize], &depth_bytes),
    )?;
    let spec = &inputs.spec;
    let meta = serde_json::json!({
        "frame": {"width": inputs.width, "height": inputs.height, "layout": "BGRA"},
        "marker": {
            "name": spec.name,
            "h": [spec.hue.0, spec.hue.1],
            "s": [spec.sat.0, spec.sat.1],
            "v": [spec.val.0, spec.val.1],
            "centre_px": [inputs.marker_px[0].0, inputs.marker_px[0].1],
            "radius_px": inputs.marker_radius_px,
        },
        "depth": {
            "metres_per_unit": d.metres_per_unit,
            "intrinsics": inputs.depth_intrinsics,
        },
        "crop_min_m": [inputs.crop_min_m.x, inputs.crop_min_m.y, inputs.crop_min_m.z],
        "crop_max_m": [inputs.crop_max_m.x, inputs.crop_max_m.y, inputs.crop_max_m.z],
        "voxel_m": inputs.voxel_m,
    });
    write(
        "inputs.json",
        serde_json::to_string_pretty(&meta)?.as_bytes(),
    )?;
    Ok(())
}
