//! ROS 2 messages as CDR bytes (what `ros2 bag` and Foxglove read from MCAP): a small
//! little-endian CDR writer and the few message types the MCAP export writes
//! (`builtin_interfaces/Time`, `std_msgs/Header`, `geometry_msgs/PoseStamped`,
//! `tf2_msgs/TFMessage`, `std_msgs/String`, `sensor_msgs/PointCloud2`), each with its
//! `ros2msg` definition text.
//!
//! CDR here is XCDR1, little-endian, as rmw's Fast DDS and Cyclone DDS serialise: a 4-byte
//! encapsulation header `00 01 00 00`, then each primitive aligned to its own size (counted from
//! the end of the header), strings as a `u32` length that counts the trailing NUL, sequences as
//! a `u32` count and their elements, fixed arrays without a count.

use thiserror::Error;

/// Why a message could not be encoded.
#[derive(Debug, Error, PartialEq)]
pub enum CdrError {
    #[error("{what} has {len} elements, more than a CDR sequence can count")]
    TooLong { what: &'static str, len: usize },
}

/// A CDR (XCDR1, little-endian) message under construction.
#[derive(Debug)]
pub struct Cdr {
    buf: Vec<u8>,
    error: Option<CdrError>,
}

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl Default for Cdr {
    fn default() -> Self {
        Self::new()
    }
}

impl Cdr {
    pub fn new() -> Self {
        Self::with_capacity(64)
    }

    pub fn with_capacity(bytes: usize) -> Self {
        let mut buf = Vec::with_capacity(bytes + 4);
        buf.extend_from_slice(&CDR_LE_HEADER);
        Self { buf, error: None }
    }

    /// Pads with zeros to a multiple of `n` bytes past the encapsulation header.
    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - CDR_LE_HEADER.len();
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.u8(u8::from(v))
    }

    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A sequence's element count (or a string's length).
    pub fn count(&mut self, what: &'static str, len: usize) -> &mut Self {
        match u32::try_from(len) {
            Ok(n) => self.u32(n),
            Err(_) => {
                self.error.get_or_insert(CdrError::TooLong { what, len });
                self.u32(0)
            }
        }
    }

    /// A string: its length with the NUL, its bytes, the NUL.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.count("a string", s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// A `uint8[]` sequence.
    pub fn byte_sequence(&mut self, data: &[u8]) -> &mut Self {
        self.count("a byte sequence", data.len());
        self.buf.extend_from_slice(data);
        self
    }

    /// The message's bytes, header included.
    pub fn finish(self) -> Result<Vec<u8>, CdrError> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(self.buf),
        }
    }
}

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From ns since the Unix epoch (seconds saturate at `i32`'s range, as ROS 2's do).
    pub fn from_ns(t_ns: i64) -> Self {
        let sec = t_ns.div_euclid(1_000_000_000);
        let nanosec = t_ns.rem_euclid(1_000_000_000) as u32;
        Self {
            sec: sec.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
            nanosec,
        }
    }

    fn encode(&self, c: &mut Cdr) {
        c.i32(self.sec).u32(self.nanosec);
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn encode(&self, c: &mut Cdr) {
        self.stamp.encode(c);
        c.string(&self.frame_id);
    }
}

/// `geometry_msgs/PoseStamped`: a position and an orientation quaternion (x, y, z, w: ROS's
/// order) in `header.frame_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub position: [f64; 3],
    pub orientation_xyzw: [f64; 4],
}

impl PoseStamped {
    pub fn encode(&self) -> Result<Vec<u8>, CdrError> {
        let mut c = Cdr::with_capacity(96);
        self.header.encode(&mut c);
        for v in self.position.iter().chain(&self.orientation_xyzw) {
            c.f64(*v);
        }
        c.finish()
    }
}

/// `geometry_msgs/TransformStamped`: `child_frame_id` in `header.frame_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

/// A `tf2_msgs/TFMessage` of `transforms`.
pub fn tf_message(transforms: &[TransformStamped]) -> Result<Vec<u8>, CdrError> {
    let mut c = Cdr::with_capacity(16 + transforms.len() * 120);
    c.count("a TFMessage", transforms.len());
    for t in transforms {
        t.header.encode(&mut c);
        c.string(&t.child_frame_id);
        for v in t.translation.iter().chain(&t.rotation_xyzw) {
            c.f64(*v);
        }
    }
    c.finish()
}

