"""Online estimate of the floor's height in the world frame from posed depth frames.

A model with the lifter's geometric input (issue 24) reads every lifted pixel's height above
``floor_z_m``. A world frame whose origin is not on the floor (a handheld camera's start pose,
an odometry frame at the camera, ScanNet's reconstruction frame) shifts every height the model
sees: with the floor 1.3 m off, the shipped model's val8 embodied mIoU fell from 40.82 to 31.51
(0.3 m off: 38.85 / 37.47). Gravity is world -z everywhere in this stack, so the floor can be
found: it is the lowest horizontal surface that faces up and carries a good share of all the
up-facing surface seen so far (table tops, seats and beds face up too, but lie higher).

Per frame: every :data:`STRIDE_PX`-th pixel of the depth image, back-projected to the world; a
world normal per sample from its neighbours :data:`NORMAL_STEP` samples away (central
differences over 16 pixels: a stereo camera's depth noise makes 2-pixel normals useless on a
floor 3 m away); the world z of every valid sample in one histogram and of the up-facing ones
(normal within :data:`UP_TOLERANCE_DEG` of +z) in another (:data:`BIN_M` bins, accumulated over
frames). A floor candidate is a bin whose up-facing count summed with its two neighbours reaches
:data:`MIN_SHARE` of the up-facing samples so far and :data:`MIN_POINTS`, with at most
:data:`MAX_BELOW_SHARE` of all valid samples (and :data:`MAX_BELOW_RATIO` of its own count) more
than :data:`BELOW_MARGIN_M` below it (nothing solid lies under a floor; under a table top lie the
floor and the walls). The estimate is the lowest candidate: the mean z of the 4 bins centred on
its densest pair of bins, rounded to :data:`ROUND_M` (the model's inputs do not jitter from
frame to frame). None until a candidate
exists: a camera that never sees the floor keeps the configured one. One floor per estimator: a
map that spans storeys keeps the lowest floor seen (reset it per storey).
"""

from __future__ import annotations

import numpy as np
from torch import Tensor

STRIDE_PX = 4
"""Pixel step of the sample grid (a 240 x 320 frame: 60 x 80 samples)."""
NORMAL_STEP = 2
"""Normals from the samples this many grid steps away on each side (16 pixels apart)."""
EDGE_RATIO = 0.1
"""A neighbour whose depth differs by more than this share per grid step is across an edge."""
UP_TOLERANCE_DEG = 20.0
"""A sample faces up when its world normal is within this angle of +z."""
BIN_M = 0.02
"""Histogram bin width (metres of world z)."""
MIN_SHARE = 0.10
"""A floor candidate (3 bins) holds at least this share of the up-facing samples so far."""
MIN_POINTS = 300
"""... and at least this many of them."""
MAX_BELOW_SHARE = 0.02
"""At most this share of all valid samples lies more than BELOW_MARGIN_M under a floor ..."""
MAX_BELOW_RATIO = 0.05
"""... and at most this many per up-facing sample of the floor candidate (a camera looking
straight ahead sees little below a table top, but far more than depth noise puts under a floor)."""
BELOW_MARGIN_M = 0.10
ROUND_M = 0.01
"""The estimate is rounded to this (metres)."""


