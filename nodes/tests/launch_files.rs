//! Every launch file in `launch_yaml/` resolves, with its default arguments, to the
//! expected processes; each node's command line, read back the way the node reads it
//! ([`NodeConfig`]), gives valid typed parameters ([`AgentNodeParams`],
//! [`FusionNodeParams`]) with the values of the parameter contract
//! (`launch_yaml/README.md`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use v2xpnp_msgs::feature::Communication;
use v2xpnp_nodes::agent::{AgentNodeParams, CloudQos, PoseSource, StaticPose};
use v2xpnp_nodes::fusion::FusionNodeParams;
use v2xpnp_nodes::map::MapNodeParams;
use v2xpnp_nodes::transport::TransportKind as Transport;
use v2xpnp_ros::launch::{self, LaunchDescription, LaunchOptions, ProcessSpec};
use v2xpnp_ros::params::{NodeConfig, ParamFile};
use v2xpnp_vocab::{AgentType, CollaborationMode};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

fn launch_dir() -> PathBuf {
    repo().join("launch_yaml")
}

/// Deterministic options: the repository as the share directory, a bin directory
/// that holds nothing (so the executables are "not built yet").
fn opts(args: &[(&str, &str)]) -> LaunchOptions {
    let mut o = LaunchOptions::from_env();
    o.share_dir = repo();
    o.bin_dirs = vec![PathBuf::from("/nonexistent/v2xpnp-bin")];
    o.env.remove("AMENT_PREFIX_PATH");
    o.env.insert("PATH".into(), String::new());
    o.args = args
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect();
    o
}

fn load(name: &str, args: &[(&str, &str)]) -> Result<LaunchDescription, launch::LaunchError> {
    launch::load(&launch_dir().join(name), &opts(args))
}

/// An agent: id, type, V2X-Real index.
type Agent = (&'static str, AgentType, i64);

/// The agents of each mode, and its ego.
fn mode_agents(mode: &str) -> (Vec<Agent>, Agent) {
    let cav1 = ("cav1", AgentType::Cav, 1);
    let cav2 = ("cav2", AgentType::Cav, 2);
    let rsu1 = ("rsu1", AgentType::Rsu, -1);
    let rsu2 = ("rsu2", AgentType::Rsu, -2);
    match mode {
        "vc" => (vec![cav1, cav2, rsu1, rsu2], cav1),
        "ic" => (vec![cav1, cav2, rsu1, rsu2], rsu1),
        "v2v" => (vec![cav1, cav2], cav1),
        _ => (vec![rsu1, rsu2], rsu1),
    }
}

fn labels(desc: &LaunchDescription) -> Vec<&str> {
    desc.processes.iter().map(|p| p.label.as_str()).collect()
}

fn process<'a>(desc: &'a LaunchDescription, label: &str) -> &'a ProcessSpec {
    desc.processes
        .iter()
        .find(|p| p.label == label)
        .unwrap_or_else(|| panic!("no process {label} in {:?}", labels(desc)))
}

/// Reads a node process's command line as the node will.
fn node_config(p: &ProcessSpec) -> Result<NodeConfig, Box<dyn std::error::Error>> {
    let exec = p.node.as_ref().map(|n| n.exec.clone()).unwrap_or_default();
    Ok(NodeConfig::from_args(&exec, "/", p.args.iter().cloned())?)
}

fn shipped_weights() -> String {
    repo()
        .join("models/weights/lite.safetensors")
        .to_string_lossy()
        .into_owned()
}

fn lite_config() -> String {
    repo()
        .join("models/configs/lite.yaml")
        .to_string_lossy()
        .into_owned()
}

