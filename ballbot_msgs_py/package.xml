<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ballbot_msgs_py</name>
  <version>0.1.0</version>
  <description>The ballbot interface contract (topic names, QoS, message conversions, obstacle markers, validated configs, strict parameter files, the scenario schema), and the MCAP bag recorder/player/reader, the orchestrator (the ballbot command) and the bag analysis built on it</description>
  <maintainer email="ballbot@example.com">ballbot maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip dependencies (no rosdep key; requirements.txt pins them, README 'Dependencies'):
       casadi (codegen_cache), mcap and mcap-ros2-support (bag writing and reading; mcap pulls in
       lz4 and zstandard for compressed chunks); dask and distributed (optional, only for
       a Dask scheduler for ballbot campaign); foxglove-sdk (the Foxglove bridge of
       ballbot run) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
