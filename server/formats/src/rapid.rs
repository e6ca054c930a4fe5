//! ABB RAPID modules from a demonstrated path, and a structural checker for them.
//!
//! The module holds one `PROC` that paints the strokes in order: an air move (`fine`) to the
//! first target of a stroke, `SetDO <signal>, 1`, one `MoveL` per simplified target at the speed
//! the painter moved along that segment, the last target `fine`, then `SetDO <signal>, 0`.
//! Positions are millimetres; the quaternion is `[q1, q2, q3, q4]` = (w, x, y, z) as RAPID wants;
//! the arm configuration is left to the controller (`[0,0,0,0]`) and external axes are unused
//! (`9E+09`). Targets are declared as `CONST robtarget` or written inline.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use crate::FormatError;
use crate::text::compact;

/// One simplified target of a stroke.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RapidTarget {
    /// Time of the demonstration at this target, s.
    pub t_s: f64,
    pub position_m: [f64; 3],
    /// Measured tool orientation (w, x, y, z), when the tool is a rigid body.
    pub orientation: Option<[f64; 4]>,
}

/// What the module is called and which controller objects it uses.
#[derive(Clone, Debug, PartialEq)]
pub struct RapidOptions {
    pub module_name: String,
    pub proc_name: String,
    /// `tooldata` of the spray gun, defined on the controller.
    pub tool: String,
    /// `wobjdata` of the part or booth frame, defined on the controller.
    pub wobj: String,
    /// Digital output that switches the paint on.
    pub signal: String,
    /// Orientation (w, x, y, z) for targets without a measured one, or for all when
    /// `use_measured_orientation` is false.
    pub fixed_orientation: [f64; 4],
    pub use_measured_orientation: bool,
    /// Corner zone radius, from the simplification tolerance, metres (0 writes `fine`).
    pub zone_m: f64,
    /// TCP speed limits applied to demonstrated speeds, m/s.
    pub min_speed_mps: f64,
    pub max_speed_mps: f64,
    /// Speed of the air moves between strokes, m/s.
    pub air_speed_mps: f64,
    /// Declare `CONST robtarget`s (true) or write targets inline in each `MoveL`.
    pub declare_targets: bool,
    /// Comment lines written at the top of the module.
    pub comments: Vec<String>,
}

impl Default for RapidOptions {
    fn default() -> Self {
        Self {
            module_name: "BoothcapPath".into(),
            proc_name: "PaintPath".into(),
            tool: "tSprayGun".into(),
            wobj: "wobj0".into(),
            signal: "doPaint".into(),
            // Tool z pointing down (booth z is up): 180° about x.
            fixed_orientation: [0.0, 1.0, 0.0, 0.0],
            use_measured_orientation: true,
            zone_m: 0.005,
            min_speed_mps: 0.005,
            max_speed_mps: 1.5,
            air_speed_mps: 0.25,
            declare_targets: true,
            comments: Vec::new(),
        }
    }
}

/// Whether `name` is a RAPID identifier: a letter, then letters, digits or `_`, at most 32.
pub fn is_identifier(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic())
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        && name.len() <= 32
        && !RESERVED.contains(&name.to_ascii_uppercase().as_str())
}

const RESERVED: &[&str] = &[
    "ALIAS",
    "AND",
    "BACKWARD",
    "CASE",
    "CONNECT",
    "CONST",
    "DEFAULT",
    "DIV",
    "DO",
    "ELSE",
    "ELSEIF",
    "ENDFOR",
    "ENDFUNC",
    "ENDIF",
    "ENDMODULE",
    "ENDPROC",
    "ENDRECORD",
    "ENDTEST",
    "ENDTRAP",
    "ENDWHILE",
    "ERROR",
    "EXIT",
    "FALSE",
    "FOR",
    "FROM",
    "FUNC",
    "GOTO",
    "IF",
    "INOUT",
    "LOCAL",
    "MOD",
    "MODULE",
    "NOSTEPIN",
    "NOT",
    "NOVIEW",
    "OR",
    "PERS",
    "PROC",
    "RAISE",
    "READONLY",
    "RECORD",
    "RETRY",
    "RETURN",
    "STEP",
    "SYSMODULE",
    "TEST",
    "THEN",
    "TO",
    "TRAP",
    "TRUE",
    "TRYNEXT",
    "UNDO",
    "VAR",
    "VIEWONLY",
    "WHILE",
    "WITH",
    "XOR",
];

fn num(v: f64, decimals: usize) -> String {
    compact(v, decimals)
}

