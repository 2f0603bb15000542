//! Issue 13's first check: a rosbag2 bag as a real LiDAR driver records it (the
//! cloud offered best effort, in the driver's own frame `os_sensor` with 0-255
//! intensities, no odometry, the sensor's mount on `/tf_static`) played into the real
//! `agent_node` of `launch_yaml/rsu.launch.yaml` with a surveyed pose (`pose_source:
//! static`): the node publishes a feature per step, posed at the surveyed pose.
//!
//! The clouds are the sample bag's rsu1 sweeps, relabelled and rescaled as a driver
//! would write them; the mount is rsu1's base-to-lidar transform and the surveyed
//! pose rsu1's ground pose, both from the sample bag. Over iceoryx2 (one host, no
//! DDS); `v2xpnp record` keeps the features.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use v2xpnp_data::ScenarioBag;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::{Quaternion, Transform, TransformStamped, Vector3};
use v2xpnp_msgs::pointcloud::{read_points, write_points, ReadOptions};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, BagWriter, WriterOptions};
use v2xpnp_tests::{bin, repo, run_launch};

#[test]
fn a_driver_bag_with_a_surveyed_pose_gives_features() {
    bin("agent_node");
    let sample = repo().join("bags/sample_vc.mcap");
    let scene = ScenarioBag::open(&sample).unwrap();
    let rsu = scene.agents.iter().position(|a| a.name == "rsu1").unwrap();
    let t0 = scene.cloud_stamps()[0];
    let map_from_base = scene.map_from_base(rsu, t0).unwrap();
    let base_from_lidar = map_from_base.inverse() * scene.map_from_lidar(rsu, t0).unwrap();
    let (_, _, yaw) = map_from_base.rotation.euler_angles();

    // The driver's bag: rosbag2 folder, clouds best effort in os_sensor, 0-255.
    let dir = tempfile::tempdir().unwrap();
    let bag_dir = dir.path().join("ouster_bag");
    let mut w = BagWriter::create_folder(&bag_dir, WriterOptions::default()).unwrap();
    w.add_topic::<PointCloud2>("/ouster/points", &Qos::sensor_data())
        .unwrap();
    w.add_topic::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    let t = base_from_lidar.translation.vector;
    let q = base_from_lidar.rotation.quaternion();
    w.write(
        "/tf_static",
        t0 - 1_000_000,
        &TFMessage {
            transforms: vec![TransformStamped {
                header: Header {
                    stamp: Time::from_nanos(t0 as i64),
                    frame_id: "rsu1/base_link".into(),
                },
                child_frame_id: "os_sensor".into(),
                transform: Transform {
                    translation: Vector3 {
                        x: t.x,
                        y: t.y,
                        z: t.z,
                    },
                    rotation: Quaternion {
                        x: q.i,
                        y: q.j,
                        z: q.k,
                        w: q.w,
                    },
                },
            }],
        },
    )
    .unwrap();
    let reader = BagReader::open(&sample).unwrap();
    let mut clouds = 0;
    for m in reader
        .messages::<PointCloud2>("/rsu1/lidar/points")
        .unwrap()
    {
        let m = m.unwrap();
        let mut points = read_points(&m.msg, &ReadOptions::default()).unwrap();
        if let Some(i) = points.intensity.as_mut() {
            for v in i.iter_mut() {
                *v = (*v * 255.0).round();
            }
        }
        let header = Header {
            stamp: m.msg.header.stamp.clone(),
            frame_id: "os_sensor".into(),
        };
        let cloud = write_points(&points, header).unwrap();
        w.write("/ouster/points", m.log_time_ns, &cloud).unwrap();
        clouds += 1;
    }
    w.finish().unwrap();
    assert!(clouds >= 20, "{clouds} clouds");

    // rsu.launch.yaml's agent, the player and the recorder in one launch.
    let record = dir.path().join("features.mcap");
    let launch = dir.path().join("rsu_driver.launch.yaml");
    let rsu_launch = repo().join("launch_yaml/rsu.launch.yaml");
    std::fs::write(
        &launch,
        format!(
            r#"launch:
- include:
    file: {rsu}
    arg:
    - {{name: agent, value: rsu1}}
    - {{name: agent_index, value: "-1"}}
    - {{name: x, value: "{x}"}}
    - {{name: y, value: "{y}"}}
    - {{name: z, value: "{z}"}}
    - {{name: yaw, value: "{yaw}"}}
    - {{name: points_topic, value: /ouster/points}}
    - {{name: intensity_max, value: "255.0"}}
    - {{name: transport, value: iceoryx2}}
    - {{name: use_sim_time, value: "true"}}
- executable:
    name: record
    cmd: v2xpnp record --out {record} --transport iceoryx2 --topics /v2x/bev_features
    output: screen
    sigterm_timeout: "10.0"
- timer:
    period: "4.0"
    children:
    - executable:
        name: play
        cmd: v2xpnp play {bag} --rate 0.5 --transport iceoryx2
        output: screen
        on_exit: shutdown
"#,
            rsu = rsu_launch.display(),
            x = map_from_base.translation.x,
            y = map_from_base.translation.y,
            z = map_from_base.translation.z,
            yaw = yaw,
            record = record.display(),
            bag = bag_dir.display(),
        ),
    )
    .unwrap();
    let log = run_launch(&launch, "v2xt_rsu_", "warn,agent_node=info");

    let rec = BagReader::open(&record).unwrap();
    let features: Vec<BevFeature> = rec
        .messages::<BevFeature>("/v2x/bev_features")
        .unwrap()
        .map(|m| m.unwrap().msg)
        .collect();
    // 2 Hz steps over the 3 s of clouds.
    assert!(features.len() >= 5, "{} features:\n{log}", features.len());
    for f in &features {
        assert_eq!(f.agent_id, "rsu1");
        assert_eq!(f.agent_type, BevFeature::AGENT_RSU);
        // The grid's frame is at the surveyed pose (the model frame sits above it).
        assert!(
            (f.pose.position.x - map_from_base.translation.x).abs() < 1e-6
                && (f.pose.position.y - map_from_base.translation.y).abs() < 1e-6,
            "feature pose {:?}, surveyed {:?}",
            f.pose.position,
            map_from_base.translation
        );
    }
    assert!(
        log.contains("dropped: nothing"),
        "the agent dropped clouds:\n{log}"
    );
}
