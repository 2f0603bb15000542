//! Fuzz harnesses of every decoder that takes input from outside the process: the
//! CDR decoding of each message the nodes (and the bag tools) take, PointCloud2
//! layouts, the BevFeature payload codec, the MCAP reader, and the parameter and
//! launch YAML readers.
//!
//! Each harness takes arbitrary bytes and must neither panic nor allocate without
//! bound; where a decoder accepts its input, the harness also checks a property that
//! must hold for it (a decoded message encodes and decodes back to the same bytes, a
//! decoded feature has as many values as its shape, a read cloud no more points than
//! its grid). The cargo-fuzz targets in `fuzz/` call them under libFuzzer (nightly);
//! `tests/regressions.rs` replays every committed case of `regressions/` and the
//! generated seed corpus on stable, in the normal test suite. How to run: README.md.

// A harness reports a broken property by panicking: that is libFuzzer's crash.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::io::Write as _;
use std::path::Path;

use arbitrary::{Result as ArbResult, Unstructured};
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::feature;
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{read_points, ReadOptions};
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::{PointCloud2, PointField};
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature, GroundTruth, VectorMap};
use v2xpnp_msgs::{cdr, RosMessage};

/// A harness: arbitrary bytes in, a panic for a failure.
pub type Harness = fn(&[u8]);

