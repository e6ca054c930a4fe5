//! Small text helpers shared by the readers and writers: exact decimal times, compact numbers,
//! and cells escaped so a spreadsheet never runs them as formulas.

/// Parses a decimal number of seconds (`-12.3456789`, no exponent needed) into integer ns
/// exactly, rounding past the ninth decimal. Falls back to `f64` for exponent forms.
pub(crate) fn seconds_to_ns(text: &str) -> Option<i64> {
    let s = text.trim();
    if s.contains(['e', 'E']) {
        let v: f64 = s.parse().ok()?;
        return v.is_finite().then(|| (v * 1e9).round() as i64);
    }
    let (neg, digits) = match s.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, s.strip_prefix('+').unwrap_or(s)),
    };
    let (int, frac) = digits.split_once('.').unwrap_or((digits, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.bytes().all(|b| b.is_ascii_digit()) || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let whole: i64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut ns: i64 = 0;
    for (i, b) in frac.bytes().enumerate() {
        let d = i64::from(b - b'0');
        if i < 9 {
            ns += d * 10i64.pow(8 - i as u32);
        } else {
            if i == 9 && d >= 5 {
                ns += 1;
            }
            break;
        }
    }
    let total = whole.checked_mul(1_000_000_000)?.checked_add(ns)?;
    Some(if neg { -total } else { total })
}

/// Formats ns as seconds with nine decimals (exact).
pub(crate) fn ns_to_seconds(t_ns: i64) -> String {
    let sign = if t_ns < 0 { "-" } else { "" };
    let a = t_ns.unsigned_abs();
    format!("{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
}

/// A number with up to `decimals` decimals, trailing zeros trimmed (`1.45`, `-0.006353026`).
pub(crate) fn compact(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    };
    if s == "-0" { "0".to_owned() } else { s }
}

/// Whether a spreadsheet would take a cell starting with this character as a formula (OWASP's
/// list: `=`, `+`, `-`, `@`, tab, carriage return).
fn starts_formula(text: &str) -> bool {
    text.starts_with(['=', '+', '-', '@', '\t', '\r'])
}

/// A CSV cell that is read back as the same text and never runs as a formula: a cell that
/// starts like a formula gets a leading `'`; one holding a comma, quote or line break is quoted
/// (RFC 4180, quotes doubled), so no name can forge a column or a row. Names checked with
/// `check_name` (letters, digits, `-`, `_`, `.`) come out unchanged unless they start with `-`.
pub fn csv_cell(text: &str) -> std::borrow::Cow<'_, str> {
    let formula = starts_formula(text);
    let quote = text.contains([',', '"', '\n', '\r']);
    if !formula && !quote {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 3);
    if quote {
        out.push('"');
    }
    if formula {
        out.push('\'');
    }
    for c in text.chars() {
        if c == '"' {
            out.push('"');
        }
        out.push(c);
    }
    if quote {
        out.push('"');
    }
    std::borrow::Cow::Owned(out)
}

/// A field of a tab-separated text format (TRC): whitespace and control characters become `_`
/// (a tab would forge a column, a line break a row) and a formula start gets a leading `_`.
pub(crate) fn tsv_field(text: &str) -> String {
    let mut out: String = text
        .chars()
        .map(|c| {
            if c.is_whitespace() || c.is_control() {
                '_'
            } else {
                c
            }
        })
        .collect();
    if starts_formula(&out) {
        out.insert(0, '_');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimal_seconds_are_exact() {
        let cases: &[(&str, Option<i64>)] = &[
            ("1305031098.6659", Some(1_305_031_098_665_900_000)),
            ("0.000000001", Some(1)),
            ("-1.5", Some(-1_500_000_000)),
            ("2", Some(2_000_000_000)),
            (".25", Some(250_000_000)),
            ("1.0000000005", Some(1_000_000_001)),
            ("1e-3", Some(1_000_000)),
            ("abc", None),
            ("", None),
            ("1.2.3", None),
        ];
        for (text, want) in cases {
            assert_eq!(seconds_to_ns(text), *want, "{text}");
        }
        assert_eq!(
            ns_to_seconds(1_305_031_098_665_900_000),
            "1305031098.665900000"
        );
        assert_eq!(ns_to_seconds(-1), "-0.000000001");
    }

    #[test]
    fn compact_numbers() {
        assert_eq!(compact(1.45, 9), "1.45");
        assert_eq!(compact(-0.0063530261, 9), "-0.006353026");
        assert_eq!(compact(-0.0, 9), "0");
        assert_eq!(compact(3.0, 9), "3");
    }
}
