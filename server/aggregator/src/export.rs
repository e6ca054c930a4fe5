//! Session exports and comparisons: the library functions behind
//! `GET /api/sessions/{id}/export?format=F` and `GET /api/sessions/{id}/compare?reference=ID`
//! (routed in `crate::http::exports`) that `boothcap export` calls without a server.
//!
//! Processing options shared by every format: `smooth=none|ma:N|sg:N:P`, `simplify_m=`,
//! `resample_hz=`, `max_gap_s=`, `from_s=`, `to_s=` (seconds from the session start),
//! `outliers=none|jump:V[:M]|hampel:H:K`, `target=` (one marker or rigid body). The robot
//! programs (`rapid`, `krl`, `fanuc`, `urscript`) add `tool=`, `wobj=`, `signal=` (names),
//! `tool_number=`, `base_number=`, `signal_number=`, `tcp=x,y,z[,qw,qx,qy,qz]` (the gun's TCP in
//! the flange, m), `tool_mass_kg=`, `module=`, `lead_ms=`, `speed_override=`, `approach_m=`,
//! `home=j1,...,j6` (degrees), `max_targets=`, `force=true|false`, `orientation=w,x,y,z`;
//! RAPID also `inline=true|false`. The cloud
//! formats (`ply`, `pcd`: the session's cloud keyframes in its robot frame when it was recorded
//! with one, in the booth frame otherwise) take `colour=rgb|camera` and the trim options `from_s=`,
//! `to_s=`. The interchange formats: `mcap` (ROS 2 messages: poses, TF, events and, unless
//! `clouds=false`, the cloud keyframes within `from_s`/`to_s`; `boothcap_formats::mcap`) and
//! `c3d` (markers in mm on a uniform frame grid at `resample_hz` or the path's own rate, the
//! trigger, the events; `boothcap_formats::c3d`).

use std::collections::BTreeMap;

use boothcap_formats::cloud::{ColouredPoint, camera_colour};
use boothcap_formats::program::{Frame, ProgramOptions, ProgramTarget, program_name};
use boothcap_formats::rapid::{RapidOptions, RapidTarget};
use boothcap_formats::stamp::{Axes, Stamp, TimeBase, Units};
use boothcap_formats::{Format, PathSample, SessionEvent};
use boothcap_geometry::compare::{Align, Assoc, CompareOptions, Stats, TimedPosition, compare};
use boothcap_geometry::math::{Isometry3, Point3, UnitQuaternion, from_row_major};
use boothcap_geometry::path::{self, Outliers, PathPoint, ProcessOptions, Smooth};
use nalgebra::Quaternion;
use serde::Serialize;

use crate::storage::{KEYFRAME_POINT_BYTES, Keyframe, Session, Storage, StorageError};

/// How the points of a cloud export are coloured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum CloudColour {
    /// The colour each camera measured.
    #[default]
    Rgb,
    /// One colour per camera (`boothcap_formats::cloud::camera_colour`, cameras by name), to see
    /// how well the calibrated views overlap.
    Camera,
}

/// Everything an export can be asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportOptions {
    pub format: Format,
    pub process: ProcessOptions,
    /// Only this target; the single-path formats (kinectlog, tum, rapid) take the first otherwise.
    pub target: Option<String>,
    pub rapid: RapidOptions,
    /// Cloud formats only.
    pub colour: CloudColour,
    /// MCAP only: whether the cloud keyframes go in (`clouds=`, true by default).
    pub mcap_clouds: bool,
    /// TRC only: z up (boothcap's, the default) or y up (`axes=y-up`, as OpenSim expects).
    pub axes: Axes,
    /// TRC only: the length unit (`units=m|mm`; millimetres by default).
    pub units: Option<Units>,
    /// `module=` was given; otherwise robot programs are named after the session.
    pub module_given: bool,
    /// `wobj=` was given; otherwise RAPID uses `wobj0` in the robot frame and `wBooth` in the
    /// booth frame.
    pub wobj_given: bool,
    /// Robot programs: the robot model to check the path on (`robot=`; the aggregator's default
    /// cell's when missing), and its base in the session's frame (`base=x,y,z,qw,qx,qy,qz`).
    pub robot: Option<String>,
    pub robot_base: Option<Isometry3<f64>>,
    /// Most rows resampling may make (targets × span × `resample_hz`); more is refused before
    /// any is made. Not a request's option: the aggregator's `--max-resampled-rows`
    /// ([`DEFAULT_MAX_RESAMPLED_ROWS`] from [`ExportOptions::parse`]).
    pub max_resampled_rows: u64,
}

/// The formats that are robot programs.
pub fn is_program(format: Format) -> bool {
    matches!(
        format,
        Format::Rapid | Format::Krl | Format::Fanuc | Format::Urscript
    )
}

fn numbers_list(name: &str, value: &str) -> Result<Vec<f64>, ExportError> {
    let v: Vec<f64> = value
        .split(',')
        .map(|c| c.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            ExportError::BadOption(format!(
                "option `{name}`: {value:?} is not a comma-separated list of numbers"
            ))
        })?;
    if v.iter().any(|x| !x.is_finite()) {
        return Err(ExportError::BadOption(format!(
            "option `{name}`: {value:?} has a number that is not finite"
        )));
    }
    Ok(v)
}

fn flag(name: &str, value: &str) -> Result<bool, ExportError> {
    match value {
        "true" | "1" => Ok(true),
        "false" | "0" => Ok(false),
        _ => Err(ExportError::BadOption(format!(
            "option `{name}`: {value:?} is not true or false"
        ))),
    }
}

fn index(name: &str, value: &str) -> Result<u32, ExportError> {
    value.trim().parse::<u32>().map_err(|_| {
        ExportError::BadOption(format!(
            "option `{name}`: {value:?} is not a whole number >= 0"
        ))
    })
}

/// Why an export, a comparison or a robot check could not be made; `crate::error` maps each
/// to its status.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// An option does not check (400).
    #[error("{0}")]
    BadOption(String),
    /// The session has nothing to export or compare (422).
    #[error("{0}")]
    NoData(String),
    #[error("writing the export: {0}")]
    Write(String),
    /// A session named by an option does not exist (404).
    #[error("no session {0}")]
    NoSession(i64),
    /// The robot models cannot be read: the server's configuration, not the request (503).
    #[error("{0}")]
    RobotsUnavailable(String),
    /// A tool the export needs is not on the server (the slicer, 503).
    #[error("{0}")]
    Unavailable(String),
    /// A task failed, or the server's own configuration does not load (500).
    #[error("{0}")]
    Internal(String),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// An option's number, at least `min`.
pub(crate) fn number(name: &str, value: &str, min: f64) -> Result<f64, ExportError> {
    match value.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= min => Ok(v),
        _ => Err(ExportError::BadOption(format!(
            "option `{name}`: {value:?} is not a number >= {min}"
        ))),
    }
}

fn positive(name: &str, value: &str) -> Result<f64, ExportError> {
    let v = number(name, value, 0.0)?;
    if v <= 0.0 {
        return Err(ExportError::BadOption(format!(
            "option `{name}`: must be greater than 0"
        )));
    }
    Ok(v)
}

/// The options `ExportOptions::parse` takes (the export's query parameters, the CLI's flags).
pub const EXPORT_OPTIONS: &[&str] = &[
    "format",
    "smooth",
    "simplify_m",
    "resample_hz",
    "max_gap_s",
    "from_s",
    "to_s",
    "outliers",
    "target",
    "tool",
    "wobj",
    "signal",
    "module",
    "orientation",
    "inline",
    "colour",
    "clouds",
    "tool_number",
    "base_number",
    "signal_number",
    "tcp",
    "tool_mass_kg",
    "lead_ms",
    "speed_override",
    "approach_m",
    "home",
    "max_targets",
    "force",
    "robot",
    "base",
    "axes",
    "units",
];

/// The options of `GET /api/sessions/{id}/compare`.
pub const COMPARE_OPTIONS: &[&str] = &["reference", "align", "assoc", "max_dt_s", "target"];

