<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>exo_core</name>
  <version>0.1.0</version>
  <description>The bottom of the EXO-UL8 stack, shared by every layer: joint and sensor names, topic names and their QoS, one declarative parameter table (declaration, validation, docs), the nodes' main loop and clean SIGINT/SIGTERM stops.</description>
  <maintainer email="exo-ul8-stack@users.noreply.github.com">EXO-UL8 stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- numpy: joint_vector; rclpy and rcl_interfaces: only the ROS glue (ros.py, executor.py). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
