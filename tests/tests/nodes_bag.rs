//! Rosbag-driven tests of the real node processes: `v2xpnp launch
//! launch_yaml/vc.launch.yaml` (four agent nodes, the fusion node of cav1, `v2xpnp
//! play` at half speed, `v2xpnp record`) on the committed sample bag, inside one
//! private network namespace, so that the DDS run cannot reach the host's network.
//!
//! One test runs the cases one after another (they would slow each other down on a
//! small machine, and the determinism check needs nodes that keep up):
//! 1. iceoryx2, twice: every step of the bag is published, the two recordings hold
//!    the same PredictedObjects byte for byte, the objects are well-formed and score
//!    against the ground truth; every peer (cav2, rsu1, rsu2: all within 50 m of
//!    cav1 in this bag) is fused and none dropped as out of range (the fusion
//!    node's per-peer summary at exit). With the shipped weights (`models/weights/
//!    lite.safetensors`) AP@0.3 must reach a modest floor; without them the network
//!    is untrained and only the structure is checked (the test says so).
//! 2. iceoryx2 with rsu2's agent node (one of the fused peers) killed (SIGKILL) mid-bag:
//!    the launch respawns it, the fusion node keeps publishing every step and fuses
//!    rsu2 again (whether a step drops its last feature as stale meanwhile depends on
//!    wall-clock timing and is not asserted).
//! 3. DDS (ros2-client over RustDDS, loopback only): every step (but possibly the
//!    first, see the test) is published and the objects are well-formed and score.
//!
//! The binaries (`v2xpnp`, `agent_node`, `fusion_node`) are taken from the target
//! folder of this test; `cargo nextest run --workspace` builds them.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use v2xpnp_tests::{bin, repo};

use v2xpnp_data::ScenarioBag;
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_pipeline::scoring::score_steps;
use v2xpnp_rosbag::BagReader;
use v2xpnp_vocab::CollaborationMode;

struct Run {
    output: String,
    objects: Vec<(i64, Vec<u8>)>,
}

/// Launches vc.launch.yaml on the sample bag, recording into `dir/NAME.mcap`;
/// `during` gets each output line as it comes (to kill a node mid-bag).
fn launch(dir: &Path, name: &str, transport: &str, mut during: impl FnMut(&str, &Instant)) -> Run {
    for b in ["agent_node", "fusion_node"] {
        bin(b);
    }
    let record = dir.join(format!("{name}.mcap"));
    let weights = repo().join("models/weights/lite.safetensors");
    let weights_arg = if weights.exists() {
        weights.display().to_string()
    } else {
        String::new()
    };
    let mut child = Command::new(bin("v2xpnp"))
        .arg("launch")
        .arg(repo().join("launch_yaml/vc.launch.yaml"))
        .arg(format!("bag:={}", repo().join("bags/sample_vc.mcap").display()))
        .arg(format!("record:={}", record.display()))
        .arg(format!("transport:={transport}"))
        .arg(format!("weights:={weights_arg}"))
        .args(["rate:=0.5", "play_delay:=3.0", "--color", "never"])
        .env("V2XPNP_TORCH_THREADS", "1")
        .env(
            "V2XPNP_ICEORYX2_PREFIX",
            format!("v2xt_nodes_{}_{name}_", std::process::id()),
        )
        .env(
            "RUST_LOG",
            "warn,agent_node=info,fusion_node=info,rustdds::network::udp_sender=error,ros2_client::distributions=error",
        )
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel::<String>();
    for stream in [
        Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(child.stderr.take().unwrap()),
    ] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stream).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
    }
    drop(tx);
    let start = Instant::now();
    let mut output = String::new();
    for line in rx {
        during(&line, &start);
        output.push_str(&line);
        output.push('\n');
    }
    let status = child.wait().unwrap();
    assert!(
        status.success(),
        "{name}: the launch failed ({status}):\n{output}"
    );
    let reader =
        BagReader::open(&record).unwrap_or_else(|e| panic!("{name}: no recording: {e}\n{output}"));
    assert!(
        reader.topic("/cav1/perception/objects").is_some(),
        "{name}: nothing recorded on /cav1/perception/objects:\n{output}"
    );
    let objects = reader
        .messages::<PredictedObjects>("/cav1/perception/objects")
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.msg.header.stamp.as_nanos(),
                v2xpnp_msgs::cdr::encode(&m.msg).unwrap(),
            )
        })
        .collect();
    Run { output, objects }
}

/// The bag's 2 Hz step stamps (clouds at 10 Hz from 1700000000.0 s for 3 s).
fn expected_stamps() -> Vec<i64> {
    (0..6)
        .map(|k| 1_700_000_000_000_000_000 + k * 500_000_000)
        .collect()
}

fn stamps(run: &Run) -> Vec<i64> {
    run.objects.iter().map(|o| o.0).collect()
}

