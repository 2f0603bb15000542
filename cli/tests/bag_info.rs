//! Runs the built `v2xpnp` binary: `bag info` on a bag written here, in text and
//! JSON, and the exit code and message for bags it cannot read.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagWriter, WriterOptions};

const T0: u64 = 1_700_000_000_000_000_000;

fn v2xpnp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_v2xpnp"))
        .args(args)
        .output()
        .unwrap()
}

fn write_bag(path: &Path) {
    let mut bag = BagWriter::create_folder(path, WriterOptions::default()).unwrap();
    bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    bag.add_topic::<TFMessage>("/tf", &Qos::default()).unwrap();
    for i in 0..50u64 {
        let t = T0 + i * 20_000_000; // 50 Hz
        bag.write(
            "/clock",
            t,
            &Clock {
                clock: Time::from_nanos(t as i64),
            },
        )
        .unwrap();
        if i % 5 == 0 {
            bag.write("/tf", t, &TFMessage::default()).unwrap();
        }
    }
    bag.write_metadata(
        "v2xpnp_sim",
        [("occlusion_fraction".into(), "0.25".into())].into(),
    )
    .unwrap();
    bag.finish().unwrap();
}

#[test]
fn bag_info_text_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("run1");
    write_bag(&bag);
    let bag_str = bag.to_str().unwrap();

    let out = v2xpnp(&["bag", "info", bag_str]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("Files:             run1_0.mcap ("), "{text}");
    assert!(text.contains("Duration:          0.980000000s"), "{text}");
    assert!(
        text.contains("Start:             2023-11-14T22:13:20.000000000Z (1700000000.000000000)"),
        "{text}"
    );
    assert!(text.contains("Messages:          60"), "{text}");
    assert!(
        text.contains(
            "Topic: /clock | Type: rosgraph_msgs/msg/Clock | Count: 50 | Frequency:    50.000 Hz"
        ),
        "{text}"
    );
    assert!(
        text.contains("\n                   Topic: /tf    | Type: tf2_msgs/msg/TFMessage  |"),
        "{text}"
    );
    assert!(text.contains("Serialization Format: cdr"), "{text}");
    assert!(
        text.contains("Metadata:          v2xpnp_sim: occlusion_fraction=0.25"),
        "{text}"
    );

    let out = v2xpnp(&["bag", "info", "--json", bag_str]);
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["message_count"], 60);
    assert_eq!(json["duration_ns"], 980_000_000u64);
    assert_eq!(json["start_iso"], "2023-11-14T22:13:20.000000000Z");
    let tf = &json["topics"].as_array().unwrap()[1];
    assert_eq!(tf["name"], "/tf");
    assert_eq!(tf["message_count"], 10);
    assert!((tf["frequency_hz"].as_f64().unwrap() - 10.0).abs() < 1e-9);
    assert_eq!(json["metadata"][0]["entries"]["occlusion_fraction"], "0.25");
}

#[test]
fn bag_info_errors_exit_non_zero_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let out = v2xpnp(&["bag", "info", missing.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.starts_with("error: cannot read the bag "), "{err}");
    assert!(
        err.contains("missing.mcap") && err.contains("no such file"),
        "{err}"
    );

    let bag = dir.path().join("run1");
    write_bag(&bag);
    let bytes = std::fs::read(bag.join("run1_0.mcap")).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = v2xpnp(&["bag", "info", cut.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("cut.mcap") && err.contains("truncated"),
        "{err}"
    );

    let out = v2xpnp(&["bag", "nope"]);
    assert!(!out.status.success());
}
