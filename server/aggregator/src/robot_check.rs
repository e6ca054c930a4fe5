//! The robot check of a session: the library function behind
//! `GET /api/sessions/{id}/robot-check?robot=NAME&...` (routed in `crate::http::robots`) that
//! `boothcap robot-check` calls without a server.
//!
//! Options: `robot=` (a model name of the robots directory; the cell's default when missing),
//! `base=x,y,z,qw,qx,qy,qz` (the robot base in the session's frame), `tcp=x,y,z,qw,qx,qy,qz`
//! (the gun's TCP in the flange frame, `flange_from_tcp`), `wrist_margin_deg=`,
//! `elbow_margin_deg=`, `shoulder_margin_mm=` (the singularity thresholds), `links=true`
//! (each target also gets `tcp_m` and `links_m`, the arm's chain from the URDF's forward
//! kinematics in the session's frame, which the dashboard draws), and the processing options of
//! exports (`smooth`, `simplify_m` (2 mm by default, as RAPID), `resample_hz`, `max_gap_s`,
//! `from_s`, `to_s`, `outliers`, `target`, `orientation=w,x,y,z` for markers without one).
//!
//! Also `GET /api/robots`: the catalog's names and the default cell with its arm at zero joints.

use std::path::{Path, PathBuf};

use boothcap_formats::rapid::RapidTarget;
use boothcap_geometry::math::{Isometry3, Translation3, UnitQuaternion};
use boothcap_robot::check::{
    Cell, CheckOptions, CheckReport, TimedPose, add_links, check_path, mean_orientation, pose7,
};
use boothcap_robot::{Catalog, RobotError};
use nalgebra::Quaternion;

use crate::export::{ExportError, ExportOptions, SessionData};
use crate::storage::Storage;

/// The robot cell a check uses when the request names none (the demo's booth has one).
#[derive(Clone, Debug, PartialEq)]
pub struct CellDefaults {
    pub robot: String,
    pub frame_from_base: Isometry3<f64>,
    pub flange_from_tcp: Isometry3<f64>,
}

/// Half the window the demonstrated orientation is averaged over by default, seconds.
pub const DEFAULT_ORIENTATION_WINDOW_S: f64 = 0.25;

/// Where the robot models are when nobody says: the project's shared data beside the checkout.
pub const DEFAULT_ROBOTS_DIR: &str = "../shared/data/robots";

/// Reads the model files of a robots directory (`*.urdf` and `*.yaml`, at its top and one
/// folder down) into a catalog.
pub fn load_catalog(dir: &Path) -> std::io::Result<Catalog> {
    let mut files = Vec::new();
    let wanted = |p: &Path| {
        p.extension()
            .is_some_and(|e| e == "urdf" || e == "yaml" || e == "yml")
    };
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            for inner in std::fs::read_dir(&path)? {
                let inner = inner?;
                if wanted(&inner.path()) {
                    let rel = format!("{name}/{}", inner.file_name().to_string_lossy());
                    files.push((rel, std::fs::read_to_string(inner.path())?));
                }
            }
        } else if wanted(&path) {
            files.push((name, std::fs::read_to_string(&path)?));
        }
    }
    Ok(Catalog::from_files(&files))
}

