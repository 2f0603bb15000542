//! Issue 14 item 1: what a hostile or broken sender of features can cost the fusion
//! node is bounded.
//!
//! 1. `oversized_payload_flood_through_the_real_fusion_node` (the issue's check):
//!    a bag of cav1's, cav2's, rsu1's and rsu2's features (the link's shape, the
//!    shipped model's `model_id`) with, at every step, ten features whose header
//!    claims 8 x 4096 x 4096 f16 maps: five of about 1 MB (a real LZ4 block of
//!    256 MiB of zeros, what used to cost 2 s and 950 MB each) and five of 64 KiB,
//!    under the ids of the real agents (the ego's included) and of strangers, at the
//!    real features' stamps and sent right after them. Played over iceoryx2 into
//!    the real `fusion_node` of `launch_yaml/fusion.launch.yaml`: every step is
//!    published and fuses all three peers; the flood is counted (`too_large` for
//!    the large ones, refused before CDR decoding; `decode` on arrival for the
//!    others, refused on their header).
//! 2. `peers_are_rate_limited_ranked_by_trust_and_counted_when_lost` (in-process,
//!    the same node logic over the in-process transport): fake peers nearer than
//!    the real ones do not evict the trusted ones (`capacity`), a peer sending more
//!    than `peer_features_per_step` is cut (`rate_limit`), a subscriber queue that
//!    overflows is counted through the sequence gap (`lost`), the peer table is
//!    bounded (`peer_table_full`) and silent peers are forgotten.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::{FusionNode, FusionNodeParams};
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::TransportExt;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, BagWriter, WriterOptions};
use v2xpnp_tests::crafted::{self, cav1_params, runtime, AGENTS, STEP, T0};
use v2xpnp_tests::{bin, repo, run_launch};
use v2xpnp_vocab::AgentType;

/// [`crafted::feature`] with values that depend on the step only.
fn feature(
    rt: &Runtime,
    agent: (&str, AgentType, i32),
    at: (f64, f64),
    stamp: i64,
    sequence: u32,
) -> BevFeature {
    crafted::feature(rt, agent, at, stamp, sequence, 0)
}

/// A feature of `id` at `stamp` whose header claims 8 x 4096 x 4096 f16 maps
/// (consistent in itself: grid, raw size, LZ4 prefix), carrying `payload`.
fn oversized(rt: &Runtime, id: &str, stamp: i64, payload: &[u8]) -> BevFeature {
    let mut msg = feature(rt, (id, AgentType::Rsu, -9), (5.0, 5.0), stamp, 0);
    msg.channels = 8;
    msg.height = 4096;
    msg.width = 4096;
    msg.x_min_m = 0.0;
    msg.x_max_m = 4096.0;
    msg.y_min_m = 0.0;
    msg.y_max_m = 4096.0;
    msg.resolution_m = 1.0;
    msg.raw_size = 8 * 4096 * 4096 * 2;
    msg.payload = payload.to_vec();
    assert!(feature::validate(&msg).is_ok(), "the claim is consistent");
    msg
}

/// The issue's flood message: a real LZ4 block of 256 MiB of zeros (about 1 MB),
/// and a 64 KiB cut of it.
fn flood_payloads() -> (Vec<u8>, Vec<u8>) {
    let big = lz4_flex::block::compress_prepend_size(&vec![0u8; 8 * 4096 * 4096 * 2]);
    assert!(
        (900_000..1_200_000).contains(&big.len()),
        "{} bytes",
        big.len()
    );
    let small = big[..64 << 10].to_vec();
    (big, small)
}

/// The steps of the bag (the last one only opens a step that flushes the one
/// before; it is not asserted).
const STEPS: i64 = 8;

