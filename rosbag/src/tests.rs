//! Unit tests: round trips, filtering, ordering, determinism, damaged files.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::{Pose, Quaternion, Transform, TransformStamped, Vector3};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::{PointCloud2, PointField};
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_msgs::{cdr, RosMessage};

use crate::metadata_yaml::MetadataFile;
use crate::*;
use v2xpnp_ros::Qos;

const T0: u64 = 1_700_000_000_000_000_000;
const STEP: u64 = 100_000_000; // 10 Hz

fn header(t: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(t as i64),
        frame_id: frame.to_string(),
    }
}

fn cloud(t: u64, points: usize) -> PointCloud2 {
    let fields = ["x", "y", "z", "intensity"]
        .iter()
        .enumerate()
        .map(|(i, n)| PointField {
            name: n.to_string(),
            offset: 4 * i as u32,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect();
    let data = (0..points * 4)
        .flat_map(|i| (i as f32 * 0.5).to_le_bytes())
        .collect();
    PointCloud2 {
        header: header(t, "cav1/lidar"),
        height: 1,
        width: points as u32,
        fields,
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * points as u32,
        data,
        is_dense: true,
    }
}

fn odometry(t: u64, i: usize) -> Odometry {
    let mut odom = Odometry {
        header: header(t, "map"),
        child_frame_id: "cav1/lidar".into(),
        ..Default::default()
    };
    odom.pose.pose.position.x = i as f64;
    odom.pose.pose.orientation = Quaternion::from_yaw(0.1 * i as f64);
    odom.twist.twist.linear.x = 5.0;
    odom
}

fn tf(t: u64, i: usize) -> TFMessage {
    TFMessage {
        transforms: vec![TransformStamped {
            header: header(t, "map"),
            child_frame_id: "cav1/lidar".into(),
            transform: Transform {
                translation: Vector3 {
                    x: i as f64,
                    y: 0.0,
                    z: 1.8,
                },
                rotation: Quaternion::from_yaw(0.0),
            },
        }],
    }
}

fn bev(t: u64, i: usize) -> BevFeature {
    BevFeature {
        header: header(t, "cav1/lidar"),
        agent_id: "cav1".into(),
        agent_index: 1,
        agent_type: BevFeature::AGENT_CAV,
        sequence: i as u32,
        model_id: "lite-test".into(),
        pose: Pose::default(),
        x_min_m: -10.0,
        x_max_m: 10.0,
        y_min_m: -5.0,
        y_max_m: 5.0,
        resolution_m: 2.5,
        height: 4,
        width: 8,
        channels_full: 4,
        channels: 2,
        communication: BevFeature::COMMUNICATION_ONE_STEP,
        history_frames: 1,
        frames: 1,
        frame_stamps: vec![Time::from_nanos(t as i64)],
        frame_poses: vec![Pose::default()],
        dtype: BevFeature::DTYPE_F32,
        scale: 1.0,
        codec: BevFeature::CODEC_NONE,
        raw_size: 256,
        payload: (0..256).map(|b| b as u8).collect(),
        signature: Vec::new(),
    }
}

/// Writes `steps` steps of five topics (clock, tf, cloud, odometry, bev) at 10 Hz.
fn write_sample(bag: &mut BagWriter, steps: usize) {
    bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    bag.add_topic::<TFMessage>("/tf", &Qos::reliable(100))
        .unwrap();
    bag.add_topic::<PointCloud2>("/cav1/lidar/points", &Qos::sensor_data())
        .unwrap();
    bag.add_topic::<Odometry>("/cav1/localization/odometry", &Qos::default())
        .unwrap();
    bag.add_topic::<BevFeature>("/v2x/bev_features", &Qos::default())
        .unwrap();
    for i in 0..steps {
        let t = T0 + i as u64 * STEP;
        bag.write(
            "/clock",
            t,
            &Clock {
                clock: Time::from_nanos(t as i64),
            },
        )
        .unwrap();
        bag.write("/tf", t, &tf(t, i)).unwrap();
        bag.write("/cav1/lidar/points", t, &cloud(t, 50 + i))
            .unwrap();
        bag.write_with_publish_time("/cav1/localization/odometry", t + 1, t, &odometry(t, i))
            .unwrap();
        bag.write("/v2x/bev_features", t + 2, &bev(t, i)).unwrap();
    }
    let entries = BTreeMap::from([
        ("occlusion_fraction".to_string(), "0.31".to_string()),
        ("seed".to_string(), "7".to_string()),
    ]);
    bag.write_metadata("v2xpnp_sim", entries).unwrap();
}

fn sample_folder(dir: &Path, options: WriterOptions, steps: usize) -> std::path::PathBuf {
    let path = dir.join("sample");
    let mut bag = BagWriter::create_folder(&path, options).unwrap();
    write_sample(&mut bag, steps);
    bag.finish().unwrap();
    path
}

fn sample_file(dir: &Path, name: &str, options: WriterOptions, steps: usize) -> std::path::PathBuf {
    let path = dir.join(name);
    let mut bag = BagWriter::create_file(&path, options).unwrap();
    write_sample(&mut bag, steps);
    bag.finish().unwrap();
    path
}

fn all(bag: &BagReader, options: &ReadOptions) -> Vec<RawMessage> {
    bag.read(options)
        .unwrap()
        .collect::<Result<Vec<_>>>()
        .unwrap()
}

#[test]
fn typed_round_trip_both_layouts() {
    let dir = tempfile::tempdir().unwrap();
    for path in [
        sample_folder(dir.path(), WriterOptions::default(), 20),
        sample_file(dir.path(), "sample.mcap", WriterOptions::default(), 20),
    ] {
        let bag = BagReader::open(&path).unwrap();
        assert_eq!(bag.message_count(), 100);
        let names: Vec<_> = bag.topics().iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "/cav1/lidar/points",
                "/cav1/localization/odometry",
                "/clock",
                "/tf",
                "/v2x/bev_features"
            ]
        );
        let odom = bag.topic("/cav1/localization/odometry").unwrap();
        assert_eq!(odom.type_name, Odometry::TYPE_NAME);
        assert_eq!(odom.serialization_format, "cdr");
        assert_eq!(odom.schema_encoding, "ros2msg");
        assert_eq!(odom.message_count, 20);
        assert_eq!(
            bag.topic("/cav1/lidar/points")
                .unwrap()
                .offered_qos_profiles,
            [Qos::sensor_data()]
        );

        let clouds: Vec<_> = bag
            .messages::<PointCloud2>("/cav1/lidar/points")
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(clouds.len(), 20);
        for (i, c) in clouds.iter().enumerate() {
            let t = T0 + i as u64 * STEP;
            assert_eq!(c.log_time_ns, t);
            assert_eq!(c.msg, cloud(t, 50 + i));
        }
        let odoms: Vec<_> = bag
            .messages::<Odometry>("/cav1/localization/odometry")
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(odoms[7].msg, odometry(T0 + 7 * STEP, 7));
        assert_eq!(
            (odoms[7].log_time_ns, odoms[7].publish_time_ns),
            (T0 + 7 * STEP + 1, T0 + 7 * STEP)
        );
        let bevs: Vec<_> = bag
            .messages::<BevFeature>("/v2x/bev_features")
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(bevs[19].msg, bev(T0 + 19 * STEP, 19));
        let tfs: Vec<_> = bag
            .messages::<TFMessage>("/tf")
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(tfs[3].msg, tf(T0 + 3 * STEP, 3));

        let meta = bag.metadata_record("v2xpnp_sim").unwrap();
        assert_eq!(meta.entries["occlusion_fraction"], "0.31");
        assert_eq!(bag.time_bounds(), Some((T0, T0 + 19 * STEP + 2)));

        // Every message, in log-time order.
        let raw = all(&bag, &ReadOptions::new());
        assert_eq!(raw.len(), 100);
        assert!(raw.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    }
}

#[test]
fn info_reports_topics_times_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = sample_folder(
        dir.path(),
        WriterOptions::default().compression(Compression::Lz4),
        11,
    );
    let info = BagReader::open(&path).unwrap().info().unwrap();
    assert_eq!(info.message_count, 55);
    assert_eq!(info.start_ns, Some(T0));
    assert_eq!(info.end_ns, Some(T0 + 10 * STEP + 2));
    assert_eq!(info.duration_ns, 10 * STEP + 2);
    assert_eq!(info.compression, ["lz4"]);
    assert_eq!(info.ros_distro.as_deref(), Some("jazzy"));
    assert_eq!(info.files.len(), 1);
    assert!(info.files[0].path.ends_with("sample/sample_0.mcap"));
    assert_eq!(info.files[0].library, LIBRARY);
    assert!(info.files[0].indexed);
    let odom = info
        .topics
        .iter()
        .find(|t| t.topic.name == "/cav1/localization/odometry")
        .unwrap();
    assert_eq!(
        (odom.first_ns, odom.last_ns),
        (Some(T0 + 1), Some(T0 + 10 * STEP + 1))
    );
    let hz = odom.frequency_hz().unwrap();
    assert!((hz - 10.0).abs() < 1e-9, "{hz}");
    assert_eq!(info.metadata.len(), 1);
    assert_eq!(info.metadata[0].name, "v2xpnp_sim");
}

