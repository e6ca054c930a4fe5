//! Compact binary data messages: marker batches, clouds and previews.
//!
//! Every message starts with the same 20-byte little-endian header:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 2 | magic `BC` |
//! | 2 | 1 | protocol major version |
//! | 3 | 1 | kind: 1 marker batch, 2 cloud, 3 preview, 4 marker batch with time offsets |
//! | 4 | 8 | `seq`: u64, per node and kind, increasing by one |
//! | 12 | 8 | `t_capture_ns`: i64, capture time in the node's clock |
//!
//! Marker batch payload: u8 count, then per marker: u8 name length, the name (UTF-8), u8 flags,
//! f32 u, f32 v (colour pixel), u32 area in pixels, f32 x, y, z (ball centre in the camera frame,
//! metres; NaN without depth), f32 σx, σy, σz (metres).
//!
//! Marker batch with time offsets (kind 4, protocol 1.2): the same, each marker followed by an
//! i32 `t_offset_ns`, when it was seen after `t_capture_ns` (a rolling shutter exposes the
//! ball's row then), within ±1 s. A batch whose offsets are all zero is sent as kind 1, so
//! nodes of global-shutter sources send what 1.0 and 1.1 peers read.
//!
//! Cloud payload: f32 quantum (metres per unit), u32 count, then per point i16 x, y, z (camera
//! frame, in quanta) and u8 r, g, b: 9 bytes a point.
//!
//! Preview payload: u16 width, u16 height, then a JPEG file to the end of the message.

use thiserror::Error;

use crate::{MAX_MESSAGE_BYTES, MAX_NAME_BYTES, PROTOCOL_MAJOR};

const MAGIC: [u8; 2] = *b"BC";
const HEADER_BYTES: usize = 20;
const KIND_MARKERS: u8 = 1;
const KIND_CLOUD: u8 = 2;
const KIND_PREVIEW: u8 = 3;
const KIND_MARKERS_TIMED: u8 = 4;
/// Largest |`t_offset_ns`| a marker may carry.
const MAX_TIME_OFFSET_NS: i32 = 1_000_000_000;

/// Why bytes are not a valid data message.
#[derive(Debug, Error, PartialEq)]
pub enum DecodeError {
    #[error("message too short: {field} needs {need} more bytes, {left} left")]
    Truncated {
        field: &'static str,
        need: usize,
        left: usize,
    },
    #[error("not a boothcap data message (bad magic)")]
    BadMagic,
    #[error("protocol major version {got} not supported: this peer speaks {PROTOCOL_MAJOR}.x")]
    Version { got: u8 },
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    #[error("message of {0} bytes is over the limit of {MAX_MESSAGE_BYTES}")]
    TooLarge(usize),
    #[error("invalid {field}: {why}")]
    Invalid {
        field: &'static str,
        why: &'static str,
    },
    #[error("{0} bytes left over after the message")]
    Trailing(usize),
}

/// A decoded data message.
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    Markers(MarkerBatch),
    Cloud(CloudMsg),
    Preview(Preview),
}

/// One camera frame's marker measurements.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerBatch {
    pub seq: u64,
    pub t_capture_ns: i64,
    pub markers: Vec<MarkerSample>,
}

/// One marker seen in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerSample {
    pub name: String,
    /// Tracker flags (`boothcap_vision::tracker::flags`).
    pub flags: u8,
    pub u_px: f32,
    pub v_px: f32,
    pub area_px: u32,
    /// Ball centre in the camera frame, metres; NaN when the marker has no depth.
    pub position_m: [f32; 3],
    /// Per-axis standard deviation in the camera frame, metres.
    pub sigma_m: [f32; 3],
    /// When the marker was seen, after the batch's `t_capture_ns`, ns (its row's exposure
    /// under a rolling shutter; 0 with a global shutter). Protocol 1.2; 0 from older nodes.
    pub t_offset_ns: i32,
}

impl MarkerSample {
    /// The time the marker was seen, in the clock of `t_capture_ns` (the batch's time).
    pub fn t_seen_ns(&self, t_capture_ns: i64) -> i64 {
        t_capture_ns.saturating_add(i64::from(self.t_offset_ns))
    }

