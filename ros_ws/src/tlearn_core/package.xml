<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tlearn_core</name>
  <version>0.1.0</version>
  <description>T-learning without ROS (plain Python, numpy and numba): the report's MDPs and
    their solver, the learning rules (T, Q, Dyna-Q, TD(0), the skill controller), the
    lock-step protocol and the experiments. Installable with pip alone.</description>
  <maintainer email="tlearn-maintainers@example.com">tlearn maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-llvmlite</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
