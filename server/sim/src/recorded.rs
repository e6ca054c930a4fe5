//! Real motion to drive a simulated marker: parsers for a Vicon TRC marker file and a TUM
//! trajectory, and a looped [`Motion::Samples`] built from them, re-centred into the work volume.
//!
//! The parsers take the file's text (the caller reads the file), so this crate stays free of IO.

use crate::SimError;
use crate::motion::Motion;
use boothcap_geometry::math::{Point3, Vector3};

/// The hand marker of `vicon_markers.trc` (pyomeca test data) that drives the gun.
pub const TRC_HAND_MARKER: &str = "WRIST";

/// A timed position: nanoseconds since the recording's first sample, booth-like frame metres.
pub type TimedPoint = (i64, Point3<f64>);

fn parse_error(what: &str, line: usize, reason: impl Into<String>) -> SimError {
    SimError::Parse {
        what: what.to_owned(),
        line,
        reason: reason.into(),
    }
}

/// Splits a TRC line: the standard is tab-separated, some writers use commas.
fn trc_fields(line: &str) -> Vec<&str> {
    let sep = if line.contains('\t') { '\t' } else { ',' };
    line.trim_end_matches(['\r', '\n'])
        .split(sep)
        .map(str::trim)
        .collect()
}

/// The track of marker `marker` in a TRC file (5 header lines: path, the names of the rate
/// fields, their values with `Units` in mm or m, the marker names every three columns from the
/// third, and the X/Y/Z labels; then `Frame#, Time, X1, Y1, Z1, ...`), in metres, with times
/// relative to the first frame. Frames where the marker is missing (empty fields) are skipped.
pub fn parse_trc_marker(text: &str, marker: &str) -> Result<Vec<TimedPoint>, SimError> {
    const WHAT: &str = "TRC";
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() < 5 {
        return Err(parse_error(WHAT, lines.len(), "fewer than 5 header lines"));
    }
    let keys = trc_fields(lines[1]);
    let values = trc_fields(lines[2]);
    let units = keys
        .iter()
        .position(|k| k.eq_ignore_ascii_case("Units"))
        .and_then(|i| values.get(i))
        .ok_or_else(|| parse_error(WHAT, 3, "no Units field"))?;
    let metres_per_unit = match units.to_ascii_lowercase().as_str() {
        "mm" => 1e-3,
        "cm" => 1e-2,
        "m" => 1.0,
        other => return Err(parse_error(WHAT, 3, format!("unknown units {other:?}"))),
    };
    let names = trc_fields(lines[3]);
    let column = names
        .iter()
        .position(|n| *n == marker)
        .filter(|&c| c >= 2)
        .ok_or_else(|| {
            let known: Vec<&str> = names
                .iter()
                .skip(2)
                .copied()
                .filter(|n| !n.is_empty())
                .collect();
            parse_error(
                WHAT,
                4,
                format!("no marker {marker:?}; markers: {}", known.join(", ")),
            )
        })?;
    let mut out: Vec<TimedPoint> = Vec::new();
    let mut t0_s = None;
    for (index, line) in lines.iter().enumerate().skip(5) {
        let fields = trc_fields(line);
        // Blank separator lines (all fields empty) carry no frame.
        if fields.first().is_none_or(|f| f.is_empty()) {
            continue;
        }
        let line_no = index + 1;
        let number = |i: usize| -> Result<Option<f64>, SimError> {
            match fields.get(i).copied() {
                None | Some("") => Ok(None),
                Some(f) => f
                    .parse::<f64>()
                    .map(Some)
                    .map_err(|_| parse_error(WHAT, line_no, format!("not a number: {f:?}"))),
            }
        };
        let t_s = number(1)?.ok_or_else(|| parse_error(WHAT, line_no, "no time"))?;
        let (Some(x), Some(y), Some(z)) =
            (number(column)?, number(column + 1)?, number(column + 2)?)
        else {
            continue;
        };
        let t0 = *t0_s.get_or_insert(t_s);
        let t_ns = ((t_s - t0) * 1e9).round() as i64;
        if out.last().is_some_and(|(last, _)| t_ns <= *last) {
            return Err(parse_error(WHAT, line_no, "times must increase"));
        }
        out.push((t_ns, Point3::new(x, y, z) * metres_per_unit));
    }
    if out.len() < 2 {
        return Err(parse_error(
            WHAT,
            lines.len(),
            format!("fewer than two frames with marker {marker:?}"),
        ));
    }
    Ok(out)
}

