"""Smooth hand-held-like camera paths through a synthetic room.

The camera walks a smooth curve through free floor space (away from walls, furniture footprints
and the room's voids) at a height drawn from a band (hand-held 1.2-1.6 m like ScanNet, a robot
lower), yawing to look around the room. Its pitch follows one of :data:`PITCH_MODES` per scene
(looking down like a ScanNet capture, level like a robot's forward camera, or up so the ceiling
and wall cupboards are seen) plus a slow sweep. Poses are ``T_world_cam`` (OpenCV optical frame ->
world).
"""

from __future__ import annotations

import numpy as np

from tgsformer_core.data._camera import look_rotation, pose_matrix
from tgsformer_core.data._scene import Room
from tgsformer_core.errors import InputError

PITCH_MODES: dict[str, tuple[float, float]] = {
    "down": (0.15, 0.5),
    "level": (-0.1, 0.12),
    "up": (-0.45, -0.12),
    "steep_down": (0.5, 0.85),
    "steep_up": (-0.7, -0.4),
}
"""Per-scene base pitch ranges (radians, positive = looking down) of each mode (``steep_*``: world v3)."""


class _FreeMap:
    def __init__(self, room: Room, clearance_m: float, wall_margin_m: float, cell_m: float = 0.05) -> None:
        self.lo = room.lo[:2]
        self.cell = cell_m
        n = np.ceil((room.hi[:2] - room.lo[:2]) / cell_m).astype(int)
        cx = self.lo[0] + cell_m * (np.arange(n[0]) + 0.5)
        cy = self.lo[1] + cell_m * (np.arange(n[1]) + 0.5)
        X, Y = np.meshgrid(cx, cy, indexing="ij")
        free = (X > room.lo[0] + wall_margin_m) & (X < room.hi[0] - wall_margin_m)
        free &= (Y > room.lo[1] + wall_margin_m) & (Y < room.hi[1] - wall_margin_m)
        for x0, y0, x1, y1 in room.footprints():
            free &= ~((X > x0 - clearance_m) & (X < x1 + clearance_m) & (Y > y0 - clearance_m) & (Y < y1 + clearance_m))
        self.free = free
        self.X, self.Y = X, Y

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """``xy: [N, 2]`` world points -> ``[N] bool``."""
        idx = np.floor((np.asarray(xy).reshape(-1, 2) - self.lo) / self.cell).astype(int)
        ok = (idx >= 0).all(-1) & (idx < np.array(self.free.shape)).all(-1)
        out = np.zeros(idx.shape[0], dtype=bool)
        out[ok] = self.free[idx[ok, 0], idx[ok, 1]]
        return out

    def sample(self, rng: np.random.Generator) -> np.ndarray | None:
        cand = np.argwhere(self.free)
        if len(cand) == 0:
            return None
        i, j = cand[int(rng.integers(len(cand)))]
        return np.array([self.X[i, j], self.Y[i, j]]) + rng.uniform(-0.5, 0.5, 2) * self.cell


def _catmull_rom(points: np.ndarray, n: int) -> np.ndarray:
    P = np.concatenate([points[:1], points, points[-1:]], 0)
    segs = len(points) - 1
    s = np.linspace(0, segs, n)
    k = np.minimum(s.astype(int), segs - 1)
    u = (s - k)[:, None]
    p0, p1, p2, p3 = P[k], P[k + 1], P[k + 2], P[k + 3]
    return 0.5 * (2 * p1 + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3)


