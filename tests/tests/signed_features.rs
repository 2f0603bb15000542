//! Issue 14 item 3's check through the real processes: signed features, a trust
//! store, and what forged, unknown and replayed features get.
//!
//! `signed_peers_fused_forgeries_rejected_through_the_real_fusion_node`: keys for
//! cav1 (the ego), cav2, rsu1 and rsu2 from the real `v2xpnp keygen`, which also
//! writes the trust store. A bag carries the four agents' signed features and
//! states (the link's shape, the shipped model's `model_id`) on two topics: the
//! clean stream on `/clean/v2x/bev_features` (+ states), and the same stream with
//! four attacks per step from step 1 on `/v2x/bev_features`, each sent before the
//! message it imitates or right after it:
//! - `fake0`, 3 m from the ego, signed by its own key: `unknown_agent`;
//! - rsu2's feature with one payload byte flipped, sequence one ahead, before the
//!   real one: `bad_signature`;
//! - cav2's feature of the step before, sent again after cav2's current one:
//!   `replay`;
//! - a feature claiming cav1's id at the step's stamp, 5 m off and signed by the
//!   attacker's key, before the ego's own: `spoofed_ego`;
//! - and on the states topic, rsu1's state unsigned (`bad_signature`) and cav2's
//!   state of the step before again (`replay`).
//!
//! A third stream on `/legacy/...` holds the clean messages as a recording made
//! before signatures holds them: the old schema (no `#@tail` fields) and the old
//! bytes (no signature, no state sequence).
//!
//! Two real `fusion_node`s with `require_signatures: true` and the same trust store
//! (attacked, clean) and one with the default `false` (legacy) run in one launch
//! over iceoryx2. All three publish every step with cav2, rsu1 and rsu2 fused; the
//! attacked one counts every attack by its reason (exactly), the others drop
//! nothing; and the attacked and legacy nodes' objects equal the clean node's,
//! message for message.
//!
//! `unsigned_mode_takes_what_signed_mode_refuses` (in-process): the same attacks
//! against a node with `require_signatures: false` (old recordings): nothing is
//! checked, so the forged ego feature opens a step of its own, which is why signed
//! mode exists.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::time::Duration;

use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::auth::{self, SecretKey};
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_msgs::{cdr, RosMessage, TypeInfo};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::{FusionNode, FusionNodeParams};
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::TransportExt;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, BagWriter, WriterOptions};
use v2xpnp_tests::crafted::{self, cav1_params, runtime, AGENTS, STEP, T0};
use v2xpnp_tests::{bin, repo, run_launch};
use v2xpnp_vocab::AgentType;

/// Steps of the bag; the last one only opens a step that flushes the one before.
const STEPS: i64 = 6;

/// [`crafted::feature`] with values that differ between agents.
fn feature(
    rt: &Runtime,
    agent: (&str, AgentType, i32),
    at: (f64, f64),
    stamp: i64,
    sequence: u32,
) -> BevFeature {
    crafted::feature(rt, agent, at, stamp, sequence, agent.0.len())
}

fn state(f: &BevFeature) -> AgentState {
    AgentState {
        header: Header::new(f.header.stamp.clone(), "map"),
        agent_id: f.agent_id.clone(),
        agent_index: f.agent_index,
        agent_type: f.agent_type,
        pose: f.pose.clone(),
        sequence: f.sequence,
        ..Default::default()
    }
}

/// The definition of `T` as recorded before its `#@tail` fields.
fn old_definition<T: RosMessage>() -> &'static str {
    let d = T::DEFINITION;
    let tail = d.find("\n#@tail").unwrap() + 1;
    let deps = d[tail..].find("\n====").map_or(d.len(), |i| tail + i + 1);
    Box::leak(format!("{}{}", &d[..tail], &d[deps..]).into_boxed_str())
}

