//! Golden bytes of every binary wire message: the exact bytes of a small message of each kind,
//! written out by hand from the layouts documented in `binary.rs` and `live.rs` (and checked
//! field by field at the documented offsets below). A change to the encoding (field order,
//! width, endianness) fails here even when encoder and decoder change together, so an old node
//! or dashboard would not be broken unnoticed.

use boothcap_protocol::live::{LIVE_CLOUD, LIVE_PREVIEW, live_cloud, live_preview};
use boothcap_protocol::{
    CloudMsg, CloudPoint, Data, MarkerBatch, MarkerSample, PROTOCOL_MAJOR, Preview,
};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The bytes of a hex literal; whitespace is ignored.
fn unhex(text: &str) -> Vec<u8> {
    let digits: Vec<u8> = text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
    assert!(digits.len().is_multiple_of(2), "odd number of hex digits");
    digits
        .chunks(2)
        .map(|pair| {
            let pair = std::str::from_utf8(pair).expect("ASCII");
            u8::from_str_radix(pair, 16).expect("hex digits")
        })
        .collect()
}

/// Little-endian reads at a byte offset: the layout tables in `binary.rs` and `live.rs`.
fn at<const N: usize>(bytes: &[u8], offset: usize) -> [u8; N] {
    bytes[offset..offset + N].try_into().expect("in range")
}
fn u16_at(bytes: &[u8], offset: usize) -> u16 {
    u16::from_le_bytes(at(bytes, offset))
}
fn u32_at(bytes: &[u8], offset: usize) -> u32 {
    u32::from_le_bytes(at(bytes, offset))
}
fn u64_at(bytes: &[u8], offset: usize) -> u64 {
    u64::from_le_bytes(at(bytes, offset))
}
fn i64_at(bytes: &[u8], offset: usize) -> i64 {
    i64::from_le_bytes(at(bytes, offset))
}
fn f32_at(bytes: &[u8], offset: usize) -> f32 {
    f32::from_le_bytes(at(bytes, offset))
}
fn i16_at(bytes: &[u8], offset: usize) -> i16 {
    i16::from_le_bytes(at(bytes, offset))
}

/// The 20-byte header every data message starts with: magic, major, kind, seq, capture time.
fn check_header(bytes: &[u8], kind: u8, seq: u64, t_capture_ns: i64) {
    assert_eq!(&bytes[0..2], b"BC", "magic at 0");
    assert_eq!(bytes[2], PROTOCOL_MAJOR, "major version at 2");
    assert_eq!(bytes[3], kind, "kind at 3");
    assert_eq!(u64_at(bytes, 4), seq, "seq at 4");
    assert_eq!(i64_at(bytes, 12), t_capture_ns, "t_capture_ns at 12");
}

/// Checks `msg` encodes to `want` (hex, spaces ignored) and decodes back to itself.
fn check(msg: Data, want: &str) {
    let want: String = want.split_whitespace().collect();
    let bytes = msg.encode();
    assert_eq!(hex(&bytes), want, "{msg:?}");
    assert_eq!(Data::decode(&bytes).expect("decodes"), msg);
}

#[test]
fn marker_batch_bytes() {
    check(
        Data::Markers(MarkerBatch {
            seq: 1,
            t_capture_ns: 2,
            markers: vec![MarkerSample {
                name: "b".into(),
                flags: 1,
                u_px: 1.0,
                v_px: 2.0,
                area_px: 3,
                position_m: [0.5, -0.5, 1.0],
                sigma_m: [0.25, 0.25, 0.125],
                t_offset_ns: 0,
            }],
        }),
        // magic "BC", major 1, kind 1, seq, t_capture_ns
        "4243 01 01 0100000000000000 0200000000000000
         01
         01 62 01 0000803f 00000040 03000000
         0000003f 000000bf 0000803f
         0000803e 0000803e 0000003e",
    );
}

