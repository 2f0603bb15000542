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
# Inputs: the defaults are what the replays (the mode files) need; vehicle.launch.yaml
# and rsu.launch.yaml set them for real drivers.
- arg: {name: points_topic, default: lidar/points, description: "PointCloud2 input (relative: in the agent's namespace)"}
- arg:
    name: points_qos
    default: reliable
    description: "cloud subscription QoS: reliable (replays with v2xpnp play --reliable: deterministic) or sensor_data (best effort: matches any driver)"
    choice: [{value: reliable}, {value: sensor_data}, {value: best_effort}]
- arg: {name: intensity_max, default: "1.0", description: "full scale of the cloud's intensity: 1.0 (simulator, bags), 255.0 (8-bit drivers), 65535.0 (16-bit)"}
- arg:
    name: pose_source
    default: odometry
    description: "odometry (odometry_topic), tf (map_frame -> base_frame from /tf) or static (static_x .. static_yaw)"
    choice: [{value: odometry}, {value: tf}, {value: static}]
- arg: {name: odometry_topic, default: localization/odometry, description: "nav_msgs/Odometry input (pose_source odometry)"}
- arg: {name: map_frame, default: map, description: "world frame of the poses"}
# Empty: <agent>/base_link (a default of $(var agent)/base_link would be fixed by the
# first include of a mode file: an include shares its scope, as in ROS 2).
- arg: {name: base_frame, default: "", description: "the agent's body frame (empty: <agent>/base_link); clouds are moved into it by /tf_static"}
- arg: {name: tf_timeout_secs, default: "0.2", description: "pose_source tf: wall-time wait for a transform at or after a cloud's stamp"}
- arg: {name: static_x, default: "0.0", description: "pose_source static: base_frame's x in map_frame (m)"}
- arg: {name: static_y, default: "0.0", description: "pose_source static: y (m)"}
- arg: {name: static_z, default: "0.0", description: "pose_source static: z (m), the ground under the sensor"}
- arg: {name: static_roll, default: "0.0", description: "pose_source static: roll (rad)"}
- arg: {name: static_pitch, default: "0.0", description: "pose_source static: pitch (rad)"}
- arg: {name: static_yaw, default: "0.0", description: "pose_source static: yaw (rad)"}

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
    - {name: points_topic, value: $(var points_topic)}
    - {name: points_qos, value: $(var points_qos)}
    - {name: intensity_max, value: $(var intensity_max)}
    - {name: pose_source, value: $(var pose_source)}
    - {name: odometry_topic, value: $(var odometry_topic)}
    - {name: map_frame, value: $(var map_frame)}
    - {name: base_frame, value: $(var base_frame)}
    - {name: tf_timeout_secs, value: $(var tf_timeout_secs)}
    - {name: static_pose.x, value: $(var static_x)}
    - {name: static_pose.y, value: $(var static_y)}
    - {name: static_pose.z, value: $(var static_z)}
    - {name: static_pose.roll, value: $(var static_roll)}
    - {name: static_pose.pitch, value: $(var static_pitch)}
    - {name: static_pose.yaw, value: $(var static_yaw)}
    - {name: step_hz, value: $(var step_hz)}
    - {name: history_frames, value: $(var history_frames)}
    - {name: transport, value: $(var transport)}
    - {name: model_config, value: $(var model_config)}
    - {name: weights, value: $(var weights)}
    - {name: device, value: $(var device)}
