//! The fused path as CSV, with the stable columns of DESIGN.md §7.
//!
//! `t_s` is seconds from the session start; `views` lists the cameras that saw the target,
//! separated by `;` (empty when predicted); quaternion cells are empty without orientation.
//! `GET /api/sessions/{id}/path.csv` writes DESIGN's thirteen columns ([`PathCsvColumns::Stable`]);
//! the CSV export appends `t_unix_s`, the same instant in seconds since the Unix epoch (UTC,
//! exact ns; [`PathCsvColumns::WithUnixTime`]), and, when its session has a mesh, the gun's
//! stand-off and angle to it ([`PATH_CSV_SPRAY_COLUMNS`], [`write_path_csv_spray`]), so readers
//! of the first thirteen keep working.

use std::io::{self, Write};

use crate::text::seconds_to_ns;
use crate::{FormatError, PathSample};

/// The stable header line of DESIGN.md (`path.csv`), without its newline.
pub const PATH_CSV_HEADER: &str =
    "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted";

/// The CSV export's header: the stable one and `t_unix_s`.
pub const PATH_CSV_HEADER_UNIX: &str =
    "t_s,target,x_m,y_m,z_m,qw,qx,qy,qz,speed_mps,views,residual_m,predicted,t_unix_s";

/// The columns the CSV export adds last when its session has a mesh: the gun's stand-off along
/// its spray axis to the surface (metres) and the axis's angle to the surface normal (degrees),
/// empty for samples without orientation or whose axis misses the mesh.
pub const PATH_CSV_SPRAY_COLUMNS: &str = "stand_off_m,angle_to_normal_deg";

/// Which columns [`write_path_csv`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PathCsvColumns {
    /// DESIGN.md's thirteen (`path.csv`).
    Stable,
    /// Those and `t_unix_s` (the CSV export).
    WithUnixTime,
}

/// Writes the header and one line per sample.
///
/// Lines are built in a buffer with [`push_fixed`] (the bytes of `format!("{v:.6}")` without the
/// formatting machinery) and written in blocks of about 64 KiB: a one-hour session is 108,000
/// lines.
pub fn write_path_csv(
    out: &mut impl Write,
    session_start_ns: i64,
    samples: &[PathSample],
    columns: PathCsvColumns,
) -> io::Result<()> {
    write_rows(out, session_start_ns, samples, columns, None)
}

/// [`write_path_csv`] with the [`PATH_CSV_SPRAY_COLUMNS`] last: `spray` has one
/// `(stand_off_m, angle_to_normal_deg)` or `None` per sample.
pub fn write_path_csv_spray(
    out: &mut impl Write,
    session_start_ns: i64,
    samples: &[PathSample],
    columns: PathCsvColumns,
    spray: &[Option<(f64, f64)>],
) -> io::Result<()> {
    if spray.len() != samples.len() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} samples but {} spray cells", samples.len(), spray.len()),
        ));
    }
    write_rows(out, session_start_ns, samples, columns, Some(spray))
}

