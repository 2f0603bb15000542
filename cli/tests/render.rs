//! `v2xpnp render`: draws a synthetic bag written here (two agents with known poses,
//! a known `/tf_static`, one box, one road boundary) and checks the colours of the
//! pixels where the points, the box and the lane must land; a short simulated bag;
//! and the errors, through the built binary.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use tiny_skia::Pixmap;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::{Point, Pose, Quaternion, Transform, TransformStamped, Vector3};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{write_points, Points};
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{GroundTruth, GroundTruthObject, Polyline, VectorMap};
use v2xpnp_render::{palette, Rgba};
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagWriter, WriterOptions};

const T0: u64 = 1_700_000_000_000_000_000;
const FRAMES: u64 = 3;
const DT: u64 = 100_000_000;

fn v2xpnp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_v2xpnp"))
        .args(args)
        .output()
        .unwrap()
}

fn stamp(ns: u64) -> Time {
    Time::from_nanos(ns as i64)
}

fn odometry(agent: &str, t: u64, x: f64, y: f64, yaw: f64) -> Odometry {
    let mut o = Odometry {
        header: Header::new(stamp(t), "map"),
        child_frame_id: format!("{agent}/base_link"),
        ..Odometry::default()
    };
    o.pose.pose = Pose::from_xyz_yaw(x, y, 0.0, yaw);
    o
}

fn static_tf(agent: &str, x: f64, z: f64) -> TransformStamped {
    TransformStamped {
        header: Header::new(stamp(T0), format!("{agent}/base_link")),
        child_frame_id: format!("{agent}/lidar"),
        transform: Transform {
            translation: Vector3 { x, y: 0.0, z },
            rotation: Quaternion::default(),
        },
    }
}

/// A 0.6 m x 0.6 m patch of points centred on `(x, y, z)` of the lidar frame.
fn patch(agent: &str, t: u64, x: f32, y: f32, z: f32) -> PointCloud2 {
    let mut xyz = Vec::new();
    for i in -6..=6 {
        for j in -6..=6 {
            xyz.push([x + i as f32 * 0.05, y + j as f32 * 0.05, z]);
        }
    }
    write_points(
        &Points::from_xyz(xyz),
        Header::new(stamp(t), format!("{agent}/lidar")),
    )
    .unwrap()
}

/// cav1 at (10, 0) heading north with its lidar 1 m ahead of base_link; rsu1 at
/// (-10, -10) heading east with its lidar 5 m up. A car (id 7) at (0.05, 10) along x,
/// 4 m x 2 m, seen by cav1; a road boundary along y = -15.05.
fn write_bag(path: &Path) {
    let mut bag = BagWriter::create_file(path, WriterOptions::default()).unwrap();
    bag.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    bag.add_topic::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    bag.add_topic::<VectorMap>("/map/vector", &Qos::transient_local())
        .unwrap();
    bag.add_topic::<GroundTruth>("/ground_truth/objects", &Qos::reliable(10))
        .unwrap();
    for a in ["cav1", "rsu1"] {
        bag.add_topic::<Odometry>(&format!("/{a}/localization/odometry"), &Qos::default())
            .unwrap();
        bag.add_topic::<PointCloud2>(&format!("/{a}/lidar/points"), &Qos::sensor_data())
            .unwrap();
    }
    bag.write(
        "/tf_static",
        T0,
        &TFMessage {
            transforms: vec![static_tf("cav1", 1.0, 1.8), static_tf("rsu1", 0.0, 5.0)],
        },
    )
    .unwrap();
    let boundary = Polyline {
        id: 1,
        lane_type: Polyline::LANE_BOUNDARY,
        points: [-30.0, 30.0]
            .iter()
            .map(|&x| Point {
                x,
                y: -15.05,
                z: 0.0,
            })
            .collect(),
    };
    bag.write(
        "/map/vector",
        T0,
        &VectorMap {
            header: Header::new(stamp(T0), "map"),
            map_id: "test".into(),
            polylines: vec![boundary],
        },
    )
    .unwrap();
    for f in 0..FRAMES {
        let t = T0 + f * DT;
        bag.write("/clock", t, &Clock { clock: stamp(t) }).unwrap();
        let car = GroundTruthObject {
            id: 7,
            object_class: GroundTruthObject::CLASS_CAR,
            pose: Pose::from_xyz_yaw(0.05, 10.0, 0.8, 0.0),
            dimensions: Vector3 {
                x: 4.0,
                y: 2.0,
                z: 1.6,
            },
            seen_by: vec!["cav1".into()],
            seen_points: vec![100],
            ..GroundTruthObject::default()
        };
        bag.write(
            "/ground_truth/objects",
            t,
            &GroundTruth {
                header: Header::new(stamp(t), "map"),
                objects: vec![car],
            },
        )
        .unwrap();
        let odom = [
            (
                "cav1",
                odometry("cav1", t, 10.0, 0.0, std::f64::consts::FRAC_PI_2),
            ),
            ("rsu1", odometry("rsu1", t, -10.0, -10.0, 0.0)),
        ];
        for (a, o) in &odom {
            bag.write(&format!("/{a}/localization/odometry"), t, o)
                .unwrap();
        }
        // cav1's patch 5 m ahead of its lidar: map (10, 6). rsu1's 5 m to its left,
        // on the ground: map (-10, -5).
        bag.write("/cav1/lidar/points", t, &patch("cav1", t, 5.0, 0.0, -1.0))
            .unwrap();
        bag.write("/rsu1/lidar/points", t, &patch("rsu1", t, 0.0, 5.0, -5.0))
            .unwrap();
    }
    bag.write_metadata(
        "v2xpnp_sim",
        [
            ("ego".to_string(), "cav1".to_string()),
            ("agents".to_string(), "cav1:1:cav,rsu1:-1:rsu".to_string()),
            ("preset".to_string(), "test".to_string()),
        ]
        .into(),
    )
    .unwrap();
    bag.finish().unwrap();
}

