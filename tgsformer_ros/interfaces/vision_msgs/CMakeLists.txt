cmake_minimum_required(VERSION 3.16)
project(vision_msgs)

# ros-perception/vision_msgs at tag 4.1.1 (the version ROS 2 Jazzy ships, 4.1.1-3): its 16
# messages verbatim, built against the PyPI ROS wheels (no C++ header, no tests; see package.xml).
# tgsformer_ros/interfaces/build_interfaces.py configures, builds and installs it into the venv.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  msg/BoundingBox2D.msg
  msg/BoundingBox2DArray.msg
  msg/BoundingBox3D.msg
  msg/BoundingBox3DArray.msg
  msg/Classification.msg
  msg/Detection2DArray.msg
  msg/Detection2D.msg
  msg/Detection3DArray.msg
  msg/Detection3D.msg
  msg/LabelInfo.msg
  msg/ObjectHypothesis.msg
  msg/ObjectHypothesisWithPose.msg
  msg/VisionClass.msg
  msg/Point2D.msg
  msg/Pose2D.msg
  msg/VisionInfo.msg
  DEPENDENCIES std_msgs geometry_msgs
)

include(${CMAKE_CURRENT_LIST_DIR}/../wheel_python_includes.cmake)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
