//! Readers and writers of the file formats boothcap speaks: path CSV, JSON, the seed's Kinect log,
//! TRC marker trajectories, TUM trajectories, PLY and PCD point clouds, with format detection by
//! content (PLY through the one parser, `ply`, which `boothcap-scan`'s mesh reader also uses);
//! and robot programs for ABB (RAPID), KUKA (KRL), FANUC (TP) and Universal Robots (URScript)
//! from one brand-neutral, checked program description (`program`); MCAP files of ROS 2 messages
//! (`mcap`, on `ros2`'s CDR encoding) and C3D files, written and read (`c3d`); what each
//! export's frame, axes, units and time base are (`stamp`).
//!
//! Pure: functions take and return in-memory values or `std::io` writers.

pub mod c3d;
pub mod camera;
pub mod cloud;
pub mod csv;
pub mod date;
pub mod fanuc;
pub mod json;
pub mod kinectlog;
pub mod krl;
pub mod mcap;
pub mod ply;
pub mod pointcloud_read;
pub mod program;
pub mod rapid;
pub mod ros2;
pub mod stamp;
pub mod trc;
pub mod tum;
pub mod urscript;

pub mod text;

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// One fused sample of a path, as the exports see it (booth or robot frame).
#[derive(Clone, Debug, PartialEq)]
pub struct PathSample {
    /// Aggregator time, ns since the Unix epoch.
    pub t_ns: i64,
    /// Marker or rigid-body name.
    pub target: String,
    pub position_m: [f64; 3],
    /// Orientation quaternion (w, x, y, z), when the target is a rigid body.
    pub orientation: Option<[f64; 4]>,
    pub speed_mps: f64,
    /// Names of the cameras that saw the target at this step.
    pub views: Vec<String>,
    pub residual_m: f64,
    /// True when the position was predicted through an occlusion.
    pub predicted: bool,
}

impl PathSample {
    /// A sample with only a time, a target and a position (what most files hold).
    pub fn at(t_ns: i64, target: &str, position_m: [f64; 3]) -> Self {
        Self {
            t_ns,
            target: target.to_owned(),
            position_m,
            orientation: None,
            speed_mps: 0.0,
            views: Vec::new(),
            residual_m: 0.0,
            predicted: false,
        }
    }
}

/// A timed event of a session (`spray_on`, `spray_off` or another named one).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SessionEvent {
    /// Aggregator time, ns since the Unix epoch.
    pub t_ns: i64,
    pub kind: String,
    /// Where it came from: `trigger` (the trigger marker) or `api` (posted by a client).
    pub source: String,
}

/// Why a file could not be read.
#[derive(Debug, Error, PartialEq)]
pub enum FormatError {
    #[error("line {line}: {why}")]
    Line { line: usize, why: String },
    #[error("{0}")]
    Invalid(String),
}

impl FormatError {
    pub(crate) fn at(line: usize, why: impl Into<String>) -> Self {
        Self::Line {
            line,
            why: why.into(),
        }
    }
}

/// The formats boothcap knows by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Csv,
    Json,
    Kinectlog,
    Trc,
    Tum,
    Rapid,
    Ply,
    Pcd,
    /// KUKA KRL: a `.zip` of the `.src`/`.dat` pair.
    Krl,
    /// FANUC TP: a `.zip` of the `.ls` programs.
    Fanuc,
    /// Universal Robots URScript.
    Urscript,
    /// MCAP of ROS 2 messages (poses, TF, events, clouds).
    Mcap,
    /// C3D markers (mm), the trigger as an analog channel, the events.
    C3d,
}

impl Format {
    pub const ALL: [Format; 13] = [
        Format::Csv,
        Format::Json,
        Format::Kinectlog,
        Format::Trc,
        Format::Tum,
        Format::Rapid,
        Format::Ply,
        Format::Pcd,
        Format::Krl,
        Format::Fanuc,
        Format::Urscript,
        Format::Mcap,
        Format::C3d,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Csv => "csv",
            Self::Json => "json",
            Self::Kinectlog => "kinectlog",
            Self::Trc => "trc",
            Self::Tum => "tum",
            Self::Rapid => "rapid",
            Self::Ply => "ply",
            Self::Pcd => "pcd",
            Self::Krl => "krl",
            Self::Fanuc => "fanuc",
            Self::Urscript => "urscript",
            Self::Mcap => "mcap",
            Self::C3d => "c3d",
        }
    }

    /// The usual file name extension.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Kinectlog => "log",
            Self::Tum => "txt",
            Self::Rapid => "mod",
            Self::Krl | Self::Fanuc => "zip",
            Self::Urscript => "script",
            other => other.name(),
        }
    }

    pub fn content_type(self) -> &'static str {
        match self {
            Self::Csv => "text/csv; charset=utf-8",
            Self::Json => "application/json",
            Self::Ply | Self::Pcd | Self::Mcap | Self::C3d => "application/octet-stream",
            Self::Krl | Self::Fanuc => "application/zip",
            _ => "text/plain; charset=utf-8",
        }
    }

    /// The names, comma-separated, for error messages.
    pub fn names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| format!("unknown format {s:?}; expected one of {}", Self::names()))
    }
}