/// `f`'s CDR bytes as a recorder wrote them before signatures: up to the end of
/// its payload (the last old field: a 4-aligned length, then the bytes).
fn old_feature_bytes(f: &BevFeature) -> Vec<u8> {
    let mut f = f.clone();
    f.signature.clear();
    let full = cdr::encode(&f).unwrap();
    // The signature's length word starts at body offset `at`; the payload ends at
    // `end`, with `end - payload` 4-aligned (its own length word before it).
    let at = full.len() - 4 - 4;
    let end = at - (at - f.payload.len()) % 4;
    let old = full[..4 + end].to_vec();
    assert_eq!(&old[old.len() - f.payload.len()..], &f.payload[..]);
    old
}

/// `s`'s CDR bytes before signatures: without `sequence` and `signature` (the
/// last old field, a float64, ends 8-aligned: no padding before them).
fn old_state_bytes(s: &AgentState) -> Vec<u8> {
    let mut s = s.clone();
    s.signature.clear();
    let full = cdr::encode(&s).unwrap();
    full[..full.len() - 8].to_vec()
}

fn signed<T: auth::Signed>(mut msg: T, key: &SecretKey) -> T {
    auth::sign(&mut msg, key).unwrap();
    msg
}

/// One step's messages on the features and the states topic, in order.
struct StepMsgs {
    features: Vec<BevFeature>,
    states: Vec<AgentState>,
}

/// Step `k`'s genuine messages (states first, then the peers' features, the ego's
/// last), and with `attacks` the four forged features and two forged states.
fn step_msgs(
    rt: &Runtime,
    keys: &[SecretKey; 4],
    attacker: &SecretKey,
    k: i64,
    attacks: bool,
) -> StepMsgs {
    let t = T0 + k * STEP;
    let real: Vec<BevFeature> = AGENTS
        .iter()
        .zip(keys)
        .map(|(&(id, ty, index, x, y), key)| {
            signed(feature(rt, (id, ty, index), (x, y), t, k as u32), key)
        })
        .collect();
    let mut states: Vec<AgentState> = real
        .iter()
        .zip(keys)
        .map(|(f, key)| signed(state(f), key))
        .collect();
    let mut features = Vec::new();
    let attacks = attacks && k >= 1;
    if attacks {
        // rsu1's state unsigned; cav2's state of the step before, again.
        let mut unsigned = states[2].clone();
        unsigned.sequence += 1;
        unsigned.signature.clear();
        states.insert(2, unsigned);
        let before = step_msgs(rt, keys, attacker, k - 1, false);
        states.push(before.states[1].clone());
        // An agent the store does not list, near the ego.
        features.push(signed(
            feature(rt, ("fake0", AgentType::Cav, 7), (3.0, 0.0), t, k as u32),
            attacker,
        ));
        // rsu2 tampered with, ahead of its real feature.
        let mut tampered = real[3].clone();
        tampered.sequence += 1;
        let n = tampered.payload.len();
        tampered.payload[n / 2] ^= 0x10;
        features.push(tampered);
    }
    // The peers, then the ego.
    for (i, f) in real.iter().enumerate().skip(1).rev() {
        features.push(f.clone());
        if attacks && i == 1 {
            // cav2's feature of the step before, after its current one.
            let before = step_msgs(rt, keys, attacker, k - 1, false);
            features.push(before.features[0].clone());
        }
    }
    if attacks {
        // The ego's id at the ego's stamp, 5 m off, signed by the attacker.
        features.push(signed(
            feature(rt, ("cav1", AgentType::Cav, 1), (5.0, 0.0), t, k as u32),
            attacker,
        ));
    }
    features.push(real[0].clone());
    StepMsgs { features, states }
}

