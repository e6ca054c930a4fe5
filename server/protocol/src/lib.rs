//! Everything that crosses the wire between capture nodes, the aggregator and live clients.
//!
//! Control messages are JSON text frames ([`Control`]); data messages (marker batches, clouds,
//! previews) are compact binary frames ([`Data`]) with a fixed little-endian layout documented in
//! [`binary`]. No IO and no async live here: this crate only says what the bytes mean.

pub mod binary;
pub mod control;
pub mod live;

pub use binary::{CloudMsg, CloudPoint, Data, DecodeError, MarkerBatch, MarkerSample, Preview};
pub use control::{CameraInfo, Control, CorrectionHint, Hello, NodeConfig, Welcome};

/// Major protocol version: peers with another major version are refused.
pub const PROTOCOL_MAJOR: u8 = 1;
/// Minor protocol version: additions that older peers may ignore.
pub const PROTOCOL_MINOR: u8 = 2;

/// The version as it appears in JSON, `"MAJOR.MINOR"`.
pub fn protocol_version() -> String {
    format!("{PROTOCOL_MAJOR}.{PROTOCOL_MINOR}")
}

/// Largest WebSocket message either side accepts, in bytes.
pub const MAX_MESSAGE_BYTES: usize = 2 * 1024 * 1024;
/// Longest node or marker name, in bytes of UTF-8.
pub const MAX_NAME_BYTES: usize = 64;

/// Checks a peer's `"MAJOR.MINOR"` version string against ours.
///
/// Returns a reason fit for a WebSocket close frame when the peer cannot be served.
pub fn check_version(peer: &str) -> Result<(), String> {
    let major = peer
        .split('.')
        .next()
        .and_then(|m| m.parse::<u8>().ok())
        .ok_or_else(|| format!("malformed protocol version {peer:?}, expected \"MAJOR.MINOR\""))?;
    if major != PROTOCOL_MAJOR {
        return Err(format!(
            "protocol version {peer} not supported: this peer speaks {PROTOCOL_MAJOR}.x"
        ));
    }
    Ok(())
}

/// The minor version of a `"MAJOR.MINOR"` string (0 when it has none or it does not parse).
pub fn minor_version(peer: &str) -> u8 {
    peer.split('.')
        .nth(1)
        .and_then(|m| m.parse::<u8>().ok())
        .unwrap_or(0)
}

/// Checks a node or marker name: 1 to [`MAX_NAME_BYTES`] bytes of letters, digits, `-`, `_`, `.`,
/// not starting with `-` (a spreadsheet would take `-1+2` for a formula).
pub fn check_name(what: &str, name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > MAX_NAME_BYTES {
        return Err(format!("{what} must be 1 to {MAX_NAME_BYTES} bytes long"));
    }
    if name.starts_with('-') {
        return Err(format!("{what} {name:?} may not start with '-'"));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
    {
        return Err(format!(
            "{what} {name:?} may hold only letters, digits, '-', '_' and '.'"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions() {
        assert!(check_version("1.0").is_ok());
        assert!(check_version("1.7").is_ok());
        assert!(check_version("2.0").unwrap_err().contains("not supported"));
        assert!(check_version("x").unwrap_err().contains("malformed"));
        assert_eq!(
            (
                minor_version("1.2"),
                minor_version("1"),
                minor_version("1.x")
            ),
            (2, 0, 0)
        );
    }

    #[test]
    fn names() {
        assert!(check_name("node name", "cam-1_a.b").is_ok());
        assert!(check_name("node name", "").is_err());
        assert!(check_name("node name", "a b").is_err());
        assert!(check_name("node name", &"x".repeat(65)).is_err());
        for hostile in [
            "=HYPERLINK(1)",
            "@SUM(1)",
            "+1",
            "-1+2",
            "a\nb",
            "a,b",
            "a\tb",
        ] {
            assert!(check_name("marker name", hostile).is_err(), "{hostile:?}");
        }
    }
}