/// Recognises a file by its content; `None` when it is none of the known formats.
pub fn detect(text: &str) -> Option<Format> {
    let body = text.trim_start_matches('\u{feff}');
    let first = body.lines().find(|l| !l.trim().is_empty())?.trim();
    if first.starts_with("Kinect Motion Capture Log") || body.contains("<STARTLOG>") {
        return Some(Format::Kinectlog);
    }
    if first.starts_with("PathFileType") {
        return Some(Format::Trc);
    }
    if first.starts_with("t_s,target,") {
        return Some(Format::Csv);
    }
    if first.starts_with('{') {
        return Some(Format::Json);
    }
    if first == "ply" {
        return Some(Format::Ply);
    }
    if first.starts_with("# .PCD") || first.starts_with("VERSION") {
        return Some(Format::Pcd);
    }
    // A RAPID module may open with a `%%%` … `%%%` header block and `!` comments.
    let mut in_header = false;
    let code = body.lines().map(str::trim).find(|l| {
        if *l == "%%%" {
            in_header = !in_header;
            return false;
        }
        !in_header && !l.is_empty() && !l.starts_with('!')
    });
    if code.is_some_and(|l| l.to_ascii_uppercase().starts_with("MODULE ")) {
        return Some(Format::Rapid);
    }
    let data = body
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))?;
    let cells: Vec<&str> = data
        .split([' ', '\t', ','])
        .filter(|c| !c.is_empty())
        .collect();
    (cells.len() == 8 && cells.iter().all(|c| c.parse::<f64>().is_ok())).then_some(Format::Tum)
}

/// Reads the path in a file of a given format (CSV, kinectlog, TRC or TUM). For TRC, `marker`
/// picks the marker (the first one when `None`).
pub fn read_path(
    text: &str,
    format: Format,
    marker: Option<&str>,
) -> Result<Vec<PathSample>, FormatError> {
    match format {
        Format::Csv => csv::read_path_csv(text),
        Format::Kinectlog => kinectlog::read_kinectlog(text).map(|log| log.samples),
        Format::Trc => trc::read_trc(text)?.samples(marker),
        Format::Tum => tum::read_tum(text),
        other => Err(FormatError::Invalid(format!(
            "{other} files hold no path to read; use csv, kinectlog, trc or tum"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_formats_by_content() {
        let cases: &[(&str, Option<Format>)] = &[
            (
                "Kinect Motion Capture Log - 15. april 2015 13:52:27\n-----\n",
                Some(Format::Kinectlog),
            ),
            ("PathFileType\t4\t(X/Y/Z)\tx.trc\n", Some(Format::Trc)),
            ("PathFileType,4,(X/Y/Z),x.trc,,,\n", Some(Format::Trc)),
            (
                "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted\n",
                Some(Format::Csv),
            ),
            (
                "# ground truth\n1305031098.6659 1.3563 0.6305 1.6380 0.6132 0.5962 -0.3311 -0.3986\n",
                Some(Format::Tum),
            ),
            ("{\"session\": {}}", Some(Format::Json)),
            (
                "%%%\n  VERSION:1\n%%%\nMODULE Foo\nENDMODULE\n",
                Some(Format::Rapid),
            ),
            (
                "! made by hand\nMODULE Foo\nENDMODULE\n",
                Some(Format::Rapid),
            ),
            ("ply\nformat binary_little_endian 1.0\n", Some(Format::Ply)),
            (
                "# .PCD v0.7 - Point Cloud Data file format\n",
                Some(Format::Pcd),
            ),
            ("hello world\n", None),
            ("1 2 3\n", None),
            ("", None),
        ];
        for (text, want) in cases {
            assert_eq!(detect(text), *want, "{text:?}");
        }
    }

    #[test]
    fn names_round_trip() {
        for f in Format::ALL {
            assert_eq!(f.name().parse::<Format>(), Ok(f));
        }
        let err = "xls".parse::<Format>().expect_err("unknown");
        assert!(
            err.contains(
                "csv, json, kinectlog, trc, tum, rapid, ply, pcd, krl, fanuc, urscript, mcap, c3d"
            ),
            "{err}"
        );
    }
}