/// Seeds: (target, input).
pub type Seeds = Vec<(&'static str, Vec<u8>)>;

/// The harnesses by name (the cargo-fuzz target names and the folders of
/// `regressions/`).
pub const TARGETS: [(&str, Harness); 6] = [
    ("cdr_messages", cdr_messages),
    ("pointcloud_layout", pointcloud_layout),
    ("feature_codec", feature_codec),
    ("mcap_reader", mcap_reader),
    ("params_yaml", params_yaml),
    ("launch_yaml", launch_yaml),
];

/// The message types of [`cdr_messages`], by the first input byte (modulo).
pub const CDR_TYPES: [&str; 9] = [
    PointCloud2::TYPE_NAME,
    Odometry::TYPE_NAME,
    TFMessage::TYPE_NAME,
    Clock::TYPE_NAME,
    BevFeature::TYPE_NAME,
    AgentState::TYPE_NAME,
    VectorMap::TYPE_NAME,
    GroundTruth::TYPE_NAME,
    PredictedObjects::TYPE_NAME,
];

/// A decoded message must encode, and its encoding decode to a message that encodes
/// to the same bytes (bytes, not `==`: NaN fields are not equal to themselves).
fn round_trip<T: RosMessage>(bytes: &[u8]) -> Option<T> {
    let msg = cdr::decode::<T>(bytes).ok()?;
    let encoded = cdr::encode(&msg)
        .unwrap_or_else(|e| panic!("{}: decoded but does not encode: {e}", T::TYPE_NAME));
    let again = cdr::decode::<T>(&encoded)
        .unwrap_or_else(|e| panic!("{}: its own encoding does not decode: {e}", T::TYPE_NAME));
    let twice = cdr::encode(&again).expect("encodes once more");
    assert!(
        twice == encoded,
        "{}: decode(encode(m)) encodes differently",
        T::TYPE_NAME
    );
    Some(msg)
}

/// CDR decoding of the nodes' inputs: the first byte picks the type
/// ([`CDR_TYPES`]), the rest is the CDR buffer with its encapsulation header. A
/// PointCloud2 then goes through the agent node's point reader, a BevFeature through
/// the fusion node's payload decoder.
pub fn cdr_messages(data: &[u8]) {
    let Some((&which, bytes)) = data.split_first() else {
        return;
    };
    decode_known(CDR_TYPES[usize::from(which) % CDR_TYPES.len()], bytes);
}

/// The agent node's point reader on a cloud, with each reader option.
fn check_cloud(cloud: &PointCloud2) {
    let cells = u64::from(cloud.height) * u64::from(cloud.width);
    for opts in [
        ReadOptions::default(),
        ReadOptions {
            skip_non_finite: false,
            max_range_m: Some(100.0),
            min_range_m: Some(1.0),
        },
    ] {
        if let Ok(points) = read_points(cloud, &opts) {
            assert!(
                points.len() as u64 <= cells,
                "{} points from a {} x {} cloud",
                points.len(),
                cloud.height,
                cloud.width
            );
            assert!(points.check_lengths().is_ok(), "inconsistent point columns");
        }
    }
}

/// The payload decoders on a feature: [`feature::decode`], and the bounded
/// [`feature::decode_expecting`] the fusion node runs, against the message's own
/// shape (where it must agree with `decode`) and against the lite model's link
/// (8 x 50 x 88, up to 5 frames), where what it accepts must be of that shape.
fn check_feature(msg: &BevFeature) {
    let plain = feature::decode(msg);
    if let Ok(map) = &plain {
        assert_eq!(
            map.values.len(),
            map.shape.len(),
            "decoded values do not fill the declared shape {:?}",
            map.shape
        );
    }
    let own = feature::Expected {
        channels: msg.channels,
        height: msg.height,
        width: msg.width,
        max_frames: msg.frames.max(1),
    };
    let bounded = feature::decode_expecting(msg, &own);
    assert_eq!(
        plain.as_ref().ok(),
        bounded.as_ref().ok(),
        "decode and decode_expecting of the message's own shape disagree"
    );
    let link = feature::Expected {
        channels: 8,
        height: 50,
        width: 88,
        max_frames: 5,
    };
    if let Ok(map) = feature::decode_expecting(msg, &link) {
        let s = map.shape;
        assert_eq!(
            (s.channels, s.height, s.width),
            (8, 50, 88),
            "another shape passed"
        );
        assert!((1..=5).contains(&s.frames), "{} frames passed", s.frames);
        assert!(msg.payload.len() <= link.max_payload_bytes());
    }
}

/// One field of a fuzzed PointCloud2 layout: a common name, any offset, datatype and
/// count in ranges a driver might write (and beyond).
fn point_field(u: &mut Unstructured<'_>) -> ArbResult<PointField> {
    const NAMES: [&str; 8] = ["x", "y", "z", "intensity", "ring", "t", "", "xyz"];
    Ok(PointField {
        name: NAMES[u.choose_index(NAMES.len())?].to_string(),
        offset: u.int_in_range(0..=64)?,
        datatype: u.int_in_range(0..=10)?,
        count: u.int_in_range(0..=4)?,
    })
}

fn fuzzed_cloud(u: &mut Unstructured<'_>) -> ArbResult<PointCloud2> {
    let n = u.int_in_range(0..=6)?;
    let fields = (0..n)
        .map(|_| point_field(u))
        .collect::<ArbResult<Vec<_>>>()?;
    let height: u32 = u.int_in_range(0..=4)?;
    let width: u32 = if u.ratio(1, 16)? {
        u.arbitrary()?
    } else {
        u.int_in_range(0..=64)?
    };
    let point_step: u32 = u.int_in_range(0..=64)?;
    let row_step: u32 = if u.ratio(1, 8)? {
        u.arbitrary()?
    } else {
        point_step.saturating_mul(width)
    };
    Ok(PointCloud2 {
        height,
        width,
        fields,
        is_bigendian: u.arbitrary()?,
        point_step,
        row_step,
        is_dense: u.arbitrary()?,
        data: u.bytes(u.len())?.to_vec(),
        ..PointCloud2::default()
    })
}

/// PointCloud2 layouts, built field by field (offsets, datatypes, counts, steps and
/// data length chosen by the input), through the agent node's point reader.
pub fn pointcloud_layout(data: &[u8]) {
    let mut u = Unstructured::new(data);
    if let Ok(cloud) = fuzzed_cloud(&mut u) {
        check_cloud(&cloud);
    }
}

/// The BevFeature payload codec: shape, dtype, codec, declared raw size and payload
/// chosen by the input (declared sizes far beyond the payload included), through the
/// decoder and the fusion node's bounded decoder.
pub fn feature_codec(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(msg) = fuzzed_feature(&mut u) else {
        return;
    };
    check_feature(&msg);
}

fn dim(u: &mut Unstructured<'_>) -> ArbResult<u32> {
    if u.ratio(1, 8)? {
        u.arbitrary()
    } else {
        u.int_in_range(0..=16)
    }
}

fn fuzzed_feature(u: &mut Unstructured<'_>) -> ArbResult<BevFeature> {
    let frames = u.int_in_range(0..=3)?;
    let mut msg = BevFeature {
        frames,
        channels: dim(u)?,
        height: dim(u)?,
        width: dim(u)?,
        dtype: u.int_in_range(0..=3)?,
        scale: u.arbitrary()?,
        codec: u.int_in_range(0..=2)?,
        history_frames: u.int_in_range(0..=5)?,
        ..BevFeature::default()
    };
    let stamps = if u.ratio(7, 8)? {
        frames
    } else {
        u.int_in_range(0..=4)?
    };
    msg.frame_stamps = vec![Default::default(); stamps as usize];
    let poses = if u.ratio(7, 8)? {
        frames
    } else {
        u.int_in_range(0..=4)?
    };
    msg.frame_poses = vec![Default::default(); poses as usize];
    let element = match msg.dtype {
        0 => 4u64,
        1 => 2,
        _ => 1,
    };
    let declared = u64::from(msg.frames)
        * u64::from(msg.channels)
        * u64::from(msg.height)
        * u64::from(msg.width)
        * element;
    msg.raw_size = if u.ratio(3, 4)? {
        u32::try_from(declared).unwrap_or(u32::MAX)
    } else {
        u.arbitrary()?
    };
    let rest = u.bytes(u.len())?;
    msg.payload = if msg.codec == 1 && u.is_empty() && !rest.is_empty() && rest[0] % 2 == 0 {
        // A well-formed LZ4 block of the remaining bytes, so that the decompressed
        // side is reached too.
        lz4_frame(&rest[1..], msg.raw_size)
    } else {
        rest.to_vec()
    };
    Ok(msg)
}

/// The payload layout of `CODEC_LZ4` (a 4-byte little-endian size, then an LZ4
/// block) around `bytes`, with `declared` as the prepended size.
fn lz4_frame(bytes: &[u8], declared: u32) -> Vec<u8> {
    let mut out = declared.to_le_bytes().to_vec();
    out.extend_from_slice(&lz4_flex::block::compress(bytes));
    out
}

/// The MCAP reader on a file of the input's bytes: open (summary, index, schemas),
/// info, every topic's log times, every message in log-time order (at most 10,000)
/// and each message's CDR decode as its schema's type where this crate knows it.
pub fn mcap_reader(data: &[u8]) {
    let Ok(mut file) = tempfile::Builder::new()
        .prefix("v2xpnp_fuzz_")
        .suffix(".mcap")
        .tempfile()
    else {
        return;
    };
    if file.write_all(data).and_then(|()| file.flush()).is_err() {
        return;
    }
    let Ok(bag) = v2xpnp_rosbag::BagReader::open(file.path()) else {
        return;
    };
    let _ = bag.info();
    for t in bag.topics() {
        if let Ok(times) = bag.log_times(&t.name) {
            assert!(
                times.windows(2).all(|w| w[0] <= w[1]),
                "log times out of order"
            );
        }
    }
    let Ok(messages) = bag.read(&v2xpnp_rosbag::ReadOptions::new()) else {
        return;
    };
    for m in messages.take(10_000) {
        let Ok(m) = m else { break };
        decode_known(&m.type_name, &m.data);
    }
}

/// Decodes `data` as `type_name` where it is one of [`CDR_TYPES`] (with the round
/// trip, clouds through the point reader, features through the payload decoder);
/// other types are skipped.
fn decode_known(type_name: &str, data: &[u8]) {
    match type_name.replace("/msg/", "/").as_str() {
        "sensor_msgs/PointCloud2" => {
            if let Some(c) = round_trip::<PointCloud2>(data) {
                check_cloud(&c);
            }
        }
        "nav_msgs/Odometry" => drop(round_trip::<Odometry>(data)),
        "tf2_msgs/TFMessage" => drop(round_trip::<TFMessage>(data)),
        "rosgraph_msgs/Clock" => drop(round_trip::<Clock>(data)),
        "v2xpnp_msgs/BevFeature" => {
            if let Some(f) = round_trip::<BevFeature>(data) {
                check_feature(&f);
            }
        }
        "v2xpnp_msgs/AgentState" => drop(round_trip::<AgentState>(data)),
        "v2xpnp_msgs/VectorMap" => drop(round_trip::<VectorMap>(data)),
        "v2xpnp_msgs/GroundTruth" => drop(round_trip::<GroundTruth>(data)),
        "autoware_perception_msgs/PredictedObjects" => drop(round_trip::<PredictedObjects>(data)),
        _ => {}
    }
}

/// The parameter readers on the input as text: a ROS 2 parameter file (with every
/// entry applied to a node's configuration), a `-p name:=value` value and a
/// `--ros-args` command line split at whitespace.
pub fn params_yaml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    use v2xpnp_ros::params::{NodeConfig, ParamFile, ParamValue, RosArgs};
    if let Ok(file) = ParamFile::parse(text, Path::new("fuzz_params.yaml")) {
        if let Ok(mut cfg) = NodeConfig::from_args("fuzz_node", "/", Vec::<String>::new()) {
            cfg.apply_file(&file);
        }
    }
    let _ = ParamValue::parse_yaml_str(text);
    let _ = RosArgs::parse(std::iter::once("--ros-args").chain(text.split_whitespace()));
}

