<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>formation_control</name>
  <version>0.1.0</version>
  <description>
    Neurodynamics- and observer-based distributed robust formation control for
    differential-drive mobile robots: leader, follower and plant nodes over DDS,
    an in-process vectorised engine, rosbag2 recording and analysis.
  </description>
  <maintainer email="maintainers@formation-control.invalid">formation_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <!-- Every third-party import of formation_control/ (test/test_package_xml.py checks). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosbags (bag I/O, imported by every node) is not packaged for apt: this rosdep key
       installs it with pip (pip install rosbags), so rosdep needs pip on the machine. -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- numba is optional: it compiles the plant's integrator, which runs in numpy (about
       5x slower) without it. The rosdep key is apt's python3-numba (Debian and Ubuntu
       only); elsewhere pip install numba. -->
  <exec_depend>python3-numba</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