impl ExportOptions {
    /// Parses `name=value` pairs (a query string or CLI flags). `format` is required.
    pub fn parse<'a>(
        pairs: impl IntoIterator<Item = (&'a str, &'a str)>,
    ) -> Result<Self, ExportError> {
        let mut format = None;
        let mut process = ProcessOptions::default();
        let mut target = None;
        let mut rapid = RapidOptions::default();
        let mut simplify_given = false;
        let mut colour = None;
        let mut mcap_clouds = None;
        let (mut axes, mut units) = (None, None);
        let mut robot = None;
        let mut robot_base = None;
        let mut module_given = false;
        let mut wobj_given = false;
        let mut program_given: Vec<&str> = Vec::new();
        for (name, value) in pairs {
            match name {
                "format" => {
                    format = Some(
                        value
                            .parse::<Format>()
                            .map_err(|e| ExportError::BadOption(format!("option `format`: {e}")))?,
                    )
                }
                "smooth" => {
                    process.smooth = value
                        .parse::<Smooth>()
                        .map_err(|e| ExportError::BadOption(format!("option `smooth`: {e}")))?
                }
                "outliers" => {
                    process.outliers = value
                        .parse::<Outliers>()
                        .map_err(|e| ExportError::BadOption(format!("option `outliers`: {e}")))?
                }
                "simplify_m" => {
                    process.simplify_m = Some(number(name, value, 0.0)?);
                    simplify_given = true;
                }
                "resample_hz" => {
                    let hz = positive(name, value)?;
                    if hz > 10_000.0 {
                        return Err(ExportError::BadOption(
                            "option `resample_hz`: at most 10000".into(),
                        ));
                    }
                    process.resample_hz = Some(hz);
                }
                "max_gap_s" => process.max_gap_s = Some(number(name, value, 0.0)?),
                "from_s" => process.from_s = Some(number(name, value, f64::MIN)?),
                "to_s" => process.to_s = Some(number(name, value, f64::MIN)?),
                "target" => target = Some(value.to_owned()),
                "colour" => {
                    colour = Some(match value {
                        "rgb" => CloudColour::Rgb,
                        "camera" => CloudColour::Camera,
                        _ => {
                            return Err(ExportError::BadOption(format!(
                                "option `colour`: {value:?} is not rgb or camera"
                            )));
                        }
                    })
                }
                "clouds" => mcap_clouds = Some(flag(name, value)?),
                "axes" => {
                    axes = Some(
                        value
                            .parse::<Axes>()
                            .map_err(|e| ExportError::BadOption(format!("option `axes`: {e}")))?,
                    )
                }
                "units" => {
                    units = Some(
                        value
                            .parse::<Units>()
                            .map_err(|e| ExportError::BadOption(format!("option `units`: {e}")))?,
                    )
                }
                "tool" => {
                    rapid.tool = value.to_owned();
                    rapid.program.tool.name = value.to_owned();
                }
                "wobj" => {
                    rapid.wobj = value.to_owned();
                    rapid.program.work_object.name = value.to_owned();
                    wobj_given = true;
                }
                "signal" => {
                    rapid.signal = value.to_owned();
                    rapid.program.signal.name = value.to_owned();
                }
                "module" => {
                    rapid.module_name = value.to_owned();
                    rapid.program.name = value.to_owned();
                    module_given = true;
                }
                "tool_number" => {
                    rapid.program.tool.number = index(name, value)?;
                    program_given.push(name);
                }
                "base_number" => {
                    rapid.program.work_object.number = index(name, value)?;
                    program_given.push(name);
                }
                "signal_number" => {
                    rapid.program.signal.number = index(name, value)?;
                    program_given.push(name);
                }
                "lead_ms" => {
                    rapid.program.lead_time_ms = number(name, value, 0.0)?;
                    program_given.push(name);
                }
                "speed_override" => {
                    rapid.program.speed_override = positive(name, value)?;
                    program_given.push(name);
                }
                "approach_m" => {
                    rapid.program.approach_m = positive(name, value)?;
                    program_given.push(name);
                }
                "max_targets" => {
                    rapid.program.max_targets_per_routine = index(name, value)? as usize;
                    program_given.push(name);
                }
                "tool_mass_kg" => {
                    rapid.program.tool.mass_kg = positive(name, value)?;
                    program_given.push(name);
                }
                "force" => {
                    rapid.program.force = flag(name, value)?;
                    program_given.push(name);
                }
                "home" => {
                    let deg = numbers_list(name, value)?;
                    if deg.len() != 6 {
                        return Err(ExportError::BadOption(format!(
                            "option `home`: {} joint angles, expected 6 (degrees)",
                            deg.len()
                        )));
                    }
                    rapid.program.home_joints_rad =
                        Some(deg.iter().map(|d| d.to_radians()).collect());
                    program_given.push(name);
                }
                "robot" => {
                    program_given.push("robot");
                    robot = Some(value.to_owned());
                }
                "base" => {
                    program_given.push("base");
                    robot_base = Some(
                        crate::robot_check::parse_pose(name, value)
                            .map_err(ExportError::BadOption)?,
                    );
                }
                "tcp" => {
                    let v = numbers_list(name, value)?;
                    let quat_wxyz = match v.len() {
                        3 => [1.0, 0.0, 0.0, 0.0],
                        7 => {
                            let n = v[3..].iter().map(|c| c * c).sum::<f64>().sqrt();
                            if n < 1e-9 {
                                return Err(ExportError::BadOption(
                                    "option `tcp`: the quaternion is zero".into(),
                                ));
                            }
                            [v[3] / n, v[4] / n, v[5] / n, v[6] / n]
                        }
                        _ => {
                            return Err(ExportError::BadOption(format!(
                                "option `tcp`: {value:?} is not x,y,z or x,y,z,qw,qx,qy,qz \
                                 (metres, the gun's TCP in the flange frame)"
                            )));
                        }
                    };
                    rapid.program.tool.flange_from_tcp = Frame {
                        position_m: [v[0], v[1], v[2]],
                        quat_wxyz,
                    };
                    rapid.tool_frame = Some((rapid.program.tool.flange_from_tcp, 0.0));
                    program_given.push(name);
                }
                "inline" => {
                    rapid.declare_targets = !flag(name, value)?;
                    program_given.push(name);
                }
                "orientation" => {
                    let q: Vec<f64> = value
                        .split(',')
                        .map(|c| c.trim().parse::<f64>())
                        .collect::<Result<_, _>>()
                        .map_err(|_| {
                            ExportError::BadOption(format!(
                                "option `orientation`: {value:?} is not w,x,y,z"
                            ))
                        })?;
                    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
                    if q.len() != 4 || !norm.is_finite() || norm < 1e-9 {
                        return Err(ExportError::BadOption(format!(
                            "option `orientation`: {value:?} is not a quaternion w,x,y,z"
                        )));
                    }
                    rapid.fixed_orientation = [q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm];
                    rapid.use_measured_orientation = false;
                }
                other => {
                    return Err(ExportError::BadOption(format!(
                        "unknown option `{other}`; options are {}",
                        EXPORT_OPTIONS.join(", ")
                    )));
                }
            }
        }
        if let (Some(from), Some(to)) = (process.from_s, process.to_s)
            && to < from
        {
            return Err(ExportError::BadOption(
                "option `to_s`: must not be before from_s".into(),
            ));
        }
        let format = format.ok_or_else(|| {
            ExportError::BadOption(format!(
                "option `format` is required: one of {}",
                Format::names()
            ))
        })?;
        let is_cloud = matches!(format, Format::Ply | Format::Pcd);
        if colour.is_some() && !is_cloud {
            return Err(ExportError::BadOption(
                "option `colour` applies to ply and pcd only".into(),
            ));
        }
        if mcap_clouds.is_some() && format != Format::Mcap {
            return Err(ExportError::BadOption(
                "option `clouds` applies to mcap only".into(),
            ));
        }
        for (name, given) in [("axes", axes.is_some()), ("units", units.is_some())] {
            if given && format != Format::Trc {
                return Err(ExportError::BadOption(format!(
                    "option `{name}` applies to trc only"
                )));
            }
        }
        if !is_program(format) {
            if let Some(name) = program_given.first() {
                return Err(ExportError::BadOption(format!(
                    "option `{name}` applies to the robot programs (rapid, krl, fanuc, urscript) \
                     only"
                )));
            }
        } else if !simplify_given {
            // A robot needs the few targets that describe the path, not 30 per second.
            process.simplify_m = Some(0.002);
        }
        if format != Format::Rapid && program_given.contains(&"inline") {
            return Err(ExportError::BadOption(
                "option `inline` applies to rapid only".into(),
            ));
        }
        if let Some((frame, _)) = rapid.tool_frame {
            rapid.tool_frame = Some((frame, rapid.program.tool.mass_kg));
        }
        rapid.zone_m = process.simplify_m.unwrap_or(0.0);
        Ok(Self {
            format,
            process,
            target,
            rapid,
            colour: colour.unwrap_or_default(),
            mcap_clouds: mcap_clouds.unwrap_or(true),
            axes: axes.unwrap_or_default(),
            units,
            module_given,
            wobj_given,
            robot,
            robot_base,
            max_resampled_rows: DEFAULT_MAX_RESAMPLED_ROWS,
        })
    }
}

