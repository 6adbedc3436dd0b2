"""The node-side TF listener over real DDS: a publisher in another process sends /tf_static
(transient_local, published *before* the listener exists) and /tf; lookups through the chain
must equal the hand-computed transform. Needs tf2_msgs (built by `make venv`)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

tf2_msgs = pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is built by `make venv` (tgsformer_ros/interfaces/build_interfaces.py)")

PUB = textwrap.dedent(
    """
    import sys, time, math
    import rclpy
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage
    from geometry_msgs.msg import TransformStamped

    def tf(parent, child, sec, x, yaw):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = parent, child
        t.header.stamp.sec = sec
        t.transform.translation.x = x
        t.transform.rotation.z, t.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        return t

    rclpy.init()
    node = rclpy.create_node("tf_test_pub")
    static = node.create_publisher(TFMessage, "/tf_static", QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE))
    dyn = node.create_publisher(TFMessage, "/tf", 100)
    static.publish(TFMessage(transforms=[tf("base_link", "camera", 0, 0.5, 0.0)]))
    print("static sent", flush=True)
    sys.stdin.readline()  # the listener exists now: the static transform must still reach it
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        dyn.publish(TFMessage(transforms=[tf("map", "base_link", 10, 1.0, 0.0), tf("map", "base_link", 12, 3.0, math.pi / 2)]))
        time.sleep(0.1)
    """
)


def test_listener_static_latched_and_dynamic_interpolated():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from tgsformer_core.runtime.tf_tree import TfError
    from tgsformer_ros.tf_buffer import TfListener

    # A domain no other test uses (the others take pid % 90 + 3, + 5, + 7 and the offsets 17 and 29):
    # a mapper or player left over from an earlier test in a shared domain publishes its own /tf, and
    # one parent of its for "camera" or "base_link" breaks this chain (seen once in CI as tf_unconnected).
    domain = str((os.getpid() + 53) % 90 + 5)
    saved_domain = os.environ.get("ROS_DOMAIN_ID")
    env = dict(os.environ, ROS_DOMAIN_ID=domain)
    proc = subprocess.Popen([sys.executable, "-c", PUB], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    try:
        assert proc.stdout.readline().strip() == "static sent"
        time.sleep(0.5)
        os.environ["ROS_DOMAIN_ID"] = domain
        rclpy.init(context=ctx)
        node = rclpy.create_node("tf_test_listener", context=ctx)
        listener = TfListener(node, use_tf2_ros=False)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        threading.Thread(target=ex.spin, daemon=True).start()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        t = 11 * 10**9  # halfway between the two dynamic samples
        deadline = time.monotonic() + 30
        T, last_error = None, None
        while time.monotonic() < deadline:
            try:
                T = listener.lookup("map", "camera", t)
                break
            except TfError as error:
                last_error = error
                time.sleep(0.05)
        assert T is not None, f"no lookup after 30 s ({listener.received} transforms received): {last_error}"
        h = np.sqrt(0.5)
        # base at (2, 0) with yaw 45 deg; camera 0.5 m ahead of base
        np.testing.assert_allclose(T[:3, 3], [2.0 + 0.5 * h, 0.5 * h, 0.0], atol=1e-9)
        np.testing.assert_allclose(T[:3, :3], [[h, -h, 0], [h, h, 0], [0, 0, 1]], atol=1e-9)
        with pytest.raises(TfError) as e:
            listener.lookup("map", "camera", 13 * 10**9)
        assert e.value.reason == "tf_extrapolation" and e.value.newer, f"{e.value.reason}: {e.value}"
        ex.shutdown()
        node.destroy_node()
    finally:
        proc.kill()
        proc.wait()
        rclpy.try_shutdown(context=ctx)
        if saved_domain is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = saved_domain
