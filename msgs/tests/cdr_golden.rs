//! CDR golden bytes, written by hand from the rules (SPEC section 7: header
//! `00 01 00 00`, alignment counted from the end of the header, 8-byte alignment for
//! 64-bit values, strings with a u32 length that counts the NUL, sequences with a u32
//! count, fixed arrays with none, no trailing padding), plus robustness of `decode`
//! against truncated, garbage and mislabelled buffers, and the shape of DEFINITION.
//!
//! In the byte tables the left column is the offset in the body (after the 4-byte
//! encapsulation header), which is where CDR counts alignment from.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use support::sample::sample_seeded;
use v2xpnp_msgs::autoware_perception_msgs::ObjectClassification;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::cdr::{self, CdrError};
use v2xpnp_msgs::geometry_msgs::{
    Point, Point32, Polygon, Pose, PoseWithCovariance, Quaternion, Transform, TransformStamped,
    Vector3,
};
use v2xpnp_msgs::sensor_msgs::{PointCloud2, PointField};
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::unique_identifier_msgs::UUID;
use v2xpnp_msgs::v2xpnp_msgs::GroundTruthObject;
use v2xpnp_msgs::{all_types, for_each_message, RosMessage};

// Hand-derived IEEE 754 little-endian bytes (checked against `to_le_bytes` below).
const F64_0: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00];
const F64_0_5: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xe0, 0x3f];
const F64_1: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf0, 0x3f];
const F64_1_5: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf8, 0x3f];
const F64_2: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40];
const F64_3: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x08, 0x40];
const F64_4: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x10, 0x40];
const F64_M1: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf0, 0xbf];
const F64_M2_5: [u8; 8] = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x04, 0xc0];
const F32_0_5: [u8; 4] = [0x00, 0x00, 0x00, 0x3f];
const F32_1: [u8; 4] = [0x00, 0x00, 0x80, 0x3f];
const F32_2: [u8; 4] = [0x00, 0x00, 0x00, 0x40];
const F32_3: [u8; 4] = [0x00, 0x00, 0x40, 0x40];
const F32_4: [u8; 4] = [0x00, 0x00, 0x80, 0x40];
const F32_5: [u8; 4] = [0x00, 0x00, 0xa0, 0x40];
const F32_6: [u8; 4] = [0x00, 0x00, 0xc0, 0x40];

/// Plain CDR, little-endian.
const LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Plain CDR, big-endian.
const BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// Rows of 8 bytes with their body offsets, so a failing comparison points at a byte.
fn dump(bytes: &[u8]) -> String {
    let (head, body) = bytes.split_at(4.min(bytes.len()));
    let mut s = format!("header {head:02x?}\n");
    for (i, row) in body.chunks(8).enumerate() {
        s.push_str(&format!("{:4}: {row:02x?}\n", i * 8));
    }
    s
}

/// `value` encodes to exactly `expected`, and `expected` decodes to `value`.
fn golden<T: RosMessage>(value: &T, expected: &[u8]) {
    let bytes = cdr::encode(value).unwrap();
    assert_eq!(
        dump(&bytes),
        dump(expected),
        "{}: encoded bytes",
        T::TYPE_NAME
    );
    assert_eq!(
        &cdr::decode::<T>(expected).unwrap(),
        value,
        "{}: decoded",
        T::TYPE_NAME
    );
}

fn unit_pose() -> Pose {
    Pose {
        position: Point {
            x: 1.0,
            y: 2.0,
            z: 3.0,
        },
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    }
}

#[test]
fn hand_derived_float_bytes_are_right() {
    for (v, b) in [
        (0.0, F64_0),
        (0.5, F64_0_5),
        (1.0, F64_1),
        (1.5, F64_1_5),
        (2.0, F64_2),
        (3.0, F64_3),
        (4.0, F64_4),
        (-1.0, F64_M1),
        (-2.5, F64_M2_5),
    ] {
        assert_eq!(f64::to_le_bytes(v), b, "{v}");
    }
    for (v, b) in [(0.5, F32_0_5), (1.0, F32_1), (2.0, F32_2), (3.0, F32_3)] {
        assert_eq!(f32::to_le_bytes(v), b, "{v}");
    }
    for (v, b) in [(4.0, F32_4), (5.0, F32_5), (6.0, F32_6)] {
        assert_eq!(f32::to_le_bytes(v), b, "{v}");
    }
}

