<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pmsm_bags</name>
  <version>0.1.0</version>
  <description>Recorded runs: rosbag2 bags with MCAP storage (write, read, recover), the recorder, replay and live view (Foxglove) nodes, the loop signals of a bag, replay-check and step metrics.</description>
  <maintainer email="pmsm-drive@example.org">pmsm servo-drive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pmsm_common</exec_depend>
  <exec_depend>pmsm_controller</exec_depend>
  <exec_depend>pmsm_acs_tuner</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- foxglove-sdk (PyPI, pinned in requirements.txt): the view node's WebSocket server -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
