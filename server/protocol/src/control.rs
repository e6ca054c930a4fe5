//! JSON control messages: hello, welcome, config, clock-sync ping/pong, acknowledgements, errors.

use serde::{Deserialize, Serialize};

/// A control message; JSON with a `"type"` tag in snake case.
///
/// Unknown fields are ignored, so a peer of a newer minor version can add fields.
// Control messages are rare, so a large hello variant costs nothing worth boxing for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Control {
    /// Node → aggregator, first message after the upgrade.
    Hello(Hello),
    /// Aggregator → node, answer to a hello it accepted.
    Welcome(Welcome),
    /// Aggregator → node: the tracking configuration to use from now on.
    Config(NodeConfig),
    /// Aggregator → node, for clock sync: `t_agg_ns` is the aggregator's clock at sending.
    Ping { id: u64, t_agg_ns: i64 },
    /// Node → aggregator: the ping echoed with the node's clock when it answered.
    Pong {
        id: u64,
        t_agg_ns: i64,
        t_node_ns: i64,
    },
    /// Aggregator → node: every marker batch with a sequence number up to `seq` is durable.
    Ack { seq: u64 },
    /// Either way: a problem the peer should know of; the connection may stay open.
    Error { reason: String },
}

/// What a node says of itself when it connects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// `"MAJOR.MINOR"`, see [`crate::protocol_version`].
    pub protocol: String,
    /// The node's name, unique per aggregator (see [`crate::check_name`]).
    pub node: String,
    /// The depth camera whose frame the node's positions are in.
    pub camera: CameraInfo,
    /// Names of the markers the node tracks.
    #[serde(default)]
    pub markers: Vec<String>,
    /// A known `booth_from_camera` pose (row-major 4×4), e.g. from a simulator's ground truth or a
    /// calibration file on the node; the aggregator uses it only while it has no calibration of
    /// its own for this node.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub booth_from_camera: Option<[[f64; 4]; 4]>,
    /// With `booth_from_camera`, the rest of a known calibration (a simulator's ground truth):
    /// the camera's latency and lens correction, applied with the pose hint and only while it is
    /// used. Absent from nodes before it, and from real cameras.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correction_hint: Option<CorrectionHint>,
    /// Names this run of the node (protocol 1.1): sequence numbers are per run, so the
    /// aggregator keeps its duplicate check per (node, boot id) and a forged far-ahead number
    /// under another boot id cannot shadow the node's own. Same syntax as a node name; a 1.0
    /// node sends none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boot_id: Option<String>,
}

/// A camera's latency and lens correction as a node knows them (see [`Hello::correction_hint`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrectionHint {
    /// Exposure to the node's stamp, ns: taken out of every stamp.
    pub latency_ns: i64,
    /// The correction of measured points, `[a_x, b_x, a_y, b_y, depth_scale, depth_offset_m]`
    /// (normalised focal scale and shift per axis, depth scale and offset in metres; the order
    /// of `boothcap_geometry::lens_correction::LensCorrection`).
    pub lens: [f64; 6],
}

/// A camera's model and pinhole intrinsics (pixels; DESIGN.md §3 conventions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub model: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Whether depth is registered to colour (same pixel grid).
    pub depth_registered: bool,
}

/// The aggregator's answer to an accepted hello.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Welcome {
    pub protocol: String,
    /// The highest marker-batch sequence number of this node that is already durable, so the node
    /// can drop its backlog up to it instead of resending.
    pub durable_seq: Option<u64>,
}

/// Tracking configuration pushed by the aggregator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeConfig {
    /// Marker specs in the `name=blue,h=100..130,s=100..255,v=80..255,radius_m=0.02` syntax.
    pub markers: Vec<String>,
    /// Cloud messages per second (0 turns clouds off).
    pub cloud_hz: f64,
    /// Preview messages per second (0 turns previews off).
    pub preview_hz: f64,
    /// Voxel edge for cloud downsampling, metres.
    pub voxel_m: f64,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            markers: Vec::new(),
            cloud_hz: 1.0,
            preview_hz: 2.0,
            voxel_m: 0.02,
        }
    }
}

impl Control {
    /// Parses a control message, with an error that names what was wrong.
    pub fn from_json(text: &str) -> Result<Self, String> {
        serde_json::from_str(text).map_err(|e| format!("invalid control message: {e}"))
    }

    /// Serialises a control message (infallible for these types).
    pub fn to_json(&self) -> String {
        // Every field is a plain number, string or array, so serialisation cannot fail.
        serde_json::to_string(self)
            .unwrap_or_else(|e| format!("{{\"type\":\"error\",\"reason\":\"{e}\"}}"))
    }
}
