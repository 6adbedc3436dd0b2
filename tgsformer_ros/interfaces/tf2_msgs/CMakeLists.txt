cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

# The messages of ROS 2's tf2_msgs, built against the PyPI ROS wheels (see package.xml).
# Configure with AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH pointing at the venv; the build script
# tgsformer_ros/interfaces/build_tf2_msgs.py does all of it.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

# The wheels' <dep>__rosidl_generator_pyExport.cmake files carry the include directories of the
# machine the wheels were built on (its CPython headers and NumPy), which do not exist here, and
# CMake refuses an imported target that names a non-existent include path. Point them at this
# interpreter's headers and NumPy instead (TGSFORMER_PY_INCLUDE_DIRS, a ;-list set by the build
# script). A normal ROS install leaves the variable unset and nothing changes.
set(TGSFORMER_PY_INCLUDE_DIRS "" CACHE STRING "Python + NumPy include dirs for the wheels' rosidl_generator_py targets")
if(TGSFORMER_PY_INCLUDE_DIRS)
  foreach(_dep builtin_interfaces geometry_msgs std_msgs service_msgs type_description_interfaces)
    if(TARGET ${_dep}::${_dep}__rosidl_generator_py)
      set_target_properties(${_dep}::${_dep}__rosidl_generator_py PROPERTIES
        INTERFACE_INCLUDE_DIRECTORIES "${TGSFORMER_PY_INCLUDE_DIRS}")
    endif()
  endforeach()
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