fn check_agent(
    desc: &LaunchDescription,
    agent: &str,
    ty: AgentType,
    index: i64,
    transport: Transport,
) -> TestResult {
    let p = process(desc, &format!("{agent}/agent_node"));
    assert!(p.program.ends_with("agent_node"), "{}", p.program.display());
    assert!(
        p.respawn && !p.required,
        "{agent}: agents respawn and are not required"
    );
    assert_eq!(p.respawn_delay_secs, 1.0);
    let cfg = node_config(p)?;
    assert_eq!(cfg.fqn(), format!("/{agent}/agent_node"));
    let params = cfg.typed::<AgentNodeParams>()?;
    params.node.validate(&cfg.fqn())?;
    assert!(params.use_sim_time, "{agent}: use_sim_time");
    let want = AgentNodeParams {
        agent_id: agent.into(),
        agent_type: ty,
        agent_index: index,
        points_topic: "lidar/points".into(),
        points_qos: CloudQos::Reliable,
        intensity_max: 1.0,
        pose_source: PoseSource::Odometry,
        odometry_topic: "localization/odometry".into(),
        map_frame: "map".into(),
        base_frame: String::new(),
        tf_timeout_secs: 0.2,
        static_pose: StaticPose::default(),
        features_topic: "/v2x/bev_features".into(),
        states_topic: "/v2x/agent_states".into(),
        step_hz: 2.0,
        history_frames: 5,
        communication: Communication::OneStep,
        step_budget_ms: 0.0,
        diagnostics_topic: "/diagnostics".into(),
        processing_time_topic: "~/debug/processing_time_ms".into(),
        model_config: lite_config(),
        weights: shipped_weights(),
        transport,
        device: "cpu".into(),
        signing_key: String::new(),
    };
    assert_eq!(params.node, want);
    assert_eq!(
        cfg.resolve_topic(&params.node.points_topic)?,
        format!("/{agent}/lidar/points")
    );
    assert_eq!(
        cfg.resolve_topic(&params.node.odometry_topic)?,
        format!("/{agent}/localization/odometry")
    );
    assert_eq!(
        cfg.resolve_topic(&params.node.features_topic)?,
        "/v2x/bev_features"
    );
    assert_eq!(
        cfg.resolve_topic(&params.node.processing_time_topic)?,
        format!("/{agent}/agent_node/debug/processing_time_ms")
    );
    assert!(Path::new(&params.node.model_config).is_file());
    Ok(())
}

fn check_fusion(
    desc: &LaunchDescription,
    (ego, ty, index): (&str, AgentType, i64),
    mode: CollaborationMode,
    transport: Transport,
) -> TestResult {
    let p = process(desc, &format!("{ego}/fusion_node"));
    assert!(p.program.ends_with("fusion_node"));
    assert!(p.required && !p.respawn, "the fusion node is required");
    let cfg = node_config(p)?;
    assert_eq!(cfg.fqn(), format!("/{ego}/fusion_node"));
    let params = cfg.typed::<FusionNodeParams>()?;
    params.node.validate(&cfg.fqn())?;
    assert!(params.use_sim_time);
    let want = FusionNodeParams {
        agent_id: ego.into(),
        agent_type: ty,
        agent_index: index,
        collaboration_mode: mode,
        features_topic: "/v2x/bev_features".into(),
        states_topic: "/v2x/agent_states".into(),
        map_topic: "/map/vector".into(),
        objects_topic: "perception/objects".into(),
        markers_topic: "perception/markers".into(),
        comm_range_m: 50.0,
        max_delay_secs: 0.5,
        communication: Communication::OneStep,
        step_budget_ms: 500.0,
        diagnostics_topic: "/diagnostics".into(),
        processing_time_topic: "~/debug/processing_time_ms".into(),
        model_config: lite_config(),
        weights: shipped_weights(),
        transport,
        device: "cpu".into(),
        track_gate_m: 2.5,
        track_max_missed: 2,
        min_score: 0.0,
        trusted_agents: Vec::new(),
        max_peers: 32,
        peer_features_per_step: 4,
        trust_store: String::new(),
        require_signatures: false,
    };
    assert_eq!(params.node, want);
    assert_eq!(
        cfg.resolve_topic(&params.node.objects_topic)?,
        format!("/{ego}/perception/objects")
    );
    assert_eq!(
        cfg.resolve_topic(&params.node.markers_topic)?,
        format!("/{ego}/perception/markers")
    );
    assert_eq!(cfg.resolve_topic(&params.node.map_topic)?, "/map/vector");
    assert_eq!(
        cfg.resolve_topic(&params.node.processing_time_topic)?,
        format!("/{ego}/fusion_node/debug/processing_time_ms")
    );
    Ok(())
}

