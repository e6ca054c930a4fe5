//! `boothcap register SOURCE TARGET`: ICP of one point cloud onto another (PCD or PLY, by
//! content), printing the transform that maps SOURCE onto TARGET with its RMSE and fitness;
//! optionally voxel-downsampled first and started from a guess, with each iteration on stderr.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use boothcap_formats::pointcloud_read::{PointCloud, read_point_cloud};
use boothcap_geometry::icp::{IcpMethod, IcpOptions, IcpTarget, icp_with_progress};
use boothcap_geometry::math::{Isometry3, Point3, RowMajor4, from_row_major, to_row_major};
use boothcap_vision::cloud::{CloudPoint, voxel_downsample};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The cloud to move (PCD or PLY).
    pub source: PathBuf,
    /// The cloud to move it onto (PCD or PLY).
    pub target: PathBuf,
    /// Largest distance of a correspondence, metres.
    #[arg(long, env = "BOOTHCAP_MAX_DIST", default_value_t = 0.05)]
    pub max_dist: f64,
    /// Most ICP iterations.
    #[arg(long, env = "BOOTHCAP_MAX_ITER", default_value_t = 50)]
    pub max_iter: usize,
    /// Minimise point-to-plane distances (target normals from the file, else by PCA of 20
    /// neighbours) instead of point-to-point.
    #[arg(long, env = "BOOTHCAP_POINT_TO_PLANE")]
    pub point_to_plane: bool,
    /// Replace the points in each cube of this side (metres) by their centroid, in both clouds,
    /// before registering (a Kinect frame's 300k points at 1 cm become about 20k; a file's
    /// normals are then estimated again).
    #[arg(long, env = "BOOTHCAP_VOXEL_M")]
    pub voxel_m: Option<f64>,
    /// The guess to start from (`target_from_source`): sixteen numbers, a row-major 4×4 rigid
    /// transform, separated by commas or spaces, or a file holding them (as a JSON
    /// `[[..], ..]` or as text). Default: the identity.
    #[arg(long, env = "BOOTHCAP_INIT")]
    pub init: Option<String>,
    /// Print one JSON object: {"transform", "rmse_m", "fitness", "iterations", ...}.
    #[arg(long, env = "BOOTHCAP_JSON")]
    pub json: bool,
}

/// Reads `--init`: sixteen numbers inline, or a file of them.
fn initial_guess(spec: &str) -> anyhow::Result<Isometry3<f64>> {
    let text = if Path::new(spec).is_file() {
        std::fs::read_to_string(spec).with_context(|| format!("reading --init {spec}"))?
    } else {
        spec.to_owned()
    };
    let numbers: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || matches!(c, ',' | '[' | ']' | ';'))
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| anyhow!("--init: {t:?} is not a number"))
        })
        .collect::<anyhow::Result<_>>()?;
    anyhow::ensure!(
        numbers.len() == 16,
        "--init: expected sixteen numbers (a row-major 4×4 transform), got {}",
        numbers.len()
    );
    let mut m: RowMajor4 = [[0.0; 4]; 4];
    for (k, v) in numbers.into_iter().enumerate() {
        m[k / 4][k % 4] = v;
    }
    from_row_major(&m).ok_or_else(|| {
        anyhow!(
            "--init is not a rigid transform (the last row must be 0 0 0 1 and the rotation \
             orthonormal)"
        )
    })
}

/// The cloud's points, one per cube of side `voxel_m` (their centroid); normals are dropped.
fn downsampled(cloud: PointCloud, voxel_m: f64) -> PointCloud {
    let points: Vec<CloudPoint> = cloud
        .points_m
        .iter()
        .map(|p| CloudPoint {
            position_m: p.cast::<f32>(),
            rgb: [0; 3],
        })
        .collect();
    PointCloud {
        points_m: voxel_downsample(&points, voxel_m as f32)
            .iter()
            .map(|p| p.position_m.cast::<f64>())
            .collect::<Vec<Point3<f64>>>(),
        normals: None,
        colors: None,
        dropped_non_finite: cloud.dropped_non_finite,
    }
}

