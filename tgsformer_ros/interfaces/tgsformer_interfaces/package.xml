<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tgsformer_interfaces</name>
  <version>0.1.0</version>
  <description>
    tgsformer's interfaces: the mapper's ~/find_objects service (FindObjects.srv). Built into
    .venv by `make venv` (tgsformer_ros/interfaces/build_interfaces.py) or by colcon.
  </description>
  <maintainer email="maintainers@tgsformer.invalid">tgsformer maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>
  <depend>vision_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
