<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>exo_sim</name>
  <version>0.1.0</version>
  <description>Simulated EXO-UL8-class arm (pinocchio dynamics, non-backdrivable joints) and operator (de Leva arm, impedance motor control, soft-tissue cuffs), and the experiment of the paper's section IV.</description>
  <maintainer email="exo-ul8-stack@users.noreply.github.com">EXO-UL8 stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>exo_core</exec_depend>
  <exec_depend>exo_drivers</exec_depend>
  <exec_depend>exo_fusion</exec_depend>
  <exec_depend>exo_bringup</exec_depend>
  <exec_depend>exo_bag</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>pinocchio</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