fn load(path: &Path) -> anyhow::Result<PointCloud> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let cloud = read_point_cloud(&bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    anyhow::ensure!(
        !cloud.points_m.is_empty(),
        "{}: no points with finite coordinates",
        path.display()
    );
    Ok(cloud)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.max_dist.is_finite() && args.max_dist > 0.0,
        "--max-dist must be a positive number of metres, got {}",
        args.max_dist
    );
    anyhow::ensure!(args.max_iter >= 1, "--max-iter must be at least 1");
    if let Some(v) = args.voxel_m {
        anyhow::ensure!(
            v.is_finite() && v > 0.0,
            "--voxel-m must be a positive number of metres, got {v}"
        );
    }
    let initial = match &args.init {
        Some(spec) => initial_guess(spec)?,
        None => Isometry3::identity(),
    };
    let (mut source, mut target) = (load(&args.source)?, load(&args.target)?);
    let read = (source.points_m.len(), target.points_m.len());
    if let Some(v) = args.voxel_m {
        source = downsampled(source, v);
        target = downsampled(target, v);
        eprintln!(
            "register: {} and {} points, {} and {} after {v} m voxels",
            read.0,
            read.1,
            source.points_m.len(),
            target.points_m.len()
        );
    }
    let options = IcpOptions {
        method: if args.point_to_plane {
            IcpMethod::PointToPlane
        } else {
            IcpMethod::PointToPoint
        },
        max_correspondence_m: args.max_dist,
        max_iterations: args.max_iter,
        ..IcpOptions::default()
    };
    let normals = if args.point_to_plane {
        target.normals.clone()
    } else {
        None
    };
    let begun = std::time::Instant::now();
    eprintln!(
        "register: indexing {} target points{}",
        target.points_m.len(),
        if args.point_to_plane && normals.is_none() {
            " and estimating their normals"
        } else {
            ""
        }
    );
    let mut prepared = IcpTarget::new(&target.points_m, normals)?;
    // icp_ms times ICP alone, as before (bench/icp_open3d.py compares it with Open3D's).
    let started = std::time::Instant::now();
    let result = icp_with_progress(
        &source.points_m,
        &mut prepared,
        &initial,
        &options,
        &mut |it| {
            eprintln!(
                "register: iteration {}/{}: rmse {:.6} m, {} correspondences, {:.1} s",
                it.iteration,
                options.max_iterations,
                it.rmse_m,
                it.correspondences,
                begun.elapsed().as_secs_f64()
            )
        },
    )
    .with_context(|| {
        format!(
            "registering {} onto {}",
            args.source.display(),
            args.target.display()
        )
    })?;
    let seconds = started.elapsed().as_secs_f64();
    let transform = to_row_major(&result.target_from_source);
    if args.json {
        let v = serde_json::json!({
            "transform": transform,
            "rmse_m": result.rmse_m,
            "fitness": result.fitness,
            "iterations": result.iterations,
            "converged": result.converged,
            "correspondences": result.correspondences,
            "source_points": source.points_m.len(),
            "target_points": target.points_m.len(),
            "source_points_read": read.0,
            "target_points_read": read.1,
            "voxel_m": args.voxel_m,
            "method": if args.point_to_plane { "point_to_plane" } else { "point_to_point" },
            "icp_ms": seconds * 1e3,
        });
        println!("{v}");
    } else {
        println!(
            "{} ({} points) onto {} ({} points), {}:",
            args.source.display(),
            source.points_m.len(),
            args.target.display(),
            target.points_m.len(),
            if args.point_to_plane {
                "point to plane"
            } else {
                "point to point"
            }
        );
        for row in transform {
            println!(
                "  {:>12.8} {:>12.8} {:>12.8} {:>12.8}",
                row[0], row[1], row[2], row[3]
            );
        }
        println!(
            "rmse {:.6} m, fitness {:.4} ({} correspondences), {} iterations{}, {:.2} ms",
            result.rmse_m,
            result.fitness,
            result.correspondences,
            result.iterations,
            if result.converged {
                ", converged"
            } else {
                ", not converged"
            },
            seconds * 1e3
        );
    }
    Ok(())
}
