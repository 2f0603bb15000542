//! An independent DDS peer talks to the real node processes: Eclipse Cyclone DDS
//! (`tests/python/dds_peer.py`, PyPI `cyclonedds` 11.0.1 from the test tools' venv,
//! with IDL types of its own) and the `agent_node` + `fusion_node` of cav1 over DDS
//! (ros2-client over RustDDS), all inside one private network namespace
//! (`v2xpnp_nodes::netns::isolate`; Cyclone DDS is also told to use `lo` only), on a
//! domain of their own (`ROS_DOMAIN_ID` for every process).
//!
//! - Python -> agent: `/tf_static`, cav1's odometry and 31 synthetic PointCloud2 at
//!   stamps 1700000000.0 s + k * 0.1 s (written by Cyclone DDS, XCDR1). The agent
//!   node must step on exactly the 2 Hz grid clouds: this process (a RustDDS
//!   subscriber) and Python both see an `AgentState`, and this process a
//!   `BevFeature`, per step, stamped with the Python cloud's stamp.
//! - fusion -> Python: `/cav1/perception/objects` (autoware PredictedObjects)
//!   decoded by Cyclone DDS with Python's IDL types: one per step, frame `map`,
//!   well-formed objects, and the same stamps and object counts as this process
//!   received over RustDDS.
//! - both nodes -> Python: `/diagnostics` (diagnostic_msgs/DiagnosticArray) and each
//!   node's `~/debug/processing_time_ms` (tier4_debug_msgs/Float64Stamped), decoded
//!   with Python's IDL types: a status per node named `<node>: node_status`,
//!   hardware id `cav1`, counting every step, with the step times, silent inputs,
//!   drops and (fusion) peers; one processing time per step, stamped with it.
//!
//! - Python -> both nodes' ROS 2 parameter services, before the clouds, as
//!   `ros2 param` over rmw_cyclonedds_cpp calls them (its request/reply mapping, its
//!   own IDL types): every parameter listed with the value and type the params file
//!   and the `-p` rules give (Python reads the file with ruamel.yaml; here every
//!   value is also checked against the node's own merged configuration), types and
//!   descriptors (settable ones writable, the rest read-only); settable parameters
//!   set and read back (`step_budget_ms` of both, then seen in their
//!   `/diagnostics`), read-only and wrongly typed ones refused with the reason and
//!   unchanged, `set_parameters_atomically` all or nothing.
//! - both nodes -> Python: `/rosout` (rcl_interfaces/msg/Log): lines of
//!   `cav1.agent_node` and `cav1.fusion_node`, among them each accepted and refused
//!   set, with rcl's levels, wall-clock stamps, file and line.
//!
//! No timed assertion: the Python peer waits for the agent's state after each step
//! cloud (flow control), and every wait has a generous deadline that fails the test
//! only when nothing arrives.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use v2xpnp_tests::{bin, repo};

use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_nodes::agent::AgentNodeParams;
use v2xpnp_nodes::fusion::FusionNodeParams;
use v2xpnp_nodes::parameters::{LiveParams, NodeParams};
use v2xpnp_nodes::transport::dds::{DdsConfig, DdsTransport};
use v2xpnp_nodes::transport::TransportExt;
use v2xpnp_ros::params::{NodeConfig, ParamValue};
use v2xpnp_ros::Qos;
use v2xpnp_tests::python;

/// A domain of their own (any id works inside the namespace; not the default 0).
const DOMAIN: &str = "42";

const T0_NS: i64 = 1_700_000_000_000_000_000;
const CLOUDS: i64 = 31;

fn params_file() -> std::path::PathBuf {
    repo().join("launch_yaml/params/nodes.yaml")
}

