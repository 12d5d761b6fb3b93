<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>exo_fusion</name>
  <version>0.1.0</version>
  <description>Kalman filter-based F/T sensor fusion with sensor-reduction compensation (Sun, Shen, Rosen, RA-L 2021).</description>
  <maintainer email="exo-ul8-stack@users.noreply.github.com">EXO-UL8 stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>exo_core</exec_depend>
  <exec_depend>exo_description</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
