//! Fuzz target: TOML scenario files (`ScenarioFile::parse` and `build`, what `sim-file:`
//! sources and `boothcap eval --scenario-file` run), with the TRC and TUM motion files a
//! scenario may replay, and the first steps of the sources built from them. The input is the
//! scenario's text, then a NUL byte and the text every motion file it names reads as. Any input
//! gives scenarios or an error, never a panic.
#![no_main]

use boothcap_sim::ScenarioFile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let text = String::from_utf8_lossy(bytes);
    let (scenario, motion) = text.split_once('\0').unwrap_or((&text, ""));
    let Ok(file) = ScenarioFile::parse(scenario) else {
        return;
    };
    let Ok(scenarios) = file.build(|_path| Ok(motion.to_owned())) else {
        return;
    };
    // The first steps of a simulated source: where the markers are over the phase and when
    // each camera's first frames are stamped.
    for s in &scenarios {
        for k in 0..=4 {
            let t_ns = s.start_ns.saturating_add(s.duration_ns / 4 * k);
            let _ = s.marker_positions_at(t_ns);
            let _ = s.motion.velocity_at(t_ns);
        }
        for c in &s.cameras {
            let _ = c.frame_capture_ns(0);
            let _ = c.first_frame_at_or_after(s.start_ns);
        }
    }
});
