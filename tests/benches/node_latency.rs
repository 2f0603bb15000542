//! Latency of the node processes on the committed sample bag, over iceoryx2 and DDS
//! (issue item 7). Not a test: it measures and prints, nothing is asserted.
//!
//! ```text
//! cargo bench -p v2xpnp-tests --bench node_latency                    # both, 3 rounds
//! cargo bench -p v2xpnp-tests --bench node_latency -- --rounds 1 --transports iceoryx2
//! cargo bench -p v2xpnp-tests --bench node_latency -- --torch-threads 0  # libtorch's default
//! ```
//!
//! Per transport it starts the processes of `vc.launch.yaml` (four `agent_node`s,
//! cav1's `fusion_node`; `V2XPNP_TORCH_THREADS` as `--torch-threads`, default 1, the
//! nodes' default; 0 is libtorch's default of one thread per core) with `models/weights/lite.safetensors` when it exists
//! (else the untrained network), and plays `bags/sample_vc.mcap` itself at
//! `--rate` (default 1.0), `--rounds` times with a pause between rounds (each round
//! jumps back in time: the nodes reset), publishing like `v2xpnp play --reliable`
//! (no `/clock`: the nodes run on the system clock). DDS runs in a private network
//! namespace of its own (`v2xpnp_nodes::netns::command`, this binary re-executed
//! with `--inside`), nodes included.
//!
//! Measured:
//! - per step and stage, from the nodes' timing lines (`v2xpnp_timing` target):
//!   agent receive (the player's publish to the node taking the cloud), parse,
//!   inference, serialize (f16 + lz4), publish; fusion receive (the ego's feature),
//!   decode, inference, publish;
//! - end to end: the player publishing the ego's (cav1's) cloud of step k to this
//!   process receiving the PredictedObjects stamped k (wall clock of one host);
//! - CDR bytes per BevFeature message as received on `/v2x/bev_features`;
//! - clouds each agent node received (of those played), from its exit summary.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use v2xpnp_tests::{bin, repo};

use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::cdr;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_nodes::transport::{self, Publisher, TransportKind, TransportOptions};
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, ReadOptions};

const AGENTS: [(&str, &str, i32); 4] = [
    ("cav1", "cav", 1),
    ("cav2", "cav", 2),
    ("rsu1", "rsu", -1),
    ("rsu2", "rsu", -2),
];
const EGO: &str = "cav1";

#[derive(Debug, Clone)]
struct Args {
    rounds: usize,
    rate: f64,
    transports: Vec<String>,
    torch_threads: u32,
    inside: Option<String>,
}

fn parse_args() -> Args {
    let mut a = Args {
        rounds: 3,
        rate: 1.0,
        transports: vec!["iceoryx2".into(), "dds".into()],
        torch_threads: 1,
        inside: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--bench" => {}
            "--rounds" => a.rounds = it.next().unwrap().parse().unwrap(),
            "--rate" => a.rate = it.next().unwrap().parse().unwrap(),
            "--torch-threads" => a.torch_threads = it.next().unwrap().parse().unwrap(),
            "--transports" => {
                a.transports = it.next().unwrap().split(',').map(str::to_string).collect();
            }
            "--inside" => a.inside = Some(it.next().unwrap()),
            other => panic!("unknown argument {other:?}"),
        }
    }
    a
}

fn weights() -> Option<PathBuf> {
    let w = repo().join("models/weights/lite.safetensors");
    w.exists().then_some(w)
}

struct Node {
    label: String,
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    reader: std::thread::JoinHandle<()>,
}