#[test]
fn time_is_int32_then_uint32() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0xfe, 0xff, 0xff, 0xff], //  0 sec: int32 -2
        &[0x00, 0x65, 0xcd, 0x1d], //  4 nanosec: uint32 500_000_000 = 0x1dcd6500
    ];
    golden(
        &Time {
            sec: -2,
            nanosec: 500_000_000,
        },
        &parts.concat(),
    );
}

#[test]
fn header_string_length_counts_the_nul() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01, 0x00, 0x00, 0x00], //  0 stamp.sec 1
        &[0x02, 0x00, 0x00, 0x00], //  4 stamp.nanosec 2
        &[0x04, 0x00, 0x00, 0x00], //  8 frame_id length: 3 chars + NUL
        b"map\0",                  // 12 frame_id
    ];
    let header = Header {
        stamp: Time { sec: 1, nanosec: 2 },
        frame_id: "map".into(),
    };
    golden(&header, &parts.concat());

    // The empty string is a length of 1 and a lone NUL.
    let parts: &[&[u8]] = &[
        &LE,
        &[0x00, 0x00, 0x00, 0x00], //  0 stamp.sec 0
        &[0x00, 0x00, 0x00, 0x00], //  4 stamp.nanosec 0
        &[0x01, 0x00, 0x00, 0x00], //  8 frame_id length: NUL only
        &[0x00],                   // 12 frame_id ""
    ];
    golden(&Header::default(), &parts.concat());
}

#[test]
fn point_is_three_float64() {
    let parts: &[&[u8]] = &[
        &LE, &F64_1,    //  0 x 1.0
        &F64_M2_5, //  8 y -2.5
        &F64_3,    // 16 z 3.0
    ];
    golden(
        &Point {
            x: 1.0,
            y: -2.5,
            z: 3.0,
        },
        &parts.concat(),
    );
}

#[test]
fn float64_alignment_is_counted_after_the_encapsulation_header() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01, 0x00, 0x00, 0x00], //  0 header.stamp.sec 1
        &[0x02, 0x00, 0x00, 0x00], //  4 header.stamp.nanosec 2
        &[0x02, 0x00, 0x00, 0x00], //  8 header.frame_id length 2
        b"a\0",                    // 12 header.frame_id
        &[0x00, 0x00],             // 14 padding to 4
        &[0x02, 0x00, 0x00, 0x00], // 16 child_frame_id length 2
        b"b\0",                    // 20 child_frame_id
        // 22: padding to 8 in the body (24). Counted from the buffer start it would
        // be 6 bytes (to buffer offset 32 = body 28): this is the rule under test.
        &[0x00, 0x00],
        &F64_1, // 24 transform.translation.x
        &F64_2, // 32 transform.translation.y
        &F64_3, // 40 transform.translation.z
        &F64_0, // 48 transform.rotation.x
        &F64_0, // 56 transform.rotation.y
        &F64_0, // 64 transform.rotation.z
        &F64_1, // 72 transform.rotation.w
    ];
    let value = TransformStamped {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "a".into(),
        },
        child_frame_id: "b".into(),
        transform: Transform {
            translation: Vector3 {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            },
            rotation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
    };
    golden(&value, &parts.concat());
}

#[test]
fn uint8_then_float32_is_padded_to_4() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01],             // 0 label: uint8 1 (CAR)
        &[0x00, 0x00, 0x00], // 1 padding to 4
        &F32_0_5,            // 4 probability: float32 0.5
    ];
    let value = ObjectClassification {
        label: ObjectClassification::CAR,
        probability: 0.5,
    };
    golden(&value, &parts.concat());
}

