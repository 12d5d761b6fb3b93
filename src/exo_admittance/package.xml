<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>exo_admittance</name>
  <version>0.1.0</version>
  <description>Joint-space first-order admittance model and low-level PD law for an EXO-UL8-class exoskeleton.</description>
  <maintainer email="exo-ul8-stack@users.noreply.github.com">EXO-UL8 stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>exo_core</exec_depend>
  <exec_depend>exo_fusion</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