fn to_point(s: &PathSample) -> PathPoint {
    PathPoint {
        t_ns: s.t_ns,
        position_m: Point3::from(s.position_m),
        orientation: s
            .orientation
            .map(|[w, x, y, z]| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))),
        bridged: s.predicted,
        gap_before: false,
    }
}

/// Runs the processing options over each target's samples; samples keep their views and
/// residuals where their time survived, and speeds are recomputed from the processed path.
pub fn process_samples<'a>(
    samples: &'a [PathSample],
    t0_ns: i64,
    options: &ProcessOptions,
) -> std::borrow::Cow<'a, [PathSample]> {
    if *options == ProcessOptions::default() {
        // Nothing to do: no copy of a one-hour path either.
        return std::borrow::Cow::Borrowed(samples);
    }
    let mut by_target: BTreeMap<&str, Vec<&PathSample>> = BTreeMap::new();
    for s in samples {
        by_target.entry(&s.target).or_default().push(s);
    }
    let mut out = Vec::new();
    for (target, group) in by_target {
        let points: Vec<PathPoint> = group.iter().map(|s| to_point(s)).collect();
        let processed = path::process(&points, t0_ns, options);
        let speeds = path::speeds(&processed);
        // Exactly this target's rows more: grown by doubling, a resampled path's copies would
        // briefly hold one and a half times its rows.
        out.reserve_exact(processed.len());
        let original: BTreeMap<i64, &PathSample> = group.iter().map(|s| (s.t_ns, *s)).collect();
        for (p, speed) in processed.iter().zip(speeds) {
            let before = original.get(&p.t_ns);
            out.push(PathSample {
                t_ns: p.t_ns,
                target: target.to_owned(),
                position_m: p.position_m.into(),
                orientation: p.orientation.map(|q| [q.w, q.i, q.j, q.k]),
                speed_mps: speed,
                views: before.map(|s| s.views.clone()).unwrap_or_default(),
                residual_m: before.map_or(0.0, |s| s.residual_m),
                predicted: before.map_or(p.bridged, |s| s.predicted),
            });
        }
    }
    // (time, target) is unique here, so the in-place unstable sort gives the stable order
    // without the stable sort's buffer of half the rows.
    out.sort_unstable_by(|a, b| a.t_ns.cmp(&b.t_ns).then_with(|| a.target.cmp(&b.target)));
    std::borrow::Cow::Owned(out)
}

pub(crate) fn one_target(
    samples: Vec<PathSample>,
    target: Option<&str>,
) -> Result<Vec<PathSample>, ExportError> {
    // Without a choice: a tool (the samples with an orientation) when there is one, so a
    // robot program follows the gun's measured pose; the first target otherwise.
    let Some(name) = target
        .map(str::to_owned)
        .or_else(|| {
            samples
                .iter()
                .find(|s| s.orientation.is_some())
                .map(|s| s.target.clone())
        })
        .or_else(|| samples.first().map(|s| s.target.clone()))
    else {
        return Ok(samples);
    };
    let picked: Vec<PathSample> = samples.into_iter().filter(|s| s.target == name).collect();
    if picked.is_empty() {
        return Err(ExportError::NoData(format!(
            "no samples of target {name:?}"
        )));
    }
    Ok(picked)
}

/// The targets of a robot program, stroke by stroke, from one target's samples: strokes are
/// found on the processed but unsimplified path, then each is simplified on its own. The
/// program writers and the robot check both take these, so the check judges exactly the
/// targets a program moves through.
pub(crate) fn program_strokes(
    picked: &[PathSample],
    t0_ns: i64,
    events: &[SessionEvent],
    process: &ProcessOptions,
) -> Vec<Vec<RapidTarget>> {
    let mut dense_options = process.clone();
    dense_options.simplify_m = None;
    let dense = process_samples(picked, t0_ns, &dense_options);
    strokes(&dense, events)
        .into_iter()
        .map(|range| {
            let stroke: Vec<PathPoint> = dense[range].iter().map(to_point).collect();
            let simple = match process.simplify_m {
                Some(tol) => path::simplify_rdp(&stroke, tol),
                None => stroke,
            };
            simple
                .iter()
                .map(|p| RapidTarget {
                    t_s: (p.t_ns - t0_ns) as f64 * 1e-9,
                    position_m: p.position_m.into(),
                    orientation: p.orientation.map(|q| [q.w, q.i, q.j, q.k]),
                })
                .collect()
        })
        .collect()
}

/// Strokes for the robot program: spray events when the session has them, pauses otherwise.
pub(crate) fn strokes(path: &[PathSample], events: &[SessionEvent]) -> Vec<std::ops::Range<usize>> {
    let points: Vec<PathPoint> = path.iter().map(to_point).collect();
    let triggers: Vec<(i64, bool)> = events
        .iter()
        .filter_map(|e| match e.kind.as_str() {
            "spray_on" => Some((e.t_ns, true)),
            "spray_off" => Some((e.t_ns, false)),
            _ => None,
        })
        .collect();
    let found = if triggers.is_empty() {
        path::segment_by_pauses(&points, 0.02, 0.5)
    } else {
        path::segment_by_events(&points, &triggers)
    };
    if found.is_empty() && triggers.is_empty() && !path.is_empty() {
        std::iter::once(0..path.len()).collect()
    } else {
        found
    }
}

/// What a session's export is made from.
#[derive(Clone, Debug, Default)]
pub struct SessionData {
    /// The stored fused samples, in time order.
    pub samples: Vec<PathSample>,
    /// Its events, in time order.
    pub events: Vec<SessionEvent>,
    /// Its cloud keyframes (loaded only for the cloud formats).
    pub keyframes: Vec<Keyframe>,
    /// Whether `samples` are in the robot frame (the session was recorded with one calibrated).
    pub robot_frame: bool,
    /// The session's robot frame, which the cloud formats put `keyframes` in (the booth frame
    /// without one).
    pub robot_from_booth: Option<Isometry3<f64>>,
    /// The calibrated cameras' poses the session was recorded with (loaded only for MCAP's
    /// `/tf_static`), by node name.
    pub booth_from_cameras: Vec<(String, Isometry3<f64>)>,
}

/// Which of a session's data an export reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Needs {
    /// The fused path and whether it is in the robot frame.
    pub path: bool,
    /// The cloud keyframes and the robot frame they go into.
    pub keyframes: bool,
    /// The cameras' poses.
    pub cameras: bool,
}

impl Needs {
    /// The path and the events only.
    pub const PATH: Self = Self {
        path: true,
        keyframes: false,
        cameras: false,
    };

    /// What an export with `options` reads.
    pub fn of(options: &ExportOptions) -> Self {
        match options.format {
            Format::Ply | Format::Pcd => Self {
                path: false,
                keyframes: true,
                cameras: false,
            },
            Format::Mcap => Self {
                path: true,
                keyframes: options.mcap_clouds,
                cameras: true,
            },
            _ => Self::PATH,
        }
    }
}

/// The camera poses of a session's calibration (`booth_from_camera` per node), by name.
pub async fn session_cameras(
    storage: &Storage,
    id: i64,
) -> Result<Vec<(String, Isometry3<f64>)>, crate::StorageError> {
    let Some(json) = storage.session_calibration(id).await? else {
        return Ok(Vec::new());
    };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&json) else {
        return Ok(Vec::new());
    };
    let Some(cameras) = v.get("cameras").and_then(|c| c.as_object()) else {
        return Ok(Vec::new());
    };
    Ok(cameras
        .iter()
        .filter_map(|(name, m)| {
            let m = serde_json::from_value::<[[f64; 4]; 4]>(m.clone()).ok()?;
            Some((name.clone(), from_row_major(&m)?))
        })
        .collect())
}

/// The session's robot frame: the `robot_from_booth` its calibration had when it started.
pub async fn session_robot_frame(
    storage: &Storage,
    id: i64,
) -> Result<Option<boothcap_geometry::math::Isometry3<f64>>, crate::StorageError> {
    Ok(storage
        .session_calibration(id)
        .await?
        .and_then(|json| serde_json::from_str::<serde_json::Value>(&json).ok())
        .and_then(|v| {
            serde_json::from_value::<[[f64; 4]; 4]>(v.get("robot_from_booth")?.clone()).ok()
        })
        .and_then(|m| from_row_major(&m)))
}