/// A `std_msgs/String`.
pub fn string_message(data: &str) -> Result<Vec<u8>, CdrError> {
    let mut c = Cdr::with_capacity(8 + data.len());
    c.string(data);
    c.finish()
}

/// `sensor_msgs/PointField`'s `datatype` of a 32-bit float.
pub const POINT_FIELD_FLOAT32: u8 = 7;

/// One `sensor_msgs/PointField`.
#[derive(Clone, Debug, PartialEq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// `sensor_msgs/PointCloud2`, unorganised (`height` 1) when written by [`PointCloud2::xyz_rgb`].
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud2 {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    pub is_dense: bool,
}

impl PointCloud2 {
    /// Points as `x y z rgb` float32s, 16 bytes each: `rgb` packed as PCL and RViz read it
    /// (the float's bytes are b, g, r, 0).
    pub fn xyz_rgb(header: Header, points: &[([f32; 3], [u8; 3])]) -> Self {
        let mut data = Vec::with_capacity(points.len() * 16);
        for (p, [r, g, b]) in points {
            for v in p {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&[*b, *g, *r, 0]);
        }
        let field = |name: &str, offset| PointField {
            name: name.into(),
            offset,
            datatype: POINT_FIELD_FLOAT32,
            count: 1,
        };
        let width = u32::try_from(points.len()).unwrap_or(u32::MAX);
        Self {
            header,
            height: 1,
            width,
            fields: vec![
                field("x", 0),
                field("y", 4),
                field("z", 8),
                field("rgb", 12),
            ],
            is_bigendian: false,
            point_step: 16,
            row_step: width.saturating_mul(16),
            data,
            is_dense: true,
        }
    }

    pub fn encode(&self) -> Result<Vec<u8>, CdrError> {
        let mut c = Cdr::with_capacity(128 + self.data.len());
        self.header.encode(&mut c);
        c.u32(self.height).u32(self.width);
        c.count("a PointCloud2's fields", self.fields.len());
        for f in &self.fields {
            c.string(&f.name).u32(f.offset).u8(f.datatype).u32(f.count);
        }
        c.bool(self.is_bigendian)
            .u32(self.point_step)
            .u32(self.row_step)
            .byte_sequence(&self.data)
            .bool(self.is_dense);
        c.finish()
    }
}

const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";
const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const POINT_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n";
const POSE_MSG: &str = "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n";
const TRANSFORM_MSG: &str =
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n";
const POINT_FIELD_MSG: &str = "uint8 INT8 = 1\nuint8 UINT8 = 2\nuint8 INT16 = 3\n\
     uint8 UINT16 = 4\nuint8 INT32 = 5\nuint8 UINT32 = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
     string name\nuint32 offset\nuint8 datatype\nuint32 count\n";

/// A `ros2msg` schema: the message's own definition, then each type it uses after a line of
/// 80 `=` and `MSG: package/Type` (the layout rosbag2 writes into MCAP).
fn definition(main: &str, used: &[(&str, &str)]) -> String {
    let mut text = main.to_owned();
    for (name, body) in used {
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(name);
        text.push('\n');
        text.push_str(body);
    }
    text
}

/// The schema name and `ros2msg` definition of each message type the export writes.
pub fn pose_stamped_schema() -> (&'static str, String) {
    (
        "geometry_msgs/msg/PoseStamped",
        definition(
            "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
            &[
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
                ("geometry_msgs/Pose", POSE_MSG),
                ("geometry_msgs/Point", POINT_MSG),
                ("geometry_msgs/Quaternion", QUATERNION_MSG),
            ],
        ),
    )
}

pub fn tf_message_schema() -> (&'static str, String) {
    (
        "tf2_msgs/msg/TFMessage",
        definition(
            "geometry_msgs/TransformStamped[] transforms\n",
            &[
                (
                    "geometry_msgs/TransformStamped",
                    "std_msgs/Header header\nstring child_frame_id\n\
                     geometry_msgs/Transform transform\n",
                ),
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
                ("geometry_msgs/Transform", TRANSFORM_MSG),
                ("geometry_msgs/Vector3", POINT_MSG),
                ("geometry_msgs/Quaternion", QUATERNION_MSG),
            ],
        ),
    )
}

