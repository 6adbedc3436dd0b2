"""The node's health without DDS: the diagnostics window (OK / WARN / ERROR / STALE, not latched,
cleared by ~/reset), rate-limited problem logs with one severity per call site, the worker's
failure policy and its watchdog, and parameter validation (ranges, ints for floats, inf)."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

from tgsformer_ros.diagnostics import ERROR, OK, STALE, WARN, Health, ProblemLog, diagnostic_array
from tgsformer_ros.params import MapperConfig, check_value, coerce, descriptor_for
from tgsformer_ros.worker import Worker


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture()
def clock():
    return FakeClock()


def test_level_comes_from_the_window_not_latched(clock):
    h = Health(window_s=10.0, input_timeout_s=5.0, clock=clock)
    assert h.report().level == STALE  # no image yet
    h.received("image", "camera_color_optical_frame")
    h.processed(10.0, 5.0)
    r = h.report()
    assert r.level == OK and r.values["hardware_id"] == "camera_color_optical_frame"
    h.count("dropped_stale")
    r = h.report()
    assert r.level == WARN and "dropped_stale 1" in r.message and r.values["frames_dropped"] == 1
    clock.t += 4.0
    h.received("image")
    assert h.report().level == WARN  # still inside the window
    clock.t += 7.0  # the drop is 11 s old now
    h.received("image")
    r = h.report()
    assert r.level == OK, r.message
    assert r.values["dropped_stale"] == 1  # the cumulative counter stays


def test_skips_and_retries_never_warn(clock):
    h = Health(clock=clock)
    h.received("image")
    for kind in ("skipped_rate", "skipped_superseded", "skipped_keyframe", "retried", "time_jump_resets", "resets"):
        h.count(kind)
    r = h.report()
    assert r.level == OK, r.message
    assert r.values["frames_skipped"] == 3 and r.values["frames_dropped"] == 0
    assert r.values["dropped_over_rate"] == 1  # the 0.1 name of skipped_rate stays readable


def test_stale_when_inputs_stop(clock):
    h = Health(window_s=10.0, input_timeout_s=5.0, clock=clock)
    h.received("image")
    h.processed(1.0, 1.0)
    clock.t += 6.0
    r = h.report()
    assert r.level == STALE and "no image for 6.0 s" in r.message


def test_reset_clears_the_window(clock):
    h = Health(clock=clock)
    h.received("image")
    h.count("bad_image_encoding")
    assert h.report().level == WARN
    h.reset_window()
    assert h.report().level == OK


def test_errors_without_progress_and_a_dead_worker_are_error(clock):
    h = Health(window_s=10.0, clock=clock)
    h.received("image")
    h.count("frame_errors")
    assert h.report().level == ERROR  # failing and nothing mapped
    h.processed(1.0, 1.0)
    assert h.report().level == WARN  # failing sometimes, still mapping
    h.worker_state(alive=False)
    assert h.report().level == ERROR and not h.report().values["worker_alive"]
    h.worker_state(alive=True, restarted=True)
    r = h.report()
    assert r.level == ERROR and r.values["worker_restarts"] == 1 and "restarted" in r.message
    clock.t += 11.0
    h.received("image")
    assert h.report().level == OK


def test_received_per_input_and_counters_under_concurrency(clock):
    h = Health(clock=clock)

    def hammer(kind):
        for _ in range(2000):
            h.received(kind)
            h.count("dropped_queue_full")

    threads = [threading.Thread(target=hammer, args=(k,)) for k in ("image", "depth", "camera_info", "pose")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    v = h.report().values
    assert [v[f"received_{k}"] for k in ("image", "depth", "camera_info", "pose")] == [2000] * 4
    assert v["dropped_queue_full"] == 8000 and v["frames_received"] == 2000


def test_diagnostic_array_carries_level_and_hardware_id(clock):
    from builtin_interfaces.msg import Time

    h = Health(clock=clock)
    h.received("image", "cam_optical")
    h.count("dropped_no_pose")
    arr = diagnostic_array(h.report({"queue": 2}), "/mapper: mapping", Time())
    st = arr.status[0]
    assert st.level == bytes([WARN]) and st.hardware_id == "cam_optical"
    vals = {kv.key: kv.value for kv in st.values}
    assert vals["dropped_no_pose"] == "1" and vals["queue"] == "2" and "hardware_id" not in vals


class RecordingLogger:
    """Mimics rclpy's rule: one call site (here: one method) may use one severity only."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, msg: str) -> None:
        self.lines.append(("warning", msg))

    def error(self, msg: str) -> None:
        self.lines.append(("error", msg))


