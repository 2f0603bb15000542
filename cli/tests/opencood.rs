//! The dataset layout both ways: `v2xpnp simulate --format opencood` writes a `vc`
//! scenario, `v2xpnp convert opencood` reads it back into a bag, and the bag holds
//! the simulator's clouds and poses and one consistent id per object. Then the
//! errors on broken files, each naming the file and the problem.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::process::Command;

use nalgebra::Isometry3;
use v2xpnp_cli::{Cli, Command as CliCommand};
use v2xpnp_data::opencood::pcd::encode_pcd_binary;
use v2xpnp_data::{lidar_topic, odometry_topic};
use v2xpnp_msgs::geometry_msgs::Pose;
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{read_points, ReadOptions};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::v2xpnp_msgs::GroundTruth;
use v2xpnp_rosbag::BagReader;
use v2xpnp_sim::Scenario;

fn run(args: &[&str]) -> anyhow::Result<String> {
    let mut printed = Vec::new();
    v2xpnp_cli::run_args(args.iter().copied(), &mut printed)?;
    Ok(String::from_utf8(printed)?)
}

/// `v2xpnp simulate` arguments of a short, small `vc` scene into `out`.
fn simulate_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "v2xpnp",
        "simulate",
        "--preset",
        "vc",
        "--seed",
        "5",
        "--duration-secs",
        "0.5",
        "--beams",
        "16",
        "--azimuth-resolution-deg",
        "1.0",
        "--format",
        "opencood",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    args
}

/// The scenario those arguments simulate, rebuilt here.
fn scenario_of(args: &[&str]) -> Scenario {
    let cli = <Cli as clap::Parser>::try_parse_from(args).unwrap();
    let CliCommand::Simulate(sim) = cli.command else {
        panic!("not simulate")
    };
    Scenario::new(v2xpnp_cli::cmd::simulate::scenario_config(&sim).unwrap()).unwrap()
}

fn iso_of(p: &Pose) -> Isometry3<f64> {
    v2xpnp_vocab::geometry::iso_of_pose(p).unwrap()
}

fn messages<T: v2xpnp_msgs::RosMessage>(bag: &BagReader, topic: &str) -> Vec<T> {
    bag.messages::<T>(topic)
        .unwrap()
        .map(|m| m.unwrap().msg)
        .collect()
}