/// A session's fused path in the robot frame when it was recorded with one calibrated, in the
/// booth frame otherwise; the flag says which.
pub async fn session_path(
    storage: &Storage,
    id: i64,
) -> Result<(Vec<PathSample>, bool), crate::StorageError> {
    let mut samples = storage.path(id).await?;
    let Some(robot_from_booth) = session_robot_frame(storage, id).await? else {
        return Ok((samples, false));
    };
    for s in &mut samples {
        let p = robot_from_booth * Point3::from(s.position_m);
        s.position_m = [p.x, p.y, p.z];
        if let Some([w, x, y, z]) = s.orientation {
            let q = robot_from_booth.rotation
                * UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
            s.orientation = Some([q.w, q.i, q.j, q.k]);
        }
    }
    Ok((samples, true))
}

/// The points of a session's cloud keyframes, coloured as asked, within the trim options, in
/// the robot frame when `robot_from_booth` is given (the session was recorded with one
/// calibrated) and in the booth frame otherwise; also the header comments that say what they are.
pub fn cloud_points(
    session: &Session,
    keyframes: &[Keyframe],
    robot_from_booth: Option<&Isometry3<f64>>,
    options: &ExportOptions,
) -> Result<(Vec<ColouredPoint>, Vec<String>), ExportError> {
    let t0 = session.started_at_ns;
    let in_range = |t_ns: i64| {
        let t_s = (t_ns - t0) as f64 * 1e-9;
        options.process.from_s.is_none_or(|f| t_s >= f)
            && options.process.to_s.is_none_or(|t| t_s <= t)
    };
    let mut cameras: Vec<&str> = keyframes.iter().map(|k| k.node.as_str()).collect();
    cameras.sort_unstable();
    cameras.dedup();
    let mut points = Vec::new();
    let (mut used, mut unposed) = (0usize, 0usize);
    for k in keyframes.iter().filter(|k| in_range(k.t_ns)) {
        let Some(booth_from_camera) = k.booth_from_camera.as_ref().and_then(from_row_major) else {
            unposed += 1;
            continue;
        };
        let pose = match robot_from_booth {
            Some(robot_from_booth) => robot_from_booth * booth_from_camera,
            None => booth_from_camera,
        };
        used += 1;
        let camera = cameras.iter().position(|c| *c == k.node).unwrap_or(0);
        let colour = match options.colour {
            CloudColour::Rgb => None,
            CloudColour::Camera => Some(camera_colour(camera)),
        };
        decode_keyframe(k, &pose, colour, &mut points);
    }
    if used == 0 {
        return Err(ExportError::NoData(if unposed > 0 {
            format!(
                "session {}: its {unposed} cloud keyframes are from cameras without a pose",
                session.id
            )
        } else {
            format!(
                "session {} has no cloud keyframes in the asked time range (one per second per \
                 camera is stored while recording)",
                session.id
            )
        }));
    }
    let mut comments = vec![
        format!(
            "boothcap session {} {:?}, started {}",
            session.id, session.name, session.started_at
        ),
        format!(
            "{} frame, metres; {used} keyframes, {} points",
            if robot_from_booth.is_some() {
                "robot"
            } else {
                "booth"
            },
            points.len()
        ),
    ];
    if options.colour == CloudColour::Camera {
        for (i, c) in cameras.iter().enumerate() {
            let [r, g, b] = camera_colour(i);
            comments.push(format!("camera {c}: colour {r} {g} {b}"));
        }
    }
    if unposed > 0 {
        comments.push(format!(
            "{unposed} keyframes of cameras without a pose left out"
        ));
    }
    Ok((points, comments))
}

/// Appends a keyframe's points, put in a frame by `frame_from_camera`, to `out`: in their
/// measured colour, or all in `colour`.
fn decode_keyframe(
    k: &Keyframe,
    frame_from_camera: &Isometry3<f64>,
    colour: Option<[u8; 3]>,
    out: &mut Vec<ColouredPoint>,
) {
    let count = k.count.min(k.points.len() / KEYFRAME_POINT_BYTES);
    out.reserve(count);
    for p in k.points.chunks_exact(KEYFRAME_POINT_BYTES).take(count) {
        let q = |i: usize| f64::from(i16::from_le_bytes([p[i], p[i + 1]])) * k.quantum_m;
        let p_out = frame_from_camera * Point3::new(q(0), q(2), q(4));
        out.push(ColouredPoint {
            position_m: [p_out.x as f32, p_out.y as f32, p_out.z as f32],
            rgb: colour.unwrap_or([p[6], p[7], p[8]]),
        });
    }
}

/// The session's cloud keyframes one by one, each in the session's frame (robot when
/// `robot_from_booth` is given), within the trim options; keyframes of cameras without a pose
/// are left out.
fn keyframe_clouds(
    t0_ns: i64,
    keyframes: &[Keyframe],
    robot_from_booth: Option<&Isometry3<f64>>,
    process: &ProcessOptions,
) -> Vec<boothcap_formats::mcap::CloudFrame> {
    keyframes
        .iter()
        .filter(|k| {
            let t_s = (k.t_ns - t0_ns) as f64 * 1e-9;
            process.from_s.is_none_or(|f| t_s >= f) && process.to_s.is_none_or(|t| t_s <= t)
        })
        .filter_map(|k| {
            let booth_from_camera = k.booth_from_camera.as_ref().and_then(from_row_major)?;
            let pose = match robot_from_booth {
                Some(r) => r * booth_from_camera,
                None => booth_from_camera,
            };
            let mut points = Vec::new();
            decode_keyframe(k, &pose, None, &mut points);
            Some(boothcap_formats::mcap::CloudFrame {
                t_ns: k.t_ns,
                points,
            })
        })
        .collect()
}

