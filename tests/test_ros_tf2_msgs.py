"""tf2_msgs as ``make venv`` builds it: the real type, across two processes, over real DDS.

The PyPI ROS wheels have no tf2_msgs; ``tgsformer_ros/interfaces/build_interfaces.py`` builds it with
the wheels' rosidl. A publisher in a child process sends ``/tf`` until this process has received a
TFMessage; the received transforms must equal what was sent and the topic's type hash must be the
canonical Jazzy one (a hand-written Python class with the same name would fail here: it has no
type support and no hash).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time

import pytest

pytestmark = pytest.mark.ros

# RIHS01 hash of tf2_msgs/msg/TFMessage in ROS 2 Jazzy (and Kilted): rosidl's type description hash.
TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
TOPIC = "/tgsformer_test_tf"

PUBLISHER = textwrap.dedent(
    f"""
    import sys, time
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    rclpy.init()
    node = rclpy.create_node("tf2_msgs_test_publisher")
    pub = node.create_publisher(TFMessage, "{TOPIC}", 10)
    msg = TFMessage()
    for i, (parent, child) in enumerate([("map", "odom"), ("odom", "camera_link")]):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = parent, child
        t.header.stamp.sec, t.header.stamp.nanosec = 1700000000 + i, 250000000
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = 1.5 * (i + 1), -0.25, 0.75
        t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w = 0.0, 0.0, 0.6, 0.8
        msg.transforms.append(t)
    print("ready", flush=True)
    deadline = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < deadline:
        pub.publish(msg)
        time.sleep(0.1)
    node.destroy_node()
    rclpy.shutdown()
    """
)


def test_tf2_msgs_is_the_venv_build_or_system():
    """tf2_msgs imports and carries rosidl type support (not a pure-Python look-alike)."""
    from tf2_msgs.msg import TF2Error, TFMessage

    assert TFMessage.__class__.__name__ == "Metaclass_TFMessage"
    TFMessage.__class__.__import_type_support__()
    assert TFMessage._TYPE_SUPPORT is not None
    assert TF2Error.EXTRAPOLATION_ERROR == 3 and TF2Error.TIMEOUT_ERROR == 5
    assert [f for f in TFMessage.get_fields_and_field_types()] == ["transforms"]
    assert TFMessage.get_fields_and_field_types()["transforms"] == "sequence<geometry_msgs/TransformStamped>"


def test_tfmessage_crosses_processes_with_the_jazzy_type_hash():
    import rclpy
    from tf2_msgs.msg import TFMessage

    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 5)  # private domain: parallel runs do not cross-talk
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ.update({k: env[k] for k in saved})
    child = subprocess.Popen([sys.executable, "-c", PUBLISHER, "30"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("tf2_msgs_test_subscriber", context=ctx)
    got: list[TFMessage] = []
    event = threading.Event()

    def on_msg(msg: TFMessage) -> None:
        got.append(msg)
        event.set()

    node.create_subscription(TFMessage, TOPIC, on_msg, 10)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 25.0
        while not event.is_set() and time.monotonic() < deadline and child.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        infos = node.get_publishers_info_by_topic(TOPIC)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        child.terminate()
        out, err = child.communicate(timeout=10)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    assert got, f"no TFMessage received from the publisher process (its stdout: {out!r}, stderr: {err[-2000:]!r})"
    msg = got[0]
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [("map", "odom"), ("odom", "camera_link")]
    assert [t.header.stamp.sec for t in msg.transforms] == [1700000000, 1700000001]
    assert msg.transforms[1].transform.translation.x == 3.0
    assert (msg.transforms[0].transform.rotation.z, msg.transforms[0].transform.rotation.w) == (0.6, 0.8)
    assert len(infos) == 1, f"expected the one publisher process on {TOPIC}, found {len(infos)}"
    assert infos[0].topic_type == "tf2_msgs/msg/TFMessage"
    assert str(infos[0].topic_type_hash) == TFMESSAGE_HASH


def _build_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "tgsformer_ros" / "interfaces" / "build_interfaces.py"
    spec = importlib.util.spec_from_file_location("build_interfaces", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return path, mod


def test_build_script_names_the_missing_tools(tmp_path, monkeypatch):
    _, mod = _build_script()
    bindir = tmp_path / "bin"
    bindir.mkdir()
    fake = bindir / "cmake"
    fake.write_text("#!/bin/sh\necho 'cmake version 3.25.1'\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", str(bindir))
    for k in ("CC", "CXX"):
        monkeypatch.delenv(k, raising=False)
    with pytest.raises(mod.BuildError, match=r"missing: ninja, C compiler, C\+\+ compiler") as err:
        mod.check_tools(tmp_path / "venv")
    assert "apt install cmake ninja-build g++" in str(err.value)


def test_build_script_skips_when_tf2_msgs_imports():
    path, _ = _build_script()
    proc = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "already importable" in proc.stdout and "nothing to build" in proc.stdout
