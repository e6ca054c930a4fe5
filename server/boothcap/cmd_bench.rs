//! `boothcap bench tracker`: medians of the tracker's hot paths on fixed synthetic inputs, single
//! thread (see `boothcap_vision::bench`); `--dump DIR` writes those inputs for the peer scripts in
//! `bench/`.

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
    }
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
fn npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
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