#[test]
fn sequence_of_structs_has_a_uint32_count() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x02, 0x00, 0x00, 0x00], //  0 points: count 2
        &F32_1,                    //  4 points[0].x
        &F32_2,                    //  8 points[0].y
        &F32_3,                    // 12 points[0].z
        &F32_4,                    // 16 points[1].x
        &F32_5,                    // 20 points[1].y
        &F32_6,                    // 24 points[1].z
    ];
    let value = Polygon {
        points: vec![
            Point32 {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            },
            Point32 {
                x: 4.0,
                y: 5.0,
                z: 6.0,
            },
        ],
    };
    golden(&value, &parts.concat());

    // An empty sequence is its count alone.
    golden(
        &Polygon::default(),
        &[&LE[..], &[0x00, 0x00, 0x00, 0x00]].concat(),
    );
}

#[test]
fn point_field() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x0a, 0x00, 0x00, 0x00], //  0 name length: 9 chars + NUL
        b"intensity\0",            //  4 name
        &[0x00, 0x00],             // 14 padding to 4
        &[0x10, 0x00, 0x00, 0x00], // 16 offset: uint32 16
        &[0x02],                   // 20 datatype: uint8 2 (UINT8)
        &[0x00, 0x00, 0x00],       // 21 padding to 4
        &[0x01, 0x00, 0x00, 0x00], // 24 count: uint32 1
    ];
    let value = PointField {
        name: "intensity".into(),
        offset: 16,
        datatype: PointField::UINT8,
        count: 1,
    };
    golden(&value, &parts.concat());
}

#[test]
fn point_cloud2_with_uint8_sequence_and_bools() {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01, 0x00, 0x00, 0x00], //  0 header.stamp.sec 1
        &[0x02, 0x00, 0x00, 0x00], //  4 header.stamp.nanosec 2
        &[0x02, 0x00, 0x00, 0x00], //  8 header.frame_id length 2
        b"l\0",                    // 12 header.frame_id
        &[0x00, 0x00],             // 14 padding to 4
        &[0x01, 0x00, 0x00, 0x00], // 16 height 1
        &[0x02, 0x00, 0x00, 0x00], // 20 width 2
        &[0x01, 0x00, 0x00, 0x00], // 24 fields: count 1
        &[0x02, 0x00, 0x00, 0x00], // 28 fields[0].name length 2
        b"x\0",                    // 32 fields[0].name
        &[0x00, 0x00],             // 34 padding to 4
        &[0x00, 0x00, 0x00, 0x00], // 36 fields[0].offset 0
        &[0x07],                   // 40 fields[0].datatype 7 (FLOAT32)
        &[0x00, 0x00, 0x00],       // 41 padding to 4
        &[0x01, 0x00, 0x00, 0x00], // 44 fields[0].count 1
        &[0x00],                   // 48 is_bigendian false
        &[0x00, 0x00, 0x00],       // 49 padding to 4
        &[0x04, 0x00, 0x00, 0x00], // 52 point_step 4
        &[0x08, 0x00, 0x00, 0x00], // 56 row_step 8
        &[0x08, 0x00, 0x00, 0x00], // 60 data: length 8
        &F32_1,                    // 64 data: point 0, x = 1.0f
        &F32_2,                    // 68 data: point 1, x = 2.0f
        &[0x01],                   // 72 is_dense true; 73 bytes, no trailing padding
    ];
    let value = PointCloud2 {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "l".into(),
        },
        height: 1,
        width: 2,
        fields: vec![PointField {
            name: "x".into(),
            offset: 0,
            datatype: PointField::FLOAT32,
            count: 1,
        }],
        is_bigendian: false,
        point_step: 4,
        row_step: 8,
        data: [F32_1, F32_2].concat(),
        is_dense: true,
    };
    golden(&value, &parts.concat());
}