fn write_rows(
    out: &mut impl Write,
    session_start_ns: i64,
    samples: &[PathSample],
    columns: PathCsvColumns,
    spray: Option<&[Option<(f64, f64)>]>,
) -> io::Result<()> {
    const BLOCK_BYTES: usize = 64 * 1024;
    let unix_time = columns == PathCsvColumns::WithUnixTime;
    let header = match columns {
        PathCsvColumns::Stable => PATH_CSV_HEADER,
        PathCsvColumns::WithUnixTime => PATH_CSV_HEADER_UNIX,
    };
    let mut buf: Vec<u8> = Vec::with_capacity(BLOCK_BYTES + 512);
    buf.extend_from_slice(header.as_bytes());
    if spray.is_some() {
        buf.push(b',');
        buf.extend_from_slice(PATH_CSV_SPRAY_COLUMNS.as_bytes());
    }
    buf.push(b'\n');
    for (k, s) in samples.iter().enumerate() {
        let t_s = (s.t_ns - session_start_ns) as f64 * 1e-9;
        push_fixed(&mut buf, t_s, 6);
        buf.push(b',');
        buf.extend_from_slice(crate::text::csv_cell(&s.target).as_bytes());
        for v in s.position_m {
            buf.push(b',');
            push_fixed(&mut buf, v, 6);
        }
        buf.push(b',');
        match s.orientation {
            Some(q) => {
                for v in q {
                    push_fixed(&mut buf, v, 6);
                    buf.push(b',');
                }
            }
            None => buf.extend_from_slice(b",,,,"),
        }
        push_fixed(&mut buf, s.speed_mps, 4);
        buf.push(b',');
        let views = s.views.join(";");
        buf.extend_from_slice(crate::text::csv_cell(&views).as_bytes());
        buf.push(b',');
        push_fixed(&mut buf, s.residual_m, 6);
        buf.extend_from_slice(if s.predicted { b",1" } else { b",0" });
        if unix_time {
            buf.push(b',');
            // Integer arithmetic: an f64 of epoch seconds keeps only about a microsecond.
            push_ns_as_seconds(&mut buf, s.t_ns);
        }
        match spray.map(|cells| cells[k]) {
            Some(Some((stand_off_m, angle_deg))) => {
                buf.push(b',');
                push_fixed(&mut buf, stand_off_m, 6);
                buf.push(b',');
                push_fixed(&mut buf, angle_deg, 3);
            }
            Some(None) => buf.extend_from_slice(b",,"),
            None => {}
        }
        buf.push(b'\n');
        if buf.len() >= BLOCK_BYTES {
            out.write_all(&buf)?;
            buf.clear();
        }
    }
    out.write_all(&buf)
}

/// Appends `v` with `decimals` digits after the point (at most 9), byte for byte what
/// `format!("{v:.decimals$}")` writes: the exact binary value rounded half to even, a `-` for
/// every negative value (also -0 and those that round to zero). Integer arithmetic on the
/// float's bits instead of the general formatter, which cost more per line than everything else
/// in a CSV export; NaN, infinities and magnitudes of 2^60 or more go to the formatter.
pub fn push_fixed(out: &mut Vec<u8>, v: f64, decimals: u32) {
    let decimals = decimals.min(9);
    let scale = 10u64.pow(decimals);
    let bits = v.to_bits();
    let negative = bits >> 63 == 1;
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let fraction = bits & ((1u64 << 52) - 1);
    // v = mantissa * 2^exponent.
    let (mantissa, exponent) = match biased {
        0 => (fraction, -1074),
        _ => (fraction | (1u64 << 52), biased - 1075),
    };
    if biased == 0x7ff || exponent > 7 {
        // Not finite, or at least 2^60: rare enough for the general formatter.
        let _ = write!(out, "{v:.prec$}", prec = decimals as usize);
        return;
    }
    // v * 10^decimals, exactly, rounded half to even: below 2^53 * 10^9 * 2^7 < 2^127.
    let scaled = u128::from(mantissa) * u128::from(scale);
    let rounded = if exponent >= 0 {
        scaled << exponent
    } else {
        let shift = (-exponent) as u32;
        if shift >= 127 {
            // Under 2^-74: nothing survives the rounding, and no tie is possible.
            0
        } else {
            let q = scaled >> shift;
            let r = scaled & ((1u128 << shift) - 1);
            let half = 1u128 << (shift - 1);
            if r > half || (r == half && q & 1 == 1) {
                q + 1
            } else {
                q
            }
        }
    };
    if negative {
        out.push(b'-');
    }
    let whole = rounded / u128::from(scale);
    let part = (rounded % u128::from(scale)) as u64;
    push_digits(out, whole);
    if decimals > 0 {
        out.push(b'.');
        let mut digits = [b'0'; 9];
        let mut p = part;
        for d in digits[..decimals as usize].iter_mut().rev() {
            *d = b'0' + (p % 10) as u8;
            p /= 10;
        }
        out.extend_from_slice(&digits[..decimals as usize]);
    }
}

/// Appends ns as seconds with nine decimals, exactly (the bytes of `text::ns_to_seconds`).
fn push_ns_as_seconds(out: &mut Vec<u8>, t_ns: i64) {
    if t_ns < 0 {
        out.push(b'-');
    }
    let a = t_ns.unsigned_abs();
    push_digits(out, u128::from(a / 1_000_000_000));
    out.push(b'.');
    let mut digits = [b'0'; 9];
    let mut p = a % 1_000_000_000;
    for d in digits.iter_mut().rev() {
        *d = b'0' + (p % 10) as u8;
        p /= 10;
    }
    out.extend_from_slice(&digits);
}