/// The positions of a TUM trajectory (`timestamp tx ty tz qx qy qz qw` per line, `#` comments,
/// timestamps in seconds, positions in metres), with times relative to the first pose.
pub fn parse_tum_positions(text: &str) -> Result<Vec<TimedPoint>, SimError> {
    const WHAT: &str = "TUM trajectory";
    let mut out: Vec<TimedPoint> = Vec::new();
    let mut t0_s = None;
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let line_no = index + 1;
        let numbers: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let numbers =
            numbers.map_err(|_| parse_error(WHAT, line_no, format!("not numbers: {line:?}")))?;
        if numbers.len() != 8 {
            return Err(parse_error(
                WHAT,
                line_no,
                format!("expected 8 fields, got {}", numbers.len()),
            ));
        }
        let t0 = *t0_s.get_or_insert(numbers[0]);
        let t_ns = ((numbers[0] - t0) * 1e9).round() as i64;
        if out.last().is_some_and(|(last, _)| t_ns <= *last) {
            return Err(parse_error(WHAT, line_no, "timestamps must increase"));
        }
        out.push((t_ns, Point3::new(numbers[1], numbers[2], numbers[3])));
    }
    if out.len() < 2 {
        return Err(parse_error(WHAT, 0, "fewer than two poses"));
    }
    Ok(out)
}