/// The `-p` rules of a node (after the params file).
fn rules(extra: &[&str]) -> Vec<String> {
    let mut rules: Vec<String> = [
        "agent_id:=cav1",
        "agent_index:=1",
        "transport:=dds",
        "use_sim_time:=false",
    ]
    .iter()
    .map(|r| r.to_string())
    .collect();
    rules.push(format!(
        "model_config:={}",
        repo().join("models/configs/lite.yaml").display()
    ));
    let weights = repo().join("models/weights/lite.safetensors");
    if weights.exists() {
        rules.push(format!("weights:={}", weights.display()));
    }
    rules.extend(extra.iter().map(|e| e.to_string()));
    rules
}

/// The `--ros-args` of a node.
fn ros_args(exe: &str, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = [
        "--ros-args".into(),
        "-r".into(),
        format!("__node:={exe}"),
        "-r".into(),
        "__ns:=/cav1".into(),
        "--params-file".into(),
        params_file().display().to_string(),
    ]
    .into();
    for r in rules(extra) {
        args.push("-p".into());
        args.push(r);
    }
    args
}

const FUSION_EXTRA: &[&str] = &["collaboration_mode:=vc"];

fn node(exe: &str, log: &Path, extra: &[&str]) -> Child {
    let mut cmd = Command::new(bin(exe));
    cmd.args(ros_args(exe, extra));
    let log = std::fs::File::create(log).unwrap();
    cmd.env("ROS_DOMAIN_ID", DOMAIN)
        .env("V2XPNP_TORCH_THREADS", "1")
        .env(
            "RUST_LOG",
            format!(
                "warn,agent_node=info,fusion_node=info,v2xpnp_nodes=info,{}",
                v2xpnp_nodes::transport::dds::QUIET_LOG_DIRECTIVES
            ),
        )
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap()
}

fn stop(mut child: Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(20);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.wait();
}

#[derive(Default)]
struct Seen {
    states: Vec<i64>,
    features: Vec<(i64, i64, usize)>,
    objects: BTreeMap<i64, (String, usize)>,
}

