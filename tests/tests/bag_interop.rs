//! Bags across implementations. Ours, read by tools that share no code with us:
//! rosbags' AnyReader (also its built-in Jazzy types) and mcap-ros2-support
//! (`tests/python/bag_read_check.py`). And the reverse: a rosbag2 MCAP bag written by
//! rosbags (`tests/python/bag_write_rosbags.py`), read by `BagReader` and by
//! `v2xpnp bag info` (through `v2xpnp_cli::run_args`, the function the binary runs;
//! `cli/tests/bag_info.rs` runs the binary itself).
//!
//! Needs the test tools' Python (`V2XPNP_PYTHON`, made by `scripts/setup.sh`); without
//! it these tests fail, saying so.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_msgs::RosMessage;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, BagWriter, Compression, ReadOptions, WriterOptions};
use v2xpnp_tests::python;
use v2xpnp_tests::sample::sample_seeded;

const T0: u64 = 1_700_000_000_000_000_000;
const STEP: u64 = 100_000_000;
const STEPS: u64 = 20;

/// What was written on one topic: type, count, first and last (log time, message JSON).
#[derive(Debug, Default)]
struct Written {
    type_name: &'static str,
    count: u64,
    first: Option<(u64, u64, Value)>,
    last: Option<(u64, u64, Value)>,
}

#[derive(Debug, Default)]
struct Sample {
    topics: BTreeMap<String, Written>,
}

impl Sample {
    fn write<T: RosMessage>(
        &mut self,
        bag: &mut BagWriter,
        topic: &str,
        log_ns: u64,
        pub_ns: u64,
        msg: &T,
    ) {
        bag.write_with_publish_time(topic, log_ns, pub_ns, msg)
            .unwrap();
        let entry = self.topics.entry(topic.to_string()).or_default();
        entry.type_name = T::TYPE_NAME;
        entry.count += 1;
        let value = (log_ns, pub_ns, serde_json::to_value(msg).unwrap());
        entry.first.get_or_insert_with(|| value.clone());
        entry.last = Some(value);
    }
}

/// Seven topics of six types (Clock, TFMessage twice, PointCloud2, Odometry and two
/// v2xpnp_msgs types) with samples that differ in every field, plus a metadata record.
fn write_sample_bag(mut bag: BagWriter) -> Sample {
    let mut s = Sample::default();
    bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    bag.add_topic::<TFMessage>("/tf", &Qos::reliable(100))
        .unwrap();
    bag.add_topic::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    bag.add_topic::<PointCloud2>("/cav1/lidar/points", &Qos::sensor_data())
        .unwrap();
    bag.add_topic::<Odometry>("/cav1/localization/odometry", &Qos::default())
        .unwrap();
    bag.add_topic::<BevFeature>("/v2x/bev_features", &Qos::default())
        .unwrap();
    bag.add_topic::<AgentState>("/v2x/agent_states", &Qos::default())
        .unwrap();
    s.write(
        &mut bag,
        "/tf_static",
        T0,
        T0,
        &sample_seeded::<TFMessage>(7),
    );
    for i in 0..STEPS {
        let t = T0 + i * STEP;
        let seed = 1000 * (i + 1);
        s.write(
            &mut bag,
            "/clock",
            t,
            t,
            &Clock {
                clock: Time::from_nanos(t as i64),
            },
        );
        s.write(&mut bag, "/tf", t, t, &sample_seeded::<TFMessage>(seed));
        s.write(
            &mut bag,
            "/cav1/lidar/points",
            t + 1,
            t,
            &sample_seeded::<PointCloud2>(seed + 1),
        );
        s.write(
            &mut bag,
            "/cav1/localization/odometry",
            t + 2,
            t,
            &sample_seeded::<Odometry>(seed + 2),
        );
        s.write(
            &mut bag,
            "/v2x/agent_states",
            t + 3,
            t + 3,
            &sample_seeded::<AgentState>(seed + 3),
        );
        s.write(
            &mut bag,
            "/v2x/bev_features",
            t + 4,
            t + 3,
            &sample_seeded::<BevFeature>(seed + 4),
        );
    }
    let entries = BTreeMap::from([("occlusion_fraction".to_string(), "0.31".to_string())]);
    bag.write_metadata("v2xpnp_sim", entries).unwrap();
    bag.finish().unwrap();
    s
}

/// Equal JSON, numbers compared as f64 to 1e-6 relative (f32 fields print differently
/// in Rust and Python).
fn assert_close(actual: &Value, expected: &Value, at: &str) {
    match (actual, expected) {
        (Value::Object(a), Value::Object(e)) => {
            let (ka, ke): (Vec<_>, Vec<_>) = (a.keys().collect(), e.keys().collect());
            assert_eq!(ka, ke, "{at}: fields");
            for (k, v) in e {
                assert_close(&a[k], v, &format!("{at}.{k}"));
            }
        }
        (Value::Array(a), Value::Array(e)) => {
            assert_eq!(a.len(), e.len(), "{at}: length");
            for (i, (x, y)) in a.iter().zip(e).enumerate() {
                assert_close(x, y, &format!("{at}[{i}]"));
            }
        }
        (Value::Number(a), Value::Number(e)) => {
            let (a, e) = (a.as_f64().unwrap(), e.as_f64().unwrap());
            assert!(
                (a - e).abs() <= 1e-6 * e.abs().max(1e-30),
                "{at}: {a} != {e}"
            );
        }
        (a, e) => assert_eq!(a, e, "{at}"),
    }
}