fn check_mode(mode: &str, args: &[(&str, &str)], transport: Transport) -> TestResult {
    let desc = load(&format!("{mode}.launch.yaml"), args)?;
    let (agents, ego) = mode_agents(mode);
    let mut want: Vec<String> = agents
        .iter()
        .map(|(a, _, _)| format!("{a}/agent_node"))
        .collect();
    want.push(format!("{}/fusion_node", ego.0));
    want.push("play".into());
    assert_eq!(labels(&desc), want, "{mode}");
    for (agent, ty, index) in &agents {
        check_agent(&desc, agent, *ty, *index, transport)?;
    }
    let cmode = match mode {
        "vc" => CollaborationMode::Vc,
        "ic" => CollaborationMode::Ic,
        "v2v" => CollaborationMode::V2v,
        _ => CollaborationMode::I2i,
    };
    check_fusion(&desc, ego, cmode, transport)?;
    for (_, ty, _) in &agents {
        assert!(
            cmode.accepts(*ty),
            "{mode} runs an agent its fusion node ignores"
        );
    }
    let play = process(&desc, "play");
    assert!(play.program.ends_with("v2xpnp"));
    let bag = repo().join("bags/sample_vc.mcap");
    let t = if transport == Transport::Dds {
        "dds"
    } else {
        "iceoryx2"
    };
    assert_eq!(
        play.args,
        [
            "play",
            &bag.to_string_lossy(),
            "--rate",
            "1.0",
            "--transport",
            t,
            "--reliable"
        ]
    );
    assert!(bag.is_file(), "the default bag exists");
    assert!(play.required, "the end of the bag ends the launch");
    assert_eq!(play.start_delay_secs, 2.0);
    let names: Vec<&str> = desc.args.iter().map(|a| a.name.as_str()).collect();
    for a in [
        "bag",
        "transport",
        "model_config",
        "weights",
        "use_sim_time",
    ] {
        assert!(names.contains(&a), "{mode} declares {a}: {names:?}");
    }
    Ok(())
}

/// `map.launch.yaml` with its default arguments: `map_node` serving the sample bag's
/// map; `map_file:=` and `map_id:=` reach it.
fn check_map(desc: &LaunchDescription) -> TestResult {
    assert_eq!(labels(desc), ["map_node"]);
    let p = process(desc, "map_node");
    assert!(p.program.ends_with("map_node"), "{}", p.program.display());
    let cfg = node_config(p)?;
    assert_eq!(cfg.fqn(), "/map_node");
    let params = cfg.typed::<MapNodeParams>()?;
    params.node.validate(&cfg.fqn())?;
    let sample = repo().join("bags/sample_vc.mcap");
    assert_eq!(
        params.node,
        MapNodeParams {
            map_file: sample.to_string_lossy().into_owned(),
            ..MapNodeParams::default()
        }
    );
    assert!(!params.node.load_map(&cfg.fqn())?.polylines.is_empty());
    let desc = load(
        "map.launch.yaml",
        &[
            ("map_file", "/maps/site.osm"),
            ("map_id", "site"),
            ("transport", "dds"),
        ],
    )?;
    let cfg = node_config(process(&desc, "map_node"))?;
    let node = cfg.typed::<MapNodeParams>()?.node;
    assert_eq!(
        node,
        MapNodeParams {
            map_file: "/maps/site.osm".into(),
            map_topic: "/map/vector".into(),
            map_id: "site".into(),
            transport: Transport::Dds,
        }
    );
    Ok(())
}