#[test]
fn topic_and_time_filters_skip_chunks() {
    let dir = tempfile::tempdir().unwrap();
    // Small chunks: many of them, each covering a few steps.
    let options = WriterOptions::default().chunk_size_bytes(4 * 1024);
    let path = sample_file(dir.path(), "small_chunks.mcap", options, 100);
    let bag = BagReader::open(&path).unwrap();
    let all_blocks = bag.read(&ReadOptions::new()).unwrap().blocks_selected();
    assert!(all_blocks > 20, "{all_blocks} chunks");

    let (start, end) = (T0 + 40 * STEP, T0 + 50 * STEP);
    let mut read = bag
        .read(
            &ReadOptions::new()
                .topics(["/clock", "/tf"])
                .start_ns(start)
                .end_ns(end),
        )
        .unwrap();
    let selected = read.blocks_selected();
    let messages: Vec<_> = read.by_ref().map(|m| m.unwrap()).collect();
    assert_eq!(messages.len(), 20);
    assert!(messages
        .iter()
        .all(|m| (start..end).contains(&m.log_time_ns)));
    assert!(messages
        .iter()
        .all(|m| &*m.topic == "/clock" || &*m.topic == "/tf"));
    assert_eq!(messages[0].log_time_ns, start);
    assert_eq!(&*messages[0].type_name, Clock::TYPE_NAME);
    assert!(
        selected < all_blocks / 4,
        "{selected} of {all_blocks} chunks opened"
    );
    assert_eq!(read.blocks_opened(), selected);

    // [start, end) excludes end; an empty range yields nothing.
    let typed: Vec<_> = bag
        .messages_between::<Clock>("/clock", start, start + STEP)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(typed.len(), 1);
    assert_eq!(
        bag.read(&ReadOptions::new().start_ns(end).end_ns(end))
            .unwrap()
            .count(),
        0
    );

    // Unknown topic and wrong type are errors up front.
    assert!(matches!(
        bag.read(&ReadOptions::new().topics(["/nope"])),
        Err(BagError::UnknownTopic { .. })
    ));
    assert!(matches!(
        bag.messages::<Odometry>("/clock"),
        Err(BagError::TypeMismatch { .. })
    ));
}

