"""Pose buffer lookups (exact, interpolated, retry, too old, gap) and mapper parameter checks."""

import dataclasses

import numpy as np
import pytest

from msg_conversions.poses import interpolate_pose
from tgsformer_ros.params import MapperConfig, check_value
from tgsformer_ros.pose_buffer import Lookup, PoseBuffer, nearest_within


def pose(x: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[0, 3] = x
    return T


MS = 1_000_000


def test_lookup_cases():
    buf = PoseBuffer(max_age_ns=10_000 * MS, tolerance_ns=100 * MS)
    assert buf.lookup(0).status is Lookup.RETRY  # empty: poses may still come
    buf.add(1000 * MS, pose(0, 0))
    buf.add(1100 * MS, pose(1, 0.2))
    r = buf.lookup(1000 * MS)
    assert r.status is Lookup.OK and np.allclose(r.T_world_cam, pose(0, 0))
    r = buf.lookup(1050 * MS)
    assert r.status is Lookup.OK
    np.testing.assert_allclose(r.T_world_cam, interpolate_pose(pose(0, 0), 1000 * MS, pose(1, 0.2), 1100 * MS, 1050 * MS))
    np.testing.assert_allclose(r.T_world_cam[0, 3], 0.5)
    assert buf.lookup(1150 * MS).status is Lookup.RETRY  # newer than every pose
    assert buf.lookup(850 * MS).status is Lookup.TOO_OLD
    assert buf.lookup(950 * MS).status is Lookup.OK  # within tolerance of the oldest
    buf.add(2000 * MS, pose(2, 0))
    assert buf.lookup(1500 * MS).status is Lookup.GAP  # bracketing poses 900 ms apart
    assert buf.lookup(1150 * MS).status is Lookup.OK  # nearest within tolerance
    assert nearest_within(buf, 2050 * MS) is not None and nearest_within(buf, 2500 * MS) is None


def test_out_of_order_and_age_limit():
    buf = PoseBuffer(max_age_ns=650 * MS, tolerance_ns=100 * MS)
    for t in (300, 100, 200):
        buf.add(t * MS, pose(t / 100, 0))
    assert len(buf) == 3 and buf.newest_ns == 300 * MS
    buf.add(900 * MS, pose(9, 0))
    assert len(buf) == 2  # 100 and 200 fell out of the 650 ms window


def test_every_field_has_help_and_valid_default():
    cfg = MapperConfig()
    cfg.validate()
    for f in dataclasses.fields(MapperConfig):
        assert f.metadata["help"], f.name
        assert check_value(f.name, getattr(cfg, f.name)) is None


@pytest.mark.parametrize(
    "name,value,reason",
    [("pose_type", "Pose", "must be one of"), ("queue_size", 0, r"integer in \[1, 1000\]"), ("min_confidence", 2.0, r"\[0, 1\]"), ("max_rate_hz", "fast", "expected float"), ("bogus", 1, "unknown")],
)
def test_invalid_values_have_reasons(name, value, reason):
    import re

    err = check_value(name, value)
    assert err is not None and re.search(reason, err), err


def test_shipped_params_yaml_matches_the_dataclass():
    """config/mapper.yaml lists every parameter, with values the validator accepts."""
    from pathlib import Path

    import yaml

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "mapper.yaml").read_text())
    params = data["mapper"]["ros__parameters"]
    assert set(params) == {f.name for f in dataclasses.fields(MapperConfig)}
    for k, v in params.items():
        assert check_value(k, v) is None, (k, v)
    from tgsformer_ros.params import defaults_yaml

    # the shipped file is exactly what the dataclass generates (help, ranges, defaults)
    assert (Path(__file__).resolve().parents[1] / "config" / "mapper.yaml").read_text() == defaults_yaml()
