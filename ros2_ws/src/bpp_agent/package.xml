<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bpp_agent</name>
  <version>0.1.0</version>
  <description>The DQN placement agent of the bpp cell: Q-network, training and evaluation, baseline heuristics, the bpp command line and the agent node.</description>
  <maintainer email="maintainers@bpp-cell.dev">bpp cell maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>bpp_msgs</depend>
  <exec_depend>bpp_sim</exec_depend>
  <exec_depend>bpp_arm</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