#[test]
fn overlapping_chunks_merge_in_log_time_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("overlap.mcap");
    let mut bag =
        BagWriter::create_file(&path, WriterOptions::default().chunk_size_bytes(512)).unwrap();
    bag.add_topic::<Clock>("/a", &Qos::default()).unwrap();
    bag.add_topic::<Clock>("/b", &Qos::default()).unwrap();
    // All of /a, then all of /b over the same times: every chunk of /b overlaps /a's.
    for topic in ["/a", "/b"] {
        for i in 0..200u64 {
            let t = T0 + i * 1000 + u64::from(topic == "/b") * 500;
            bag.write(
                topic,
                t,
                &Clock {
                    clock: Time::from_nanos(t as i64),
                },
            )
            .unwrap();
        }
    }
    // And a few out of order within one chunk.
    bag.add_topic::<Clock>("/c", &Qos::default()).unwrap();
    for t in [T0 + 3, T0 + 1, T0 + 2] {
        bag.write("/c", t, &Clock::default()).unwrap();
    }
    bag.finish().unwrap();
    let reader = BagReader::open(&path).unwrap();
    let messages = all(&reader, &ReadOptions::new());
    assert_eq!(messages.len(), 403);
    assert!(messages
        .windows(2)
        .all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    assert_eq!(&*messages[1].topic, "/c");
}

