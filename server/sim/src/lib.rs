//! boothcap-sim: a paint booth of analytic primitives seen by simulated RGB-D cameras, with
//! ground truth for every frame. Pure code: no IO, no async.
//!
//! The pieces: [`scene`] holds the static primitives and lighting, [`motion`] the marker paths,
//! [`noise`] the sensor model (DESIGN.md §4), [`scenario`] ties cameras, markers, motion and noise
//! together (with the built-in [`booth`] demo scene), and [`render`] ray-casts frames.

pub mod motion;
pub mod noise;
pub mod render;
pub mod scenario;
pub mod scene;

pub use motion::Motion;
pub use noise::NoiseModel;
pub use render::{GroundTruth, Renderer};
pub use scenario::{Scenario, SimCamera, SimMarker, booth};
pub use scene::{Lighting, Material, Scene, SceneBox, ScenePlane};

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
}