/// The picture is 800 x 800 px: (0, 0) +- 40 m at 10 px/m, so map (x, y) is pixel
/// ((x + 40) * 10, (40 - y) * 10). The legend covers the top right (x > 16 m,
/// y > 19 m), the title the top 40 px.
fn px(x: f64, y: f64) -> (u32, u32) {
    (((x + 40.0) * 10.0) as u32, ((40.0 - y) * 10.0) as u32)
}

fn color_at(p: &Pixmap, (x, y): (u32, u32)) -> Rgba {
    let c = p.pixel(x, y).unwrap().demultiply();
    Rgba {
        r: c.red(),
        g: c.green(),
        b: c.blue(),
        a: c.alpha(),
    }
}

fn near(a: Rgba, b: Rgba, tol: u8) -> bool {
    a.r.abs_diff(b.r) <= tol && a.g.abs_diff(b.g) <= tol && a.b.abs_diff(b.b) <= tol
}

fn render(bag: &Path, png: &Path, extra: &[&str]) -> Pixmap {
    let mut args = vec![
        "render",
        bag.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--center",
        "0,0",
        "--range-m",
        "40",
        "--px-per-m",
        "10",
        "--point-alpha",
        "1",
        "--ground-alpha",
        "1",
    ];
    args.extend_from_slice(extra);
    let out = v2xpnp(&args);
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("800 x 800 px"), "{text}");
    Pixmap::load_png(png).unwrap()
}