#[test]
fn oversized_payload_flood_through_the_real_fusion_node() {
    bin("fusion_node");
    let weights = repo().join("models/weights/lite.safetensors");
    let weights = weights.exists().then_some(weights);
    let rt = runtime(weights.as_deref());
    let (big, small) = flood_payloads();
    let flood_ids = [
        "cav1", "cav2", "rsu1", "rsu2", "fake0", "fake1", "fake2", "fake3", "fake4", "fake5",
    ];

    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("flood.mcap");
    let mut w = BagWriter::create_file(&bag, WriterOptions::default()).unwrap();
    w.add_topic::<BevFeature>("/v2x/bev_features", &Qos::reliable(32))
        .unwrap();
    w.add_topic::<AgentState>("/flood_test/tail", &Qos::reliable(1))
        .unwrap();
    for k in 0..=STEPS {
        let stamp = T0 + k * STEP;
        let log = |i: i64| (stamp + i * 1_000_000) as u64;
        // The peers first, the ego last (as a late ego would be): then the flood.
        for (i, &(id, ty, index, x, y)) in AGENTS.iter().enumerate().rev() {
            let f = feature(&rt, (id, ty, index), (x, y), stamp, k as u32);
            w.write("/v2x/bev_features", log(i as i64), &f).unwrap();
        }
        for (i, id) in flood_ids.iter().enumerate() {
            let payload = if i % 2 == 0 { &big } else { &small };
            let f = oversized(&rt, id, stamp, payload);
            w.write("/v2x/bev_features", log(10 + i as i64), &f)
                .unwrap();
        }
    }
    // Bag time on past the last step, so the node has it all before play ends.
    let tail = AgentState {
        header: Header::new(Time::from_nanos(T0 + (STEPS + 4) * STEP), "map"),
        agent_id: "tail".into(),
        ..Default::default()
    };
    w.write("/flood_test/tail", (T0 + (STEPS + 4) * STEP) as u64, &tail)
        .unwrap();
    w.finish().unwrap();

    let record = dir.path().join("objects.mcap");
    let launch = dir.path().join("flood.launch.yaml");
    std::fs::write(
        &launch,
        format!(
            r#"launch:
- include:
    file: {fusion}
    arg:
    - {{name: ego, value: cav1}}
    - {{name: transport, value: iceoryx2}}
    - {{name: model_config, value: {config}}}
    - {{name: weights, value: "{weights}"}}
- executable:
    name: record
    cmd: v2xpnp record --out {record} --transport iceoryx2 --topics /cav1/perception/objects
    output: screen
    sigterm_timeout: "10.0"
- timer:
    period: "5.0"
    children:
    - executable:
        name: play
        cmd: v2xpnp play {bag} --rate 0.5 --transport iceoryx2
        output: screen
        on_exit: shutdown
"#,
            fusion = repo().join("launch_yaml/fusion.launch.yaml").display(),
            config = repo().join("models/configs/lite.yaml").display(),
            weights = weights
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            record = record.display(),
            bag = bag.display(),
        ),
    )
    .unwrap();
    let log = run_launch(
        &launch,
        "v2xt_flood_",
        "warn,fusion_node=info,v2xpnp_timing=debug",
    );

    // Every step published (the last one of the bag may be cut by the shutdown).
    let rec = BagReader::open(&record).unwrap();
    let stamps: Vec<i64> = rec
        .messages::<PredictedObjects>("/cav1/perception/objects")
        .unwrap()
        .map(|m| m.unwrap().msg.header.stamp.as_nanos())
        .collect();
    let want: Vec<i64> = (0..STEPS).map(|k| T0 + k * STEP).collect();
    assert_eq!(
        stamps.get(..want.len()),
        Some(&want[..]),
        "objects at {stamps:?}:\n{log}"
    );
    // Every one of those steps fused the three real peers (the timing log's line).
    for t in &want {
        let line = log
            .lines()
            .find(|l| l.contains(&format!("fusion cav1 stamp_ns={t} ")))
            .unwrap_or_else(|| panic!("no timing line for {t}:\n{log}"));
        assert!(
            line.contains(" fused=cav2,rsu1,rsu2 "),
            "step {t}: {line}\n{log}"
        );
    }
    // The flood was counted, by reason, both kinds.
    let summary = log
        .lines()
        .find(|l| l.contains("steps,") && l.contains("dropped:"))
        .unwrap_or_else(|| panic!("no summary:\n{log}"));
    println!("{summary}");
    assert!(summary.contains("too_large="), "{summary}");
    assert!(summary.contains("decode="), "{summary}");
}

fn fusion_params(trusted: &[&str]) -> FusionNodeParams {
    FusionNodeParams {
        trusted_agents: trusted.iter().map(|s| s.to_string()).collect(),
        max_peers: 12,
        ..cav1_params()
    }
}

