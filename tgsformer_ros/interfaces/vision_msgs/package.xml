<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vision_msgs</name>
  <version>4.1.1</version>
  <description>
    The messages of ros-perception/vision_msgs 4.1.1 (the Jazzy release), verbatim, for
    environments built from the PyPI ROS wheels, which do not publish vision_msgs. Built into
    .venv by `make venv` (tgsformer_ros/interfaces/build_interfaces.py). Ignored by colcon
    (COLCON_IGNORE): a system ROS install has the real package (ros-jazzy-vision-msgs).
  </description>
  <maintainer email="maintainers@tgsformer.invalid">tgsformer maintainers</maintainer>
  <license>Apache-2.0</license>
  <author email="adam.d.allevato@gmail.com">Adam Allevato (upstream vision_msgs)</author>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
