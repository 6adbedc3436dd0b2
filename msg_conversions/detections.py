"""Objects of the object layer as ``vision_msgs/Detection3DArray`` and as markers.

One :class:`~tgsformer_core.mapping.objects.MapObject` -> one ``Detection3D``: ``id`` = the
stable object id (decimal string), one ``ObjectHypothesisWithPose`` with ``class_id`` = the
class name and ``score`` = the mean class probability, whose pose is the centroid (identity
orientation, zero covariance), and ``bbox`` = the gravity-aligned oriented box (centre, yaw about
z as an xyzw quaternion, size along the box's x, y and z).

Markers (``~/object_markers``): per object a ``CUBE`` (the box, translucent, class colour) in
namespace ``objects`` and a ``TEXT_VIEW_FACING`` label ``"<class> #<id> <score>"`` above it in
``object_labels``, both with ``id`` = the object id, so RViz replaces them in place; a vanished
object gets ``DELETE`` for both.
"""

from __future__ import annotations

from collections.abc import Iterable

from geometry_msgs.msg import Point, Pose, PoseWithCovariance, Quaternion, Vector3
from vision_msgs.msg import BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose
from visualization_msgs.msg import Marker, MarkerArray

from msg_conversions.markers import _color, delete_marker
from msg_conversions.stamps import StampLike, header
from tgsformer_core.classes import PALETTE

BOX_NS = "objects"
LABEL_NS = "object_labels"
BOX_ALPHA = 0.35
LABEL_HEIGHT_M = 0.15


def _pose(xyz, quat_xyzw=(0.0, 0.0, 0.0, 1.0)) -> Pose:
    x, y, z = (float(v) for v in xyz)
    qx, qy, qz, qw = (float(v) for v in quat_xyzw)
    return Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def detection_from_object(obj, stamp: StampLike, frame_id: str) -> Detection3D:
    """One object (a ``MapObject``) as a ``Detection3D`` (see the module docstring)."""
    d = Detection3D(header=header(stamp, frame_id), id=str(int(obj.id)))
    hyp = ObjectHypothesisWithPose(hypothesis=ObjectHypothesis(class_id=obj.class_name, score=float(obj.mean_probability)))
    hyp.pose = PoseWithCovariance(pose=_pose(obj.centroid_m))
    d.results = [hyp]
    sx, sy, sz = (float(v) for v in obj.size_m)
    d.bbox = BoundingBox3D(center=_pose(obj.center_m, obj.quaternion_xyzw()), size=Vector3(x=sx, y=sy, z=sz))
    return d


def msg_from_objects(objects: Iterable, stamp: StampLike, frame_id: str) -> Detection3DArray:
    """Every object as one ``Detection3DArray`` (in the given order)."""
    arr = Detection3DArray(header=header(stamp, frame_id))
    arr.detections = [detection_from_object(o, stamp, frame_id) for o in objects]
    return arr


def object_markers(objects: Iterable, removed_ids: Iterable[int], stamp: StampLike, frame_id: str) -> MarkerArray:
    """Box + label markers of ``objects`` and ``DELETE`` for ``removed_ids`` (module docstring)."""
    markers = []
    for o in objects:
        rgb = PALETTE[int(o.label)]
        sx, sy, sz = (float(v) for v in o.size_m)
        box = Marker(header=header(stamp, frame_id), ns=BOX_NS, id=int(o.id), type=Marker.CUBE, action=Marker.ADD)
        box.pose = _pose(o.center_m, o.quaternion_xyzw())
        box.scale = Vector3(x=sx, y=sy, z=sz)
        box.color = _color(rgb, BOX_ALPHA)
        text = Marker(header=header(stamp, frame_id), ns=LABEL_NS, id=int(o.id), type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
        cx, cy, cz = (float(v) for v in o.center_m)
        text.pose = _pose((cx, cy, cz + sz / 2 + LABEL_HEIGHT_M))
        text.scale = Vector3(x=0.0, y=0.0, z=LABEL_HEIGHT_M)
        text.color = _color((255, 255, 255), 1.0)
        text.text = f"{o.class_name} #{int(o.id)} {float(o.mean_probability):.2f}"
        markers += [box, text]
    for i in removed_ids:
        markers += [delete_marker(int(i), stamp, frame_id, ns=BOX_NS), delete_marker(int(i), stamp, frame_id, ns=LABEL_NS)]
    arr = MarkerArray()
    arr.markers = markers
    return arr