    /// Whether the sample carries a 3-D position.
    pub fn has_position(&self) -> bool {
        self.position_m.iter().all(|v| v.is_finite())
    }
}

/// A downsampled point cloud in the camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudMsg {
    pub seq: u64,
    pub t_capture_ns: i64,
    /// Metres per quantum of the point coordinates.
    pub quantum_m: f32,
    pub points: Vec<CloudPoint>,
}

/// One quantised cloud point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CloudPoint {
    pub xyz: [i16; 3],
    pub rgb: [u8; 3],
}

impl CloudMsg {
    /// Quantises points given in metres; points outside the representable range are dropped.
    pub fn quantise(
        seq: u64,
        t_capture_ns: i64,
        quantum_m: f32,
        points_m: impl IntoIterator<Item = ([f32; 3], [u8; 3])>,
    ) -> Self {
        let q = |v: f32| {
            let x = (v / quantum_m).round();
            (x.is_finite() && x >= i16::MIN as f32 && x <= i16::MAX as f32).then_some(x as i16)
        };
        let points = points_m
            .into_iter()
            .filter_map(|(p, rgb)| {
                Some(CloudPoint {
                    xyz: [q(p[0])?, q(p[1])?, q(p[2])?],
                    rgb,
                })
            })
            .collect();
        Self {
            seq,
            t_capture_ns,
            quantum_m,
            points,
        }
    }

    /// A point's position in metres.
    pub fn position_m(&self, p: &CloudPoint) -> [f32; 3] {
        p.xyz.map(|v| f32::from(v) * self.quantum_m)
    }
}

/// A small JPEG of the colour frame with the marker mask drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct Preview {
    pub seq: u64,
    pub t_capture_ns: i64,
    pub width: u16,
    pub height: u16,
    pub jpeg: Vec<u8>,
}

fn header(out: &mut Vec<u8>, kind: u8, seq: u64, t_capture_ns: i64) {
    out.extend_from_slice(&MAGIC);
    out.push(PROTOCOL_MAJOR);
    out.push(kind);
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&t_capture_ns.to_le_bytes());
}

fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