fn run_json(script: &str, args: &[&Path]) -> Value {
    let out = python::run_script(script, args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{script} failed ({}):\n{stderr}",
        out.status
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{script} printed no JSON ({e}):\n{stderr}"))
}

fn check_python_readers(bag: &Path, written: &Sample) {
    let seen = run_json("bag_read_check.py", &[bag]);
    let (rb, mr) = (&seen["rosbags"], &seen["mcap_ros2"]);
    let total: u64 = written.topics.values().map(|w| w.count).sum();
    let last_ns = T0 + (STEPS - 1) * STEP + 4;
    assert_eq!(rb["message_count"], total, "{}", bag.display());
    assert_eq!(rb["start_time"], T0);
    // rosbags reports the end as one past the last message.
    assert_eq!(rb["end_time"], last_ns + 1);
    assert_eq!(rb["duration"], last_ns + 1 - T0);
    assert_eq!(mr["profile"], "ros2");
    assert_eq!(
        mr["metadata"]["v2xpnp_sim"],
        json!({"occlusion_fraction": "0.31"})
    );
    assert_eq!(
        rb["topics"].as_object().unwrap().len(),
        written.topics.len()
    );
    for (topic, w) in &written.topics {
        let at = format!("{} {topic}", bag.display());
        assert_eq!(
            rb["topics"][topic],
            json!({"type": w.type_name, "count": w.count}),
            "{at}"
        );
        let got = &rb["messages"][topic];
        // A QoS profile in metadata.yaml unlike the channel's would make this 0.
        assert_eq!(got["count"], w.count, "{at}: rosbags yielded");
        if !w.type_name.starts_with("v2xpnp_msgs/") {
            assert_eq!(
                got["jazzy_decoded"], w.count,
                "{at}: decoded with rosbags' Jazzy types"
            );
        }
        let ours = &mr["messages"][topic];
        assert_eq!(ours["count"], w.count, "{at}: mcap-ros2 decoded");
        assert_eq!(ours["schema"], w.type_name, "{at}");
        assert_eq!(ours["encoding"], "ros2msg", "{at}");
        assert_eq!(ours["message_encoding"], "cdr", "{at}");
        for (which, expected) in [("first", &w.first), ("last", &w.last)] {
            let (log_ns, pub_ns, msg) = expected.as_ref().unwrap();
            assert_eq!(got[which]["log_time"], *log_ns, "{at} {which}");
            assert_close(&got[which]["msg"], msg, &format!("{at} {which} (rosbags)"));
            assert_eq!(ours[which]["log_time"], *log_ns, "{at} {which}");
            assert_eq!(ours[which]["publish_time"], *pub_ns, "{at} {which}");
            assert_close(
                &ours[which]["msg"],
                msg,
                &format!("{at} {which} (mcap-ros2)"),
            );
        }
    }
}

#[test]
fn our_bags_read_by_rosbags_and_mcap_ros2() {
    let dir = tempfile::tempdir().unwrap();
    let variants = [
        ("folder_zstd", true, WriterOptions::default()),
        (
            "bare_lz4.mcap",
            false,
            WriterOptions::default().compression(Compression::Lz4),
        ),
        // Many small uncompressed chunks: rosbags counts messages per chunk from the
        // message indexes and skips chunks it thinks are empty.
        (
            "folder_small_chunks",
            true,
            WriterOptions::default()
                .compression(Compression::None)
                .chunk_size_bytes(2048),
        ),
    ];
    for (name, folder, options) in variants {
        let path = dir.path().join(name);
        let bag = if folder {
            BagWriter::create_folder(&path, options).unwrap()
        } else {
            BagWriter::create_file(&path, options).unwrap()
        };
        let written = write_sample_bag(bag);
        check_python_readers(&path, &written);
    }
}

#[test]
fn rosbags_drops_a_topic_whose_metadata_qos_differs() {
    // The SPEC's warning, kept true: rosbags matches metadata.yaml's topics to the MCAP
    // channels by QoS as well, and silently yields nothing for a mismatch. Our writer
    // writes one profile to both places; this shows why it must.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("qos");
    let written =
        write_sample_bag(BagWriter::create_folder(&path, WriterOptions::default()).unwrap());
    let yaml_path = path.join("metadata.yaml");
    let yaml = std::fs::read_to_string(&yaml_path).unwrap();
    // /tf is the only topic with depth 100.
    assert_eq!(yaml.matches("depth: 100").count(), 1);
    std::fs::write(&yaml_path, yaml.replace("depth: 100", "depth: 99")).unwrap();
    let seen = run_json("bag_read_check.py", &[&path]);
    let messages = &seen["rosbags"]["messages"];
    assert!(
        messages.get("/tf").is_none(),
        "rosbags now reads /tf despite the QoS mismatch"
    );
    assert_eq!(messages["/clock"]["count"], written.topics["/clock"].count);
    // Our reader takes QoS from the channels and reads it all.
    let bag = BagReader::open(&path).unwrap();
    assert_eq!(
        bag.messages::<TFMessage>("/tf").unwrap().count() as u64,
        STEPS
    );
}

/// Typed messages of `topic` from `bag`, as (log time, JSON).
fn typed<T: RosMessage>(bag: &BagReader, topic: &str) -> Vec<(u64, Value)> {
    bag.messages::<T>(topic)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.log_time_ns, serde_json::to_value(&m.msg).unwrap())
        })
        .collect()
}