def _resample_arclength(path: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return np.repeat(path[:1], n, 0)
    q = np.linspace(0, s[-1], n)
    return np.stack([np.interp(q, s, path[:, a]) for a in range(path.shape[1])], axis=1)


def _path(room: Room, rng: np.random.Generator, n_frames: int) -> np.ndarray:
    for clearance, margin in ((0.35, 0.5), (0.2, 0.4), (0.05, 0.3), (0.0, 0.15)):
        fm = _FreeMap(room, clearance, margin)
        for _ in range(40):
            start = fm.sample(rng)
            if start is None:
                break
            pts = [start]
            for _ in range(int(rng.integers(2, 4))):
                for _ in range(20):
                    ang = rng.uniform(0, 2 * np.pi)
                    step = rng.uniform(0.8, 2.0)
                    nxt = pts[-1] + step * np.array([np.cos(ang), np.sin(ang)])
                    line = pts[-1] + np.linspace(0, 1, 40)[:, None] * (nxt - pts[-1])
                    if fm.is_free(line).all():
                        pts.append(nxt)
                        break
            if len(pts) < 2:
                continue
            way = np.array(pts)
            dense = _catmull_rom(way, 400)
            if not fm.is_free(dense).all():
                dense = _resample_arclength(way, 400)  # straight segments were checked free
            return _resample_arclength(dense, n_frames)
        start = fm.sample(rng)
        if start is not None:
            return np.repeat(start[None], n_frames, 0)  # a crowded room: look around on the spot
    return np.repeat(((room.lo[:2] + room.hi[:2]) / 2)[None], n_frames, 0)


def camera_trajectory(
    room: Room,
    n_frames: int,
    rng: np.random.Generator,
    height_m: tuple[float, float] = (1.2, 1.6),
    pitch_modes: tuple[str, ...] = ("down",),
    pitch_mode_weights: tuple[float, ...] | None = None,
    roll_rad: float = 0.0,
) -> list[np.ndarray]:
    """``n_frames`` smooth ``[4, 4]`` float64 ``T_world_cam`` poses inside ``room``.

    ``pitch_modes`` (keys of :data:`PITCH_MODES`) are drawn per scene with ``pitch_mode_weights``
    (uniform if None); the default ``("down",)`` is the original ScanNet-like capture.
    ``roll_rad > 0`` (world v3) adds a per-scene roll offset drawn from ``[-roll_rad, roll_rad]``
    and a sway of up to ``roll_rad / 2`` (a tilted mount, a hand-held camera); 0 keeps the v2
    path draw for draw (a 0.02 rad sway only)."""
    for m in pitch_modes:
        if m not in PITCH_MODES:
            raise InputError(f"pitch_modes: expected names from {sorted(PITCH_MODES)}, got {m!r}")
    if n_frames < 1:
        raise InputError(f"n_frames: expected >= 1, got {n_frames}")
    xy = _path(room, rng, n_frames)
    s = np.linspace(0.0, 1.0, n_frames)
    centre = (room.lo[:2] + room.hi[:2]) / 2
    radius = 0.3 * min(room.hi[0] - room.lo[0], room.hi[1] - room.lo[1])
    a0, sweep = rng.uniform(0, 2 * np.pi), rng.choice([-1, 1]) * rng.uniform(1.0, 3.0)
    targets = centre + radius * np.stack([np.cos(a0 + sweep * s), np.sin(a0 + sweep * s)], axis=1)
    yaw = np.zeros(n_frames)
    prev = float(np.arctan2(*(targets[0] - xy[0])[::-1]))
    for i in range(n_frames):
        d = targets[i] - xy[i]
        want = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 0.5 else prev
        delta = (want - prev + np.pi) % (2 * np.pi) - np.pi
        prev = prev + float(np.clip(delta, -0.3, 0.3)) if i > 0 else want
        yaw[i] = prev
    yaw += rng.uniform(0.2, 0.6) * np.sin(2 * np.pi * rng.uniform(0.5, 1.5) * s + rng.uniform(0, 2 * np.pi))
    if tuple(pitch_modes) == ("down",):  # the original capture, kept draw for draw
        pitch = rng.uniform(0.15, 0.45) + 0.06 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0) * s + rng.uniform(0, 2 * np.pi))
    else:
        w = np.ones(len(pitch_modes)) if pitch_mode_weights is None else np.asarray(pitch_mode_weights, dtype=np.float64)
        mode = pitch_modes[int(rng.choice(len(pitch_modes), p=w / w.sum()))]
        amp = rng.uniform(0.05, 0.25)
        pitch = rng.uniform(*PITCH_MODES[mode]) + amp * np.sin(2 * np.pi * rng.uniform(0.3, 1.0) * s + rng.uniform(0, 2 * np.pi))
    roll = 0.02 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0) * s + rng.uniform(0, 2 * np.pi))
    h = rng.uniform(*height_m) + 0.04 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0) * s + rng.uniform(0, 2 * np.pi))
    h = np.clip(h, 0.3, room.hi[2] - 0.3)
    if roll_rad > 0:
        roll = (
            roll + rng.uniform(-roll_rad, roll_rad) + rng.uniform(0, roll_rad / 2) * np.sin(2 * np.pi * rng.uniform(0.3, 1.5) * s + rng.uniform(0, 2 * np.pi))
        )
    return [pose_matrix(look_rotation(yaw[i], pitch[i], roll[i]), np.array([xy[i, 0], xy[i, 1], h[i]])) for i in range(n_frames)]