#[test]
fn uuid_is_a_fixed_array_without_length() {
    let uuid: [u8; 16] = std::array::from_fn(|i| 0x10 + i as u8);
    let parts: &[&[u8]] = &[
        &LE,
        &[0x10, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17], //  0 uuid[0..8]
        &[0x18, 0x19, 0x1a, 0x1b, 0x1c, 0x1d, 0x1e, 0x1f], //  8 uuid[8..16]
    ];
    golden(&UUID { uuid }, &parts.concat());
}

#[test]
fn pose_with_covariance_has_a_fixed_float64_36_array() {
    let mut covariance = [0.0; 36];
    covariance[0] = 1.0;
    covariance[7] = 2.0;
    covariance[35] = 0.5;
    let parts: &[&[u8]] = &[
        &LE, &F64_1,    //   0 pose.position.x
        &F64_2,    //   8 pose.position.y
        &F64_3,    //  16 pose.position.z
        &F64_0,    //  24 pose.orientation.x
        &F64_0,    //  32 pose.orientation.y
        &F64_0,    //  40 pose.orientation.z
        &F64_1,    //  48 pose.orientation.w
        &F64_1,    //  56 covariance[0] (no length prefix: fixed size)
        &[0; 48],  //  64 covariance[1..7]
        &F64_2,    // 112 covariance[7]
        &[0; 216], // 120 covariance[8..35]
        &F64_0_5,  // 336 covariance[35]; 344 bytes in all
    ];
    golden(
        &PoseWithCovariance {
            pose: unit_pose(),
            covariance,
        },
        &parts.concat(),
    );
}

fn ground_truth_object() -> GroundTruthObject {
    GroundTruthObject {
        id: 7,
        object_class: GroundTruthObject::CLASS_PEDESTRIAN,
        pose: unit_pose(),
        dimensions: Vector3 {
            x: 4.0,
            y: 2.0,
            z: 1.5,
        },
        velocity: Vector3 {
            x: 0.5,
            y: -1.0,
            z: 0.0,
        },
        is_static: true,
        seen_by: vec!["cav1".into(), "rsu12".into()],
        seen_points: vec![100, 7],
        agent_id: "cav2".into(),
    }
}

fn ground_truth_object_bytes() -> Vec<u8> {
    let parts: &[&[u8]] = &[
        &LE,
        &[0x07, 0x00, 0x00, 0x00], //   0 id: uint32 7
        &[0x01],                   //   4 object_class: uint8 1
        &[0x00, 0x00, 0x00],       //   5 padding to 8 (the next value is a float64)
        &F64_1,                    //   8 pose.position.x
        &F64_2,                    //  16 pose.position.y
        &F64_3,                    //  24 pose.position.z
        &F64_0,                    //  32 pose.orientation.x
        &F64_0,                    //  40 pose.orientation.y
        &F64_0,                    //  48 pose.orientation.z
        &F64_1,                    //  56 pose.orientation.w
        &F64_4,                    //  64 dimensions.x
        &F64_2,                    //  72 dimensions.y
        &F64_1_5,                  //  80 dimensions.z
        &F64_0_5,                  //  88 velocity.x
        &F64_M1,                   //  96 velocity.y
        &F64_0,                    // 104 velocity.z
        &[0x01],                   // 112 is_static: bool true
        &[0x00, 0x00, 0x00],       // 113 padding to 4
        &[0x02, 0x00, 0x00, 0x00], // 116 seen_by: count 2
        &[0x05, 0x00, 0x00, 0x00], // 120 seen_by[0] length: 4 + NUL
        b"cav1\0",                 // 124 seen_by[0]
        &[0x00, 0x00, 0x00],       // 129 padding to 4
        &[0x06, 0x00, 0x00, 0x00], // 132 seen_by[1] length: 5 + NUL
        b"rsu12\0",                // 136 seen_by[1]
        &[0x00, 0x00],             // 142 padding to 4
        &[0x02, 0x00, 0x00, 0x00], // 144 seen_points: count 2
        &[0x64, 0x00, 0x00, 0x00], // 148 seen_points[0] 100
        &[0x07, 0x00, 0x00, 0x00], // 152 seen_points[1] 7
        &[0x05, 0x00, 0x00, 0x00], // 156 agent_id length: 4 + NUL
        b"cav2\0",                 // 160 agent_id; 165 bytes in all
    ];
    parts.concat()
}