#[test]
fn every_launch_file_resolves_with_default_arguments() -> TestResult {
    let mut seen = Vec::new();
    for entry in std::fs::read_dir(launch_dir())? {
        let path = entry?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if !(name.ends_with(".yaml") || name.ends_with(".yml")) {
            continue;
        }
        let desc = load(&name, &[])?;
        let got = labels(&desc);
        match name.as_str() {
            "vc.launch.yaml" | "ic.launch.yaml" | "v2v.launch.yaml" | "i2i.launch.yaml" => {
                let mode = name.trim_end_matches(".launch.yaml");
                check_mode(mode, &[], Transport::Iceoryx2)?;
            }
            "agent.launch.yaml" => {
                assert_eq!(got, ["cav1/agent_node"]);
                check_agent(&desc, "cav1", AgentType::Cav, 1, Transport::Iceoryx2)?;
            }
            "fusion.launch.yaml" => {
                assert_eq!(got, ["cav1/fusion_node"]);
                check_fusion(
                    &desc,
                    ("cav1", AgentType::Cav, 1),
                    CollaborationMode::Vc,
                    Transport::Iceoryx2,
                )?;
            }
            "vehicle.launch.yaml" => check_vehicle(&desc, vehicle_agent("cav1", 1))?,
            "rsu.launch.yaml" => {
                assert_eq!(got, ["rsu1/agent_node"]);
                check_deployed_agent(&desc, "rsu1", &rsu_agent("rsu1", -1, StaticPose::default()))?;
            }
            "map.launch.yaml" => check_map(&desc)?,
            other => panic!("launch_yaml/{other} has no expectations in this test: add them"),
        }
        seen.push(name);
    }
    seen.sort();
    assert_eq!(
        seen,
        [
            "agent.launch.yaml",
            "fusion.launch.yaml",
            "i2i.launch.yaml",
            "ic.launch.yaml",
            "map.launch.yaml",
            "rsu.launch.yaml",
            "v2v.launch.yaml",
            "vc.launch.yaml",
            "vehicle.launch.yaml"
        ]
    );
    Ok(())
}

/// The agent node of `vehicle.launch.yaml` with its default arguments: Autoware's
/// conventions (concatenated cloud, best effort, 8-bit intensity, tf pose, base_link).
fn vehicle_agent(agent: &str, index: i64) -> AgentNodeParams {
    AgentNodeParams {
        agent_id: agent.into(),
        agent_type: AgentType::Cav,
        agent_index: index,
        points_topic: "/sensing/lidar/concatenated/pointcloud".into(),
        points_qos: CloudQos::SensorData,
        intensity_max: 255.0,
        pose_source: PoseSource::Tf,
        odometry_topic: "/localization/kinematic_state".into(),
        map_frame: "map".into(),
        base_frame: "base_link".into(),
        transport: Transport::Dds,
        model_config: lite_config(),
        weights: shipped_weights(),
        ..AgentNodeParams::default()
    }
}

/// The agent node of `rsu.launch.yaml`: a surveyed pose, the driver in its namespace.
fn rsu_agent(agent: &str, index: i64, pose: StaticPose) -> AgentNodeParams {
    AgentNodeParams {
        agent_id: agent.into(),
        agent_type: AgentType::Rsu,
        agent_index: index,
        points_topic: "lidar/points".into(),
        points_qos: CloudQos::SensorData,
        intensity_max: 255.0,
        pose_source: PoseSource::Static,
        static_pose: pose,
        base_frame: format!("{agent}/base_link"),
        transport: Transport::Dds,
        model_config: lite_config(),
        weights: shipped_weights(),
        ..AgentNodeParams::default()
    }
}

/// A deployed agent node: live data (no sim time), respawning, parameters `want`.
fn check_deployed_agent(
    desc: &LaunchDescription,
    agent: &str,
    want: &AgentNodeParams,
) -> TestResult {
    let p = process(desc, &format!("{agent}/agent_node"));
    assert!(p.program.ends_with("agent_node"));
    assert!(p.respawn && !p.required);
    let cfg = node_config(p)?;
    assert_eq!(cfg.fqn(), format!("/{agent}/agent_node"));
    let params = cfg.typed::<AgentNodeParams>()?;
    params.node.validate(&cfg.fqn())?;
    assert!(!params.use_sim_time, "{agent}: live data, no sim time");
    assert_eq!(&params.node, want);
    Ok(())
}

fn check_vehicle(desc: &LaunchDescription, want: AgentNodeParams) -> TestResult {
    let agent = want.agent_id.clone();
    assert_eq!(
        labels(desc),
        [
            format!("{agent}/agent_node"),
            format!("{agent}/fusion_node")
        ]
    );
    check_deployed_agent(desc, &agent, &want)?;
    let cfg = node_config(process(desc, &format!("{agent}/fusion_node")))?;
    let fusion = cfg.typed::<FusionNodeParams>()?;
    fusion.node.validate(&cfg.fqn())?;
    assert!(!fusion.use_sim_time);
    assert_eq!(fusion.node.agent_id, agent);
    assert_eq!(fusion.node.agent_index, want.agent_index);
    assert_eq!(fusion.node.transport, Transport::Dds);
    assert_eq!(
        cfg.resolve_topic(&fusion.node.objects_topic)?,
        format!("/{agent}/perception/objects")
    );
    Ok(())
}

