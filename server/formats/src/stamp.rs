//! What an export's numbers are in: the frame (booth or robot, and the calibration it came
//! from), the axes (boothcap's z up, or y up for OpenSim-style readers), the length unit and the
//! time base. Each writer puts a [`Stamp`] where its format has a place for it (TUM `#` lines,
//! the TRC's header, C3D parameters, the MCAP metadata record, JSON fields, PLY/PCD comments);
//! the REST answer repeats it as `X-Boothcap-*` headers ([`Stamp::headers`]).

use std::fmt;
use std::str::FromStr;

use serde::Serialize;

/// Which way is up in an export's coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Axes {
    /// boothcap's own: z up (the booth's floor is z = 0), x and y on the floor.
    #[default]
    ZUp,
    /// y up, as OpenSim expects: the z-up frame turned -90° about x, so `(x, y, z)` is written
    /// `(x, z, -y)` (right-handed; heights on y).
    YUp,
}

impl Axes {
    pub fn name(self) -> &'static str {
        match self {
            Self::ZUp => "z-up",
            Self::YUp => "y-up",
        }
    }

    /// A z-up position in these axes.
    pub fn from_z_up(self, [x, y, z]: [f64; 3]) -> [f64; 3] {
        match self {
            Self::ZUp => [x, y, z],
            Self::YUp => [x, z, -y],
        }
    }

    /// The rotation (w, x, y, z) that takes z-up coordinates to these axes: the identity, or
    /// -90° about x for y up.
    pub fn rotation_wxyz(self) -> [f64; 4] {
        match self {
            Self::ZUp => [1.0, 0.0, 0.0, 0.0],
            Self::YUp => [
                std::f64::consts::FRAC_1_SQRT_2,
                -std::f64::consts::FRAC_1_SQRT_2,
                0.0,
                0.0,
            ],
        }
    }
}

impl fmt::Display for Axes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Axes {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "z-up" => Ok(Self::ZUp),
            "y-up" => Ok(Self::YUp),
            _ => Err(format!("{s:?} is not z-up or y-up")),
        }
    }
}

/// The length unit of an export's coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    #[default]
    M,
    Mm,
}

impl Units {
    pub fn name(self) -> &'static str {
        match self {
            Self::M => "m",
            Self::Mm => "mm",
        }
    }

    /// How many of this unit make a metre.
    pub fn per_m(self) -> f64 {
        match self {
            Self::M => 1.0,
            Self::Mm => 1000.0,
        }
    }
}

impl fmt::Display for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Units {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "m" => Ok(Self::M),
            "mm" => Ok(Self::Mm),
            _ => Err(format!("{s:?} is not m or mm")),
        }
    }
}

/// What an export's times count from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TimeBase {
    /// Seconds (or ns) since the Unix epoch, UTC, in the aggregator's clock (TUM, MCAP).
    Unix,
    /// Seconds from the session's start (CSV's `t_s`, TRC, JSON's `t_s`, PLY/PCD `t_s`).
    Session,
    /// Seconds from the file's first frame (C3D; its Unix time is in the file).
    FirstFrame,
    /// A local time of day under a dated header (kinectlog).
    TimeOfDay,
    /// No times (robot programs).
    None,
}

impl TimeBase {
    pub fn name(self) -> &'static str {
        match self {
            Self::Unix => "unix",
            Self::Session => "session",
            Self::FirstFrame => "first-frame",
            Self::TimeOfDay => "time-of-day",
            Self::None => "none",
        }
    }

    /// In words, for comments.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Unix => "seconds since the Unix epoch (UTC)",
            Self::Session => "seconds from the session start",
            Self::FirstFrame => "seconds from the first frame",
            Self::TimeOfDay => "time of day",
            Self::None => "no times",
        }
    }
}

impl fmt::Display for TimeBase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What an export's frame, axes, units and times are.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stamp {
    /// `booth` or `robot`.
    pub frame: &'static str,
    /// The calibration the session was recorded with (its id in `GET /api/calibrations`).
    pub calibration_id: Option<i64>,
    pub axes: Axes,
    pub units: Units,
    pub time_base: TimeBase,
    pub session_id: i64,
    /// The session's start, ns since the Unix epoch (what `session` times count from).
    pub session_start_ns: i64,
}