#[test]
fn cyclonedds_peer_and_nodes() {
    if !v2xpnp_nodes::netns::isolate("cyclonedds_peer_and_nodes") {
        return;
    }
    let python = python::interpreter();
    let dir = tempfile::tempdir().unwrap();

    // This process: a RustDDS participant that sees what the nodes publish.
    let config = DdsConfig {
        domain_id: DOMAIN.parse().unwrap(),
        node_name: "dds_peer_test".into(),
        ..DdsConfig::default()
    };
    let t = DdsTransport::new(&config).unwrap();
    let mut states = t
        .subscriber::<AgentState>("/v2x/agent_states", &Qos::reliable(100))
        .unwrap();
    let mut features = t
        .subscriber::<BevFeature>("/v2x/bev_features", &Qos::reliable(100))
        .unwrap();
    let mut objects = t
        .subscriber::<PredictedObjects>("/cav1/perception/objects", &Qos::reliable(100))
        .unwrap();

    let agent_log = dir.path().join("agent.log");
    let fusion_log = dir.path().join("fusion.log");
    let agent = node("agent_node", &agent_log, &[]);
    let fusion = node("fusion_node", &fusion_log, FUSION_EXTRA);

    let done = Arc::new(AtomicBool::new(false));
    let collector = {
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            let mut seen = Seen::default();
            loop {
                let finished = done.load(Ordering::SeqCst);
                while let Some(s) = states.try_recv().unwrap() {
                    seen.states.push(s.msg.header.stamp.as_nanos());
                }
                while let Some(f) = features.try_recv().unwrap() {
                    let m = &f.msg;
                    assert_eq!(m.agent_id, "cav1");
                    seen.features.push((
                        m.header.stamp.as_nanos(),
                        m.frame_stamps.first().map_or(-1, |s| s.as_nanos()),
                        v2xpnp_msgs::cdr::encode(m).unwrap().len(),
                    ));
                }
                while let Some(o) = objects.try_recv().unwrap() {
                    seen.objects.insert(
                        o.msg.header.stamp.as_nanos(),
                        (o.msg.header.frame_id.clone(), o.msg.objects.len()),
                    );
                }
                if finished {
                    return seen;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };

    let out = dir.path().join("peer.json");
    let mut overrides = Vec::new();
    for (exe, extra) in [("agent_node", &[][..]), ("fusion_node", FUSION_EXTRA)] {
        for r in rules(extra) {
            overrides.push("--override".to_string());
            overrides.push(format!("{exe}:{r}"));
        }
    }
    let started_wall_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let mut peer = Command::new(&python)
        .arg(python::script("dds_peer.py"))
        .arg(&out)
        .args(["--agent", "cav1", "--ego", "cav1", "--clouds"])
        .arg(CLOUDS.to_string())
        .arg("--params-file")
        .arg(params_file())
        .args(&overrides)
        .env("ROS_DOMAIN_ID", DOMAIN)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    // The script bounds its own waits (60 s discovery, 30 s per step, 20 s at the
    // end); this only guards against a hang.
    let deadline = Instant::now() + Duration::from_secs(110);
    let status = loop {
        if let Some(s) = peer.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = peer.kill();
            break peer.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    // Let the last samples reach this process too (reliable; nothing is timed).
    std::thread::sleep(Duration::from_millis(500));
    stop(agent);
    stop(fusion);
    done.store(true, Ordering::SeqCst);
    let seen = collector.join().unwrap();
    let logs = format!(
        "agent_node:\n{}\nfusion_node:\n{}",
        std::fs::read_to_string(&agent_log).unwrap_or_default(),
        std::fs::read_to_string(&fusion_log).unwrap_or_default()
    );
    assert!(status.success(), "dds_peer.py failed ({status}):\n{logs}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    println!("{logs}");

    let problems = report["problems"].as_array().unwrap();
    assert!(problems.is_empty(), "the peer found: {problems:?}\n{logs}");
    let cloud_stamps: Vec<i64> = report["cloud_stamps_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(
        cloud_stamps,
        (0..CLOUDS)
            .map(|k| T0_NS + k * 100_000_000)
            .collect::<Vec<_>>()
    );
    let steps: Vec<i64> = cloud_stamps
        .iter()
        .copied()
        .filter(|s| (s - T0_NS) % 500_000_000 == 0)
        .collect();
    assert_eq!(steps.len(), 7);

    // (b) The agent node consumed the Python clouds: one state and one feature per
    // step, stamped with the step cloud's stamp (seen over RustDDS and Cyclone DDS).
    let mut state_stamps = seen.states.clone();
    state_stamps.sort_unstable();
    assert_eq!(state_stamps, steps, "AgentStates seen here\n{logs}");
    let feature_stamps: Vec<i64> = seen.features.iter().map(|f| f.0).collect();
    assert_eq!(feature_stamps, steps, "BevFeatures seen here\n{logs}");
    for (stamp, newest_frame, _) in &seen.features {
        assert_eq!(stamp, newest_frame, "frame_stamps[0] is the cloud's stamp");
    }
    let mut peer_states: Vec<i64> = report["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            assert_eq!(s["agent_id"], "cav1");
            assert_eq!(s["frame_id"], "map");
            s["stamp_ns"].as_i64().unwrap()
        })
        .collect();
    peer_states.sort_unstable();
    assert_eq!(peer_states, steps, "AgentStates Cyclone DDS decoded");

    // (a) The fusion node's PredictedObjects reached Cyclone DDS, decoded with its
    // own IDL types: one per step, frame `map`, the same as RustDDS delivered here.
    let peer_objects: BTreeMap<i64, (String, usize)> = report["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            (
                o["stamp_ns"].as_i64().unwrap(),
                (
                    o["frame_id"].as_str().unwrap().to_string(),
                    o["count"].as_u64().unwrap() as usize,
                ),
            )
        })
        .collect();
    assert_eq!(
        peer_objects.keys().copied().collect::<Vec<_>>(),
        steps,
        "PredictedObjects Cyclone DDS decoded\n{logs}"
    );
    assert!(peer_objects.values().all(|(frame, _)| frame == "map"));
    assert_eq!(
        peer_objects, seen.objects,
        "Cyclone DDS and RustDDS saw the same PredictedObjects (stamp -> frame, count)"
    );
    // (c) Diagnostics, as Cyclone DDS decoded them (its own IDL DiagnosticArray).
    let statuses = report["diagnostics"].as_array().unwrap();
    for node in ["agent_node", "fusion_node"] {
        let name = format!("{node}: node_status");
        let last = statuses
            .iter()
            .rfind(|s| s["name"] == name.as_str())
            .unwrap_or_else(|| panic!("no status {name} reached Cyclone DDS\n{logs}"));
        println!("dds_peer: last {name}: {last}");
        let v = &last["values"];
        assert_eq!(last["hardware_id"], "cav1");
        assert_eq!(
            v["steps"],
            steps.len().to_string(),
            "{name} counts every step"
        );
        let ms = |k: &str| -> f64 { v[k].as_str().unwrap().parse().unwrap() };
        assert!(ms("step_time_last_ms") > 0.0 && ms("step_time_max_ms") >= ms("step_time_mean_ms"));
        // Set through the parameter services before the first cloud.
        let budget = if node == "agent_node" { 750.0 } else { 600.0 };
        assert_eq!(
            ms("step_time_budget_ms"),
            budget,
            "{name}: the budget set at run time"
        );
        assert_eq!(v["drops_total"], "0", "{name}: {last}");
        let level = last["level"].as_u64().unwrap();
        assert!(level <= 1, "{name}: {last}");
        // Only the map may be silent (nobody publishes it here): a warning.
        let silent = v["inputs_silent"].as_str().unwrap();
        assert!(
            silent == "none" || (node == "fusion_node" && silent.starts_with("/map/vector (")),
            "{name}: silent {silent}"
        );
        if silent != "none" {
            assert_eq!(level, 1);
        }
        // The stamps of the processing times are the steps'.
        let times: Vec<i64> = report["processing_time"][node]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| {
                assert!(t[1].as_f64().unwrap() > 0.0);
                t[0].as_i64().unwrap()
            })
            .collect();
        assert_eq!(times, steps, "{node}'s processing_time_ms stamps");
    }
    let agent_status = statuses
        .iter()
        .rfind(|s| s["name"] == "agent_node: node_status")
        .unwrap();
    assert_eq!(
        agent_status["values"]["received:/cav1/lidar/points"],
        CLOUDS.to_string()
    );
    let fusion_status = statuses
        .iter()
        .rfind(|s| s["name"] == "fusion_node: node_status")
        .unwrap();
    // VC with no peer: the ego alone.
    assert_eq!(fusion_status["values"]["peers_known"], "0");
    assert_eq!(fusion_status["values"]["peers_fused_last_step"], "0");

    check_parameters(&report["parameters"], &logs);
    check_rosout(&report, started_wall_ns, &logs);

    let total: usize = peer_objects.values().map(|v| v.1).sum();
    println!(
        "dds_peer: {} steps; {total} objects over {} PredictedObjects; BevFeature CDR {} B",
        steps.len(),
        peer_objects.len(),
        seen.features.first().map_or(0, |f| f.2)
    );
}

