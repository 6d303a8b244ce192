<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agv_common</name>
  <version>0.1.0</version>
  <description>What every ATS/AGV node needs: topic names, QoS, wheel order and joint names, message/numpy conversion, stamp synchroniser, parameter specs, diagnostics and the node main loop.</description>
  <maintainer email="agv-dev@example.org">ATS/AGV motion-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>agv_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- pip: rosbags (CDR codec of agv_common.wire), pinned in requirements.lock -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