/// `v2xpnp keygen` for each agent, into `dir` with `dir/trust.yaml`.
fn keygen(dir: &Path) -> [SecretKey; 4] {
    let store = dir.join("trust.yaml");
    for (id, ty, ..) in AGENTS {
        let out = std::process::Command::new(bin("v2xpnp"))
            .args(["keygen", "--agent", id, "--role", ty.name(), "--out"])
            .arg(dir.join("keys"))
            .arg("--trust-store")
            .arg(&store)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "keygen {id}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    AGENTS.map(|(id, ..)| SecretKey::read_file(&dir.join(format!("keys/{id}.key"))).unwrap())
}

#[test]
fn signed_peers_fused_forgeries_rejected_through_the_real_fusion_node() {
    bin("fusion_node");
    let weights = repo().join("models/weights/lite.safetensors");
    let weights = weights.exists().then_some(weights);
    let rt = runtime(weights.as_deref());
    let dir = tempfile::tempdir().unwrap();
    let keys = keygen(dir.path());
    let attacker = SecretKey::from_seed([0xa5; 32]);

    let bag = dir.path().join("signed.mcap");
    let mut w = BagWriter::create_file(&bag, WriterOptions::default()).unwrap();
    let topics = [
        ("/v2x/bev_features", "/v2x/agent_states", true),
        ("/clean/v2x/bev_features", "/clean/v2x/agent_states", false),
    ];
    for (f, s, _) in topics {
        w.add_topic::<BevFeature>(f, &Qos::reliable(32)).unwrap();
        w.add_topic::<AgentState>(s, &Qos::reliable(32)).unwrap();
    }
    let old = |info: TypeInfo, definition| TypeInfo { definition, ..info };
    let (legacy_features, legacy_states) = ("/legacy/v2x/bev_features", "/legacy/v2x/agent_states");
    w.add_topic_of(
        legacy_features,
        old(TypeInfo::of::<BevFeature>(), old_definition::<BevFeature>()),
        &Qos::reliable(32),
    )
    .unwrap();
    w.add_topic_of(
        legacy_states,
        old(TypeInfo::of::<AgentState>(), old_definition::<AgentState>()),
        &Qos::reliable(32),
    )
    .unwrap();
    w.add_topic::<AgentState>("/signed_test/tail", &Qos::reliable(1))
        .unwrap();
    for k in 0..=STEPS {
        let mut log = (T0 + k * STEP) as u64;
        for (features_topic, states_topic, attacks) in topics {
            let m = step_msgs(&rt, &keys, &attacker, k, attacks);
            for s in &m.states {
                log += 1_000_000;
                w.write(states_topic, log, s).unwrap();
            }
            for f in &m.features {
                log += 1_000_000;
                w.write(features_topic, log, f).unwrap();
            }
        }
        let m = step_msgs(&rt, &keys, &attacker, k, false);
        for s in &m.states {
            log += 1_000_000;
            w.write_raw(legacy_states, log, &old_state_bytes(s))
                .unwrap();
        }
        for f in &m.features {
            log += 1_000_000;
            w.write_raw(legacy_features, log, &old_feature_bytes(f))
                .unwrap();
        }
    }
    let end = T0 + (STEPS + 4) * STEP;
    let tail = AgentState {
        header: Header::new(Time::from_nanos(end), "map"),
        agent_id: "tail".into(),
        ..Default::default()
    };
    w.write("/signed_test/tail", end as u64, &tail).unwrap();
    w.finish().unwrap();

    let record = dir.path().join("objects.mcap");
    let launch = dir.path().join("signed.launch.yaml");
    let node = |ns: &str, features: &str, states: &str, signed: bool| {
        format!(
            r#"- node:
    pkg: v2xpnp
    exec: fusion_node
    name: fusion_node
    namespace: {ns}
    output: screen
    on_exit: shutdown
    param:
    - from: {params}
    - {{name: use_sim_time, value: "true"}}
    - {{name: agent_id, value: cav1}}
    - {{name: agent_type, value: cav}}
    - {{name: agent_index, value: "1"}}
    - {{name: features_topic, value: {features}}}
    - {{name: states_topic, value: {states}}}
    - {{name: objects_topic, value: perception/objects}}
    - {{name: markers_topic, value: perception/markers}}
    - {{name: transport, value: iceoryx2}}
    - {{name: model_config, value: {config}}}
    - {{name: weights, value: "{weights}"}}
    - {{name: trust_store, value: {trust}}}
    - {{name: require_signatures, value: "{signed}"}}
"#,
            params = repo().join("launch_yaml/params/nodes.yaml").display(),
            config = repo().join("models/configs/lite.yaml").display(),
            weights = weights
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            trust = dir.path().join("trust.yaml").display(),
        )
    };
    std::fs::write(
        &launch,
        format!(
            r#"launch:
{attacked}{clean}{legacy}- executable:
    name: record
    cmd: v2xpnp record --out {record} --transport iceoryx2 --topics /cav1/perception/objects /clean/perception/objects /legacy/perception/objects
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
            attacked = node("cav1", "/v2x/bev_features", "/v2x/agent_states", true),
            clean = node(
                "clean",
                "/clean/v2x/bev_features",
                "/clean/v2x/agent_states",
                true
            ),
            legacy = node("legacy", legacy_features, legacy_states, false),
            record = record.display(),
            bag = bag.display(),
        ),
    )
    .unwrap();
    let log = run_launch(
        &launch,
        "v2xt_signed_",
        "warn,fusion_node=info,v2xpnp_nodes::fusion=info,v2xpnp_timing=debug",
    );

    let rec = BagReader::open(&record).unwrap();
    let objects = |topic: &str| -> Vec<PredictedObjects> {
        rec.messages::<PredictedObjects>(topic)
            .unwrap()
            .map(|m| m.unwrap().msg)
            .collect()
    };
    let (attacked, clean, legacy) = (
        objects("/cav1/perception/objects"),
        objects("/clean/perception/objects"),
        objects("/legacy/perception/objects"),
    );
    let want: Vec<i64> = (0..STEPS).map(|k| T0 + k * STEP).collect();
    for (name, got) in [
        ("attacked", &attacked),
        ("clean", &clean),
        ("legacy", &legacy),
    ] {
        let stamps: Vec<i64> = got.iter().map(|o| o.header.stamp.as_nanos()).collect();
        assert_eq!(
            stamps.get(..want.len()),
            Some(&want[..]),
            "{name}: objects at {stamps:?}:\n{log}"
        );
    }
    // The attacks change nothing the node publishes; the old recording replays
    // unsigned to the same objects.
    assert!(
        attacked[..want.len()] == clean[..want.len()],
        "the attacked node's objects differ from the clean node's"
    );
    assert!(
        legacy[..want.len()] == clean[..want.len()],
        "the legacy node's objects differ from the clean node's"
    );
    // Every step fused the three peers (the three nodes' timing lines).
    for t in &want {
        let lines: Vec<&str> = log
            .lines()
            .filter(|l| l.contains(&format!("fusion cav1 stamp_ns={t} ")))
            .collect();
        assert_eq!(lines.len(), 3, "step {t}: {lines:?}\n{log}");
        for line in lines {
            assert!(
                line.contains(" fused=cav2,rsu1,rsu2 "),
                "step {t}: {line}\n{log}"
            );
        }
    }
    // Each attack counted by its reason, exactly (steps 1 to STEPS); the clean
    // node dropped nothing.
    let summaries: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("steps,") && l.contains("dropped:"))
        .collect();
    let of = |ns: &str| {
        summaries
            .iter()
            .find(|l| l.contains(&format!("/{ns}/fusion_node:")))
            .unwrap_or_else(|| panic!("no summary of /{ns}/fusion_node:\n{log}"))
    };
    let attacked_summary = of("cav1");
    println!("{attacked_summary}");
    let n = STEPS;
    let dropped = attacked_summary
        .split("dropped: ")
        .nth(1)
        .unwrap()
        .trim_end();
    assert_eq!(
        dropped,
        format!(
            "bad_signature={}, replay={}, spoofed_ego={n}, unknown_agent={n}",
            2 * n,
            2 * n
        ),
        "{attacked_summary}\n{log}"
    );
    for ns in ["clean", "legacy"] {
        assert!(
            of(ns).trim_end().ends_with("dropped: nothing"),
            "{}\n{log}",
            of(ns)
        );
    }
    assert!(
        log.contains("signed features required, 4 agents trusted (cav1,cav2,rsu1,rsu2)"),
        "{log}"
    );
}

