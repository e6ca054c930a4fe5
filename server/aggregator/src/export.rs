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
//! `to_s=`.

use std::collections::BTreeMap;

use boothcap_formats::cloud::{ColouredPoint, camera_colour};
use boothcap_formats::program::{Frame, ProgramOptions, ProgramTarget, program_name};
use boothcap_formats::rapid::{RapidOptions, RapidTarget};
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
    /// `module=` was given; otherwise robot programs are named after the session.
    pub module_given: bool,
    /// `wobj=` was given; otherwise RAPID uses `wobj0` in the robot frame and `wBooth` in the
    /// booth frame.
    pub wobj_given: bool,
    /// Robot programs: the robot model to check the path on (`robot=`; the aggregator's default
    /// cell's when missing), and its base in the session's frame (`base=x,y,z,qw,qx,qy,qz`).
    pub robot: Option<String>,
    pub robot_base: Option<Isometry3<f64>>,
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
                        "unknown option `{other}`; options are format, smooth, simplify_m, \
                         resample_hz, max_gap_s, from_s, to_s, outliers, target, tool, wobj, \
                         signal, module, orientation, inline, colour, tool_number, base_number, \
                         signal_number, tcp, tool_mass_kg, lead_ms, speed_override, approach_m, \
                         home, max_targets, force, robot, base"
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
            module_given,
            wobj_given,
            robot,
            robot_base,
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
    let mut out = Vec::with_capacity(samples.len());
    for (target, group) in by_target {
        let points: Vec<PathPoint> = group.iter().map(|s| to_point(s)).collect();
        let processed = path::process(&points, t0_ns, options);
        let speeds = path::speeds(&processed);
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
    out.sort_by(|a, b| a.t_ns.cmp(&b.t_ns).then_with(|| a.target.cmp(&b.target)));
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
        let count = k.count.min(k.points.len() / KEYFRAME_POINT_BYTES);
        for p in k.points.chunks_exact(KEYFRAME_POINT_BYTES).take(count) {
            let q = |i: usize| f64::from(i16::from_le_bytes([p[i], p[i + 1]])) * k.quantum_m;
            let p_out = pose * Point3::new(q(0), q(2), q(4));
            points.push(ColouredPoint {
                position_m: [p_out.x as f32, p_out.y as f32, p_out.z as f32],
                rgb: match options.colour {
                    CloudColour::Rgb => [p[6], p[7], p[8]],
                    CloudColour::Camera => camera_colour(camera),
                },
            });
        }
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

/// Most rows a resampled export may have: a one-hour session of two targets at 100 Hz is
/// 720,000. Past it a request is refused before anything is built (10 kHz over a 62 s session
/// once built 642 MB).
pub const MAX_RESAMPLED_ROWS: u64 = 1_000_000;

/// The rows resampling at `hz` would make: per target, its time span (trimmed by `from_s` and
/// `to_s`) times `hz`, plus one.
fn resampled_rows(samples: &[PathSample], t0_ns: i64, process: &ProcessOptions, hz: f64) -> u64 {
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
    spans
        .values()
        .map(|(a, b)| ((b - a) * hz).max(0.0).min(u64::MAX as f64 / 2.0) as u64 + 1)
        .fold(0u64, u64::saturating_add)
}

/// Renders a session's export from its data.
/// Renders an export of `session`; robot programs are checked on `cell` first when one is
/// given (see [`crate::program_export`]).
pub fn render(
    session: &Session,
    data: SessionData,
    options: &ExportOptions,
    cell: Option<&boothcap_robot::check::Cell>,
) -> Result<Vec<u8>, ExportError> {
    let SessionData {
        samples,
        events,
        keyframes,
        robot_frame,
        robot_from_booth,
    } = data;
    let events = &events[..];
    let t0 = session.started_at_ns;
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
    let mut out = Vec::with_capacity(64 + samples.len() * 96);
    match options.format {
        Format::Ply | Format::Pcd => {
            let (points, comments) =
                cloud_points(session, &keyframes, robot_from_booth.as_ref(), options)?;
            out = Vec::with_capacity(512 + points.len() * 16);
            if options.format == Format::Ply {
                boothcap_formats::cloud::write_ply(&mut out, &points, &comments)
            } else {
                boothcap_formats::cloud::write_pcd(&mut out, &points, &comments)
            }
            .map_err(write_err)?;
        }
        Format::Csv | Format::Json | Format::Trc => {
            let samples = match &options.target {
                Some(t) => one_target(samples, Some(t))?,
                None => samples,
            };
            if let Some(hz) = options.process.resample_hz {
                let rows = resampled_rows(&samples, t0, &options.process, hz);
                if rows > MAX_RESAMPLED_ROWS {
                    return Err(ExportError::BadOption(format!(
                        "option `resample_hz`: {hz} Hz over this session makes about {rows} \
                         rows, more than the {MAX_RESAMPLED_ROWS} an export may have; lower \
                         resample_hz or trim with from_s and to_s"
                    )));
                }
            }
            let processed = process_samples(&samples, t0, &options.process);
            match options.format {
                Format::Csv => boothcap_formats::csv::write_path_csv(&mut out, t0, &processed)
                    .map_err(write_err)?,
                Format::Json => {
                    out = boothcap_formats::json::session_json(
                        session,
                        if robot_frame { "robot" } else { "booth" },
                        t0,
                        &processed,
                        events,
                    )
                    .map_err(|e| ExportError::Write(e.to_string()))?
                }
                _ => {
                    let points: Vec<PathPoint> = processed.iter().map(to_point).collect();
                    let period = path::typical_period_ns(&points);
                    let rate = if period > 0 {
                        1e9 / period as f64
                    } else {
                        30.0
                    };
                    let rate = options
                        .process
                        .resample_hz
                        .unwrap_or((rate * 1000.0).round() / 1000.0);
                    boothcap_formats::trc::write_trc(
                        &mut out,
                        &format!("session-{}.trc", session.id),
                        t0,
                        rate,
                        &processed,
                    )
                    .map_err(write_err)?
                }
            }
        }
        Format::Kinectlog
        | Format::Tum
        | Format::Rapid
        | Format::Krl
        | Format::Fanuc
        | Format::Urscript => {
            let picked = one_target(samples, options.target.as_deref())?;
            let processed = process_samples(&picked, t0, &options.process);
            match options.format {
                Format::Kinectlog => boothcap_formats::kinectlog::write_kinectlog(
                    &mut out,
                    &boothcap_formats::kinectlog::LogHeader::boothcap(t0),
                    &processed,
                )
                .map_err(write_err)?,
                Format::Tum => {
                    boothcap_formats::tum::write_tum(&mut out, &processed).map_err(write_err)?
                }
                _ => {
                    // Strokes are found on the unsimplified path, then each is simplified.
                    let mut dense_options = options.process.clone();
                    dense_options.simplify_m = None;
                    let dense = process_samples(&picked, t0, &dense_options);
                    let mut program: Vec<Vec<RapidTarget>> = Vec::new();
                    for range in strokes(&dense, events) {
                        let stroke: Vec<PathPoint> = dense[range].iter().map(to_point).collect();
                        let simple = match options.process.simplify_m {
                            Some(tol) => path::simplify_rdp(&stroke, tol),
                            None => stroke,
                        };
                        program.push(
                            simple
                                .iter()
                                .map(|p| RapidTarget {
                                    t_s: (p.t_ns - t0) as f64 * 1e-9,
                                    position_m: p.position_m.into(),
                                    orientation: p.orientation.map(|q| [q.w, q.i, q.j, q.k]),
                                })
                                .collect(),
                        );
                    }
                    let mut rapid = options.rapid.clone();
                    rapid.comments = vec![
                        format!(
                            "boothcap session {} {:?}, started {}",
                            session.id, session.name, session.started_at
                        ),
                        format!(
                            "target {:?}; simplified to {} mm; {} frame",
                            dense.first().map(|s| s.target.as_str()).unwrap_or(""),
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
                            stroke.iter().map(move |t| {
                                ProgramTarget::at(t.t_s, t.position_m, orientation(t), k)
                            })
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
                                        UnitQuaternion::from_quaternion(Quaternion::new(
                                            w, x, y, z,
                                        )),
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
                        let (checked, report) =
                            crate::program_export::checked_targets(cell, &targets)?;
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
                    out = write_program(options.format, &targets, &rapid)?;
                }
            }
        }
    }
    Ok(out)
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

/// A stored session's data for an export or a check: the path (booth or robot frame) and its
/// events, or, for the cloud formats (`clouds`), the keyframes and the robot frame instead.
pub async fn session_data(
    storage: &Storage,
    session: &Session,
    clouds: bool,
) -> Result<SessionData, ExportError> {
    let id = session.id;
    let (samples, robot_frame) = if clouds {
        (Vec::new(), false)
    } else {
        session_path(storage, id).await?
    };
    Ok(SessionData {
        samples,
        robot_frame,
        robot_from_booth: if clouds {
            session_robot_frame(storage, id).await?
        } else {
            None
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

/// Loads a session and its data from storage and renders the export; `None` when no such session.
/// Where a program export finds its robot: the models' folder and the default cell.
#[derive(Clone, Copy, Debug)]
pub struct Robots<'a> {
    pub dir: &'a std::path::Path,
    pub default_cell: Option<&'a crate::robot_check::CellDefaults>,
}

pub async fn export_session(
    storage: &Storage,
    id: i64,
    options: &ExportOptions,
    robots: Option<Robots<'_>>,
) -> Result<Option<Vec<u8>>, ExportError> {
    let Some(session) = storage.session(id).await? else {
        return Ok(None);
    };
    let cloud = matches!(options.format, Format::Ply | Format::Pcd);
    let data = session_data(storage, &session, cloud).await?;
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
    Ok(Some(render(&session, data, options, cell.as_ref())?))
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
        assert!(resampled_rows(&samples, 0, &p, 10_000.0) > MAX_RESAMPLED_ROWS);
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
