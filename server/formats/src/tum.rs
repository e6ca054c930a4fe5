//! TUM trajectories, as read by the evo tools: one `timestamp tx ty tz qx qy qz qw` line per
//! pose (seconds, metres, Hamilton quaternion with w last), `#` comment lines.

use std::io::{self, Write};

use crate::stamp::Stamp;
use crate::text::{ns_to_seconds, seconds_to_ns};
use crate::{FormatError, PathSample};

/// The target name given to poses read from a TUM file.
pub const TUM_TARGET: &str = "pose";

/// Writes one line per sample; timestamps are seconds since the Unix epoch with nine decimals
/// (exact ns). A sample without orientation gets the identity quaternion, since evo needs one.
pub fn write_tum(out: &mut impl Write, samples: &[PathSample]) -> io::Result<()> {
    write_tum_with(out, samples, None)
}

/// [`write_tum`] with the stamp in `#` lines after the column line (evo skips them): its
/// `key=value` line ([`Stamp::line`]) and the same in words.
pub fn write_tum_with(
    out: &mut impl Write,
    samples: &[PathSample],
    stamp: Option<&Stamp>,
) -> io::Result<()> {
    writeln!(out, "# boothcap trajectory: timestamp tx ty tz qx qy qz qw")?;
    if let Some(stamp) = stamp {
        writeln!(out, "# {}", stamp.line())?;
        writeln!(out, "# {}", stamp.words())?;
    }
    for s in samples {
        let [x, y, z] = s.position_m;
        let [qw, qx, qy, qz] = s.orientation.unwrap_or([1.0, 0.0, 0.0, 0.0]);
        writeln!(
            out,
            "{} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}",
            ns_to_seconds(s.t_ns)
        )?;
    }
    Ok(())
}

/// Reads a TUM file; timestamps are kept exactly (decimal to ns).
pub fn read_tum(text: &str) -> Result<Vec<PathSample>, FormatError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        // evo also accepts commas between the columns.
        let cells: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|c| !c.is_empty())
            .collect();
        if cells.len() != 8 {
            return Err(FormatError::at(
                n,
                format!("{} columns, expected 8", cells.len()),
            ));
        }
        let t_ns = seconds_to_ns(cells[0])
            .ok_or_else(|| FormatError::at(n, format!("bad timestamp {:?}", cells[0])))?;
        let mut v = [0.0; 7];
        for (k, c) in cells[1..].iter().enumerate() {
            v[k] = c
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| FormatError::at(n, format!("bad number {c:?}")))?;
        }
        let mut s = PathSample::at(t_ns, TUM_TARGET, [v[0], v[1], v[2]]);
        s.orientation = Some([v[6], v[3], v[4], v[5]]);
        out.push(s);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FR1: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/motion/tum_fr1_xyz_groundtruth.txt"
    );

    #[test]
    fn reads_the_real_ground_truth() {
        let text = std::fs::read_to_string(FR1).expect("tum_fr1_xyz_groundtruth.txt");
        let poses = read_tum(&text).expect("reads");
        let data_lines = text
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .count();
        assert_eq!(poses.len(), data_lines);
        assert_eq!(poses.len(), 3000);
        assert_eq!(poses[0].t_ns, 1_305_031_098_665_900_000);
        assert_eq!(poses[0].position_m, [1.3563, 0.6305, 1.6380]);
        assert_eq!(
            poses[0].orientation,
            Some([-0.3986, 0.6132, 0.5962, -0.3311])
        );
        assert!(poses.windows(2).all(|w| w[0].t_ns < w[1].t_ns));
    }

    #[test]
    fn round_trips_and_reports_bad_lines() {
        let mut s = PathSample::at(1_305_031_098_665_900_001, TUM_TARGET, [1.0, -2.0, 0.5]);
        s.orientation = Some([0.5, 0.5, -0.5, 0.5]);
        let mut out = Vec::new();
        write_tum(&mut out, std::slice::from_ref(&s)).expect("writes");
        let text = String::from_utf8(out).expect("utf8");
        assert_eq!(read_tum(&text).expect("reads"), vec![s]);
        assert_eq!(
            read_tum("1 2 3\n"),
            Err(FormatError::at(1, "3 columns, expected 8"))
        );
        assert_eq!(
            read_tum("# c\n1 2 3 4 5 6 7 nan\n"),
            Err(FormatError::at(2, "bad number \"nan\""))
        );
    }
}
