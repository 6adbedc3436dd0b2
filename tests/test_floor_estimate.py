"""The floor estimate (tgsformer_core/geometry/floor.py) on ray-cast rooms with a known floor.

The rooms are planes, cast analytically: a floor at ``z_floor``, an optional table top (a
horizontal rectangle) and a wall, seen by a pinhole camera at a given height and pitch, with
the axial noise of a stereo camera. The world is shifted by ``z_floor`` so that a floor at 0 is
not what makes the test pass.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tgsformer_core.geometry.floor import FloorEstimator

H, W = 240, 320
K = np.array([[277.0, 0.0, 160.0], [0.0, 277.0, 120.0], [0.0, 0.0, 1.0]])


def camera(z_cam: float, pitch_down_deg: float, yaw_deg: float = 0.0, x: float = 0.0, y: float = 0.0) -> np.ndarray:
    """``[4, 4]`` optical frame (x right, y down, z forward) -> world (z up), looking along +y at yaw 0."""
    p, yaw = math.radians(pitch_down_deg), math.radians(yaw_deg)
    fwd = np.array([math.sin(yaw) * math.cos(p), math.cos(yaw) * math.cos(p), -math.sin(p)])
    right = np.array([math.cos(yaw), -math.sin(yaw), 0.0])
    down = np.cross(fwd, right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, fwd], 1)
    T[:3, 3] = [x, y, z_cam]
    return T


def cast(T: np.ndarray, z_floor: float, table: tuple[float, float, float] | None = None, wall_y: float = 4.0, noise_seed: int | None = 0) -> np.ndarray:
    """``[H, W]`` depth (metres, 0 = no return) of the room; ``table = (z_top, y_near, y_far)``
    (a top spanning every x). A stereo camera's noise: sigma = 1 mm + 0.08 px z^2 / (383 px x 5 cm)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    d_world = rays_cam @ T[:3, :3].T
    o = T[:3, 3]
    best = np.full((H, W), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_floor - o[2]) / d_world[..., 2]
        best = np.where(t > 0, np.minimum(best, t), best)
        t = (wall_y - o[1]) / d_world[..., 1]
        z_hit = o[2] + t * d_world[..., 2]
        best = np.where((t > 0) & (z_hit >= z_floor) & (z_hit <= z_floor + 2.6), np.minimum(best, t), best)
        if table is not None:
            z_top, y0, y1 = table
            t = (z_top - o[2]) / d_world[..., 2]
            y_hit = o[1] + t * d_world[..., 1]
            best = np.where((t > 0) & (y_hit >= y0) & (y_hit <= y1), np.minimum(best, t), best)
    depth = np.where(np.isfinite(best) & (best < 10.0), best, 0.0)  # t is the optical-axis depth (ray z = 1)
    if noise_seed is not None:
        g = np.random.default_rng(noise_seed)
        sigma = 0.001 + 0.08 * depth**2 / (383.0 * 0.05)
        depth = np.where(depth > 0, depth + sigma * g.standard_normal(depth.shape), 0.0)
    return depth.astype(np.float32)


def feed(est: FloorEstimator, depth: np.ndarray, T: np.ndarray) -> float | None:
    return est.add(torch.from_numpy(depth), torch.from_numpy(K).float(), torch.from_numpy(T).float())


@pytest.mark.parametrize("z_floor", [0.0, 1.3, -0.45, 12.07])
def test_floor_seen_from_a_robot_camera_is_found(z_floor):
    est = FloorEstimator()
    for i, (h, pitch) in enumerate([(1.2, 20.0), (1.2, 25.0), (0.45, 10.0)]):
        z = feed(est, cast(camera(z_floor + h, pitch, yaw_deg=10 * i), z_floor, noise_seed=i), camera(z_floor + h, pitch, yaw_deg=10 * i))
        assert z is not None, f"frame {i}: no estimate although the floor fills half the image"
        assert abs(z - z_floor) <= 0.01 + 1e-9, (z, z_floor)
    assert est.z_m == z
    assert round(z / 0.01) * 0.01 == pytest.approx(z)  # rounded to 1 cm: no frame-to-frame jitter


