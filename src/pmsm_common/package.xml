<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pmsm_common</name>
  <version>0.1.0</version>
  <description>The bottom package of the pmsm workspace: the drive profile (loop rate, speed per volt, converters, nominal model), QoS profiles, executor/spin/shutdown and parameter-declaration helpers, each defined once.</description>
  <maintainer email="pmsm-drive@example.org">pmsm servo-drive maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
