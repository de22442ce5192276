<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>kickcatch_ros</name>
  <version>0.1.0</version>
  <description>Node graph emulating the Kick and Catch micro-actuators: plant simulator, planner, controllers, record and replay.</description>
  <maintainer email="maintainers@kickcatch-ros.org">kickcatch_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>kickcatch_interfaces</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
