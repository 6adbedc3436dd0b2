<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>
    The messages of ROS 2's tf2_msgs (TFMessage, TF2Error), for environments built from the PyPI
    ROS wheels, which do not publish tf2_msgs. Only the messages tgsformer needs; the services and
    actions of the upstream package are left out. Built into .venv by `make venv`
    (tgsformer_ros/interfaces/build_interfaces.py). Ignored by colcon (COLCON_IGNORE): a system ROS
    install has the real package.
  </description>
  <maintainer email="maintainers@tgsformer.invalid">tgsformer maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