#[test]
fn string_sequence_bool_and_uint8_before_float64() {
    golden(&ground_truth_object(), &ground_truth_object_bytes());
}

#[test]
fn a_bool_other_than_0_or_1_is_an_error() {
    let mut bytes = ground_truth_object_bytes();
    bytes[4 + 112] = 2; // is_static
    let err = cdr::decode::<GroundTruthObject>(&bytes).unwrap_err();
    assert!(matches!(err, CdrError::Decode { .. }), "{err}");
}

#[test]
fn big_endian_input_decodes() {
    let parts: &[&[u8]] = &[
        &BE,
        &[0x00, 0x00, 0x00, 0x01], //  0 stamp.sec 1
        &[0x00, 0x00, 0x00, 0x02], //  4 stamp.nanosec 2
        &[0x00, 0x00, 0x00, 0x04], //  8 frame_id length 4
        b"map\0",                  // 12 frame_id
    ];
    let header = Header {
        stamp: Time { sec: 1, nanosec: 2 },
        frame_id: "map".into(),
    };
    assert_eq!(cdr::decode::<Header>(&parts.concat()).unwrap(), header);

    let parts: &[&[u8]] = &[
        &BE,
        &[0x3f, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00], //  0 x 1.0
        &[0xc0, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00], //  8 y -2.5
        &[0x40, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00], // 16 z 3.0
    ];
    assert_eq!(
        cdr::decode::<Point>(&parts.concat()).unwrap(),
        Point {
            x: 1.0,
            y: -2.5,
            z: 3.0
        }
    );
}

#[test]
fn other_encapsulations_are_rejected() {
    let body = cdr::encode(&Point {
        x: 1.0,
        y: 2.0,
        z: 3.0,
    })
    .unwrap()[4..]
        .to_vec();
    // 00 02/00 03: PL_CDR (parameter lists); 00 06/00 07: XCDR2 (CDR2_BE/CDR2_LE);
    // 00 0a/00 0b: XCDR2 delimited; 01 01: not a defined kind.
    for kind in [
        [0x00, 0x02],
        [0x00, 0x03],
        [0x00, 0x06],
        [0x00, 0x07],
        [0x00, 0x0b],
        [0x01, 0x01],
    ] {
        let bytes = [&kind[..], &[0x00, 0x00], &body].concat();
        match cdr::decode::<Point>(&bytes) {
            Err(CdrError::UnsupportedEncapsulation { type_name, kind: k }) => {
                assert_eq!(type_name, "geometry_msgs/msg/Point");
                assert_eq!(k, kind);
            }
            other => panic!("{kind:02x?}: expected UnsupportedEncapsulation, got {other:?}"),
        }
    }
}

#[test]
fn short_buffers_and_trailing_bytes() {
    for len in 0..4 {
        let err = cdr::decode::<Point>(&LE[..len]).unwrap_err();
        assert!(
            matches!(err, CdrError::TooShort { len: l, .. } if l == len),
            "{err}"
        );
    }
    let point = Point {
        x: 1.0,
        y: 2.0,
        z: 3.0,
    };
    let bytes = cdr::encode(&point).unwrap();
    // Up to 3 bytes of alignment padding after the message are tolerated...
    for extra in 1..=3 {
        let padded = [&bytes[..], &vec![0; extra]].concat();
        assert_eq!(cdr::decode::<Point>(&padded).unwrap(), point);
    }
    // ...more means the data is another type.
    for extra in [4, 5, 8, 100] {
        let padded = [&bytes[..], &vec![0xab; extra]].concat();
        match cdr::decode::<Point>(&padded) {
            Err(CdrError::TrailingBytes { extra: e, .. }) => assert_eq!(e, extra),
            other => panic!("{extra} extra bytes: expected TrailingBytes, got {other:?}"),
        }
    }
}