/// The value `live` holds for `name`, as the Python report writes it: `[type, value]`.
fn wire_value(v: &ParamValue) -> serde_json::Value {
    let t = v2xpnp_nodes::parameters::parameter_type::of(v);
    let value = match v {
        ParamValue::Bool(b) => serde_json::json!(b),
        ParamValue::Integer(i) => serde_json::json!(i),
        ParamValue::Double(d) => serde_json::json!(d),
        ParamValue::String(s) => serde_json::json!(s),
        ParamValue::BoolArray(a) => serde_json::json!(a),
        ParamValue::IntegerArray(a) => serde_json::json!(a),
        ParamValue::DoubleArray(a) => serde_json::json!(a),
        ParamValue::StringArray(a) => serde_json::json!(a),
    };
    serde_json::json!([t, value])
}

/// The parameters the node `exe` starts with, by its own merged configuration.
fn configured<T: NodeParams>(exe: &str, extra: &[&str]) -> LiveParams<T> {
    let cfg = NodeConfig::from_args(exe, "/", ros_args(exe, extra)).unwrap();
    LiveParams::new(&cfg, &cfg.typed::<T>().unwrap()).unwrap()
}

fn check_node_parameters<T: NodeParams>(
    report: &serde_json::Value,
    exe: &str,
    extra: &[&str],
    prefixes: &[&str],
    logs: &str,
) {
    let fqn = format!("/cav1/{exe}");
    let r = &report[fqn.as_str()];
    assert!(
        r.is_object(),
        "no parameters of {fqn} in the report\n{logs}"
    );
    let live = configured::<T>(exe, extra);
    // Every parameter the node declares, each with its configured value and type.
    let names: Vec<String> = serde_json::from_value(r["names"].clone()).unwrap();
    assert_eq!(names, live.names(), "{fqn}: list_parameters");
    assert!(names.iter().any(|n| n == "use_sim_time"));
    assert_eq!(
        r["prefixes"],
        serde_json::json!(prefixes),
        "{fqn}: prefixes"
    );
    for n in &names {
        assert_eq!(
            r["values"][n.as_str()],
            wire_value(&live.get(n).unwrap()),
            "{fqn}: get_parameters {n}"
        );
    }
    // Every entry of the params file for this node, and the -p rules, were checked
    // by Python (no problem reported); there are such entries.
    let expected = r["expected"].as_object().unwrap();
    assert!(expected.len() >= 10, "{fqn}: {expected:?}");
    assert_eq!(r["values"]["transport"], serde_json::json!([4, "dds"]));
    // Types: the listed ones' and NOT_SET for an unknown name.
    let probe: Vec<String> = serde_json::from_value(r["probe"].clone()).unwrap();
    let types: Vec<u64> = serde_json::from_value(r["probe_types"].clone()).unwrap();
    let want: Vec<u64> = probe
        .iter()
        .map(|n| {
            live.get(n).map_or(0, |v| {
                u64::from(v2xpnp_nodes::parameters::parameter_type::of(&v))
            })
        })
        .collect();
    assert_eq!(types, want, "{fqn}: get_parameter_types {probe:?}");
    assert_eq!(types.last(), Some(&0));
    // Descriptors: settable ones writable with a description, the rest read-only.
    for n in &names {
        let d = &r["descriptors"][n.as_str()];
        let settable = T::SETTABLE.iter().any(|s| s.name == n);
        assert_eq!(d["read_only"], !settable, "{fqn}: {n}: {d}");
        assert_eq!(d["type"], r["values"][n.as_str()][0], "{fqn}: {n}: {d}");
        if settable {
            assert!(!d["description"].as_str().unwrap().is_empty(), "{fqn}: {n}");
        } else {
            assert!(d["additional_constraints"]
                .as_str()
                .unwrap()
                .contains("read-only"));
        }
    }
}

