//! Readers and writers of the file formats boothcap speaks: path CSV first, more to come
//! (the seed's log format, TRC, TUM, PLY, PCD, ABB RAPID, camera files).
//!
//! Pure: functions take and return in-memory values or `std::io` readers and writers.

pub mod csv;

/// One fused sample of a path, as the exports see it (booth or robot frame).
#[derive(Clone, Debug, PartialEq)]
pub struct PathSample {
    /// Aggregator time, ns since the Unix epoch.
    pub t_ns: i64,
    /// Marker or rigid-body name.
    pub target: String,
    pub position_m: [f64; 3],
    /// Orientation quaternion (w, x, y, z), when the target is a rigid body.
    pub orientation: Option<[f64; 4]>,
    pub speed_mps: f64,
    /// Names of the cameras that saw the target at this step.
    pub views: Vec<String>,
    pub residual_m: f64,
    /// True when the position was predicted through an occlusion.
    pub predicted: bool,
}
