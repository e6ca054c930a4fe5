//! Property tests for every file reader (path CSV, the seed's kinectlog, TRC, TUM) and format
//! detection: arbitrary text and mutations of valid files give a result or an error, never a
//! panic; a written path reads back with the same samples.

use boothcap_formats::{Format, PathSample, detect, read_path};
use proptest::prelude::*;

const READABLE: [Format; 4] = [Format::Csv, Format::Kinectlog, Format::Trc, Format::Tum];

fn path(n: usize) -> Vec<PathSample> {
    (0..n)
        .map(|i| {
            let t = i as f64 / 30.0;
            PathSample::at(
                1_700_000_000_000_000_000 + (t * 1e9) as i64,
                "blue",
                [t.sin(), (2.0 * t).cos(), 1.0 + 0.1 * t],
            )
        })
        .collect()
}

/// A valid file of each readable format, as its writer makes it.
fn valid_files() -> Vec<(Format, String)> {
    let samples = path(20);
    let t0 = samples[0].t_ns;
    let mut csv = Vec::new();
    boothcap_formats::csv::write_path_csv(
        &mut csv,
        t0,
        &samples,
        boothcap_formats::csv::PathCsvColumns::WithUnixTime,
    )
    .expect("csv");
    let mut tum = Vec::new();
    boothcap_formats::tum::write_tum(&mut tum, &samples).expect("tum");
    let mut trc = Vec::new();
    boothcap_formats::trc::write_trc(&mut trc, "path.trc", t0, 30.0, &samples).expect("trc");
    let mut log = Vec::new();
    let header = boothcap_formats::kinectlog::LogHeader::boothcap(t0);
    boothcap_formats::kinectlog::write_kinectlog(&mut log, &header, &samples).expect("log");
    [
        (Format::Csv, csv),
        (Format::Tum, tum),
        (Format::Trc, trc),
        (Format::Kinectlog, log),
    ]
    .into_iter()
    .map(|(f, b)| (f, String::from_utf8(b).expect("utf-8")))
    .collect()
}

fn read_all(text: &str) {
    let _ = detect(text);
    for f in READABLE {
        let _ = read_path(text, f, None);
        let _ = read_path(text, f, Some("blue"));
    }
}

#[test]
fn written_files_read_back() {
    let first = path(1);
    for (format, text) in valid_files() {
        assert_eq!(detect(&text), Some(format), "{format:?}");
        let back = read_path(&text, format, None).expect("reads back");
        assert_eq!(back.len(), 20, "{format:?}");
        for k in 0..3 {
            assert!(
                (back[0].position_m[k] - first[0].position_m[k]).abs() < 1e-3,
                "{format:?}: {:?}",
                back[0]
            );
        }
    }
}

/// One edit of a file: replace, insert or delete a character, or cut the file short.
#[derive(Clone, Debug)]
enum Edit {
    Replace(usize, char),
    Insert(usize, char),
    Delete(usize),
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let c = prop::sample::select(vec![
        '0', '9', '-', '.', ',', '\t', ' ', '\n', '\r', 'e', 'E', 'N', 'a', 'n', 'i', 'f', ';',
        '"', ':', '#', 'x', 'é', '\u{0}',
    ]);
    prop_oneof![
        (any::<usize>(), c.clone()).prop_map(|(i, c)| Edit::Replace(i, c)),
        (any::<usize>(), c).prop_map(|(i, c)| Edit::Insert(i, c)),
        any::<usize>().prop_map(Edit::Delete),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for e in edits {
        let n = chars.len().max(1);
        match *e {
            Edit::Replace(i, c) if !chars.is_empty() => chars[i % n] = c,
            Edit::Insert(i, c) => chars.insert(i % (chars.len() + 1), c),
            Edit::Delete(i) if !chars.is_empty() => {
                chars.remove(i % n);
            }
            Edit::Truncate(i) => chars.truncate(i % (chars.len() + 1)),
            _ => {}
        }
    }
    chars.into_iter().collect()
}

fn number_cell() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        Just(String::new()),
        Just("nan".to_owned()),
        Just("inf".to_owned()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(text in ".{0,400}") {
        read_all(&text);
    }

    #[test]
    fn arbitrary_lines_of_numbers_never_panic(
        lines in prop::collection::vec(
            prop::collection::vec(number_cell(), 0..16).prop_map(|cells| cells.join(",")),
            0..12,
        )
    ) {
        let text = lines.join("\n");
        read_all(&text);
        read_all(&text.replace(',', "\t"));
        read_all(&text.replace(',', " "));
    }

    #[test]
    fn edited_valid_files_never_panic(
        which in 0usize..4,
        edits in prop::collection::vec(edit(), 1..8),
    ) {
        let files = valid_files();
        let (_, text) = &files[which];
        read_all(&apply(text, &edits));
    }
}