/// Appends the decimal digits of `n`.
fn push_digits(out: &mut Vec<u8>, mut n: u128) {
    let mut digits = [0u8; 40];
    let mut i = digits.len();
    loop {
        i -= 1;
        digits[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    out.extend_from_slice(&digits[i..]);
}

/// Reads a path CSV written by [`write_path_csv`] (or edited in a spreadsheet that kept the
/// columns). Times are ns since the Unix epoch from `t_unix_s`, or ns from the session start
/// (`t_s`) in a file from before that column; [`csv_has_unix_time`] tells which.
pub fn read_path_csv(text: &str) -> Result<Vec<PathSample>, FormatError> {
    let mut lines = text.lines().enumerate();
    let header = lines
        .next()
        .map(|(_, l)| l.trim_start_matches('\u{feff}').trim())
        .ok_or_else(|| FormatError::Invalid("empty CSV".into()))?;
    // The spray columns of a session with a mesh are read past (they are derived).
    let spray_header = format!("{PATH_CSV_HEADER_UNIX},{PATH_CSV_SPRAY_COLUMNS}");
    let columns = if header == PATH_CSV_HEADER_UNIX {
        14
    } else if header == PATH_CSV_HEADER {
        13
    } else if header == spray_header {
        16
    } else {
        return Err(FormatError::at(
            1,
            format!("expected the header {PATH_CSV_HEADER} (or with t_unix_s)"),
        ));
    };
    let mut out = Vec::new();
    for (i, line) in lines {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != columns {
            return Err(FormatError::at(
                i + 1,
                format!("{} cells, expected {columns}", cells.len()),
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
        let t_ns = if columns >= 14 {
            seconds_to_ns(cells[13])
                .ok_or_else(|| FormatError::at(i + 1, format!("bad t_unix_s {:?}", cells[13])))?
        } else {
            seconds_to_ns(cells[0])
                .ok_or_else(|| FormatError::at(i + 1, format!("bad t_s {:?}", cells[0])))?
        };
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

/// Whether a path CSV has the `t_unix_s` column, so [`read_path_csv`]'s times are since the
/// Unix epoch rather than from the session start.
pub fn csv_has_unix_time(text: &str) -> bool {
    text.lines().next().is_some_and(|l| {
        l.trim_start_matches('\u{feff}')
            .trim()
            .starts_with(PATH_CSV_HEADER_UNIX)
    })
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
        let one = std::slice::from_ref(&s);
        write_path_csv(&mut out, 1_000_000_000, one, PathCsvColumns::WithUnixTime).expect("writes");
        let text = std::str::from_utf8(&out).expect("utf8");
        assert!(csv_has_unix_time(text));
        let back = read_path_csv(text).expect("reads");
        assert_eq!(back, vec![s.clone()]);
        // The stable columns (path.csv): times from the session start.
        let mut stable = Vec::new();
        write_path_csv(&mut stable, 1_000_000_000, one, PathCsvColumns::Stable).expect("writes");
        let stable = std::str::from_utf8(&stable).expect("utf8");
        assert!(!csv_has_unix_time(stable));
        s.t_ns = 1_000_000_000;
        assert_eq!(read_path_csv(stable).expect("reads"), vec![s]);
        assert!(read_path_csv("a,b\n").is_err());
        let short = format!("{PATH_CSV_HEADER_UNIX}\n0.1,blue,0,0,0,,,,,0,,0,0\n");
        assert_eq!(
            read_path_csv(&short),
            Err(FormatError::at(2, "13 cells, expected 14"))
        );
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
        for (columns, header, unix) in [
            (PathCsvColumns::Stable, PATH_CSV_HEADER, ["", ""]),
            (
                PathCsvColumns::WithUnixTime,
                PATH_CSV_HEADER_UNIX,
                [",1.500000000", ",1.533333333"],
            ),
        ] {
            let mut out = Vec::new();
            write_path_csv(&mut out, 1_000_000_000, &samples, columns).expect("writes");
            let text = String::from_utf8(out).expect("utf8");
            let lines: Vec<&str> = text.lines().collect();
            assert_eq!(lines[0], header);
            assert_eq!(
                lines[1],
                format!(
                    "0.500000,blue,0.100000,-0.200000,1.250000,,,,,0.5000,cam1;cam2,0.001200,0{}",
                    unix[0]
                )
            );
            assert_eq!(
                lines[2],
                format!(
                    "0.533333,tool,0.000000,0.000000,1.000000,1.000000,0.000000,0.000000,\
                     0.000000,0.0000,,0.000000,1{}",
                    unix[1]
                )
            );
            for l in &lines {
                assert_eq!(l.split(',').count(), header.split(',').count(), "{l}");
            }
        }
    }

    fn fixed(v: f64, decimals: u32) -> String {
        let mut out = Vec::new();
        push_fixed(&mut out, v, decimals);
        String::from_utf8(out).expect("utf8")
    }

    #[test]
    fn fixed_point_is_byte_for_byte_the_formatter() {
        // Exact ties (round half to even), signed zeros, tiny, huge, subnormal, non-finite.
        let cases = [
            0.0,
            -0.0,
            0.0078125,
            0.0234375,
            -0.0078125,
            2.5,
            0.00005,
            0.00015,
            1.0 / 1024.0,
            -1e-9,
            1e-300,
            f64::MIN_POSITIVE / 3.0,
            5e-324,
            0.9999995,
            0.99999949999999,
            9.9999995,
            123_456_789.123_456_79,
            1e15,
            1.152921504606846e18,
            1e19,
            -1e200,
            f64::MAX,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for v in cases {
            for d in [0, 1, 4, 6, 9] {
                assert_eq!(
                    fixed(v, d),
                    format!("{v:.prec$}", prec = d as usize),
                    "{v:e} .{d}"
                );
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn fixed_point_matches_the_formatter_on_any_bits(bits in proptest::num::u64::ANY) {
            let v = f64::from_bits(bits);
            for d in [4, 6] {
                proptest::prop_assert_eq!(fixed(v, d), format!("{v:.prec$}", prec = d as usize));
            }
        }

        #[test]
        fn fixed_point_matches_the_formatter_on_path_values(v in -100.0f64..100.0, k in 0i64..4_000_000) {
            // Positions in metres and seconds from a start, as the CSV has them.
            let t = k as f64 * 33_333_333.0 * 1e-9;
            for x in [v, t, v * 1e-3, (v * 1e6).round() / 1e6, (v * 128.0).round() / 128.0] {
                proptest::prop_assert_eq!(fixed(x, 6), format!("{x:.6}"));
                proptest::prop_assert_eq!(fixed(x, 4), format!("{x:.4}"));
            }
        }
    }

    /// The writer as it was before it formatted numbers itself: the reference for its bytes.
    fn reference_csv(session_start_ns: i64, samples: &[PathSample]) -> Vec<u8> {
        let mut out = Vec::new();
        writeln!(out, "{PATH_CSV_HEADER_UNIX}").expect("write");
        for s in samples {
            let t_s = (s.t_ns - session_start_ns) as f64 * 1e-9;
            write!(
                out,
                "{t_s:.6},{},{:.6},{:.6},{:.6},",
                s.target, s.position_m[0], s.position_m[1], s.position_m[2]
            )
            .expect("write");
            match s.orientation {
                Some([w, x, y, z]) => write!(out, "{w:.6},{x:.6},{y:.6},{z:.6},"),
                None => write!(out, ",,,,"),
            }
            .expect("write");
            writeln!(
                out,
                "{:.4},{},{:.6},{},{}",
                s.speed_mps,
                s.views.join(";"),
                s.residual_m,
                u8::from(s.predicted),
                crate::text::ns_to_seconds(s.t_ns)
            )
            .expect("write");
        }
        out
    }

    #[test]
    fn writes_the_bytes_it_always_wrote() {
        // Enough lines to cross the 64 KiB blocks, times before the start, negative values.
        let samples: Vec<PathSample> = (-50..3000i64)
            .map(|k| {
                let a = k as f64 * 0.731;
                PathSample {
                    t_ns: 1_000_000_000 + k * 33_333_333,
                    target: if k % 2 == 0 { "blue" } else { "gun" }.into(),
                    position_m: [a.sin() * 2.0, -a.cos() * 1e-7, a * 1e3],
                    orientation: (k % 2 == 1).then_some([a.cos(), a.sin(), -0.0, 0.5]),
                    speed_mps: a.abs().sqrt(),
                    views: (0..(k % 4)).map(|i| format!("cam{i}")).collect(),
                    residual_m: (k % 5) as f64 * 0.00025,
                    predicted: k % 3 == 0,
                }
            })
            .collect();
        let mut out = Vec::new();
        write_path_csv(
            &mut out,
            1_000_000_000,
            &samples,
            PathCsvColumns::WithUnixTime,
        )
        .expect("writes");
        assert!(out.len() > 200_000, "{} bytes", out.len());
        assert!(out == reference_csv(1_000_000_000, &samples));
    }

    #[test]
    fn the_spray_columns_follow_the_others_and_read_back() {
        let mut a = PathSample::at(1_500_000_000, "gun", [1.0, 2.0, 3.0]);
        a.orientation = Some([1.0, 0.0, 0.0, 0.0]);
        let b = PathSample::at(1_600_000_000, "blue", [1.0, 2.0, 3.0]);
        let mut out = Vec::new();
        write_path_csv_spray(
            &mut out,
            1_000_000_000,
            &[a.clone(), b.clone()],
            PathCsvColumns::WithUnixTime,
            &[Some((0.25, 12.5)), None],
        )
        .expect("csv");
        let text = String::from_utf8(out).expect("utf8");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            format!("{PATH_CSV_HEADER_UNIX},{PATH_CSV_SPRAY_COLUMNS}")
        );
        assert!(
            lines[1].ends_with(",0,1.500000000,0.250000,12.500"),
            "{}",
            lines[1]
        );
        assert!(lines[2].ends_with(",0,1.600000000,,"), "{}", lines[2]);
        assert!(csv_has_unix_time(&text));
        assert_eq!(read_path_csv(&text).expect("read"), vec![a, b]);
        let mut short = Vec::new();
        write_path_csv_spray(&mut short, 0, &[], PathCsvColumns::Stable, &[None])
            .expect_err("one cell per sample");
    }

    #[test]
    fn hostile_names_cannot_forge_rows_columns_or_formulas() {
        let mut a = PathSample::at(0, "=HYPERLINK(\"http://x\",\"y\")", [0.0; 3]);
        a.views = vec!["@SUM(1)".into(), "cam1".into()];
        let b = PathSample::at(0, "blue\n9,evil,1,2,3", [0.0; 3]);
        let c = PathSample::at(0, "+1-2", [0.0; 3]);
        let mut out = Vec::new();
        write_path_csv(&mut out, 0, &[a, b, c], PathCsvColumns::WithUnixTime).expect("write");
        let text = String::from_utf8(out).expect("utf-8");
        let rows = parse_rfc4180(&text);
        assert_eq!(rows.len(), 4, "header and three rows: {text}");
        for row in &rows {
            assert_eq!(row.len(), 14, "{row:?}");
            for cell in row {
                assert!(
                    !cell.starts_with(['=', '+', '-', '@']),
                    "{cell:?} starts a formula"
                );
            }
        }
        assert_eq!(rows[1][1], "'=HYPERLINK(\"http://x\",\"y\")");
        assert_eq!(rows[1][10], "'@SUM(1);cam1");
        assert_eq!(rows[2][1], "blue\n9,evil,1,2,3");
        assert_eq!(rows[3][1], "'+1-2");
    }

    /// A strict RFC 4180 reader, as a spreadsheet reads the file.
    fn parse_rfc4180(text: &str) -> Vec<Vec<String>> {
        let (mut rows, mut row, mut cell) = (Vec::new(), Vec::new(), String::new());
        let mut chars = text.chars().peekable();
        let mut quoted = false;
        while let Some(c) = chars.next() {
            match (quoted, c) {
                (true, '"') if chars.peek() == Some(&'"') => {
                    chars.next();
                    cell.push('"');
                }
                (true, '"') => quoted = false,
                (true, c) => cell.push(c),
                (false, '"') if cell.is_empty() => quoted = true,
                (false, ',') => row.push(std::mem::take(&mut cell)),
                (false, '\n') => {
                    row.push(std::mem::take(&mut cell));
                    rows.push(std::mem::take(&mut row));
                }
                (false, c) => cell.push(c),
            }
        }
        rows
    }
}