#[test]
fn simulate_to_opencood_and_convert_back() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let data_str = data.to_str().unwrap();
    let args = simulate_args(data_str, &["--opencood-ids", "per-agent"]);
    let printed = run(&args).unwrap();
    let scenario_dir = data.join("vc_seed5");
    assert!(
        printed.contains(&scenario_dir.display().to_string()),
        "{printed}"
    );

    // the layout: one folder per V2X-Real id, six-digit stems, yaml + pcd per frame
    let scenario = scenario_of(&args);
    let agents = scenario.agents();
    let frames: Vec<_> = scenario.frames().collect();
    assert_eq!(frames.len(), 5);
    for a in agents {
        for k in 0..5 {
            let stem = format!("{k:06}");
            for ext in ["yaml", "pcd"] {
                let f = scenario_dir
                    .join(a.id.to_string())
                    .join(format!("{stem}.{ext}"));
                assert!(f.is_file(), "{} missing", f.display());
            }
        }
    }
    let sample = std::fs::read_to_string(scenario_dir.join("1/000002.yaml")).unwrap();
    for key in [
        "lidar_pose:",
        "ego_speed:",
        "true_ego_pos:",
        "vehicles:",
        "extent:",
        "obj_type:",
    ] {
        assert!(sample.contains(key), "{key} not in\n{sample}");
    }

    let bag_path = dir.path().join("back.mcap");
    let printed = run(&[
        "v2xpnp",
        "convert",
        "opencood",
        data_str,
        "--out",
        bag_path.to_str().unwrap(),
    ])
    .unwrap();
    assert!(printed.contains("5 frames"), "{printed}");
    let bag = BagReader::open(&bag_path).unwrap();

    // topics and counts: the simulator's, without the map
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for t in bag.topics() {
        counts.insert(t.name.clone(), t.message_count);
    }
    let mut expected: BTreeMap<String, u64> = [
        ("/clock", 5),
        ("/tf", 5),
        ("/tf_static", 1),
        ("/ground_truth/objects", 5),
    ]
    .into_iter()
    .map(|(n, c)| (n.to_string(), c))
    .collect();
    for a in agents {
        expected.insert(lidar_topic(&a.name), 5);
        expected.insert(odometry_topic(&a.name), 5);
    }
    assert_eq!(counts, expected);
    let meta = bag.metadata_record("v2xpnp_convert").unwrap();
    assert_eq!(
        meta.entries["agents"],
        "cav1:1:cav,cav2:2:cav,rsu1:-1:rsu,rsu2:-2:rsu"
    );
    assert_eq!(meta.entries["ego"], "cav1");

    // clouds and poses, agent by agent
    for (ai, a) in agents.iter().enumerate() {
        let clouds = messages::<PointCloud2>(&bag, &lidar_topic(&a.name));
        let odoms = messages::<Odometry>(&bag, &odometry_topic(&a.name));
        for (k, frame) in frames.iter().enumerate() {
            let af = &frame.agents[ai];
            assert_eq!(clouds[k].header.frame_id, format!("{}/lidar", a.name));
            assert_eq!(clouds[k].header.stamp.as_nanos(), frame.stamp_ns as i64);
            let points = read_points(&clouds[k], &ReadOptions::default()).unwrap();
            assert_eq!(points.xyz_m, af.cloud.xyz_m, "{} frame {k}", a.name);
            assert_eq!(points.intensity.as_ref(), Some(&af.cloud.intensity));
            let pose = iso_of(&odoms[k].pose.pose);
            let truth = af.est_lidar_pose;
            let dt = (pose.translation.vector - truth.translation.vector).norm();
            let dr = pose.rotation.angle_to(&truth.rotation);
            assert!(
                dt < 1e-6 && dr < 1e-6,
                "{} frame {k}: {dt} m, {dr} rad",
                a.name
            );
        }
    }

    // ground truth: every object some agent sees, once per frame, with one id that
    // follows the simulator's track id both ways
    let gts = messages::<GroundTruth>(&bag, "/ground_truth/objects");
    let mut sim_of_new: HashMap<u32, u32> = HashMap::new();
    let mut new_of_sim: HashMap<u32, u32> = HashMap::new();
    let mut shared = 0;
    for (k, frame) in frames.iter().enumerate() {
        let seen: Vec<usize> = (0..frame.objects.len())
            .filter(|&i| frame.seen_by(i).next().is_some())
            .collect();
        assert_eq!(gts[k].objects.len(), seen.len(), "frame {k}");
        for o in &gts[k].objects {
            let c = &o.pose.position;
            let (i, d) = frame
                .objects
                .iter()
                .enumerate()
                .map(|(i, s)| (i, (s.center_m.x - c.x).hypot(s.center_m.y - c.y)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(
                d < 1e-6,
                "frame {k}: object {} is {d} m from the nearest truth",
                o.id
            );
            let s = &frame.objects[i];
            assert_eq!(o.object_class, v2xpnp_data::simbag::class_code(s.class));
            assert!((o.dimensions.x - s.size_m.x).abs() < 1e-9);
            let names: Vec<String> = frame.seen_by(i).map(|a| agents[a].name.clone()).collect();
            assert_eq!(o.seen_by, names, "frame {k}, sim id {}", s.id);
            assert_eq!(o.seen_points.len(), o.seen_by.len());
            if o.seen_by.len() >= 2 {
                shared += 1;
            }
            let expected_body = s.agent.map(|a| agents[a].name.clone()).unwrap_or_default();
            assert_eq!(o.agent_id, expected_body, "frame {k}, sim id {}", s.id);
            assert_eq!(
                *sim_of_new.entry(o.id).or_insert(s.id),
                s.id,
                "new id {} split",
                o.id
            );
            assert_eq!(
                *new_of_sim.entry(s.id).or_insert(o.id),
                o.id,
                "sim id {} split",
                s.id
            );
        }
    }
    assert!(
        shared > 0,
        "no object seen by two agents: the merge is untested"
    );
}

#[test]
fn bin_clouds_and_global_ids_give_the_same_bag_content() {
    let dir = tempfile::tempdir().unwrap();
    let per_agent = dir.path().join("a");
    let global = dir.path().join("b");
    run(&simulate_args(
        per_agent.to_str().unwrap(),
        &["--opencood-ids", "per-agent"],
    ))
    .unwrap();
    run(&simulate_args(
        global.to_str().unwrap(),
        &["--cloud-format", "bin"],
    ))
    .unwrap();
    assert!(global.join("vc_seed5/-1/000004.bin").is_file());
    let bags: Vec<_> = [&per_agent, &global]
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let out = dir.path().join(format!("{i}.mcap"));
            let scenario = d.join("vc_seed5");
            run(&[
                "v2xpnp",
                "convert",
                "opencood",
                scenario.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ])
            .unwrap();
            BagReader::open(&out).unwrap()
        })
        .collect();
    let gt = |b: &BagReader| messages::<GroundTruth>(b, "/ground_truth/objects");
    assert_eq!(gt(&bags[0]), gt(&bags[1]));
    let cloud = |b: &BagReader| messages::<PointCloud2>(b, "/rsu1/lidar/points");
    assert_eq!(cloud(&bags[0]), cloud(&bags[1]));
}