/// A looped [`Motion::Samples`] from a recording: moved so the centre of its bounding box is
/// at `centre_m`, and played forwards then backwards so the loop has no jump where it closes
/// (the reversed half is as plausible a human motion as the forward one).
pub fn looped_samples(samples: &[TimedPoint], centre_m: Point3<f64>) -> Motion {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for (_, p) in samples {
        lo = lo.inf(&p.coords);
        hi = hi.sup(&p.coords);
    }
    let shift = centre_m.coords - (lo + hi) / 2.0;
    let Some(&(t_last, _)) = samples.last() else {
        return Motion::Static {
            position_m: centre_m,
        };
    };
    let mut t_ns = Vec::with_capacity(2 * samples.len());
    let mut positions_m = Vec::with_capacity(2 * samples.len());
    for (t, p) in samples {
        t_ns.push(*t);
        positions_m.push(p + shift);
    }
    // Backwards: the sample at time t comes again at 2·t_last − t; skip both ends, which the
    // forward half and the loop's wrap already visit.
    for (t, p) in samples.iter().rev().skip(1) {
        if *t == samples[0].0 {
            break;
        }
        t_ns.push(2 * t_last - t);
        positions_m.push(p + shift);
    }
    let period_ns = 2 * t_last - samples[0].0;
    Motion::Samples {
        t_ns,
        positions_m,
        period_ns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shared real data, or `None` (with a message) where it is not checked out.
    fn real_file(name: &str) -> Option<String> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/motion")
            .join(name);
        match std::fs::read_to_string(&path) {
            Ok(text) => Some(text),
            Err(e) => {
                eprintln!("skipping: {} not readable ({e})", path.display());
                None
            }
        }
    }

    const TRC: &str = "PathFileType\t4\t(X/Y/Z)\tx.trc\n\
DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n\
100\t100\t3\t2\tmm\n\
Frame#\tTime\tA\t\t\tHAND\t\t\n\
\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\
\n\
1\t0.00\t1\t2\t3\t1000\t2000\t3000\n\
2\t0.01\t1\t2\t3\t\t\t\n\
3\t0.02\t1\t2\t3\t1010\t2000\t3000\n";

    #[test]
    fn trc_parses_named_marker_in_metres_skipping_gaps() {
        let track = parse_trc_marker(TRC, "HAND").expect("parse");
        assert_eq!(track.len(), 2);
        assert_eq!(track[0], (0, Point3::new(1.0, 2.0, 3.0)));
        assert_eq!(track[1].0, 20_000_000);
        assert!((track[1].1.x - 1.01).abs() < 1e-12);
        let err = parse_trc_marker(TRC, "FOOT").expect_err("no such marker");
        assert!(err.to_string().contains("A, HAND"), "{err}");
        assert!(parse_trc_marker("nonsense", "HAND").is_err());
        assert!(parse_trc_marker(&TRC.replace("\tmm", "\tinch"), "HAND").is_err());
    }

    #[test]
    fn tum_parses_positions_and_rejects_bad_lines() {
        let text = "# comment\n1.5 1 2 3 0 0 0 1\n1.51 1.1 2 3 0 0 0 1\n";
        let track = parse_tum_positions(text).expect("parse");
        assert_eq!(track.len(), 2);
        assert_eq!(track[1].0, 10_000_000);
        assert_eq!(track[1].1, Point3::new(1.1, 2.0, 3.0));
        assert!(parse_tum_positions("1 2 3\n4 5 6\n").is_err());
        assert!(parse_tum_positions("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n").is_err());
    }

    #[test]
    fn looped_samples_are_continuous_and_centred() {
        let track = vec![
            (0, Point3::new(0.0, 0.0, 0.0)),
            (10, Point3::new(1.0, 0.0, 0.0)),
            (20, Point3::new(2.0, 2.0, 0.0)),
        ];
        let centre = Point3::new(0.0, 0.0, 1.2);
        let m = looped_samples(&track, centre);
        assert_eq!(m.period_ns(), Some(40));
        assert_eq!(m.position_at(0), Point3::new(-1.0, -1.0, 1.2));
        assert_eq!(m.position_at(20), Point3::new(1.0, 1.0, 1.2));
        assert_eq!(m.position_at(30), Point3::new(0.0, -1.0, 1.2));
        assert_eq!(m.position_at(35), Point3::new(-0.5, -1.0, 1.2));
        assert_eq!(m.position_at(40), m.position_at(0));
        assert_eq!(m.position_at(-5), m.position_at(35));
        assert!((m.velocity_at(5) - Vector3::new(1e8, 0.0, 0.0)).norm() < 1e-3);
    }

    #[test]
    fn real_vicon_hand_marker_drives_the_gun() {
        let Some(text) = real_file("vicon_markers.trc") else {
            return;
        };
        let track = parse_trc_marker(&text, TRC_HAND_MARKER).expect("parse real TRC");
        // The shipped file holds 93 frames at 100 Hz (its header says 652).
        assert!(track.len() >= 90, "{} frames", track.len());
        assert_eq!(track[1].0, 10_000_000);
        let centre = Point3::new(0.0, 0.0, 1.2);
        let m = looped_samples(&track, centre);
        let period = m.period_ns().expect("periodic");
        let mut max_speed = 0.0f64;
        for k in 0..200 {
            let t = 1_700_000_000_000_000_000 + k * period / 200;
            let p = m.position_at(t);
            assert!((p - centre).abs().max() < 0.3, "{p:?}");
            max_speed = max_speed.max(m.speed_mps_at(t));
        }
        // Real hand speeds: moving, but well under 3 m/s.
        assert!(max_speed > 0.05 && max_speed < 3.0, "{max_speed}");
    }

    #[test]
    fn real_tum_hand_held_motion() {
        let Some(text) = real_file("tum_fr1_xyz_groundtruth.txt") else {
            return;
        };
        let track = parse_tum_positions(&text).expect("parse real TUM");
        assert_eq!(track.len(), 3000);
        let span_s = track.last().expect("poses").0 as f64 * 1e-9;
        assert!((29.0..31.0).contains(&span_s), "{span_s}");
        let centre = Point3::new(0.0, 0.0, 1.2);
        let m = looped_samples(&track, centre);
        let p = m.position_at(0);
        assert!((p - centre).norm() < 0.5);
    }
}
