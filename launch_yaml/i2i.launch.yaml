# I2I (infrastructure-to-infrastructure): the two RSUs run agent nodes; the fusion node
# on the ego RSU rsu1 fuses RSU features only.
# Plays the bag (with /clock; the nodes use sim time) and stops when it ends.
#   v2xpnp launch launch_yaml/i2i.launch.yaml [bag:=BAG] [transport:=dds] [weights:=W] [--dry-run]
launch:
- arg: {name: bag, default: "$(find-pkg-share v2xpnp)/bags/sample_vc.mcap", description: "MCAP bag to play"}
- arg: {name: play, default: "true", description: "play the bag (false: the nodes only, for live data or another player)"}
- arg: {name: rate, default: "1.0", description: "playback rate"}
- arg: {name: play_delay, default: "2.0", description: "seconds to let the nodes start before the bag plays"}
- arg: {name: record, default: "", description: "MCAP file to record the outputs into (empty: no recording)"}
- arg:
    name: transport
    default: iceoryx2
    description: "iceoryx2 (zero-copy, one host) or dds (ROS 2, between hosts)"
    choice: [{value: iceoryx2}, {value: dds}]
- arg: {name: model_config, default: "$(find-pkg-share v2xpnp)/models/configs/lite.yaml", description: "model configuration YAML"}
- arg: {name: weights, default: "$(find-pkg-share v2xpnp)/models/weights/lite.safetensors", description: "safetensors weights (the shipped lite weights; empty: untrained weights, with a warning)"}
- arg: {name: use_sim_time, default: "true", description: "take time from /clock (bag replay)"}

# The included files see the arguments above (a ROS 2 include shares its scope).
- include:
    file: $(dirname)/agent.launch.yaml
    arg:
    - {name: agent, value: rsu1}
    - {name: agent_type, value: rsu}
    - {name: agent_index, value: "-1"}
- include:
    file: $(dirname)/agent.launch.yaml
    arg:
    - {name: agent, value: rsu2}
    - {name: agent_type, value: rsu}
    - {name: agent_index, value: "-2"}
- include:
    file: $(dirname)/fusion.launch.yaml
    arg:
    - {name: ego, value: rsu1}
    - {name: ego_type, value: rsu}
    - {name: ego_index, value: "-1"}
    - {name: mode, value: i2i}

- executable:
    unless: $(equals $(var record) '')
    name: record
    cmd: v2xpnp record --out $(var record) --transport $(var transport)
    output: screen
    sigterm_timeout: "10.0"
- timer:
    period: $(var play_delay)
    children:
    - executable:
        if: $(var play)
        name: play
        # --reliable: the agents subscribe reliably (points_qos: reliable), and over DDS
        # a reliable reader does not match the best-effort sensor QoS the bag recorded.
        cmd: v2xpnp play $(var bag) --rate $(var rate) --transport $(var transport) --reliable
        output: screen
        # The end of the bag ends the launch.
        on_exit: shutdown
