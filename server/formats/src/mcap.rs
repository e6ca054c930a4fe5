//! A session as an MCAP file of ROS 2 messages (CDR, `ros2msg` schemas), the layout `ros2 bag`
//! (rosbag2's MCAP storage) and Foxglove read. Topics:
//!
//! - `/tf_static` (`tf2_msgs/msg/TFMessage`): each calibrated camera (`camera_<node>`) in the
//!   session's frame, once, at the session start;
//! - `/tf` (`tf2_msgs/msg/TFMessage`): each rigid body's (tool's) pose per sample, child frame
//!   the tool's name;
//! - `/boothcap/<target>/pose` (`geometry_msgs/msg/PoseStamped`): every fused sample of every
//!   target; a marker without an orientation has the identity quaternion;
//! - `/boothcap/events` (`std_msgs/msg/String`): the session's events by kind (`spray_on`,
//!   `spray_off`, ...);
//! - `/boothcap/cloud` (`sensor_msgs/msg/PointCloud2`): the cloud keyframes, `x y z rgb`
//!   float32, in the session's frame.
//!
//! Every message's `log_time`, `publish_time` and `header.stamp` are its sample's time in ns
//! since the Unix epoch. Chunks are uncompressed (no zstd/lz4 C library in the build).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use thiserror::Error;

use crate::cloud::ColouredPoint;
use crate::ros2::{
    self, CdrError, Header, PointCloud2, PoseStamped, Time, TransformStamped, tf_message,
};
use crate::{PathSample, SessionEvent};

/// Why an MCAP file could not be written.
#[derive(Debug, Error)]
pub enum McapExportError {
    #[error("writing MCAP: {0}")]
    Mcap(#[from] ::mcap::McapError),
    #[error("encoding a ROS 2 message: {0}")]
    Cdr(#[from] CdrError),
}

/// A frame fixed in the session's frame (a calibrated camera): `/tf_static`.
#[derive(Clone, Debug, PartialEq)]
pub struct StaticFrame {
    /// The child frame's name (`camera_<node>`).
    pub child_frame_id: String,
    pub position_m: [f64; 3],
    pub quat_wxyz: [f64; 4],
}

/// One cloud keyframe, its points already in the session's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudFrame {
    pub t_ns: i64,
    pub points: Vec<ColouredPoint>,
}

/// What the MCAP export of a session holds.
#[derive(Clone, Debug, Default)]
pub struct McapSession<'a> {
    /// The frame every pose is in: `booth` or `robot`.
    pub frame_id: &'a str,
    /// When `/tf_static` is stamped (the session start), ns since the Unix epoch.
    pub start_ns: i64,
    pub samples: &'a [PathSample],
    pub events: &'a [SessionEvent],
    pub static_frames: &'a [StaticFrame],
    pub clouds: &'a [CloudFrame],
    /// Written as an MCAP metadata record named `boothcap_session`.
    pub metadata: BTreeMap<String, String>,
}

/// The `/tf_static` child frame name of a camera: ROS names take no `:`, so `camera:<node>`
/// becomes `camera_<node>`.
pub fn camera_frame_id(node: &str) -> String {
    format!("camera_{}", ros_name(node))
}

/// A name fit for a ROS topic or frame segment: letters, digits and `_`; never a leading digit.
pub fn ros_name(name: &str) -> String {
    let mut out: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if out.is_empty() || out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert(0, '_');
    }
    out
}

/// The topic of a target's poses.
pub fn pose_topic(target: &str) -> String {
    format!("/boothcap/{}/pose", ros_name(target))
}

fn epoch_u64(t_ns: i64) -> u64 {
    u64::try_from(t_ns).unwrap_or(0)
}

fn xyzw([w, x, y, z]: [f64; 4]) -> [f64; 4] {
    [x, y, z, w]
}

/// What is written at a time, in the order the file has them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Item {
    Static,
    Cloud(usize),
    Sample(usize),
    Event(usize),
}