def test_problem_log_is_rate_limited_per_kind(clock):
    log = RecordingLogger()
    p = ProblemLog(log, period_s=10.0, clock=clock)
    for _ in range(5):
        p.warning("dropped_stale", "old image")
    p.error("frame_errors", "boom")
    assert [s for s, _ in log.lines] == ["warning", "error"]
    assert "counted as 'dropped_stale'" in log.lines[0][1]
    clock.t += 10.0
    p.warning("dropped_stale", "old image")
    assert "4 more since the last report" in log.lines[-1][1]


def test_problem_log_with_real_rclpy_logger_mixes_severities_without_error():
    """rclpy raises 'Logger severity cannot be changed between calls' when one call site uses two
    severities: warning and error of different kinds must both go through."""
    from rclpy.logging import get_logger

    p = ProblemLog(get_logger("test_node_health"), period_s=0.0)
    for _ in range(3):
        p.warning("bad_image_encoding", "yuv422")
        p.error("frame_errors", "failed")


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the thread death is the point
def test_worker_survives_exceptions_and_the_watchdog_restarts_a_dead_thread():
    errors: list[BaseException] = []
    calls = {"n": 0}

    class Fatal(BaseException):
        pass

    def step() -> bool:
        calls["n"] += 1
        if calls["n"] <= 3:
            raise RuntimeError(f"bad frame {calls['n']}")
        if calls["n"] == 5:
            raise Fatal()  # not an Exception: the thread dies
        return calls["n"] < 8

    w = Worker(step, errors.append, idle_wait_s=0.001)
    w.start()
    deadline = time.monotonic() + 5
    while w.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [str(e) for e in errors] == ["bad frame 1", "bad frame 2", "bad frame 3"]
    assert not w.alive and calls["n"] == 5
    assert w.check() is True and w.restarts == 1  # the watchdog brings it back
    while calls["n"] < 10 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert w.alive and calls["n"] >= 10
    assert w.stop(timeout_s=5) and w.check() is False  # a stopped worker is not restarted


# ---------------------------------------------------------------------------- parameters


def test_every_numeric_parameter_has_a_finite_range_in_its_descriptor():
    for f in dataclasses.fields(MapperConfig):
        d = descriptor_for(f)
        assert d.description == f.metadata["help"]
        if isinstance(f.default, bool) or not isinstance(f.default, (int, float)):
            assert not d.floating_point_range and not d.integer_range, f.name
            continue
        rng = d.floating_point_range if isinstance(f.default, float) else d.integer_range
        assert len(rng) == 1, f.name
        lo, hi = rng[0].from_value, rng[0].to_value
        assert float("-inf") < lo <= f.default <= hi < float("inf"), f.name
        assert check_value(f.name, lo) is None and check_value(f.name, hi) is None


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(MapperConfig) if type(f.default) is float])
@pytest.mark.parametrize("bad", [float("inf"), float("-inf"), float("nan"), 1e300])
def test_float_parameters_refuse_inf_nan_and_huge_with_a_reason(name, bad):
    err = check_value(name, bad)
    assert err is not None and ("finite" in err or "in [" in err), err


def test_ints_are_accepted_for_float_parameters():
    assert check_value("max_rate_hz", 5) is None and coerce("max_rate_hz", 5) == 5.0 and isinstance(coerce("max_rate_hz", 5), float)
    assert check_value("queue_size", 4.0) is not None  # but not a float for an int
    assert check_value("publish_markers", 1) is not None  # nor an int for a bool
    assert check_value("queue_size", True) is not None


def test_out_of_range_values_have_reasons():
    assert "in [1, 1000]" in check_value("queue_size", 100_000)
    assert "in [0, 1]" in check_value("min_confidence", -0.1)
    assert "must be one of newest, all" in check_value("frame_policy", "oldest")
    assert "in [0.001, 86400]" in check_value("stale_after_s", 0.0)