impl Data {
    /// Encodes the message. Names longer than [`MAX_NAME_BYTES`] and more than 255 markers are
    /// cut, so encoding never fails; the sender validates names beforehand.
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Data::Markers(b) => {
                let count = b.markers.len().min(255);
                let timed = b.markers[..count].iter().any(|m| m.t_offset_ns != 0);
                let kind = if timed {
                    KIND_MARKERS_TIMED
                } else {
                    KIND_MARKERS
                };
                let mut out = Vec::with_capacity(HEADER_BYTES + 1 + count * 52);
                header(&mut out, kind, b.seq, b.t_capture_ns);
                out.push(count as u8);
                for m in &b.markers[..count] {
                    let name = truncate_utf8(&m.name, MAX_NAME_BYTES);
                    out.push(name.len() as u8);
                    out.extend_from_slice(name.as_bytes());
                    out.push(m.flags);
                    put_f32s(&mut out, &[m.u_px, m.v_px]);
                    out.extend_from_slice(&m.area_px.to_le_bytes());
                    put_f32s(&mut out, &m.position_m);
                    put_f32s(&mut out, &m.sigma_m);
                    if timed {
                        let dt = m.t_offset_ns.clamp(-MAX_TIME_OFFSET_NS, MAX_TIME_OFFSET_NS);
                        out.extend_from_slice(&dt.to_le_bytes());
                    }
                }
                out
            }
            Data::Cloud(c) => {
                let mut out = Vec::with_capacity(HEADER_BYTES + 8 + c.points.len() * 9);
                header(&mut out, KIND_CLOUD, c.seq, c.t_capture_ns);
                out.extend_from_slice(&c.quantum_m.to_le_bytes());
                out.extend_from_slice(&(c.points.len() as u32).to_le_bytes());
                for p in &c.points {
                    for v in p.xyz {
                        out.extend_from_slice(&v.to_le_bytes());
                    }
                    out.extend_from_slice(&p.rgb);
                }
                out
            }
            Data::Preview(p) => {
                let mut out = Vec::with_capacity(HEADER_BYTES + 4 + p.jpeg.len());
                header(&mut out, KIND_PREVIEW, p.seq, p.t_capture_ns);
                out.extend_from_slice(&p.width.to_le_bytes());
                out.extend_from_slice(&p.height.to_le_bytes());
                out.extend_from_slice(&p.jpeg);
                out
            }
        }
    }

    /// Decodes a message, checking every length against what is left and every value read.
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        if bytes.len() > MAX_MESSAGE_BYTES {
            return Err(DecodeError::TooLarge(bytes.len()));
        }
        let mut r = Reader { bytes, pos: 0 };
        if r.take("magic", 2)? != MAGIC {
            return Err(DecodeError::BadMagic);
        }
        let major = r.u8("version")?;
        if major != PROTOCOL_MAJOR {
            return Err(DecodeError::Version { got: major });
        }
        let kind = r.u8("kind")?;
        let seq = r.u64("seq")?;
        let t_capture_ns = r.i64("t_capture_ns")?;
        let data = match kind {
            KIND_MARKERS | KIND_MARKERS_TIMED => {
                let timed = kind == KIND_MARKERS_TIMED;
                let count = r.u8("marker count")? as usize;
                let mut markers = Vec::with_capacity(count);
                for _ in 0..count {
                    let len = r.u8("name length")? as usize;
                    if len == 0 || len > MAX_NAME_BYTES {
                        return Err(DecodeError::Invalid {
                            field: "marker name",
                            why: "length must be 1 to 64 bytes",
                        });
                    }
                    let name = std::str::from_utf8(r.take("marker name", len)?)
                        .map_err(|_| DecodeError::Invalid {
                            field: "marker name",
                            why: "not UTF-8",
                        })?
                        .to_owned();
                    // Names end up in CSV and TRC cells and in the dashboard: the same rule
                    // as node names, so none can hold a formula start or a line break.
                    if crate::check_name("marker name", &name).is_err() {
                        return Err(DecodeError::Invalid {
                            field: "marker name",
                            why: "may hold only letters, digits, '-', '_' and '.', not start with '-'",
                        });
                    }
                    let flags = r.u8("flags")?;
                    let u_px = r.f32("u")?;
                    let v_px = r.f32("v")?;
                    let area_px = r.u32("area")?;
                    let position_m = [r.f32("x")?, r.f32("y")?, r.f32("z")?];
                    let sigma_m = [r.f32("sigma x")?, r.f32("sigma y")?, r.f32("sigma z")?];
                    let t_offset_ns = if timed { r.i32("time offset")? } else { 0 };
                    if t_offset_ns.unsigned_abs() > MAX_TIME_OFFSET_NS.unsigned_abs() {
                        return Err(DecodeError::Invalid {
                            field: "time offset",
                            why: "must be within ±1 s",
                        });
                    }
                    if !(u_px.is_finite() && v_px.is_finite()) {
                        return Err(DecodeError::Invalid {
                            field: "pixel position",
                            why: "not finite",
                        });
                    }
                    let pos_finite = position_m.iter().all(|v| v.is_finite());
                    let pos_nan = position_m.iter().all(|v| v.is_nan());
                    if !(pos_finite || pos_nan) {
                        return Err(DecodeError::Invalid {
                            field: "position",
                            why: "must be all finite or all NaN",
                        });
                    }
                    if pos_finite && !sigma_m.iter().all(|s| s.is_finite() && *s > 0.0) {
                        return Err(DecodeError::Invalid {
                            field: "sigma",
                            why: "must be finite and positive",
                        });
                    }
                    markers.push(MarkerSample {
                        name,
                        flags,
                        u_px,
                        v_px,
                        area_px,
                        position_m,
                        sigma_m,
                        t_offset_ns,
                    });
                }
                // One encoding per batch: a batch whose markers carry no offset is kind 1.
                if timed && markers.iter().all(|m| m.t_offset_ns == 0) {
                    return Err(DecodeError::Invalid {
                        field: "kind",
                        why: "a batch with time offsets (kind 4) must carry a non-zero one",
                    });
                }
                Data::Markers(MarkerBatch {
                    seq,
                    t_capture_ns,
                    markers,
                })
            }
            KIND_CLOUD => {
                let quantum_m = r.f32("quantum")?;
                if !(quantum_m.is_finite() && quantum_m > 0.0) {
                    return Err(DecodeError::Invalid {
                        field: "quantum",
                        why: "must be finite and positive",
                    });
                }
                let count = r.u32("point count")? as usize;
                let need = count.checked_mul(9).ok_or(DecodeError::Invalid {
                    field: "point count",
                    why: "overflows",
                })?;
                let body = r.take("points", need)?;
                let points = body
                    .chunks_exact(9)
                    .map(|c| CloudPoint {
                        xyz: [
                            i16::from_le_bytes([c[0], c[1]]),
                            i16::from_le_bytes([c[2], c[3]]),
                            i16::from_le_bytes([c[4], c[5]]),
                        ],
                        rgb: [c[6], c[7], c[8]],
                    })
                    .collect();
                Data::Cloud(CloudMsg {
                    seq,
                    t_capture_ns,
                    quantum_m,
                    points,
                })
            }
            KIND_PREVIEW => {
                let width = r.u16("width")?;
                let height = r.u16("height")?;
                let jpeg = r.rest().to_vec();
                if jpeg.len() < 4 || jpeg[..2] != [0xFF, 0xD8] {
                    return Err(DecodeError::Invalid {
                        field: "preview",
                        why: "not a JPEG file",
                    });
                }
                Data::Preview(Preview {
                    seq,
                    t_capture_ns,
                    width,
                    height,
                    jpeg,
                })
            }
            other => return Err(DecodeError::UnknownKind(other)),
        };
        let left = r.bytes.len() - r.pos;
        if left != 0 {
            return Err(DecodeError::Trailing(left));
        }
        Ok(data)
    }
}

