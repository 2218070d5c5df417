<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tlearn_agent</name>
  <version>0.1.0</version>
  <description>The ROS 2 learner nodes: t_learner, q_learner, skill_controller and
    batch_learner (and the side-by-side run of scripts/run).</description>
  <maintainer email="tlearn-maintainers@example.com">tlearn maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>tlearn_msgs</exec_depend>
  <exec_depend>tlearn_core</exec_depend>
  <exec_depend>tlearn_env</exec_depend>
  <exec_depend>tlearn_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
