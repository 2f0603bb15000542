# Deployment on one RSU: its agent node on the real LiDAR driver, the pose a surveyed
# one (pose_source static: base_frame, the ground under the pole, in map). Live data,
# DDS to the vehicles. The driver's frame must be connected to base_frame by /tf_static,
# e.g. for a sensor 5 m up the pole:
#   ros2 run tf2_ros static_transform_publisher --frame-id rsu1/base_link --child-frame-id os_sensor --z 5.0
#   v2xpnp launch launch_yaml/rsu.launch.yaml agent:=rsu1 agent_index:=-1 x:=412.3 y:=-87.1 z:=2.0 yaw:=1.571 \
#       points_topic:=/ouster/points
launch:
- arg: {name: agent, default: rsu1, description: "this RSU's agent id, also its namespace"}
- arg: {name: agent_index, default: "-1", description: "V2X-Real index (< 0 for an RSU)"}
- arg: {name: x, default: "0.0", description: "surveyed x of base_frame in map_frame (m)"}
- arg: {name: y, default: "0.0", description: "surveyed y (m)"}
- arg: {name: z, default: "0.0", description: "surveyed z (m): the ground under the sensor"}
- arg: {name: yaw, default: "0.0", description: "surveyed yaw (rad, counter-clockwise from map x)"}
- arg: {name: roll, default: "0.0", description: "surveyed roll (rad)"}
- arg: {name: pitch, default: "0.0", description: "surveyed pitch (rad)"}
- arg: {name: points_topic, default: lidar/points, description: "the driver's PointCloud2 topic (relative: in the RSU's namespace)"}
- arg:
    name: points_qos
    default: sensor_data
    description: "sensor_data (best effort: matches reliable and best-effort drivers) or reliable"
    choice: [{value: sensor_data}, {value: best_effort}, {value: reliable}]
- arg: {name: intensity_max, default: "255.0", description: "full scale of the driver's intensity: 255.0 (8-bit), 65535.0 (16-bit), 1.0"}
- arg: {name: map_frame, default: map, description: "world frame of the surveyed pose"}
- arg: {name: base_frame, default: "$(var agent)/base_link", description: "the RSU's body frame (the ground under the pole)"}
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
    - {name: agent_type, value: rsu}
    - {name: agent_index, value: $(var agent_index)}
    - {name: pose_source, value: static}
    - {name: static_x, value: $(var x)}
    - {name: static_y, value: $(var y)}
    - {name: static_z, value: $(var z)}
    - {name: static_roll, value: $(var roll)}
    - {name: static_pitch, value: $(var pitch)}
    - {name: static_yaw, value: $(var yaw)}