/// The protocol minor version that reads marker batches with time offsets (kind 4).
pub const TIME_OFFSETS_MINOR: u8 = 2;

/// An encoded message as a peer of minor version `peer_minor` reads it: a marker batch with
/// time offsets becomes a plain batch (the offsets dropped) for a peer older than
/// [`TIME_OFFSETS_MINOR`], which would refuse kind 4; anything else is unchanged.
pub fn for_peer(bytes: &[u8], peer_minor: u8) -> std::borrow::Cow<'_, [u8]> {
    if peer_minor >= TIME_OFFSETS_MINOR || bytes.get(3) != Some(&KIND_MARKERS_TIMED) {
        return std::borrow::Cow::Borrowed(bytes);
    }
    match Data::decode(bytes) {
        Ok(Data::Markers(mut batch)) => {
            for m in &mut batch.markers {
                m.t_offset_ns = 0;
            }
            std::borrow::Cow::Owned(Data::Markers(batch).encode())
        }
        _ => std::borrow::Cow::Borrowed(bytes),
    }
}

fn truncate_utf8(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], DecodeError> {
        let left = self.bytes.len() - self.pos;
        if n > left {
            return Err(DecodeError::Truncated {
                field,
                need: n,
                left,
            });
        }
        let out = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }
    fn rest(&mut self) -> &'a [u8] {
        let out = &self.bytes[self.pos..];
        self.pos = self.bytes.len();
        out
    }
    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(field, N)?);
        Ok(out)
    }
    fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.take(field, 1)?[0])
    }
    fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }
    fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }
    fn i32(&mut self, field: &'static str) -> Result<i32, DecodeError> {
        Ok(i32::from_le_bytes(self.array(field)?))
    }
    fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }
    fn i64(&mut self, field: &'static str) -> Result<i64, DecodeError> {
        Ok(i64::from_le_bytes(self.array(field)?))
    }
    fn f32(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.array(field)?))
    }
}
