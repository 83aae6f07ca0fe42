<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>deva_ros</name>
  <version>0.1.0</version>
  <description>Emulator and controller of a dielectric-elastomer variable-impedance linear actuator</description>
  <maintainer email="dev@deva-ros.invalid">deva_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags has no rosdep key in most distros: it is installed from PyPI (requirements.txt). -->
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-orjson</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <!-- Installed from PyPI: mcap + mcap-ros2-support (requirements-dev.txt). -->
  <test_depend>python3-mcap</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
