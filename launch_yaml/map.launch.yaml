# The vector map from a file, for fusion nodes that run without the simulator's bags: a
# Lanelet2 .osm map (Autoware's, nodes with local_x/local_y) or a map bag from
# `v2xpnp map import`, published once on /map/vector, transient-local (fusion nodes
# that start later still get it). Next to a deployment file (vehicle.launch.yaml):
#   v2xpnp launch launch_yaml/map.launch.yaml map_file:=/maps/site.osm transport:=dds
# The default serves the sample bag's map.
launch:
- arg: {name: map_file, default: "$(find-pkg-share v2xpnp)/bags/sample_vc.mcap", description: "Lanelet2 .osm file or a bag with /map/vector (v2xpnp map import)"}
- arg: {name: map_id, default: "", description: "replaces the map's id when not empty"}
- arg:
    name: transport
    default: iceoryx2
    description: "iceoryx2 (zero-copy, one host) or dds (ROS 2, between hosts)"
    choice: [{value: iceoryx2}, {value: dds}]

- node:
    pkg: v2xpnp
    exec: map_node
    name: map_node
    output: screen
    param:
    - {name: map_file, value: $(var map_file)}
    - {name: map_id, value: $(var map_id)}
    - {name: transport, value: $(var transport)}
