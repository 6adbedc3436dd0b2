"""Bag-folder, typestore, QoS and serialisation plumbing shared by every ``bags`` tool.

``convert``, ``play``, ``record`` and ``run`` import this module (and ``msg_conversions``), never
each other. What is here:

- bag folders: ``bag_folder`` (validate a path), ``open_reader`` (rosbags ``AnyReader`` with
  errors naming the path), ``open_writer`` (MCAP, zstd chunks), ``check_destination`` /
  ``remove_bag`` (never delete anything that is not a bag), ``is_bag_folder``, ``bag_size_bytes``;
- the tgsformer meta (``read_bag_meta``, ``frame_id_for_stamp``);
- types and QoS: ``typestore`` (rosbags, ROS 2 Jazzy), ``resolve_msg_class`` (rclpy classes),
  ``latched_qos`` / ``is_latched`` (rosbags ``Qos``), ``split_ros_args``;
- serialisation: ``cdr_from_msg`` (an rclpy message, as built by ``msg_conversions``, to
  reproducible CDR bytes) and ``tf_message_cdr`` (``tf2_msgs/TFMessage``, which has no Python wheel: it is
  assembled from ``msg_conversions``' TransformStamped messages with rosbags' class).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import shutil
import sys
from collections.abc import Iterator
from collections.abc import Sequence as Seq
from pathlib import Path
from typing import Any

from bags import topics as T
from bags.errors import BagError

_BAG_FILE_SUFFIXES = (".mcap", ".db3", ".yaml", ".zstd", ".db3-shm", ".db3-wal")


# ----------------------------------------------------------------------------------------------
# Types, QoS, serialisation
# ----------------------------------------------------------------------------------------------
def typestore() -> Any:
    """The rosbags ROS 2 Jazzy typestore (message classes, CDR serialisation, definitions)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def latched_qos(depth: int = 1) -> Any:
    """rosbags ``Qos``: reliable, transient_local, keep_last ``depth`` (what a latched publisher offers)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)  # fmt: skip


def is_latched(offered_qos_profiles: Seq[Any]) -> bool:
    """True when a recorded offered QoS list (rosbags ``Qos``) is transient_local."""
    from rosbags.interfaces import QosDurability

    return any(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered_qos_profiles)


def resolve_msg_class(msgtype: str) -> Any:
    """The rclpy message class of ``'pkg/msg/Name'``; ``LookupError`` saying why when unavailable."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise LookupError(f"message type {msgtype!r}: expected 'package/msg/Name'")
    try:
        from rosidl_runtime_py.utilities import get_message  # type: ignore[import-not-found]
    except ImportError:
        get_message = None
    if get_message is not None:
        try:
            return get_message(msgtype)
        except (AttributeError, ModuleNotFoundError, ValueError) as err:
            raise LookupError(f"message type {msgtype!r} is not importable: {err}") from err
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError as err:
        raise LookupError(f"message type {msgtype!r}: python package {pkg!r} is not installed ({err})") from err
    try:
        return getattr(module, name)
    except AttributeError:
        raise LookupError(f"message type {msgtype!r}: {pkg}.{kind} has no {name}") from None


def ros_type_name(msg: Any) -> str:
    """``'sensor_msgs/msg/Image'`` for an rclpy message instance."""
    cls = type(msg)
    return f"{cls.__module__.split('.', 1)[0]}/msg/{cls.__name__}"


def rosbags_from_msg(msg: Any, ts: Any) -> Any:
    """An rclpy message (as ``msg_conversions`` builds them) -> the same message as rosbags' class."""
    from rclpy.serialization import serialize_message

    return ts.deserialize_cdr(bytes(serialize_message(msg)), ros_type_name(msg))


