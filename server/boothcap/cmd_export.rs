//! `boothcap export`: writes a recorded session in one of the export formats, straight from the
//! data dir's SQLite file (no server needed; the same code as `GET /api/sessions/{id}/export`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, anyhow, bail};
use boothcap_aggregator::export::{ExportOptions, export_session};
use boothcap_aggregator::meshes::{self, FilmQuery, MeshExport};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the aggregator's SQLite database.
    #[arg(long, env = "BOOTHCAP_DATA_DIR", default_value = "./boothcap-data")]
    pub data_dir: PathBuf,
    /// Session id (as listed by GET /api/sessions).
    #[arg(long, env = "BOOTHCAP_SESSION")]
    pub session: i64,
    /// csv, json, kinectlog, trc, tum, rapid, ply, pcd, krl (.zip), fanuc (.zip), urscript,
    /// mcap (ROS 2 messages), c3d; and of the session's mesh: stl, gcode (sliced by PrusaSlicer,
    /// BOOTHCAP_SLICER or prusa-slicer on PATH), film (PLY with the simulated thickness).
    #[arg(long, env = "BOOTHCAP_FORMAT")]
    pub format: String,
    /// Output file; standard output when missing.
    #[arg(short, long, env = "BOOTHCAP_OUTPUT")]
    pub output: Option<PathBuf>,
    /// none, ma:N (moving average) or sg:N:P (Savitzky-Golay).
    #[arg(long, env = "BOOTHCAP_SMOOTH")]
    pub smooth: Option<String>,
    /// Ramer-Douglas-Peucker tolerance, metres.
    #[arg(long, env = "BOOTHCAP_SIMPLIFY_M")]
    pub simplify_m: Option<String>,
    /// Resample to this rate, Hz.
    #[arg(long, env = "BOOTHCAP_RESAMPLE_HZ")]
    pub resample_hz: Option<String>,
    /// Bridge gaps up to this long, seconds; longer ones stay gaps.
    #[arg(long, env = "BOOTHCAP_MAX_GAP_S")]
    pub max_gap_s: Option<String>,
    /// Keep samples from this many seconds after the session start.
    #[arg(long, env = "BOOTHCAP_FROM_S", allow_hyphen_values = true)]
    pub from_s: Option<String>,
    /// Keep samples up to this many seconds after the session start.
    #[arg(long, env = "BOOTHCAP_TO_S", allow_hyphen_values = true)]
    pub to_s: Option<String>,
    /// none, jump:V[:M] (the seed's jump test) or hampel:H:K.
    #[arg(long, env = "BOOTHCAP_OUTLIERS")]
    pub outliers: Option<String>,
    /// Only this marker or rigid body.
    #[arg(long, env = "BOOTHCAP_TARGET")]
    pub target: Option<String>,
    /// Robot programs: the tool's name (RAPID tooldata).
    #[arg(long, env = "BOOTHCAP_TOOL")]
    pub tool: Option<String>,
    /// Robot programs: the work object's name (RAPID wobjdata).
    #[arg(long, env = "BOOTHCAP_WOBJ")]
    pub wobj: Option<String>,
    /// Robot programs: the paint output's name (RAPID).
    #[arg(long, env = "BOOTHCAP_SIGNAL")]
    pub signal: Option<String>,
    /// Robot programs: module/program name (default from the session).
    #[arg(long, env = "BOOTHCAP_MODULE")]
    pub module: Option<String>,
    /// Robot programs: tool number (KUKA TOOL_DATA, FANUC UTOOL).
    #[arg(long, env = "BOOTHCAP_TOOL_NUMBER")]
    pub tool_number: Option<String>,
    /// Robot programs: base number (KUKA BASE_DATA, FANUC UFRAME).
    #[arg(long, env = "BOOTHCAP_BASE_NUMBER")]
    pub base_number: Option<String>,
    /// Robot programs: paint output number (KUKA $OUT, FANUC DO, UR standard output).
    #[arg(long, env = "BOOTHCAP_SIGNAL_NUMBER")]
    pub signal_number: Option<String>,
    /// Robot programs: the gun's TCP in the flange, x,y,z[,qw,qx,qy,qz] (m).
    #[arg(long, env = "BOOTHCAP_TCP", allow_hyphen_values = true)]
    pub tcp: Option<String>,
    /// Robot programs: the gun's mass, kg.
    #[arg(long, env = "BOOTHCAP_TOOL_MASS_KG")]
    pub tool_mass_kg: Option<String>,
    /// Robot programs: the gun switches this long before each trigger edge, ms.
    #[arg(long, env = "BOOTHCAP_LEAD_MS")]
    pub lead_ms: Option<String>,
    /// Robot programs: factor on the demonstrated speeds.
    #[arg(long, env = "BOOTHCAP_SPEED_OVERRIDE")]
    pub speed_override: Option<String>,
    /// Robot programs: approach and retract distance along the tool's z, m.
    #[arg(long, env = "BOOTHCAP_APPROACH_M")]
    pub approach_m: Option<String>,
    /// Robot programs: home joints j1,...,j6 in degrees.
    #[arg(long, env = "BOOTHCAP_HOME", allow_hyphen_values = true)]
    pub home: Option<String>,
    /// Robot programs: at most this many moves per routine.
    #[arg(long, env = "BOOTHCAP_MAX_TARGETS")]
    pub max_targets: Option<String>,
    /// Robot programs: write even targets that failed the robot check (true/false).
    #[arg(long, env = "BOOTHCAP_FORCE")]
    pub force: Option<String>,
    /// Robot programs: check the path on this robot model first (a name in --robots-dir, e.g.
    /// irb52_7_145); the program then carries the joints and configurations the check kept.
    #[arg(long, env = "BOOTHCAP_ROBOT")]
    pub robot: Option<String>,
    /// Robot programs: the robot base in the session's frame, x,y,z,qw,qx,qy,qz (m).
    #[arg(long, env = "BOOTHCAP_BASE", allow_hyphen_values = true)]
    pub base: Option<String>,
    /// Folder of the robot models (URDFs, UR YAML files).
    #[arg(long, env = "BOOTHCAP_ROBOTS_DIR", default_value = boothcap_aggregator::robot_check::DEFAULT_ROBOTS_DIR)]
    pub robots_dir: PathBuf,
    /// RAPID: fixed tool orientation w,x,y,z.
    #[arg(long, env = "BOOTHCAP_ORIENTATION", allow_hyphen_values = true)]
    pub orientation: Option<String>,
    /// PLY and PCD: rgb (the cameras' colours) or camera (one colour per camera).
    #[arg(long, env = "BOOTHCAP_COLOUR")]
    pub colour: Option<String>,
    /// MCAP: whether the cloud keyframes go in (true/false; true by default).
    #[arg(long, env = "BOOTHCAP_CLOUDS")]
    pub clouds: Option<String>,
    /// TRC: z-up (boothcap's, the default) or y-up (OpenSim's: heights on y).
    #[arg(long, env = "BOOTHCAP_AXES")]
    pub axes: Option<String>,
    /// TRC: m or mm (the default).
    #[arg(long, env = "BOOTHCAP_UNITS")]
    pub units: Option<String>,
    /// Most rows resampling may make (targets × span × resample_hz), as the aggregator's flag.
    #[arg(long, env = "BOOTHCAP_MAX_RESAMPLED_ROWS",
          default_value_t = boothcap_aggregator::export::DEFAULT_MAX_RESAMPLED_ROWS)]
    pub max_resampled_rows: u64,
}

