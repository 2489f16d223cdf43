<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delta_twin</name>
  <version>0.1.0</version>
  <description>Digital twin of a Delta parallel robot: quintic trajectory generator, Pinocchio-based
    dynamics plant with spherical-joint friction, clearance and flexible rods, and a deviation
    monitor; every run recorded as a rosbag2 (MCAP) bag.</description>
  <maintainer email="maintainers@delta-twin.invalid">delta_twin maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <!-- rosbags (bag I/O), tqdm (progress bars), dask[distributed] (the sweep and fleet engine) and pyarrow
       (Parquet tables) come from pip: setup.py install_requires;
       foxglove-sdk (the Foxglove relay, where foxglove_bridge is not installed) from pip: requirements.txt -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