/// The MCAP export of processed samples (see `boothcap_formats::mcap`).
fn mcap_export(
    session: &Session,
    samples: &[PathSample],
    events: &[SessionEvent],
    data: &McapParts,
    process: &ProcessOptions,
) -> Result<Vec<u8>, ExportError> {
    let frame_id = if data.robot_frame { "robot" } else { "booth" };
    // The cameras in the session's frame: through the robot frame when it has one.
    let static_frames: Vec<boothcap_formats::mcap::StaticFrame> = data
        .booth_from_cameras
        .iter()
        .map(|(name, booth_from_camera)| {
            let pose = match (&data.robot_from_booth, data.robot_frame) {
                (Some(r), true) => r * booth_from_camera,
                _ => *booth_from_camera,
            };
            let q = pose.rotation;
            boothcap_formats::mcap::StaticFrame {
                child_frame_id: boothcap_formats::mcap::camera_frame_id(name),
                position_m: pose.translation.vector.into(),
                quat_wxyz: [q.w, q.i, q.j, q.k],
            }
        })
        .collect();
    let clouds = keyframe_clouds(
        session.started_at_ns,
        &data.keyframes,
        data.robot_from_booth.as_ref().filter(|_| data.robot_frame),
        process,
    );
    let metadata = [
        ("session_id", session.id.to_string()),
        ("name", session.name.clone()),
        ("started_at", session.started_at.clone()),
        ("started_at_ns", session.started_at_ns.to_string()),
        ("frame", frame_id.to_owned()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    let mcap = boothcap_formats::mcap::McapSession {
        frame_id,
        start_ns: session.started_at_ns,
        samples,
        events,
        static_frames: &static_frames,
        clouds: &clouds,
        metadata,
    };
    let bytes = Vec::with_capacity(
        4096 + samples.len() * 160
            + clouds
                .iter()
                .map(|c| c.points.len() * 16 + 96)
                .sum::<usize>(),
    );
    boothcap_formats::mcap::write_mcap(std::io::Cursor::new(bytes), &mcap)
        .map(std::io::Cursor::into_inner)
        .map_err(|e| ExportError::Write(e.to_string()))
}

/// What the MCAP export takes from [`SessionData`] beside the path and the events.
struct McapParts {
    robot_frame: bool,
    robot_from_booth: Option<Isometry3<f64>>,
    booth_from_cameras: Vec<(String, Isometry3<f64>)>,
    keyframes: Vec<Keyframe>,
}

/// The frame rate of a frame-based export (TRC, C3D): `resample_hz` when given, else the
/// processed path's typical rate to a thousandth of a hertz (30 Hz for fewer than two samples).
fn frame_rate_hz(processed: &[PathSample], process: &ProcessOptions) -> f64 {
    let points: Vec<PathPoint> = processed.iter().map(to_point).collect();
    let period = path::typical_period_ns(&points);
    let rate = if period > 0 {
        1e9 / period as f64
    } else {
        30.0
    };
    process
        .resample_hz
        .unwrap_or((rate * 1000.0).round() / 1000.0)
}

/// The default of [`ExportOptions::max_resampled_rows`] (the aggregator's
/// `--max-resampled-rows`): a one-hour session of two targets at 100 Hz is 720,000 rows. Past it
/// a request is refused before anything is built (10 kHz over a 62 s session once built 642 MB).
pub const DEFAULT_MAX_RESAMPLED_ROWS: u64 = 1_000_000;

/// What resampling at a rate would make of a path.
#[derive(Clone, Copy, Debug, PartialEq)]
struct ResampledSize {
    rows: u64,
    targets: usize,
    /// The longest target's time span, seconds.
    longest_s: f64,
}

/// The rows resampling at `hz` would make: per target, its time span (trimmed by `from_s` and
/// `to_s`) times `hz`, plus one. Gap bridging (`max_gap_s`) adds none: it fills gaps at the
/// path's own rate before resampling, and resampling makes one row per grid time either way.
fn resampled_size(
    samples: &[PathSample],
    t0_ns: i64,
    process: &ProcessOptions,
    hz: f64,
) -> ResampledSize {
    let mut spans: BTreeMap<&str, (f64, f64)> = BTreeMap::new();
    for s in samples {
        let t_s = (s.t_ns - t0_ns) as f64 * 1e-9;
        if process.from_s.is_some_and(|f| t_s < f) || process.to_s.is_some_and(|t| t_s > t) {
            continue;
        }
        let e = spans.entry(s.target.as_str()).or_insert((t_s, t_s));
        e.0 = e.0.min(t_s);
        e.1 = e.1.max(t_s);
    }
    ResampledSize {
        rows: spans
            .values()
            .map(|(a, b)| ((b - a) * hz).max(0.0).min(u64::MAX as f64 / 2.0) as u64 + 1)
            .fold(0u64, u64::saturating_add),
        targets: spans.len(),
        longest_s: spans.values().map(|(a, b)| b - a).fold(0.0, f64::max),
    }
}

#[cfg(test)]
fn resampled_rows(samples: &[PathSample], t0_ns: i64, process: &ProcessOptions, hz: f64) -> u64 {
    resampled_size(samples, t0_ns, process, hz).rows
}

/// Refuses a resampling that would make more than `options.max_resampled_rows` rows of
/// `samples`, before any is made.
fn check_resampled_rows(
    samples: &[PathSample],
    t0_ns: i64,
    options: &ExportOptions,
) -> Result<(), ExportError> {
    let Some(hz) = options.process.resample_hz else {
        return Ok(());
    };
    let size = resampled_size(samples, t0_ns, &options.process, hz);
    let max = options.max_resampled_rows;
    if size.rows > max {
        return Err(ExportError::BadOption(format!(
            "option `resample_hz`: {hz} Hz over {} target{} of up to {:.1} s makes about {} rows, \
             more than the {max} an export may have (--max-resampled-rows); lower resample_hz or \
             trim with from_s and to_s",
            size.targets,
            if size.targets == 1 { "" } else { "s" },
            size.longest_s,
            size.rows,
        )));
    }
    Ok(())
}

/// Runs the processing options over samples the caller gives up (see [`process_samples`]):
/// without any, the samples themselves, and no copy of them.
fn processed(samples: Vec<PathSample>, t0_ns: i64, options: &ProcessOptions) -> Vec<PathSample> {
    match process_samples(&samples, t0_ns, options) {
        std::borrow::Cow::Owned(v) => v,
        std::borrow::Cow::Borrowed(_) => samples,
    }
}

/// A row-oriented text export, processed and ready to be written: writing it can fail only on
/// its writer, so it can be streamed after the answer's status has gone.
#[derive(Clone, Debug)]
pub struct RowExport {
    format: RowFormat,
    t0_ns: i64,
    samples: Vec<PathSample>,
    /// The CSV's stand-off and angle per sample, when the session has a mesh (`crate::meshes`).
    spray: Option<Vec<Option<(f64, f64)>>>,
}

#[derive(Clone, Debug)]
enum RowFormat {
    /// The CSV's header is DESIGN's, so its stamp goes only in the response headers (`None` for
    /// `path.csv`, which answers as it always has).
    Csv(boothcap_formats::csv::PathCsvColumns, Option<Stamp>),
    Json {
        session: Box<Session>,
        stamp: Stamp,
        events: Vec<SessionEvent>,
    },
    Trc {
        file_name: String,
        rate_hz: f64,
        stamp: Stamp,
    },
    Tum(Stamp),
    /// The seed's layout has no place for the stamp: the response headers carry it.
    Kinectlog(Stamp),
}

impl RowExport {
    /// The path CSV of `samples` as they are, `t_s` from `t0_ns`, DESIGN's thirteen columns
    /// (`GET /api/sessions/{id}/path.csv`).
    pub fn path_csv(t0_ns: i64, samples: Vec<PathSample>) -> Self {
        Self {
            format: RowFormat::Csv(boothcap_formats::csv::PathCsvColumns::Stable, None),
            t0_ns,
            samples,
            spray: None,
        }
    }

    /// What its numbers are in (`None` for `path.csv`): the `X-Boothcap-*` response headers
    /// (`Stamp::headers`) of an export.
    pub fn stamp(&self) -> Option<&Stamp> {
        match &self.format {
            RowFormat::Csv(_, stamp) => stamp.as_ref(),
            RowFormat::Json { stamp, .. }
            | RowFormat::Trc { stamp, .. }
            | RowFormat::Tum(stamp)
            | RowFormat::Kinectlog(stamp) => Some(stamp),
        }
    }

    /// The samples, to compute the spray columns from.
    pub fn samples(&self) -> &[PathSample] {
        &self.samples
    }

    /// The same export with the CSV's stand-off and angle columns (one cell pair per sample;
    /// the other formats leave them out).
    pub fn with_spray(self, spray: Vec<Option<(f64, f64)>>) -> Self {
        Self {
            spray: Some(spray),
            ..self
        }
    }

    /// Writes the export to `out`: the same bytes as [`render`] returns for it.
    pub fn write_to(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        let (t0, samples) = (self.t0_ns, &self.samples[..]);
        match &self.format {
            RowFormat::Csv(columns, _) => match &self.spray {
                Some(spray) => {
                    boothcap_formats::csv::write_path_csv_spray(out, t0, samples, *columns, spray)
                }
                None => boothcap_formats::csv::write_path_csv(out, t0, samples, *columns),
            },
            RowFormat::Json {
                session,
                stamp,
                events,
            } => boothcap_formats::json::write_session_json_with(
                &mut *out,
                &**session,
                stamp,
                &serde_json::Map::new(),
                samples,
                events,
            )
            .map_err(std::io::Error::other),
            RowFormat::Trc {
                file_name,
                rate_hz,
                stamp,
            } => boothcap_formats::trc::write_trc_with(
                out,
                &boothcap_formats::trc::TrcHeader {
                    file_name,
                    t0_ns: t0,
                    data_rate_hz: *rate_hz,
                    units: stamp.units,
                    axes: stamp.axes,
                    stamp: Some(stamp),
                },
                samples,
            ),
            RowFormat::Tum(stamp) => {
                boothcap_formats::tum::write_tum_with(out, samples, Some(stamp))
            }
            RowFormat::Kinectlog(_) => boothcap_formats::kinectlog::write_kinectlog(
                out,
                &boothcap_formats::kinectlog::LogHeader::boothcap(t0),
                samples,
            ),
        }
    }

    /// How many rows (samples) it writes.
    pub fn rows(&self) -> usize {
        self.samples.len()
    }

    /// Writes the export on a blocking thread into a pipe of [`STREAM_BUFFER_BYTES`] and
    /// returns the pipe's reading end: the writer waits while the reader does not take the
    /// bytes, so what is held is the samples and the pipe, not the text. A reader that goes
    /// away ends the writing; a write error is logged and ends the bytes early.
    pub fn stream(self) -> tokio::io::DuplexStream {
        let (reader, writer) = tokio::io::duplex(STREAM_BUFFER_BYTES);
        let handle = tokio::runtime::Handle::current();
        tokio::task::spawn_blocking(move || {
            use std::io::Write as _;
            let mut out = std::io::BufWriter::with_capacity(
                STREAM_CHUNK_BYTES,
                BlockingPipe { writer, handle },
            );
            if let Err(e) = self.write_to(&mut out).and_then(|()| out.flush())
                && e.kind() != std::io::ErrorKind::BrokenPipe
            {
                tracing::warn!("streaming an export: {e}");
            }
        });
        reader
    }
}

/// Bytes a streamed export hands to its pipe at a time.
pub const STREAM_CHUNK_BYTES: usize = 64 * 1024;
/// Bytes a streamed export's pipe holds before its writer waits for the reader.
pub const STREAM_BUFFER_BYTES: usize = 4 * STREAM_CHUNK_BYTES;

/// A synchronous writer onto the writing end of an async pipe, for a blocking thread.
struct BlockingPipe {
    writer: tokio::io::DuplexStream,
    handle: tokio::runtime::Handle,
}

impl std::io::Write for BlockingPipe {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        use tokio::io::AsyncWriteExt as _;
        self.handle.block_on(self.writer.write(buf))
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        use tokio::io::AsyncWriteExt as _;
        self.handle.block_on(self.writer.write_all(buf))
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// An export checked and built as far as it can be before its bytes are sent: every error the
/// request can cause has been raised by then.
#[derive(Clone, Debug)]
pub enum Prepared {
    /// Built whole: the cloud formats (`ply`, `pcd`), the binary interchange formats (`mcap`,
    /// `c3d`) and the robot programs (`rapid`, `urscript`; `krl` and `fanuc` as a `.zip`), which
    /// are planned over the whole path.
    Whole(Vec<u8>),
    /// The row formats (`csv`, `json`, `trc`, `tum`, `kinectlog`), written as they are sent.
    Rows(RowExport),
}

impl Prepared {
    /// The export's bytes, whole.
    pub fn into_bytes(self) -> Result<Vec<u8>, ExportError> {
        match self {
            Self::Whole(bytes) => Ok(bytes),
            Self::Rows(rows) => {
                let mut out = Vec::with_capacity(64 + rows.rows() * 96);
                rows.write_to(&mut out)
                    .map_err(|e| ExportError::Write(e.to_string()))?;
                Ok(out)
            }
        }
    }

    /// Writes the export to `out`, the row formats as they are made.
    pub fn write_to(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        match self {
            Self::Whole(bytes) => out.write_all(bytes),
            Self::Rows(rows) => rows.write_to(out),
        }
    }
}

/// Renders an export of `session` whole; robot programs are checked on `cell` first when one is
/// given (see [`crate::program_export`]). The same bytes as [`prepare`]'s, written out.
pub fn render(
    session: &Session,
    data: SessionData,
    options: &ExportOptions,
    cell: Option<&boothcap_robot::check::Cell>,
) -> Result<Vec<u8>, ExportError> {
    prepare(session.clone(), data, options, cell)?.into_bytes()
}

/// Checks and processes an export of `session`; robot programs are checked on `cell` first when
/// one is given (see [`crate::program_export`]) and built whole, the row formats are left to be
/// written (see [`Prepared`]).
pub fn prepare(
    session: Session,
    data: SessionData,
    options: &ExportOptions,
    cell: Option<&boothcap_robot::check::Cell>,
) -> Result<Prepared, ExportError> {
    let SessionData {
        samples,
        events,
        keyframes,
        robot_frame,
        robot_from_booth,
        booth_from_cameras,
    } = data;
    let t0 = session.started_at_ns;
    // What the row formats' numbers are in, written into each (TUM `#` lines, the TRC's first
    // line, JSON fields): the frame and calibration, z up, the unit and the time base.
    let (calibration_id, session_id) = (session.calibration_id, session.id);
    let stamp = move |units: Units, time_base: TimeBase| Stamp {
        frame: if robot_frame { "robot" } else { "booth" },
        calibration_id,
        axes: Axes::ZUp,
        units,
        time_base,
        session_id,
        session_start_ns: t0,
    };
    if let Some(t) = &options.target
        && !matches!(options.format, Format::Ply | Format::Pcd)
        && !samples.iter().any(|s| &s.target == t)
    {
        return Err(ExportError::BadOption(format!(
            "option `target`: session {} has no target {t:?}",
            session.id
        )));
    }
    let write_err = |e: std::io::Error| ExportError::Write(e.to_string());
    let rows = |format: RowFormat, samples: Vec<PathSample>| -> Result<Prepared, ExportError> {
        Ok(Prepared::Rows(RowExport {
            format,
            t0_ns: t0,
            samples,
            spray: None,
        }))
    };
    match options.format {
        Format::Ply | Format::Pcd => {
            let (points, comments) =
                cloud_points(&session, &keyframes, robot_from_booth.as_ref(), options)?;
            let mut out = Vec::with_capacity(512 + points.len() * 16);
            if options.format == Format::Ply {
                boothcap_formats::cloud::write_ply(&mut out, &points, &comments)
            } else {
                boothcap_formats::cloud::write_pcd(&mut out, &points, &comments)
            }
            .map_err(write_err)?;
            Ok(Prepared::Whole(out))
        }
        Format::Csv | Format::Json | Format::Trc => {
            let samples = match &options.target {
                Some(t) => one_target(samples, Some(t))?,
                None => samples,
            };
            check_resampled_rows(&samples, t0, options)?;
            let processed = processed(samples, t0, &options.process);
            match options.format {
                Format::Csv => rows(
                    RowFormat::Csv(
                        boothcap_formats::csv::PathCsvColumns::WithUnixTime,
                        Some(stamp(Units::M, TimeBase::Session)),
                    ),
                    processed,
                ),
                Format::Json => rows(
                    RowFormat::Json {
                        stamp: stamp(Units::M, TimeBase::Session),
                        session: Box::new(session),
                        events,
                    },
                    processed,
                ),
                _ => {
                    let rate_hz = frame_rate_hz(&processed, &options.process);
                    rows(
                        RowFormat::Trc {
                            file_name: format!("session-{}.trc", session.id),
                            rate_hz,
                            stamp: Stamp {
                                axes: options.axes,
                                ..stamp(options.units.unwrap_or(Units::Mm), TimeBase::Session)
                            },
                        },
                        processed,
                    )
                }
            }
        }
        Format::Mcap | Format::C3d => {
            let samples = match &options.target {
                Some(t) => one_target(samples, Some(t))?,
                None => samples,
            };
            check_resampled_rows(&samples, t0, options)?;
            let processed = processed(samples, t0, &options.process);
            if options.format == Format::Mcap {
                let parts = McapParts {
                    robot_frame,
                    robot_from_booth,
                    booth_from_cameras,
                    keyframes,
                };
                return Ok(Prepared::Whole(mcap_export(
                    &session,
                    &processed,
                    &events,
                    &parts,
                    &options.process,
                )?));
            }
            if processed.is_empty() {
                return Err(ExportError::NoData(format!(
                    "session {} has no samples to write as C3D frames (in the asked time range)",
                    session.id
                )));
            }
            let c3d = boothcap_formats::c3d::C3dExport {
                samples: &processed,
                rate_hz: frame_rate_hz(&processed, &options.process),
                events: &events,
                frame_id: if robot_frame { "robot" } else { "booth" },
                session_start_ns: t0,
            };
            // With samples, what the writer refuses is the frame count: an option's doing.
            boothcap_formats::c3d::write_c3d(&c3d)
                .map(Prepared::Whole)
                .map_err(|e| ExportError::BadOption(e.to_string()))
        }
        Format::Kinectlog | Format::Tum => {
            let picked = one_target(samples, options.target.as_deref())?;
            check_resampled_rows(&picked, t0, options)?;
            let processed = processed(picked, t0, &options.process);
            if options.format == Format::Tum {
                rows(RowFormat::Tum(stamp(Units::M, TimeBase::Unix)), processed)
            } else {
                rows(
                    RowFormat::Kinectlog(stamp(Units::M, TimeBase::TimeOfDay)),
                    processed,
                )
            }
        }
        Format::Rapid | Format::Krl | Format::Fanuc | Format::Urscript => {
            let events = &events[..];
            let session = &session;
            let picked = one_target(samples, options.target.as_deref())?;
            check_resampled_rows(&picked, t0, options)?;
            let program = program_strokes(&picked, t0, events, &options.process);
            let mut rapid = options.rapid.clone();
            rapid.comments = vec![
                format!(
                    "boothcap session {} {:?}, started {}",
                    session.id, session.name, session.started_at
                ),
                format!(
                    "target {:?}; simplified to {} mm; {} frame",
                    picked.first().map(|s| s.target.as_str()).unwrap_or(""),
                    options.process.simplify_m.unwrap_or(0.0) * 1e3,
                    if robot_frame { "robot" } else { "booth" }
                ),
            ];
            if !robot_frame {
                rapid.comments.push(
                    "Booth frame: the work object must be the booth frame in the robot \
                             base (calibrate a robot frame to export in it)"
                        .into(),
                );
            }
            if !options.module_given {
                rapid.module_name = program_name(session.id, &session.name);
                rapid.program.name = rapid.module_name.clone();
            }
            if !options.wobj_given && !robot_frame {
                rapid.wobj = "wBooth".into();
                rapid.program.work_object.name = rapid.wobj.clone();
            }
            let orientation =
                |t: &RapidTarget| match (rapid.use_measured_orientation, t.orientation) {
                    (true, Some(q)) => q,
                    _ => rapid.fixed_orientation,
                };
            let mut targets: Vec<ProgramTarget> = program
                .iter()
                .filter(|s| !s.is_empty())
                .enumerate()
                .flat_map(|(k, stroke)| {
                    stroke
                        .iter()
                        .map(move |t| ProgramTarget::at(t.t_s, t.position_m, orientation(t), k))
                })
                .collect();
            if let Some(cell) = cell {
                // As the robot check does: the demonstrated orientation averaged over
                // a window, so marker jitter is not written as wrist motion.
                if rapid.use_measured_orientation {
                    let raw: Vec<(f64, UnitQuaternion<f64>)> = picked
                        .iter()
                        .filter_map(|s| {
                            let [w, x, y, z] = s.orientation?;
                            Some((
                                (s.t_ns - t0) as f64 * 1e-9,
                                UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
                            ))
                        })
                        .collect();
                    for t in &mut targets {
                        if let Some(q) = boothcap_robot::check::mean_orientation(
                            &raw,
                            t.t_s,
                            crate::robot_check::DEFAULT_ORIENTATION_WINDOW_S,
                        ) {
                            t.quat_wxyz = [q.w, q.i, q.j, q.k];
                        }
                    }
                }
                let (checked, report) = crate::program_export::checked_targets(cell, &targets)?;
                targets = checked;
                // The targets stay in the session's frame: the work object is that
                // frame in the robot's base, declared with its values.
                let base_from_frame =
                    crate::program_export::frame_of(&cell.frame_from_base.inverse());
                rapid.wobj_frame = Some(base_from_frame);
                rapid.program.work_object.base_from_wobj = base_from_frame;
                rapid.program.work_object.declare = true;
                if rapid.tool_frame.is_none() {
                    let tcp = crate::program_export::frame_of(&cell.flange_from_tcp);
                    rapid.tool_frame = Some((tcp, rapid.program.tool.mass_kg));
                    rapid.program.tool.flange_from_tcp = tcp;
                }
                rapid.comments.push(format!(
                    "robot check on {}: {} of {} targets ok{}",
                    report.robot,
                    report.summary.counts.ok,
                    report.summary.targets,
                    if report.summary.suggestions.is_empty() {
                        String::new()
                    } else {
                        format!("; {}", report.summary.suggestions.join("; "))
                    }
                ));
            } else {
                rapid.comments.push(
                    "No robot check (no robot= and no default cell): targets carry no \
                             joints; configuration data are the documented defaults"
                        .into(),
                );
            }
            rapid.program.comments = rapid.comments.clone();
            Ok(Prepared::Whole(write_program(
                options.format,
                &targets,
                &rapid,
            )?))
        }
    }
}

/// Writes a robot program of the targets in one of the brands' formats; KRL's pair and
/// FANUC's programs come as a `.zip`.
fn write_program(
    format: Format,
    targets: &[ProgramTarget],
    rapid: &RapidOptions,
) -> Result<Vec<u8>, ExportError> {
    let bad = |e: boothcap_formats::FormatError| ExportError::BadOption(e.to_string());
    if format == Format::Rapid {
        return boothcap_formats::rapid::write_rapid_targets(targets, rapid)
            .map(String::into_bytes)
            .map_err(bad);
    }
    let mut program: ProgramOptions = rapid.program.clone();
    program.zone_m = rapid.zone_m.max(0.0005);
    match format {
        Format::Krl => {
            let p = boothcap_formats::krl::write_krl(targets, &program).map_err(bad)?;
            zip_files(&[
                (format!("{}.src", p.name), p.src),
                (format!("{}.dat", p.name), p.dat),
            ])
        }
        Format::Fanuc => {
            let files = boothcap_formats::fanuc::write_fanuc(targets, &program).map_err(bad)?;
            zip_files(
                &files
                    .into_iter()
                    .map(|f| (format!("{}.ls", f.name), f.text))
                    .collect::<Vec<_>>(),
            )
        }
        _ => boothcap_formats::urscript::write_urscript(targets, &program)
            .map(String::into_bytes)
            .map_err(bad),
    }
}

/// A `.zip` of text files (deflated).
pub fn zip_files(files: &[(String, String)]) -> Result<Vec<u8>, ExportError> {
    use std::io::Write as _;
    let write_err = |e: zip::result::ZipError| ExportError::Write(e.to_string());
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (name, text) in files {
        zip.start_file(name.as_str(), options).map_err(write_err)?;
        zip.write_all(text.as_bytes())
            .map_err(|e| ExportError::Write(e.to_string()))?;
    }
    Ok(zip.finish().map_err(write_err)?.into_inner())
}

/// A stored session's data for an export or a check: its events and what `needs` says: the
/// path (booth or robot frame), the keyframes and the robot frame, the cameras' poses.
pub async fn session_data(
    storage: &Storage,
    session: &Session,
    needs: Needs,
) -> Result<SessionData, ExportError> {
    let id = session.id;
    let clouds = needs.keyframes;
    let (samples, robot_frame) = if needs.path {
        session_path(storage, id).await?
    } else {
        (Vec::new(), false)
    };
    Ok(SessionData {
        samples,
        robot_frame,
        robot_from_booth: if clouds || needs.cameras {
            session_robot_frame(storage, id).await?
        } else {
            None
        },
        booth_from_cameras: if needs.cameras {
            session_cameras(storage, id).await?
        } else {
            Vec::new()
        },
        events: storage
            .events(id, session.started_at_ns)
            .await?
            .iter()
            .map(|e| e.event())
            .collect(),
        keyframes: if clouds {
            storage.keyframes(id).await?
        } else {
            Vec::new()
        },
    })
}

/// Where a program export finds its robot: the models' folder and the default cell.
#[derive(Clone, Copy, Debug)]
pub struct Robots<'a> {
    pub dir: &'a std::path::Path,
    pub default_cell: Option<&'a crate::robot_check::CellDefaults>,
}

/// Loads a session and its data from storage and prepares the export (on a blocking thread);
/// `None` when no such session. The caller writes it: whole, or the row formats as it sends.
pub async fn export_session(
    storage: &Storage,
    id: i64,
    options: &ExportOptions,
    robots: Option<Robots<'_>>,
) -> Result<Option<Prepared>, ExportError> {
    let Some(session) = storage.session(id).await? else {
        return Ok(None);
    };
    let data = session_data(storage, &session, Needs::of(options)).await?;
    let cell = match robots {
        Some(r) if is_program(options.format) => crate::program_export::resolve_cell(
            r.dir,
            r.default_cell,
            options.robot.as_deref(),
            options.robot_base,
            options
                .rapid
                .tool_frame
                .map(|(f, _)| crate::program_export::isometry_of(&f)),
        )?,
        _ if options.robot.is_some() => {
            return Err(ExportError::BadOption(
                "option `robot`: no robot models here (give --robots-dir)".into(),
            ));
        }
        _ => None,
    };
    // Processing, robot checks and the whole formats take CPU time: not on the runtime's threads.
    let format = options.format;
    let options = options.clone();
    let prepared =
        tokio::task::spawn_blocking(move || prepare(session, data, &options, cell.as_ref()))
            .await
            .map_err(|e| ExportError::Internal(format!("preparing the export: {e}")))??;
    // The CSV of a session with a mesh: the gun's stand-off and angle to it, last.
    Ok(Some(match prepared {
        Prepared::Rows(rows) if format == Format::Csv => {
            match crate::meshes::spray_columns(storage, id, rows.samples()).await? {
                Some(spray) => Prepared::Rows(rows.with_spray(spray)),
                None => Prepared::Rows(rows),
            }
        }
        other => other,
    }))
}

/// The answer of `GET /api/sessions/{id}/compare`.
#[derive(Debug, Serialize)]
pub struct CompareAnswer {
    #[serde(flatten)]
    pub stats: Stats,
    pub align: Align,
    pub assoc: Assoc,
    pub reference: i64,
    pub estimate: i64,
}

fn timed(samples: &[PathSample], t0_ns: i64, target: Option<&str>) -> Vec<TimedPosition> {
    let name = target
        .map(str::to_owned)
        .or_else(|| samples.first().map(|s| s.target.clone()));
    samples
        .iter()
        .filter(|s| Some(&s.target) == name.as_ref())
        .map(|s| TimedPosition {
            t_s: (s.t_ns - t0_ns) as f64 * 1e-9,
            position_m: Point3::from(s.position_m),
        })
        .collect()
}

/// Compares session `id`'s path (the estimate) with session `reference`'s: times count from
/// each session's start, so repeated recordings of one motion line up.
pub async fn compare_sessions(
    storage: &Storage,
    id: i64,
    reference: i64,
    options: &CompareOptions,
    target: Option<&str>,
) -> Result<CompareAnswer, ExportError> {
    let mut paths = Vec::new();
    for sid in [reference, id] {
        let session = storage
            .session(sid)
            .await?
            .ok_or(ExportError::NoSession(sid))?;
        let samples = storage.path(sid).await?;
        paths.push(timed(&samples, session.started_at_ns, target));
    }
    let result =
        compare(&paths[0], &paths[1], options).map_err(|e| ExportError::NoData(e.to_string()))?;
    Ok(CompareAnswer {
        stats: result.stats,
        align: options.align,
        assoc: options.assoc,
        reference,
        estimate: id,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_past_the_row_cap_is_counted_before_building() {
        // Two targets over a 62 s session, as in the 642 MB export.
        let samples: Vec<PathSample> = (0..=620)
            .flat_map(|k| {
                let t = k * 100_000_000;
                [
                    PathSample::at(t, "blue", [0.0; 3]),
                    PathSample::at(t, "gun", [0.0; 3]),
                ]
            })
            .collect();
        let p = ProcessOptions::default();
        // Within a row per target of the exact count (float rounding of the span).
        let near = |got: u64, want: u64| got.abs_diff(want) <= 2;
        assert!(near(resampled_rows(&samples, 0, &p, 10_000.0), 2 * 620_001));
        assert!(resampled_rows(&samples, 0, &p, 10_000.0) > DEFAULT_MAX_RESAMPLED_ROWS);
        assert!(near(resampled_rows(&samples, 0, &p, 100.0), 2 * 6_201));
        let trimmed = ProcessOptions {
            from_s: Some(10.0),
            to_s: Some(20.0),
            ..p
        };
        assert!(near(
            resampled_rows(&samples, 0, &trimmed, 10_000.0),
            2 * 100_001
        ));
    }

    fn small_session() -> (Session, SessionData) {
        let t0 = 1_700_000_000_000_000_000;
        let session = Session {
            id: 7,
            name: "door \"left\"".into(),
            operator: None,
            part: Some("p1".into()),
            notes: None,
            status: crate::storage::SessionStatus::Stopped,
            started_at: "2023-11-14T22:13:20Z".into(),
            stopped_at: None,
            started_at_ns: t0,
            stopped_at_ns: None,
            samples: 0,
            duration_s: 0.0,
            calibration_id: None,
            stats: Default::default(),
            stats_cached: false,
        };
        // Two targets, one a tool with an orientation; long enough to span many chunks.
        let samples: Vec<PathSample> = (0..6_000i64)
            .flat_map(|k| {
                let t = t0 + k * 33_333_333;
                let a = k as f64 / 30.0;
                let mut gun = PathSample::at(t, "gun", [0.4 * a.cos(), 0.4 * a.sin(), 1.2]);
                gun.orientation = Some([1.0, 0.0, 0.0, 0.0]);
                gun.views = vec!["cam0".into(), "cam1".into()];
                let mut blue = PathSample::at(t, "blue", [a.sin(), -0.2, 0.9]);
                blue.predicted = k % 7 == 0;
                [blue, gun]
            })
            .collect();
        let events = vec![SessionEvent {
            t_ns: t0 + 1_000_000_000,
            kind: "spray_on".into(),
            source: "api".into(),
        }];
        let data = SessionData {
            samples,
            events,
            ..SessionData::default()
        };
        (session, data)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn streamed_row_formats_are_the_bytes_rendered_whole() {
        use tokio::io::AsyncReadExt as _;
        let (session, data) = small_session();
        for query in [
            "format=csv",
            "format=json",
            "format=trc",
            "format=tum",
            "format=kinectlog",
            "format=csv&resample_hz=250&smooth=ma:5",
            "format=json&resample_hz=100&max_gap_s=1&target=gun",
        ] {
            let pairs: Vec<(&str, &str)> = query
                .split('&')
                .filter_map(|kv| kv.split_once('='))
                .collect();
            let options = ExportOptions::parse(pairs).expect("options");
            let whole = render(&session, data.clone(), &options, None).expect("render");
            let Prepared::Rows(rows) =
                prepare(session.clone(), data.clone(), &options, None).expect("prepare")
            else {
                panic!("{query}: not a row format");
            };
            let mut streamed = Vec::new();
            rows.stream()
                .read_to_end(&mut streamed)
                .await
                .expect("read");
            assert!(
                whole.len() > 3 * STREAM_CHUNK_BYTES,
                "{query}: {}",
                whole.len()
            );
            assert!(streamed == whole, "{query}: streamed bytes differ");
        }
    }

    #[test]
    fn the_row_limit_is_the_options_and_covers_every_path_format() {
        let (session, data) = small_session();
        // 2 targets × 200 s × 1 kHz: about 400,000 rows, 200,000 of each target.
        for format in [
            "csv",
            "json",
            "trc",
            "tum",
            "kinectlog",
            "rapid",
            "urscript",
        ] {
            let mut options =
                ExportOptions::parse([("format", format), ("resample_hz", "1000")]).expect("ok");
            options.max_resampled_rows = 150_000;
            let Err(e) = prepare(session.clone(), data.clone(), &options, None) else {
                panic!("{format}: not refused");
            };
            let e = e.to_string();
            assert!(
                e.contains("150000") && e.contains("resample_hz"),
                "{format}: {e}"
            );
            // The single-path formats count the one target they write.
            options.max_resampled_rows = 200_001;
            let single = !matches!(format, "csv" | "json" | "trc");
            assert_eq!(
                prepare(session.clone(), data.clone(), &options, None).is_ok(),
                single,
                "{format}"
            );
        }
    }

    fn parse(q: &[(&str, &str)]) -> Result<ExportOptions, String> {
        ExportOptions::parse(q.iter().copied()).map_err(|e| e.to_string())
    }

    #[test]
    fn parses_options_and_names_bad_ones() {
        let o = parse(&[
            ("format", "csv"),
            ("smooth", "ma:5"),
            ("from_s", "1"),
            ("to_s", "2"),
        ])
        .expect("ok");
        assert_eq!(o.process.smooth, Smooth::MovingAverage(5));
        assert_eq!((o.process.from_s, o.process.to_s), (Some(1.0), Some(2.0)));
        let r = parse(&[("format", "rapid")]).expect("ok");
        assert_eq!(r.process.simplify_m, Some(0.002));
        let cases: &[(&[(&str, &str)], &str)] = &[
            (&[("format", "xls")], "option `format`"),
            (&[], "option `format` is required"),
            (&[("format", "csv"), ("smooth", "ma:x")], "option `smooth`"),
            (
                &[("format", "csv"), ("simplify_m", "-1")],
                "option `simplify_m`",
            ),
            (
                &[("format", "csv"), ("resample_hz", "0")],
                "option `resample_hz`",
            ),
            (
                &[("format", "csv"), ("max_gap_s", "abc")],
                "option `max_gap_s`",
            ),
            (
                &[("format", "csv"), ("from_s", "2"), ("to_s", "1")],
                "option `to_s`",
            ),
            (
                &[("format", "csv"), ("palette", "red")],
                "unknown option `palette`",
            ),
            (
                &[("format", "csv"), ("colour", "camera")],
                "option `colour` applies to ply and pcd only",
            ),
            (&[("format", "ply"), ("colour", "red")], "option `colour`"),
            (
                &[("format", "rapid"), ("orientation", "1,0,0")],
                "option `orientation`",
            ),
        ];
        for (q, want) in cases {
            let e = parse(q).expect_err(want);
            assert!(e.contains(want), "{e} / {want}");
        }
    }
}