#[test]
fn output_is_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let options = WriterOptions::default()
            .compression(compression)
            .chunk_size_bytes(16 * 1024);
        let a = sample_file(
            dir.path(),
            &format!("a_{compression:?}.mcap"),
            options.clone(),
            30,
        );
        let b = sample_file(dir.path(), &format!("b_{compression:?}.mcap"), options, 30);
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{compression:?}"
        );
    }
    let a = dir.path().join("fa");
    let b = dir.path().join("fb");
    std::fs::create_dir(&a).unwrap();
    std::fs::create_dir(&b).unwrap();
    let (a, b) = (
        sample_folder(&a, WriterOptions::default(), 30),
        sample_folder(&b, WriterOptions::default(), 30),
    );
    for file in ["sample_0.mcap", "metadata.yaml"] {
        assert_eq!(
            std::fs::read(a.join(file)).unwrap(),
            std::fs::read(b.join(file)).unwrap(),
            "{file}"
        );
    }
}

#[test]
fn metadata_yaml_matches_channels() {
    let dir = tempfile::tempdir().unwrap();
    let path = sample_folder(dir.path(), WriterOptions::default(), 3);
    let text = std::fs::read_to_string(path.join("metadata.yaml")).unwrap();
    let meta: MetadataFile = serde_norway::from_str(&text).unwrap();
    let info = meta.rosbag2_bagfile_information;
    assert_eq!(info.version, 9);
    assert_eq!(info.storage_identifier, "mcap");
    assert_eq!(info.relative_file_paths, ["sample_0.mcap"]);
    assert_eq!(info.message_count, 15);
    assert_eq!(info.starting_time.nanoseconds_since_epoch, T0);
    assert_eq!(info.duration.nanoseconds, 2 * STEP + 2);
    assert!(text.contains("history: keep_last"), "{text}");
    let bag = BagReader::open(&path).unwrap();
    for t in &info.topics_with_message_count {
        let channel = bag.topic(&t.topic_metadata.name).unwrap();
        assert_eq!(t.topic_metadata.type_name, channel.type_name);
        assert_eq!(t.topic_metadata.serialization_format, "cdr");
        assert_eq!(t.message_count, 3);
        // rosbags compares these two; a difference makes it yield nothing.
        assert_eq!(
            t.topic_metadata.offered_qos_profiles,
            channel.offered_qos_profiles
        );
    }
}

#[test]
fn files_without_summary_or_chunks_are_scanned() {
    let dir = tempfile::tempdir().unwrap();
    let reference = sample_file(dir.path(), "ref.mcap", WriterOptions::default(), 10);
    let expected = all(&BagReader::open(&reference).unwrap(), &ReadOptions::new());

    for (name, options) in [
        (
            "no_summary.mcap",
            mcap::WriteOptions::new()
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .emit_statistics(false)
                .emit_chunk_indexes(false)
                .emit_message_indexes(false)
                .emit_metadata_indexes(false)
                .chunk_size(Some(2048)),
        ),
        (
            "unchunked.mcap",
            mcap::WriteOptions::new().use_chunks(false),
        ),
    ] {
        // Copy the reference through the mcap crate with other options.
        let path = dir.path().join(name);
        let source = std::fs::read(&reference).unwrap();
        let mut out = options
            .profile(PROFILE)
            .create(std::io::BufWriter::new(
                std::fs::File::create(&path).unwrap(),
            ))
            .unwrap();
        for m in mcap::MessageStream::new(&source).unwrap() {
            out.write(&m.unwrap()).unwrap();
        }
        out.write_metadata(&mcap::records::Metadata {
            name: "v2xpnp_sim".into(),
            metadata: [("seed".to_string(), "7".to_string())].into(),
        })
        .unwrap();
        out.finish().unwrap();
        drop(out);

        let bag = BagReader::open(&path).unwrap();
        let info = bag.info().unwrap();
        assert!(!info.files[0].indexed, "{name}");
        assert_eq!(info.message_count, 50, "{name}");
        assert_eq!(info.metadata[0].entries["seed"], "7", "{name}");
        assert_eq!(bag.topic("/tf").unwrap().message_count, 10);
        assert_eq!(all(&bag, &ReadOptions::new()), expected, "{name}");
        let clocks = bag
            .messages_between::<Clock>("/clock", T0 + STEP, T0 + 3 * STEP)
            .unwrap();
        assert_eq!(clocks.count(), 2, "{name}");
    }
}