#[test]
fn marker_batch_with_time_offsets_bytes() {
    // Protocol 1.2: a marker seen 1 ms after the batch's time (a rolling shutter's row) makes
    // the batch kind 4, each marker followed by its i32 offset; all zero, it stays kind 1.
    let marker = |name: &str, t_offset_ns| MarkerSample {
        name: name.into(),
        flags: 1,
        u_px: 1.0,
        v_px: 2.0,
        area_px: 3,
        position_m: [0.5, -0.5, 1.0],
        sigma_m: [0.25, 0.25, 0.125],
        t_offset_ns,
    };
    check(
        Data::Markers(MarkerBatch {
            seq: 1,
            t_capture_ns: 2,
            markers: vec![marker("b", 1_000_000), marker("c", 0)],
        }),
        "4243 01 04 0100000000000000 0200000000000000
         02
         01 62 01 0000803f 00000040 03000000
         0000003f 000000bf 0000803f
         0000803e 0000803e 0000003e
         40420f00
         01 63 01 0000803f 00000040 03000000
         0000003f 000000bf 0000803f
         0000803e 0000803e 0000003e
         00000000",
    );
    // A 1.1 peer gets the plain batch: the same bytes as kind 1 of offset-free markers.
    let timed = Data::Markers(MarkerBatch {
        seq: 1,
        t_capture_ns: 2,
        markers: vec![marker("b", 1_000_000)],
    })
    .encode();
    let plain = Data::Markers(MarkerBatch {
        seq: 1,
        t_capture_ns: 2,
        markers: vec![marker("b", 0)],
    })
    .encode();
    assert_eq!(
        boothcap_protocol::binary::for_peer(&timed, 1).as_ref(),
        &plain[..]
    );
    assert_eq!(
        boothcap_protocol::binary::for_peer(&timed, 2).as_ref(),
        &timed[..]
    );
    // An offset beyond ±1 s is refused.
    let mut bytes = Data::Markers(MarkerBatch {
        seq: 1,
        t_capture_ns: 2,
        markers: vec![marker("b", 1)],
    })
    .encode();
    let at = bytes.len() - 4;
    bytes[at..].copy_from_slice(&1_000_000_001i32.to_le_bytes());
    assert!(matches!(
        Data::decode(&bytes),
        Err(boothcap_protocol::DecodeError::Invalid {
            field: "time offset",
            ..
        })
    ));
    // One encoding per batch (the fuzz target's round trip found this): kind 4 with every
    // offset zero, or with no markers, is refused rather than read as the kind 1 it encodes to.
    bytes[at..].copy_from_slice(&0i32.to_le_bytes());
    let empty = unhex("4243 01 04 0100000000000000 0200000000000000 00");
    for b in [&bytes, &empty] {
        assert!(
            matches!(
                Data::decode(b),
                Err(boothcap_protocol::DecodeError::Invalid { field: "kind", .. })
            ),
            "{:?}",
            Data::decode(b)
        );
    }
}

#[test]
fn cloud_bytes() {
    check(
        Data::Cloud(CloudMsg {
            seq: 7,
            t_capture_ns: -1,
            quantum_m: 0.5,
            points: vec![
                CloudPoint {
                    xyz: [1, -1, 256],
                    rgb: [255, 0, 16],
                },
                CloudPoint {
                    xyz: [0, 0, 0],
                    rgb: [1, 2, 3],
                },
            ],
        }),
        "4243 01 02 0700000000000000 ffffffffffffffff
         0000003f 02000000
         0100 ffff 0001 ff0010
         0000 0000 0000 010203",
    );
}

#[test]
fn preview_bytes() {
    check(
        Data::Preview(Preview {
            seq: 3,
            t_capture_ns: 0,
            width: 4,
            height: 3,
            jpeg: vec![0xff, 0xd8, 0xff, 0xd9],
        }),
        "4243 01 03 0300000000000000 0000000000000000
         0400 0300 ffd8ffd9",
    );
}

#[test]
fn live_frame_bytes() {
    assert_eq!(
        hex(&live_preview("c1", &[0xff, 0xd8])),
        "0102".to_owned() + "6331ffd8"
    );
    assert_eq!(
        hex(&live_cloud("c", &[([1.0, 2.0, -0.5], [10, 20, 30])])),
        [
            "02", "01", "63", "01000000", "0000803f", "00000040", "000000bf", "0a141e", "00"
        ]
        .concat()
    );
}

