//! `boothcap robot-check`: checks a recorded session against a robot cell (reach, joint limits,
//! one configuration per stroke, wrist singularity, joint speeds), straight from the data dir's
//! SQLite file (the same code as `GET /api/sessions/{id}/robot-check`).

use std::path::PathBuf;

use anyhow::{Context, anyhow, bail};
use boothcap_aggregator::robot_check::{RobotCheckOptions, check_session};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the aggregator's SQLite database.
    #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
    pub data_dir: PathBuf,
    /// Session id (as listed by GET /api/sessions).
    #[arg(long, env = "BOOTHCAP_SESSION")]
    pub session: i64,
    /// Robot model: a URDF file stem or UR folder name in --robots-dir (e.g. irb52_7_145).
    #[arg(long, env = "BOOTHCAP_ROBOT")]
    pub robot: String,
    /// The robot base in the session's frame: x,y,z,qw,qx,qy,qz (m); the frame's origin when
    /// missing.
    #[arg(long, env = "BOOTHCAP_ROBOT_BASE", allow_hyphen_values = true)]
    pub base: Option<String>,
    /// The gun's TCP in the flange (tool0) frame: x,y,z,qw,qx,qy,qz (m); the flange when missing.
    #[arg(long, env = "BOOTHCAP_ROBOT_TCP", allow_hyphen_values = true)]
    pub tcp: Option<String>,
    /// Folder of the robot models.
    #[arg(long, env = "BOOTHCAP_ROBOTS_DIR", default_value = boothcap_aggregator::robot_check::DEFAULT_ROBOTS_DIR)]
    pub robots_dir: PathBuf,
    /// Joint 5 closer than this to 0° or 180° is singular, degrees.
    #[arg(long, env = "BOOTHCAP_WRIST_MARGIN_DEG")]
    pub wrist_margin_deg: Option<String>,
    /// The lower arm and forearm closer than this to in line (stretched out or folded back) is
    /// singular, degrees (5 by default).
    #[arg(long, env = "BOOTHCAP_ELBOW_MARGIN_DEG")]
    pub elbow_margin_deg: Option<String>,
    /// The wrist point closer than this to over the base (the shoulder singularity) is singular,
    /// millimetres (50 by default).
    #[arg(long, env = "BOOTHCAP_SHOULDER_MARGIN_MM")]
    pub shoulder_margin_mm: Option<String>,
    /// Ramer-Douglas-Peucker tolerance of the targets, metres (0.002 by default).
    #[arg(long, env = "BOOTHCAP_SIMPLIFY_M")]
    pub simplify_m: Option<String>,
    /// Only this marker or rigid body.
    #[arg(long, env = "BOOTHCAP_TARGET")]
    pub target: Option<String>,
    /// Keep samples from this many seconds after the session start.
    #[arg(long, env = "BOOTHCAP_FROM_S", allow_hyphen_values = true)]
    pub from_s: Option<String>,
    /// Keep samples up to this many seconds after the session start.
    #[arg(long, env = "BOOTHCAP_TO_S", allow_hyphen_values = true)]
    pub to_s: Option<String>,
    /// A fixed TCP orientation w,x,y,z for a marker without one.
    #[arg(long, env = "BOOTHCAP_ORIENTATION", allow_hyphen_values = true)]
    pub orientation: Option<String>,
    /// Print the whole report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// With --json: each target also gets `tcp_m` and `links_m` (the arm's joint positions from
    /// the URDF's forward kinematics, in the session's frame).
    #[arg(long, requires = "json")]
    pub links: bool,
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    if !args.data_dir.join("boothcap.sqlite").exists() {
        bail!("no boothcap.sqlite in {}", args.data_dir.display());
    }
    let links = args.links.then(|| "true".to_owned());
    let named = [
        ("robot", Some(&args.robot)),
        ("base", args.base.as_ref()),
        ("tcp", args.tcp.as_ref()),
        ("wrist_margin_deg", args.wrist_margin_deg.as_ref()),
        ("elbow_margin_deg", args.elbow_margin_deg.as_ref()),
        ("shoulder_margin_mm", args.shoulder_margin_mm.as_ref()),
        ("simplify_m", args.simplify_m.as_ref()),
        ("target", args.target.as_ref()),
        ("from_s", args.from_s.as_ref()),
        ("to_s", args.to_s.as_ref()),
        ("orientation", args.orientation.as_ref()),
        ("links", links.as_ref()),
    ];
    let options = RobotCheckOptions::parse(
        named
            .iter()
            .filter_map(|(k, v)| v.map(|v| (*k, v.as_str()))),
    )
    .map_err(|e| anyhow!("{e}"))?;
    let storage = boothcap_aggregator::Storage::open(&args.data_dir)
        .await
        .with_context(|| format!("opening {}", args.data_dir.display()))?;
    let report = check_session(&storage, &args.robots_dir, None, args.session, &options)
        .await
        .map_err(|e| anyhow!("{e}"))?
        .ok_or_else(|| anyhow!("no session {}", args.session))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let s = &report.summary;
    println!(
        "{}: {} targets in {} strokes: {} ok, {} unreachable, {} past a joint limit, {} singular, {} too fast",
        report.robot,
        s.targets,
        s.strokes.len(),
        s.counts.ok,
        s.counts.unreachable,
        s.counts.joint_limit,
        s.counts.singular,
        s.counts.too_fast
    );
    for stroke in &s.strokes {
        println!(
            "  stroke {} ({:.2}-{:.2} s): {} targets, {} failed, configuration {}",
            stroke.index,
            stroke.from_s,
            stroke.to_s,
            stroke.targets,
            stroke.failed,
            stroke.branch_label.as_deref().unwrap_or("none")
        );
    }
    println!(
        "  largest FK error of a solution: {:.6} mm, {:.6} deg; smallest margins: wrist {}, \
         elbow {}, shoulder {}",
        s.max_fk_error_mm,
        s.max_fk_error_deg,
        s.min_wrist_margin_deg
            .map_or("-".to_owned(), |m| format!("{m:.1} deg")),
        s.min_elbow_margin_deg
            .map_or("-".to_owned(), |m| format!("{m:.1} deg")),
        s.min_shoulder_margin_mm
            .map_or("-".to_owned(), |m| format!("{m:.0} mm"))
    );
    for t in report.targets.iter().filter(|t| t.note.is_some()).take(20) {
        println!(
            "  {:>8.3} s {:?}: {}",
            t.t_s,
            t.verdict,
            t.note.as_deref().unwrap_or("")
        );
    }
    for suggestion in &s.suggestions {
        println!("  fix: {suggestion}");
    }
    if s.ok {
        println!("  the robot can follow the path");
    }
    Ok(())
}
