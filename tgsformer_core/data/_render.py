"""Vectorised numpy ray casting of a :class:`~._scene.Room`: RGB, metric depth, per-pixel labels.

Each pixel's ray is ``d = R_world_cam @ ((u - cx) / fx, (v - cy) / fy, 1)``, so the ray parameter
``t`` of a hit *is* its camera z-depth (the ScanNet depth convention). The room shell (floor,
ceiling, walls, windows) is one slab exit per ray; furniture boxes are slab-tested only on the
pixels of their projected bounding rectangle (near-plane clipped) and kept with a z-buffer.
Shading is Lambertian with 1-3 point lights and an ambient term, a per-room white balance, a
per-frame auto-exposure with jitter and lens vignetting; textures are procedural per box.
Depth artefacts follow an active-stereo RGB-D camera (Intel RealSense D4xx-like, see
:class:`DepthModel`): axial noise whose standard deviation grows with ``z^2``, millimetre
quantisation, missing returns (0) at grazing angles, on depth edges (holes), in the IR shadow
beside foreground objects (the second imager cannot see there), on window panes, out of range and
as sparse speckle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tgsformer_core.data._scene import (
    CEILING,
    FLOOR,
    PATTERN_CHECKER,
    PATTERN_GRAIN,
    PATTERN_NOISE,
    PATTERN_STRIPES,
    PATTERN_TILES,
    WALL,
    WINDOW,
    Room,
)

NEAR_M: float = 0.05


@dataclass
class DepthModel:
    """Sensor artefacts of the rendered depth (defaults: an Intel RealSense D435-like camera).

    Axial noise of a stereo depth camera: a disparity error of ``subpixel`` pixels at focal length
    ``sensor_focal_px`` and baseline ``baseline_m`` gives a depth error
    ``sigma(z) = noise_base_m + subpixel * z^2 / (sensor_focal_px * baseline_m)``
    (0.08 px, 380 px at 640 x 480, 50 mm: 1.7 cm at 2 m, 6.7 cm at 4 m, within the D435's
    "< 2 % at 2 m"). The noise is in the sensor's own pixels, so it does not depend on the
    rendered resolution; the IR shadow (a geometric band beside foreground objects, ``baseline_m``
    wide in the scene) is computed in rendered pixels.
    """

    max_range_m: float = 8.0
    """Returns beyond this are missing (0)."""
    min_range_m: float = 0.2
    noise_base_m: float = 0.001
    """Depth-independent part of the noise std (metres)."""
    subpixel: float = 0.08
    """Disparity noise of the stereo matcher (pixels, RealSense: 0.05-0.1)."""
    sensor_focal_px: float = 380.0
    """Depth imager focal length (pixels) the disparity noise refers to."""
    baseline_m: float = 0.05
    """Stereo baseline (metres): sets both the z^2 noise and the IR-shadow width."""
    ir_shadow: bool = True
    """Drop the pixels the second imager cannot see (left of foreground objects)."""
    grazing_cos: float = 0.2
    """Below this ``|cos(angle)|`` between ray and surface normal, returns start to drop."""
    edge_drop_prob: float = 0.7
    """Probability that a pixel on a depth discontinuity is missing."""
    speckle_prob: float = 0.001
    """Probability that any pixel is missing."""

    def noise_std_m(self, z_m: np.ndarray) -> np.ndarray:
        """Axial noise standard deviation (metres) at depth ``z_m`` (metres)."""
        z = np.asarray(z_m, dtype=np.float64)
        return self.noise_base_m + self.subpixel * z**2 / (self.sensor_focal_px * self.baseline_m)


@dataclass
class RenderOutput:
    rgb: np.ndarray  # [H, W, 3] uint8
    depth_m: np.ndarray  # [H, W] float32 metres, millimetre-quantised, 0 = missing
    depth_clean_m: np.ndarray  # [H, W] float32 noise-free z-depth of the first surface
    label: np.ndarray  # [H, W] uint8 label of the first surface


def ray_directions(K: np.ndarray, R_world_cam: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """``[H, W, 3]`` float32 world ray directions with camera z component 1 (t = z-depth)."""
    H, W = image_hw
    u = (np.arange(W, dtype=np.float64) - K[0, 2]) / K[0, 0]
    v = (np.arange(H, dtype=np.float64) - K[1, 2]) / K[1, 1]
    d_cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=-1)
    return (d_cam @ R_world_cam.T).astype(np.float32)


def _safe_inv(x: np.ndarray) -> np.ndarray:
    return 1.0 / np.where(np.abs(x) < 1e-9, np.float32(1e-9), x)


def _pattern(kind: int, scale: float, phase: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Mix weight in ``[0, 1]`` of ``color_b`` for face coordinates ``u, v`` (metres)."""
    if kind == PATTERN_CHECKER:
        return ((np.floor(u / scale + phase[0]) + np.floor(v / scale + phase[1])) % 2).astype(np.float32)
    if kind == PATTERN_STRIPES:
        return (np.sin(2 * np.pi * u / scale + phase[0]) > 0.3).astype(np.float32)
    if kind == PATTERN_TILES:  # square tiles with dark grout lines
        fu = (u / scale + phase[0]) % 1.0
        fv = (v / scale + phase[1]) % 1.0
        return ((np.minimum(fu, 1 - fu) < 0.04) | (np.minimum(fv, 1 - fv) < 0.04)).astype(np.float32)
    if kind == PATTERN_GRAIN:  # wood-like grain: wavy bands along u
        w = np.sin(2 * np.pi * (v / (0.15 * scale) + 0.6 * np.sin(2 * np.pi * u / scale + phase[0])) + phase[1])
        return np.clip(0.5 + 0.45 * w, 0.0, 1.0).astype(np.float32)
    if kind == PATTERN_NOISE:
        n = (
            np.sin(2 * np.pi * u / scale + phase[0]) * np.sin(2 * np.pi * v / (0.7 * scale) + phase[1])
            + 0.5 * np.sin(2 * np.pi * (u + v) / (0.37 * scale) + 2 * phase[0])
            + 0.25 * np.sin(2 * np.pi * (u - 1.3 * v) / (0.19 * scale) + 3 * phase[1])
        )
        return np.clip(0.5 + 0.3 * n, 0.0, 1.0).astype(np.float32)
    return np.zeros_like(u, dtype=np.float32)