/// A batch of two markers, one measured in 3-D and one seen without depth (NaN position), with
/// a sequence number and a capture time whose bytes all differ, so a swapped or shortened field
/// shows.
#[test]
fn marker_batch_of_two_golden_bytes_and_offsets() {
    let golden = unhex(
        "4243 01 01 0807060504030201 15cd853dfe9c9717
         02
         04 626c7565 03 0040a043 00407043 57000000
         0000003f 000080be 0000c03f
         0000003c 0000003c 0000803c
         03 726564 08 00002041 00003041 05000000
         0000c07f 0000c07f 0000c07f
         00000000 00000000 00000000",
    );
    let msg = Data::Markers(MarkerBatch {
        seq: 0x0102_0304_0506_0708,
        t_capture_ns: 1_700_000_000_123_456_789,
        markers: vec![
            MarkerSample {
                name: "blue".into(),
                flags: 3,
                u_px: 320.5,
                v_px: 240.25,
                area_px: 87,
                position_m: [0.5, -0.25, 1.5],
                sigma_m: [0.007_812_5, 0.007_812_5, 0.015_625],
                t_offset_ns: 0,
            },
            MarkerSample {
                name: "red".into(),
                flags: 8,
                u_px: 10.0,
                v_px: 11.0,
                area_px: 5,
                position_m: [f32::NAN; 3],
                sigma_m: [0.0; 3],
                t_offset_ns: 0,
            },
        ],
    });
    assert_eq!(hex(&msg.encode()), hex(&golden), "encoding");

    // The documented layout, field by field: header, u8 count, then per marker u8 name length,
    // the name, u8 flags, f32 u, v, u32 area, f32 x, y, z, f32 σx, σy, σz (38 bytes + name).
    check_header(&golden, 1, 0x0102_0304_0506_0708, 1_700_000_000_123_456_789);
    assert_eq!(golden[20], 2, "marker count at 20");
    assert_eq!(golden[21], 4, "first name length at 21");
    assert_eq!(&golden[22..26], b"blue");
    assert_eq!(golden[26], 3, "flags");
    assert_eq!((f32_at(&golden, 27), f32_at(&golden, 31)), (320.5, 240.25));
    assert_eq!(u32_at(&golden, 35), 87, "area");
    assert_eq!(
        [39, 43, 47].map(|o| f32_at(&golden, o)),
        [0.5, -0.25, 1.5],
        "position"
    );
    assert_eq!(f32_at(&golden, 59), 0.015_625, "σz");
    let second = 21 + 38 + 4;
    assert_eq!(golden[second], 3, "second name length");
    assert_eq!(&golden[second + 1..second + 4], b"red");
    assert_eq!(golden[second + 4], 8, "second flags");
    assert!(
        f32_at(&golden, second + 4 + 1 + 12).is_nan(),
        "no depth: NaN x"
    );
    assert_eq!(
        golden.len(),
        second + 38 + 3,
        "nothing after the last marker"
    );

    // Decodes back to the same message (compared field by field, as NaN != NaN).
    let Data::Markers(back) = Data::decode(&golden).expect("decodes") else {
        panic!("not a marker batch")
    };
    let Data::Markers(sent) = &msg else {
        unreachable!()
    };
    assert_eq!((back.seq, back.t_capture_ns), (sent.seq, sent.t_capture_ns));
    assert_eq!(back.markers[0], sent.markers[0]);
    let (r, s) = (&back.markers[1], &sent.markers[1]);
    assert_eq!(
        (&r.name, r.flags, r.u_px, r.v_px, r.area_px, r.sigma_m),
        (&s.name, s.flags, s.u_px, s.v_px, s.area_px, s.sigma_m)
    );
    assert!(!r.has_position());
    assert_eq!(back.markers.len(), 2);
}

/// A cloud at the node's millimetre quantum, with coordinates whose two bytes differ.
#[test]
fn cloud_golden_bytes_and_offsets() {
    let golden = unhex(
        "4243 01 02 2a00000000000000 15cd853dfe9c9717
         6f12833a 02000000
         d204 18fc c409 0a141e
         ff7f 0080 0000 ffffff",
    );
    let msg = Data::Cloud(CloudMsg {
        seq: 42,
        t_capture_ns: 1_700_000_000_123_456_789,
        quantum_m: 0.001,
        points: vec![
            CloudPoint {
                xyz: [1234, -1000, 2500],
                rgb: [10, 20, 30],
            },
            CloudPoint {
                xyz: [i16::MAX, i16::MIN, 0],
                rgb: [255, 255, 255],
            },
        ],
    });
    assert_eq!(hex(&msg.encode()), hex(&golden), "encoding");
    // Header, f32 quantum at 20, u32 count at 24, then 9 bytes a point from 28: i16 x, y, z and
    // u8 r, g, b.
    check_header(&golden, 2, 42, 1_700_000_000_123_456_789);
    assert_eq!(f32_at(&golden, 20), 0.001, "quantum");
    assert_eq!(u32_at(&golden, 24), 2, "point count");
    assert_eq!(
        [28, 30, 32].map(|o| i16_at(&golden, o)),
        [1234, -1000, 2500]
    );
    assert_eq!(&golden[34..37], &[10, 20, 30], "first colour");
    assert_eq!(i16_at(&golden, 28 + 9 + 2), i16::MIN, "second point's y");
    assert_eq!(golden.len(), 28 + 2 * 9);
    assert_eq!(Data::decode(&golden).expect("decodes"), msg);
}

