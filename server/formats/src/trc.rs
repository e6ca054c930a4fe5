//! TRC marker trajectories (the Motion Analysis text format read by OpenSim, Vicon tools and
//! pyomeca): a `PathFileType` line, a line of header names and one of values (`DataRate`,
//! `CameraRate`, `NumFrames`, `NumMarkers`, `Units`, ...), a marker-name line
//! (`Frame#  Time  <marker>  <empty>  <empty> ...`), an axis line (`X1 Y1 Z1 X2 ...`), then one
//! line per frame. The writer uses tabs, as the format's own tools do; the reader also takes
//! commas (as in `../shared/data/motion/vicon_markers.trc`). Empty cells are missing markers.

use std::collections::BTreeMap;
use std::io::{self, Write};

use crate::stamp::{Axes, Stamp, Units};
use crate::text::{compact, ns_to_seconds, seconds_to_ns, tsv_field};
use crate::{FormatError, PathSample};

/// A TRC file as read.
#[derive(Clone, Debug, PartialEq)]
pub struct Trc {
    pub data_rate_hz: f64,
    /// Length unit of the coordinates: `mm`, `cm` or `m`.
    pub units: String,
    pub markers: Vec<String>,
    /// Frame number, time (s from the first frame, in ns) and per-marker positions in `units`.
    pub frames: Vec<TrcFrame>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct TrcFrame {
    pub frame: u64,
    pub t_ns: i64,
    pub positions: Vec<Option<[f64; 3]>>,
}

pub(crate) fn unit_in_m(units: &str) -> Option<f64> {
    match units.trim().to_ascii_lowercase().as_str() {
        "mm" => Some(1e-3),
        "cm" => Some(1e-2),
        "m" => Some(1.0),
        _ => None,
    }
}

impl Trc {
    /// The samples of one marker (the first when `marker` is `None`) in metres; frames where the
    /// marker is missing are left out.
    pub fn samples(&self, marker: Option<&str>) -> Result<Vec<PathSample>, FormatError> {
        let index = match marker {
            None if self.markers.is_empty() => {
                return Err(FormatError::Invalid("the TRC file has no markers".into()));
            }
            None => 0,
            Some(name) => self.markers.iter().position(|m| m == name).ok_or_else(|| {
                FormatError::Invalid(format!(
                    "no marker {name:?} in the TRC file; it has {}",
                    self.markers.join(", ")
                ))
            })?,
        };
        let scale = unit_in_m(&self.units)
            .ok_or_else(|| FormatError::Invalid(format!("unknown TRC units {:?}", self.units)))?;
        let name = &self.markers[index];
        Ok(self
            .frames
            .iter()
            .filter_map(|f| {
                let p = f.positions.get(index).copied().flatten()?;
                Some(PathSample::at(f.t_ns, name, p.map(|v| v * scale)))
            })
            .collect())
    }
}

/// How a TRC file is written: its name (in the first line), the time origin, the nominal frame
/// rate, the length unit, the axes and the stamp (the first line's fifth field, which OpenSim
/// keeps as its `header` metadata; the unit is also the `Units` field).
#[derive(Clone, Debug)]
pub struct TrcHeader<'a> {
    pub file_name: &'a str,
    /// Times are seconds from this instant (ns since the Unix epoch).
    pub t0_ns: i64,
    pub data_rate_hz: f64,
    pub units: Units,
    pub axes: Axes,
    pub stamp: Option<&'a Stamp>,
}

/// Writes the samples of every target as a TRC file in millimetres, z up, one frame per distinct
/// sample time. Times are seconds from `t0_ns`; `data_rate_hz` is the nominal frame rate.
pub fn write_trc(
    out: &mut impl Write,
    file_name: &str,
    t0_ns: i64,
    data_rate_hz: f64,
    samples: &[PathSample],
) -> io::Result<()> {
    let header = TrcHeader {
        file_name,
        t0_ns,
        data_rate_hz,
        units: Units::Mm,
        axes: Axes::ZUp,
        stamp: None,
    };
    write_trc_with(out, &header, samples)
}

