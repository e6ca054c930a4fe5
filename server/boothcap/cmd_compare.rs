//! `boothcap compare REF EST`: the translation error of an estimated trajectory against a
//! reference (TUM, boothcap CSV, kinectlog or TRC, recognised by content), with evo's time
//! association or the seed's point-to-segment distance, and none/shift/se3/sim3 alignment.
//!
//! The files' time bases are inferred (seconds since the epoch, as TUM and the CSV's `t_unix_s`
//! have them; a time of day under a dated kinectlog header, or without one; seconds from the
//! session start, as TRC and older CSVs have them) and aligned before the association, so two
//! exports of one session compare without flags; `--t-offset` shifts the estimate further.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use boothcap_formats::{Format, PathSample, detect, read_path};
use boothcap_geometry::compare::{
    Align, Assoc, CompareError, CompareOptions, TimedPosition, compare,
};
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
    /// Seconds added to the estimate's times, after the time bases are aligned.
    #[arg(
        long,
        env = "BOOTHCAP_T_OFFSET",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    pub t_offset: f64,
    /// Print one JSON object: the statistics plus "align" and "assoc".
    #[arg(long, env = "BOOTHCAP_JSON")]
    pub json: bool,
}

const NS_PER_DAY: i64 = 86_400 * 1_000_000_000;

/// Stamps from 1973 on (10^8 s) are taken as seconds since the epoch; smaller ones count from
/// the start of a recording.
const EPOCH_FROM_NS: i64 = 100_000_000 * 1_000_000_000;

/// What a file's stamps count from, as far as its format and values tell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum TimeBase {
    /// Seconds since the Unix epoch (TUM as boothcap and the TUM benchmark write it, the CSV's
    /// `t_unix_s`, a kinectlog's time of day under its dated header).
    Epoch,
    /// A time of day with no date (a kinectlog whose header date is missing or unreadable).
    TimeOfDay,
    /// Seconds from the start of the recording (TRC, a CSV without `t_unix_s`, a TUM file with
    /// small stamps).
    FromStart,
}

impl TimeBase {
    fn name(self) -> &'static str {
        match self {
            Self::Epoch => "epoch",
            Self::TimeOfDay => "time_of_day",
            Self::FromStart => "from_start",
        }
    }

    fn describe(self) -> &'static str {
        match self {
            Self::Epoch => "seconds since the epoch",
            Self::TimeOfDay => "a time of day without a date",
            Self::FromStart => "seconds from the start",
        }
    }
}

/// A trajectory file as read: its poses and their time base.
struct Loaded {
    samples: Vec<PathSample>,
    base: TimeBase,
}

fn load(path: &Path, format: Option<Format>, marker: Option<&str>) -> anyhow::Result<Loaded> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let format = match format.or_else(|| detect(&text)) {
        Some(f) => f,
        None => bail!(
            "{}: not a TUM, boothcap CSV, kinectlog or TRC file (use --format)",
            path.display()
        ),
    };
    let bad = |e: boothcap_formats::FormatError| anyhow!("{}: {e}", path.display());
    let (mut samples, base) = match format {
        Format::Kinectlog => {
            let log = boothcap_formats::kinectlog::read_kinectlog(&text).map_err(bad)?;
            let base = match log.start_ns {
                Some(_) => TimeBase::Epoch,
                None => TimeBase::TimeOfDay,
            };
            (log.samples, base)
        }
        Format::Csv => {
            let base = if boothcap_formats::csv::csv_has_unix_time(&text) {
                TimeBase::Epoch
            } else {
                TimeBase::FromStart
            };
            (read_path(&text, format, marker).map_err(bad)?, base)
        }
        Format::Tum => {
            let samples = read_path(&text, format, marker).map_err(bad)?;
            let base = match samples.first() {
                Some(s) if s.t_ns >= EPOCH_FROM_NS => TimeBase::Epoch,
                _ => TimeBase::FromStart,
            };
            (samples, base)
        }
        _ => (
            read_path(&text, format, marker).map_err(bad)?,
            TimeBase::FromStart,
        ),
    };
    if format == Format::Csv {
        let name = marker
            .map(str::to_owned)
            .or_else(|| samples.first().map(|s| s.target.clone()));
        samples.retain(|s| Some(&s.target) == name.as_ref());
    }
    if samples.is_empty() {
        bail!("{}: no poses", path.display());
    }
    samples.sort_by_key(|s| s.t_ns);
    Ok(Loaded { samples, base })
}

