//! `boothcap scan --source SPEC --out FILE`: one depth camera moved around a part, tracked frame
//! to model and fused into a TSDF (`boothcap-scan`), meshed and written as STL, PLY or OBJ.
//! Sources: `sim:handheld[:FRAMES]` (the simulator's hand-held scan, scored against its true
//! surface) and `replay:PATH` (a TUM RGB-D folder or a PCL TIFF sequence).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use boothcap_geometry::math::Isometry3;
use boothcap_node::ReplaySource;
use boothcap_node::source::{FrameSource, SimSource};
use boothcap_scan::{CropBox, DepthFrame, MeshFormat, Pinhole, ScanOptions, Scanner, write_mesh};
use boothcap_sim::HandheldScan;
use boothcap_vision::{DepthImage, Intrinsics};

use crate::progress::Progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the depth frames come from: sim:handheld[:FRAMES] or replay:PATH.
    #[arg(long, env = "BOOTHCAP_SOURCE")]
    pub source: String,
    /// The mesh to write; its extension picks the format (.stl binary, .ply binary, .obj).
    #[arg(long, env = "BOOTHCAP_OUT")]
    pub out: PathBuf,
    /// Voxel edge, metres.
    #[arg(long, env = "BOOTHCAP_VOXEL_M", default_value_t = 0.004)]
    pub voxel_m: f32,
    /// Edge of the cubic volume, metres, centred where the first frame's centre looks.
    #[arg(long, env = "BOOTHCAP_VOLUME_M", default_value_t = 0.8)]
    pub volume_m: f32,
    /// TSDF truncation distance, metres (default: four voxels, at least 1 cm).
    #[arg(long, env = "BOOTHCAP_TRUNCATION_M")]
    pub truncation_m: Option<f32>,
    /// Use at most this many frames.
    #[arg(long, env = "BOOTHCAP_MAX_FRAMES")]
    pub max_frames: Option<usize>,
    /// Keep only the mesh inside this box of the scan's frame (the first camera's: x right,
    /// y down, z forward), metres: MINX,MINY,MINZ,MAXX,MAXY,MAXZ.
    #[arg(long, env = "BOOTHCAP_CROP", value_delimiter = ',', num_args = 6)]
    pub crop: Option<Vec<f32>>,
    /// Keep only the largest connected piece of the mesh.
    #[arg(long, env = "BOOTHCAP_LARGEST")]
    pub largest: bool,
    /// Decimate by merging the vertices in each cube of this edge, metres.
    #[arg(long, env = "BOOTHCAP_DECIMATE_M")]
    pub decimate_m: Option<f32>,
    /// Print one JSON object: {"frames", "vertices", "triangles", "seconds", ...}.
    #[arg(long, env = "BOOTHCAP_JSON")]
    pub json: bool,
}

/// Depth frames to scan, with what the source says of its camera.
enum Frames {
    /// The simulator's hand-held scan; its truth is used for scoring only.
    Handheld(Box<HandheldScan>),
    Replay(ReplaySource),
}

impl Frames {
    fn open(spec: &str) -> anyhow::Result<(Self, Intrinsics)> {
        let (kind, arg) = spec.split_once(':').unwrap_or((spec, ""));
        match kind {
            "sim" => {
                let (name, frames) = arg.split_once(':').unwrap_or((arg, "90"));
                if name != "handheld" {
                    bail!("scan reads sim:handheld[:FRAMES] from the simulator, not sim:{arg}");
                }
                let frames: usize = frames
                    .parse()
                    .ok()
                    .filter(|&n| n >= 2)
                    .ok_or_else(|| anyhow!("sim:handheld:FRAMES needs at least 2 frames"))?;
                let scan = HandheldScan::new(frames);
                // The intrinsics the node's simulated source announces (its factory
                // calibration), as for any other sim source: not the renderer's.
                let intrinsics = SimSource::new(scan.scenario.clone(), 0)?.info().intrinsics;
                Ok((Self::Handheld(Box::new(scan)), intrinsics))
            }
            "replay" => {
                if arg.is_empty() {
                    bail!("replay:PATH needs a folder");
                }
                let replay = ReplaySource::open(std::path::Path::new(arg))?.without_pacing();
                let intrinsics = replay.info().intrinsics;
                Ok((Self::Replay(replay), intrinsics))
            }
            _ => bail!("scan reads sim:handheld[:FRAMES] or replay:PATH, not {spec:?}"),
        }
    }

    fn len(&self) -> usize {
        match self {
            Self::Handheld(h) => h.frames(),
            Self::Replay(r) => r.entries().len(),
        }
    }

    fn depth(&self, k: usize) -> anyhow::Result<DepthImage> {
        Ok(match self {
            Self::Handheld(h) => h.render_depth(k)?,
            Self::Replay(r) => r.load(k)?.1,
        })
    }
}