fn check_and_score(run: &Run, name: &str) {
    let bag_path = repo().join("bags/sample_vc.mcap");
    let bag = ScenarioBag::open(&bag_path).unwrap();
    let mut steps = Vec::new();
    for (stamp, bytes) in &run.objects {
        let msg: PredictedObjects = v2xpnp_msgs::cdr::decode(bytes).unwrap();
        assert_eq!(msg.header.frame_id, "map");
        for o in &msg.objects {
            assert_eq!(o.classification[0].label, 1, "CAR");
            let path = &o.kinematics.predicted_paths[0];
            assert_eq!(path.path.len(), 7, "the current pose and 6 future ones");
            assert_eq!(path.time_step.as_nanos(), 500_000_000);
            assert!(o.existence_probability > 0.0 && o.existence_probability <= 1.0);
            assert!(o.shape.dimensions.x > 0.0 && o.shape.dimensions.y > 0.0);
        }
        let stamp_u = u64::try_from(*stamp).unwrap();
        let map_from_base = bag.map_from_base(bag.ego, stamp_u).unwrap();
        steps.push(v2xpnp_pipeline::scoring::ScoredStep {
            stamp_ns: stamp_u,
            ego: v2xpnp_vocab::Pose2::model_frame(&map_from_base),
            detections: v2xpnp_nodes::convert::detections_of(&msg),
        });
    }
    let eval = score_steps(&bag, &steps, CollaborationMode::Vc).unwrap();
    let counts = eval.counts();
    assert_eq!(counts.frames, steps.len());
    assert!(counts.ground_truth > 0);
    let m = eval.metrics();
    if repo().join("models/weights/lite.safetensors").exists() {
        let ap30 = m.ap30.unwrap_or(0.0);
        assert!(
            ap30 >= 10.0,
            "{name}: AP@0.3 {ap30:.1} % below the 10 % floor: {m:?}"
        );
    } else {
        println!(
            "{name}: models/weights/lite.safetensors is absent: untrained network, metrics \
             not checked against a floor ({m:?})"
        );
    }
}

#[test]
fn nodes_on_the_sample_bag() {
    if !v2xpnp_nodes::netns::isolate("nodes_on_the_sample_bag") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();

    // 1. iceoryx2, twice.
    let a = launch(dir.path(), "iox_a", "iceoryx2", |_, _| {});
    assert_eq!(stamps(&a), expected_stamps(), "{}", a.output);
    let b = launch(dir.path(), "iox_b", "iceoryx2", |_, _| {});
    assert_eq!(stamps(&b), expected_stamps(), "{}", b.output);
    for ((sa, oa), (_, ob)) in a.objects.iter().zip(&b.objects) {
        assert!(oa == ob, "the objects at {sa} ns differ between two runs");
    }
    check_and_score(&a, "iceoryx2");
    // The recording opens in rosbags and mcap-ros2-support, which decode every
    // message (the script raises on any error; rosbags also re-serializes each one
    // and must get the stored bytes back).
    let recording = dir.path().join("iox_a.mcap");
    let out = v2xpnp_tests::python::run_script("bag_read_check.py", &[&recording]);
    assert!(
        out.status.success(),
        "bag_read_check.py on the recording:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for topic in [
        "/cav1/perception/objects",
        "/cav1/perception/markers",
        "/v2x/bev_features",
        "/v2x/agent_states",
    ] {
        let rb = seen["rosbags"]["messages"][topic]["count"].as_u64();
        let mr = seen["mcap_ros2"]["messages"][topic]["count"].as_u64();
        assert!(
            rb.is_some_and(|n| n > 0) && rb == mr,
            "{topic}: rosbags decoded {rb:?}, mcap-ros2-support {mr:?}"
        );
    }
    for peer in ["cav2", "rsu1", "rsu2"] {
        assert!(
            a.output.contains(&format!("{peer} fused=")),
            "{peer}, within 50 m of cav1 in this bag, is fused:\n{}",
            a.output
        );
    }
    assert!(
        !a.output.contains("out_of_range="),
        "no peer is out of range in this bag:\n{}",
        a.output
    );

    // 2. rsu2's agent node (a fused peer) killed mid-bag.
    let mut pid: Option<i32> = None;
    let mut killer = None;
    let c = launch(dir.path(), "iox_kill", "iceoryx2", |line, _| {
        if let Some(rest) = line.strip_prefix("[launch] rsu2/agent_node: started [pid ") {
            pid = pid.or(rest.trim_end_matches(']').parse().ok());
        }
        if line.starts_with("[launch] play: started") && killer.is_none() {
            let pid = pid.expect("rsu2 started before play");
            killer = Some(std::thread::spawn(move || {
                // 2.5 s of wall time: 1.25 s into the bag at half speed.
                std::thread::sleep(Duration::from_millis(2500));
                Command::new("kill")
                    .args(["-KILL", &pid.to_string()])
                    .status()
                    .unwrap()
                    .success()
            }));
        }
    });
    assert!(
        killer.expect("play started").join().unwrap(),
        "kill -KILL rsu2:\n{}",
        c.output
    );
    assert!(
        c.output.contains("rsu2/agent_node: was killed by SIGKILL"),
        "{}",
        c.output
    );
    let starts = c
        .output
        .matches("[launch] rsu2/agent_node: started")
        .count();
    assert_eq!(starts, 2, "rsu2 respawned once:\n{}", c.output);
    assert_eq!(stamps(&c), expected_stamps(), "{}", c.output);
    // Whether rsu2's last feature goes stale while it restarts depends on how fast
    // the respawned process catches up (wall-clock timing), so it is not asserted;
    // the fusion node must see rsu2 again after the restart.
    assert!(
        c.output.contains("rsu2 fused="),
        "rsu2 is fused again after its restart:\n{}",
        c.output
    );
    for bad in [
        "cav1/fusion_node: exited with",
        "cav1/fusion_node: was killed",
    ] {
        assert!(!c.output.contains(bad), "{}", c.output);
    }

    // 3. DDS, inside this namespace. The bag's first cloud can be published before
    // DDS discovery has matched the agents' readers (the player does not wait for
    // subscribers), so the first step may be missing, and the later ones then fuse a
    // shorter history: the steps are checked and scored, not compared with iceoryx2's.
    let d = launch(dir.path(), "dds", "dds", |_, _| {});
    let got = stamps(&d);
    let want = expected_stamps();
    assert!(
        got == want || got == want[1..],
        "DDS steps {got:?}:\n{}",
        d.output
    );
    check_and_score(&d, "dds");
}
