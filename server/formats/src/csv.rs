//! The fused path as CSV, with the stable columns of DESIGN.md §7.
//!
//! `t_s` is seconds from the session start; `views` lists the cameras that saw the target,
//! separated by `;` (empty when predicted); quaternion cells are empty without orientation.

use std::io::{self, Write};

use crate::PathSample;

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

#[cfg(test)]
mod tests {
    use super::*;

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
