<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>encircle_lab</name>
  <version>0.1.0</version>
  <description>The encircle lab: the in-process harness, the launcher and the encircle command, run folders, reading and repairing recordings, the report, the experiments, the safety study and the benchmark.</description>
  <maintainer email="encircle@example.org">encircle developers</maintainer>
  <license>MIT</license>

  <exec_depend>encircle_msgs_py</exec_depend>
  <exec_depend>encircle_agent</exec_depend>
  <exec_depend>encircle_world</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-shapely</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