pub fn string_schema() -> (&'static str, String) {
    ("std_msgs/msg/String", "string data\n".to_owned())
}

pub fn point_cloud2_schema() -> (&'static str, String) {
    (
        "sensor_msgs/msg/PointCloud2",
        definition(
            "std_msgs/Header header\nuint32 height\nuint32 width\n\
             sensor_msgs/PointField[] fields\nbool is_bigendian\nuint32 point_step\n\
             uint32 row_step\nuint8[] data\nbool is_dense\n",
            &[
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
                ("sensor_msgs/PointField", POINT_FIELD_MSG),
            ],
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(sec: i32, nanosec: u32, frame_id: &str) -> Header {
        Header {
            stamp: Time { sec, nanosec },
            frame_id: frame_id.into(),
        }
    }

    #[test]
    fn time_splits_epoch_nanoseconds() {
        let cases = [
            (0, (0, 0)),
            (1_700_000_000_123_456_789, (1_700_000_000, 123_456_789)),
            (-1, (-1, 999_999_999)),
        ];
        for (t_ns, (sec, nanosec)) in cases {
            assert_eq!(Time::from_ns(t_ns), Time { sec, nanosec }, "{t_ns}");
        }
    }

    #[test]
    fn a_string_message_is_header_length_bytes_and_nul() {
        let got = string_message("spray_on").expect("encodes");
        let mut want = vec![0x00, 0x01, 0x00, 0x00, 9, 0, 0, 0];
        want.extend_from_slice(b"spray_on\0");
        assert_eq!(got, want);
    }

    #[test]
    fn a_pose_stamped_is_encoded_byte_for_byte() {
        let msg = PoseStamped {
            header: header(1, 2, "booth"),
            position: [1.0, -2.0, 0.5],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        };
        // Derived by hand from the CDR rules: offsets count from after the 4-byte header.
        let mut want: Vec<u8> = vec![0x00, 0x01, 0x00, 0x00];
        want.extend_from_slice(&[1, 0, 0, 0]); // 0: stamp.sec
        want.extend_from_slice(&[2, 0, 0, 0]); // 4: stamp.nanosec
        want.extend_from_slice(&[6, 0, 0, 0]); // 8: frame_id length, NUL counted
        want.extend_from_slice(b"booth\0"); // 12..18
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0]); // 18..24: pad to 8 for the float64s
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xf0, 0x3f]); // 24: x = 1.0
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0x00, 0xc0]); // 32: y = -2.0
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xe0, 0x3f]); // 40: z = 0.5
        want.extend_from_slice(&[0; 8]); // 48: qx
        want.extend_from_slice(&[0; 8]); // 56: qy
        want.extend_from_slice(&[0; 8]); // 64: qz
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xf0, 0x3f]); // 72: qw = 1.0
        assert_eq!(msg.encode().expect("encodes"), want);
    }

    #[test]
    fn a_tf_message_aligns_each_transform() {
        let t = |child: &str| TransformStamped {
            header: header(3, 4, "robot"),
            child_frame_id: child.into(),
            translation: [0.0, 0.0, 2.0],
            rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        };
        let got = tf_message(&[t("gun"), t("camera_c1")]).expect("encodes");
        let mut want: Vec<u8> = vec![0x00, 0x01, 0x00, 0x00];
        want.extend_from_slice(&[2, 0, 0, 0]); // 0: two transforms
        want.extend_from_slice(&[3, 0, 0, 0, 4, 0, 0, 0]); // 4: stamp
        want.extend_from_slice(&[6, 0, 0, 0]); // 12: "robot"
        want.extend_from_slice(b"robot\0"); // 16..22
        want.extend_from_slice(&[0, 0]); // 22..24: pad to 4
        want.extend_from_slice(&[4, 0, 0, 0]); // 24: "gun"
        want.extend_from_slice(b"gun\0"); // 28..32, already aligned to 8
        let two = [0, 0, 0, 0, 0, 0, 0, 0x40];
        let one = [0, 0, 0, 0, 0, 0, 0xf0, 0x3f];
        let body = |w: &mut Vec<u8>| {
            w.extend_from_slice(&[0; 16]);
            w.extend_from_slice(&two);
            w.extend_from_slice(&[0; 24]);
            w.extend_from_slice(&one);
        };
        body(&mut want); // 32..88
        want.extend_from_slice(&[3, 0, 0, 0, 4, 0, 0, 0]); // 88: stamp
        want.extend_from_slice(&[6, 0, 0, 0]); // 96
        want.extend_from_slice(b"robot\0"); // 100..106
        want.extend_from_slice(&[0, 0]); // 106..108
        want.extend_from_slice(&[10, 0, 0, 0]); // 108: "camera_c1"
        want.extend_from_slice(b"camera_c1\0"); // 112..122
        want.extend_from_slice(&[0; 6]); // 122..128
        body(&mut want);
        assert_eq!(got, want);
    }

    #[test]
    fn a_point_cloud_packs_rgb_as_pcl_does() {
        let cloud = PointCloud2::xyz_rgb(header(0, 0, "b"), &[([1.0, 2.0, 3.0], [10, 20, 30])]);
        assert_eq!(cloud.data.len(), 16);
        assert_eq!(&cloud.data[12..], &[30, 20, 10, 0]);
        let bytes = cloud.encode().expect("encodes");
        let mut want: Vec<u8> = vec![0x00, 0x01, 0x00, 0x00];
        want.extend_from_slice(&[0; 8]); // 0: stamp
        want.extend_from_slice(&[2, 0, 0, 0]); // 8: "b"
        want.extend_from_slice(b"b\0"); // 12..14
        want.extend_from_slice(&[0, 0]); // 14..16
        want.extend_from_slice(&[1, 0, 0, 0, 1, 0, 0, 0]); // 16: height, width
        want.extend_from_slice(&[4, 0, 0, 0]); // 24: four fields
        for (name, offset) in [("x", 0u8), ("y", 4), ("z", 8)] {
            // name (4 + 2 bytes), pad 2, offset, datatype, pad 3, count: 20 bytes each.
            want.extend_from_slice(&[2, 0, 0, 0]);
            want.extend_from_slice(name.as_bytes());
            want.extend_from_slice(&[0, 0, 0]);
            want.extend_from_slice(&[offset, 0, 0, 0, 7, 0, 0, 0, 1, 0, 0, 0]);
        }
        want.extend_from_slice(&[4, 0, 0, 0]); // "rgb": 4 + 4 bytes
        want.extend_from_slice(b"rgb\0");
        want.extend_from_slice(&[12, 0, 0, 0, 7, 0, 0, 0, 1, 0, 0, 0]);
        want.push(0); // is_bigendian
        want.extend_from_slice(&[0, 0, 0]);
        want.extend_from_slice(&[16, 0, 0, 0, 16, 0, 0, 0]); // point_step, row_step
        want.extend_from_slice(&[16, 0, 0, 0]); // data length
        want.extend_from_slice(&cloud.data);
        want.push(1); // is_dense
        assert_eq!(bytes, want);
    }

    #[test]
    fn schemas_name_every_type_they_use() {
        let (name, text) = tf_message_schema();
        assert_eq!(name, "tf2_msgs/msg/TFMessage");
        for used in [
            "MSG: geometry_msgs/TransformStamped\n",
            "MSG: std_msgs/Header\n",
            "MSG: builtin_interfaces/Time\n",
            "MSG: geometry_msgs/Transform\n",
            "MSG: geometry_msgs/Vector3\n",
            "MSG: geometry_msgs/Quaternion\n",
        ] {
            assert!(text.contains(used), "{used}");
        }
        assert!(text.contains(&format!("\n{}\nMSG: ", "=".repeat(80))));
        assert!(
            pose_stamped_schema()
                .1
                .contains("MSG: geometry_msgs/Pose\n")
        );
        assert!(point_cloud2_schema().1.contains("uint8 FLOAT32 = 7\n"));
    }
}