/// Every strict prefix of an encoding is an error (never a panic, never a value),
/// but for a type with a legacy tail (`RosMessage::LEGACY_TAIL_WORDS`: fields added
/// after recordings were made) the one prefix that ends where the tail starts: that
/// is a sample of the old layout (with up to 3 bytes of padding after it), and
/// decodes to the same fields with the tail zero and empty.
fn strict_prefixes_fail<T: RosMessage>() {
    for seed in [0, 1000] {
        let value: T = sample_seeded(seed);
        let bytes = cdr::encode(&value).unwrap();
        assert_eq!(
            cdr::decode::<T>(&bytes).unwrap(),
            value,
            "{} round trip",
            T::TYPE_NAME
        );
        let mut legacy = Vec::new();
        for len in 0..bytes.len() {
            if let Ok(v) = cdr::decode::<T>(&bytes[..len]) {
                let again = cdr::encode(&v).unwrap();
                let body_aligned = 4 + (len - 4).div_ceil(4) * 4;
                if T::LEGACY_TAIL_WORDS > 0
                    && again.len() == body_aligned + 4 * T::LEGACY_TAIL_WORDS
                    && again[..len] == bytes[..len]
                    && again[body_aligned..].iter().all(|b| *b == 0)
                {
                    legacy.push(len);
                    continue;
                }
                panic!(
                    "{}: prefix of {len}/{} bytes decoded to {v:?}",
                    T::TYPE_NAME,
                    bytes.len()
                );
            }
        }
        // The old layout's end, and up to 3 bytes of its alignment padding after
        // it (DDS pads samples to 4).
        let ok = match (legacy.first(), legacy.last()) {
            (None, None) => T::LEGACY_TAIL_WORDS == 0,
            (Some(a), Some(b)) => {
                T::LEGACY_TAIL_WORDS > 0
                    && b - a <= 3
                    && legacy.len() == b - a + 1
                    && (a - 4).div_ceil(4) == (b - 4).div_ceil(4)
            }
            _ => false,
        };
        assert!(ok, "{}: old-layout prefixes at {legacy:?}", T::TYPE_NAME);
    }
}

#[test]
fn every_type_rejects_every_truncation() {
    macro_rules! check {
        ($t:ty) => {
            strict_prefixes_fail::<$t>();
        };
    }
    for_each_message!(check);
}

/// xorshift64*: deterministic garbage without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Random bodies, random byte flips of a real encoding and the wrong byte order: any
/// result but a panic is fine.
fn garbage_never_panics<T: RosMessage>(rng: &mut Rng) {
    let good = cdr::encode(&sample_seeded::<T>(3)).unwrap();
    for _ in 0..100 {
        let len = rng.below(256);
        let body: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        let _ = cdr::decode::<T>(&[&LE[..], &body].concat());
        let _ = cdr::decode::<T>(&[&BE[..], &body].concat());

        let mut flipped = good.clone();
        for _ in 0..1 + rng.below(4) {
            let at = 4 + rng.below(flipped.len() - 4);
            flipped[at] = rng.next() as u8;
        }
        let _ = cdr::decode::<T>(&flipped);
    }
    let swapped = [&BE[..], &good[4..]].concat();
    let _ = cdr::decode::<T>(&swapped);
}

#[test]
fn every_type_survives_garbage() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    macro_rules! check {
        ($t:ty) => {
            garbage_never_panics::<$t>(&mut rng);
        };
    }
    for_each_message!(check);
}

proptest::proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
        use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
        use v2xpnp_msgs::visualization_msgs::MarkerArray;
        let _ = cdr::decode::<MarkerArray>(&bytes);
        let _ = cdr::decode::<PredictedObjects>(&bytes);
        let _ = cdr::decode::<PointCloud2>(&bytes);
        let body = [&LE[..], &bytes].concat();
        let _ = cdr::decode::<MarkerArray>(&body);
        let _ = cdr::decode::<PredictedObjects>(&body);
        let _ = cdr::decode::<PointCloud2>(&body);
    }
}

