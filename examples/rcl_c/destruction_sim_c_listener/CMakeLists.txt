cmake_minimum_required(VERSION 3.21)
project(destruction_sim_c_listener LANGUAGES C)

# A C program on rcl, ROS 2's C client library: it needs rcl and the C type support that
# rosidl generated for destruction_sim_msgs, nothing of Python or C++.
find_package(ament_cmake REQUIRED)
find_package(rcl REQUIRED)
find_package(rcutils REQUIRED)
find_package(rosidl_runtime_c REQUIRED)
find_package(destruction_sim_msgs REQUIRED)

# Two things only the PyPI ROS 2 wheels need (they stand in for /opt/ros/jazzy where it is
# not installed); on a full ROS install neither changes anything:
# * their fastrtps target names its build machine's /usr/lib64/libtinyxml2.so (the library
#   ships with the wheels and librcl loads it): link entries naming missing files are dropped;
# * their librcl depends on the Python bindings of its messages, built without libpython
#   (so that any Python can load them): a C program links libpython for those symbols.
function(drop_missing_link_entries target)
  get_target_property(libs ${target} INTERFACE_LINK_LIBRARIES)
  if(NOT libs)
    return()
  endif()
  set(kept "")
  foreach(l IN LISTS libs)
    if(NOT (IS_ABSOLUTE "${l}" AND NOT EXISTS "${l}"))
      list(APPEND kept "${l}")
    endif()
  endforeach()
  set_target_properties(${target} PROPERTIES INTERFACE_LINK_LIBRARIES "${kept}")
endfunction()
get_property(imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(t IN LISTS imported)
  drop_missing_link_entries(${t})
endforeach()
find_package(Python3 REQUIRED COMPONENTS Development.Embed)

add_executable(fracture_listener src/fracture_listener.c)
target_link_libraries(fracture_listener
  rcl::rcl
  rcutils::rcutils
  destruction_sim_msgs::destruction_sim_msgs__rosidl_generator_c
  destruction_sim_msgs::destruction_sim_msgs__rosidl_typesupport_c
  Python3::Python)
# (kept although the program calls nothing in it; a linker defaulting to --as-needed drops it)
target_link_options(fracture_listener PRIVATE "LINKER:--no-as-needed")
install(TARGETS fracture_listener DESTINATION lib/${PROJECT_NAME})

ament_package()
