<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>esc_ros</name>
  <version>0.1.0</version>
  <description>
    Perturbation-based extremum seeking control with attenuated steady-state oscillations
    (Bhattacharjee and Subbarao): scheme-1, scheme-2 and the Tan et al. 2009 and classical
    Krstic-Wang baselines, as ROS 2 nodes with a plant simulator and an MCAP recorder.
  </description>
  <maintainer email="esc-ros@users.noreply.invalid">esc_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Only keys rosdep resolves (test/data/rosdep_keys.yaml, checked by test_manifest.py).
       mcap and mcap-ros2-support have no rosdep key: pip install -r requirements.txt. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-filterpy-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