#[test]
fn point_cloud2_definition_appends_each_dependency_once() {
    let def = PointCloud2::DEFINITION;
    let own = include_str!("../upstream/sensor_msgs/msg/PointCloud2.msg");
    assert!(
        def.starts_with(own),
        "DEFINITION starts with PointCloud2.msg itself"
    );
    let lines: Vec<&str> = def.lines().collect();
    let separator = "=".repeat(80);
    for (dep, text) in [
        (
            "std_msgs/Header",
            include_str!("../upstream/std_msgs/msg/Header.msg"),
        ),
        (
            "builtin_interfaces/Time",
            include_str!("../upstream/builtin_interfaces/msg/Time.msg"),
        ),
        (
            "sensor_msgs/PointField",
            include_str!("../upstream/sensor_msgs/msg/PointField.msg"),
        ),
    ] {
        let header = format!("MSG: {dep}");
        let at: Vec<usize> = (0..lines.len()).filter(|&i| lines[i] == header).collect();
        assert_eq!(at.len(), 1, "`{header}` once in\n{def}");
        assert!(
            at[0] > 0 && lines[at[0] - 1] == separator,
            "80 `=` before `{header}`"
        );
        // The section is the dependency's own text.
        let section = format!("{separator}\n{header}\n{text}");
        assert!(def.contains(&section), "{dep}'s text follows its MSG: line");
    }
    let separators: Vec<&&str> = lines.iter().filter(|l| l.starts_with('=')).collect();
    assert_eq!(separators.len(), 3, "three dependencies, three separators");
    assert!(
        separators.iter().all(|l| **l == separator),
        "separators are exactly 80 `=`"
    );
    assert_eq!(lines.iter().filter(|l| l.starts_with("MSG:")).count(), 3);
}

#[test]
fn every_definition_is_well_formed() {
    let separator = "=".repeat(80);
    for t in all_types() {
        let lines: Vec<&str> = t.definition.lines().collect();
        let mut seen = std::collections::BTreeSet::new();
        for (i, line) in lines.iter().enumerate() {
            if line.starts_with('=') {
                assert_eq!(*line, separator, "{}: separator line {i}", t.type_name);
                let next = lines.get(i + 1).copied().unwrap_or("");
                let dep = next.strip_prefix("MSG: ").unwrap_or_else(|| {
                    panic!("{}: line after a separator is `{next}`", t.type_name)
                });
                assert_eq!(
                    dep.split('/').count(),
                    2,
                    "{}: `MSG: pkg/Type`",
                    t.type_name
                );
                assert!(seen.insert(dep.to_string()), "{}: {dep} twice", t.type_name);
            } else if line.starts_with("MSG:") {
                assert_eq!(lines.get(i.wrapping_sub(1)), Some(&separator.as_str()));
            }
        }
        let own = t.type_name.replace("/msg/", "/");
        assert!(!seen.contains(&own), "{}: lists itself", t.type_name);
    }
}