def _box_rect(room: Room, b: int, R_cw: np.ndarray, t_cw: np.ndarray, K: np.ndarray, image_hw) -> tuple[int, int, int, int] | None:
    """Pixel rectangle ``(v0, v1, u0, u1)`` covering box ``b``'s projection, or None if unseen."""
    H, W = image_hw
    pc = (room.boxes.corners(b) - t_cw) @ R_cw  # camera coordinates (R_cw = R_world_cam)
    z = pc[:, 2]
    if (z <= NEAR_M).all():
        return None
    pts = [pc[z > NEAR_M]]
    if (z <= NEAR_M).any():  # clip the 12 edges against the near plane
        for i in range(8):
            for bit in (1, 2, 4):
                j = i ^ bit
                if j > i and (z[i] > NEAR_M) != (z[j] > NEAR_M):
                    a = (NEAR_M - z[i]) / (z[j] - z[i])
                    pts.append((pc[i] + a * (pc[j] - pc[i]))[None])
    p = np.concatenate(pts, 0)
    u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
    v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
    u0, u1 = int(np.floor(u.min())) - 1, int(np.ceil(u.max())) + 2
    v0, v1 = int(np.floor(v.min())) - 1, int(np.ceil(v.max())) + 2
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, W), min(v1, H)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def cast(room: Room, T_world_cam: np.ndarray, K: np.ndarray, image_hw: tuple[int, int]):
    """First-hit buffers: ``(t [H, W], box_id [H, W] (-1 shell), normal [H, W, 3], point [H, W, 3],
    label [H, W] uint8, shell_face [H, W] int8, dirs [H, W, 3])``."""
    H, W = image_hw
    R = T_world_cam[:3, :3]
    o = T_world_cam[:3, 3].astype(np.float64)
    D = ray_directions(K, R, image_hw)

    # shell: exit of the interior box along each ray
    t_axes = np.empty((H, W, 3), dtype=np.float32)
    for a in range(3):
        d = D[..., a]
        inv = _safe_inv(d)
        t_axes[..., a] = np.where(d > 0, (room.hi[a] - o[a]) * inv, (room.lo[a] - o[a]) * inv)
    t_axes[t_axes < 0] = np.inf
    axis = np.argmin(t_axes, axis=-1)
    t = np.take_along_axis(t_axes, axis[..., None], -1)[..., 0]
    positive = np.take_along_axis(D, axis[..., None], -1)[..., 0] > 0
    shell_face = (2 * axis + positive).astype(np.int8)  # 0 x-lo,1 x-hi,2 y-lo,3 y-hi,4 floor,5 ceiling
    box_id = np.full((H, W), -1, dtype=np.int32)

    rects: dict[int, tuple[int, int, int, int]] = {}
    bx = room.boxes
    for b in range(len(bx)):
        rect = _box_rect(room, b, R, o, K, image_hw)
        if rect is None:
            continue
        v0, v1, u0, u1 = rect
        Dr = D[v0:v1, u0:u1]
        c, s = np.cos(bx.yaw[b]), np.sin(bx.yaw[b])
        ox = o - bx.center[b]
        ol = np.array([c * ox[0] + s * ox[1], -s * ox[0] + c * ox[1], ox[2]], dtype=np.float32)
        dl = (c * Dr[..., 0] + s * Dr[..., 1], -s * Dr[..., 0] + c * Dr[..., 1], Dr[..., 2])
        tn = np.full(Dr.shape[:2], -np.inf, dtype=np.float32)
        tf = np.full(Dr.shape[:2], np.inf, dtype=np.float32)
        for a in range(3):
            inv = _safe_inv(dl[a])
            t1 = (-bx.half[b, a] - ol[a]) * inv
            t2 = (bx.half[b, a] - ol[a]) * inv
            tn = np.maximum(tn, np.minimum(t1, t2))
            tf = np.minimum(tf, np.maximum(t1, t2))
        hit = (tn <= tf) & (tn > NEAR_M)
        tr = t[v0:v1, u0:u1]
        closer = hit & (tn < tr)
        if closer.any():
            tr[closer] = tn[closer]
            box_id[v0:v1, u0:u1][closer] = b
            rects[b] = rect

    point = o[None, None, :].astype(np.float32) + t[..., None] * D
    normal = np.zeros((H, W, 3), dtype=np.float32)
    label = np.zeros((H, W), dtype=np.uint8)

    shell = box_id < 0
    ax = axis[shell]
    n_sh = np.zeros((ax.shape[0], 3), dtype=np.float32)
    n_sh[np.arange(ax.shape[0]), ax] = np.where(positive[shell], -1.0, 1.0)
    normal[shell] = n_sh
    face = shell_face[shell]
    lab = np.where(face == 4, FLOOR, np.where(face == 5, CEILING, WALL)).astype(np.uint8)
    ps = point[shell]
    for w in room.windows:
        along = ps[:, 1] if w.wall in (0, 1) else ps[:, 0]
        inside = (face == w.wall) & (along >= w.a0) & (along <= w.a1) & (ps[:, 2] >= w.z0) & (ps[:, 2] <= w.z1)
        lab[inside] = WINDOW
    label[shell] = lab

    for b, (v0, v1, u0, u1) in rects.items():
        m = box_id[v0:v1, u0:u1] == b
        p = point[v0:v1, u0:u1][m].astype(np.float64) - bx.center[b]
        c, s = np.cos(bx.yaw[b]), np.sin(bx.yaw[b])
        q = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)
        a = np.argmax(np.abs(q) / bx.half[b], axis=1)
        sgn = np.sign(q[np.arange(q.shape[0]), a])
        nl = np.zeros_like(q)
        nl[np.arange(q.shape[0]), a] = sgn
        nw = np.stack([c * nl[:, 0] - s * nl[:, 1], s * nl[:, 0] + c * nl[:, 1], nl[:, 2]], axis=1)
        normal[v0:v1, u0:u1][m] = nw
        label[v0:v1, u0:u1][m] = bx.label[b]
    return t, box_id, normal, point, label, shell_face, D, rects


