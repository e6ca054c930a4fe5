//! Fuzz target: the JSON control messages both ways (`Control::from_json`), then what each side
//! does next with a message before it acts on it: the aggregator's hello check (version, names,
//! camera, markers, pose; `/ws/ingest`) and the node's check of a pushed tracking config (the
//! marker specs' text syntax among it). Any text gives a message or an error, never a panic, and
//! a parsed message serialises to JSON that parses again.
#![no_main]

use boothcap_protocol::Control;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    // WebSocket text frames are UTF-8; the aggregator never sees anything else as text.
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let _ = boothcap_aggregator::http::fuzzing::check_hello(text);
    let Ok(control) = Control::from_json(text) else {
        return;
    };
    if let Control::Config(config) = &control {
        let _ = boothcap_capture::parse_config(config);
    }
    let json = control.to_json();
    if let Err(e) = Control::from_json(&json) {
        panic!("{control:?} serialised to {json}, which does not parse: {e}");
    }
});
