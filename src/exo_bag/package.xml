<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>exo_bag</name>
  <version>0.1.0</version>
  <description>rosbag2-compatible MCAP bags: writer, reader (on mcap's StreamReader) and recovery of killed recordings.</description>
  <maintainer email="exo-ul8-stack@users.noreply.github.com">EXO-UL8 stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- rclpy: QoS profiles for playback and deserialisation (imported where used). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- mcap and mcap-ros2-support (mcap_ros2) have no rosdep key: pip, pinned in
       requirements.txt (docker/Dockerfile installs them). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
