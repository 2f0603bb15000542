# One fusion node on an ego: the peers' BEV features + the vector map -> 3D boxes with
# predicted trajectories on /<ego>/perception/objects and markers. Required: when it
# exits, the launch stops (and fails if it failed). The mode files include it; alone:
#   v2xpnp launch launch_yaml/fusion.launch.yaml ego:=rsu1 ego_type:=rsu ego_index:=-1 mode:=ic
launch:
- arg: {name: ego, default: cav1, description: "ego agent id, also its namespace"}
- arg:
    name: ego_type
    default: cav
    description: "cav or rsu"
    choice: [{value: cav}, {value: rsu}]
- arg: {name: ego_index, default: "1", description: "the ego's V2X-Real index"}
- arg:
    name: mode
    default: vc
    description: "collaboration mode: vc, ic, v2v (CAV peers only), i2i (RSU peers only)"
    choice: [{value: vc}, {value: ic}, {value: v2v}, {value: i2i}]
- arg:
    name: transport
    default: iceoryx2
    description: "iceoryx2 (zero-copy, one host) or dds (ROS 2, between hosts)"
    choice: [{value: iceoryx2}, {value: dds}]
- arg: {name: model_config, default: "$(find-pkg-share v2xpnp)/models/configs/lite.yaml", description: "model configuration YAML"}
- arg: {name: weights, default: "$(find-pkg-share v2xpnp)/models/weights/lite.safetensors", description: "safetensors weights (the shipped lite weights; empty: untrained weights, with a warning)"}
- arg: {name: device, default: cpu, description: "cpu, cuda or cuda:N"}
- arg: {name: use_sim_time, default: "true", description: "take time from /clock (bag replay)"}
- arg: {name: comm_range_m, default: "50.0", description: "peers farther than this (m) are dropped"}
- arg: {name: max_delay_secs, default: "0.5", description: "peer features older than this (s) are dropped"}
- arg: {name: params_file, default: "$(dirname)/params/nodes.yaml", description: "shared node defaults"}

- node:
    pkg: v2xpnp
    exec: fusion_node
    name: fusion_node
    namespace: $(var ego)
    output: screen
    on_exit: shutdown
    param:
    - from: $(var params_file)
    - {name: use_sim_time, value: $(var use_sim_time)}
    - {name: agent_id, value: $(var ego)}
    - {name: agent_type, value: $(var ego_type)}
    - {name: agent_index, value: $(var ego_index)}
    - {name: collaboration_mode, value: $(var mode)}
    - {name: objects_topic, value: perception/objects}
    - {name: markers_topic, value: perception/markers}
    - {name: comm_range_m, value: $(var comm_range_m)}
    - {name: max_delay_secs, value: $(var max_delay_secs)}
    - {name: transport, value: $(var transport)}
    - {name: model_config, value: $(var model_config)}
    - {name: weights, value: $(var weights)}
    - {name: device, value: $(var device)}
