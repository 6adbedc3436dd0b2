"""Every frame that is sent arrives: a best-effort publisher in another process sends 640x480
RGB-D (bgr8 0.9 MB + 32FC1 1.2 MB per frame) with camera_info and pose at 5 Hz, the mapper runs
in its own process with its **default** parameters, started as a user starts it
(``python -m tgsformer_ros.mapper``, which applies ``config/fastdds_large_data.xml`` unless a
profile is set). At least 95 % of the colour and depth frames must reach the node's pipeline
(its ``received_*`` counters), and every received image must be accounted for (mapped, skipped
by policy, dropped with a reason, or still queued).

The publisher is a plain rclpy process on Fast DDS's defaults (a camera driver we do not
configure). Without the profile the same stream loses about half of the colour and two thirds of
the depth frames here (shared-memory transport, 512 KiB segment; see the profile's comment).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from _ros_fixtures import spun_node, stop_mapper, wait_for

pytestmark = pytest.mark.ros

FRAMES = 40
NODE = "be_mapper"

PUBLISHER = textwrap.dedent(
    f"""
    import sys, time
    import numpy as np
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image
    from geometry_msgs.msg import PoseStamped

    rclpy.init()
    node = rclpy.create_node("be_camera")
    q = qos_profile_sensor_data  # what camera drivers publish with
    pubs = {{n: node.create_publisher(t, "/be/" + n, q) for n, t in (("image", Image), ("depth", Image), ("camera_info", CameraInfo), ("pose", PoseStamped))}}
    deadline = time.monotonic() + 60
    while any(node.count_subscribers("/be/" + n) < 1 for n in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640]
    for i in range({FRAMES}):
        stamp = time.time_ns()
        sec, nsec = divmod(stamp, 10**9)
        def hdr(m):
            m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, nsec, "be_camera_optical"
            return m
        bgr = np.stack([(xx + 7 * i) % 256, (yy * 2) % 256, np.full_like(xx, 40 * (i % 6))], -1).astype(np.uint8)
        depth = (1.5 + 0.5 * np.sin(xx / 80.0 + i / 5.0)).astype(np.float32)
        info = hdr(CameraInfo(height=480, width=640, distortion_model="plumb_bob", d=[0.0] * 5))
        info.k = [525.0, 0.0, 320.0, 0.0, 525.0, 240.0, 0.0, 0.0, 1.0]
        info.p = [525.0, 0.0, 320.0, 0.0, 0.0, 525.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        pose = hdr(PoseStamped())
        pose.header.frame_id = "map"
        pose.pose.position.x = 0.02 * i
        # camera looking along +x (optical z forward), 1.2 m up
        pose.pose.position.z = 1.2
        pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = -0.5, 0.5, -0.5, 0.5
        pubs["pose"].publish(pose)
        pubs["camera_info"].publish(info)
        pubs["image"].publish(hdr(Image(height=480, width=640, encoding="bgr8", step=640 * 3, data=bgr.tobytes())))
        pubs["depth"].publish(hdr(Image(height=480, width=640, encoding="32FC1", step=640 * 4, data=depth.tobytes())))
        time.sleep(0.2)
    print("sent", {FRAMES}, flush=True)
    time.sleep(2.0)
    """
)


@pytest.fixture(scope="module")
def domain():
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 3)
    return os.environ["ROS_DOMAIN_ID"]


def test_best_effort_640x480_rgbd_at_5hz_reaches_the_pipeline(domain, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    clean = {k: v for k, v in os.environ.items() if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "TGSFORMER_DDS_PROFILE")}
    env = dict(clean, ROS_DOMAIN_ID=domain, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={NODE}"]
    for n in ("image", "depth", "camera_info", "pose"):
        cmd += ["-r", f"{n}:=/be/{n}"]
    log_path = tmp_path / "mapper.log"
    values: dict[str, str] = {}

    def on_diag(msg):
        for st in msg.status:
            if NODE in st.name:
                values.clear()
                values.update({kv.key: kv.value for kv in st.values})

    def get(k):
        return int(float(values.get(k, 0)))

    def settled():
        accounted = get("frames_processed") + get("frames_skipped") + get("frames_dropped") + get("queue")
        return accounted >= get("received_image") and get("queue") == 0

    with log_path.open("w") as log, spun_node("be_tester") as (tester, _):
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            tester.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
            assert wait_for(lambda: bool(values), 120, proc, "diagnostics"), f"no diagnostics from the node: {log_path.read_text()}"
            pub = subprocess.run([sys.executable, "-c", PUBLISHER], env=env, capture_output=True, text=True, timeout=180)
            assert pub.returncode == 0 and f"sent {FRAMES}" in pub.stdout, pub.stdout + pub.stderr
            wait_for(settled, 60, proc, "every received image accounted for")
            text = log_path.read_text()
            got = {k: get(k) for k in ("received_image", "received_depth", "received_camera_info", "received_pose", "frames_processed", "frames_skipped", "frames_dropped", "lost_image", "lost_depth")}
            print(f"sent {FRAMES}: {got}", {k: v for k, v in values.items() if k.startswith("dropped_") and v != "0"})
            assert "Fast DDS profile" in text and "applied" in text, text  # the node says what it did
            assert got["received_image"] >= 0.95 * FRAMES and got["received_depth"] >= 0.95 * FRAMES, (got, text)
            assert got["frames_processed"] >= 1, (got, text)
            assert settled(), (got, values)
        finally:
            stop_mapper(proc)
