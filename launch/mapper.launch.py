"""Launch the TGSFormer mapper beside an RGB-D camera and a pose source (needs a full ROS 2 install).

    ros2 launch tgsformer_ros mapper.launch.py \
        image:=/camera/color/image_raw depth:=/camera/aligned_depth_to_color/image_raw \
        camera_info:=/camera/color/camera_info pose:=/vio/odometry pose_type:=Odometry

    # depth in its own optical frame (no hardware alignment): registered to colour with TF
    ros2 launch tgsformer_ros mapper.launch.py depth:=/camera/depth/image_rect_raw \
        depth_camera_info:=/camera/depth/camera_info   # depth_registration:=auto (default)

    # camera pose from TF (map -> odom -> base_link from localisation, base_link -> camera_* from
    # robot_state_publisher / the camera driver on /tf_static):
    ros2 launch tgsformer_ros mapper.launch.py pose_source:=tf   # camera_frame (default: the image's frame_id) in params_file

The node's own process gets FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE =
config/fastdds_large_data.xml (UDP-only input with a large receive buffer, so large best-effort
images are not lost; ``dds_profile:=''`` leaves Fast DDS on its defaults).
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    args = {
        "image": "/camera/color/image_raw",
        "depth": "/camera/aligned_depth_to_color/image_raw",
        "camera_info": "/camera/color/camera_info",
        "depth_camera_info": "/camera/aligned_depth_to_color/camera_info",  # remaps the node's depth/camera_info
        "pose": "/camera/pose",
        "pose_type": "PoseStamped",
        "params_file": PathJoinSubstitution([FindPackageShare("tgsformer_ros"), "config", "mapper.yaml"]),
        "use_sim_time": "false",
        "pose_source": "topic",
        "map_frame": "map",
        "depth_registration": "auto",
        "dds_profile": PathJoinSubstitution([FindPackageShare("tgsformer_ros"), "config", "fastdds_large_data.xml"]),
    }
    decls = [DeclareLaunchArgument(k, default_value=v) for k, v in args.items()]
    node = Node(
        package="tgsformer_ros",
        executable="mapper",
        name="mapper",
        output="screen",
        parameters=[
            LaunchConfiguration("params_file"),
            {k: LaunchConfiguration(k) for k in ("pose_type", "use_sim_time", "pose_source", "map_frame", "depth_registration")},
        ],
        additional_env={"FASTRTPS_DEFAULT_PROFILES_FILE": LaunchConfiguration("dds_profile"), "FASTDDS_DEFAULT_PROFILES_FILE": LaunchConfiguration("dds_profile")},
        remappings=[(k, LaunchConfiguration(k)) for k in ("image", "depth", "camera_info", "pose")] + [("depth/camera_info", LaunchConfiguration("depth_camera_info"))],
    )
    return LaunchDescription([*decls, node])