#[test]
fn render_puts_points_boxes_and_lanes_where_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("synthetic.mcap");
    write_bag(&bag);
    let png = dir.path().join("bev.png");
    let p = render(&bag, &png, &["--time", "0.1"]);
    assert_eq!((p.width(), p.height()), (800, 800));

    let cav1 = palette::agent(0);
    let rsu1 = palette::agent(1);
    // Points: odometry composed with /tf_static (the lidar 1 m ahead of cav1).
    assert_eq!(color_at(&p, px(10.0, 6.0)), cav1);
    assert_eq!(color_at(&p, px(-10.0, -5.0)), rsu1);
    // Not where the static transform was ignored, nor at the mirrored heading.
    assert_ne!(color_at(&p, px(10.0, 5.0)), cav1);
    assert_ne!(color_at(&p, px(10.0, -6.0)), cav1);
    // The car's front edge at x = 2.05 m, away from its heading tick.
    for y in [295, 305] {
        let edge = color_at(&p, (420, y));
        assert!(near(edge, palette::VEHICLE, 3), "{edge:?}");
    }
    // Inside the box: no outline.
    let inside = color_at(&p, px(-1.0, 10.6));
    assert!(near(inside, palette::BACKGROUND, 12), "{inside:?}");
    // The road boundary along y = -15.05 (under the ego range's faint fill).
    let lane = color_at(&p, (200, 550));
    assert!(near(lane, palette::LANE_BOUNDARY, 12), "{lane:?}");
    // Far from everything: background (tinted by the ego range's fill at most).
    let empty = color_at(&p, px(-15.0, 5.0));
    assert!(near(empty, palette::BACKGROUND, 12), "{empty:?}");

    // --agents limits the clouds; --no-points drops them.
    let p = render(&bag, &png, &["--agents", "rsu1"]);
    assert_ne!(color_at(&p, px(10.0, 6.0)), cav1);
    assert_eq!(color_at(&p, px(-10.0, -5.0)), rsu1);
    let p = render(
        &bag,
        &png,
        &["--no-points", "--stamp-ns", &(T0 + DT).to_string()],
    );
    assert_ne!(color_at(&p, px(-10.0, -5.0)), rsu1);
    assert!(near(color_at(&p, (420, 295)), palette::VEHICLE, 3));
}

#[test]
fn render_errors_exit_non_zero_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out_png = dir.path().join("x.png");
    let out_str = out_png.to_str().unwrap();

    let missing = dir.path().join("missing.mcap");
    let out = v2xpnp(&["render", missing.to_str().unwrap(), "--out", out_str]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("missing.mcap") && err.contains("no such file"),
        "{err}"
    );

    let bag = dir.path().join("synthetic.mcap");
    write_bag(&bag);
    let out = v2xpnp(&[
        "render",
        bag.to_str().unwrap(),
        "--time",
        "5",
        "--out",
        out_str,
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("synthetic.mcap") && err.contains("outside"),
        "{err}"
    );

    let out = v2xpnp(&[
        "render",
        bag.to_str().unwrap(),
        "--agents",
        "cav9",
        "--out",
        out_str,
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("synthetic.mcap") && err.contains("cav9"),
        "{err}"
    );

    let clockless = dir.path().join("clock_only.mcap");
    let mut w = BagWriter::create_file(&clockless, WriterOptions::default()).unwrap();
    w.add_topic::<Clock>("/clock", &Qos::default()).unwrap();
    w.write("/clock", T0, &Clock { clock: stamp(T0) }).unwrap();
    w.finish().unwrap();
    let out = v2xpnp(&["render", clockless.to_str().unwrap(), "--out", out_str]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("clock_only.mcap") && err.contains("no clouds"),
        "{err}"
    );
    assert!(!out_png.exists());
}

#[test]
fn render_a_short_simulated_bag() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("vc.mcap");
    let png = dir.path().join("vc.png");
    let mut sink = Vec::new();
    v2xpnp_cli::run_args(
        [
            "v2xpnp",
            "simulate",
            "--preset",
            "vc",
            "--seed",
            "3",
            "--duration-secs",
            "0.3",
            "--beams",
            "16",
            "--out",
            bag.to_str().unwrap(),
        ],
        &mut sink,
    )
    .unwrap();
    sink.clear();
    v2xpnp_cli::run_args(
        [
            "v2xpnp",
            "render",
            bag.to_str().unwrap(),
            "--out",
            png.to_str().unwrap(),
            "--range-m",
            "50",
            "--px-per-m",
            "4",
        ],
        &mut sink,
    )
    .unwrap();
    let text = String::from_utf8(sink).unwrap();
    assert!(text.contains("of 4 agents"), "{text}");
    let p = Pixmap::load_png(&png).unwrap();
    assert_eq!((p.width(), p.height()), (400, 400));
    // Every agent's colour shows up somewhere (its points and marker).
    for k in 0..4 {
        let c = palette::agent(k);
        let found = p.pixels().iter().any(|q| {
            let q = q.demultiply();
            q.red() == c.r && q.green() == c.g && q.blue() == c.b
        });
        assert!(found, "agent {k}'s colour {c:?} is missing");
    }
}
