<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agv_bringup</name>
  <version>0.1.0</version>
  <description>Running the ATS/AGV stack: in-process closed loop of the cores, node-graph runner, MCAP recorder, bag inspection and evaluation against the report.</description>
  <maintainer email="agv-dev@example.org">ATS/AGV motion-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>agv_msgs</exec_depend>
  <exec_depend>agv_common</exec_depend>
  <exec_depend>agv_vehicle</exec_depend>
  <exec_depend>agv_estimation</exec_depend>
  <exec_depend>agv_plant_sim</exec_depend>
  <exec_depend>agv_servos</exec_depend>
  <exec_depend>agv_dia</exec_depend>
  <exec_depend>agv_trajectory</exec_depend>
  <exec_depend>agv_hw_bridge</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