#[test]
fn deployment_files_take_driver_topics_frames_and_poses_as_arguments() -> TestResult {
    let desc = load(
        "vehicle.launch.yaml",
        &[
            ("agent", "cav2"),
            ("agent_index", "2"),
            ("mode", "v2v"),
            ("points_topic", "/ouster/points"),
            ("intensity_max", "65535"),
            ("pose_source", "odometry"),
            ("odometry_topic", "/cav2/odom"),
            ("base_frame", "cav2/base_link"),
            ("map_frame", "world"),
            ("tf_timeout_secs", "0.5"),
            ("points_qos", "best_effort"),
        ],
    )?;
    check_vehicle(
        &desc,
        AgentNodeParams {
            points_topic: "/ouster/points".into(),
            intensity_max: 65535.0,
            pose_source: PoseSource::Odometry,
            odometry_topic: "/cav2/odom".into(),
            base_frame: "cav2/base_link".into(),
            map_frame: "world".into(),
            tf_timeout_secs: 0.5,
            ..vehicle_agent("cav2", 2)
        },
    )?;
    let fusion = node_config(process(&desc, "cav2/fusion_node"))?.typed::<FusionNodeParams>()?;
    assert_eq!(fusion.node.collaboration_mode, CollaborationMode::V2v);

    let desc = load(
        "rsu.launch.yaml",
        &[
            ("agent", "rsu2"),
            ("agent_index", "-2"),
            ("x", "412.25"),
            ("y", "-87"),
            ("z", "2.5"),
            ("yaw", "1.5"),
            ("pitch", "0.01"),
            ("points_topic", "/ouster/points"),
            ("points_qos", "reliable"),
        ],
    )?;
    let pose = StaticPose {
        x: 412.25,
        y: -87.0,
        z: 2.5,
        yaw: 1.5,
        pitch: 0.01,
        roll: 0.0,
    };
    check_deployed_agent(
        &desc,
        "rsu2",
        &AgentNodeParams {
            points_topic: "/ouster/points".into(),
            points_qos: CloudQos::Reliable,
            ..rsu_agent("rsu2", -2, pose)
        },
    )?;
    // The replay files keep what makes them deterministic: reliable clouds from the
    // bag, odometry, the simulator's intensity range.
    let desc = load("vc.launch.yaml", &[])?;
    let cav2 = node_config(process(&desc, "cav2/agent_node"))?.typed::<AgentNodeParams>()?;
    assert_eq!(cav2.node.points_qos, CloudQos::Reliable);
    assert_eq!(cav2.node.pose_source, PoseSource::Odometry);
    assert_eq!(cav2.node.intensity_max, 1.0);
    assert_eq!(cav2.node.base_frame(), "cav2/base_link");

    // A vehicle is a CAV: no static pose, no RSU index.
    for (file, args, want) in [
        (
            "vehicle.launch.yaml",
            &[("pose_source", "static")][..],
            "not one of",
        ),
        (
            "rsu.launch.yaml",
            &[("points_qos", "fast")][..],
            "not one of",
        ),
    ] {
        let msg = load(file, args)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(msg.contains(want), "{file} {args:?}: {msg}");
    }
    let desc = load("vehicle.launch.yaml", &[("agent_index", "-3")])?;
    let cfg = node_config(process(&desc, "cav1/agent_node"))?;
    assert!(cfg
        .typed::<AgentNodeParams>()?
        .node
        .validate(&cfg.fqn())
        .is_err());
    Ok(())
}