#[test]
fn folder_with_several_files_merges_them() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("split");
    std::fs::create_dir(&folder).unwrap();
    for (k, name) in ["split_0.mcap", "split_1.mcap"].iter().enumerate() {
        let mut bag = BagWriter::create_file(folder.join(name), WriterOptions::default()).unwrap();
        bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
        for i in 0..10u64 {
            // Interleaved in time across the two files.
            let t = T0 + i * 10 + k as u64 * 5;
            bag.write(
                "/clock",
                t,
                &Clock {
                    clock: Time::from_nanos(t as i64),
                },
            )
            .unwrap();
        }
        bag.finish().unwrap();
    }
    let yaml = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  \
                relative_file_paths:\n    - split/split_0.mcap\n    - split_1.mcap\n";
    std::fs::write(folder.join("metadata.yaml"), yaml).unwrap();
    let bag = BagReader::open(&folder).unwrap();
    assert_eq!(bag.files().len(), 2);
    let clocks: Vec<_> = bag
        .messages::<Clock>("/clock")
        .unwrap()
        .map(|m| m.unwrap().log_time_ns)
        .collect();
    let expected: Vec<u64> = (0..20).map(|j| T0 + j * 5).collect();
    assert_eq!(clocks, expected);
    assert_eq!(bag.info().unwrap().topics[0].topic.message_count, 20);
}

