//! Binary frames of `/ws/live`: previews and clouds relayed to dashboards and other subscribers.
//!
//! Layout: u8 kind (1 preview, 2 cloud), u8 name length N, N bytes of the node's name (UTF-8),
//! then the payload. A preview's payload is a JPEG file. A cloud's payload is a u32 point count,
//! then per point f32 x, y, z (booth frame, metres) and u8 r, g, b and one pad byte: 16 bytes a
//! point, so a browser can view it as typed arrays. The JSON text messages of `/ws/live` are
//! documented in the README and built by the aggregator.

/// Live frame kind of a preview.
pub const LIVE_PREVIEW: u8 = 1;
/// Live frame kind of a cloud.
pub const LIVE_CLOUD: u8 = 2;

fn live_header(kind: u8, node: &str, payload_len: usize) -> Vec<u8> {
    let name = &node.as_bytes()[..node.len().min(255)];
    let mut out = Vec::with_capacity(2 + name.len() + payload_len);
    out.push(kind);
    out.push(name.len() as u8);
    out.extend_from_slice(name);
    out
}

/// A live preview frame.
pub fn live_preview(node: &str, jpeg: &[u8]) -> Vec<u8> {
    let mut out = live_header(LIVE_PREVIEW, node, jpeg.len());
    out.extend_from_slice(jpeg);
    out
}

/// A live cloud frame from booth-frame points.
pub fn live_cloud(node: &str, points: &[([f32; 3], [u8; 3])]) -> Vec<u8> {
    let mut out = live_header(LIVE_CLOUD, node, 4 + points.len() * 16);
    out.extend_from_slice(&(points.len() as u32).to_le_bytes());
    for (p, rgb) in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(rgb);
        out.push(0);
    }
    out
}