pub async fn run(args: Args) -> anyhow::Result<()> {
    if !args.data_dir.join("boothcap.sqlite").exists() {
        bail!("no boothcap.sqlite in {}", args.data_dir.display());
    }
    let named = [
        ("format", Some(&args.format)),
        ("smooth", args.smooth.as_ref()),
        ("simplify_m", args.simplify_m.as_ref()),
        ("resample_hz", args.resample_hz.as_ref()),
        ("max_gap_s", args.max_gap_s.as_ref()),
        ("from_s", args.from_s.as_ref()),
        ("to_s", args.to_s.as_ref()),
        ("outliers", args.outliers.as_ref()),
        ("target", args.target.as_ref()),
        ("tool", args.tool.as_ref()),
        ("wobj", args.wobj.as_ref()),
        ("signal", args.signal.as_ref()),
        ("orientation", args.orientation.as_ref()),
        ("module", args.module.as_ref()),
        ("tool_number", args.tool_number.as_ref()),
        ("base_number", args.base_number.as_ref()),
        ("signal_number", args.signal_number.as_ref()),
        ("tcp", args.tcp.as_ref()),
        ("tool_mass_kg", args.tool_mass_kg.as_ref()),
        ("lead_ms", args.lead_ms.as_ref()),
        ("speed_override", args.speed_override.as_ref()),
        ("approach_m", args.approach_m.as_ref()),
        ("home", args.home.as_ref()),
        ("max_targets", args.max_targets.as_ref()),
        ("force", args.force.as_ref()),
        ("robot", args.robot.as_ref()),
        ("base", args.base.as_ref()),
        ("colour", args.colour.as_ref()),
        ("clouds", args.clouds.as_ref()),
        ("axes", args.axes.as_ref()),
        ("units", args.units.as_ref()),
    ];
    // The formats of the session's mesh (`boothcap_aggregator::meshes`): only `target` applies.
    let mesh_format = MeshExport::named(&args.format);
    if mesh_format.is_some() || args.format == "film" {
        if let Some((k, _)) = named
            .iter()
            .find(|(k, v)| v.is_some() && *k != "format" && *k != "target")
        {
            bail!(
                "--{} does not apply to --format {}",
                k.replace('_', "-"),
                args.format
            );
        }
        let storage = boothcap_aggregator::Storage::open(&args.data_dir)
            .await
            .with_context(|| format!("opening {}", args.data_dir.display()))?;
        let bytes = match mesh_format {
            Some(kind) => meshes::export(&storage, args.session, kind).await,
            None => {
                let query = FilmQuery {
                    target: args.target.clone(),
                    ..FilmQuery::default()
                };
                meshes::film(&storage, args.session, &query)
                    .await
                    .map(|r| r.map(|r| r.ply))
            }
        }
        .map_err(|e| anyhow!("{e}"))?
        .ok_or_else(|| anyhow!("no session {}", args.session))?;
        match &args.output {
            Some(path) => std::fs::write(path, &bytes)
                .with_context(|| format!("writing {}", path.display()))?,
            None => std::io::stdout().lock().write_all(&bytes)?,
        }
        return Ok(());
    }
    let mut options = ExportOptions::parse(
        named
            .iter()
            .filter_map(|(k, v)| v.map(|v| (*k, v.as_str()))),
    )
    .map_err(|e| anyhow!("{e}"))?;
    options.max_resampled_rows = args.max_resampled_rows;
    let storage = boothcap_aggregator::Storage::open(&args.data_dir)
        .await
        .with_context(|| format!("opening {}", args.data_dir.display()))?;
    let robots = boothcap_aggregator::export::Robots {
        dir: &args.robots_dir,
        default_cell: None,
    };
    let export = export_session(&storage, args.session, &options, Some(robots))
        .await
        .map_err(|e| anyhow!("{e}"))?
        .ok_or_else(|| anyhow!("no session {}", args.session))?;
    // Written as it is made (the row formats), not held whole first.
    match &args.output {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("writing {}", path.display()))?;
            let mut out = std::io::BufWriter::new(file);
            export
                .write_to(&mut out)
                .and_then(|()| out.flush())
                .with_context(|| format!("writing {}", path.display()))?
        }
        None => {
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            export.write_to(&mut out)?;
            out.flush()?
        }
    }
    Ok(())
}