fn params(require_signatures: bool, trust_store: &Path) -> FusionNodeParams {
    FusionNodeParams {
        trust_store: trust_store.display().to_string(),
        require_signatures,
        ..cav1_params()
    }
}

#[test]
fn unsigned_mode_takes_what_signed_mode_refuses() {
    let rt = runtime(None);
    let dir = tempfile::tempdir().unwrap();
    let keys = keygen(dir.path());
    let attacker = SecretKey::from_seed([0xa5; 32]);
    let store = dir.path().join("trust.yaml");
    let mut steps = Vec::new();
    for require in [true, false] {
        let bus = InprocTransport::new();
        let features = bus
            .publisher::<BevFeature>("/v2x/bev_features", &Qos::reliable(32))
            .unwrap();
        let states = bus
            .publisher::<AgentState>("/v2x/agent_states", &Qos::reliable(32))
            .unwrap();
        let mut node = FusionNode::new(
            "/cav1/fusion_node",
            params(require, &store),
            &rt,
            &bus,
            Box::new(ManualClock::new()),
        )
        .unwrap();
        let mut published = 0;
        for k in 0..3 {
            let m = step_msgs(&rt, &keys, &attacker, k, true);
            for s in &m.states {
                states.publish(s).unwrap();
            }
            for f in &m.features {
                features.publish(f).unwrap();
                published += node.spin_once(Duration::ZERO).unwrap();
            }
        }
        published += node.flush();
        steps.push((published, node.drops().summary()));
    }
    // Signed: steps 0 and 1 (the last one's ego feature is pending until the
    // flush: 3 steps in all), each attack dropped by its reason.
    assert_eq!(steps[0].0, 3, "{:?}", steps[0]);
    assert_eq!(
        steps[0].1,
        "bad_signature=4, replay=4, spoofed_ego=2, unknown_agent=2"
    );
    // Unsigned: the forged ego feature at the ego's stamp opens the step, the
    // real one is then not newer (time_backwards); fake0 is fused.
    assert!(steps[1].1.contains("time_backwards=2"), "{:?}", steps[1]);
    assert!(!steps[1].1.contains("spoofed_ego"), "{:?}", steps[1]);
}

#[test]
fn a_signed_node_needs_a_trust_store_listing_the_ego() {
    let rt = runtime(None);
    let dir = tempfile::tempdir().unwrap();
    let bus = InprocTransport::new();
    let store = dir.path().join("trust.yaml");
    let other = SecretKey::from_seed([1; 32]).public_key();
    std::fs::write(
        &store,
        format!("agents:\n  cav2: {{public_key: {other}}}\n"),
    )
    .unwrap();
    let err = FusionNode::new(
        "/cav1/fusion_node",
        params(true, &store),
        &rt,
        &bus,
        Box::new(ManualClock::new()),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("does not list the ego cav1"), "{err}");
    std::fs::write(&store, "agents:\n  cav1: {public_key: 00}\n").unwrap();
    let err = FusionNode::new(
        "/cav1/fusion_node",
        params(true, &store),
        &rt,
        &bus,
        Box::new(ManualClock::new()),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("trust.yaml:2:"), "{err}");
    let mut p = params(true, &store);
    p.trust_store.clear();
    let err = p.validate("/cav1/fusion_node").unwrap_err().to_string();
    assert!(err.contains("needs a `trust_store`"), "{err}");
}