/// Writes the samples of every target as a TRC file as `header` says (units, axes, stamp), one
/// frame per distinct sample time.
pub fn write_trc_with(
    out: &mut impl Write,
    header: &TrcHeader<'_>,
    samples: &[PathSample],
) -> io::Result<()> {
    let TrcHeader {
        file_name,
        t0_ns,
        data_rate_hz,
        units,
        axes,
        stamp,
    } = *header;
    let mut markers: Vec<&str> = Vec::new();
    for s in samples {
        if !markers.contains(&s.target.as_str()) {
            markers.push(&s.target);
        }
    }
    let mut frames: BTreeMap<i64, Vec<Option<[f64; 3]>>> = BTreeMap::new();
    for s in samples {
        let k = markers.iter().position(|m| *m == s.target).unwrap_or(0);
        frames
            .entry(s.t_ns)
            .or_insert_with(|| vec![None; markers.len()])[k] = Some(axes.from_z_up(s.position_m));
    }
    let rate = compact(data_rate_hz, 6);
    // Micrometres either way: 6 decimals of a millimetre, 9 of a metre.
    let per_m = units.per_m();
    let digits = if units == Units::M { 9 } else { 6 };
    write!(out, "PathFileType\t4\t(X/Y/Z)\t{}", tsv_field(file_name))?;
    if let Some(stamp) = stamp {
        // Spaces between its words, no tab or line break: one field.
        write!(out, "\t{}", stamp.line())?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
    )?;
    let n = frames.len();
    writeln!(
        out,
        "{rate}\t{rate}\t{n}\t{}\t{units}\t{rate}\t1\t{n}",
        markers.len()
    )?;
    write!(out, "Frame#\tTime")?;
    for m in &markers {
        write!(out, "\t{}\t\t", tsv_field(m))?;
    }
    writeln!(out)?;
    write!(out, "\t")?;
    for k in 1..=markers.len() {
        write!(out, "\tX{k}\tY{k}\tZ{k}")?;
    }
    writeln!(out)?;
    writeln!(out)?;
    for (i, (t_ns, positions)) in frames.iter().enumerate() {
        write!(out, "{}\t{}", i + 1, ns_to_seconds(t_ns - t0_ns))?;
        for p in positions {
            match p {
                Some(p) => {
                    for v in p {
                        write!(out, "\t{}", compact(v * per_m, digits))?;
                    }
                }
                None => write!(out, "\t\t\t")?,
            }
        }
        writeln!(out)?;
    }
    Ok(())
}