fn check_parameters(report: &serde_json::Value, logs: &str) {
    check_node_parameters::<AgentNodeParams>(report, "agent_node", &[], &["static_pose"], logs);
    check_node_parameters::<FusionNodeParams>(report, "fusion_node", FUSION_EXTRA, &[], logs);
    let sets = |fqn: &str| report[fqn]["sets"].as_array().unwrap().clone();
    let outcome = |s: &serde_json::Value| {
        (
            s["results"].as_array().unwrap().len(),
            s["results"][0]["successful"].as_bool().unwrap(),
            s["results"][0]["reason"].as_str().unwrap().to_string(),
        )
    };
    let agent = sets("/cav1/agent_node");
    let fusion = sets("/cav1/fusion_node");
    assert_eq!((agent.len(), fusion.len()), (3, 4));
    // Settable: accepted and read back.
    for (s, after) in [
        (&agent[0], serde_json::json!([3, 750.0])),
        (&fusion[0], serde_json::json!([3, 42.5])),
    ] {
        assert_eq!(outcome(s), (1, true, String::new()), "{s}");
        assert_eq!(s["after"], after, "{s}");
    }
    // Read-only or the wrong type: refused with the reason, unchanged.
    for (s, why) in [
        (&agent[1], "'step_hz' is read-only"),
        (&agent[2], "has type double, not string"),
        (&fusion[1], "'collaboration_mode' is read-only"),
    ] {
        let (n, ok, reason) = outcome(s);
        assert!(n == 1 && !ok && reason.contains(why), "{s}");
        assert_eq!(s["after"], s["before"], "{s}");
    }
    // Atomically: one read-only parameter refuses the whole set; two settable ones
    // are both applied.
    let (n, ok, reason) = outcome(&fusion[2]);
    assert!(
        n == 1 && !ok && reason.contains("'agent_id' is read-only"),
        "{}",
        fusion[2]
    );
    assert_eq!(fusion[2]["after"], serde_json::json!([3, 0.5]));
    assert_eq!(outcome(&fusion[3]), (1, true, String::new()));
    assert_eq!(fusion[3]["after"], serde_json::json!([3, 600.0]));
}