#[test]
fn diagnostic_array_strings_and_byte_level() {
    use v2xpnp_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
    let value = DiagnosticArray {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: String::new(),
        },
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::WARN,
            name: "n".into(),
            message: String::new(),
            hardware_id: "cav1".into(),
            values: vec![KeyValue {
                key: "k".into(),
                value: "v1".into(),
            }],
        }],
    };
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01, 0x00, 0x00, 0x00], //  0 header.stamp.sec 1
        &[0x02, 0x00, 0x00, 0x00], //  4 header.stamp.nanosec 2
        &[0x01, 0x00, 0x00, 0x00], //  8 header.frame_id length: NUL only
        &[0x00],                   // 12 frame_id ""
        &[0x00, 0x00, 0x00],       // 13 padding to 4
        &[0x01, 0x00, 0x00, 0x00], // 16 status: count 1
        &[0x01],                   // 20 status[0].level: byte WARN
        &[0x00, 0x00, 0x00],       // 21 padding to 4
        &[0x02, 0x00, 0x00, 0x00], // 24 name length: 1 + NUL
        b"n\0",                    // 28 name
        &[0x00, 0x00],             // 30 padding to 4
        &[0x01, 0x00, 0x00, 0x00], // 32 message length: NUL only
        &[0x00],                   // 36 message ""
        &[0x00, 0x00, 0x00],       // 37 padding to 4
        &[0x05, 0x00, 0x00, 0x00], // 40 hardware_id length: 4 + NUL
        b"cav1\0",                 // 44 hardware_id
        &[0x00, 0x00, 0x00],       // 49 padding to 4
        &[0x01, 0x00, 0x00, 0x00], // 52 values: count 1
        &[0x02, 0x00, 0x00, 0x00], // 56 values[0].key length: 1 + NUL
        b"k\0",                    // 60 key
        &[0x00, 0x00],             // 62 padding to 4
        &[0x03, 0x00, 0x00, 0x00], // 64 values[0].value length: 2 + NUL
        b"v1\0",                   // 68 value; 71 bytes in all
    ];
    golden(&value, &parts.concat());
    assert_eq!(
        (
            DiagnosticStatus::OK,
            DiagnosticStatus::WARN,
            DiagnosticStatus::ERROR,
            DiagnosticStatus::STALE
        ),
        (0, 1, 2, 3)
    );
    assert_eq!(
        DiagnosticArray::TYPE_NAME,
        "diagnostic_msgs/msg/DiagnosticArray"
    );
}

#[test]
fn float64_stamped_is_time_then_an_aligned_float64() {
    use v2xpnp_msgs::tier4_debug_msgs::Float64Stamped;
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01, 0x00, 0x00, 0x00], //  0 stamp.sec 1
        &[0x02, 0x00, 0x00, 0x00], //  4 stamp.nanosec 2
        &F64_1_5,                  //  8 data (already 8-aligned); 16 bytes in all
    ];
    let value = Float64Stamped {
        stamp: Time { sec: 1, nanosec: 2 },
        data: 1.5,
    };
    golden(&value, &parts.concat());
    assert_eq!(
        Float64Stamped::DDS_TYPE_NAME,
        "tier4_debug_msgs::msg::dds_::Float64Stamped_"
    );
}

#[test]
fn rosout_log_is_time_level_strings_and_a_line() {
    use v2xpnp_msgs::rcl_interfaces::Log;
    let value = Log {
        stamp: Time { sec: 1, nanosec: 2 },
        level: Log::WARN,
        name: "cav1.agent_node".into(),
        msg: "hi".into(),
        file: "a.rs".into(),
        function: "f".into(),
        line: 7,
    };
    let parts: &[&[u8]] = &[
        &LE,
        &[0x01, 0x00, 0x00, 0x00], //  0 stamp.sec 1
        &[0x02, 0x00, 0x00, 0x00], //  4 stamp.nanosec 2
        &[30],                     //  8 level: uint8 WARN
        &[0x00, 0x00, 0x00],       //  9 padding to 4
        &[0x10, 0x00, 0x00, 0x00], // 12 name length: 15 + NUL
        b"cav1.agent_node\0",      // 16 name
        &[0x03, 0x00, 0x00, 0x00], // 32 msg length: 2 + NUL
        b"hi\0",                   // 36 msg
        &[0x00],                   // 39 padding to 4
        &[0x05, 0x00, 0x00, 0x00], // 40 file length: 4 + NUL
        b"a.rs\0",                 // 44 file
        &[0x00, 0x00, 0x00],       // 49 padding to 4
        &[0x02, 0x00, 0x00, 0x00], // 52 function length: 1 + NUL
        b"f\0",                    // 56 function
        &[0x00, 0x00],             // 58 padding to 4
        &[0x07, 0x00, 0x00, 0x00], // 60 line 7; 64 bytes in all
    ];
    golden(&value, &parts.concat());
    assert_eq!(
        (Log::DEBUG, Log::INFO, Log::WARN, Log::ERROR, Log::FATAL),
        (10, 20, 30, 40, 50)
    );
    assert_eq!(Log::DDS_TYPE_NAME, "rcl_interfaces::msg::dds_::Log_");
}