fn spawn_node(exe: &str, ns: &str, params: &[String], args: &Args, prefix: &str) -> Node {
    let mut cmd = Command::new(bin(exe));
    cmd.args(["--ros-args", "-r", &format!("__node:={exe}")])
        .args(["-r", &format!("__ns:=/{ns}"), "--params-file"])
        .arg(repo().join("launch_yaml/params/nodes.yaml"));
    let transport = args.inside.as_deref().unwrap_or("iceoryx2");
    let mut all = vec![
        format!("transport:={transport}"),
        "use_sim_time:=false".to_string(),
        format!(
            "model_config:={}",
            repo().join("models/configs/lite.yaml").display()
        ),
    ];
    if let Some(w) = weights() {
        all.push(format!("weights:={}", w.display()));
    }
    all.extend(params.iter().cloned());
    for p in &all {
        cmd.args(["-p", p]);
    }
    // 0: libtorch's default (one thread per core); unset would be the nodes' 1.
    cmd.env("V2XPNP_TORCH_THREADS", args.torch_threads.to_string());
    let mut child = cmd
        .env("V2XPNP_ICEORYX2_PREFIX", prefix)
        .env(
            "RUST_LOG",
            format!(
                "warn,agent_node=info,fusion_node=info,v2xpnp_timing=debug,{}",
                transport::dds::QUIET_LOG_DIRECTIVES
            ),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = Arc::new(Mutex::new(Vec::new()));
    let stderr = child.stderr.take().unwrap();
    let reader = {
        let lines = Arc::clone(&lines);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                lines.lock().unwrap().push(line);
            }
        })
    };
    Node {
        label: format!("{ns}/{exe}"),
        child,
        lines,
        reader,
    }
}

fn stop(mut n: Node) -> (String, Vec<String>) {
    let _ = Command::new("kill")
        .args(["-TERM", &n.child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(20);
    while n.child.try_wait().unwrap().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    if n.child.try_wait().unwrap().is_none() {
        let _ = n.child.kill();
    }
    let _ = n.child.wait();
    let _ = n.reader.join();
    let lines = std::mem::take(&mut *n.lines.lock().unwrap());
    (n.label, lines)
}

/// `key=value` of a timing line.
fn field(line: &str, key: &str) -> Option<f64> {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key)?.strip_prefix('='))
        .and_then(|v| v.parse().ok())
}

fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

fn row(name: &str, ms: &[f64]) -> String {
    format!(
        "| {name} | {:.1} | {:.1} | {:.1} | {} |",
        percentile(ms, 0.5),
        percentile(ms, 0.9),
        ms.iter().copied().fold(f64::NAN, f64::max),
        ms.len()
    )
}

/// Wall clock, ns since the epoch (the clock the transports stamp samples with).
fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

struct Played {
    log_ns: u64,
    topic: String,
    data: Vec<u8>,
    cloud_stamp: Option<i64>,
}

