"""FrameSync, the one sync policy of the node and ``tgsformer run``, driven with synthetic stamps
through every outcome: ready, retry (once counted) until the pose arrives, retry then drop after
``pose_wait_s``, stale / far-future against the clock, rate, keyframes, missing / mismatched
depth and camera_info, queue bound, superseded frames, time jumps."""

from __future__ import annotations

import numpy as np
import pytest

from msg_conversions.poses import interpolate_pose
from tgsformer_core.errors import InputError
from tgsformer_core.runtime.frame_sync import LEGACY_NAMES, FrameSync, FrameSyncConfig, Kind, Reason, rotation_angle_deg
from tgsformer_core.runtime.tf_tree import TF_UNCONNECTED, TfError

MS = 1_000_000
S = 1_000_000_000
HW = (120, 160)
K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
T0 = 1_000 * S  # a plausible clock value


def pose(x: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[0, 3] = x
    return T


def make(**kw) -> FrameSync:
    kw.setdefault("policy", "all")
    return FrameSync(FrameSyncConfig(**kw), interpolate=interpolate_pose)


def feed(sync: FrameSync, stamp: int, *, steady: int = 0, image=True, depth=True, info=True, T=None, depth_hw=HW, info_hw=HW):
    out = []
    if info:
        sync.add_camera_info(stamp, K, info_hw)
    if depth:
        sync.add_depth(stamp, f"depth@{stamp}", depth_hw)
    if T is not None:
        sync.add_pose(stamp, T)
    if image:
        out = sync.add_image(stamp, f"image@{stamp}", HW, steady)
    return out


def kinds(decisions):
    return [(d.kind, d.reason) for d in decisions]


def ready(decisions):
    assert decisions and decisions[-1].kind is Kind.READY, kinds(decisions)
    return decisions[-1].frame


def test_ready_carries_everything_the_frame_needs():
    sync = make()
    feed(sync, T0, T=pose(1.0))
    fr = ready(sync.poll(T0, 0))
    assert fr.stamp_ns == T0 and fr.image == f"image@{T0}" and fr.depth == f"depth@{T0}"
    np.testing.assert_array_equal(fr.K, K)
    np.testing.assert_array_equal(fr.T_world_cam, pose(1.0))
    assert not fr.reset_map and len(sync) == 0
    assert sync.poll(T0, 0) == []  # nothing pending: nothing to decide


def test_retry_until_pose_arrives_is_counted_once_and_interpolates():
    sync = make()
    sync.add_pose(T0 - 50 * MS, pose(0.0))
    feed(sync, T0, steady=0)  # image newer than every pose: its pose may be in flight
    assert kinds(sync.poll(T0, 10 * MS)) == [(Kind.RETRY, Reason.RETRIED)]
    assert sync.poll(T0, 20 * MS) == []  # still waiting, not counted again
    sync.add_pose(T0 + 50 * MS, pose(1.0))
    fr = ready(sync.poll(T0, 30 * MS))
    np.testing.assert_allclose(fr.T_world_cam[0, 3], 0.5)


def test_retry_then_drop_after_pose_wait():
    sync = make(pose_wait_s=0.5)
    sync.add_pose(T0 - 500 * MS, pose(0.0))  # too far from the image for the fallback
    feed(sync, T0, steady=0)
    assert kinds(sync.poll(T0, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    assert sync.poll(T0, 499 * MS) == []
    d = sync.poll(T0, 500 * MS)
    assert kinds(d) == [(Kind.DROP, Reason.NO_POSE)] and "pose_tolerance_s" in d[0].detail
    assert len(sync) == 0


def test_after_pose_wait_the_nearest_pose_within_tolerance_is_used():
    sync = make(pose_wait_s=0.5, pose_tolerance_s=0.1)
    sync.add_pose(T0 - 40 * MS, pose(2.0))
    feed(sync, T0)
    assert kinds(sync.poll(T0, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    fr = ready(sync.poll(T0, 600 * MS))
    np.testing.assert_array_equal(fr.T_world_cam, pose(2.0))


def test_final_flush_decides_without_waiting():
    sync = make()
    feed(sync, T0)  # no pose at all
    assert kinds(sync.poll(T0, 0, final=True)) == [(Kind.DROP, Reason.NO_POSE)]


def test_stale_is_judged_against_the_clock_not_the_newest_stamp():
    sync = make(stale_after_s=2.0)
    feed(sync, T0, T=pose())
    assert kinds(sync.poll(T0 + 3 * S, 0)) == [(Kind.DROP, Reason.STALE)]
    feed(sync, T0, T=pose())
    ready(sync.poll(T0 + 1 * S, 0))  # within stale_after_s
    feed(sync, T0 + 10 * S, T=pose())
    ready(sync.poll(None, 0))  # no clock yet (sim time before /clock): not judged


def test_far_future_stamp_is_dropped_and_does_not_poison_later_frames():
    sync = make(max_future_s=1.0, stale_after_s=2.0)
    fifty_years = 50 * 365 * 24 * 3600 * S
    feed(sync, T0 + fifty_years, T=pose())
    assert kinds(sync.poll(T0, 0)) == [(Kind.RETRY, Reason.RETRIED)]  # the clock may be behind: it waits
    assert kinds(sync.poll(T0, 400 * MS)) == []  # still waiting (a retry is reported once)
    assert kinds(sync.poll(T0, 500 * MS)) == [(Kind.DROP, Reason.FUTURE)]  # pose_wait_s later, still ahead
    for i in range(1, 4):  # later frames at the right time are all mapped
        t = T0 + i * 100 * MS
        feed(sync, t, T=pose(i))
        sync.mapped(ready(sync.poll(t, 0)))
    feed(sync, T0 + 1500 * MS, T=pose())  # 0.5 s ahead: within max_future_s
    ready(sync.poll(T0 + 1000 * MS, 0))


def test_image_that_overtakes_its_clock_waits_for_it():
    """Sim time: a bag played after another jumps /clock forward; its first image may arrive (or
    be polled) before the /clock that covers it. It waits up to pose_wait_s and is mapped."""
    sync = make(max_future_s=1.0, pose_wait_s=0.5)
    feed(sync, T0, T=pose(0))
    sync.mapped(ready(sync.poll(T0, 0)))
    jump = T0 + 96 * S  # the next bag's first frame; the clock still reads the last bag's end
    feed(sync, jump, T=pose(1), steady=S)
    assert kinds(sync.poll(T0 + 4 * S, S)) == [(Kind.RETRY, Reason.RETRIED)]
    assert ready(sync.poll(jump, S + 30 * MS)).stamp_ns == jump  # its /clock arrived


def test_over_rate_is_a_skip_not_a_drop():
    sync = make(max_rate_hz=5.0)
    feed(sync, T0, T=pose(0))
    sync.mapped(ready(sync.poll(T0, 0)))
    feed(sync, T0 + 100 * MS, T=pose(1))
    d = sync.poll(T0 + 100 * MS, 0)
    assert kinds(d) == [(Kind.SKIP, Reason.RATE)] and d[0].reason.is_skip and not d[0].reason.is_drop
    feed(sync, T0 + 250 * MS, T=pose(2))
    assert ready(sync.poll(T0 + 250 * MS, 0)).stamp_ns == T0 + 250 * MS
    assert LEGACY_NAMES[Reason.RATE] == "dropped_over_rate"


def test_depth_missing_waits_then_drops_and_mismatched_depth_is_dropped():
    sync = make(sync_slop_s=0.02)
    feed(sync, T0, depth=False, T=pose())
    assert kinds(sync.poll(T0, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    sync.add_depth(T0 + 50 * MS, "late depth", HW)  # outside sync_slop_s: no match
    assert kinds(sync.poll(T0, 600 * MS)) == [(Kind.DROP, Reason.NO_DEPTH)]
    feed(sync, T0 + 1 * S, T=pose(), depth_hw=(120, 120))  # another aspect ratio, no depth camera_info:
    assert kinds(sync.poll(T0 + 1 * S, 0)) == [(Kind.RETRY, Reason.RETRIED)]  # waits for one to register it
    assert kinds(sync.poll(T0 + 1 * S, 600 * MS)) == [(Kind.DROP, Reason.DEPTH_ASPECT)]
    feed(sync, T0 + 2 * S, T=pose(), depth_hw=(60, 80))  # half size, same aspect: registered
    assert ready(sync.poll(T0 + 2 * S, 0)).depth == f"depth@{T0 + 2 * S}"
    feed(sync, T0 + 3 * S, T=pose(), depth=False)  # close enough (10 ms) within the slop
    sync.add_depth(T0 + 3 * S + 10 * MS, "near depth", HW)
    assert ready(sync.poll(T0 + 3 * S, 0)).depth == "near depth"


def test_depth_not_needed_is_not_waited_for():
    sync = make(needs_depth=False)
    feed(sync, T0, depth=False, T=pose())
    assert ready(sync.poll(T0, 0)).depth is None


def test_camera_info_missing_or_of_another_size():
    sync = make()
    feed(sync, T0, info=False, T=pose())
    assert kinds(sync.poll(T0, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    assert kinds(sync.poll(T0, 600 * MS)) == [(Kind.DROP, Reason.NO_CAMERA_INFO)]
    feed(sync, T0 + S, T=pose(), info_hw=(240, 320))
    assert kinds(sync.poll(T0 + S, 0)) == [(Kind.DROP, Reason.SIZE_MISMATCH)]


def _map_frames_with_own_info(sync, stamps):
    """Frames whose camera_info comes with each image (as a camera driver publishes them)."""
    for t in stamps:
        feed(sync, t, T=pose(), steady=0)
        frame = ready(sync.poll(t, 0))
        assert frame.stamp_ns == t
        sync.mapped(frame)


def test_per_image_camera_info_is_waited_for_when_it_arrives_after_the_image():
    """image and camera_info are separate topics: the image may come first. With one camera_info
    per image, it waits for its own (up to pose_wait_s) rather than take the newest, which may
    describe another size (the CI flake of test_bad_input_keeps_node_up_and_map_intact)."""
    sync = make()
    _map_frames_with_own_info(sync, [T0 + i * 100 * MS for i in range(4)])
    t = T0 + S
    sync.add_camera_info(t - 500 * MS, K, (240, 320))  # an earlier frame's, of another size
    feed(sync, t, info=False, T=pose())
    assert kinds(sync.poll(t, 0)) == [(Kind.RETRY, Reason.RETRIED)]  # not dropped_size_mismatch
    sync.add_camera_info(t, K, HW)  # its own, late
    assert ready(sync.poll(t, 10 * MS)).stamp_ns == t
    # its own never comes: after pose_wait_s the newest is taken (here: of another size)
    t2 = t + 100 * MS
    sync.add_camera_info(t2 - 50 * MS, K, (240, 320))
    feed(sync, t2, info=False, T=pose(), steady=20 * MS)
    assert kinds(sync.poll(t2, 20 * MS)) == [(Kind.RETRY, Reason.RETRIED)]
    assert kinds(sync.poll(t2, 600 * MS)) == [(Kind.DROP, Reason.SIZE_MISMATCH)]


def test_latched_or_sparse_camera_info_is_taken_at_once():
    """One latched camera_info (or one per second): images never wait for their own."""
    sync = make()
    sync.add_camera_info(T0 - 10 * S, K, HW)
    for i in range(6):
        t = T0 + i * 100 * MS
        feed(sync, t, info=False, T=pose())
        assert ready(sync.poll(t, 0)).stamp_ns == t
    sparse = make()
    for i in range(12):
        t = T0 + i * 100 * MS
        feed(sparse, t, info=i % 10 == 0, T=pose())
        assert ready(sparse.poll(t, 0)).stamp_ns == t


def test_queue_bound_drops_the_oldest():
    sync = make(queue_size=2)
    assert feed(sync, T0, T=pose()) == [] and feed(sync, T0 + MS) == []
    out = feed(sync, T0 + 2 * MS)
    assert kinds(out) == [(Kind.DROP, Reason.QUEUE_FULL)] and out[0].stamp_ns == T0  # policy all: a loss
    assert len(sync) == 2 and sync.max_queue_seen == 2


def test_queue_bound_with_policy_newest_names_why_the_oldest_left():
    sync = make(policy="newest", queue_size=1)
    feed(sync, T0, T=pose())  # complete: a newer frame supersedes it
    out = feed(sync, T0 + 100 * MS)
    assert kinds(out) == [(Kind.SKIP, Reason.SUPERSEDED)] and out[0].stamp_ns == T0
    out = feed(sync, T0 + 200 * MS)  # the one before still waits for its pose: a real loss
    assert kinds(out) == [(Kind.DROP, Reason.QUEUE_FULL)] and out[0].stamp_ns == T0 + 100 * MS
    out = feed(sync, T0 + 300 * MS, T=pose(), info_hw=(240, 320))
    assert kinds(out) == [(Kind.SKIP, Reason.SUPERSEDED)]  # T0+200 ms got its pose meanwhile
    out = feed(sync, T0 + 400 * MS, info=False)
    assert kinds(out) == [(Kind.DROP, Reason.SIZE_MISMATCH)]  # it could never have been mapped


def test_policy_all_maps_in_order_and_the_waiting_head_blocks():
    sync = make(policy="all")
    feed(sync, T0)  # no pose yet
    feed(sync, T0 + 500 * MS, T=pose(1))  # ready, but behind the head
    assert kinds(sync.poll(T0, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    sync.add_pose(T0, pose(0))
    assert ready(sync.poll(T0, 0)).stamp_ns == T0
    assert ready(sync.poll(T0, 0)).stamp_ns == T0 + 500 * MS


def test_policy_newest_skips_older_ready_frames_as_superseded():
    sync = make(policy="newest", queue_size=8)
    for i in range(3):
        feed(sync, T0 + i * 100 * MS, T=pose(i))
    d = sync.poll(T0 + 200 * MS, 0)
    assert kinds(d) == [(Kind.SKIP, Reason.SUPERSEDED), (Kind.SKIP, Reason.SUPERSEDED), (Kind.READY, None)]
    assert d[-1].frame.stamp_ns == T0 + 200 * MS and len(sync) == 0


def test_policy_newest_takes_an_older_ready_frame_while_a_newer_one_waits():
    sync = make(policy="newest")
    feed(sync, T0, T=pose(0))
    feed(sync, T0 + 100 * MS)  # its pose is not there yet
    d = sync.poll(T0 + 100 * MS, 0)
    assert kinds(d) == [(Kind.RETRY, Reason.RETRIED), (Kind.READY, None)] and d[-1].frame.stamp_ns == T0
    sync.mapped(d[-1].frame)
    sync.add_pose(T0 + 100 * MS, pose(1))
    assert ready(sync.poll(T0 + 100 * MS, 0)).stamp_ns == T0 + 100 * MS


def test_keyframes_by_translation_and_rotation():
    sync = make(keyframe_min_translation_m=0.5, keyframe_min_rotation_deg=10.0)
    feed(sync, T0, T=pose(0.0))
    sync.mapped(ready(sync.poll(T0, 0)))  # the first frame is always a keyframe
    feed(sync, T0 + S // 10, T=pose(0.1, 5.0))
    d = sync.poll(T0 + S // 10, 0)
    assert kinds(d) == [(Kind.SKIP, Reason.KEYFRAME)] and "0.100 m" in d[0].detail
    feed(sync, T0 + 2 * S // 10, T=pose(0.6))
    sync.mapped(ready(sync.poll(T0 + 2 * S // 10, 0)))  # moved far enough
    feed(sync, T0 + 3 * S // 10, T=pose(0.6, 15.0))
    ready(sync.poll(T0 + 3 * S // 10, 0))  # turned far enough
    assert rotation_angle_deg(pose(0, 0)[:3, :3], pose(0, 170)[:3, :3]) == pytest.approx(170)


def test_keyframes_off_by_default():
    sync = make()
    for i in range(3):
        feed(sync, T0 + i * MS, T=pose(0.0))
        sync.mapped(ready(sync.poll(T0 + i * MS, 0)))


def test_time_jump_back_resets_the_map_and_clears_poses():
    sync = make(time_jump_back_s=1.0, stale_after_s=100.0)
    feed(sync, T0 + 60 * S, T=pose(0))
    sync.mapped(ready(sync.poll(T0 + 60 * S, 0)))
    assert sync.add_pose(T0 + 10 * S, pose(1)) is True  # 50 s back: the pose buffer starts over
    assert len(sync.poses) == 1
    feed(sync, T0 + 10 * S)
    d = sync.poll(T0 + 10 * S, 0)
    assert kinds(d) == [(Kind.READY, Reason.TIME_JUMP)] and d[-1].frame.reset_map
    sync.mapped(d[-1].frame)
    feed(sync, T0 + 10 * S + 500 * MS, T=pose(1))  # 0.5 s later: no jump
    assert not ready(sync.poll(T0 + 11 * S, 0)).reset_map
    sync.forget_mapped()  # after ~/reset nothing refers to the old map
    feed(sync, T0, T=pose(1))
    assert not ready(sync.poll(T0, 0)).reset_map


def test_reconfigure_applies_at_run_time():
    sync = make(max_rate_hz=0.0)
    feed(sync, T0, T=pose())
    sync.mapped(ready(sync.poll(T0, 0)))
    sync.reconfigure(FrameSyncConfig(policy="all", max_rate_hz=1.0, pose_tolerance_s=0.3))
    assert sync.poses.tolerance_ns == 300 * MS
    feed(sync, T0 + 100 * MS, T=pose())
    assert kinds(sync.poll(T0 + 100 * MS, 0)) == [(Kind.SKIP, Reason.RATE)]


@pytest.mark.parametrize("field,value", [("stale_after_s", float("inf")), ("sync_slop_s", 1e300 * 1e10), ("pose_wait_s", float("nan")), ("max_rate_hz", -1.0), ("queue_size", 0), ("policy", "oldest")])
def test_config_refuses_non_finite_and_out_of_domain_values(field, value):
    with pytest.raises(ValueError, match=field):
        FrameSyncConfig(**{field: value})


def test_reason_names_are_unique_and_classified():
    values = [r.value for r in Reason]
    assert len(values) == len(set(values))
    assert {r for r in Reason if r.is_drop} == {Reason.FUTURE, Reason.STALE, Reason.QUEUE_FULL, Reason.NO_CAMERA_INFO, Reason.NO_DEPTH, Reason.NO_POSE, Reason.SIZE_MISMATCH, Reason.DEPTH_ASPECT,
                                             Reason.DEPTH_UNREGISTERED, Reason.DEPTH_NO_TRANSFORM, Reason.TF_EXTRAPOLATION, Reason.TF_UNCONNECTED, Reason.POSE_FRAME}  # fmt: skip
    assert {r for r in Reason if r.is_skip} == {Reason.RATE, Reason.SUPERSEDED, Reason.KEYFRAME}


K_DEPTH = np.array([[35.0, 0, 31.5], [0, 35.0, 23.5], [0, 0, 1]])  # 64x48 depth, its own (wider) view
T_COLOR_DEPTH = np.array([[1.0, 0, 0, -0.025], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def feed_own_depth(sync: FrameSync, stamp: int, *, depth_frame="depth_optical", depth_info=True, depth_hw=(48, 64)) -> None:
    """Colour in ``color_optical`` (HW, K), depth at its own size and K in ``depth_frame``."""
    sync.add_camera_info(stamp, K, HW)
    sync.add_depth(stamp, f"depth@{stamp}", depth_hw, frame_id=depth_frame)
    if depth_info:
        sync.add_depth_camera_info(stamp, K_DEPTH, (48, 64))
    sync.add_pose(stamp, pose())
    sync.add_image(stamp, f"image@{stamp}", HW, 0, frame_id="color_optical")


def test_depth_in_its_own_frame_is_registered_with_the_transform_or_dropped_with_the_reason():
    calls = []

    def lookup(target, source, stamp_ns):
        calls.append((target, source, stamp_ns))
        if source == "nowhere":
            raise TfError(TF_UNCONNECTED, "'nowhere' is not in the tree")
        return T_COLOR_DEPTH

    sync = FrameSync(FrameSyncConfig(policy="all"), interpolate=interpolate_pose, depth_transform=lookup)
    feed_own_depth(sync, T0)
    fr = ready(sync.poll(T0, 0))
    assert fr.needs_registration and np.array_equal(fr.T_color_depth, T_COLOR_DEPTH) and np.array_equal(fr.depth_K, K_DEPTH)
    assert calls == [("color_optical", "depth_optical", T0)]
    feed_own_depth(sync, T0 + S, depth_frame="color_optical")  # same frame, own K: registered with the identity
    fr = ready(sync.poll(T0 + S, 0))
    assert np.array_equal(fr.T_color_depth, np.eye(4)) and len(calls) == 1
    feed_own_depth(sync, T0 + 2 * S, depth_frame="nowhere")  # no transform: waits, then drops with the reason
    assert kinds(sync.poll(T0 + 2 * S, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    d = sync.poll(T0 + 2 * S, 600 * MS)
    assert kinds(d) == [(Kind.DROP, Reason.DEPTH_NO_TRANSFORM)] and "nowhere" in d[0].detail
    no_tf = FrameSync(FrameSyncConfig(policy="all"), interpolate=interpolate_pose)  # no TF at all: dropped at once
    feed_own_depth(no_tf, T0)
    assert kinds(no_tf.poll(T0, 0)) == [(Kind.DROP, Reason.DEPTH_NO_TRANSFORM)]


def test_aligned_depth_takes_the_old_path_and_the_modes_off_and_require_aligned():
    sync = make()
    feed(sync, T0, T=pose(), depth_hw=(60, 80))
    sync.add_depth_camera_info(T0, K / 2 + np.diag([0, 0, 0.5]), (60, 80))  # the colour K scaled: aligned
    fr = ready(sync.poll(T0, 0))
    assert not fr.needs_registration and fr.register_depth("as is", (1, 1)) == "as is"
    strict = make(depth_registration="require_aligned")
    feed_own_depth(strict, T0, depth_frame="color_optical")
    assert kinds(strict.poll(T0, 0)) == [(Kind.DROP, Reason.DEPTH_UNREGISTERED)]
    off = make(depth_registration="off")  # as before registration: the aspect decides
    feed_own_depth(off, T0, depth_hw=(48, 70))
    assert kinds(off.poll(T0, 0)) == [(Kind.DROP, Reason.DEPTH_ASPECT)]
    bad = make()
    feed_own_depth(bad, T0, depth_frame="color_optical", depth_hw=(60, 80))  # depth camera_info of another size
    assert kinds(bad.poll(T0, 0)) == [(Kind.DROP, Reason.SIZE_MISMATCH)]
    # a depth whose own camera_info is late waits for it rather than take an older one of another size
    sync.add_depth(T0 + S, "depth 60x80", (60, 80), frame_id="color_optical")
    sync.add_camera_info(T0 + S, K, HW)
    sync.add_pose(T0 + S, pose())
    sync.add_image(T0 + S, "image", HW, 0, frame_id="color_optical")
    sync.add_depth_camera_info(T0, K_DEPTH, (48, 64))  # (the older one, another size)
    assert kinds(sync.poll(T0 + S, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    sync.add_depth_camera_info(T0 + S, K / 2 + np.diag([0, 0, 0.5]), (60, 80))
    assert not ready(sync.poll(T0 + S, 0)).needs_registration
    with pytest.raises(InputError, match="depth_registration"):
        FrameSyncConfig(depth_registration="maybe")


def test_depth_of_a_per_image_stream_waits_for_its_own_camera_info_of_the_same_size():
    """After a bag of another camera, the newest depth camera_info can have this depth's size and
    other intrinsics: a depth of a per-image stream waits for its own (as a colour image does),
    and takes the newest only after pose_wait_s or when the stream is latched."""
    sync = FrameSync(FrameSyncConfig(policy="all"), interpolate=interpolate_pose, depth_transform=lambda *_: T_COLOR_DEPTH)
    for i in range(4):  # one depth camera_info per depth image
        feed_own_depth(sync, T0 + i * S)
        sync.mapped(ready(sync.poll(T0 + i * S, 0)))
    other_K = K_DEPTH * np.array([[1.2], [1.2], [1.0]])  # another camera's, same 64x48
    t = T0 + 100 * S
    feed_own_depth(sync, t, depth_info=False)
    assert kinds(sync.poll(t, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    sync.add_depth_camera_info(t, other_K, (48, 64))  # its own arrives
    assert np.array_equal(ready(sync.poll(t, 10 * MS)).depth_K, other_K)
    feed_own_depth(sync, t + S, depth_info=False)  # its own never comes: the newest, after the wait
    assert kinds(sync.poll(t + S, 0)) == [(Kind.RETRY, Reason.RETRIED)]
    assert np.array_equal(ready(sync.poll(t + S, 600 * MS)).depth_K, other_K)
    latched = FrameSync(FrameSyncConfig(policy="all"), interpolate=interpolate_pose, depth_transform=lambda *_: T_COLOR_DEPTH)
    latched.add_depth_camera_info(T0 - 10 * S, K_DEPTH, (48, 64))  # once, long before
    for i in range(5):  # no depth of a latched stream waits
        feed_own_depth(latched, T0 + i * S, depth_info=False)
        latched.mapped(ready(latched.poll(T0 + i * S, 0)))


def test_registered_frame_depth_lands_in_the_colour_view():
    sync = make()
    feed_own_depth(sync, T0, depth_frame="color_optical")
    fr = ready(sync.poll(T0, 0))
    out = fr.register_depth(np.full((48, 64), 2.0, dtype=np.float32), (60, 80))
    assert out.shape == (60, 80) and out.dtype == np.float32
    # the depth camera sees a slightly wider view than the colour one: every colour pixel is covered
    assert np.all(out == 2.0)


def test_tgsformer_run_decides_with_the_same_policy_and_names(tmp_path):
    """``tgsformer run`` goes through FrameSync: a rate limit skips frames under the node's name."""
    import torch

    from bags.convert import convert_sequence
    from bags.run import offline_sync_config, run_bag
    from tgsformer_core.data.synthetic import generate_dataset
    from tgsformer_core.models.config import load_preset
    from tgsformer_core.models.tgsformer import TGSFormer
    from tgsformer_core.runtime.pipeline import MappingPipeline

    generate_dataset(tmp_path / "d", 0, 1, frames_per_scene=3, image_hw=(120, 160), seed=5, workers=1, progress=False)
    pkl = sorted((tmp_path / "d" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    convert_sequence(pkl, tmp_path / "bag", fps=5.0, progress=False)
    torch.manual_seed(0)
    pipeline = MappingPipeline(TGSFormer(load_preset("tiny")).eval())
    cfg = offline_sync_config(needs_depth=True)
    assert cfg.policy == "all" and cfg.max_rate_hz == 0
    cfg.max_rate_hz = 1.0  # 5 fps bag: the 2nd and 3rd frame are within 1 s of the first
    rep = run_bag(tmp_path / "bag", pipeline=pipeline, progress=False, sync_config=cfg)
    assert rep.frames == 1 and rep.skipped == {Reason.RATE.value: 2}
