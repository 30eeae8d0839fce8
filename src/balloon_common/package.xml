<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>balloon_common</name>
  <version>0.1.0</version>
  <description>Shared pieces of the balloon graph: topic names, QoS profiles, parameter-file loading and validation, node helpers.</description>
  <maintainer email="gnc-team@balloon-gnc.org">Balloon GNC team</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>balloon_msgs</test_depend>
  <test_depend>sensor_msgs</test_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