def test_a_table_top_is_not_taken_for_the_floor_and_the_floor_wins_when_seen():
    """A level camera 1.27 m above the floor sees a table top at 0.73 m filling the lower image
    and, past it, the wall down to the floor: the table (most of the up-facing surface) has
    surfaces below it, so it is no floor; looking down at the floor later finds the floor."""
    z_floor = 0.5
    est = FloorEstimator()
    T = camera(z_floor + 1.27, 0.0)
    for i in range(4):
        z = feed(est, cast(T, z_floor, table=(z_floor + 0.73, 0.3, 2.8), noise_seed=i), T)
        assert z is None or abs(z - z_floor) <= 0.01, z
    T_down = camera(z_floor + 1.27, 35.0, x=1.0, y=-1.0)
    for i in range(2):
        z = feed(est, cast(T_down, z_floor, noise_seed=10 + i), T_down)
    assert z is not None and abs(z - z_floor) <= 0.01, z


def test_no_up_facing_surface_no_estimate():
    est = FloorEstimator()
    T_up = camera(1.2, -30.0)  # looking up at the wall: nothing below the camera faces up
    assert feed(est, cast(T_up, 0.0, wall_y=2.0), T_up) is None
    nan = np.full((H, W), np.nan, np.float32)
    assert feed(est, nan, camera(1.2, 20.0)) is None
    assert feed(est, np.zeros((H, W), np.float32), camera(1.2, 20.0)) is None
    assert est.z_m is None and est.n_up == 0 and est.frames == 3


def test_reset_forgets_the_floor():
    est = FloorEstimator()
    T = camera(1.2, 25.0)
    assert feed(est, cast(T, 0.0), T) == pytest.approx(0.0, abs=0.011)
    est.reset()
    assert est.z_m is None and est.n_up == 0 and est.frames == 0
    T2 = camera(3.2, 25.0)
    assert feed(est, cast(T2, 2.0), T2) == pytest.approx(2.0, abs=0.011)


def _pipeline_frame(pipe, T: np.ndarray, z_floor: float, seed: int):
    rgb = np.random.default_rng(seed).integers(0, 255, (H, W, 3), dtype=np.uint8)
    return pipe.make_frame(rgb, K, T, cast(T, z_floor, noise_seed=seed))


def test_pipeline_uses_the_estimate_once_found_and_the_configured_floor_before_and_without():
    """``MappingPipeline`` (what the node and ``tgsformer run`` drive): the lifter reads the
    configured floor until the estimate exists, then the estimate; ``estimate_floor=False`` keeps
    the configured one; ``reset`` returns to it; a model without geometric input never estimates."""
    from tgsformer_core.models.checkpoint import load_checkpoint, shipped_checkpoint
    from tgsformer_core.models.config import apply_overrides
    from tgsformer_core.models.tgsformer import TGSFormer
    from tgsformer_core.runtime.pipeline import MappingPipeline

    model, cfg = load_checkpoint(shipped_checkpoint(), device="cpu")
    assert cfg.lifter.geometric_input  # the shipped model reads heights above the floor
    z_floor = 1.3  # the world origin 1.3 m above the floor (e.g. an odometry frame at the camera)
    pipe = MappingPipeline(model)  # estimates by default, as the node and `tgsformer run` do
    pipe.floor_z_m = 0.0
    assert (pipe.floor_z_m, pipe.floor_source) == (0.0, "configured")
    T_up = camera(z_floor + 1.2, -30.0)  # no floor in view: the configured floor stays
    res = pipe.process(_pipeline_frame(pipe, T_up, z_floor, 0))
    assert (pipe.floor_z_m, pipe.floor_source) == (0.0, "configured") and "floor" in res.timings_ms
    T = camera(z_floor + 1.2, 25.0)
    pipe.process(_pipeline_frame(pipe, T, z_floor, 1))
    assert pipe.floor_source == "estimated" and abs(pipe.floor_z_m - z_floor) <= 0.01
    assert pipe.cfg.lifter.floor_z_m == pipe.floor_z_m  # what the lifter reads
    pipe.floor_z_m = 0.2  # a new configured value does not override an estimate
    assert abs(pipe.floor_z_m - z_floor) <= 0.01
    pipe.reset()
    assert (pipe.floor_z_m, pipe.floor_source) == (0.2, "configured")
    pipe.configure_floor_estimation(False)
    pipe.process(_pipeline_frame(pipe, T, z_floor, 2))
    assert (pipe.floor_z_m, pipe.floor_source, pipe.floor_estimator) == (0.2, "configured", None)

    plain = TGSFormer(apply_overrides(cfg, {"lifter.geometric_input": False}), load_pretrained=False)
    pipe2 = MappingPipeline(plain, estimate_floor=True)
    assert pipe2.floor_estimator is None  # nothing reads the floor: no estimate, no cost