#[test]
fn peers_are_rate_limited_ranked_by_trust_and_counted_when_lost() {
    let rt = runtime(None);
    let bus = InprocTransport::new();
    let tap = bus
        .publisher::<BevFeature>("/v2x/bev_features", &Qos::reliable(10))
        .unwrap();
    let mut objects = bus
        .subscriber::<PredictedObjects>("/cav1/perception/objects", &Qos::reliable(100))
        .unwrap();
    let mut node = FusionNode::new(
        "/cav1/fusion_node",
        fusion_params(&["cav2", "rsu1", "rsu2"]),
        &rt,
        &bus,
        Box::new(ManualClock::new()),
    )
    .unwrap();
    // Each real agent's next sequence number (AGENTS' order).
    let mut seqs = [0u32; 4];
    let real = |k: i64, seqs: &mut [u32; 4]| -> Vec<BevFeature> {
        // The peers first, the ego last.
        (0..AGENTS.len())
            .rev()
            .map(|i| {
                let (id, ty, index, x, y) = AGENTS[i];
                seqs[i] += 1;
                feature(&rt, (id, ty, index), (x, y), T0 + k * STEP, seqs[i] - 1)
            })
            .collect()
    };
    let step = |node: &mut FusionNode, msgs: &[BevFeature]| -> usize {
        let mut n = 0;
        for m in msgs {
            tap.publish(m).unwrap();
            n += node.spin_once(Duration::ZERO).unwrap();
        }
        n + node.flush()
    };

    // Step 0: the real agents alone.
    assert_eq!(step(&mut node, &real(0, &mut seqs)), 1);
    assert_eq!(node.last_report().unwrap().fused, ["cav2", "rsu1", "rsu2"]);

    // Step 1: six well-formed fake peers, all nearer than any real one (3-8 m). The
    // model fuses 4 peers: the three trusted ones first, then the nearest fake.
    let mut msgs = Vec::new();
    for i in 0..6u32 {
        let id = format!("fake{i}");
        msgs.push(feature(
            &rt,
            (&id, AgentType::Cav, 10 + i as i32),
            (3.0 + f64::from(i), 0.0),
            T0 + STEP,
            1,
        ));
    }
    msgs.extend(real(1, &mut seqs));
    assert_eq!(step(&mut node, &msgs), 1);
    let r = node.last_report().unwrap().clone();
    assert_eq!(r.fused, ["cav2", "fake0", "rsu1", "rsu2"]);
    let capacity: Vec<&str> = r
        .dropped
        .iter()
        .filter(|d| d.1 == "capacity")
        .map(|d| d.0.as_str())
        .collect();
    assert_eq!(capacity, ["fake1", "fake2", "fake3", "fake4", "fake5"]);

    // Step 2: rsu2 sends 20 features at distinct stamps between two ego features
    // (each drained at once, so no queue overflows): 4 taken, the other 16 and its
    // regular one rate-limited; its sequence runs on, so nothing counts as lost.
    // rsu2 is still fused (its newest taken feature is 0.297 s old).
    let limited = node.drops().count("rate_limit");
    let lost = node.drops().count("lost");
    let mut msgs = Vec::new();
    for j in 0..20 {
        msgs.push(feature(
            &rt,
            ("rsu2", AgentType::Rsu, -2),
            (-15.0, 10.0),
            T0 + 2 * STEP - 300_000_000 + j * 1_000_000,
            seqs[3],
        ));
        seqs[3] += 1;
    }
    msgs.extend(real(2, &mut seqs));
    assert_eq!(step(&mut node, &msgs), 1);
    assert_eq!(node.drops().count("rate_limit") - limited, 17);
    assert_eq!(node.drops().count("lost"), lost);
    // fake0's feature of step 1 is just within max_delay_secs (0.5 s).
    assert_eq!(
        node.last_report().unwrap().fused,
        ["cav2", "fake0", "rsu1", "rsu2"]
    );

    // Step 3: cav2's 40 features published without the node spinning: the
    // in-process queue (the node's depth, 32) overflows and drops the oldest 8; the
    // gap in cav2's sequence counts them as lost.
    for j in 0..40 {
        tap.publish(&feature(
            &rt,
            ("cav2", AgentType::Cav, 2),
            (30.0, 4.0),
            T0 + 3 * STEP - 400_000_000 + j * 1_000_000,
            seqs[1],
        ))
        .unwrap();
        seqs[1] += 1;
    }
    assert_eq!(node.spin_once(Duration::ZERO).unwrap(), 0);
    assert_eq!(
        node.drops().count("lost") - lost,
        8,
        "{}",
        node.drops().summary()
    );
    assert_eq!(step(&mut node, &real(3, &mut seqs)), 1);
    assert_eq!(node.drops().count("lost") - lost, 8);
    assert_eq!(node.last_report().unwrap().fused, ["cav2", "rsu1", "rsu2"]);

    // Step 4: 20 new untrusted peers: the table (max_peers 12, 9 taken) admits 3.
    let full = node.drops().count("peer_table_full");
    let mut msgs = Vec::new();
    for i in 0..20u32 {
        let id = format!("stranger{i}");
        msgs.push(feature(
            &rt,
            (&id, AgentType::Rsu, -20 - i as i32),
            (200.0, 0.0),
            T0 + 4 * STEP,
            0,
        ));
    }
    msgs.extend(real(4, &mut seqs));
    assert_eq!(step(&mut node, &msgs), 1);
    assert_eq!(node.drops().count("peer_table_full") - full, 17);
    assert_eq!(node.last_report().unwrap().fused, ["cav2", "rsu1", "rsu2"]);

    // 11 s later: everyone silent since is forgotten; the real ones go on.
    assert_eq!(step(&mut node, &real(4 + 22, &mut seqs)), 1);
    let status = node.publish_diagnostics();
    let known = status
        .values
        .iter()
        .find(|v| v.key == "peers_known_ids")
        .unwrap();
    assert_eq!(known.value, "cav2,rsu1,rsu2");
    assert_eq!(node.drops().count("lost") - lost, 8);

    let published = std::iter::from_fn(|| objects.try_recv().unwrap()).count();
    assert_eq!(published, 6);
}
