# Deployment on one vehicle (a CAV): its agent node on the real LiDAR driver and
# localization, and its fusion node (the ego's perception). Live data: no player, no
# sim time, DDS between hosts (the other vehicles and RSUs). Defaults follow Autoware:
# the concatenated cloud in base_link, best-effort (SensorDataQoS) cloud input, the
# ego pose from tf (map -> base_link, as Autoware's localization publishes it).
#   v2xpnp launch launch_yaml/vehicle.launch.yaml agent:=cav2 agent_index:=2 \
#       points_topic:=/ouster/points intensity_max:=255.0
#   v2xpnp launch launch_yaml/vehicle.launch.yaml pose_source:=odometry odometry_topic:=/localization/kinematic_state
# Every frame a cloud arrives in must be connected to base_frame by /tf_static (or /tf).
# Vehicles sharing one DDS domain share /tf too: give each its own frame names
# (base_frame:=cav2/base_link) or keep /tf off the shared domain.
launch:
- arg: {name: agent, default: cav1, description: "this vehicle's agent id, also its namespace"}
- arg: {name: agent_index, default: "1", description: "V2X-Real index (>= 0 for a CAV)"}
- arg:
    name: mode
    default: vc
    description: "collaboration mode of the fusion: vc (every peer) or v2v (CAVs only)"
    choice: [{value: vc}, {value: v2v}]
- arg: {name: points_topic, default: /sensing/lidar/concatenated/pointcloud, description: "the driver's PointCloud2 topic"}
- arg:
    name: points_qos
    default: sensor_data
    description: "sensor_data (best effort: matches reliable and best-effort drivers) or reliable"
    choice: [{value: sensor_data}, {value: best_effort}, {value: reliable}]
- arg: {name: intensity_max, default: "255.0", description: "full scale of the driver's intensity: 255.0 (8-bit: Autoware, Ouster, Velodyne), 65535.0 (16-bit), 1.0 (already in [0, 1])"}
- arg:
    name: pose_source
    default: tf
    description: "tf (map_frame -> base_frame from /tf) or odometry (odometry_topic)"
    choice: [{value: tf}, {value: odometry}]
- arg: {name: odometry_topic, default: /localization/kinematic_state, description: "nav_msgs/Odometry of base_frame in map (pose_source odometry)"}
- arg: {name: map_frame, default: map, description: "world frame of the poses"}
- arg: {name: base_frame, default: base_link, description: "the vehicle's body frame"}
- arg: {name: tf_timeout_secs, default: "0.2", description: "wall-time wait for a transform at or after a cloud's stamp"}
- arg:
    name: transport
    default: dds
    description: "dds (ROS 2, between hosts) or iceoryx2 (one host only)"
    choice: [{value: dds}, {value: iceoryx2}]
- arg: {name: model_config, default: "$(find-pkg-share v2xpnp)/models/configs/lite.yaml", description: "model configuration YAML"}
- arg: {name: weights, default: "$(find-pkg-share v2xpnp)/models/weights/lite.safetensors", description: "safetensors weights"}
- arg: {name: device, default: cpu, description: "cpu, cuda or cuda:N"}
- arg: {name: use_sim_time, default: "false", description: "take time from /clock (false: live data)"}

- include:
    file: $(dirname)/agent.launch.yaml
    arg:
    - {name: agent, value: $(var agent)}
    - {name: agent_type, value: cav}
    - {name: agent_index, value: $(var agent_index)}
- include:
    file: $(dirname)/fusion.launch.yaml
    arg:
    - {name: ego, value: $(var agent)}
    - {name: ego_type, value: cav}
    - {name: ego_index, value: $(var agent_index)}
    - {name: mode, value: $(var mode)}
