"""Depth registration: a depth image in its own camera -> depth seen from the colour camera.

What ``depth_image_proc/register`` does, in one function used by ``tgsformer convert
--register-depth``, ``tgsformer run`` and the node. Frames: ``depth_m`` is in the depth optical
frame, ``T_color_depth [4, 4]`` maps depth optical coordinates to colour optical coordinates
(REP-103, metres), the output is in the colour optical frame (z forward: the output value is the
colour camera's z, the depth convention the model uses).

The rule (the C kernel ``native/depth_register.c``, the vectorised numpy path and the brute-force
:func:`register_depth_reference` implement it identically):

- each valid depth pixel ``(x, y)`` (finite, ``> 0``) is the surface patch at depth ``z`` seen
  through its pixel: its centre ray and its four corner rays ``(x +- 0.5, y +- 0.5)`` (undistorted
  with the depth camera's ``plumb_bob`` coefficients when given) are scaled by ``z``, moved into the
  colour frame and projected with ``K_color``;
- the target pixels whose centres lie in ``[u0, u1) x [v0, v1)``, the box of the four projected
  corners, plus the pixel nearest the projected centre, take the centre's colour-frame depth; a
  box wider or taller than ``max_footprint_px`` is cut to that size around the centre (a point
  almost in the colour camera's plane);
- the nearest surface wins (z-buffer); a pixel nothing projects to stays 0 (invalid). Holes
  uncovered by the baseline (disocclusions) are not filled.

The footprint is what makes registering 640x480 depth into 1296x968 colour dense (each depth
pixel covers about 2x2 colour pixels) without inventing depth: a pixel is only written by a
depth sample whose own pixel area covers it. Into a smaller image (the model's 320x240) the boxes
are under a pixel and the nearest-centre rule alone applies. The colour camera is taken as a
pinhole (rectified), as everywhere else in the model.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from tgsformer_core.checks import check_image_hw as _check_hw
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.conventions import scale_intrinsics

__all__ = [
    "MAX_FOOTPRINT_PX",
    "depth_is_aligned",
    "register_depth",
    "register_depth_reference",
    "register_depth_to_image",
    "undistorted_rays",
]

MAX_FOOTPRINT_PX = 16
"""Largest side (pixels) of the target box one depth pixel may cover."""
MIN_Z_M = 1e-3
"""Points closer than this to the colour camera's plane (or behind it) are not projected."""
_UNDISTORT_ITERS = 20