// ---- hand-made datasets and their errors ----

const POSE_CAV: &str = "lidar_pose: [10.0, 0.0, 1.8, 0.0, 90.0, 0.0]\nego_speed: 36.0\n";
const POSE_RSU: &str = "lidar_pose: [0.0, -20.0, 5.0, 0.0, 45.0, 0.0]\n";

/// One car seen by both agents under different ids, with slightly different boxes.
fn car(id: &str, x: f64) -> String {
    format!(
        "vehicles:\n  {id}:\n    location: [{x}, 20.0, 0.8]\n    center: [0, 0, 0]\n    \
         extent: [2.25, 0.95, 0.8]\n    angle: [0, 10.0, 0]\n    obj_type: Car\n"
    )
}

fn ascii_pcd(points: &[[f32; 4]]) -> String {
    let mut s = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n\
         COUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        n = points.len()
    );
    for p in points {
        s.push_str(&format!("{} {} {} {}\n", p[0], p[1], p[2], p[3]));
    }
    s
}

/// `root/s/{1,-1}/00000{0,1}.yaml` + clouds (ASCII PCD for the CAV, .bin for the RSU).
fn write_minimal(root: &Path) {
    let cav = root.join("s/1");
    let rsu = root.join("s/-1");
    std::fs::create_dir_all(&cav).unwrap();
    std::fs::create_dir_all(&rsu).unwrap();
    for k in 0..2 {
        let x = 30.0 + k as f64;
        std::fs::write(
            cav.join(format!("{k:06}.yaml")),
            format!("{POSE_CAV}{}", car("7", x)),
        )
        .unwrap();
        std::fs::write(
            rsu.join(format!("{k:06}.yaml")),
            format!("{POSE_RSU}{}", car("car_a", x + 0.2)),
        )
        .unwrap();
        std::fs::write(
            cav.join(format!("{k:06}.pcd")),
            ascii_pcd(&[[1.0, 2.0, 3.0, 0.5], [4.0, 5.0, 6.0, 0.25]]),
        )
        .unwrap();
        let bin: Vec<u8> = [7.0_f32, 8.0, 9.0, 1.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(rsu.join(format!("{k:06}.bin")), bin).unwrap();
    }
}

fn convert(dir: &Path, out: &Path) -> anyhow::Result<String> {
    run(&[
        "v2xpnp",
        "convert",
        "opencood",
        dir.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

#[test]
fn hand_made_dataset_merges_differently_named_boxes_into_one_object() {
    let dir = tempfile::tempdir().unwrap();
    write_minimal(dir.path());
    let out = dir.path().join("out.mcap");
    let printed = convert(dir.path(), &out).unwrap();
    assert!(printed.contains("cav1 (id 1), rsu1 (id -1)"), "{printed}");
    let bag = BagReader::open(&out).unwrap();
    let gts = messages::<GroundTruth>(&bag, "/ground_truth/objects");
    assert_eq!(gts.len(), 2);
    for (k, gt) in gts.iter().enumerate() {
        assert_eq!(gt.objects.len(), 1, "frame {k}: {:?}", gt.objects);
        let o = &gt.objects[0];
        assert_eq!(o.id, 0);
        assert_eq!(o.seen_by, ["cav1", "rsu1"]);
        assert!((o.pose.position.x - (30.1 + k as f64)).abs() < 1e-9);
        assert!((o.velocity.x - 10.0).abs() < 1e-6, "{:?}", o.velocity);
    }
    // the RSU's .bin and the CAV's ASCII PCD
    let rsu = messages::<PointCloud2>(&bag, "/rsu1/lidar/points");
    assert_eq!(
        read_points(&rsu[0], &ReadOptions::default()).unwrap().xyz_m,
        [[7.0, 8.0, 9.0]]
    );
    let cav = messages::<Odometry>(&bag, "/cav1/localization/odometry");
    assert!((cav[0].twist.twist.linear.x - 10.0).abs() < 1e-9);
    let yaw = iso_of(&cav[0].pose.pose).rotation.euler_angles().2;
    assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    // strictly a BEV IoU threshold above their overlap keeps them apart
    let out2 = dir.path().join("strict.mcap");
    run(&[
        "v2xpnp",
        "convert",
        "opencood",
        dir.path().to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "--iou-threshold",
        "0.99",
    ])
    .unwrap();
    let gts = messages::<GroundTruth>(&BagReader::open(&out2).unwrap(), "/ground_truth/objects");
    assert_eq!(gts[0].objects.len(), 2);
}

/// Converts a broken copy of the minimal dataset; returns the error message.
fn broken(edit: impl FnOnce(&Path)) -> String {
    let dir = tempfile::tempdir().unwrap();
    write_minimal(dir.path());
    edit(dir.path());
    let out = dir.path().join("out.mcap");
    let err = convert(dir.path(), &out).expect_err("a broken dataset converted");
    assert!(!out.exists(), "a partial bag was left behind");
    format!("{err:#}")
}

#[test]
fn missing_lidar_pose_names_the_file() {
    let msg = broken(|d| std::fs::write(d.join("s/1/000001.yaml"), car("7", 1.0)).unwrap());
    assert!(
        msg.contains("s/1/000001.yaml: missing `lidar_pose`"),
        "{msg}"
    );
}

#[test]
fn non_numeric_values_name_the_key() {
    let msg = broken(|d| {
        std::fs::write(
            d.join("s/-1/000000.yaml"),
            "lidar_pose: [0, 0, 0, 0, north, 0]\n",
        )
        .unwrap()
    });
    assert!(
        msg.contains("s/-1/000000.yaml: `lidar_pose[4]` is not a number (found north)"),
        "{msg}"
    );
    let msg = broken(|d| {
        let text = format!("{POSE_CAV}{}", car("7", 1.0))
            .replace("[2.25, 0.95, 0.8]", "[2.25, wide, 0.8]");
        std::fs::write(d.join("s/1/000000.yaml"), text).unwrap()
    });
    assert!(
        msg.contains("`vehicles.7.extent[1]` is not a number"),
        "{msg}"
    );
    let msg = broken(|d| {
        let text =
            format!("{POSE_CAV}{}", car("7", 1.0)).replace("    extent: [2.25, 0.95, 0.8]\n", "");
        std::fs::write(d.join("s/1/000000.yaml"), text).unwrap()
    });
    assert!(
        msg.contains("s/1/000000.yaml: missing `vehicles.7.extent`"),
        "{msg}"
    );
    let msg = broken(|d| std::fs::write(d.join("s/1/000000.yaml"), "lidar_pose: [1, 2\n").unwrap());
    assert!(msg.contains("s/1/000000.yaml: not valid YAML"), "{msg}");
}

#[test]
fn pcd_whose_header_and_data_disagree() {
    let msg = broken(|d| {
        let mut bytes = encode_pcd_binary(&[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], &[0.0, 0.0]);
        bytes.truncate(bytes.len() - 8);
        std::fs::write(d.join("s/1/000001.pcd"), bytes).unwrap();
    });
    assert!(
        msg.contains("s/1/000001.pcd: PCD header and data disagree: POINTS 2"),
        "{msg}"
    );
    let msg = broken(|d| {
        let text = ascii_pcd(&[[1.0, 2.0, 3.0, 0.5]])
            .replace("POINTS 1", "POINTS 3")
            .replace("WIDTH 1", "WIDTH 3");
        std::fs::write(d.join("s/1/000000.pcd"), text).unwrap();
    });
    assert!(
        msg.contains("s/1/000000.pcd: PCD header and data disagree: POINTS 3 but 1 rows"),
        "{msg}"
    );
}

#[test]
fn compressed_pcd_is_rejected() {
    let msg = broken(|d| {
        let text = ascii_pcd(&[]).replace("DATA ascii", "DATA binary_compressed");
        std::fs::write(d.join("s/1/000000.pcd"), text).unwrap();
    });
    assert!(
        msg.contains("s/1/000000.pcd: DATA binary_compressed is not supported"),
        "{msg}"
    );
}

#[test]
fn truncated_bin_is_rejected() {
    let msg = broken(|d| std::fs::write(d.join("s/-1/000001.bin"), [0u8; 30]).unwrap());
    assert!(
        msg.contains("s/-1/000001.bin: .bin size 30 bytes is not a multiple of 16"),
        "{msg}"
    );
}

#[test]
fn agent_dir_that_is_not_an_integer() {
    let msg = broken(|d| std::fs::rename(d.join("s/-1"), d.join("s/rsu1")).unwrap());
    assert!(
        msg.contains("agent directory `rsu1` is not an integer V2X-Real id"),
        "{msg}"
    );
    // a folder without yaml files (a map, images) is not an agent and is ignored
    let dir = tempfile::tempdir().unwrap();
    write_minimal(dir.path());
    std::fs::create_dir_all(dir.path().join("s/map")).unwrap();
    convert(dir.path(), &dir.path().join("ok.mcap")).unwrap();
}

#[test]
fn yaml_without_a_cloud() {
    let msg = broken(|d| std::fs::remove_file(d.join("s/-1/000001.bin")).unwrap());
    assert!(
        msg.contains(
            "s/-1/000001.yaml: no point cloud for this frame (looked for 000001.pcd, 000001.bin)"
        ),
        "{msg}"
    );
}

#[test]
fn empty_dataset_dir() {
    let dir = tempfile::tempdir().unwrap();
    let err = convert(dir.path(), &dir.path().join("out.mcap")).unwrap_err();
    assert!(format!("{err:#}").contains("nothing to convert"), "{err:#}");
    // a scenario folder whose agents hold no frames
    std::fs::create_dir_all(dir.path().join("s/1")).unwrap();
    std::fs::write(dir.path().join("s/1/notes.txt"), "x").unwrap();
    let err = convert(&dir.path().join("s"), &dir.path().join("out.mcap")).unwrap_err();
    assert!(
        format!("{err:#}").contains("without <timestamp>.yaml files"),
        "{err:#}"
    );
}

#[test]
fn several_scenarios_need_a_choice() {
    let dir = tempfile::tempdir().unwrap();
    write_minimal(dir.path());
    std::fs::create_dir_all(dir.path().join("t")).unwrap();
    std::fs::rename(dir.path().join("s/1"), dir.path().join("t/1")).unwrap();
    let err = convert(dir.path(), &dir.path().join("out.mcap")).unwrap_err();
    assert!(format!("{err:#}").contains("holds 2 scenarios (s, t): choose one with --scenario"));
    let out = dir.path().join("t.mcap");
    run(&[
        "v2xpnp",
        "convert",
        "opencood",
        dir.path().to_str().unwrap(),
        "--scenario",
        "t",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    assert!(BagReader::open(&out)
        .unwrap()
        .topic("/cav1/lidar/points")
        .is_some());
}

#[test]
fn the_binary_exits_non_zero_with_the_message() {
    let dir = tempfile::tempdir().unwrap();
    write_minimal(dir.path());
    std::fs::write(dir.path().join("s/-1/000001.bin"), [0u8; 20]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_v2xpnp"))
        .args(["convert", "opencood"])
        .arg(dir.path())
        .arg("--out")
        .arg(dir.path().join("out.mcap"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("error: ") && stderr.contains("000001.bin: .bin size 20 bytes"),
        "{stderr}"
    );
}
