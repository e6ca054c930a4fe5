//! boothcap-capture: the capture pipeline as a library, a registered RGB-D [`Frame`] in and
//! protocol messages out ([`Capture`]), and the loading of TOML scenario files. Shared by the
//! node, which runs it live behind its frame sources and uplink, and by `eval`, which runs it
//! on simulated time: no async, no network, no clocks (frame times come in with the frames).

pub mod capture;
pub mod scenario_file;

pub use capture::{Capture, CaptureConfig, parse_config};
pub use scenario_file::load_scenario_file;

use boothcap_vision::{ColorImage, DepthImage};

/// One registered RGB-D frame.
#[derive(Debug)]
pub struct Frame {
    /// Capture time in the node's clock, ns.
    pub t_capture_ns: i64,
    pub color: ColorImage,
    pub depth: DepthImage,
}