/// The response headers of an export, in the order [`Stamp::headers`] gives them.
pub const HEADER_NAMES: [&str; 6] = [
    "x-boothcap-frame",
    "x-boothcap-calibration",
    "x-boothcap-axes",
    "x-boothcap-units",
    "x-boothcap-time-base",
    "x-boothcap-session-start-ns",
];

impl Stamp {
    /// The calibration id as written: its number, or `none`.
    pub fn calibration(&self) -> String {
        self.calibration_id
            .map_or_else(|| "none".to_owned(), |c| c.to_string())
    }

    /// One line of `key=value` words (no spaces in a value), for comments a program can parse:
    /// `boothcap frame=booth calibration=3 axes=z-up units=m time_base=unix session=7
    /// session_start_ns=...`.
    pub fn line(&self) -> String {
        format!(
            "boothcap frame={} calibration={} axes={} units={} time_base={} session={} \
             session_start_ns={}",
            self.frame,
            self.calibration(),
            self.axes,
            self.units,
            self.time_base,
            self.session_id,
            self.session_start_ns
        )
    }

    /// The same in words: `booth frame (calibration 3), z up, metres; times: seconds from the
    /// session start`.
    pub fn words(&self) -> String {
        format!(
            "{} frame ({}), {}, {}; times: {}",
            self.frame,
            match self.calibration_id {
                Some(c) => format!("calibration {c}"),
                None => "no calibration recorded".to_owned(),
            },
            match self.axes {
                Axes::ZUp => "z up",
                Axes::YUp => "y up (boothcap's z-up frame turned -90 deg about x: x, z, -y)",
            },
            match self.units {
                Units::M => "metres",
                Units::Mm => "millimetres",
            },
            self.time_base.describe()
        )
    }

    /// The `X-Boothcap-*` response headers ([`HEADER_NAMES`]) and their values.
    pub fn headers(&self) -> [(&'static str, String); 6] {
        let values = [
            self.frame.to_owned(),
            self.calibration(),
            self.axes.name().to_owned(),
            self.units.name().to_owned(),
            self.time_base.name().to_owned(),
            self.session_start_ns.to_string(),
        ];
        let mut i = 0;
        values.map(|v| {
            let name = HEADER_NAMES[i];
            i += 1;
            (name, v)
        })
    }
}

/// Reads a [`Stamp::line`] back (the words after `boothcap`) as `key -> value` pairs.
pub fn parse_line(line: &str) -> Option<std::collections::BTreeMap<String, String>> {
    let rest = line.trim().strip_prefix("boothcap ")?;
    rest.split_whitespace()
        .map(|w| w.split_once('=').map(|(k, v)| (k.to_owned(), v.to_owned())))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn y_up_is_a_rotation_that_puts_heights_on_y() {
        let p = [0.25, -0.5, 1.75];
        assert_eq!(Axes::YUp.from_z_up(p), [0.25, 1.75, 0.5]);
        // The stated quaternion does the same.
        let [w, x, y, z] = Axes::YUp.rotation_wxyz();
        use boothcap_geometry::math::{Point3, Quaternion, UnitQuaternion};
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let r = q * Point3::from(p);
        for (a, b) in r.iter().zip(Axes::YUp.from_z_up(p)) {
            assert!((a - b).abs() < 1e-12, "{r} / {b}");
        }
        assert!(q.to_rotation_matrix().matrix().determinant() > 0.999);
    }

    #[test]
    fn names_parse_and_the_line_reads_back() {
        assert_eq!("y-up".parse::<Axes>(), Ok(Axes::YUp));
        assert_eq!("mm".parse::<Units>(), Ok(Units::Mm));
        assert!("yup".parse::<Axes>().unwrap_err().contains("z-up or y-up"));
        assert!("cm".parse::<Units>().unwrap_err().contains("m or mm"));
        let s = Stamp {
            frame: "robot",
            calibration_id: Some(4),
            axes: Axes::ZUp,
            units: Units::M,
            time_base: TimeBase::Unix,
            session_id: 9,
            session_start_ns: 1_700_000_000_000_000_000,
        };
        let kv = parse_line(&s.line()).expect("parses");
        assert_eq!(kv["frame"], "robot");
        assert_eq!(kv["calibration"], "4");
        assert_eq!(kv["time_base"], "unix");
        assert_eq!(kv["session_start_ns"], "1700000000000000000");
        let h = s.headers();
        assert_eq!(h[0], ("x-boothcap-frame", "robot".to_owned()));
        assert_eq!(h[4], ("x-boothcap-time-base", "unix".to_owned()));
    }
}