#[test]
fn damaged_files_give_errors() {
    let dir = tempfile::tempdir().unwrap();
    let good = sample_file(
        dir.path(),
        "good.mcap",
        WriterOptions::default().chunk_size_bytes(4096),
        20,
    );
    let bytes = std::fs::read(&good).unwrap();

    let half = dir.path().join("half.mcap");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
    let err = BagReader::open(&half).unwrap_err();
    assert!(matches!(err, BagError::Truncated { .. }), "{err}");
    assert!(err.to_string().contains("half.mcap"), "{err}");

    for cut in [3, 8, 20, 100] {
        let path = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let err = BagReader::open(&path).unwrap_err();
        assert!(matches!(err, BagError::Truncated { .. }), "{cut}: {err}");
    }

    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(
        &garbage,
        b"this is not a bag at all, just some text\n".repeat(10),
    )
    .unwrap();
    assert!(matches!(
        BagReader::open(&garbage),
        Err(BagError::NotMcap { .. })
    ));
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    assert!(matches!(
        BagReader::open(&empty),
        Err(BagError::NotMcap { .. })
    ));
    assert!(matches!(
        BagReader::open(dir.path().join("missing.mcap")),
        Err(BagError::NotFound { .. })
    ));
    let not_bag = dir.path().join("not_a_bag");
    std::fs::create_dir(&not_bag).unwrap();
    assert!(matches!(
        BagReader::open(&not_bag),
        Err(BagError::MissingMetadataYaml { .. })
    ));
    std::fs::write(
        not_bag.join("metadata.yaml"),
        "rosbag2_bagfile_information: [1, 2]",
    )
    .unwrap();
    assert!(matches!(
        BagReader::open(&not_bag),
        Err(BagError::MetadataYaml { .. })
    ));
    std::fs::write(
        not_bag.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: sqlite3\n  \
         relative_file_paths: [not_a_bag_0.db3]\n",
    )
    .unwrap();
    assert!(matches!(
        BagReader::open(&not_bag),
        Err(BagError::UnsupportedBag { .. })
    ));

    // A chunk with a flipped byte: the chunk CRC catches it when the chunk is read.
    let mut flipped = bytes.clone();
    let middle = flipped.len() / 3;
    flipped[middle] ^= 0xff;
    let path = dir.path().join("flipped.mcap");
    std::fs::write(&path, &flipped).unwrap();
    let result = BagReader::open(&path)
        .and_then(|bag| bag.read(&ReadOptions::new())?.collect::<Result<Vec<_>>>());
    assert!(result.is_err());

    // Bytes that are not the topic's type: a decode error naming topic and time.
    let path = dir.path().join("bad_cdr.mcap");
    let mut bag = BagWriter::create_file(&path, WriterOptions::default()).unwrap();
    bag.add_topic::<Odometry>("/odom", &Qos::default()).unwrap();
    bag.write_raw("/odom", T0 + 5, &cdr::encode(&Clock::default()).unwrap())
        .unwrap();
    assert!(matches!(
        bag.write_raw("/odom", T0, &[1, 2]),
        Err(BagError::Encode { .. })
    ));
    assert!(matches!(
        bag.write("/odom", T0, &Clock::default()),
        Err(BagError::TypeMismatch { .. })
    ));
    assert!(matches!(
        bag.write("/nope", T0, &Clock::default()),
        Err(BagError::UnknownTopic { .. })
    ));
    bag.finish().unwrap();
    let bag = BagReader::open(&path).unwrap();
    let err = bag
        .messages::<Odometry>("/odom")
        .unwrap()
        .next()
        .unwrap()
        .unwrap_err();
    match &err {
        BagError::Decode {
            topic, log_time_ns, ..
        } => assert_eq!((topic.as_str(), *log_time_ns), ("/odom", T0 + 5)),
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("/odom"), "{err}");
}

#[test]
fn non_ros2_topics_are_rejected_on_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("json.mcap");
    let mut out = mcap::WriteOptions::new()
        .profile("")
        .create(std::io::BufWriter::new(
            std::fs::File::create(&path).unwrap(),
        ))
        .unwrap();
    let schema = out.add_schema("Thing", "jsonschema", b"{}").unwrap();
    let channel = out
        .add_channel(schema, "/json", "json", &BTreeMap::new())
        .unwrap();
    let header = mcap::records::MessageHeader {
        channel_id: channel,
        sequence: 0,
        log_time: 1,
        publish_time: 1,
    };
    out.write_to_known_channel(&header, b"{}").unwrap();
    out.finish().unwrap();
    drop(out);

    let bag = BagReader::open(&path).unwrap();
    assert_eq!(
        bag.info().unwrap().topics[0].topic.serialization_format,
        "json"
    );
    let err = bag.read(&ReadOptions::new()).unwrap_err();
    assert!(
        matches!(err, BagError::UnsupportedEncoding { ref topic, .. } if topic == "/json"),
        "{err}"
    );
}

#[test]
fn writer_refuses_to_overwrite_and_conflicting_topics() {
    let dir = tempfile::tempdir().unwrap();
    let path = sample_file(dir.path(), "x.mcap", WriterOptions::default(), 1);
    assert!(matches!(
        BagWriter::create_file(&path, WriterOptions::default()),
        Err(BagError::AlreadyExists { .. })
    ));
    assert!(matches!(
        BagWriter::create_folder(dir.path(), WriterOptions::default()),
        Err(BagError::AlreadyExists { .. })
    ));
    let mut bag =
        BagWriter::create_file(dir.path().join("y.mcap"), WriterOptions::default()).unwrap();
    bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    assert!(matches!(
        bag.add_topic::<Odometry>("/clock", &Qos::default()),
        Err(BagError::TopicTypeConflict { .. })
    ));
    assert!(bag
        .add_topic::<Clock>("/clock", &Qos::sensor_data())
        .is_err());
    let written = bag.finish().unwrap();
    assert_eq!((written.message_count, written.start_ns), (0, None));
    let info = BagReader::open(dir.path().join("y.mcap"))
        .unwrap()
        .info()
        .unwrap();
    assert_eq!(
        (info.message_count, info.duration_ns, info.start_ns),
        (0, 0, None)
    );
}