/// The launch interpreter on the input as a launch file (no process is started:
/// loading only resolves). Includes resolve against an empty share directory; files
/// outside it are only read.
pub fn launch_yaml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    use v2xpnp_ros::launch::{load_str, LaunchOptions};
    let opts = LaunchOptions {
        args: Vec::new(),
        bin_dirs: Vec::new(),
        share_dir: std::env::temp_dir().join("v2xpnp_fuzz_share"),
        env: Default::default(),
    };
    let _ = load_str(text, Path::new("/nonexistent/fuzz.launch.yaml"), &opts);
}

/// Seed inputs per target, made from the repository (the sample bag's messages, small
/// bags written by our writer, the launch and parameter files): what the fuzzers
/// start from, and a first regression set. `root` is the repository root.
///
/// # Errors
///
/// A repository file that cannot be read or a bag that cannot be written.
pub fn seeds(root: &Path) -> Result<Seeds, Box<dyn std::error::Error>> {
    use v2xpnp_rosbag::{BagReader, BagWriter, Compression, WriterOptions};
    let mut out: Seeds = Vec::new();
    // CDR: the first two messages of every topic of the sample bag whose type is one
    // of CDR_TYPES, clouds cut to 32 points (small inputs fuzz faster).
    let bag = BagReader::open(root.join("bags/sample_vc.mcap"))?;
    let mut small: Vec<(String, Vec<u8>)> = Vec::new();
    for t in bag.topics() {
        let name = t.type_name.replace("/msg/", "/");
        let Some(which) = CDR_TYPES
            .iter()
            .position(|c| c.replace("/msg/", "/") == name)
        else {
            continue;
        };
        let read = bag.read(&v2xpnp_rosbag::ReadOptions::new().topics([t.name.clone()]))?;
        for m in read.take(2) {
            let m = m?;
            let mut data = m.data;
            if which == 0 {
                let mut cloud: PointCloud2 = cdr::decode(&data)?;
                let keep = cloud.width.min(32);
                cloud.height = 1;
                cloud.width = keep;
                cloud.row_step = cloud.point_step * keep;
                cloud.data.truncate(cloud.row_step as usize);
                data = cdr::encode(&cloud)?;
            }
            let mut seed = vec![which as u8];
            seed.extend_from_slice(&data);
            small.push((m.type_name.to_string(), data));
            out.push(("cdr_messages", seed));
        }
    }
    // Features as the agent node encodes them: each dtype and codec, one and three
    // frames.
    for (frames, dtype, codec) in [
        (1, feature::Dtype::F16, feature::Codec::Lz4),
        (1, feature::Dtype::F32, feature::Codec::None),
        (3, feature::Dtype::I8, feature::Codec::Lz4),
    ] {
        let shape = feature::Shape {
            frames,
            channels: 4,
            height: 6,
            width: 5,
        };
        let values: Vec<f32> = (0..shape.len())
            .map(|i| (i % 13) as f32 * 0.25 - 1.0)
            .collect();
        // As validate wants them: stamps increasing up to the header's, unit
        // quaternions, the last frame pose the feature's pose.
        let mut pose = v2xpnp_msgs::geometry_msgs::Pose::default();
        pose.orientation.w = 1.0;
        let stamps: Vec<v2xpnp_msgs::builtin_interfaces::Time> = (0..frames)
            .map(|k| {
                v2xpnp_msgs::builtin_interfaces::Time::from_nanos(
                    1_000 + i64::from(k) * 100_000_000,
                )
            })
            .collect();
        let mut msg = BevFeature {
            frame_stamps: stamps.clone(),
            frame_poses: vec![pose.clone(); frames as usize],
            pose,
            history_frames: 5,
            communication: if frames > 1 { 1 } else { 0 },
            x_min_m: 0.0,
            x_max_m: 2.0,
            y_min_m: 0.0,
            y_max_m: 2.4,
            resolution_m: 0.4,
            ..BevFeature::default()
        };
        msg.header.stamp = stamps[stamps.len() - 1].clone();
        feature::encode(&mut msg, shape, &values, dtype, codec)?;
        let data = cdr::encode(&msg)?;
        let mut seed = vec![4u8];
        seed.extend_from_slice(&data);
        out.push(("cdr_messages", seed));
        small.push((BevFeature::TYPE_NAME.to_string(), data));
    }
    // Small bags of those messages, with each chunk compression and tiny chunks.
    let dir = tempfile::tempdir()?;
    for (i, compression) in [Compression::Zstd, Compression::Lz4, Compression::None]
        .into_iter()
        .enumerate()
    {
        let path = dir.path().join(format!("seed{i}.mcap"));
        let mut w = BagWriter::create_file(
            &path,
            WriterOptions::default()
                .compression(compression)
                .chunk_size_bytes(if i == 2 { 256 } else { 4096 }),
        )?;
        let qos = v2xpnp_ros::Qos::reliable(10);
        let mut added = std::collections::BTreeSet::new();
        for (k, (type_name, data)) in small.iter().enumerate() {
            let topic = format!("/t{}", type_name.replace('/', "_"));
            if added.insert(topic.clone()) {
                let info = v2xpnp_msgs::type_info(type_name).ok_or("unknown type")?;
                w.add_topic_of(&topic, info, &qos)?;
            }
            w.write_raw(&topic, 1_000 + k as u64 * 100, data)?;
        }
        w.finish()?;
        out.push(("mcap_reader", std::fs::read(&path)?));
    }
    // The committed launch and parameter files.
    for entry in std::fs::read_dir(root.join("launch_yaml"))? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "yaml") {
            out.push(("launch_yaml", std::fs::read(&path)?));
        }
    }
    for entry in std::fs::read_dir(root.join("launch_yaml/params"))? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "yaml") {
            out.push(("params_yaml", std::fs::read(&path)?));
        }
    }
    // Structured targets: a few byte patterns (the fuzzer builds the rest).
    for pattern in [
        &[0u8; 64][..],
        &[0xffu8; 64][..],
        &[7u8, 3, 200, 1, 0, 9, 64, 12],
    ] {
        out.push(("pointcloud_layout", pattern.to_vec()));
        out.push(("feature_codec", pattern.to_vec()));
    }
    Ok(out)
}
