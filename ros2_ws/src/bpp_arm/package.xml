<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bpp_arm</name>
  <version>0.1.0</version>
  <description>UR10 kinematics, ruckig-timed pick-and-place trajectories, and the arm node that speaks the Universal Robots ROS 2 driver interfaces.</description>
  <maintainer email="maintainers@bpp-cell.dev">bpp cell maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>bpp_msgs</depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- ruckig and example-robot-data come from PyPI (requirements.txt): no rosdep keys. -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