/// Reads a TRC file (tab- or comma-separated).
pub fn read_trc(text: &str) -> Result<Trc, FormatError> {
    let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
    if lines.len() < 5 || !lines[0].starts_with("PathFileType") {
        return Err(FormatError::at(1, "not a TRC file (no PathFileType line)"));
    }
    let sep = if lines[0].contains('\t') { '\t' } else { ',' };
    let cells = |l: &str| -> Vec<String> { l.split(sep).map(|c| c.trim().to_owned()).collect() };
    let keys = cells(lines[1]);
    let values = cells(lines[2]);
    let value = |key: &str| -> Option<&str> {
        keys.iter()
            .position(|k| k == key)
            .and_then(|i| values.get(i))
            .map(String::as_str)
    };
    let data_rate_hz: f64 = value("DataRate")
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| FormatError::at(3, "no DataRate"))?;
    let units = value("Units").unwrap_or("mm").to_owned();
    if unit_in_m(&units).is_none() {
        return Err(FormatError::at(3, format!("unknown Units {units:?}")));
    }
    let names = cells(lines[3]);
    if names.first().map(String::as_str) != Some("Frame#") {
        return Err(FormatError::at(4, "expected Frame#, Time and marker names"));
    }
    let markers: Vec<String> = names
        .iter()
        .skip(2)
        .step_by(3)
        .filter(|n| !n.is_empty())
        .cloned()
        .collect();
    let mut frames = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(5) {
        let n = i + 1;
        let row = cells(line);
        if row.iter().all(String::is_empty) {
            continue;
        }
        let frame: u64 = row[0]
            .parse()
            .map_err(|_| FormatError::at(n, format!("bad frame number {:?}", row[0])))?;
        let t_ns = row
            .get(1)
            .and_then(|c| seconds_to_ns(c))
            .ok_or_else(|| FormatError::at(n, "bad time"))?;
        let mut positions = Vec::with_capacity(markers.len());
        for (k, marker) in markers.iter().enumerate() {
            let get = |a: usize| row.get(2 + 3 * k + a).map(String::as_str).unwrap_or("");
            let xyz = [get(0), get(1), get(2)];
            if xyz.iter().all(|c| c.is_empty()) {
                positions.push(None);
                continue;
            }
            let mut p = [0.0; 3];
            for (a, c) in xyz.iter().enumerate() {
                p[a] = c
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        FormatError::at(n, format!("marker {marker}: bad coordinate {c:?}"))
                    })?;
            }
            positions.push(Some(p));
        }
        frames.push(TrcFrame {
            frame,
            t_ns,
            positions,
        });
    }
    Ok(Trc {
        data_rate_hz,
        units,
        markers,
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const VICON: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/motion/vicon_markers.trc"
    );

    #[test]
    fn reads_the_real_vicon_file() {
        let text = std::fs::read_to_string(VICON).expect("vicon_markers.trc from ../shared/data");
        let trc = read_trc(&text).expect("reads");
        assert_eq!(trc.data_rate_hz, 100.0);
        assert_eq!(trc.units, "mm");
        assert_eq!(trc.markers.len(), 51);
        assert_eq!(trc.markers[0], "ASISl");
        assert_eq!(trc.markers[50], "boite_arriere_gauche");
        // The header says 652 frames; this copy of the file holds the first ones only.
        assert_eq!(trc.frames.len(), text.lines().count() - 6);
        assert_eq!(trc.frames[1].frame, 2);
        assert_eq!(trc.frames[1].t_ns, 10_000_000);
        let wrist = trc.samples(Some("WRIST")).expect("WRIST");
        assert!(!wrist.is_empty());
        let first = trc.samples(None).expect("first marker");
        for (got, want) in first[0]
            .position_m
            .iter()
            .zip([0.7337041, 0.0809832, 0.1918668])
        {
            assert!((got - want).abs() < 1e-12);
        }
        assert!(trc.samples(Some("nose")).is_err());
    }

    #[test]
    fn writes_then_parses() {
        let mut samples = Vec::new();
        for i in 0..5i64 {
            let t = 1_000_000_000 + i * 33_333_333;
            samples.push(PathSample::at(t, "blue", [0.1 * i as f64, 0.2, 1.5]));
            if i != 2 {
                samples.push(PathSample::at(t, "red", [-0.1, 0.001 * i as f64, 1.0]));
            }
        }
        let mut out = Vec::new();
        write_trc(&mut out, "session-1.trc", 1_000_000_000, 30.0, &samples).expect("writes");
        let text = String::from_utf8(out).expect("utf8");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "PathFileType\t4\t(X/Y/Z)\tsession-1.trc");
        assert_eq!(lines[2], "30\t30\t5\t2\tmm\t30\t1\t5");
        assert_eq!(lines[3], "Frame#\tTime\tblue\t\t\tred\t\t");
        assert_eq!(lines[4], "\t\tX1\tY1\tZ1\tX2\tY2\tZ2");
        assert_eq!(lines[8], "3\t0.066666666\t200\t200\t1500\t\t\t");
        let trc = read_trc(&text).expect("parses");
        assert_eq!(trc.markers, ["blue", "red"]);
        assert_eq!(trc.frames.len(), 5);
        assert_eq!(trc.frames[2].positions[1], None);
        let red = trc.samples(Some("red")).expect("red");
        assert_eq!(red.len(), 4);
        let blue = trc.samples(Some("blue")).expect("blue");
        for (a, b) in samples.iter().filter(|s| s.target == "blue").zip(&blue) {
            assert_eq!(a.t_ns - 1_000_000_000, b.t_ns);
            for k in 0..3 {
                assert!((a.position_m[k] - b.position_m[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn hostile_marker_names_cannot_forge_rows_columns_or_formulas() {
        let samples: Vec<PathSample> = ["=HYPERLINK(\"x\")", "a\tb\nFrame#", "@SUM(1)"]
            .iter()
            .map(|name| PathSample::at(1_000_000_000, name, [0.1, 0.2, 0.3]))
            .collect();
        let mut out = Vec::new();
        write_trc(&mut out, "s\nx.trc", 0, 30.0, &samples).expect("write");
        let text = String::from_utf8(out).expect("utf-8");
        let lines: Vec<&str> = text.lines().collect();
        // The header's five lines, the blank line, one frame.
        assert_eq!(lines.len(), 7, "{text}");
        assert_eq!(lines[0], "PathFileType\t4\t(X/Y/Z)\ts_x.trc");
        let names: Vec<&str> = lines[3].split('\t').filter(|c| !c.is_empty()).collect();
        assert_eq!(
            names,
            [
                "Frame#",
                "Time",
                "_=HYPERLINK(\"x\")",
                "a_b_Frame#",
                "_@SUM(1)"
            ]
        );
        let back = read_trc(&text).expect("reads back");
        assert_eq!(back.markers.len(), 3);
    }
}
