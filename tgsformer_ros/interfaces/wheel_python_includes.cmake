# Shared by the interface packages in this folder (tf2_msgs, vision_msgs, tgsformer_interfaces);
# include it after rosidl_generate_interfaces().
#
# The PyPI ROS wheels' <dep>__rosidl_generator_pyExport.cmake files carry the include directories
# of the machine the wheels were built on (its CPython headers and NumPy), which do not exist here,
# and CMake refuses an imported target that names a non-existent include path. Point them at this
# interpreter's headers and NumPy instead (TGSFORMER_PY_INCLUDE_DIRS, a ;-list set by
# build_interfaces.py). A normal ROS install leaves the variable unset and nothing changes.
set(TGSFORMER_PY_INCLUDE_DIRS "" CACHE STRING "Python + NumPy include dirs for the wheels' rosidl_generator_py targets")
if(TGSFORMER_PY_INCLUDE_DIRS)
  foreach(_dep builtin_interfaces geometry_msgs std_msgs service_msgs type_description_interfaces)
    if(TARGET ${_dep}::${_dep}__rosidl_generator_py)
      set_target_properties(${_dep}::${_dep}__rosidl_generator_py PROPERTIES
        INTERFACE_INCLUDE_DIRECTORIES "${TGSFORMER_PY_INCLUDE_DIRS}")
    endif()
  endforeach()
endif()