/// A preview: u16 width and height at 20 and 22, the JPEG file from 24 to the end.
#[test]
fn preview_golden_bytes_and_offsets() {
    let jpeg = [0xff, 0xd8, 0xff, 0xe0, 0x00, 0x10, 0xff, 0xd9];
    let golden = unhex(
        "4243 01 03 0807060504030201 15cd853dfe9c9717
         4001 f000
         ffd8ffe00010ffd9",
    );
    let msg = Data::Preview(Preview {
        seq: 0x0102_0304_0506_0708,
        t_capture_ns: 1_700_000_000_123_456_789,
        width: 320,
        height: 240,
        jpeg: jpeg.to_vec(),
    });
    assert_eq!(hex(&msg.encode()), hex(&golden), "encoding");
    check_header(&golden, 3, 0x0102_0304_0506_0708, 1_700_000_000_123_456_789);
    assert_eq!((u16_at(&golden, 20), u16_at(&golden, 22)), (320, 240));
    assert_eq!(&golden[24..], &jpeg);
    assert_eq!(Data::decode(&golden).expect("decodes"), msg);
}

/// A `/ws/live` frame read by its documented layout (the crate sends these and the dashboard's
/// `live.js` reads them, so there is no decoder here to call): u8 kind, u8 name length N, the
/// name, the payload.
fn read_live(bytes: &[u8]) -> (u8, String, &[u8]) {
    let n = usize::from(bytes[1]);
    let name = std::str::from_utf8(&bytes[2..2 + n]).expect("UTF-8 name");
    (bytes[0], name.to_owned(), &bytes[2 + n..])
}

/// A live cloud's payload: u32 count, then 16 bytes a point: f32 x, y, z, u8 r, g, b, a pad.
fn read_live_cloud(payload: &[u8]) -> Vec<([f32; 3], [u8; 3])> {
    let count = u32_at(payload, 0) as usize;
    assert_eq!(payload.len(), 4 + count * 16, "16 bytes a point");
    (0..count)
        .map(|i| {
            let o = 4 + i * 16;
            assert_eq!(payload[o + 15], 0, "pad byte of point {i}");
            (
                [
                    f32_at(payload, o),
                    f32_at(payload, o + 4),
                    f32_at(payload, o + 8),
                ],
                [payload[o + 12], payload[o + 13], payload[o + 14]],
            )
        })
        .collect()
}

#[test]
fn live_frames_golden_bytes_and_layout() {
    let jpeg = [0xff, 0xd8, 0xff, 0xd9];
    let golden = unhex("01 04 63616d31 ffd8ffd9");
    let frame = live_preview("cam1", &jpeg);
    assert_eq!(hex(&frame), hex(&golden), "preview encoding");
    let (kind, node, payload) = read_live(&golden);
    assert_eq!(
        (kind, node.as_str(), payload),
        (LIVE_PREVIEW, "cam1", &jpeg[..])
    );

    let points = [
        ([0.25, -1.0, 2.5], [10, 20, 30]),
        ([0.0, 0.5, 1.5], [255, 0, 128]),
    ];
    let golden = unhex(
        "02 04 63616d32 02000000
         0000803e 000080bf 00002040 0a141e 00
         00000000 0000003f 0000c03f ff0080 00",
    );
    let frame = live_cloud("cam2", &points);
    assert_eq!(hex(&frame), hex(&golden), "cloud encoding");
    let (kind, node, payload) = read_live(&golden);
    assert_eq!((kind, node.as_str()), (LIVE_CLOUD, "cam2"));
    assert_eq!(read_live_cloud(payload), points);
    // The first point's x sits at 2 + N + 4 = 10, its colour at 22, the second point at 26.
    assert_eq!(f32_at(&golden, 10), 0.25);
    assert_eq!(&golden[22..25], &[10, 20, 30]);
    assert_eq!(f32_at(&golden, 26 + 4), 0.5);
}
