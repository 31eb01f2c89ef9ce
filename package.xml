<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>destruction_sim</name>
  <version>0.1.0</version>
  <description>Fast destruction simulation with dust and fine debris (Imagire, Johan, Nishita
    2009) as a ROS 2 pipeline: EDEM, debris, dust and render nodes, MCAP recording and replay.</description>
  <maintainer email="dev@destruction-sim.invalid">destruction_sim developers</maintainer>
  <license>Apache-2.0</license>

  <!-- every ROS package the code imports (test/test_package_layout.py checks it) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>destruction_sim_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- llvmlite comes with numba; without a rosdep key (pip: requirements.txt): mcap, moderngl,
       manifold3d; imageio-ffmpeg is optional (ffmpeg from PATH otherwise) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
