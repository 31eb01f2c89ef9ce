cmake_minimum_required(VERSION 3.16)
project(destruction_sim_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ElementStates.msg"
  "msg/ElementGeometry.msg"
  "msg/SpringBreaks.msg"
  "msg/ElementFractures.msg"
  "msg/DebrisStates.msg"
  "msg/DustSources.msg"
  "msg/DustGrid.msg"
  "msg/FrameAck.msg"
  "srv/SpawnImpactor.srv"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
