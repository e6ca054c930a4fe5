//! `boothcap bench tsdf`: the simulator's hand-held scan fused by boothcap's TSDF and meshed by
//! its marching cubes at the scan's true poses, each step timed alone, the mesh scored against
//! the true surface; the same masked depth frames, intrinsics, poses and volume are written to
//! `--dir` for `bench/tsdf_vs_open3d.py`, which fuses them with Open3D and hands its mesh's
//! vertices back (`--score FILE`) to be scored by the same function.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail, ensure};
use boothcap_geometry::math::{Isometry3, Point3};
use boothcap_node::source::{FrameSource, SimSource};
use boothcap_scan::{DepthFrame, Mesh, MeshFormat, ScanOptions, TsdfVolume, write_mesh};
use boothcap_sim::HandheldScan;

use crate::cmd_bench::npy;
use crate::cmd_scan::pinhole;

#[derive(Debug, clap::Args)]
pub struct TsdfArgs {
    /// Folder for the frames, poses, volume and boothcap's mesh (created; files overwritten).
    #[arg(long, env = "BOOTHCAP_BENCH_DIR")]
    pub dir: PathBuf,
    /// Frames of the simulated hand-held scan.
    #[arg(long, env = "BOOTHCAP_BENCH_FRAMES", default_value_t = 40)]
    pub frames: usize,
    /// Voxel edge, metres.
    #[arg(long, env = "BOOTHCAP_VOXEL_M", default_value_t = 0.004)]
    pub voxel_m: f32,
    /// TSDF truncation distance, metres (default: the scan's, four voxels, at least 1 cm).
    #[arg(long, env = "BOOTHCAP_TRUNCATION_M")]
    pub truncation_m: Option<f32>,
    /// Edge of the cubic volume, metres.
    #[arg(long, env = "BOOTHCAP_VOLUME_M", default_value_t = 0.8)]
    pub volume_m: f32,
    /// Instead of the bench: score this file of little-endian f32 x, y, z vertices (the scan's
    /// world frame, as written by the peer) against the true surface, print one JSON object.
    #[arg(long)]
    pub score: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Distances of mesh vertices to the true surface: RMS and quantiles, metres.
#[derive(Clone, Debug, PartialEq)]
pub struct DistanceStats {
    pub vertices: usize,
    pub rms_m: f64,
    pub median_m: f64,
    pub p95_m: f64,
    pub max_m: f64,
}

impl DistanceStats {
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "vertices": self.vertices,
            "rms_m": self.rms_m,
            "median_m": self.median_m,
            "p95_m": self.p95_m,
            "max_m": self.max_m,
        })
    }

    pub fn of(mut d: Vec<f64>) -> Self {
        let n = d.len();
        if n == 0 {
            return Self {
                vertices: 0,
                rms_m: f64::NAN,
                median_m: f64::NAN,
                p95_m: f64::NAN,
                max_m: f64::NAN,
            };
        }
        d.sort_by(f64::total_cmp);
        let q = |p: f64| d[((p * (n - 1) as f64).round() as usize).min(n - 1)];
        Self {
            vertices: n,
            rms_m: (d.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt(),
            median_m: q(0.5),
            p95_m: q(0.95),
            max_m: d[n - 1],
        }
    }
}

/// Vertices from a file of little-endian f32 triples.
pub fn read_vertices(bytes: &[u8]) -> anyhow::Result<Vec<[f32; 3]>> {
    ensure!(
        bytes.len() % 12 == 0,
        "{} bytes is not a whole number of f32 x, y, z vertices",
        bytes.len()
    );
    Ok(bytes
        .chunks_exact(12)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8)]
        })
        .collect())
}

/// Open3D's `UniformTSDFVolume` on the same grid as boothcap's volume: Open3D puts voxel i's
/// centre at `origin + (i + ½)·voxel`, boothcap at `origin + i·voxel`, so its origin is half a
/// voxel lower; its `length` is `dims · voxel` (a cube, so one edge).
pub fn open3d_grid(volume: &TsdfVolume) -> ([f32; 3], f32, usize) {
    let h = volume.voxel_m / 2.0;
    let o = volume.origin_world_m;
    (
        [o[0] - h, o[1] - h, o[2] - h],
        volume.voxel_m * volume.dims[0] as f32,
        volume.dims[0],
    )
}

