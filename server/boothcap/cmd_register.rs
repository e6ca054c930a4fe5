//! `boothcap register SOURCE TARGET`: ICP of one point cloud onto another (PCD or PLY, by
//! content), printing the transform that maps SOURCE onto TARGET with its RMSE and fitness.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use boothcap_formats::pointcloud_read::{PointCloud, read_point_cloud};
use boothcap_geometry::icp::{IcpMethod, IcpOptions, IcpTarget, icp};
use boothcap_geometry::math::{Isometry3, to_row_major};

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
    /// Print one JSON object: {"transform", "rmse_m", "fitness", "iterations", ...}.
    #[arg(long, env = "BOOTHCAP_JSON")]
    pub json: bool,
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
    let source = load(&args.source)?;
    let target = load(&args.target)?;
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
    let mut prepared = IcpTarget::new(&target.points_m, normals)?;
    let started = std::time::Instant::now();
    let result = icp(
        &source.points_m,
        &mut prepared,
        &Isometry3::identity(),
        &options,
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
