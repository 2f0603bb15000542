//! `v2xpnp simulate` end to end: the bag has every simulator topic of SPEC section 3
//! at the right rates, independent readers decode every message, the same arguments
//! give the same bytes, and the occlusion figure is printed and high enough for `vc`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use v2xpnp_rosbag::BagReader;
use v2xpnp_tests::python;

/// Runs `v2xpnp simulate` with `extra` arguments; returns what it printed.
fn simulate(out: &Path, preset: &str, seed: u64, duration_secs: f64, extra: &[&str]) -> String {
    let seed = seed.to_string();
    let duration = duration_secs.to_string();
    let mut args = vec![
        "v2xpnp",
        "simulate",
        "--preset",
        preset,
        "--seed",
        &seed,
        "--duration-secs",
        &duration,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let mut printed = Vec::new();
    v2xpnp_cli::run_args(args, &mut printed).unwrap();
    String::from_utf8(printed).unwrap()
}

const SMALL: &[&str] = &["--beams", "16", "--azimuth-resolution-deg", "1.0"];

#[test]
fn same_arguments_give_identical_bytes_and_seeds_differ() {
    let dir = tempfile::tempdir().unwrap();
    let paths: Vec<_> = ["a", "b", "c"]
        .iter()
        .map(|n| dir.path().join(format!("{n}.mcap")))
        .collect();
    simulate(&paths[0], "vc", 3, 0.5, SMALL);
    simulate(&paths[1], "vc", 3, 0.5, SMALL);
    simulate(&paths[2], "vc", 4, 0.5, SMALL);
    let bytes: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert!(bytes[0] == bytes[1], "two runs with seed 3 differ");
    assert!(bytes[0] != bytes[2], "seeds 3 and 4 give the same bag");
}

#[test]
fn vc_bag_has_every_simulator_topic_and_rosbags_reads_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("vc.mcap");
    simulate(&bag, "vc", 1, 1.0, SMALL);

    let mut printed = Vec::new();
    v2xpnp_cli::run_args(
        ["v2xpnp", "bag", "info", "--json", bag.to_str().unwrap()],
        &mut printed,
    )
    .unwrap();
    let info: serde_json::Value = serde_json::from_slice(&printed).unwrap();
    let topics = info["topics"].as_array().unwrap();
    let find = |name: &str| {
        topics
            .iter()
            .find(|t| t["name"] == name)
            .unwrap_or_else(|| panic!("bag info lists no {name}: {info:#}"))
    };
    let expected = [
        ("/clock", "rosgraph_msgs/msg/Clock", 10),
        ("/tf", "tf2_msgs/msg/TFMessage", 10),
        ("/tf_static", "tf2_msgs/msg/TFMessage", 1),
        ("/map/vector", "v2xpnp_msgs/msg/VectorMap", 1),
        // 1 s of sweeps, then ground truth on for the 3 s prediction horizon.
        ("/ground_truth/objects", "v2xpnp_msgs/msg/GroundTruth", 40),
    ];
    for (name, ty, count) in expected {
        let t = find(name);
        assert_eq!(t["type_name"], ty, "{name}");
        assert_eq!(t["message_count"], count, "{name}");
    }
    for agent in ["cav1", "cav2", "rsu1", "rsu2"] {
        let cloud = find(&format!("/{agent}/lidar/points"));
        assert_eq!(cloud["type_name"], "sensor_msgs/msg/PointCloud2");
        assert_eq!(cloud["message_count"], 10);
        let hz = cloud["frequency_hz"].as_f64().unwrap();
        assert!((hz - 10.0).abs() < 1e-6, "{agent} clouds at {hz} Hz");
        let odom = find(&format!("/{agent}/localization/odometry"));
        assert_eq!(odom["type_name"], "nav_msgs/msg/Odometry");
        assert_eq!(odom["message_count"], 10);
    }

    // Independent readers decode every message (the script raises on any failure).
    let out = python::run_script("bag_read_check.py", &[bag.as_path()]);
    assert!(
        out.status.success(),
        "bag_read_check.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let reader = BagReader::open(&bag).unwrap();
    for topic in reader.topics() {
        let ours = topic.message_count;
        assert_eq!(
            seen["rosbags"]["messages"][&topic.name]["count"], ours,
            "rosbags, {}",
            topic.name
        );
        assert_eq!(
            seen["mcap_ros2"]["messages"][&topic.name]["count"], ours,
            "mcap_ros2, {}",
            topic.name
        );
    }
    // Ground truth carries visibility per agent and the CAVs' own bodies.
    let gt = &seen["rosbags"]["messages"]["/ground_truth/objects"]["first"]["msg"]["objects"];
    let objects = gt.as_array().unwrap();
    assert!(objects
        .iter()
        .any(|o| !o["seen_by"].as_array().unwrap().is_empty()));
    assert!(objects.iter().any(|o| o["agent_id"] == "cav2"));
}

#[test]
fn vc_occlusion_figure_is_printed_recorded_and_at_least_25_percent() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("vc.mcap");
    // The preset's full LiDARs (128 beams on the CAVs): occlusion depends on them.
    let printed = simulate(&bag, "vc", 0, 2.0, &[]);
    let line = printed
        .lines()
        .find(|l| l.starts_with("occlusion: "))
        .expect(&printed);
    let percent: f64 = line["occlusion: ".len()..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(percent >= 25.0, "{line}");
    let reader = BagReader::open(&bag).unwrap();
    let meta = reader
        .metadata_record("v2xpnp_sim")
        .expect("v2xpnp_sim metadata");
    let recorded: f64 = meta.entries["occlusion_fraction"].parse().unwrap();
    assert!(
        (recorded * 100.0 - percent).abs() < 0.1,
        "printed {percent}, recorded {recorded}"
    );
}

#[test]
fn committed_sample_bag_is_what_its_readme_command_makes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let readme = std::fs::read_to_string(root.join("bags/README.md")).unwrap();
    let command = readme
        .lines()
        .find_map(|l| {
            l.split('`')
                .find(|part| part.starts_with("v2xpnp simulate") && part.contains("sample_vc"))
        })
        .expect("bags/README.md gives the command of sample_vc.mcap");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sample_vc.mcap");
    let args: Vec<String> = command
        .split_whitespace()
        .map(|a| {
            if a == "bags/sample_vc.mcap" {
                out.display().to_string()
            } else if a.starts_with("bags/") {
                // Inputs of the command (the scenario file) are relative to the root.
                root.join(a).display().to_string()
            } else {
                a.to_string()
            }
        })
        .collect();
    let mut printed = Vec::new();
    v2xpnp_cli::run_args(&args, &mut printed).unwrap();
    let committed = std::fs::read(root.join("bags/sample_vc.mcap")).unwrap();
    assert!(
        std::fs::read(&out).unwrap() == committed,
        "bags/sample_vc.mcap is not what `{command}` writes now: regenerate it with that command"
    );
}
