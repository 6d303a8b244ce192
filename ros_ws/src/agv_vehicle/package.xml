<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agv_vehicle</name>
  <version>0.1.0</version>
  <description>Shared ATS/AGV physics (no ROS): vehicle and tyre parameters, Magic Formula combined-slip tyre, wheel kinematics, two-track body and load transfer.</description>
  <maintainer email="agv-dev@example.org">ATS/AGV motion-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
