cmake_minimum_required(VERSION 3.8)
project(bond)

# A local build of ROS 2's bond/Status (ros/bond_core) for installs without bond_core (the PyPI
# wheels have none): the definition is upstream's, so the node's heartbeats reach bondcpp peers
# such as nav2's lifecycle manager. Where ROS's own bond package is installed, use that one
# (colcon build --packages-skip bond).
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Status.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
