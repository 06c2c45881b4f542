cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

# A local build of ROS 2's tf2_msgs/TFMessage for installs without tf2 (the PyPI wheels): the
# definition is upstream's, byte for byte, so its type hash equals Jazzy's and real tf2
# listeners and broadcasters interoperate. Where ROS's own tf2_msgs is installed, use that one
# (colcon build --packages-skip tf2_msgs).
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
