<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agv_ros2cli</name>
  <version>0.1.0</version>
  <description>A ros2 command for environments without ros2cli: run, pkg, node, topic, service, param, interface and bag sub-commands with ros2cli's output, on rclpy, ament_index and rosbags. A real ros2cli on PATH wins.</description>
  <maintainer email="agv-dev@example.org">ATS/AGV motion-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>agv_bringup</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