#[test]
fn rosbags_bag_read_by_bag_reader_and_cli() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("from_rosbags");
    let msg_dir: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "..",
        "msgs",
        "v2xpnp_msgs",
        "msg",
    ]
    .iter()
    .collect();
    let written = run_json("bag_write_rosbags.py", &[&path, &msg_dir]);
    let topics = written["topics"].as_object().unwrap();

    for opened in [path.clone(), path.join("from_rosbags.mcap")] {
        let bag = BagReader::open(&opened).unwrap();
        assert_eq!(bag.topics().len(), topics.len());
        for (name, w) in topics {
            let info = bag.topic(name).unwrap_or_else(|| panic!("{name} missing"));
            assert_eq!(info.type_name, w["type"], "{name}");
            assert_eq!(info.message_count, w["count"].as_u64().unwrap(), "{name}");
            assert_eq!(info.serialization_format, "cdr");
            let decoded = match info.type_name.as_str() {
                "rosgraph_msgs/msg/Clock" => typed::<Clock>(&bag, name),
                "tf2_msgs/msg/TFMessage" => typed::<TFMessage>(&bag, name),
                "sensor_msgs/msg/PointCloud2" => typed::<PointCloud2>(&bag, name),
                "nav_msgs/msg/Odometry" => typed::<Odometry>(&bag, name),
                "v2xpnp_msgs/msg/AgentState" => typed::<AgentState>(&bag, name),
                other => panic!("unexpected type {other}"),
            };
            assert_eq!(decoded.len() as u64, info.message_count);
            for (which, got) in [
                ("first", decoded.first().unwrap()),
                ("last", decoded.last().unwrap()),
            ] {
                assert_eq!(
                    got.0,
                    w[which]["log_time"].as_u64().unwrap(),
                    "{name} {which}"
                );
                assert_close(&got.1, &w[which]["msg"], &format!("{name} {which}"));
            }
        }
        let tf_static = bag.topic("/tf_static").unwrap();
        assert_eq!(tf_static.offered_qos_profiles, [Qos::transient_local()]);
        // Time-ordered across topics.
        let all: Vec<_> = bag
            .read(&ReadOptions::new())
            .unwrap()
            .map(|m| m.unwrap().log_time_ns)
            .collect();
        assert!(all.windows(2).all(|w| w[0] <= w[1]));
    }

    // `v2xpnp bag info --json` and the text form.
    let mut out = Vec::new();
    v2xpnp_cli::run_args(
        ["v2xpnp", "bag", "info", "--json", path.to_str().unwrap()],
        &mut out,
    )
    .unwrap();
    let info: Value = serde_json::from_slice(&out).unwrap();
    let total: u64 = topics.values().map(|w| w["count"].as_u64().unwrap()).sum();
    let end = T0 + 24 * STEP + 3;
    assert_eq!(info["message_count"], total);
    assert_eq!(info["start_ns"], T0);
    assert_eq!(info["end_ns"], end);
    assert_eq!(info["duration_ns"], end - T0);
    assert_eq!(info["ros_distro"], "rosbags");
    assert_eq!(info["files"][0]["library"], "rosbags-0.11.9");
    for t in info["topics"].as_array().unwrap() {
        let w = &topics[t["name"].as_str().unwrap()];
        assert_eq!(t["type_name"], w["type"]);
        assert_eq!(t["message_count"], w["count"]);
        assert_eq!(t["first_ns"], w["first"]["log_time"]);
        assert_eq!(t["last_ns"], w["last"]["log_time"]);
    }
    let clock = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "/clock")
        .unwrap();
    assert!((clock["frequency_hz"].as_f64().unwrap() - 10.0).abs() < 1e-9);

    let mut out = Vec::new();
    v2xpnp_cli::run_args(["v2xpnp", "bag", "info", path.to_str().unwrap()], &mut out).unwrap();
    let text = String::from_utf8(out).unwrap();
    assert!(
        text.contains("Files:             from_rosbags.mcap ("),
        "{text}"
    );
    assert!(
        text.contains(&format!("Messages:          {total}\n")),
        "{text}"
    );
    assert!(text.contains("Duration:          2.400000003s"), "{text}");
    assert!(text.contains("Topic: /v2x/agent_states"), "{text}");
}