#[test]
fn arguments_change_every_node() -> TestResult {
    for mode in ["vc", "ic", "v2v", "i2i"] {
        check_mode(mode, &[("transport", "dds")], Transport::Dds)?;
    }
    let desc = load(
        "vc.launch.yaml",
        &[
            ("play", "false"),
            ("record", "/tmp/out.mcap"),
            ("max_delay_secs", "0.2"),
        ],
    )?;
    assert_eq!(
        labels(&desc),
        [
            "cav1/agent_node",
            "cav2/agent_node",
            "rsu1/agent_node",
            "rsu2/agent_node",
            "cav1/fusion_node",
            "record"
        ]
    );
    let record = process(&desc, "record");
    assert_eq!(
        record.args,
        [
            "record",
            "--out",
            "/tmp/out.mcap",
            "--transport",
            "iceoryx2"
        ]
    );
    let fusion = node_config(process(&desc, "cav1/fusion_node"))?.typed::<FusionNodeParams>()?;
    assert_eq!(fusion.node.max_delay_secs, 0.2);

    let desc = load(
        "agent.launch.yaml",
        &[
            ("agent", "rsu2"),
            ("agent_type", "rsu"),
            ("agent_index", "-2"),
            ("weights", "/w/agent.safetensors"),
        ],
    )?;
    let cfg = node_config(process(&desc, "rsu2/agent_node"))?;
    let agent = cfg.typed::<AgentNodeParams>()?;
    agent.node.validate(&cfg.fqn())?;
    assert_eq!(agent.node.weights, "/w/agent.safetensors");
    Ok(())
}

#[test]
fn bad_arguments_are_rejected_with_the_reason() {
    type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], &'a str);
    let cases: [Case<'_>; 4] = [
        (
            "vc.launch.yaml",
            &[("transport", "tcp")],
            "not one of: iceoryx2, dds",
        ),
        ("vc.launch.yaml", &[("bagg", "x.mcap")], "not declared"),
        ("fusion.launch.yaml", &[("mode", "v2x")], "not one of"),
        (
            "agent.launch.yaml",
            &[("agent_type", "truck")],
            "not one of: cav, rsu",
        ),
    ];
    for (file, args, want) in cases {
        let msg = load(file, args)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(msg.contains(want), "{file} {args:?}: {msg}");
    }
    // A mismatched index is caught when the node reads its parameters.
    let desc =
        load("agent.launch.yaml", &[("agent_type", "rsu")]).unwrap_or_else(|e| panic!("{e}"));
    let cfg = node_config(process(&desc, "cav1/agent_node")).unwrap_or_else(|e| panic!("{e}"));
    let p = cfg
        .typed::<AgentNodeParams>()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(p.node.validate(&cfg.fqn()).is_err());
}

#[test]
fn the_shared_parameter_file_holds_contract_parameters_and_defaults() -> TestResult {
    let path = launch_dir().join("params/nodes.yaml");
    let file = ParamFile::load(&path)?;
    // Every key applies to some node and is declared by it (no unknown parameters).
    let mut agent = NodeConfig::from_args("agent_node", "/cav1", std::iter::empty::<String>())?;
    agent.apply_file(&file);
    let agent_params = agent.typed::<AgentNodeParams>()?.node;
    let mut fusion = NodeConfig::from_args("fusion_node", "/rsu1", std::iter::empty::<String>())?;
    fusion.apply_file(&file);
    let fusion_params = fusion.typed::<FusionNodeParams>()?.node;
    let used: usize = [&agent, &fusion].iter().map(|c| c.params().len()).sum();
    let shared = file.entries.iter().filter(|e| e.node == "/**").count();
    assert_eq!(
        used,
        file.entries.len() + shared,
        "every entry reaches a node"
    );
    // The file states the nodes' own defaults (it documents them).
    assert_eq!(agent_params, AgentNodeParams::default());
    assert_eq!(fusion_params, FusionNodeParams::default());
    let by_node: BTreeMap<&str, usize> = file.entries.iter().fold(BTreeMap::new(), |mut m, e| {
        *m.entry(e.node.as_str()).or_default() += 1;
        m
    });
    assert_eq!(
        by_node.keys().copied().collect::<Vec<_>>(),
        ["/**", "/**/agent_node", "/**/fusion_node"]
    );
    Ok(())
}

#[test]
fn dry_run_listing_shows_every_process() -> TestResult {
    let desc = load("vc.launch.yaml", &[])?;
    let text = desc.to_string();
    for want in [
        "[cav1/agent_node]",
        "[rsu2/agent_node]",
        "[cav1/fusion_node]",
        "[play]",
        "-r __ns:=/cav1",
        "required (on_exit: shutdown)",
        "respawn after 1 s",
        "starts after 2 s",
        "not found (not built yet?)",
        "transport:=iceoryx2",
    ] {
        assert!(text.contains(want), "missing {want:?} in\n{text}");
    }
    Ok(())
}
