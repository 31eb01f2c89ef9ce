<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>destruction_sim_examples</name>
  <version>0.1.0</version>
  <description>Examples of other software using destruction_sim: a fracture-event damage
    summary, a kinematic impactor driven along a path, the spawn service.</description>
  <maintainer email="dev@destruction-sim.invalid">destruction_sim developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>destruction_sim_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
