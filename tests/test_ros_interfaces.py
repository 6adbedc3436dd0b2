"""vision_msgs and tgsformer_interfaces as ``make venv`` builds them (build_interfaces.py).

The type hash of ``vision_msgs/msg/Detection3DArray`` must be Jazzy's. Where it comes from:
rosidl computed it while building ``tgsformer_ros/interfaces/vision_msgs`` (vision_msgs 4.1.1, the
version Jazzy ships as 4.1.1-3, messages copied verbatim from ros-perception/vision_msgs at tag
4.1.1); rosbags' independent RIHS01 implementation gives the same value from the same ``.msg``
texts (checked below), and public code that talks to Jazzy carries the same constant.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

DETECTION3DARRAY_HASH = "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018"
MSG_DIR = Path(__file__).resolve().parent.parent / "tgsformer_ros" / "interfaces" / "vision_msgs" / "msg"


def test_vision_msgs_hash_from_the_msg_files_by_rosbags():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"vision_msgs/msg/{f.stem}"))
    ts.register(types)
    assert ts.hash_rihs01("vision_msgs/msg/Detection3DArray") == DETECTION3DARRAY_HASH


def test_detection3darray_topic_carries_the_jazzy_hash():
    import rclpy
    from vision_msgs.msg import Detection3DArray

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("vision_msgs_hash_test", context=ctx)
        node.create_publisher(Detection3DArray, "/tgsformer_test_objects", 1)
        infos = node.get_publishers_info_by_topic("/tgsformer_test_objects")
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert [i.topic_type for i in infos] == ["vision_msgs/msg/Detection3DArray"]
    assert str(infos[0].topic_type_hash) == DETECTION3DARRAY_HASH


def test_find_objects_service_type():
    from tgsformer_interfaces.srv import FindObjects

    req = FindObjects.Request()
    assert set(req.get_fields_and_field_types()) == {"class_name", "use_query_point", "query_point", "radius_m", "max_results"}
    resp = FindObjects.Response()
    assert resp.get_fields_and_field_types()["objects"] == "sequence<vision_msgs/Detection3D>"
    assert resp.get_fields_and_field_types()["distances_m"] == "sequence<double>"
