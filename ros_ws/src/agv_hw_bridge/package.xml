<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agv_hw_bridge</name>
  <version>0.1.0</version>
  <description>The ATS/AGV's hardware bridge: the vehicle's eight CiA 402 drives (cyclic synchronous torque) over CANopen and its sensors (DBC frames) behind the same topics as the simulator; and a vehicle emulator that is the vehicle on the bus for tests and for users without one.</description>
  <maintainer email="agv-dev@example.org">ATS/AGV motion-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>agv_msgs</exec_depend>
  <exec_depend>agv_common</exec_depend>
  <exec_depend>agv_vehicle</exec_depend>
  <exec_depend>agv_plant_sim</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-canopen</exec_depend>
  <exec_depend>python3-cantools</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