def cdr_from_msg(msg: Any, ts: Any) -> bytes:
    """An rclpy message -> CDR bytes with zeroed alignment padding (reproducible, bit for bit).

    rclpy's ``serialize_message`` leaves the alignment padding bytes as they were in memory, so
    two runs can differ in bytes that mean nothing; rosbags writes zeros there. The message is
    therefore serialised once by rclpy, read back as rosbags' class and written by rosbags.
    """
    return bytes(ts.serialize_cdr(rosbags_from_msg(msg, ts), ros_type_name(msg)))


def tf_message_cdr(transforms: Seq[Any], ts: Any) -> bytes:
    """CDR of a ``tf2_msgs/TFMessage`` holding rclpy ``TransformStamped`` messages.

    ``tf2_msgs`` has no Python wheel, so the list is wrapped in rosbags' class.
    """
    msg = ts.types[T.TF_TYPE](transforms=[rosbags_from_msg(t, ts) for t in transforms])
    return bytes(ts.serialize_cdr(msg, T.TF_TYPE))


def split_ros_args(argv: Seq[str] | None) -> tuple[list[str], list[str]]:
    """``(our args, ROS args)``: everything from ``--ros-args`` on goes to ``rclpy.init`` only.

    Keeps rcl from reading our own ``--remap a:=b`` items as (deprecated) node remap rules.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in args:
        i = args.index("--ros-args")
        return args[:i], args[i:]
    return args, []


# ----------------------------------------------------------------------------------------------
# Bag folders
# ----------------------------------------------------------------------------------------------
def bag_folder(bag: Path | str) -> Path:
    """The rosbag2 folder of ``bag`` (a folder, or a ``.mcap`` / ``metadata.yaml`` inside one).

    Raises ``BagError`` naming the path for a missing path, a 0-byte file, a file outside a bag
    folder, or a folder without ``metadata.yaml``.
    """
    p = Path(bag)
    if not p.exists():
        raise BagError(f"{p}: bag does not exist; expected a rosbag2 folder (metadata.yaml + .mcap)")
    if p.is_file():
        if p.stat().st_size == 0:
            raise BagError(f"{p}: is an empty (0-byte) file; expected a rosbag2 bag folder (metadata.yaml + .mcap)")
        if (p.parent / "metadata.yaml").is_file() and (p.suffix in (".mcap", ".db3") or p.name == "metadata.yaml"):
            return p.parent
        raise BagError(
            f"{p}: is a file without a metadata.yaml beside it; expected a rosbag2 bag folder "
            "(metadata.yaml + .mcap), e.g. one written by `python -m bags.convert` or `ros2 bag record`"
        )
    meta = p / "metadata.yaml"
    if not meta.is_file():
        inside = sorted(x.name for x in p.iterdir())[:5]
        raise BagError(f"{p}: folder has no metadata.yaml; expected a rosbag2 bag folder (found {inside or 'nothing'})")
    if meta.stat().st_size == 0:
        raise BagError(f"{meta}: is empty (0 bytes); expected rosbag2 bag metadata")
    return p


@contextlib.contextmanager
def open_reader(bag: Path | str) -> Iterator[Any]:
    """An opened rosbags ``AnyReader`` on ``bag``; every rosbags failure becomes ``BagError``."""
    from rosbags.highlevel import AnyReader

    folder = bag_folder(bag)
    try:
        reader = AnyReader([folder], default_typestore=typestore())
        reader.open()
    except Exception as err:  # rosbags raises AnyReaderError, ReaderError, KeyError, struct errors ...
        raise BagError(f"{folder}: not a readable rosbag2 bag: {type(err).__name__}: {err}") from err
    try:
        yield reader
    finally:
        reader.close()


def open_writer(path: Path, *, compress: bool = True) -> Any:
    """A rosbags ``Writer`` (rosbag2 v9, MCAP storage, zstd-compressed chunks), not yet opened.

    ``CompressionMode.STORAGE`` compresses MCAP chunks, which plain ``mcap`` readers decode
    (unlike rosbag2's FILE / MESSAGE modes).
    """
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    return writer


def is_bag_folder(path: Path) -> bool:
    """True for a folder holding a rosbag2 ``metadata.yaml`` and nothing but bag files."""
    if not path.is_dir() or not (path / "metadata.yaml").is_file():
        return False
    return all(p.is_file() and p.name.endswith(_BAG_FILE_SUFFIXES) for p in path.iterdir())


def check_destination(dst: Path, overwrite: bool) -> None:
    """Refuse to write over ``dst`` unless ``overwrite`` and it is a bag folder (or an empty folder).

    Never deletes anything: a file, or a folder holding other things, is refused even with
    ``overwrite=True``.
    """
    if not dst.exists() and not dst.is_symlink():
        if not dst.parent.is_dir():
            raise BagError(f"{dst}: parent folder {dst.parent} does not exist")
        return
    if not overwrite:
        raise BagError(f"{dst}: already exists; not overwriting (pass overwrite=True / --overwrite to replace a bag)")
    if dst.is_symlink() or not dst.is_dir():
        raise BagError(f"{dst}: exists and is not a folder; refusing to replace it even with overwrite")
    if any(dst.iterdir()) and not is_bag_folder(dst):
        others = sorted(p.name for p in dst.iterdir())[:5]
        raise BagError(
            f"{dst}: exists and holds files that are not a rosbag2 bag ({others}); "
            "refusing to replace it even with overwrite"
        )


def remove_bag(dst: Path) -> None:
    """Delete ``dst`` if it is a bag folder or an empty folder (checked again right before)."""
    if dst.is_dir() and (not any(dst.iterdir()) or is_bag_folder(dst)):
        shutil.rmtree(dst)
    elif dst.exists():
        raise BagError(f"{dst}: not a bag folder; refusing to delete it")


def bag_size_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file())


# ----------------------------------------------------------------------------------------------
# The tgsformer meta of a converted bag
# ----------------------------------------------------------------------------------------------
def read_bag_meta(bag: Path | str) -> dict[str, Any] | None:
    """The tgsformer meta JSON of a bag (from ``metadata.yaml`` custom_data, else the meta topic).

    None when the bag has neither (a bag not written by ``bags.convert``). ``BagError`` when
    either is there but is not a JSON object.
    """
    import yaml

    folder = bag_folder(bag)  # validates the path, raises BagError
    try:
        with (folder / "metadata.yaml").open() as f:
            info = yaml.safe_load(f)["rosbag2_bagfile_information"]
        custom = info.get("custom_data") or {}
        if T.META_CUSTOM_DATA_KEY in custom:
            return _meta_object(json.loads(custom[T.META_CUSTOM_DATA_KEY]), folder)
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as err:
        raise BagError(f"{folder}: cannot read metadata.yaml custom_data: {err}") from err
    with open_reader(folder) as reader:
        conns = [c for c in reader.connections if c.topic == T.META and c.msgtype == T.STRING_TYPE]
        if not conns:  # rosbags reads every connection when given an empty list
            return None
        for conn, _, raw in reader.messages(connections=conns):
            try:
                return _meta_object(json.loads(reader.deserialize(raw, conn.msgtype).data), folder)
            except (TypeError, ValueError) as err:
                raise BagError(f"{folder}: {T.META} does not hold the tgsformer meta JSON: {err}") from err
    return None


def _meta_object(meta: Any, folder: Path) -> dict[str, Any]:
    if not isinstance(meta, dict):
        raise BagError(f"{folder}: the tgsformer meta is not a JSON object: {type(meta).__name__}")
    return meta


def frame_id_for_stamp(meta: dict[str, Any], stamp_ns: int) -> str | None:
    """Source frame id of a frame stamped ``stamp_ns`` by ``bags.convert`` (None if off the grid)."""
    index = round((stamp_ns - meta["start_ns"]) * meta["fps"] / 1e9)
    ids = meta["frame_ids"]
    if 0 <= index < len(ids) and meta["start_ns"] + round(index * 1e9 / meta["fps"]) == stamp_ns:
        return ids[index]
    return None
