"""Pure conversions between ROS 2 messages and numpy arrays (no node, no model).

One module per message family: ``images`` (sensor_msgs/Image), ``compressed``
(sensor_msgs/CompressedImage: JPEG / PNG colour and image_transport's compressedDepth), ``camera_info``
(sensor_msgs/CameraInfo), ``poses`` (PoseStamped, PoseWithCovarianceStamped, Odometry,
TransformStamped; the only place quaternion order changes), ``pointcloud`` (sensor_msgs/PointCloud2),
``markers`` (visualization_msgs/MarkerArray), ``clock`` (rosgraph_msgs/Clock), ``stamps``
(builtin_interfaces/Time, std_msgs/Header). Functions are named ``x_from_msg`` / ``msg_from_x``;
readers accept rclpy and rosbags message classes; writers build rclpy messages. Every failure raises
``ConversionError`` (a ``ValueError``) naming the field, the expected and the actual value; inputs
of the wrong type raise its subclass ``ConversionTypeError`` (also a ``TypeError``). Errors caused
by a library underneath are chained (``raise ... from err``).
"""

from msg_conversions.errors import ConversionError, ConversionTypeError

__all__ = ["ConversionError", "ConversionTypeError"]
