cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

# The messages of ROS 2's tf2_msgs, built against the PyPI ROS wheels (see package.xml).
# Configure with AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH pointing at the venv; the build script
# tgsformer_ros/interfaces/build_interfaces.py does all of it.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

include(${CMAKE_CURRENT_LIST_DIR}/../wheel_python_includes.cmake)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