/// A pose `x,y,z,qw,qx,qy,qz` (metres; the quaternion is normalised).
pub fn parse_pose(name: &str, value: &str) -> Result<Isometry3<f64>, String> {
    let v: Vec<f64> = value
        .split(',')
        .map(|c| c.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("option `{name}`: {value:?} is not x,y,z,qw,qx,qy,qz"))?;
    if v.len() != 7 || v.iter().any(|c| !c.is_finite()) {
        return Err(format!(
            "option `{name}`: {value:?} is not seven numbers x,y,z,qw,qx,qy,qz"
        ));
    }
    let q = Quaternion::new(v[3], v[4], v[5], v[6]);
    if q.norm() < 1e-9 {
        return Err(format!("option `{name}`: the quaternion is zero"));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Option `name`'s value as a number within `[lo, hi]`, or the error that says so.
fn bounded(name: &str, value: &str, lo: f64, hi: f64) -> Result<f64, ExportError> {
    match value.trim().parse::<f64>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(ExportError::BadOption(format!(
            "option `{name}`: {value:?} is not a number in [{lo}, {hi}]"
        ))),
    }
}

/// Everything a robot check can be asked for.
#[derive(Clone, Debug)]
pub struct RobotCheckOptions {
    pub robot: Option<String>,
    pub frame_from_base: Option<Isometry3<f64>>,
    pub flange_from_tcp: Option<Isometry3<f64>>,
    pub check: CheckOptions,
    /// Half the window over which the demonstrated orientation is averaged, seconds (0: off).
    pub orientation_window_s: f64,
    /// The path processing (an export's options, RAPID's defaults).
    pub export: ExportOptions,
    /// Whether each target also gets its TCP position and the arm's link points in the
    /// session's frame (`tcp_m`, `links_m`).
    pub links: bool,
}

/// The path options a robot check forwards to the export that builds its path.
pub const PROCESS_OPTIONS: [&str; 9] = [
    "smooth",
    "simplify_m",
    "resample_hz",
    "max_gap_s",
    "from_s",
    "to_s",
    "outliers",
    "target",
    "orientation",
];

/// The robot check's own options (beside the path's `PROCESS_OPTIONS`).
pub const CHECK_OPTIONS: &[&str] = &[
    "robot",
    "base",
    "tcp",
    "wrist_margin_deg",
    "elbow_margin_deg",
    "shoulder_margin_mm",
    "orientation_window_s",
    "links",
];

impl RobotCheckOptions {
    /// Parses `name=value` pairs; unknown names are refused with the list of known ones.
    pub fn parse<'a>(
        pairs: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<Self, ExportError> {
        let mut robot = None;
        let mut frame_from_base = None;
        let mut flange_from_tcp = None;
        let mut check = CheckOptions::default();
        let mut orientation_window_s = DEFAULT_ORIENTATION_WINDOW_S;
        let mut links = false;
        let mut forwarded = vec![("format", "rapid")];
        for (name, value) in pairs {
            match name {
                "robot" => robot = Some(value.to_owned()),
                "base" => {
                    frame_from_base = Some(parse_pose(name, value).map_err(ExportError::BadOption)?)
                }
                "tcp" => {
                    flange_from_tcp = Some(parse_pose(name, value).map_err(ExportError::BadOption)?)
                }
                "wrist_margin_deg" => {
                    check.wrist_margin_rad = bounded(name, value, 0.0, 90.0)?.to_radians()
                }
                "elbow_margin_deg" => {
                    check.elbow_margin_rad = bounded(name, value, 0.0, 90.0)?.to_radians()
                }
                "shoulder_margin_mm" => {
                    check.shoulder_margin_m = bounded(name, value, 0.0, 1000.0)? * 1e-3
                }
                "orientation_window_s" => orientation_window_s = bounded(name, value, 0.0, 5.0)?,
                "links" => match value.trim() {
                    "true" | "1" => links = true,
                    "false" | "0" => links = false,
                    _ => {
                        return Err(ExportError::BadOption(format!(
                            "option `links`: {value:?} is not true or false"
                        )));
                    }
                },
                n if PROCESS_OPTIONS.contains(&n) => forwarded.push((n, value)),
                other => {
                    return Err(ExportError::BadOption(format!(
                        "unknown option `{other}`; options are {}, {}",
                        CHECK_OPTIONS.join(", "),
                        PROCESS_OPTIONS.join(", ")
                    )));
                }
            }
        }
        let export = ExportOptions::parse(forwarded)?;
        Ok(Self {
            robot,
            frame_from_base,
            flange_from_tcp,
            check,
            orientation_window_s,
            export,
            links,
        })
    }
}

/// The demonstrated strokes of a session as TCP poses in its frame: the very targets a robot
/// program writes ([`crate::export::program_strokes`]: one target, a tool when there is one,
/// processed, split by spray events or pauses, each stroke simplified), so a path that passes
/// this check passes the export's.
pub fn session_strokes(
    started_at_ns: i64,
    data: SessionData,
    options: &ExportOptions,
    orientation_window_s: f64,
) -> Result<Vec<Vec<TimedPose>>, ExportError> {
    let picked = crate::export::one_target(data.samples, options.target.as_deref())?;
    if picked.is_empty() {
        return Err(ExportError::NoData(
            "the session has no samples to check".into(),
        ));
    }
    // The orientations at the full sample rate, averaged over the window at each target.
    let raw: Vec<(f64, UnitQuaternion<f64>)> = picked
        .iter()
        .filter_map(|s| {
            let [w, x, y, z] = s.orientation?;
            Some((
                (s.t_ns - started_at_ns) as f64 * 1e-9,
                UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            ))
        })
        .collect();
    let fixed =
        (!options.rapid.use_measured_orientation).then_some(options.rapid.fixed_orientation);
    let pose = |t: &RapidTarget| -> Result<TimedPose, ExportError> {
        let [w, x, y, z] = match (fixed, t.orientation) {
            (Some(q), _) | (None, Some(q)) => q,
            (None, None) => {
                return Err(ExportError::NoData(format!(
                    "target {:?} has no orientation: check a tool (rigid body), or give \
                     orientation=w,x,y,z",
                    picked[0].target
                )));
            }
        };
        let measured = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let rotation = if fixed.is_none() && orientation_window_s > 0.0 {
            mean_orientation(&raw, t.t_s, orientation_window_s).unwrap_or(measured)
        } else {
            measured
        };
        Ok(TimedPose {
            t_s: t.t_s,
            frame_from_tcp: Isometry3::from_parts(
                Translation3::new(t.position_m[0], t.position_m[1], t.position_m[2]),
                rotation,
            ),
        })
    };
    let mut strokes = Vec::new();
    for targets in
        crate::export::program_strokes(&picked, started_at_ns, &data.events, &options.process)
    {
        let mut stroke: Vec<TimedPose> = Vec::with_capacity(targets.len());
        for t in &targets {
            let p = pose(t)?;
            // Samples of one time (from two filters) count once.
            if stroke.last().is_none_or(|l| p.t_s > l.t_s) {
                stroke.push(p);
            }
        }
        if !stroke.is_empty() {
            strokes.push(stroke);
        }
    }
    Ok(strokes)
}

fn robot_error(e: RobotError) -> ExportError {
    ExportError::BadOption(e.to_string())
}

/// Loads a session and checks it; `None` when there is no such session.
pub async fn check_session(
    storage: &Storage,
    robots_dir: &Path,
    defaults: Option<&CellDefaults>,
    id: i64,
    options: &RobotCheckOptions,
) -> Result<Option<CheckReport>, ExportError> {
    let name = options
        .robot
        .clone()
        .or_else(|| defaults.map(|d| d.robot.clone()));
    let catalog = served_catalog(robots_dir)?;
    let Some(name) = name else {
        return Err(ExportError::BadOption(format!(
            "option `robot` is required: one of {}",
            catalog.names().join(", ")
        )));
    };
    let model = catalog.model(&name).map_err(robot_error)?;
    let Some(session) = storage.session(id).await? else {
        return Ok(None);
    };
    let data = crate::export::session_data(storage, &session, crate::export::Needs::PATH).await?;
    let strokes = session_strokes(
        session.started_at_ns,
        data,
        &options.export,
        options.orientation_window_s,
    )?;
    let cell = Cell {
        model,
        frame_from_base: options
            .frame_from_base
            .or(defaults.map(|d| d.frame_from_base))
            .unwrap_or_else(Isometry3::identity),
        flange_from_tcp: options
            .flange_from_tcp
            .or(defaults.map(|d| d.flange_from_tcp))
            .unwrap_or_else(Isometry3::identity),
    };
    // Many targets times up to eight configurations: off the async workers.
    let check = options.check.clone();
    let links = options.links;
    let report = tokio::task::spawn_blocking(move || {
        let mut report = check_path(&cell, &strokes, &check)?;
        if links {
            add_links(&cell, &mut report);
        }
        Ok::<_, RobotError>(report)
    })
    .await
    .map_err(|e| ExportError::Internal(format!("the robot check failed: {e}")))?
    .map_err(robot_error)?;
    Ok(Some(report))
}

/// The default cell as `GET /api/robots` gives it.
#[derive(Clone, Debug, serde::Serialize, utoipa::ToSchema)]
pub struct DefaultCellView {
    pub robot: String,
    /// The robot base in the session's frame (the booth frame for the demo): x, y, z (m), qw,
    /// qx, qy, qz.
    pub base: [f64; 7],
    /// The gun's TCP in the flange frame, the same way.
    pub tcp: [f64; 7],
    /// The arm at zero joints in that frame, m: the base, joints 1 to 6, the flange, the TCP
    /// (the URDF's forward kinematics; what the live 3D view draws).
    pub home_links_m: Vec<[f64; 3]>,
}

/// `GET /api/robots`.
#[derive(Clone, Debug, serde::Serialize, utoipa::ToSchema)]
pub struct RobotsView {
    /// The model names a check or export takes as `robot=`, sorted.
    pub robots: Vec<String>,
    /// The cell a check without `robot=` uses (null when the aggregator has none).
    pub default_cell: Option<DefaultCellView>,
}

/// The robot models for a request: a robots directory that cannot be read is the server's
/// configuration, not the client's request, so it is a 503 that says how to fix it (not a
/// masked 500).
fn served_catalog(robots_dir: &Path) -> Result<Catalog, ExportError> {
    load_catalog(robots_dir).map_err(|e| {
        ExportError::RobotsUnavailable(format!(
            "cannot read the robot models in {} ({e}); start the aggregator with \
             --robots-dir pointing at them",
            robots_dir.display()
        ))
    })
}

/// The catalog's names and the default cell at zero joints.
pub fn robots_view(
    robots_dir: &Path,
    defaults: Option<&CellDefaults>,
) -> Result<RobotsView, ExportError> {
    let catalog = served_catalog(robots_dir)?;
    let default_cell = match defaults {
        None => None,
        Some(d) => {
            let cell = Cell {
                model: catalog
                    .model(&d.robot)
                    .map_err(|e| ExportError::Internal(format!("the default robot cell: {e}")))?,
                frame_from_base: d.frame_from_base,
                flange_from_tcp: d.flange_from_tcp,
            };
            Some(DefaultCellView {
                robot: d.robot.clone(),
                base: pose7(&d.frame_from_base),
                tcp: pose7(&d.flange_from_tcp),
                home_links_m: cell.link_points_m(&[0.0; boothcap_robot::DOF]),
            })
        }
    };
    Ok(RobotsView {
        robots: catalog.names(),
        default_cell,
    })
}

/// What the dashboard's robot chooser offers and the live view draws (`GET /api/robots`).
pub async fn robots(
    robots_dir: PathBuf,
    defaults: Option<CellDefaults>,
) -> Result<RobotsView, ExportError> {
    // Reads the model files and parses one URDF: off the async workers.
    tokio::task::spawn_blocking(move || robots_view(&robots_dir, defaults.as_ref()))
        .await
        .map_err(|e| ExportError::Internal(format!("listing the robots failed: {e}")))?
}

/// The default robots directory as a path.
pub fn default_robots_dir() -> PathBuf {
    PathBuf::from(DEFAULT_ROBOTS_DIR)
}