/// Writes `session` as MCAP into `out` (which must seek: the summary section points back into
/// the file) and returns `out`.
pub fn write_mcap<W: Write + Seek>(
    out: W,
    session: &McapSession<'_>,
) -> Result<W, McapExportError> {
    let options = ::mcap::WriteOptions::new()
        .compression(None)
        .profile("ros2")
        .library(concat!("boothcap ", env!("CARGO_PKG_VERSION")));
    let mut w = ::mcap::Writer::with_options(out, options)?;
    let no_metadata = BTreeMap::new();
    let schema = |w: &mut ::mcap::Writer<W>, (name, text): (&str, String)| {
        w.add_schema(name, "ros2msg", text.as_bytes())
    };
    let tf_schema = schema(&mut w, ros2::tf_message_schema())?;
    let pose_schema = schema(&mut w, ros2::pose_stamped_schema())?;
    let string_schema = schema(&mut w, ros2::string_schema())?;
    let cloud_schema = schema(&mut w, ros2::point_cloud2_schema())?;

    let frame = session.frame_id;
    let header = |t_ns: i64| Header {
        stamp: Time::from_ns(t_ns),
        frame_id: frame.to_owned(),
    };
    let static_channel = if session.static_frames.is_empty() {
        None
    } else {
        Some(w.add_channel(tf_schema, "/tf_static", "cdr", &no_metadata)?)
    };
    let tf_channel = if session.samples.iter().any(|s| s.orientation.is_some()) {
        Some(w.add_channel(tf_schema, "/tf", "cdr", &no_metadata)?)
    } else {
        None
    };
    let mut pose_channels: BTreeMap<&str, u16> = BTreeMap::new();
    for s in session.samples {
        if !pose_channels.contains_key(s.target.as_str()) {
            let id = w.add_channel(pose_schema, &pose_topic(&s.target), "cdr", &no_metadata)?;
            pose_channels.insert(&s.target, id);
        }
    }
    let events_channel = if session.events.is_empty() {
        None
    } else {
        Some(w.add_channel(string_schema, "/boothcap/events", "cdr", &no_metadata)?)
    };
    let cloud_channel = if session.clouds.is_empty() {
        None
    } else {
        Some(w.add_channel(cloud_schema, "/boothcap/cloud", "cdr", &no_metadata)?)
    };

    // Everything in time order (the static frames first at their time), as players expect.
    let mut items: Vec<(i64, Item)> =
        Vec::with_capacity(1 + session.samples.len() + session.events.len() + session.clouds.len());
    if static_channel.is_some() {
        items.push((session.start_ns, Item::Static));
    }
    items.extend(
        session
            .clouds
            .iter()
            .enumerate()
            .map(|(i, c)| (c.t_ns, Item::Cloud(i))),
    );
    items.extend(
        session
            .samples
            .iter()
            .enumerate()
            .map(|(i, s)| (s.t_ns, Item::Sample(i))),
    );
    items.extend(
        session
            .events
            .iter()
            .enumerate()
            .map(|(i, e)| (e.t_ns, Item::Event(i))),
    );
    items.sort_unstable();

    let mut sequences: BTreeMap<u16, u32> = BTreeMap::new();
    let mut put = |w: &mut ::mcap::Writer<W>, channel_id: u16, t_ns: i64, data: &[u8]| {
        let sequence = sequences.entry(channel_id).or_insert(0);
        *sequence += 1;
        w.write_to_known_channel(
            &::mcap::records::MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: epoch_u64(t_ns),
                publish_time: epoch_u64(t_ns),
            },
            data,
        )
    };
    for (t_ns, item) in items {
        match item {
            Item::Static => {
                let transforms: Vec<TransformStamped> = session
                    .static_frames
                    .iter()
                    .map(|f| TransformStamped {
                        header: header(t_ns),
                        child_frame_id: f.child_frame_id.clone(),
                        translation: f.position_m,
                        rotation_xyzw: xyzw(f.quat_wxyz),
                    })
                    .collect();
                if let Some(channel) = static_channel {
                    put(&mut w, channel, t_ns, &tf_message(&transforms)?)?;
                }
            }
            Item::Cloud(i) => {
                let points: Vec<([f32; 3], [u8; 3])> = session.clouds[i]
                    .points
                    .iter()
                    .map(|p| (p.position_m, p.rgb))
                    .collect();
                let msg = PointCloud2::xyz_rgb(header(t_ns), &points).encode()?;
                if let Some(channel) = cloud_channel {
                    put(&mut w, channel, t_ns, &msg)?;
                }
            }
            Item::Sample(i) => {
                let s = &session.samples[i];
                let orientation = s.orientation.map(xyzw).unwrap_or([0.0, 0.0, 0.0, 1.0]);
                let pose = PoseStamped {
                    header: header(t_ns),
                    position: s.position_m,
                    orientation_xyzw: orientation,
                };
                if let Some(&channel) = pose_channels.get(s.target.as_str()) {
                    put(&mut w, channel, t_ns, &pose.encode()?)?;
                }
                if let (Some(channel), Some(_)) = (tf_channel, s.orientation) {
                    let tf = TransformStamped {
                        header: header(t_ns),
                        child_frame_id: ros_name(&s.target),
                        translation: s.position_m,
                        rotation_xyzw: orientation,
                    };
                    put(&mut w, channel, t_ns, &tf_message(&[tf])?)?;
                }
            }
            Item::Event(i) => {
                if let Some(channel) = events_channel {
                    let msg = ros2::string_message(&session.events[i].kind)?;
                    put(&mut w, channel, t_ns, &msg)?;
                }
            }
        }
    }
    if !session.metadata.is_empty() {
        w.write_metadata(&::mcap::records::Metadata {
            name: "boothcap_session".into(),
            metadata: session.metadata.clone(),
        })?;
    }
    w.finish()?;
    Ok(w.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session_parts() -> (Vec<PathSample>, Vec<SessionEvent>, Vec<StaticFrame>) {
        let t0 = 1_700_000_000_000_000_000;
        let mut samples = Vec::new();
        for k in 0..10i64 {
            let t = t0 + k * 33_333_333;
            samples.push(PathSample::at(t, "blue", [k as f64 * 0.01, 0.2, 1.0]));
            let mut gun = PathSample::at(t, "gun", [0.5, -0.1, 1.1]);
            gun.orientation = Some([0.0, 1.0, 0.0, 0.0]);
            samples.push(gun);
        }
        let events = vec![
            SessionEvent {
                t_ns: t0 + 100_000_000,
                kind: "spray_on".into(),
                source: "api".into(),
            },
            SessionEvent {
                t_ns: t0 + 200_000_000,
                kind: "spray_off".into(),
                source: "api".into(),
            },
        ];
        let cameras = vec![StaticFrame {
            child_frame_id: camera_frame_id("cam1"),
            position_m: [1.0, 2.0, 3.0],
            quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        }];
        (samples, events, cameras)
    }

    #[test]
    fn names_fit_ros() {
        assert_eq!(ros_name("gun"), "gun");
        assert_eq!(ros_name("left-gun.2"), "left_gun_2");
        assert_eq!(ros_name("2nd"), "_2nd");
        assert_eq!(pose_topic("blue"), "/boothcap/blue/pose");
        assert_eq!(camera_frame_id("cam:1"), "camera_cam_1");
    }

    #[test]
    fn every_message_is_on_its_topic_in_time_order() {
        let (samples, events, cameras) = session_parts();
        let clouds = vec![CloudFrame {
            t_ns: samples[4].t_ns,
            points: vec![ColouredPoint {
                position_m: [0.0, 0.0, 0.0],
                rgb: [1, 2, 3],
            }],
        }];
        let session = McapSession {
            frame_id: "booth",
            start_ns: samples[0].t_ns - 1,
            samples: &samples,
            events: &events,
            static_frames: &cameras,
            clouds: &clouds,
            metadata: [("session_id".to_owned(), "7".to_owned())].into(),
        };
        let bytes = write_mcap(std::io::Cursor::new(Vec::new()), &session)
            .expect("writes")
            .into_inner();
        assert!(bytes.starts_with(b"\x89MCAP0\r\n"));
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        let mut last = 0;
        for message in ::mcap::MessageStream::new(&bytes).expect("reads") {
            let m = message.expect("message");
            assert!(m.log_time >= last, "time order");
            last = m.log_time;
            assert_eq!(m.log_time, m.publish_time);
            assert_eq!(m.channel.message_encoding, "cdr");
            let schema = m.channel.schema.as_ref().expect("schema");
            assert_eq!(schema.encoding, "ros2msg");
            assert!(m.data.starts_with(&ros2::CDR_LE_HEADER));
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
            if m.channel.topic == "/boothcap/blue/pose" && m.sequence == 1 {
                let want = PoseStamped {
                    header: Header {
                        stamp: Time::from_ns(samples[0].t_ns),
                        frame_id: "booth".into(),
                    },
                    position: samples[0].position_m,
                    orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                };
                assert_eq!(&m.data[..], &want.encode().expect("encodes")[..]);
                assert_eq!(m.log_time, samples[0].t_ns as u64);
            }
        }
        let want: BTreeMap<String, usize> = [
            ("/boothcap/blue/pose", 10),
            ("/boothcap/gun/pose", 10),
            ("/tf", 10),
            ("/tf_static", 1),
            ("/boothcap/events", 2),
            ("/boothcap/cloud", 1),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
        assert_eq!(counts, want);
    }
}
