cmake_minimum_required(VERSION 3.8)
project(relformer_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LocalizationInfo.msg"
  "srv/AddAnchor.srv"
  "srv/RemoveAnchor.srv"
  "srv/SaveAnchors.srv"
  "srv/LoadAnchors.srv"
  "srv/Localize.srv"
  DEPENDENCIES geometry_msgs sensor_msgs std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