/// The ns to add to the estimate's times so both count from the same origin, and how that was
/// decided. Same bases need nothing; a time of day takes the date of the epoch stamps (the
/// whole number of days nearest to them); a file counting from its start is laid onto the other
/// with their first poses simultaneous (true of two exports of one session).
fn inferred_shift_ns(reference: &Loaded, estimate: &Loaded) -> (i64, &'static str) {
    use TimeBase::*;
    let r0 = reference.samples[0].t_ns;
    let e0 = estimate.samples[0].t_ns;
    match (reference.base, estimate.base) {
        (a, b) if a == b => (0, "same time base"),
        (Epoch, TimeOfDay) | (TimeOfDay, Epoch) => {
            let days = ((r0 - e0) as f64 / NS_PER_DAY as f64).round() as i64;
            (days * NS_PER_DAY, "time of day dated by the epoch stamps")
        }
        _ => (r0 - e0, "first poses taken as simultaneous"),
    }
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    if args.max_dt.is_nan() || args.max_dt < 0.0 {
        bail!("--max-dt must be a non-negative number of seconds");
    }
    if !args.t_offset.is_finite() || args.t_offset.abs() > 1e9 {
        bail!("--t-offset must be a number of seconds (at most 1e9 either way)");
    }
    let reference_file = load(&args.reference, args.format, args.marker.as_deref())?;
    let estimate_file = load(&args.estimate, args.format, args.marker.as_deref())?;
    let (inferred_ns, how) = inferred_shift_ns(&reference_file, &estimate_file);
    let shift_ns = inferred_ns + (args.t_offset * 1e9).round() as i64;
    let reference = &reference_file.samples;
    let estimate = &estimate_file.samples;
    // One time origin for both, so absolute stamps (TUM) stay comparable and keep their precision.
    let t0 = reference[0].t_ns.min(estimate[0].t_ns + shift_ns);
    let timed = |s: &[PathSample], shift_ns: i64| -> Vec<TimedPosition> {
        s.iter()
            .map(|p| TimedPosition {
                t_s: (p.t_ns + shift_ns - t0) as f64 * 1e-9,
                position_m: Point3::from(p.position_m),
            })
            .collect()
    };
    let options = CompareOptions {
        align: args.align,
        assoc: args.assoc,
        max_dt_s: args.max_dt,
    };
    let (r, e) = (timed(reference, 0), timed(estimate, shift_ns));
    let result = match compare(&r, &e, &options) {
        Err(CompareError::NoPairs { max_dt_s }) => {
            let span =
                |t: &[TimedPosition]| format!("{:.3} s to {:.3} s", t[0].t_s, t[t.len() - 1].t_s);
            bail!(
                "no poses associated within {max_dt_s} s. The reference's times are {} ({}), \
                 the estimate's {} ({}); aligned: {how}, shifted {:.6} s with --t-offset {}. \
                 Give --t-offset SECONDS, a larger --max-dt, or --assoc nearest to pair each \
                 pose with the nearest point of the reference path instead of by time",
                reference_file.base.describe(),
                span(&r),
                estimate_file.base.describe(),
                span(&e),
                shift_ns as f64 * 1e-9,
                args.t_offset
            )
        }
        other => other?,
    };
    if args.json {
        let mut v = serde_json::to_value(result.stats)?;
        v["align"] = serde_json::json!(args.align);
        v["assoc"] = serde_json::json!(args.assoc);
        v["time_bases"] = serde_json::json!({
            "reference": reference_file.base.name(),
            "estimate": estimate_file.base.name(),
        });
        v["t_shift_s"] = serde_json::json!(shift_ns as f64 * 1e-9);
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
            "time bases: reference {}, estimate {}; estimate shifted {:.6} s ({how}{})",
            reference_file.base.describe(),
            estimate_file.base.describe(),
            shift_ns as f64 * 1e-9,
            if args.t_offset != 0.0 {
                " and --t-offset"
            } else {
                ""
            }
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
