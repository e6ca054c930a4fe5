//! `boothcap compare REF EST`: the translation error of an estimated trajectory against a
//! reference (TUM, boothcap CSV, kinectlog or TRC, recognised by content), with evo's time
//! association or the seed's point-to-segment distance, and none/shift/se3/sim3 alignment.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use boothcap_formats::{Format, PathSample, detect, read_path};
use boothcap_geometry::compare::{Align, Assoc, CompareOptions, TimedPosition, compare};
use boothcap_geometry::math::Point3;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Reference trajectory file.
    pub reference: PathBuf,
    /// Estimated trajectory file.
    pub estimate: PathBuf,
    /// none, shift (translation only), se3 or sim3 (Umeyama).
    #[arg(long, env = "BOOTHCAP_ALIGN", default_value = "none")]
    pub align: Align,
    /// time (nearest stamp within --max-dt) or nearest (point to segment).
    #[arg(long, env = "BOOTHCAP_ASSOC", default_value = "time")]
    pub assoc: Assoc,
    /// Largest time difference of an associated pair, seconds.
    #[arg(long, env = "BOOTHCAP_MAX_DT", default_value_t = 0.01)]
    pub max_dt: f64,
    /// Read both files as this format (tum, csv, kinectlog, trc) instead of detecting it.
    #[arg(long, env = "BOOTHCAP_COMPARE_FORMAT")]
    pub format: Option<Format>,
    /// TRC marker (or CSV target) to compare; the first one otherwise.
    #[arg(long, env = "BOOTHCAP_MARKER")]
    pub marker: Option<String>,
    /// Print one JSON object: the statistics plus "align" and "assoc".
    #[arg(long, env = "BOOTHCAP_JSON")]
    pub json: bool,
}

fn load(
    path: &Path,
    format: Option<Format>,
    marker: Option<&str>,
) -> anyhow::Result<Vec<PathSample>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let format = match format.or_else(|| detect(&text)) {
        Some(f) => f,
        None => bail!(
            "{}: not a TUM, boothcap CSV, kinectlog or TRC file (use --format)",
            path.display()
        ),
    };
    let mut samples =
        read_path(&text, format, marker).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    if format == Format::Csv {
        let name = marker
            .map(str::to_owned)
            .or_else(|| samples.first().map(|s| s.target.clone()));
        samples.retain(|s| Some(&s.target) == name.as_ref());
    }
    if samples.is_empty() {
        bail!("{}: no poses", path.display());
    }
    Ok(samples)
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    if args.max_dt.is_nan() || args.max_dt < 0.0 {
        bail!("--max-dt must be a non-negative number of seconds");
    }
    let reference = load(&args.reference, args.format, args.marker.as_deref())?;
    let estimate = load(&args.estimate, args.format, args.marker.as_deref())?;
    // One time origin for both, so absolute stamps (TUM) stay comparable and keep their precision.
    let t0 = reference[0].t_ns.min(estimate[0].t_ns);
    let timed = |s: &[PathSample]| -> Vec<TimedPosition> {
        s.iter()
            .map(|p| TimedPosition {
                t_s: (p.t_ns - t0) as f64 * 1e-9,
                position_m: Point3::from(p.position_m),
            })
            .collect()
    };
    let options = CompareOptions {
        align: args.align,
        assoc: args.assoc,
        max_dt_s: args.max_dt,
    };
    let result = compare(&timed(&reference), &timed(&estimate), &options)?;
    if args.json {
        let mut v = serde_json::to_value(result.stats)?;
        v["align"] = serde_json::json!(args.align);
        v["assoc"] = serde_json::json!(args.assoc);
        println!("{v}");
    } else {
        let s = result.stats;
        println!(
            "{} pairs ({} reference, {} estimate poses), align {}, assoc {}",
            s.n,
            reference.len(),
            estimate.len(),
            args.align,
            args.assoc
        );
        println!(
            "rmse {:.6} m  mean {:.6} m  median {:.6} m  std {:.6} m  min {:.6} m  max {:.6} m  sse {:.6} m²",
            s.rmse_m, s.mean_m, s.median_m, s.std_m, s.min_m, s.max_m, s.sse_m2
        );
        let xf = result.reference_from_estimate;
        if args.align != Align::None {
            let t = xf.translation;
            println!(
                "reference_from_estimate: translation ({:.6}, {:.6}, {:.6}) m, rotation {:.6} rad, scale {:.6}",
                t.x,
                t.y,
                t.z,
                xf.rotation.angle(),
                xf.scale
            );
        }
    }
    Ok(())
}