class FloorEstimator:
    """Accumulates up-facing depth samples of posed frames; :attr:`z_m` is the floor estimate."""

    def __init__(self, min_depth_m: float = 0.1, max_depth_m: float = 10.0) -> None:
        self.min_depth_m, self.max_depth_m = float(min_depth_m), float(max_depth_m)
        self._up_counts: dict[int, int] = {}
        self._up_sums: dict[int, float] = {}
        self._all_counts: dict[int, int] = {}
        self.n_up = 0
        """Up-facing samples accumulated so far."""
        self.n_valid = 0
        """Valid samples (any normal) accumulated so far."""
        self.frames = 0
        self._z: float | None = None

    def reset(self) -> None:
        """Forget every sample (a new map)."""
        self.__init__(self.min_depth_m, self.max_depth_m)

    @property
    def z_m(self) -> float | None:
        """World z of the floor (metres, rounded to :data:`ROUND_M`), or None without enough evidence."""
        return self._z

    def add(
        self,
        depth_m: Tensor,  # [H, W] metres, 0 / NaN invalid
        K: Tensor,  # [3, 3] intrinsics of depth_m's pixel grid
        T_world_cam: Tensor,  # [4, 4] camera optical frame -> world (z up)
    ) -> float | None:
        """Add one frame's samples; returns the new :attr:`z_m`."""
        d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64)[STRIDE_PX // 2 :: STRIDE_PX, STRIDE_PX // 2 :: STRIDE_PX], nan=0.0, posinf=0.0, neginf=0.0)
        h, w = d.shape
        v, u = np.meshgrid(np.arange(h) * STRIDE_PX + STRIDE_PX // 2, np.arange(w) * STRIDE_PX + STRIDE_PX // 2, indexing="ij")
        Kn, T = np.asarray(K, dtype=np.float64), np.asarray(T_world_cam, dtype=np.float64)
        cam = np.stack([(u - Kn[0, 2]) / Kn[0, 0] * d, (v - Kn[1, 2]) / Kn[1, 1] * d, d], -1)  # [h, w, 3]
        world = cam @ T[:3, :3].T + T[:3, 3]
        ok = (d >= self.min_depth_m) & (d <= self.max_depth_m)
        k = NORMAL_STEP
        rows, cols = slice(k, h - k), slice(k, w - k)
        c = (rows, cols)  # samples with all four neighbours inside the grid
        right, left, below, above = (rows, slice(2 * k, w)), (rows, slice(0, w - 2 * k)), (slice(2 * k, h), cols), (slice(0, h - 2 * k), cols)
        dc = d[c]
        good = ok[c].copy()
        for sl in (right, left, below, above):
            good &= ok[sl] & (np.abs(d[sl] - dc) <= EDGE_RATIO * k * dc)
        n = np.cross(world[right] - world[left], world[below] - world[above])
        norm = np.linalg.norm(n, axis=-1)
        good &= norm > 1e-12
        up = good & (np.abs(n[..., 2]) >= np.cos(np.radians(UP_TOLERANCE_DEG)) * np.maximum(norm, 1e-12))
        z_c = world[c][..., 2]
        # a horizontal surface below the camera faces up, one above it (a ceiling) faces down
        up &= z_c < T[2, 3]
        self.frames += 1
        self._accumulate(self._all_counts, None, world[..., 2][ok])
        z_up = z_c[up]
        self._accumulate(self._up_counts, self._up_sums, z_up)
        self.n_valid += int(ok.sum())
        self.n_up += int(z_up.size)
        self._z = self._estimate()
        return self._z

    @staticmethod
    def _accumulate(counts: dict[int, int], sums: dict[int, float] | None, z: np.ndarray) -> None:
        if not z.size:
            return
        keys, inverse, n = np.unique(np.floor(z / BIN_M).astype(np.int64), return_inverse=True, return_counts=True)
        s = np.bincount(inverse, weights=z) if sums is not None else None
        for i, key in enumerate(keys.tolist()):
            counts[key] = counts.get(key, 0) + int(n[i])
            if sums is not None:
                sums[key] = sums.get(key, 0.0) + float(s[i])

    def _estimate(self) -> float | None:
        up = self._up_counts
        need = max(MIN_POINTS, MIN_SHARE * self.n_up)
        margin = int(round(BELOW_MARGIN_M / BIN_M))
        all_keys = sorted(self._all_counts)
        below, j = 0, 0  # running count of all valid samples in bins < key - margin
        for key in sorted(up):
            while j < len(all_keys) and all_keys[j] < key - margin:
                below += self._all_counts[all_keys[j]]
                j += 1
            n = sum(up.get(i, 0) for i in (key - 1, key, key + 1))
            if n < need:
                continue
            if below > min(MAX_BELOW_SHARE * self.n_valid, MAX_BELOW_RATIO * n):
                return None  # a large up-facing surface with surfaces below it: a table, not the floor
            # the first qualifying window is on the rising flank of the floor's peak; the peak is
            # the densest adjacent pair of bins up to 3 bins above, and the mean is taken over the
            # 4 bins centred on that pair's boundary (symmetric about a floor on a bin edge)
            pair = max(range(key - 1, key + 3), key=lambda i: up.get(i, 0) + up.get(i + 1, 0))
            window = range(pair - 1, pair + 3)
            mean = sum(self._up_sums.get(i, 0.0) for i in window) / sum(up.get(i, 0) for i in window)
            return round(round(mean / ROUND_M) * ROUND_M, 6) + 0.0  # + 0.0: no -0.0
        return None
