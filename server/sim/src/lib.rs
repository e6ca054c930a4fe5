//! boothcap-sim: a paint booth of analytic primitives seen by simulated RGB-D cameras, with
//! ground truth for every frame. Pure code: no IO, no async.
//!
//! The pieces: [`scene`] holds the static primitives and lighting, [`motion`] the marker paths,
//! [`noise`] the sensor model (DESIGN.md §4), [`scenario`] ties cameras, markers, motion and noise
//! together (with the [`booth`] demo scene), [`file`] reads TOML scenario files, [`builtin`]
//! holds the named scenarios (`static`,
//! `dynamic`, `occlusion`, `booth`), [`recorded`] turns real motion files into paths,
//! [`render`] ray-casts frames, [`part`] is a part with a known surface and [`scan`] the
//! scenarios that scan it (fixed booth cameras, or one carried by hand).

pub mod builtin;
pub mod file;
pub mod motion;
pub mod noise;
pub mod part;
pub mod realism;
pub mod recorded;
pub mod render;
pub mod scan;
pub mod scenario;
pub mod scene;
pub mod tool;

pub use builtin::{BOOTH_DISTRACTOR, BUILTIN, builtin, wand_phase_for};
pub use file::ScenarioFile;
pub use motion::Motion;
pub use noise::NoiseModel;
pub use part::{Rectangle, ScanPart, SurfaceMesh};
pub use realism::{Realism, SimNetwork};
pub use recorded::{looped_samples, parse_trc_marker, parse_tum_positions};
pub use render::{GroundTruth, Renderer};
pub use scan::{HandheldScan, booth_scan, scan_scene};
pub use scenario::{
    Anchor, CameraModel, DEMO_SPRAY, Phase, Scenario, SimCamera, SimCapsule, SimColourCamera,
    SimMarker, SprayCycle, booth, demo_booth,
};
pub use scene::{Capsule, Lighting, Material, Scene, SceneBox, ScenePlane};
pub use tool::{Attitude, SimTool};

/// A name as boothcap's protocol accepts it (1–64 bytes of letters, digits, `-`, `_`, `.`).
pub(crate) fn protocol_name_check(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > 64 {
        return Err("must be 1 to 64 bytes long".to_owned());
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
    {
        return Err(format!(
            "{name:?} may hold only letters, digits, '-', '_' and '.'"
        ));
    }
    Ok(())
}

/// Everything that can go wrong when setting up a simulation; each variant names the bad input.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A camera index past the end of the scenario's camera list.
    #[error("camera index {index} is out of range: the scenario has {count} cameras")]
    CameraIndex { index: usize, count: usize },
    /// A camera whose intrinsics cannot form an image.
    #[error("camera `{camera}` has unusable intrinsics: {reason}")]
    Intrinsics { camera: String, reason: String },
    /// A noise model with a parameter outside its meaningful range.
    #[error("noise model field `{field}`: {reason}")]
    Noise { field: &'static str, reason: String },
    /// A marker that cannot be rendered.
    #[error("marker `{marker}`: {reason}")]
    Marker { marker: String, reason: String },
    /// A built-in scenario name that does not exist.
    #[error("no built-in scenario {name:?}; the built-in scenarios are: {known}")]
    UnknownScenario { name: String, known: String },
    /// A camera model name that does not exist.
    #[error("no camera model {name:?}; the camera models are: {known}")]
    CameraModel { name: String, known: String },
    /// A scenario file with a bad field.
    #[error("scenario file: {field}: {reason}")]
    File { field: String, reason: String },
    /// A camera count a scenario cannot use.
    #[error("cameras: {reason}")]
    Cameras { reason: String },
    /// A motion file that cannot be read.
    #[error("{what}, line {line}: {reason}")]
    Parse {
        what: String,
        line: usize,
        reason: String,
    },
}