fn run_one(kind: TransportKind, args: &Args) {
    let prefix = format!("v2xb_lat_{}_", std::process::id());
    let mut options = TransportOptions::from_env("node_latency").unwrap();
    options.iceoryx.prefix.clone_from(&prefix);
    let t = transport::open(kind, &options).unwrap();

    let bag = BagReader::open(repo().join("bags/sample_vc.mcap")).unwrap();
    let skip = ["/clock", "/ground_truth/objects"];
    let topics: Vec<_> = bag
        .topics()
        .iter()
        .filter(|t| !skip.contains(&t.name.as_str()))
        .cloned()
        .collect();
    let mut publishers: BTreeMap<String, Box<dyn Publisher>> = BTreeMap::new();
    for topic in &topics {
        let info = v2xpnp_msgs::type_info(&topic.type_name).unwrap();
        let qos = v2xpnp_cli::cmd::play::topic_qos(&topic.name, &topic.offered_qos_profiles, true);
        publishers.insert(
            topic.name.clone(),
            t.publisher_raw(&topic.name, info, &qos).unwrap(),
        );
    }
    let messages: Vec<Played> = bag
        .read(&ReadOptions::new().topics(topics.iter().map(|t| t.name.clone())))
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let cloud_stamp = (m.type_name.as_ref() == "sensor_msgs/msg/PointCloud2").then(|| {
                cdr::decode::<PointCloud2>(&m.data)
                    .unwrap()
                    .header
                    .stamp
                    .as_nanos()
            });
            Played {
                log_ns: m.log_time_ns,
                topic: m.topic.to_string(),
                data: m.data.clone(),
                cloud_stamp,
            }
        })
        .collect();
    let clouds_per_round = messages
        .iter()
        .filter(|m| m.topic == format!("/{EGO}/lidar/points"))
        .count();

    let info = v2xpnp_msgs::TypeInfo::of::<PredictedObjects>();
    let mut objects_sub = t
        .subscriber_raw(
            &format!("/{EGO}/perception/objects"),
            info,
            &Qos::reliable(100),
        )
        .unwrap();
    let mut features_sub = t
        .subscriber_raw(
            "/v2x/bev_features",
            v2xpnp_msgs::TypeInfo::of::<BevFeature>(),
            &Qos::reliable(100),
        )
        .unwrap();

    let mut nodes = Vec::new();
    for (id, ty, index) in AGENTS {
        nodes.push(spawn_node(
            "agent_node",
            id,
            &[
                format!("agent_id:={id}"),
                format!("agent_type:={ty}"),
                format!("agent_index:={index}"),
            ],
            args,
            &prefix,
        ));
    }
    nodes.push(spawn_node(
        "fusion_node",
        EGO,
        &[
            format!("agent_id:={EGO}"),
            "agent_index:=1".into(),
            "collaboration_mode:=vc".into(),
        ],
        args,
        &prefix,
    ));

    // Every reader matched (the nodes loaded their models), then a moment for the
    // nodes to match each other.
    // (`/tf` has no subscriber: the nodes read `/tf_static` and odometry only.)
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let unmatched: Vec<&str> = publishers
            .iter()
            .filter(|(name, p)| name.as_str() != "/tf" && p.matched_subscribers() == 0)
            .map(|(name, _)| name.as_str())
            .collect();
        if unmatched.is_empty()
            && objects_sub.matched_publishers() > 0
            && features_sub.matched_publishers() >= AGENTS.len()
        {
            break;
        }
        if Instant::now() > deadline {
            for (label, lines) in nodes.into_iter().map(stop) {
                println!("{label}:\n{}", lines.join("\n"));
            }
            panic!(
                "the nodes never matched: {unmatched:?}, objects {}, features {}",
                objects_sub.matched_publishers(),
                features_sub.matched_publishers()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));

    // Receivers: objects (stamp, receive wall) and feature sizes.
    let done = Arc::new(AtomicBool::new(false));
    let receiver = {
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            let mut objects: Vec<(i64, u64)> = Vec::new();
            let mut sizes: Vec<f64> = Vec::new();
            while !done.load(Ordering::SeqCst) {
                if let Some(s) = objects_sub
                    .recv_raw_timeout(Duration::from_millis(5))
                    .unwrap()
                {
                    let m: PredictedObjects = cdr::decode(&s.data).unwrap();
                    objects.push((m.header.stamp.as_nanos(), s.info.receive_time_ns));
                }
                while let Some(s) = features_sub.try_recv_raw().unwrap() {
                    sizes.push(s.data.len() as f64);
                }
            }
            (objects, sizes)
        })
    };

    let first = messages.first().unwrap().log_ns;
    // (stamp, publish wall ns) of the ego's clouds, every round.
    let mut ego_clouds: Vec<(i64, u64)> = Vec::new();
    for _round in 0..args.rounds {
        let start = Instant::now();
        for m in &messages {
            let at = start + Duration::from_secs_f64((m.log_ns - first) as f64 * 1e-9 / args.rate);
            if let Some(wait) = at.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            publishers[&m.topic].publish_raw(&m.data).unwrap();
            if let (Some(stamp), true) = (m.cloud_stamp, m.topic == format!("/{EGO}/lidar/points"))
            {
                ego_clouds.push((stamp, now_ns()));
            }
        }
        std::thread::sleep(Duration::from_secs(3));
    }
    for p in publishers.values() {
        let _ = p.flush(Duration::from_secs(2));
    }
    std::thread::sleep(Duration::from_secs(1));
    let logs: Vec<(String, Vec<String>)> = nodes.into_iter().map(stop).collect();
    done.store(true, Ordering::SeqCst);
    let (objects, sizes) = receiver.join().unwrap();

    // End to end: each objects message to the latest ego cloud publish of its stamp
    // before it.
    let mut e2e = Vec::new();
    for (stamp, recv) in &objects {
        if let Some((_, sent)) = ego_clouds
            .iter()
            .filter(|(s, w)| s == stamp && w <= recv)
            .max_by_key(|(_, w)| *w)
        {
            e2e.push((recv - sent) as f64 * 1e-6);
        }
    }
    let mut stages: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let mut received = Vec::new();
    for (label, lines) in &logs {
        for line in lines {
            if line.contains(" agent ") && line.contains("stamp_ns=") {
                for (key, name) in [
                    ("receive_us", "agent receive (cloud)"),
                    ("parse_us", "agent parse"),
                    ("inference_us", "agent inference"),
                    ("serialize_us", "agent serialize"),
                    ("publish_us", "agent publish"),
                ] {
                    if let Some(v) = field(line, key).filter(|v| *v >= 0.0) {
                        stages.entry(name).or_default().push(v * 1e-3);
                    }
                }
            } else if line.contains(" fusion ") && line.contains("stamp_ns=") {
                for (key, name) in [
                    ("receive_us", "fusion receive (ego feature)"),
                    ("decode_us", "fusion decode"),
                    ("inference_us", "fusion inference"),
                    ("publish_us", "fusion publish"),
                ] {
                    if let Some(v) = field(line, key).filter(|v| *v >= 0.0) {
                        stages.entry(name).or_default().push(v * 1e-3);
                    }
                }
            } else if let Some(rest) = line.split("stopped after ").nth(1) {
                received.push(format!("{label}: {rest}"));
            }
        }
    }
    let steps_expected = args.rounds * clouds_per_round.div_ceil(5);
    println!(
        "\n### {} ({} rounds of the bag at rate {}, torch threads {}, weights {})\n",
        kind,
        args.rounds,
        args.rate,
        if args.torch_threads == 0 {
            "libtorch default".to_string()
        } else {
            args.torch_threads.to_string()
        },
        weights().map_or("untrained".to_string(), |w| w.display().to_string())
    );
    println!("| stage | median ms | p90 ms | max ms | n |\n|---|---|---|---|---|");
    for (name, v) in &stages {
        println!("{}", row(name, v));
    }
    println!(
        "{}",
        row("cloud published -> PredictedObjects received", &e2e)
    );
    println!(
        "\nPredictedObjects: {} of {steps_expected} steps; BevFeature CDR bytes: median {:.0}, p90 {:.0}, n {}",
        objects.len(),
        percentile(&sizes, 0.5),
        percentile(&sizes, 0.9),
        sizes.len()
    );
    println!(
        "clouds played per agent: {}",
        clouds_per_round * args.rounds
    );
    for r in received {
        println!("- {r}");
    }
}

fn main() {
    let args = parse_args();
    if let Some(inside) = &args.inside {
        assert_eq!(inside, "dds");
        run_one(TransportKind::Dds, &args);
        return;
    }
    println!(
        "node_latency: {} rounds at rate {}, transports {:?}",
        args.rounds, args.rate, args.transports
    );
    for t in &args.transports {
        match t.as_str() {
            "iceoryx2" => run_one(TransportKind::Iceoryx2, &args),
            "dds" => {
                let exe = std::env::current_exe().unwrap();
                let status = v2xpnp_nodes::netns::command(&exe)
                    .args([
                        "--inside",
                        "dds",
                        "--rounds",
                        &args.rounds.to_string(),
                        "--rate",
                        &args.rate.to_string(),
                        "--torch-threads",
                        &args.torch_threads.to_string(),
                    ])
                    .status()
                    .unwrap();
                assert!(status.success(), "the DDS run failed ({status})");
            }
            other => panic!("unknown transport {other:?}"),
        }
    }
}