/// The scan's own camera model from the source's intrinsics.
pub(crate) fn pinhole(k: &Intrinsics) -> Pinhole {
    Pinhole {
        width: k.width as usize,
        height: k.height as usize,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let format = MeshFormat::from_path(&args.out)?;
    let (frames, intrinsics) = Frames::open(&args.source)?;
    let options = ScanOptions {
        voxel_m: args.voxel_m,
        volume_m: args.volume_m,
        truncation_m: args.truncation_m,
        ..ScanOptions::default()
    };
    let crop = match args.crop.as_deref() {
        Some(&[x0, y0, z0, x1, y1, z1]) => Some(CropBox {
            min_m: [x0, y0, z0],
            max_m: [x1, y1, z1],
        }),
        Some(_) => bail!("--crop takes six numbers: MINX,MINY,MINZ,MAXX,MAXY,MAXZ"),
        None => None,
    };
    let camera = pinhole(&intrinsics);
    let mut scanner = Scanner::new(camera, options)?;
    let count = args
        .max_frames
        .map_or(frames.len(), |m| m.min(frames.len()));
    let started = Instant::now();
    let mut poses: Vec<Option<Isometry3<f64>>> = Vec::with_capacity(count);
    let mut render_s = 0.0;
    let mut stage_ms = [0.0f64; 4];
    let mut progress = Progress::new("scan: frame", count, args.json);
    let mut lost = 0;
    for k in 0..count {
        let t = Instant::now();
        let image = frames.depth(k).with_context(|| format!("frame {k}"))?;
        render_s += t.elapsed().as_secs_f64();
        let depth = DepthFrame::from_raw(
            image.width as usize,
            image.height as usize,
            &image.data,
            image.metres_per_unit,
        );
        let report = scanner
            .add_frame(&depth)
            .with_context(|| format!("frame {k}"))?;
        tracing::debug!(
            frame = k,
            correspondences = report.correspondences,
            icp_rmse_m = report.icp_rmse_m,
            "tracked"
        );
        if let Some(why) = &report.lost {
            tracing::warn!(frame = k, "tracking failed, frame skipped: {why}");
            lost += 1;
        }
        for (sum, t) in stage_ms.iter_mut().zip([
            report.times.filter_ms,
            report.times.track_ms,
            report.times.integrate_ms,
            report.times.raycast_ms,
        ]) {
            *sum += t;
        }
        poses.push(report.world_from_camera);
        progress.update(
            k + 1,
            &format!(
                "{lost} lost, {:.0} ms a frame",
                (started.elapsed().as_secs_f64() - render_s) * 1e3 / (k + 1) as f64
            ),
        );
    }
    progress.finish();
    let fused_s = started.elapsed().as_secs_f64() - render_s;
    let mesh = scanner.mesh(crop.as_ref(), args.largest, args.decimate_m);
    let seconds = started.elapsed().as_secs_f64() - render_s;
    let mut bytes = Vec::new();
    write_mesh(&mesh, format, &mut bytes)?;
    std::fs::write(&args.out, bytes).with_context(|| format!("writing {}", args.out.display()))?;
    let integrated = poses.iter().filter(|p| p.is_some()).count();
    let mut report = serde_json::json!({
        "frames": integrated,
        "frames_read": count,
        "vertices": mesh.vertices_m.len(),
        "triangles": mesh.triangles.len(),
        "seconds": seconds,
        "ms_per_frame": fused_s * 1e3 / count.max(1) as f64,
        "voxel_m": args.voxel_m,
        "stage_ms_per_frame": {
            "filter": stage_ms[0] / count.max(1) as f64,
            "track": stage_ms[1] / count.max(1) as f64,
            "integrate": stage_ms[2] / count.max(1) as f64,
            "raycast": stage_ms[3] / count.max(1) as f64,
        },
    });
    // Ground truth, for the score only: the scan's world is the first camera's frame, put in
    // the booth by the first frame's true pose (nothing is fitted to the truth).
    if let Frames::Handheld(h) = &frames {
        let booth_from_world = h.booth_from_camera_true[0];
        let scene = &h.scenario.scene;
        let in_booth = mesh.transformed(&booth_from_world);
        let sum_sq: f64 = in_booth
            .points()
            .map(|p| scene.distance_to_surface_m(&p).powi(2))
            .sum();
        let rms = (sum_sq / in_booth.vertices_m.len().max(1) as f64).sqrt();
        let (mut n, mut sum_sq) = (0usize, 0.0);
        for (pose, truth) in poses.iter().zip(&h.booth_from_camera_true) {
            if let Some(p) = pose {
                let est = booth_from_world * p;
                let e = (est.translation.vector - truth.translation.vector).norm();
                tracing::debug!(
                    frame = n,
                    position_error_m = e,
                    angle_error_rad = (est.rotation.inverse() * truth.rotation).angle(),
                    "camera path"
                );
                sum_sq += e * e;
                n += 1;
            }
        }
        report["rms_to_truth_m"] = serde_json::json!(rms);
        report["trajectory_rmse_m"] = serde_json::json!((sum_sq / n.max(1) as f64).sqrt());
    }
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{} of {count} frames fused, {} vertices, {} triangles in {:.2} s ({:.0} ms/frame) -> {}",
            integrated,
            mesh.vertices_m.len(),
            mesh.triangles.len(),
            seconds,
            fused_s * 1e3 / count.max(1) as f64,
            args.out.display()
        );
        if let Some(rms) = report.get("rms_to_truth_m") {
            println!(
                "RMS distance to the true surface {:.2} mm, camera path RMSE {:.2} mm",
                rms.as_f64().unwrap_or(f64::NAN) * 1e3,
                report["trajectory_rmse_m"].as_f64().unwrap_or(f64::NAN) * 1e3
            );
        }
    }
    Ok(())
}
