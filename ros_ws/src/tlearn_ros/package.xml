<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tlearn_ros</name>
  <version>0.1.0</version>
  <description>The ROS 2 plumbing every tlearn node shares: QoS profiles, parameters
    declared from the core's configs, message conversions, spinning, running a node, and
    starting and stopping node processes, and the recorder of bags.</description>
  <maintainer email="tlearn-maintainers@example.com">tlearn maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>tlearn_msgs</exec_depend>
  <exec_depend>tlearn_core</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- the recorder's bags (from PyPI, pinned in requirements/python.txt) -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
