<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>v2xpnp_msgs</name>
  <version>0.1.0</version>
  <description>Messages of v2xpnp-ros: compressed BEV features, agent states, vector maps and ground truth for cooperative perception and prediction. BevFeature and AgentState carry an optional Ed25519 signature by their sender (the last field, `signature`: see BevFeature.msg; v2xpnp_msgs::auth in the Rust crate).</description>
  <maintainer email="maintainers@v2xpnp.dev">v2xpnp-ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