#[test]
fn log_times_come_from_the_indexes_and_match_the_messages() {
    let dir = tempfile::tempdir().unwrap();
    let options = WriterOptions::default().chunk_size_bytes(4 * 1024);
    let folder = sample_folder(dir.path(), options, 30);
    let bag = BagReader::open(&folder).unwrap();
    for topic in bag.topics() {
        let expected: Vec<u64> = all(&bag, &ReadOptions::new().topics([topic.name.clone()]))
            .iter()
            .map(|m| m.log_time_ns)
            .collect();
        assert_eq!(
            bag.log_times(&topic.name).unwrap(),
            expected,
            "{}",
            topic.name
        );
    }
    assert!(bag.log_times("/nope").is_err());
}

/// Uncompressed files are read through mcap's `IndexedReader`, compressed ones through
/// our own merge of the chunks: both give the same messages and select the same chunks.
#[test]
fn indexed_reader_and_our_merge_agree() {
    let dir = tempfile::tempdir().unwrap();
    let small = |c| {
        WriterOptions::default()
            .compression(c)
            .chunk_size_bytes(4 * 1024)
    };
    let none = sample_file(dir.path(), "none.mcap", small(Compression::None), 100);
    let zstd = sample_file(dir.path(), "zstd.mcap", small(Compression::Zstd), 100);
    let none = BagReader::open(&none).unwrap();
    let zstd = BagReader::open(&zstd).unwrap();
    assert_eq!(none.info().unwrap().compression, ["none"]);
    assert!(none.info().unwrap().files[0].indexed);
    let (start, end) = (T0 + 40 * STEP, T0 + 50 * STEP);
    for options in [
        ReadOptions::new(),
        ReadOptions::new()
            .topics(["/clock", "/tf"])
            .start_ns(start)
            .end_ns(end),
        ReadOptions::new().topics(["/cav1/lidar/points"]),
        ReadOptions::new()
            .start_ns(start + 1)
            .end_ns(start + STEP + 2),
    ] {
        let messages = all(&none, &options);
        assert!(!messages.is_empty(), "{options:?}");
        assert_eq!(messages, all(&zstd, &options), "{options:?}");
        let (a, b) = (none.read(&options).unwrap(), zstd.read(&options).unwrap());
        assert_eq!(a.blocks_selected(), b.blocks_selected(), "{options:?}");
    }
    // A window opens only its chunks, and the reader opens exactly those it selected.
    let all_chunks = none.read(&ReadOptions::new()).unwrap().blocks_selected();
    let mut read = none
        .read(
            &ReadOptions::new()
                .topics(["/clock", "/tf"])
                .start_ns(start)
                .end_ns(end),
        )
        .unwrap();
    let selected = read.blocks_selected();
    assert_eq!(read.by_ref().count(), 20);
    assert!(selected < all_chunks / 4, "{selected} of {all_chunks}");
    assert_eq!(read.blocks_opened(), selected);
    for topic in none.topics() {
        assert_eq!(
            none.log_times(&topic.name).unwrap(),
            zstd.log_times(&topic.name).unwrap()
        );
    }
    assert_eq!(
        none.read(&ReadOptions::new().start_ns(end).end_ns(start))
            .unwrap()
            .count(),
        0
    );
}

fn clock(nanos: i64) -> Clock {
    Clock {
        clock: Time::from_nanos(nanos),
    }
}

fn clock_value(m: &RawMessage) -> (String, i64) {
    let clock: Clock = cdr::decode(&m.data).unwrap();
    (m.topic.to_string(), clock.clock.as_nanos())
}