def _shade(room: Room, t, box_id, normal, point, label, shell_face, D, rects, rng: np.random.Generator) -> np.ndarray:
    H, W = t.shape
    albedo = np.zeros((H, W, 3), dtype=np.float32)
    shell = box_id < 0
    # shell textures
    for style, faces in ((room.floor_style, (4,)), (room.ceiling_style, (5,)), (room.wall_style, (0, 1, 2, 3))):
        m = shell & np.isin(shell_face, faces)
        if not m.any():
            continue
        p = point[m]
        f = shell_face[m]
        if faces[0] >= 4:
            u, v = p[:, 0], p[:, 1]
        else:
            u = np.where(f <= 1, p[:, 1], p[:, 0])
            v = p[:, 2]
        w = _pattern(style.pattern, style.pattern_scale, style.phase, u, v)[:, None]
        albedo[m] = (1 - w) * style.color_a + w * style.color_b
    bx = room.boxes
    for b, (v0, v1, u0, u1) in rects.items():
        m = box_id[v0:v1, u0:u1] == b
        if not m.any():
            continue
        p = point[v0:v1, u0:u1][m].astype(np.float64) - bx.center[b]
        c, s = np.cos(bx.yaw[b]), np.sin(bx.yaw[b])
        q = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)
        a = np.argmax(np.abs(q) / bx.half[b], axis=1)
        u = np.where(a == 0, q[:, 1], q[:, 0])
        v = np.where(a == 2, q[:, 1], q[:, 2])
        w = _pattern(int(bx.pattern[b]), float(bx.pattern_scale[b]), bx.phase[b], u, v)[:, None]
        albedo[v0:v1, u0:u1][m] = (1 - w) * bx.color_a[b] + w * bx.color_b[b]

    lights = room.light_positions if room.light_positions is not None else room.light_pos[None]
    gains = room.light_gains if room.light_gains is not None else np.array([room.light_gain])
    direct = np.zeros((H, W), dtype=np.float32)
    for lp, g in zip(lights, gains):
        to_light = lp[None, None, :].astype(np.float32) - point
        dist2 = (to_light**2).sum(-1)
        lam = np.clip((normal * to_light).sum(-1) / np.sqrt(np.maximum(dist2, 1e-6)), 0.0, 1.0)
        direct += np.float32(g) * lam / (1.0 + 0.08 * dist2)
    irradiance = room.ambient + (1 - room.ambient) * direct
    rgb = albedo * irradiance[..., None] * np.asarray(room.tint, dtype=np.float32)
    ks = np.zeros((H, W), dtype=np.float32)
    shin = np.ones((H, W), dtype=np.float32)
    for b, (v0, v1, u0, u1) in rects.items():
        if bx.specular[b] > 0:
            m = box_id[v0:v1, u0:u1] == b
            ks[v0:v1, u0:u1][m] = bx.specular[b]
            shin[v0:v1, u0:u1][m] = bx.shininess[b]
    if ks.any():  # Blinn-Phong highlights of glossy boxes (world v3; v2 boxes are matte)
        sm = ks > 0
        n_s, p_s = normal[sm], point[sm]
        to_cam = -D[sm] / np.linalg.norm(D[sm], axis=-1, keepdims=True)
        spec = np.zeros(n_s.shape[0], dtype=np.float32)
        for lp, g in zip(lights, gains):
            tl = lp[None, :].astype(np.float32) - p_s
            d2 = (tl**2).sum(-1)
            h = tl / np.sqrt(np.maximum(d2, 1e-6))[:, None] + to_cam
            h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-6)
            spec += np.float32(g) * np.clip((n_s * h).sum(-1), 0.0, 1.0) ** shin[sm] / (1.0 + 0.08 * d2)
        rgb[sm] += (ks[sm] * spec)[:, None] * np.asarray(room.tint, dtype=np.float32)
    # auto-exposure towards a mid-grey mean, imperfect (the room's bias and a per-frame jitter)
    mean = float(rgb.mean()) + 1e-3
    gain = np.clip((0.45 / mean) ** 0.7, 0.5, 2.5) * room.exposure * float(np.exp(rng.normal(0.0, 0.08)))
    rgb = rgb * np.float32(gain)
    yy, xx = np.mgrid[0:H, 0:W]
    r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
    rgb = rgb * (1.0 - 0.18 * r2 / 2.0)[..., None].astype(np.float32)  # vignetting

    win = (label == WINDOW) & (box_id < 0)  # glass: the shell's panes (v3 window frames are boxes)
    if win.any():
        z = point[win][:, 2]
        sky = room.sky_color[None, :] * (0.9 + 0.25 * (z[:, None] - z.min()) / max(float(np.ptp(z)), 1e-3))
        rgb[win] = np.clip(sky + rng.normal(0, 0.01, sky.shape), 0, 1.2)
    rgb = rgb + rng.normal(0, 2.0 / 255.0, rgb.shape).astype(np.float32)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def ir_shadow_mask(z_m: np.ndarray, fx_px: float, baseline_m: float, max_shift_px: int = 64) -> np.ndarray:
    """``[H, W] bool``: pixels of depth ``z_m`` (0 = none) that the second imager, ``baseline_m``
    to the right, cannot see: pixel ``u`` is occluded when some ``u + s`` has a disparity at least
    ``s`` pixels larger (a nearer surface covers it in the other view)."""
    z = np.asarray(z_m, dtype=np.float32)
    d = np.where(z > 0, np.float32(fx_px * baseline_m) / np.maximum(z, 1e-3), 0.0).astype(np.float32)
    out = np.zeros(z.shape, dtype=bool)
    S = int(min(max_shift_px, z.shape[1] - 1, np.ceil(float(d.max(initial=0.0)))))
    for s in range(1, S + 1):
        out[:, :-s] |= (d[:, s:] - d[:, :-s]) >= s
    return out