fn check_rosout(report: &serde_json::Value, started_wall_ns: u64, logs: &str) {
    let lines = report["rosout"].as_array().unwrap();
    let end_ns = report["wall_ns"].as_u64().unwrap();
    let of = |name: &str| -> Vec<&serde_json::Value> {
        lines.iter().filter(|l| l["name"] == name).collect()
    };
    let (agent, fusion) = (of("cav1.agent_node"), of("cav1.fusion_node"));
    assert_eq!(
        agent.len() + fusion.len(),
        lines.len(),
        "every /rosout line is one of the two nodes' (rcl's logger names)\n{lines:?}"
    );
    for l in lines {
        assert!(
            [10, 20, 30, 40, 50].contains(&l["level"].as_u64().unwrap()),
            "{l}"
        );
        // Stamped with the wall clock (no sim time here), while the test ran: the
        // nodes started before the peer, so from a minute before it.
        let stamp = l["stamp_ns"].as_u64().unwrap();
        assert!(
            stamp + 60_000_000_000 >= started_wall_ns && stamp <= end_ns,
            "{l}"
        );
    }
    let has = |lines: &[&serde_json::Value], level: u64, text: &str| {
        lines.iter().any(|l| {
            l["level"] == level
                && l["msg"].as_str().unwrap().contains(text)
                && !l["file"].as_str().unwrap().is_empty()
                && l["line"].as_u64().unwrap() > 0
        })
    };
    for (lines, level, text) in [
        (
            &agent,
            20,
            "/cav1/agent_node: parameter step_budget_ms set to 750",
        ),
        (&agent, 20, "/cav1/agent_node: refused to set step_hz"),
        (&agent, 20, "/cav1/agent_node: cav1 (cav) on dds"),
        (
            &fusion,
            20,
            "/cav1/fusion_node: parameter comm_range_m set to 42.5 (was 50.0)",
        ),
        (
            &fusion,
            20,
            "/cav1/fusion_node: refused to set collaboration_mode",
        ),
        (&fusion, 20, "/cav1/fusion_node: ego cav1"),
    ] {
        assert!(
            has(lines, level, text),
            "no /rosout line {text:?} at {level}: {lines:?}\n{logs}"
        );
    }
    println!(
        "dds_peer: /rosout: {} lines of cav1.agent_node, {} of cav1.fusion_node",
        agent.len(),
        fusion.len()
    );
}
