//! Wire-format tests: binary round trips, decoder robustness, and snapshots of the JSON forms.

use boothcap_protocol::{
    CameraInfo, CloudMsg, Control, Data, DecodeError, Hello, MarkerBatch, MarkerSample, NodeConfig,
    Preview, Welcome,
};
use proptest::prelude::*;

fn batch() -> Data {
    Data::Markers(MarkerBatch {
        seq: 42,
        t_capture_ns: 1_765_525_200_123_456_789,
        markers: vec![
            MarkerSample {
                name: "blue".into(),
                flags: 1,
                u_px: 320.25,
                v_px: 240.5,
                area_px: 87,
                position_m: [0.1, -0.2, 1.5],
                sigma_m: [0.0005, 0.0005, 0.0015],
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
    })
}

#[test]
fn marker_batch_round_trip() {
    let msg = batch();
    let bytes = msg.encode();
    let back = Data::decode(&bytes).expect("decodes");
    // NaN != NaN, so compare the encodings.
    assert_eq!(back.encode(), bytes);
    let Data::Markers(b) = back else {
        panic!("kind changed")
    };
    assert_eq!(b.seq, 42);
    assert_eq!(b.markers[0].position_m, [0.1, -0.2, 1.5]);
    assert!(b.markers[0].has_position());
    assert!(!b.markers[1].has_position());
}

#[test]
fn cloud_round_trip_and_quantisation() {
    let pts = vec![
        ([0.1234f32, -1.0, 2.5], [1, 2, 3]),
        ([100.0, 0.0, 0.0], [0, 0, 0]),
    ];
    let c = CloudMsg::quantise(7, 99, 0.001, pts);
    assert_eq!(c.points.len(), 1, "out-of-range point dropped");
    let p = c.position_m(&c.points[0]);
    assert!((p[0] - 0.1234).abs() <= 0.0005);
    let msg = Data::Cloud(c);
    assert_eq!(Data::decode(&msg.encode()).expect("decodes"), msg);
}

#[test]
fn preview_round_trip() {
    let msg = Data::Preview(Preview {
        seq: 1,
        t_capture_ns: 2,
        width: 160,
        height: 120,
        jpeg: vec![0xFF, 0xD8, 0xFF, 0xE0, 1, 2, 3],
    });
    assert_eq!(Data::decode(&msg.encode()).expect("decodes"), msg);
}

fn check_err(bytes: &[u8], expected: &str) {
    let err = Data::decode(bytes).expect_err("must fail").to_string();
    assert!(
        err.contains(expected),
        "{err:?} should contain {expected:?}"
    );
}

#[test]
fn bad_messages_say_what_is_wrong() {
    let good = batch().encode();
    check_err(b"", "too short");
    check_err(b"XX\x01\x01", "bad magic");
    let mut v = good.clone();
    v[2] = 2;
    check_err(&v, "version 2 not supported");
    let mut k = good.clone();
    k[3] = 9;
    check_err(&k, "unknown message kind 9");
    check_err(&good[..good.len() - 3], "sigma z");
    let mut t = good.clone();
    t.push(0);
    check_err(&t, "left over");
    let mut inf = good.clone();
    // u of the first marker sits after header (20), count (1), name length and name (5), flags (1).
    inf[27..31].copy_from_slice(&f32::INFINITY.to_le_bytes());
    check_err(&inf, "pixel position");
    assert!(matches!(
        Data::decode(&vec![0u8; boothcap_protocol::MAX_MESSAGE_BYTES + 1]),
        Err(DecodeError::TooLarge(_))
    ));
}

proptest! {
    // Whatever the network sends, decoding returns (never panics, never allocates unboundedly).
    #[test]
    fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = Data::decode(&bytes);
    }

    // Corrupting any byte of a valid message gives an error or another valid message, never a panic.
    #[test]
    fn mutated_messages_never_panic(pos in 0usize..100, val in any::<u8>()) {
        let mut bytes = batch().encode();
        let i = pos % bytes.len();
        bytes[i] = val;
        let _ = Data::decode(&bytes);
    }

    #[test]
    fn control_parse_never_panics(text in ".{0,200}") {
        let _ = Control::from_json(&text);
    }
}

fn hello() -> Control {
    Control::Hello(Hello {
        protocol: "1.0".into(),
        node: "cam1".into(),
        camera: CameraInfo {
            model: "sim-640x480".into(),
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
            depth_registered: true,
        },
        markers: vec!["blue".into()],
        booth_from_camera: None,
        correction_hint: None,
        boot_id: None,
    })
}

#[test]
fn correction_hint_is_additive() {
    // A hello without it (every node before it, every real camera) parses, and one with it
    // carries it both ways.
    let Control::Hello(old) = hello() else {
        unreachable!()
    };
    assert!(!hello().to_json().contains("correction_hint"));
    let hint = boothcap_protocol::CorrectionHint {
        latency_ns: 41_000_000,
        lens: [0.99, 0.004, 0.99, -0.003, 0.996, -0.002],
    };
    let new = Control::Hello(Hello {
        correction_hint: Some(hint),
        ..old
    });
    let text = new.to_json();
    assert!(
        text.contains(r#""correction_hint":{"latency_ns":41000000"#),
        "{text}"
    );
    assert_eq!(Control::from_json(&text), Ok(new));
}

#[test]
fn boot_id_is_additive() {
    // A 1.0 hello (no boot id) still parses, and a 1.1 hello carries one both ways.
    let Control::Hello(old) = hello() else {
        unreachable!()
    };
    assert_eq!(old.boot_id, None);
    assert!(!hello().to_json().contains("boot_id"));
    let new = Control::Hello(Hello {
        protocol: "1.1".into(),
        boot_id: Some("run-7f3a".into()),
        ..old
    });
    let text = new.to_json();
    assert!(text.contains(r#""boot_id":"run-7f3a""#), "{text}");
    assert_eq!(Control::from_json(&text), Ok(new));
}

#[test]
fn json_forms_snapshot() {
    let all = [
        hello(),
        Control::Welcome(Welcome {
            protocol: "1.0".into(),
            durable_seq: Some(41),
        }),
        Control::Config(NodeConfig {
            markers: vec!["name=blue,h=100..130,s=100..255,v=80..255,radius_m=0.02".into()],
            ..NodeConfig::default()
        }),
        Control::Ping {
            id: 3,
            t_agg_ns: 1_000,
        },
        Control::Pong {
            id: 3,
            t_agg_ns: 1_000,
            t_node_ns: 5_000,
        },
        Control::Ack { seq: 41 },
        Control::Error {
            reason: "rate limit".into(),
        },
    ];
    let text: Vec<String> = all.iter().map(Control::to_json).collect();
    insta::assert_snapshot!(text.join("\n"));
    for (msg, json) in all.iter().zip(&text) {
        assert_eq!(&Control::from_json(json).expect("parses"), msg);
    }
}

#[test]
fn control_errors_name_the_problem() {
    let err = Control::from_json(r#"{"type":"hello","protocol":"1.0"}"#).expect_err("incomplete");
    assert!(err.contains("missing field `node`"), "{err}");
    let err = Control::from_json(r#"{"type":"launch"}"#).expect_err("unknown");
    assert!(err.contains("unknown variant `launch`"), "{err}");
}