def _depth_artifacts(
    t, normal, D, label, model: DepthModel, rng: np.random.Generator, fx_px: float | None = None, glass: np.ndarray | None = None
) -> np.ndarray:
    z = t.astype(np.float32).copy()
    keep = np.isfinite(z) & ~(label == WINDOW if glass is None else glass)
    ray = D / np.linalg.norm(D, axis=-1, keepdims=True)
    cos = np.abs((normal * ray).sum(-1))
    p_graze = np.clip((model.grazing_cos - cos) / (0.75 * model.grazing_cos), 0.0, 1.0)
    keep &= rng.random(z.shape) >= p_graze
    zf = np.where(np.isfinite(z), z, 0.0)
    edge = np.zeros(z.shape, dtype=bool)
    thr = 0.05 + 0.03 * zf
    dx = np.abs(np.diff(zf, axis=1)) > thr[:, 1:]
    dy = np.abs(np.diff(zf, axis=0)) > thr[1:, :]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    keep &= ~(edge & (rng.random(z.shape) < model.edge_drop_prob))
    keep &= rng.random(z.shape) >= model.speckle_prob
    if model.ir_shadow and fx_px is not None:
        keep &= ~ir_shadow_mask(zf, fx_px, model.baseline_m)
    sigma = model.noise_std_m(zf).astype(np.float32)
    zn = zf + rng.normal(0.0, 1.0, z.shape).astype(np.float32) * sigma
    keep &= (zn >= model.min_range_m) & (zn <= model.max_range_m)
    out = np.where(keep, np.round(zn * 1000.0) / 1000.0, 0.0)
    return out.astype(np.float32)


def render_frame(
    room: Room,
    T_world_cam: np.ndarray,  # [4, 4] camera (OpenCV) -> world
    K: np.ndarray,  # [3, 3]
    image_hw: tuple[int, int],
    rng: np.random.Generator,
    depth_model: DepthModel | None = None,
) -> RenderOutput:
    """Render one view of ``room`` (see the module docstring)."""
    bufs = cast(room, T_world_cam, K, image_hw)
    t, box_id, normal, point, label, shell_face, D, rects = bufs
    rgb = _shade(room, *bufs, rng=rng)
    glass = (label == WINDOW) & (box_id < 0)
    depth = _depth_artifacts(t, normal, D, label, depth_model or DepthModel(), rng, fx_px=float(K[0, 0]), glass=glass)
    clean = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
    return RenderOutput(rgb=rgb, depth_m=depth, depth_clean_m=clean, label=label)