fn quat_text(q: [f64; 4]) -> String {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    let q = if n > 0.0 {
        q.map(|c| c / n)
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    format!(
        "[{},{},{},{}]",
        num(q[0], 6),
        num(q[1], 6),
        num(q[2], 6),
        num(q[3], 6)
    )
}

fn robtarget(position_m: [f64; 3], q: [f64; 4]) -> String {
    format!(
        "[[{},{},{}],{},[0,0,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]]",
        num(position_m[0] * 1e3, 2),
        num(position_m[1] * 1e3, 2),
        num(position_m[2] * 1e3, 2),
        quat_text(q)
    )
}

/// Speeds are rounded to 5 mm/s so a module declares a handful of `speeddata`, not one per move.
fn speed_mm(speed_mps: f64, options: &RapidOptions) -> u32 {
    let v = speed_mps.clamp(options.min_speed_mps, options.max_speed_mps) * 1e3;
    ((v / 5.0).round() as u32).max(1) * 5
}

/// Writes the module for `strokes` (each a time-ordered list of targets, at least one).
pub fn write_rapid(
    strokes: &[Vec<RapidTarget>],
    options: &RapidOptions,
) -> Result<String, FormatError> {
    for (what, name) in [
        ("module name", &options.module_name),
        ("procedure name", &options.proc_name),
        ("tool", &options.tool),
        ("work object", &options.wobj),
        ("signal", &options.signal),
    ] {
        if !is_identifier(name) {
            return Err(FormatError::Invalid(format!(
                "{what} {name:?} is not a RAPID identifier (a letter, then letters, digits or _, at most 32)"
            )));
        }
    }
    let orientation = |t: &RapidTarget| match (options.use_measured_orientation, t.orientation) {
        (true, Some(q)) => q,
        _ => options.fixed_orientation,
    };
    // Speed into each target: the demonstrated average over the segment that ends there.
    let mut speeds: BTreeSet<u32> = BTreeSet::new();
    let air = speed_mm(options.air_speed_mps, options);
    speeds.insert(air);
    let stroke_speeds: Vec<Vec<u32>> = strokes
        .iter()
        .map(|targets| {
            targets
                .windows(2)
                .map(|w| {
                    let d = (0..3)
                        .map(|k| (w[1].position_m[k] - w[0].position_m[k]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    let dt = w[1].t_s - w[0].t_s;
                    let v = speed_mm(
                        if dt > 0.0 {
                            d / dt
                        } else {
                            options.max_speed_mps
                        },
                        options,
                    );
                    speeds.insert(v);
                    v
                })
                .collect()
        })
        .collect();
    let zone = if options.zone_m > 0.0 {
        "zPath".to_owned()
    } else {
        "fine".to_owned()
    };
    let wobj = format!("{}\\WObj:={}", options.tool, options.wobj);
    let mut m = String::new();
    let _ = writeln!(m, "MODULE {}", options.module_name);
    for c in &options.comments {
        let _ = writeln!(m, "  ! {}", c.replace(['\r', '\n'], " "));
    }
    let _ = writeln!(
        m,
        "  ! {} strokes, {} targets; positions in mm in the frame of {}.",
        strokes.len(),
        strokes.iter().map(Vec::len).sum::<usize>(),
        options.wobj
    );
    for v in &speeds {
        let _ = writeln!(m, "  CONST speeddata vB{v} := [{v},500,5000,1000];");
    }
    if options.zone_m > 0.0 {
        let z = options.zone_m * 1e3;
        let _ = writeln!(
            m,
            "  CONST zonedata zPath := [FALSE,{},{},{},{},{},{}];",
            num(z, 2),
            num(1.5 * z, 2),
            num(1.5 * z, 2),
            num(0.15 * z, 3),
            num(1.5 * z, 2),
            num(0.15 * z, 3)
        );
    }
    let name = |s: usize, k: usize| format!("p{}_{}", s + 1, k + 1);
    if options.declare_targets {
        for (s, targets) in strokes.iter().enumerate() {
            for (k, t) in targets.iter().enumerate() {
                let _ = writeln!(
                    m,
                    "  CONST robtarget {} := {};",
                    name(s, k),
                    robtarget(t.position_m, orientation(t))
                );
            }
        }
    }
    let _ = writeln!(m);
    let _ = writeln!(m, "  PROC {}()", options.proc_name);
    for (s, targets) in strokes.iter().enumerate() {
        let Some(first) = targets.first() else {
            continue;
        };
        let target = |k: usize, t: &RapidTarget| {
            if options.declare_targets {
                name(s, k)
            } else {
                robtarget(t.position_m, orientation(t))
            }
        };
        let _ = writeln!(
            m,
            "    ! Stroke {}: {} targets, {} s",
            s + 1,
            targets.len(),
            num(targets.last().map_or(0.0, |l| l.t_s) - first.t_s, 2)
        );
        let _ = writeln!(m, "    MoveL {}, vB{air}, fine, {wobj};", target(0, first));
        let _ = writeln!(m, "    SetDO {}, 1;", options.signal);
        for (k, t) in targets.iter().enumerate().skip(1) {
            let z = if k + 1 == targets.len() {
                "fine"
            } else {
                zone.as_str()
            };
            let _ = writeln!(
                m,
                "    MoveL {}, vB{}, {z}, {wobj};",
                target(k, t),
                stroke_speeds[s][k - 1]
            );
        }
        let _ = writeln!(m, "    SetDO {}, 0;", options.signal);
    }
    let _ = writeln!(m, "  ENDPROC");
    let _ = writeln!(m, "ENDMODULE");
    Ok(m)
}

/// What [`check_rapid`] found in a module.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RapidSummary {
    pub module: String,
    pub procs: Vec<String>,
    pub moves: usize,
    pub paint_on: usize,
    pub paint_off: usize,
    /// Declared `robtarget`s.
    pub targets: usize,
}

fn split_top(text: &str) -> Option<Vec<&str>> {
    let mut parts = Vec::new();
    let (mut depth, mut start) = (0i32, 0);
    for (i, c) in text.char_indices() {
        match c {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(text[start..i].trim());
                start = i + 1;
            }
            _ => {}
        }
        if depth < 0 {
            return None;
        }
    }
    (depth == 0).then(|| {
        parts.push(text[start..].trim());
        parts
    })
}

fn numbers(group: &str, n: usize) -> Result<Vec<f64>, String> {
    let inner = group
        .strip_prefix('[')
        .and_then(|g| g.strip_suffix(']'))
        .ok_or_else(|| format!("{group:?} is not a [..] group"))?;
    let v: Vec<f64> = inner
        .split(',')
        .map(|c| {
            c.trim()
                .parse::<f64>()
                .map_err(|_| format!("{c:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if v.len() != n {
        return Err(format!("{group:?} has {} numbers, expected {n}", v.len()));
    }
    Ok(v)
}

/// Checks a robtarget literal `[[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[eax_a..eax_f]]`.
fn check_robtarget(text: &str) -> Result<(), String> {
    let inner = text
        .strip_prefix('[')
        .and_then(|g| g.strip_suffix(']'))
        .ok_or("a robtarget is a [..] value")?;
    let groups = split_top(inner).ok_or("unbalanced brackets")?;
    if groups.len() != 4 {
        return Err(format!(
            "a robtarget has 4 parts, this has {}",
            groups.len()
        ));
    }
    numbers(groups[0], 3)?;
    let q = numbers(groups[1], 4)?;
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-4 {
        return Err(format!("quaternion {q:?} is not normalised"));
    }
    numbers(groups[2], 4)?;
    numbers(groups[3], 6)?;
    Ok(())
}

/// Checks the structure of a module as [`write_rapid`] writes it (and as hand-edited modules of
/// the same shape look): one `MODULE`…`ENDMODULE`, declarations with valid identifiers and values,
/// balanced `PROC`…`ENDPROC`, statements ending in `;`, `MoveL` arguments that are declared (or
/// predefined `v…`/`z…`/`fine`) and well-formed inline targets, `SetDO` to 0 or 1.
pub fn check_rapid(text: &str) -> Result<RapidSummary, String> {
    let mut summary = RapidSummary::default();
    let mut declared: BTreeMap<String, String> = BTreeMap::new();
    let mut module_open = false;
    let mut module_closed = false;
    let mut in_proc: Option<String> = None;
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        let err = |why: String| format!("line {n}: {why}");
        let line = raw.split('!').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        if module_closed {
            return Err(err("code after ENDMODULE".into()));
        }
        if let Some(name) = line.strip_prefix("MODULE ") {
            let name = name.split('(').next().unwrap_or("").trim();
            if module_open {
                return Err(err("a second MODULE".into()));
            }
            if !is_identifier(name) {
                return Err(err(format!("module name {name:?} is not an identifier")));
            }
            module_open = true;
            summary.module = name.to_owned();
            continue;
        }
        if !module_open {
            return Err(err("code before MODULE".into()));
        }
        if line == "ENDMODULE" {
            if in_proc.is_some() {
                return Err(err("ENDMODULE inside a PROC".into()));
            }
            module_closed = true;
            continue;
        }
        if let Some(rest) = line.strip_prefix("PROC ") {
            if in_proc.is_some() {
                return Err(err("PROC inside a PROC".into()));
            }
            let name = rest
                .strip_suffix("()")
                .ok_or_else(|| err("expected PROC name()".into()))?;
            if !is_identifier(name) {
                return Err(err(format!("procedure name {name:?} is not an identifier")));
            }
            in_proc = Some(name.to_owned());
            summary.procs.push(name.to_owned());
            continue;
        }
        if line == "ENDPROC" {
            if in_proc.take().is_none() {
                return Err(err("ENDPROC without PROC".into()));
            }
            continue;
        }
        let stmt = line
            .strip_suffix(';')
            .ok_or_else(|| err("statement does not end with ';'".into()))?
            .trim();
        if in_proc.is_none() {
            // A declaration: CONST|PERS|VAR <type> <name> := <value>
            let mut words = stmt.splitn(3, ' ');
            let (kind, ty, rest) = (words.next(), words.next(), words.next());
            let (Some("CONST" | "PERS" | "VAR"), Some(ty), Some(rest)) = (kind, ty, rest) else {
                return Err(err(format!("expected a declaration, got {stmt:?}")));
            };
            let (name, value) = rest
                .split_once(":=")
                .ok_or_else(|| err("declaration without :=".into()))?;
            let name = name.trim();
            if !is_identifier(name) {
                return Err(err(format!("{name:?} is not an identifier")));
            }
            if declared.insert(name.to_owned(), ty.to_owned()).is_some() {
                return Err(err(format!("{name} declared twice")));
            }
            let value = value.trim();
            match ty {
                "robtarget" => {
                    check_robtarget(value).map_err(err)?;
                    summary.targets += 1;
                }
                "speeddata" => {
                    numbers(value, 4).map_err(err)?;
                }
                "zonedata" => {
                    let inner = value.strip_prefix('[').and_then(|v| v.strip_suffix(']'));
                    let parts: Vec<&str> =
                        inner.map(|v| v.split(',').collect()).unwrap_or_default();
                    if parts.len() != 7
                        || !matches!(parts[0].trim(), "TRUE" | "FALSE")
                        || parts[1..].iter().any(|p| p.trim().parse::<f64>().is_err())
                    {
                        return Err(err(format!("bad zonedata {value}")));
                    }
                }
                _ => {}
            }
            continue;
        }
        let (instr, args) = stmt.split_once(' ').unwrap_or((stmt, ""));
        match instr {
            "MoveL" | "MoveJ" => {
                let parts = split_top(args).ok_or_else(|| err("unbalanced brackets".into()))?;
                if parts.len() != 4 {
                    return Err(err(format!("{instr} needs target, speed, zone, tool")));
                }
                if parts[0].starts_with('[') {
                    check_robtarget(parts[0]).map_err(err)?;
                } else if declared.get(parts[0]).map(String::as_str) != Some("robtarget") {
                    return Err(err(format!("{} is not a declared robtarget", parts[0])));
                }
                let speed_ok = declared.get(parts[1]).map(String::as_str) == Some("speeddata")
                    || (parts[1].starts_with('v') && parts[1][1..].parse::<u32>().is_ok());
                if !speed_ok {
                    return Err(err(format!("{} is not a speeddata", parts[1])));
                }
                let zone_ok = parts[2] == "fine"
                    || declared.get(parts[2]).map(String::as_str) == Some("zonedata")
                    || (parts[2].starts_with('z') && parts[2][1..].parse::<u32>().is_ok());
                if !zone_ok {
                    return Err(err(format!("{} is not a zonedata", parts[2])));
                }
                let (tool, wobj) = parts[3]
                    .split_once("\\WObj:=")
                    .unwrap_or((parts[3], "wobj0"));
                if !is_identifier(tool) || !is_identifier(wobj) {
                    return Err(err(format!("bad tool or work object {:?}", parts[3])));
                }
                summary.moves += 1;
            }
            "SetDO" => {
                let (sig, val) = args
                    .split_once(',')
                    .ok_or_else(|| err("SetDO needs signal, value".into()))?;
                if !is_identifier(sig.trim()) {
                    return Err(err(format!("{sig:?} is not a signal name")));
                }
                match val.trim() {
                    "1" => summary.paint_on += 1,
                    "0" => summary.paint_off += 1,
                    v => return Err(err(format!("SetDO value {v:?} is not 0 or 1"))),
                }
            }
            "WaitTime" => {
                args.trim()
                    .parse::<f64>()
                    .map_err(|_| err(format!("bad WaitTime {args:?}")))?;
            }
            call if is_identifier(call) && args.is_empty() => {}
            other => return Err(err(format!("unknown statement {other:?}"))),
        }
    }
    if !module_open {
        return Err("no MODULE".into());
    }
    if !module_closed {
        return Err("no ENDMODULE".into());
    }
    if summary.paint_on != summary.paint_off {
        return Err(format!(
            "paint switched on {} times but off {} times",
            summary.paint_on, summary.paint_off
        ));
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stroke(t0: f64, y: f64) -> Vec<RapidTarget> {
        (0..4)
            .map(|i| RapidTarget {
                t_s: t0 + 0.5 * i as f64,
                position_m: [0.1 * i as f64, y, 1.2],
                orientation: None,
            })
            .collect()
    }

    #[test]
    fn writes_a_module_that_checks() {
        let strokes = vec![stroke(0.0, 0.0), stroke(3.0, 0.1)];
        let options = RapidOptions {
            comments: vec!["boothcap session 1".into()],
            ..Default::default()
        };
        let text = write_rapid(&strokes, &options).expect("writes");
        let summary = check_rapid(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(summary.module, "BoothcapPath");
        assert_eq!(summary.procs, ["PaintPath"]);
        assert_eq!(summary.moves, 8);
        assert_eq!((summary.paint_on, summary.paint_off), (2, 2));
        assert_eq!(summary.targets, 8);
        // 0.1 m in 0.5 s: 200 mm/s; the air moves at 250 mm/s.
        assert!(
            text.contains("  CONST speeddata vB200 := [200,500,5000,1000];\n"),
            "{text}"
        );
        assert!(text.contains("  CONST zonedata zPath := [FALSE,5,7.5,7.5,0.75,7.5,0.75];\n"));
        assert!(text.contains(
            "  CONST robtarget p1_2 := [[100,0,1200],[0,1,0,0],[0,0,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];\n"
        ));
        assert!(text.contains(
            "    MoveL p1_1, vB250, fine, tSprayGun\\WObj:=wobj0;\n    SetDO doPaint, 1;\n"
        ));
        assert!(text.contains(
            "    MoveL p1_4, vB200, fine, tSprayGun\\WObj:=wobj0;\n    SetDO doPaint, 0;\n"
        ));

        let inline = RapidOptions {
            declare_targets: false,
            zone_m: 0.0,
            ..Default::default()
        };
        let text = write_rapid(&strokes, &inline).expect("writes");
        let summary = check_rapid(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!((summary.moves, summary.targets), (8, 0));
    }

    #[test]
    fn refuses_bad_identifiers() {
        for bad in [
            "1tool",
            "tool-gun",
            "",
            "MODULE",
            "a_very_long_name_that_is_over_32_chars",
        ] {
            let options = RapidOptions {
                tool: bad.into(),
                ..Default::default()
            };
            assert!(write_rapid(&[], &options).is_err(), "{bad}");
        }
    }

    #[test]
    fn checker_finds_broken_modules() {
        let good = write_rapid(&[stroke(0.0, 0.0)], &RapidOptions::default()).expect("writes");
        let cases: Vec<(String, &str)> = vec![
            (good.replace("ENDMODULE\n", ""), "no ENDMODULE"),
            (good.replace("  ENDPROC\n", ""), "ENDMODULE inside a PROC"),
            (
                good.replacen("SetDO doPaint, 0;", "SetDO doPaint, 0", 1),
                "does not end with ';'",
            ),
            (
                good.replacen("MoveL p1_2,", "MoveL p9_9,", 1),
                "not a declared robtarget",
            ),
            (good.replacen("[0,1,0,0]", "[0,2,0,0]", 1), "not normalised"),
            (
                good.replacen("SetDO doPaint, 0;", "", 1),
                "switched on 1 times but off 0",
            ),
            (
                format!("{good}MODULE Again\nENDMODULE\n"),
                "code after ENDMODULE",
            ),
        ];
        for (text, want) in cases {
            let e = check_rapid(&text).expect_err(want);
            assert!(e.contains(want), "{e} / {want}");
        }
    }
}
