//! boothcap-vision: images and depth maps, colour conversion, marker detection, depth sampling,
//! deprojection and point clouds. Pure functions: no IO, no async.

pub mod bench;
pub mod camera;
pub mod cloud;
pub mod hsv;
pub mod image;
pub mod marker;
pub mod tracker;

pub use camera::{Distortion, Intrinsics};
pub use cloud::{
    CloudBuilder, CloudPoint, crop, deproject, deproject_organized, organized_normals,
    undistort_points, voxel_downsample,
};
pub use hsv::rgb_to_hsv;
pub use image::{BgraView, ColorImage, DepthImage, DepthView, PixelSource, RgbView};
pub use marker::{Blob, MarkerLut, MarkerSpec, Offer, detect, detect_first, detect_view};
pub use tracker::{DepthCamera, Observation, Tracker, flags};

/// Everything that can go wrong in this crate; each variant says which input was wrong and how.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum VisionError {
    /// A buffer does not hold exactly one element per pixel (or per channel) of its stated size.
    #[error("image buffer holds {actual} elements, but {width}×{height} needs {expected}")]
    BufferSize {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    /// A depth scale that cannot turn raw units into metres.
    #[error("depth scale must be a positive, finite number of metres per unit, got {0}")]
    DepthScale(f32),
    /// An image of the wrong pixel format where a depth map was expected.
    #[error("expected a 16-bit single-channel depth image, got {0}")]
    DepthFormat(String),
    /// A marker spec string that does not parse; names the field and what was wrong with it.
    #[error("marker spec field `{field}`: {reason}")]
    BadSpec { field: String, reason: String },
}
