//! Fuzz target: every path reader of `boothcap-formats` (path CSV, the seed's kinectlog, TRC,
//! TUM) and format detection by content, over the same text. Any text gives samples or an error,
//! never a panic. The first line may name a TRC marker to pick (`#marker NAME`).
#![no_main]

use boothcap_formats::{Format, detect, read_path};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let text = String::from_utf8_lossy(bytes);
    let _ = detect(&text);
    let marker = text
        .lines()
        .next()
        .and_then(|l| l.strip_prefix("#marker "))
        .map(str::trim);
    for format in [Format::Csv, Format::Kinectlog, Format::Trc, Format::Tum] {
        let _ = read_path(&text, format, None);
        if marker.is_some() {
            let _ = read_path(&text, format, marker);
        }
    }
    if let Ok(trc) = boothcap_formats::trc::read_trc(&text) {
        for name in trc.markers.iter().take(4) {
            let _ = trc.samples(Some(name));
        }
    }
});
