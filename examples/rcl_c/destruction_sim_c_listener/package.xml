<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>destruction_sim_c_listener</name>
  <version>0.1.0</version>
  <description>A C program on rcl that subscribes to destruction_sim's fracture events and
    prints them: software outside Python reads the interfaces.</description>
  <maintainer email="dev@destruction-sim.invalid">destruction_sim developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <depend>rcl</depend>
  <depend>rcutils</depend>
  <depend>rosidl_runtime_c</depend>
  <depend>destruction_sim_msgs</depend>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
