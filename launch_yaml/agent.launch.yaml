# One agent node (a CAV or an RSU): LiDAR history -> one compressed BEV feature map per
# step on /v2x/bev_features. The mode files include it once per agent; on a vehicle it
# runs alone:
#   v2xpnp launch launch_yaml/agent.launch.yaml agent:=cav2 agent_type:=cav agent_index:=2 transport:=dds
launch:
- arg: {name: agent, default: cav1, description: "agent id, also its namespace (cav1, cav2, rsu1, rsu2)"}
- arg:
    name: agent_type
    default: cav
    description: "cav or rsu"
    choice: [{value: cav}, {value: rsu}]
- arg: {name: agent_index, default: "1", description: "V2X-Real index: >= 0 CAV (cav1 = 1), < 0 RSU (rsu1 = -1)"}
- arg:
    name: transport
    default: iceoryx2
    description: "iceoryx2 (zero-copy, one host) or dds (ROS 2, between hosts)"
    choice: [{value: iceoryx2}, {value: dds}]
- arg: {name: model_config, default: "$(find-pkg-share v2xpnp)/models/configs/lite.yaml", description: "model configuration YAML"}
- arg: {name: weights, default: "$(find-pkg-share v2xpnp)/models/weights/lite.safetensors", description: "safetensors weights (the shipped lite weights; empty: untrained weights, with a warning)"}
- arg: {name: device, default: cpu, description: "cpu, cuda or cuda:N"}
- arg: {name: use_sim_time, default: "true", description: "take time from /clock (bag replay)"}
- arg: {name: step_hz, default: "2.0", description: "agent steps per second"}
- arg: {name: history_frames, default: "5", description: "frames fused per step (T)"}
- arg: {name: params_file, default: "$(dirname)/params/nodes.yaml", description: "shared node defaults"}

- node:
    pkg: v2xpnp
    exec: agent_node
    name: agent_node
    namespace: $(var agent)
    output: screen
    # A crashed agent comes back; the fusion node keeps running meanwhile.
    respawn: "true"
    respawn_delay: "1.0"
    param:
    - from: $(var params_file)
    - {name: use_sim_time, value: $(var use_sim_time)}
    - {name: agent_id, value: $(var agent)}
    - {name: agent_type, value: $(var agent_type)}
    - {name: agent_index, value: $(var agent_index)}
    - {name: points_topic, value: lidar/points}
    - {name: odometry_topic, value: localization/odometry}
    - {name: step_hz, value: $(var step_hz)}
    - {name: history_frames, value: $(var history_frames)}
    - {name: transport, value: $(var transport)}
    - {name: model_config, value: $(var model_config)}
    - {name: weights, value: $(var weights)}
    - {name: device, value: $(var device)}