#[test]
fn equal_log_times_keep_file_order() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [Compression::None, Compression::Zstd] {
        let path = dir.path().join(format!("ties_{compression:?}.mcap"));
        let options = WriterOptions::default()
            .compression(compression)
            .chunk_size_bytes(512);
        let mut bag = BagWriter::create_file(&path, options).unwrap();
        bag.add_topic::<Clock>("/a", &Qos::default()).unwrap();
        bag.add_topic::<Clock>("/b", &Qos::default()).unwrap();
        // Ten messages at each time, alternating topics, over many chunks (chunk
        // boundaries fall between messages of one time).
        let mut expected = Vec::new();
        for i in 0..200i64 {
            let topic = if i % 2 == 0 { "/a" } else { "/b" };
            bag.write(topic, T0 + (i as u64 / 10) * STEP, &clock(i))
                .unwrap();
            expected.push((topic.to_string(), i));
        }
        bag.finish().unwrap();
        let bag = BagReader::open(&path).unwrap();
        assert!(bag.info().unwrap().files[0].chunk_count > 10);
        let got: Vec<_> = all(&bag, &ReadOptions::new())
            .iter()
            .map(clock_value)
            .collect();
        assert_eq!(got, expected, "{compression:?}");
        let window = ReadOptions::new()
            .start_ns(T0 + 3 * STEP)
            .end_ns(T0 + 5 * STEP);
        let got: Vec<_> = all(&bag, &window).iter().map(clock_value).collect();
        assert_eq!(got, expected[30..50], "{compression:?}");
    }

    // Across the files of a folder, ties in the order metadata.yaml lists them.
    let folder = dir.path().join("split");
    std::fs::create_dir(&folder).unwrap();
    for (k, compression) in [Compression::Zstd, Compression::None]
        .into_iter()
        .enumerate()
    {
        let options = WriterOptions::default().compression(compression);
        let path = folder.join(format!("split_{k}.mcap"));
        let mut bag = BagWriter::create_file(path, options).unwrap();
        bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
        for i in 0..10i64 {
            let value = clock(100 * k as i64 + i);
            bag.write("/clock", T0 + i as u64 * STEP, &value).unwrap();
        }
        bag.finish().unwrap();
    }
    let yaml = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  \
                relative_file_paths: [split_0.mcap, split_1.mcap]\n";
    std::fs::write(folder.join("metadata.yaml"), yaml).unwrap();
    let bag = BagReader::open(&folder).unwrap();
    let got: Vec<i64> = all(&bag, &ReadOptions::new())
        .iter()
        .map(|m| clock_value(m).1)
        .collect();
    let expected: Vec<i64> = (0..10).flat_map(|i| [i, 100 + i]).collect();
    assert_eq!(got, expected);
}

#[test]
fn damaged_uncompressed_chunks_fail_their_crc() {
    let dir = tempfile::tempdir().unwrap();
    let options = WriterOptions::default()
        .compression(Compression::None)
        .chunk_size_bytes(4096);
    let good = sample_file(dir.path(), "plain.mcap", options, 20);
    let mut bytes = std::fs::read(&good).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    // A byte of message data inside the third chunk.
    let chunk = &summary.chunk_indexes[2];
    let at = chunk.compressed_data_offset().unwrap() + chunk.compressed_size / 2;
    bytes[at as usize] ^= 0xff;
    let path = dir.path().join("plain_flipped.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let bag = BagReader::open(&path).unwrap();
    let err = bag
        .read(&ReadOptions::new())
        .unwrap()
        .collect::<Result<Vec<_>>>()
        .unwrap_err();
    assert!(
        matches!(
            err,
            BagError::Mcap {
                source: mcap::McapError::BadChunkCrc { .. },
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("plain_flipped.mcap"), "{err}");
    // And again: only chunks found good are not checked twice.
    assert!(bag.read(&ReadOptions::new()).unwrap().any(|m| m.is_err()));
    // A read that does not open that chunk is not affected.
    let end = summary.chunk_indexes[1].message_end_time;
    assert!(bag
        .read(&ReadOptions::new().end_ns(end))
        .unwrap()
        .all(|m| m.is_ok()));
}
