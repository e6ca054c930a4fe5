//! TOML scenario files read from disk: `boothcap-sim` parses and builds them through a closure
//! (it does no IO); this is the closure that reads the motion files a scenario names, for the
//! node's `sim-file:` source and for `boothcap eval --scenario-file` alike.

use boothcap_sim::{Scenario, ScenarioFile, SimError};

/// Parses and builds a TOML scenario file whose text is `text`, reading the motion files it
/// names relative to `path`'s folder.
pub fn load_scenario_file(path: &std::path::Path, text: &str) -> Result<Vec<Scenario>, SimError> {
    let dir = path.parent().unwrap_or(std::path::Path::new("."));
    ScenarioFile::parse(text)?.build(|p| {
        let full = dir.join(p);
        std::fs::read_to_string(&full).map_err(|e| format!("{}: {e}", full.display()))
    })
}
