"""Topic names, frame ids and message type names shared by the converter, player and recorder.

The layout follows the ScanNet -> ROS converters that exist (and a RealSense driver): colour and
depth images with their ``camera_info``, a ``PoseStamped`` of the colour optical frame in ``map``,
and optionally TF. Frames follow REP-103 (``*_optical_frame``: z forward, x right, y down; ScanNet
camera-to-world poses are already in it) and REP-105 (``map`` is the fixed world frame).
"""

from __future__ import annotations

# --- topics -----------------------------------------------------------------------------------
COLOR_IMAGE = "/camera/color/image_raw"
"""sensor_msgs/Image, ``rgb8``, at the source colour size."""
DEPTH_IMAGE = "/camera/depth/image_raw"
"""sensor_msgs/Image, ``16UC1`` millimetres (0 = invalid), at the source depth size."""
COLOR_IMAGE_COMPRESSED = COLOR_IMAGE + "/compressed"
"""sensor_msgs/CompressedImage (JPEG / PNG), image_transport's ``compressed`` sub-topic (``--compressed``)."""
DEPTH_IMAGE_COMPRESSED = DEPTH_IMAGE + "/compressedDepth"
"""sensor_msgs/CompressedImage, image_transport's ``compressedDepth`` (16UC1 PNG) sub-topic (``--compressed``)."""
COLOR_INFO = "/camera/color/camera_info"
DEPTH_INFO = "/camera/depth/camera_info"
POSE = "/camera/pose"
"""geometry_msgs/PoseStamped: pose of the colour optical frame (``T_world_cam``) in ``map``."""
TF = "/tf"
TF_STATIC = "/tf_static"
CLOCK = "/clock"
META = "/tgsformer/meta"
"""std_msgs/String, latched: JSON describing where the bag came from (see ``bags.convert``)."""

LATCHED_TOPICS = (TF_STATIC, META)
"""Topics written with a transient_local offered QoS (republished latched by ``bags.play``)."""

# --- frames -----------------------------------------------------------------------------------
MAP_FRAME = "map"
CAMERA_LINK_FRAME = "camera_link"
"""Body frame of the camera (x forward, y left, z up); parent of both optical frames in /tf_static."""
COLOR_FRAME = "camera_color_optical_frame"
DEPTH_FRAME = "camera_depth_optical_frame"

# --- message types (rosbag2 / rosidl spelling) -------------------------------------------------
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED_TYPE = "geometry_msgs/msg/PoseStamped"
POSE_TYPES = (
    POSE_STAMPED_TYPE,
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/TransformStamped",
)
"""Pose message types ``tgsformer run`` (and the node) read."""
TF_TYPE = "tf2_msgs/msg/TFMessage"
STRING_TYPE = "std_msgs/msg/String"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"

# --- bag metadata -----------------------------------------------------------------------------
META_CUSTOM_DATA_KEY = "tgsformer.meta"
"""Key in ``metadata.yaml``'s ``custom_data`` holding the same JSON as the ``/tgsformer/meta`` topic."""
META_FORMAT = "tgsformer.bag_meta/1"
"""Value of the ``format`` field of that JSON (bump when its fields change)."""
