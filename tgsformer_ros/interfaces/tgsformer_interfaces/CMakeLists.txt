cmake_minimum_required(VERSION 3.16)
project(tgsformer_interfaces)

# tgsformer's own interfaces (the mapper's ~/find_objects service). Built into the venv by
# tgsformer_ros/interfaces/build_interfaces.py (after vision_msgs) or by colcon in a workspace.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(vision_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  srv/FindObjects.srv
  DEPENDENCIES geometry_msgs vision_msgs
)

include(${CMAKE_CURRENT_LIST_DIR}/../wheel_python_includes.cmake)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