def _check_K(K, name: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{name}: expected [3, 3] finite intrinsics with fx, fy > 0, got {np.asarray(K).tolist()}")
    return K


def _check_dist(dist) -> np.ndarray | None:
    if dist is None:
        return None
    d = np.asarray(dist, dtype=np.float64).reshape(-1)
    if d.size == 0 or not np.any(d):
        return None
    if d.size not in (4, 5) or not np.isfinite(d).all():
        raise InputError(f"dist_depth: expected plumb_bob coefficients (k1, k2, p1, p2[, k3]), got {d.tolist()}")
    return np.concatenate([d, np.zeros(5 - d.size)])


def _check_T(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"T_color_depth: expected a finite [4, 4] transform, got shape {list(T.shape)}")
    return T


def _undistort(xd: np.ndarray, yd: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised distorted ``(xd, yd)`` -> undistorted ``(x, y)`` (plumb_bob, fixed-point iteration)."""
    k1, k2, p1, p2, k3 = d
    x, y = xd.copy(), yd.copy()
    for _ in range(_UNDISTORT_ITERS):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y


@functools.lru_cache(maxsize=8)
def _rays_cached(K_bytes: bytes, d_bytes: bytes, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    d = np.frombuffer(d_bytes, dtype=np.float64) if d_bytes else None
    H, W = hw
    out = []
    for xs, ys in ((np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64)), (np.arange(W + 1) - 0.5, np.arange(H + 1) - 0.5)):
        u, v = np.meshgrid(xs, ys)
        yn = (v - K[1, 2]) / K[1, 1]
        xn = (u - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        if d is not None:
            xn, yn = _undistort(xn, yn, d)
        rays = np.ascontiguousarray(np.stack([xn, yn], axis=-1))
        rays.setflags(write=False)
        out.append(rays)
    return out[0], out[1]


def undistorted_rays(
    K_depth: np.ndarray,  # [3, 3]
    depth_hw: tuple[int, int],
    dist_depth: Sequence[float] | None = None,  # plumb_bob (k1, k2, p1, p2[, k3]) or None
) -> tuple[np.ndarray, np.ndarray]:
    """``(centres [H, W, 2], corners [H+1, W+1, 2])`` float64 normalised rays (``z = 1``) of the
    depth pixels' centres and corners, undistorted; cached per (K, distortion, size), read-only."""
    K = _check_K(K_depth, "K_depth")
    d = _check_dist(dist_depth)
    return _rays_cached(K.tobytes(), b"" if d is None else d.tobytes(), _check_hw(depth_hw, "depth_hw"))


def _prepare(depth_m, K_depth, T_color_depth, K_color, color_hw, dist_depth):
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise InputError(f"depth_m: expected [H, W] metres, got shape {list(depth.shape)}")
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    rays, corners = undistorted_rays(K_depth, depth.shape, dist_depth)
    return depth, rays, corners, _check_T(T_color_depth), _check_K(K_color, "K_color"), _check_hw(color_hw, "color_hw")


def register_depth(
    depth_m: np.ndarray,  # [Hd, Wd] float32 metres in the depth optical frame; 0 / NaN invalid
    K_depth: np.ndarray,  # [3, 3] intrinsics of depth_m
    T_color_depth: np.ndarray,  # [4, 4] depth optical -> colour optical (metres)
    K_color: np.ndarray,  # [3, 3] intrinsics of the target image (size color_hw)
    color_hw: tuple[int, int],
    dist_depth: Sequence[float] | None = None,  # plumb_bob (k1, k2, p1, p2[, k3]); None / zeros: none
    *,
    max_footprint_px: int = MAX_FOOTPRINT_PX,
    native: bool | None = None,
) -> np.ndarray:
    """``[Hc, Wc] float32`` metres: ``depth_m`` seen from the colour camera (see the module doc).

    ``native``: None = the C kernel when it builds, else the numpy path; True / False force one
    (True raises ``RuntimeError`` without a compiler)."""
    depth, rays, corners, T, Kc, (Hc, Wc) = _prepare(depth_m, K_depth, T_color_depth, K_color, color_hw, dist_depth)
    if native is not False:
        from tgsformer_core.geometry import native as _native

        fn = _native.depth_register_kernel()
        if fn is not None:
            out = np.empty((Hc, Wc), dtype=np.float32)
            R = np.ascontiguousarray(T[:3, :3])
            t = np.ascontiguousarray(T[:3, 3])
            fn(depth.shape[0], depth.shape[1], depth.ctypes.data, rays.ctypes.data, corners.ctypes.data, R.ctypes.data, t.ctypes.data,
               Kc[0, 0], Kc[0, 1], Kc[0, 2], Kc[1, 1], Kc[1, 2], Hc, Wc, int(max_footprint_px), MIN_Z_M, out.ctypes.data)  # fmt: skip
            return out
        if native:
            raise RuntimeError(f"native depth registration unavailable: {_native.native_status().get('depth_register')}")
    return _register_numpy(depth, rays, corners, T, Kc, (Hc, Wc), int(max_footprint_px))


def _project(T: np.ndarray, K: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray):
    """Points ``z * (x, y, 1)`` of the depth frame -> ``(u, v, z_color)`` in the colour image."""
    R, t = T[:3, :3], T[:3, 3]
    X = R[0, 0] * x * z + R[0, 1] * y * z + R[0, 2] * z + t[0]
    Y = R[1, 0] * x * z + R[1, 1] * y * z + R[1, 2] * z + t[1]
    Z = R[2, 0] * x * z + R[2, 1] * y * z + R[2, 2] * z + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (K[0, 0] * X + K[0, 1] * Y) / Z + K[0, 2], (K[1, 1] * Y) / Z + K[1, 2], Z


def _spans(lo: np.ndarray, hi: np.ndarray, c: np.ndarray, max_fp: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Inclusive integer pixel ranges ``[a, b]`` of the footprint rule along one axis."""
    a = np.ceil(lo).astype(np.int64)
    b = np.ceil(hi).astype(np.int64) - 1
    ic = np.floor(c + 0.5).astype(np.int64)
    a, b = np.minimum(a, ic), np.maximum(b, ic)
    wide = b - a + 1 > max_fp
    a = np.where(wide, ic - max_fp // 2, a)
    b = np.where(wide, a + max_fp - 1, b)
    return np.maximum(a, 0), np.minimum(b, n - 1)


def _register_numpy(depth, rays, corners, T, Kc, color_hw, max_fp) -> np.ndarray:
    """The vectorised numpy path: footprints enumerated by offset, z-buffer by one stable sort."""
    Hc, Wc = color_hw
    Hd, Wd = depth.shape
    out = np.zeros(Hc * Wc, dtype=np.float32)
    z = depth.astype(np.float64).reshape(-1)
    valid = np.isfinite(z) & (z > 0)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return out.reshape(Hc, Wc)
    z = z[idx]
    r = rays.reshape(-1, 2)[idx]
    uc, vc, zc = _project(T, Kc, r[:, 0], r[:, 1], z)
    ok = zc > MIN_Z_M
    ys, xs = np.divmod(idx, Wd)
    us, vs = [], []
    for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)):
        q = corners[ys + dy, xs + dx]
        u, v, zq = _project(T, Kc, q[:, 0], q[:, 1], z)
        ok &= zq > MIN_Z_M
        us.append(u)
        vs.append(v)
    us, vs = np.stack(us), np.stack(vs)
    sel = np.flatnonzero(ok)
    a, b = _spans(us.min(0)[sel], us.max(0)[sel], uc[sel], max_fp, Wc)
    c, d = _spans(vs.min(0)[sel], vs.max(0)[sel], vc[sel], max_fp, Hc)
    zf = zc[sel].astype(np.float32)
    keep = (a <= b) & (c <= d)
    a, b, c, d, zf = a[keep], b[keep], c[keep], d[keep], zf[keep]
    if zf.size == 0:
        return out.reshape(Hc, Wc)
    lin_parts, z_parts = [], []
    for oy in range(int((d - c).max()) + 1):
        for ox in range(int((b - a).max()) + 1):
            m = (c + oy <= d) & (a + ox <= b)
            lin_parts.append((c[m] + oy) * Wc + (a[m] + ox))
            z_parts.append(zf[m])
    lin = np.concatenate(lin_parts)
    zz = np.concatenate(z_parts)
    order = np.lexsort((zz, lin))  # by pixel, then nearest first
    lin, zz = lin[order], zz[order]
    first = np.ones(lin.size, dtype=bool)
    first[1:] = lin[1:] != lin[:-1]
    out[lin[first]] = zz[first]
    return out.reshape(Hc, Wc)


def register_depth_reference(
    depth_m: np.ndarray,
    K_depth: np.ndarray,
    T_color_depth: np.ndarray,
    K_color: np.ndarray,
    color_hw: tuple[int, int],
    dist_depth: Sequence[float] | None = None,
    *,
    max_footprint_px: int = MAX_FOOTPRINT_PX,
) -> np.ndarray:
    """The brute force of :func:`register_depth` (for tests, never for speed): one depth pixel at
    a time in a Python loop, the footprint rule of the module docstring written out literally."""
    depth, rays, corners, T, Kc, (Hc, Wc) = _prepare(depth_m, K_depth, T_color_depth, K_color, color_hw, dist_depth)
    out = np.full((Hc, Wc), np.inf, dtype=np.float32)
    R, t = T[:3, :3], T[:3, 3]

    def proj(ray, z):
        p = R @ (z * np.array([ray[0], ray[1], 1.0])) + t
        return (Kc[0, 0] * p[0] + Kc[0, 1] * p[1]) / p[2] + Kc[0, 2], Kc[1, 1] * p[1] / p[2] + Kc[1, 2], p[2]

    def span(lo, hi, c, n):
        a, b, ic = int(np.ceil(lo)), int(np.ceil(hi)) - 1, int(np.floor(c + 0.5))
        a, b = min(a, ic), max(b, ic)
        if b - a + 1 > max_footprint_px:
            a = ic - max_footprint_px // 2
            b = a + max_footprint_px - 1
        return range(max(a, 0), min(b, n - 1) + 1)

    for y in range(depth.shape[0]):
        for x in range(depth.shape[1]):
            z = float(depth[y, x])
            if not (np.isfinite(z) and z > 0):
                continue
            uc, vc, zc = proj(rays[y, x], z)
            pts = [proj(corners[y + dy, x + dx], z) for dy in (0, 1) for dx in (0, 1)]
            if zc <= MIN_Z_M or any(p[2] <= MIN_Z_M for p in pts):
                continue
            us, vs = [p[0] for p in pts], [p[1] for p in pts]
            for j in span(min(vs), max(vs), vc, Hc):
                for i in span(min(us), max(us), uc, Wc):
                    out[j, i] = min(out[j, i], np.float32(zc))
    out[np.isinf(out)] = 0.0
    return out


def register_depth_to_image(
    depth_m: np.ndarray,  # [Hd, Wd] float32 metres, depth optical frame
    K_depth: np.ndarray,  # [3, 3]
    T_color_depth: np.ndarray,  # [4, 4] depth optical -> colour optical
    K_color: np.ndarray,  # [3, 3] of the colour image of size color_hw
    color_hw: tuple[int, int],
    out_hw: tuple[int, int] | None = None,
    dist_depth: Sequence[float] | None = None,
) -> np.ndarray:
    """:func:`register_depth` into the colour view at ``out_hw`` (default ``color_hw``; the model's
    input size in ``tgsformer run`` and the node): ``K_color`` is scaled to it (plain scaling, as
    the pipeline resizes the colour image), so the result has the colour image's field of view."""
    color_hw = _check_hw(color_hw, "color_hw")
    out_hw = color_hw if out_hw is None else _check_hw(out_hw, "out_hw")
    K = scale_intrinsics(_check_K(K_color, "K_color"), color_hw, out_hw)
    return register_depth(depth_m, K_depth, T_color_depth, K, out_hw, dist_depth)


def depth_is_aligned(
    K_color: np.ndarray,  # [3, 3] of the colour image
    color_hw: tuple[int, int],
    K_depth: np.ndarray,  # [3, 3] of the depth image
    depth_hw: tuple[int, int],
    dist_depth: Sequence[float] | None = None,
    *,
    rel_tol: float = 5e-3,
    px_tol: float = 1.0,
) -> bool:
    """Whether a depth image in the colour image's own frame is already registered to it: the
    same aspect and ``K_depth`` equal to ``K_color`` scaled to the depth size (focal lengths within
    ``rel_tol``, principal point within ``px_tol`` depth pixels: the two scaling conventions differ
    by half a pixel), no distortion. Then depth is only resized, as before registration existed."""
    Kc = scale_intrinsics(_check_K(K_color, "K_color"), _check_hw(color_hw, "color_hw"), _check_hw(depth_hw, "depth_hw"))
    Kd = _check_K(K_depth, "K_depth")
    if _check_dist(dist_depth) is not None:
        return False
    Hc, Wc = color_hw
    Hd, Wd = depth_hw
    if Hd * Wc != Wd * Hc:
        return False
    focal = all(abs(Kd[i, i] - Kc[i, i]) <= rel_tol * Kc[i, i] for i in (0, 1))
    centre = all(abs(Kd[i, 2] - Kc[i, 2]) <= px_tol for i in (0, 1))
    return bool(focal and centre and abs(Kd[0, 1] - Kc[0, 1]) <= rel_tol * Kc[0, 0])
