# Defaults for every v2xpnp node, in the ROS 2 parameter-file format. Each launch file
# passes this file first (`param: - from:`), then the per-node values, which win.
# `agent_node --ros-args --params-file launch_yaml/params/nodes.yaml` reads it too.
# Every key here must be a parameter the node declares (see launch_yaml/README.md):
# an unknown one is an error at start-up, naming this file.

# Every node (agent and fusion).
/**:
  ros__parameters:
    transport: iceoryx2          # iceoryx2 (shared memory, one host) or dds
    device: cpu                  # cpu, cuda or cuda:N
    features_topic: /v2x/bev_features
    states_topic: /v2x/agent_states
    communication: one_step      # or multi_step (every frame's map sent, time fused by the ego); agents and fusion nodes must agree

# Every agent node, in any namespace (/cav1/agent_node, /rsu2/agent_node, ...).
/**/agent_node:
  ros__parameters:
    points_topic: lidar/points            # relative: /<agent>/lidar/points
    points_qos: reliable                  # or sensor_data (best effort, for drivers)
    intensity_max: 1.0                    # the cloud's full-scale intensity (255.0: 8-bit drivers)
    pose_source: odometry                 # or tf (map_frame -> base_frame) or static (static_pose)
    odometry_topic: localization/odometry # /<agent>/localization/odometry
    map_frame: map
    tf_timeout_secs: 0.2                  # pose_source tf: wait for a transform after the stamp
    step_hz: 2.0                          # one BevFeature per step (paper: 2 Hz)
    history_frames: 5                     # T: 2 s of history at 2 Hz, current included

# Every fusion node (one per ego).
/**/fusion_node:
  ros__parameters:
    map_topic: /map/vector
    objects_topic: perception/objects     # /<ego>/perception/objects
    markers_topic: perception/markers     # /<ego>/perception/markers
    comm_range_m: 50.0                    # peers farther than this are dropped
    max_delay_secs: 0.5                   # peer features older than this are dropped
    track_gate_m: 2.5                     # a detection this close to an object's prediction keeps its id
    track_max_missed: 2                   # steps an undetected object keeps its id (coasting)
