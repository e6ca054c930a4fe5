//! The fused path as CSV, with the stable columns of DESIGN.md §7.
//!
//! `t_s` is seconds from the session start; `views` lists the cameras that saw the target,
//! separated by `;` (empty when predicted); quaternion cells are empty without orientation.

use std::io::{self, Write};

use crate::text::seconds_to_ns;
use crate::{FormatError, PathSample};

/// The header line, without its newline.
pub const PATH_CSV_HEADER: &str =
    "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted";

/// Writes the header and one line per sample.
pub fn write_path_csv(
    out: &mut impl Write,
    session_start_ns: i64,
    samples: &[PathSample],
) -> io::Result<()> {
    writeln!(out, "{PATH_CSV_HEADER}")?;
    for s in samples {
        let t_s = (s.t_ns - session_start_ns) as f64 * 1e-9;
        write!(
            out,
            "{t_s:.6},{},{:.6},{:.6},{:.6},",
            s.target, s.position_m[0], s.position_m[1], s.position_m[2]
        )?;
        match s.orientation {
            Some([w, x, y, z]) => write!(out, "{w:.6},{x:.6},{y:.6},{z:.6},")?,
            None => write!(out, ",,,,")?,
        }
        writeln!(
            out,
            "{:.4},{},{:.6},{}",
            s.speed_mps,
            s.views.join(";"),
            s.residual_m,
            u8::from(s.predicted)
        )?;
    }
    Ok(())
}

/// Reads a path CSV written by [`write_path_csv`] (or edited in a spreadsheet that kept the
/// columns). Times become ns from the session start, the only time base the file holds.
pub fn read_path_csv(text: &str) -> Result<Vec<PathSample>, FormatError> {
    let mut lines = text.lines().enumerate();
    let header = lines
        .next()
        .map(|(_, l)| l.trim_start_matches('\u{feff}').trim())
        .ok_or_else(|| FormatError::Invalid("empty CSV".into()))?;
    if header != PATH_CSV_HEADER {
        return Err(FormatError::at(
            1,
            format!("expected the header {PATH_CSV_HEADER}"),
        ));
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != 13 {
            return Err(FormatError::at(
                i + 1,
                format!("{} cells, expected 13", cells.len()),
            ));
        }
        let num = |k: usize| -> Result<f64, FormatError> {
            cells[k]
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    FormatError::at(
                        i + 1,
                        format!("cell {} is not a number: {:?}", k + 1, cells[k]),
                    )
                })
        };
        let t_ns = seconds_to_ns(cells[0])
            .ok_or_else(|| FormatError::at(i + 1, format!("bad t_s {:?}", cells[0])))?;
        let orientation = if cells[5..9].iter().all(|c| c.trim().is_empty()) {
            None
        } else {
            Some([num(5)?, num(6)?, num(7)?, num(8)?])
        };
        out.push(PathSample {
            t_ns,
            target: cells[1].to_owned(),
            position_m: [num(2)?, num(3)?, num(4)?],
            orientation,
            speed_mps: if cells[9].is_empty() { 0.0 } else { num(9)? },
            views: cells[10]
                .split(';')
                .filter(|v| !v.is_empty())
                .map(str::to_owned)
                .collect(),
            residual_m: if cells[11].is_empty() { 0.0 } else { num(11)? },
            predicted: matches!(cells[12].trim(), "1" | "true"),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_what_it_writes() {
        let mut s = PathSample::at(2_000_000_000, "blue", [0.1, 0.2, 0.3]);
        s.views = vec!["cam1".into()];
        s.orientation = Some([1.0, 0.0, 0.0, 0.0]);
        let mut out = Vec::new();
        write_path_csv(&mut out, 1_000_000_000, std::slice::from_ref(&s)).expect("writes");
        let back = read_path_csv(std::str::from_utf8(&out).expect("utf8")).expect("reads");
        s.t_ns = 1_000_000_000;
        assert_eq!(back, vec![s]);
        assert!(read_path_csv("a,b\n").is_err());
        let bad = format!("{PATH_CSV_HEADER}\n0.1,blue,x,0,0,,,,,0,,0,0\n");
        assert_eq!(
            read_path_csv(&bad),
            Err(FormatError::at(2, "cell 3 is not a number: \"x\""))
        );
    }

    #[test]
    fn writes_documented_columns() {
        let samples = vec![
            PathSample {
                t_ns: 1_500_000_000,
                target: "blue".into(),
                position_m: [0.1, -0.2, 1.25],
                orientation: None,
                speed_mps: 0.5,
                views: vec!["cam1".into(), "cam2".into()],
                residual_m: 0.0012,
                predicted: false,
            },
            PathSample {
                t_ns: 1_533_333_333,
                target: "tool".into(),
                position_m: [0.0, 0.0, 1.0],
                orientation: Some([1.0, 0.0, 0.0, 0.0]),
                speed_mps: 0.0,
                views: vec![],
                residual_m: 0.0,
                predicted: true,
            },
        ];
        let mut out = Vec::new();
        write_path_csv(&mut out, 1_000_000_000, &samples).expect("writes");
        let text = String::from_utf8(out).expect("utf8");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], PATH_CSV_HEADER);
        assert_eq!(
            lines[1],
            "0.500000,blue,0.100000,-0.200000,1.250000,,,,,0.5000,cam1;cam2,0.001200,0"
        );
        assert_eq!(
            lines[2],
            "0.533333,tool,0.000000,0.000000,1.000000,1.000000,0.000000,0.000000,0.000000,0.0000,,0.000000,1"
        );
        for l in &lines {
            assert_eq!(l.split(',').count(), 13, "{l}");
        }
    }
}