/// Scores vertices of the scan's world frame (the first camera's) against the true surface.
fn score(scan: &HandheldScan, vertices: &[[f32; 3]]) -> DistanceStats {
    let booth_from_world = scan.booth_from_camera_true[0];
    let scene = &scan.scenario.scene;
    DistanceStats::of(
        vertices
            .iter()
            .map(|v| {
                let p = booth_from_world
                    * Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
                scene.distance_to_surface_m(&p)
            })
            .collect(),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: TsdfArgs) -> anyhow::Result<()> {
    ensure!(args.frames >= 2, "--frames must be at least 2");
    let scan = HandheldScan::new(args.frames);
    if let Some(path) = &args.score {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let stats = score(&scan, &read_vertices(&bytes)?);
        println!("{}", stats.to_json());
        return Ok(());
    }
    let options = ScanOptions {
        voxel_m: args.voxel_m,
        volume_m: args.volume_m,
        truncation_m: args.truncation_m,
        ..ScanOptions::default()
    };
    let intrinsics = SimSource::new(scan.scenario.clone(), 0)?.info().intrinsics;
    let camera = pinhole(&intrinsics);
    let dir = &args.dir;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let write = |name: &str, bytes: &[u8]| {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
    };

    // The frames as the scanner fuses them: range-limited and edge-masked, in millimetres.
    let mut frames = Vec::with_capacity(args.frames);
    for k in 0..args.frames {
        eprint!("\rrendering frame {}/{}", k + 1, args.frames);
        let image = scan.render_depth(k)?;
        let (w, h) = (image.width as usize, image.height as usize);
        let masked = DepthFrame::from_raw(w, h, &image.data, image.metres_per_unit).masked(
            options.min_depth_m,
            options.max_depth_m,
            options.edge_jump_m,
        );
        let mm: Vec<u16> = masked
            .depth_m
            .iter()
            .map(|&d| (d * 1000.0).round() as u16)
            .collect();
        let bytes: Vec<u8> = mm.iter().flat_map(|v| v.to_le_bytes()).collect();
        write(&format!("depth_{k:04}.npy"), &npy("<u2", &[h, w], &bytes))?;
        frames.push(DepthFrame::from_raw(w, h, &mm, 0.001));
    }
    eprintln!();

    // The true poses in the scan's world (the first camera's frame), the same for both sides.
    let world_from_booth = scan.booth_from_camera_true[0].inverse();
    let poses: Vec<Isometry3<f64>> = scan
        .booth_from_camera_true
        .iter()
        .map(|p| world_from_booth * p)
        .collect();
    let volume = place_volume(&frames[0], &options)?;
    let (o3d_origin, o3d_length, o3d_resolution) = open3d_grid(&volume);

    let mut volume = volume;
    let mut integrate_ms = Vec::with_capacity(frames.len());
    for (k, (frame, pose)) in frames.iter().zip(&poses).enumerate() {
        eprint!("\rboothcap: integrating frame {}/{}", k + 1, frames.len());
        let t = Instant::now();
        volume.integrate(frame, &camera, pose);
        integrate_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    eprintln!();
    let t = Instant::now();
    let mesh = Mesh::from_tsdf(&volume, options.mesh_min_weight);
    let mesh_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut bytes = Vec::new();
    write_mesh(&mesh, MeshFormat::Ply, &mut bytes)?;
    write("boothcap.ply", &bytes)?;
    let stats = score(&scan, &mesh.vertices_m);

    let camera_from_world: Vec<Vec<f64>> = poses
        .iter()
        .map(|p| {
            p.inverse()
                .to_homogeneous()
                .transpose()
                .iter()
                .copied()
                .collect()
        })
        .collect();
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get().min(8));
    let report = serde_json::json!({
        "frames": frames.len(),
        "poses": "true (the simulator's), the same for both sides",
        "threads": threads,
        "voxel_m": volume.voxel_m,
        "truncation_m": volume.truncation_m,
        "dims": volume.dims,
        "integrate_ms_per_frame_mean": integrate_ms.iter().sum::<f64>() / integrate_ms.len() as f64,
        "integrate_ms_per_frame_median": median(integrate_ms.clone()),
        "mesh_ms": mesh_ms,
        "triangles": mesh.triangles.len(),
        "distance_to_truth": stats.to_json(),
    });
    let inputs = serde_json::json!({
        "frames": frames.len(),
        "depth_files": (0..frames.len()).map(|k| format!("depth_{k:04}.npy")).collect::<Vec<_>>(),
        "depth_scale": 1000.0,
        "max_depth_m": options.max_depth_m,
        "intrinsics": {
            "width": camera.width, "height": camera.height,
            "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
        },
        // Row-major 4×4 extrinsics, as Open3D's `integrate` takes them.
        "camera_from_world": camera_from_world,
        "open3d_volume": {
            "origin_m": o3d_origin,
            "length_m": o3d_length,
            "resolution": o3d_resolution,
            "sdf_trunc_m": volume.truncation_m,
        },
        "boothcap": report,
    });
    write(
        "inputs.json",
        serde_json::to_string_pretty(&inputs)?.as_bytes(),
    )?;
    if args.json {
        println!("{report}");
    } else {
        println!(
            "boothcap: {:.1} ms/frame integration (median, {threads} threads), {:.0} ms meshing, \
             {} vertices, {:.3} mm RMS to the true surface; inputs in {}",
            median(integrate_ms),
            mesh_ms,
            stats.vertices,
            stats.rms_m * 1e3,
            dir.display()
        );
    }
    Ok(())
}

/// The scanner's placement of the volume: a cube of `volume_m` centred on the first frame's
/// optical axis at the median depth of its central ninth.
fn place_volume(first: &DepthFrame, o: &ScanOptions) -> anyhow::Result<TsdfVolume> {
    let (w, h) = (first.width, first.height);
    let central: Vec<f64> = (h / 3..2 * h / 3)
        .flat_map(|v| (w / 3..2 * w / 3).map(move |u| (u, v)))
        .map(|(u, v)| f64::from(first.at(u, v)))
        .filter(|&d| d > 0.0)
        .collect();
    if central.is_empty() {
        bail!("the first frame has no depth near its centre");
    }
    let z = median(central) as f32;
    let n = (o.volume_m / o.voxel_m).ceil() as usize + 1;
    let half = o.voxel_m * (n - 1) as f32 / 2.0;
    Ok(TsdfVolume::new(
        [-half, -half, z - half],
        o.voxel_m,
        [n, n, n],
        o.truncation(),
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_summarise_to_rms_and_quantiles() {
        let s = DistanceStats::of(vec![0.003, 0.0, 0.004, 0.0, 0.0]);
        assert_eq!(s.vertices, 5);
        assert!((s.rms_m - (0.000_025f64 / 5.0).sqrt()).abs() < 1e-12);
        assert_eq!((s.median_m, s.max_m), (0.0, 0.004));
        assert!(DistanceStats::of(Vec::new()).rms_m.is_nan());
    }

    #[test]
    fn vertices_read_back_and_ragged_files_are_refused() {
        let bytes: Vec<u8> = [1.0f32, -2.5, 3.0, 0.25, 0.0, 7.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(
            read_vertices(&bytes).expect("vertices"),
            vec![[1.0, -2.5, 3.0], [0.25, 0.0, 7.0]]
        );
        assert!(read_vertices(&bytes[..10]).is_err());
    }

    #[test]
    fn open3d_grid_puts_its_voxel_centres_on_boothcaps() {
        let v = TsdfVolume::new([-0.4, -0.4, 0.5], 0.004, [201, 201, 201], 0.016).expect("v");
        let (origin, length, resolution) = open3d_grid(&v);
        let voxel = length / resolution as f32;
        assert_eq!(resolution, 201);
        assert!((voxel - 0.004).abs() < 1e-7);
        // Open3D's voxel 10 centre, origin + 10.5 voxels, is boothcap's voxel 10.
        let centre = v.voxel_world_m(10.0, 10.0, 10.0);
        for (o, c) in origin.iter().zip(centre) {
            assert!((o + 10.5 * voxel - c).abs() < 1e-6);
        }
    }
}
