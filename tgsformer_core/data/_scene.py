"""Procedural rooms: labelled oriented boxes (yaw only) inside an axis-aligned room shell.

A :class:`Room` is the ground truth of one synthetic scene. It holds two box sets over the same
labels (:mod:`tgsformer_core.classes`):

* ``shell``: floor slab, ceiling slab, four walls and the window panes in the wall openings. They
  are voxelised but rendered analytically (the camera is always inside the room's interior box,
  so one slab exit per ray finds the visible shell face).
* ``boxes``: furniture and clutter (beds, sofas, tables, chairs, TVs, cabinets/shelves, objects),
  ray-cast with a z-buffer and voxelised.

All lengths are metres, world z is up, the floor surface is ``z = 0`` and the room walls,
floor and ceiling lie on the 0.08 m voxel lattice of the scene's global grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tgsformer_core.errors import InputError

CEILING, FLOOR, WALL, WINDOW, CHAIR, BED, SOFA, TABLE, TVS, FURNITURE, OBJECTS = range(1, 12)

PAINT_PRIORITY: dict[int, int] = {
    FLOOR: 0,
    CEILING: 1,
    WALL: 2,
    WINDOW: 3,
    FURNITURE: 4,
    BED: 5,
    SOFA: 6,
    TABLE: 7,
    CHAIR: 8,
    TVS: 9,
    OBJECTS: 10,
}
"""Voxel overlap rule: a voxel inside several boxes takes the label with the highest priority
(small things painted over the large things they rest on or in)."""

PATTERN_PLAIN, PATTERN_CHECKER, PATTERN_STRIPES, PATTERN_NOISE, PATTERN_TILES, PATTERN_GRAIN = range(6)

ROOM_SHAPES: tuple[str, ...] = ("box", "L", "U", "corridor", "open_plan", "two_rooms")
"""Floor plans :func:`build_room` draws: a rectangle; an L (one corner cut off) or U (a notch in
one side), their cut-outs walled off and unknown (255) behind the walls; a corridor (1.4-2.4 m
wide, 5-9 m long); an open plan (large, a partial divider wall, a kitchen counter with wall
cupboards); two rooms joined by a door in a partition wall (each furnished, the other seen
through the door)."""

GRID_STEP_M: float = 0.08
WALL_THICKNESS_M: float = 0.08


@dataclass
class BoxSet:
    """``B`` oriented boxes, rotated by ``yaw`` about world z around their centre.

    Attributes:
        center: ``[B, 3]`` world centres.
        half: ``[B, 3]`` half extents along the box's own x, y, z.
        yaw: ``[B]`` radians (box x axis = ``(cos yaw, sin yaw, 0)``).
        label: ``[B] uint8`` class labels 1..11.
        color_a, color_b: ``[B, 3]`` albedos in ``[0, 1]`` (pattern mixes them).
        pattern: ``[B] int`` one of ``PATTERN_*``.
        pattern_scale: ``[B]`` pattern period, metres.
        phase: ``[B, 2]`` random pattern phases.
        instance: ``[B] int64`` the placed item each box belongs to (one bed, one chair, one
            picture: its parts share the number; shell boxes are -1). A ground-truth object is
            one (instance, label) pair (:func:`tgsformer_core.evaluation.objects.gt_objects`).
        specular: ``[B]`` strength of a Blinn-Phong highlight (0: matte, the v2 world).
        shininess: ``[B]`` Blinn-Phong exponent of that highlight.
        style_group: ``[B] int64`` parts drawn with one appearance share it (one piece of
            furniture, a bed's mattress apart from its frame, or a matching set such as the chairs
            of a dining table): the unit :mod:`._appearance` repaints.
    """

    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    color_a: np.ndarray
    color_b: np.ndarray
    pattern: np.ndarray
    pattern_scale: np.ndarray
    phase: np.ndarray
    instance: np.ndarray | None = None
    specular: np.ndarray | None = None
    shininess: np.ndarray | None = None
    style_group: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = int(self.center.shape[0])
        if self.instance is None:
            self.instance = np.full(n, -1, np.int64)
        if self.specular is None:
            self.specular = np.zeros(n)
        if self.shininess is None:
            self.shininess = np.full(n, 16.0)
        if self.style_group is None:
            self.style_group = np.arange(n, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.center.shape[0])

    @staticmethod
    def from_list(items: list[dict]) -> BoxSet:
        def col(key, shape, dtype=np.float64, default=None):
            if not items:
                return np.zeros((0,) + shape, dtype=dtype)
            return np.array([it.get(key, default) if default is not None else it[key] for it in items], dtype=dtype).reshape((len(items),) + shape)

        return BoxSet(
            center=col("center", (3,)),
            half=col("half", (3,)),
            yaw=col("yaw", ()),
            label=col("label", (), np.uint8),
            color_a=col("color_a", (3,)),
            color_b=col("color_b", (3,)),
            pattern=col("pattern", (), np.int64),
            pattern_scale=col("pattern_scale", ()),
            phase=col("phase", (2,)),
            instance=np.array([it.get("instance", -1) for it in items], dtype=np.int64),
            specular=col("specular", (), default=0.0),
            shininess=col("shininess", (), default=16.0),
            style_group=col("style_group", (), np.int64, default=-1) if items and all("style_group" in it for it in items) else None,
        )

    def corners(self, b: int) -> np.ndarray:
        """``[8, 3]`` world corners of box ``b``."""
        s = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        q = s * self.half[b]
        c, si = np.cos(self.yaw[b]), np.sin(self.yaw[b])
        x = c * q[:, 0] - si * q[:, 1]
        y = si * q[:, 0] + c * q[:, 1]
        return np.stack([x, y, q[:, 2]], axis=1) + self.center[b]


@dataclass
class Window:
    """A rectangular opening in wall ``wall`` (0: x = lo.x, 1: x = hi.x, 2: y = lo.y, 3: y = hi.y)
    spanning ``[a0, a1]`` along the wall (world x for walls 2/3, world y for walls 0/1) and
    ``[z0, z1]`` in height."""

    wall: int
    a0: float
    a1: float
    z0: float
    z1: float


@dataclass
class SurfaceStyle:
    color_a: np.ndarray
    color_b: np.ndarray
    pattern: int
    pattern_scale: float
    phase: np.ndarray


@dataclass
class Room:
    """One synthetic scene. ``lo`` / ``hi``: interior corners (``lo.z = 0`` floor, ``hi.z`` ceiling)."""

    lo: np.ndarray
    hi: np.ndarray
    windows: list[Window]
    boxes: BoxSet
    shell: BoxSet
    floor_style: SurfaceStyle
    wall_style: SurfaceStyle
    ceiling_style: SurfaceStyle
    sky_color: np.ndarray
    light_pos: np.ndarray
    light_gain: float
    ambient: float
    exposure: float
    support_top: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    shape: str = "box"
    """One of :data:`ROOM_SHAPES`."""
    voids: list[tuple[float, float, float, float]] = field(default_factory=list)
    """World xy rectangles ``(x0, y0, x1, y1)`` inside ``lo..hi`` that are not part of the room
    (the L / U cut-outs): walled off by WALL boxes on their border, unknown (255) in the ground
    truth, never entered by the camera."""
    light_positions: np.ndarray | None = None
    """``[L, 3]`` world positions of all point lights (``light_pos`` is the first)."""
    light_gains: np.ndarray | None = None
    """``[L]`` gains of those lights."""
    tint: np.ndarray = field(default_factory=lambda: np.ones(3))
    """``[3]`` white-balance gains of the camera in this room (colour temperature of the light)."""

    @property
    def grid_lo(self) -> np.ndarray:
        """World corner of the scene's global voxel grid (walls and slabs included)."""
        t = WALL_THICKNESS_M
        return self.lo - np.array([t, t, t])

    @property
    def grid_hi(self) -> np.ndarray:
        t = WALL_THICKNESS_M
        return self.hi + np.array([t, t, t])

    def footprints(self) -> np.ndarray:
        """``[B + V, 4]`` world xy AABBs ``(xmin, ymin, xmax, ymax)`` of the furniture boxes
        (floor standing or hanging: everything the camera must not walk through) and the voids."""
        out = np.zeros((len(self.boxes) + len(self.voids), 4))
        for b in range(len(self.boxes)):
            c = self.boxes.corners(b)
            out[b] = (c[:, 0].min(), c[:, 1].min(), c[:, 0].max(), c[:, 1].max())
        for k, v in enumerate(self.voids):
            out[len(self.boxes) + k] = v
        return out


# ---------------------------------------------------------------------------------------------
# colours


_CLASS_BASE_COLORS: dict[int, list[tuple[float, float, float]]] = {
    BED: [(0.85, 0.85, 0.9), (0.55, 0.6, 0.75), (0.75, 0.6, 0.5), (0.9, 0.8, 0.7)],
    SOFA: [(0.45, 0.45, 0.5), (0.6, 0.35, 0.25), (0.3, 0.4, 0.55), (0.7, 0.65, 0.55), (0.25, 0.25, 0.25)],
    TABLE: [(0.55, 0.38, 0.22), (0.7, 0.55, 0.35), (0.9, 0.9, 0.88), (0.2, 0.2, 0.2)],
    CHAIR: [(0.5, 0.33, 0.2), (0.2, 0.2, 0.22), (0.8, 0.1, 0.1), (0.85, 0.85, 0.85), (0.3, 0.5, 0.35)],
    TVS: [(0.05, 0.05, 0.06), (0.08, 0.08, 0.1)],
    FURNITURE: [(0.6, 0.45, 0.3), (0.92, 0.92, 0.9), (0.4, 0.28, 0.18), (0.5, 0.55, 0.6)],
    OBJECTS: [(0.8, 0.2, 0.2), (0.2, 0.6, 0.3), (0.2, 0.3, 0.8), (0.9, 0.75, 0.2), (0.6, 0.6, 0.6), (0.95, 0.95, 0.95)],
}


_FLOOR_BASE_COLORS: list[tuple[float, float, float]] = [
    (0.55, 0.38, 0.22),
    (0.7, 0.55, 0.38),
    (0.45, 0.3, 0.18),
    (0.6, 0.6, 0.58),
    (0.35, 0.35, 0.38),
    (0.85, 0.85, 0.82),
]
_WALL_BASE_COLORS: list[tuple[float, float, float]] = [
    (0.9, 0.9, 0.87),
    (0.85, 0.82, 0.75),
    (0.75, 0.82, 0.85),
    (0.88, 0.8, 0.8),
    (0.8, 0.85, 0.78),
    (0.6, 0.62, 0.65),
    (0.95, 0.93, 0.85),
]

ROOM_VARIANTS: tuple[str, ...] = ("v2", "v3")
"""Geometry of :func:`build_room`: ``v2`` the shipped model's world (one box silhouette per
template, free furniture at right angles, one-voxel window panes); ``v3`` adds shape variants
within every class (:mod:`._furniture_v3`), any yaw for free-standing furniture, clutter on
beds and sofas, thick window frames, and repaints most instances independently of their class
(:func:`._appearance.repaint_independent`)."""


def _jitter_color(rng: np.random.Generator, base) -> np.ndarray:
    c = np.asarray(base, dtype=np.float64) * rng.uniform(0.8, 1.15) + rng.normal(0, 0.04, 3)
    return np.clip(c, 0.02, 1.0)


def _style(rng: np.random.Generator, base, patterns=(0, 1, 2, 3, 4, 5), scale=(0.05, 0.4)) -> dict:
    a = _jitter_color(rng, base)
    b = np.clip(a * rng.uniform(0.55, 0.9) + rng.normal(0, 0.03, 3), 0.0, 1.0)
    return dict(
        color_a=a,
        color_b=b,
        pattern=int(rng.choice(patterns)),
        pattern_scale=float(rng.uniform(*scale)),
        phase=rng.uniform(0, 2 * np.pi, 2),
    )


def _class_style(rng: np.random.Generator, label: int) -> dict:
    palette = _CLASS_BASE_COLORS[label]
    base = palette[int(rng.integers(len(palette)))]
    if label == TVS:
        return _style(rng, base, patterns=(PATTERN_PLAIN, PATTERN_NOISE), scale=(0.1, 0.3))
    return _style(rng, base)


# ---------------------------------------------------------------------------------------------
# templates: parts in a local frame (x along the front, +y = front direction, z up, origin on
# the floor at the back centre for wall items, at the centre for free-standing items)


def _part(c, h, label: int, style: dict) -> dict:
    return dict(center=np.asarray(c, dtype=np.float64), half=np.asarray(h, dtype=np.float64), label=label, **style)


def _bed(rng) -> tuple[list[dict], float, float]:
    W, D = rng.uniform(1.3, 1.9), rng.uniform(1.9, 2.1)
    s = _class_style(rng, BED)
    s2 = _class_style(rng, BED)
    hb = rng.uniform(0.8, 1.2)
    parts = [
        _part((0, D / 2, 0.15), (W / 2, D / 2, 0.15), BED, s),
        _part((0, D / 2 + 0.04, 0.42), (W / 2 - 0.03, D / 2 - 0.04, 0.12), BED, s2),
        _part((0, 0.04, hb / 2), (W / 2 + 0.02, 0.04, hb / 2), BED, s),
    ]
    for k in range(int(rng.integers(1, 3))):
        px = (k - 0.5) * W / 2 if W > 1.5 else 0.0
        parts.append(_part((px, 0.3, 0.6), (min(0.3, W / 4), 0.16, 0.07), OBJECTS, _class_style(rng, OBJECTS)))
    return parts, W, D


def _sofa(rng) -> tuple[list[dict], float, float]:
    W, D = rng.uniform(1.5, 2.4), rng.uniform(0.8, 1.0)
    s = _class_style(rng, SOFA)
    arm = 0.15
    parts = [
        _part((0, D / 2 + 0.1, 0.22), (W / 2, D / 2 - 0.1, 0.22), SOFA, s),
        _part((0, 0.1, 0.42), (W / 2, 0.1, 0.42), SOFA, s),
        _part((-W / 2 + arm / 2, D / 2, 0.3), (arm / 2, D / 2, 0.3), SOFA, s),
        _part((W / 2 - arm / 2, D / 2, 0.3), (arm / 2, D / 2, 0.3), SOFA, s),
    ]
    if rng.random() < 0.6:
        parts.append(_part((rng.uniform(-W / 4, W / 4), 0.3, 0.58), (0.2, 0.08, 0.16), OBJECTS, _class_style(rng, OBJECTS)))
    return parts, W, D


def _table(rng, kind: str) -> tuple[list[dict], float, float, float]:
    if kind == "coffee":
        W, D, Ht = rng.uniform(0.8, 1.2), rng.uniform(0.5, 0.7), rng.uniform(0.4, 0.5)
    else:
        W, D, Ht = rng.uniform(0.9, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.72, 0.78)
    s = _class_style(rng, TABLE)
    th, leg = 0.04, 0.05
    parts = [_part((0, 0, Ht - th / 2), (W / 2, D / 2, th / 2), TABLE, s)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_part((sx * (W / 2 - leg), sy * (D / 2 - leg), (Ht - th) / 2), (leg / 2, leg / 2, (Ht - th) / 2), TABLE, s))
    return parts, W, D, Ht


def _chair(rng, style: dict | None = None) -> tuple[list[dict], float, float]:
    W, D, hs = rng.uniform(0.42, 0.5), rng.uniform(0.42, 0.5), rng.uniform(0.43, 0.48)
    s = style or _class_style(rng, CHAIR)
    leg, th = 0.04, 0.05
    parts = [_part((0, 0, hs - th / 2), (W / 2, D / 2, th / 2), CHAIR, s)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_part((sx * (W / 2 - leg), sy * (D / 2 - leg), (hs - th) / 2), (leg / 2, leg / 2, (hs - th) / 2), CHAIR, s))
    hb = rng.uniform(0.35, 0.5)
    parts.append(_part((0, -D / 2 + 0.025, hs + hb / 2), (W / 2, 0.025, hb / 2), CHAIR, s))
    return parts, W, D


def _cabinet(rng) -> tuple[list[dict], float, float, float]:
    kind = rng.choice(["low", "dresser", "wardrobe", "shelf"], p=[0.3, 0.25, 0.2, 0.25])
    W = rng.uniform(0.5, 1.5)
    D = rng.uniform(0.35, 0.6)
    Hc = {"low": rng.uniform(0.5, 0.8), "dresser": rng.uniform(0.8, 1.2), "wardrobe": rng.uniform(1.8, 2.2), "shelf": rng.uniform(1.2, 2.0)}[kind]
    s = _class_style(rng, FURNITURE)
    if kind != "shelf":
        return [_part((0, D / 2, Hc / 2), (W / 2, D / 2, Hc / 2), FURNITURE, s)], W, D, Hc
    # open shelf: sides, back, boards, and books (objects) on the boards
    t = 0.03
    parts = [
        _part((-W / 2 + t / 2, D / 2, Hc / 2), (t / 2, D / 2, Hc / 2), FURNITURE, s),
        _part((W / 2 - t / 2, D / 2, Hc / 2), (t / 2, D / 2, Hc / 2), FURNITURE, s),
        _part((0, t / 2, Hc / 2), (W / 2, t / 2, Hc / 2), FURNITURE, s),
    ]
    n_boards = int(rng.integers(3, 6))
    for k in range(n_boards + 1):
        z = min(Hc - t / 2, t / 2 + k * (Hc - t) / n_boards)
        parts.append(_part((0, D / 2, z), (W / 2, D / 2, t / 2), FURNITURE, s))
        if k < n_boards and rng.random() < 0.75:
            gap = (Hc - t) / n_boards - t
            bw = rng.uniform(0.15, W * 0.7)
            bh = min(gap * rng.uniform(0.5, 0.9), 0.3)
            bx = rng.uniform(-W / 2 + t + bw / 2, W / 2 - t - bw / 2)
            parts.append(_part((bx, D / 2, z + t / 2 + bh / 2), (bw / 2, D / 2 - 0.04, bh / 2), OBJECTS, _class_style(rng, OBJECTS)))
    return parts, W, D, Hc


def _tv_stand(rng) -> tuple[list[dict], float, float, float]:
    W, D, Hs = rng.uniform(1.0, 1.8), rng.uniform(0.35, 0.5), rng.uniform(0.4, 0.6)
    parts = [_part((0, D / 2, Hs / 2), (W / 2, D / 2, Hs / 2), FURNITURE, _class_style(rng, FURNITURE))]
    tw = rng.uniform(0.7, min(1.3, W))
    th = tw * 0.58
    parts.append(_part((0, D / 2, Hs + th / 2 + 0.02), (tw / 2, 0.04, th / 2), TVS, _class_style(rng, TVS)))
    return parts, W, D, Hs


def _wall_tv(rng) -> tuple[list[dict], float, float]:
    tw = rng.uniform(0.8, 1.4)
    th = tw * 0.58
    zc = rng.uniform(1.1, 1.5)
    return [_part((0, 0.03, zc), (tw / 2, 0.03, th / 2), TVS, _class_style(rng, TVS))], tw, 0.06


def _stool(rng) -> tuple[list[dict], float, float]:
    r, hs = rng.uniform(0.15, 0.22), rng.uniform(0.45, 0.75)
    s = _class_style(rng, CHAIR)
    return (
        [
            _part((0, 0, hs - 0.025), (r, r, 0.025), CHAIR, s),
            _part((0, 0, (hs - 0.05) / 2), (0.03, 0.03, (hs - 0.05) / 2), CHAIR, s),
            _part((0, 0, 0.02), (r * 0.9, r * 0.9, 0.02), CHAIR, s),
        ],
        2 * r,
        2 * r,
    )


def _office_chair(rng) -> tuple[list[dict], float, float]:
    parts, W, D = _chair(rng)
    s = {k: parts[0][k] for k in ("color_a", "color_b", "pattern", "pattern_scale", "phase")}
    hs = parts[0]["center"][2]
    for sx in (-1, 1):  # armrests
        parts.append(_part((sx * (W / 2 - 0.02), 0, hs + 0.12), (0.02, D / 2 - 0.05, 0.02), CHAIR, s))
        parts.append(_part((sx * (W / 2 - 0.02), 0.05, hs + 0.06), (0.015, 0.015, 0.06), CHAIR, s))
    return parts, W, D


def _floor_lamp(rng) -> tuple[list[dict], float, float]:
    h = rng.uniform(1.3, 1.8)
    s = _class_style(rng, OBJECTS)
    shade = _style(rng, (0.95, 0.9, 0.8), patterns=(PATTERN_PLAIN,))
    return (
        [
            _part((0, 0, 0.015), (0.15, 0.15, 0.015), OBJECTS, s),
            _part((0, 0, h / 2), (0.015, 0.015, h / 2), OBJECTS, s),
            _part((0, 0, h + 0.1), (0.2, 0.2, 0.13), OBJECTS, shade),
        ],
        0.4,
        0.4,
    )


def _plant(rng) -> tuple[list[dict], float, float]:
    pot_r, pot_h = rng.uniform(0.12, 0.25), rng.uniform(0.2, 0.4)
    pot = _style(rng, (0.6, 0.35, 0.25), patterns=(PATTERN_PLAIN, PATTERN_STRIPES))
    leaf = _style(rng, (0.2, 0.5, 0.2), patterns=(PATTERN_NOISE,), scale=(0.05, 0.15))
    parts = [_part((0, 0, pot_h / 2), (pot_r, pot_r, pot_h / 2), OBJECTS, pot)]
    z = pot_h
    for _ in range(int(rng.integers(2, 4))):  # stacked, shrinking foliage blocks, each rotated
        r = pot_r * rng.uniform(1.0, 1.8)
        hh = rng.uniform(0.12, 0.3)
        parts.append(
            _part((rng.normal(0, 0.03), rng.normal(0, 0.03), z + hh), (r, r * rng.uniform(0.7, 1.0), hh), OBJECTS, leaf) | {"yaw_local": rng.uniform(0, np.pi)}
        )
        z += 1.5 * hh
    return parts, 2 * pot_r * 1.8, 2 * pot_r * 1.8


def _desk_monitor(rng, Ht: float, D: float) -> list[dict]:
    """A monitor (TVS) with a stand and a keyboard (OBJECTS) on a desk top at ``Ht``."""
    mw = rng.uniform(0.45, 0.7)
    mh = mw * 0.6
    s = _class_style(rng, TVS)
    return [
        _part((0, -D / 4, Ht + 0.1 + mh / 2), (mw / 2, 0.025, mh / 2), TVS, s),
        _part((0, -D / 4, Ht + 0.05), (0.03, 0.03, 0.05), TVS, s),
        _part((0, D / 8, Ht + 0.012), (0.22, 0.07, 0.012), OBJECTS, _class_style(rng, OBJECTS)),
    ]


def _counter(rng, W: float, H_room: float) -> tuple[list[dict], float, float]:
    """Kitchen counter (FURNITURE) with a sink / appliances (OBJECTS) and wall cupboards up to
    near the ceiling (FURNITURE, seen when the camera looks up)."""
    D = rng.uniform(0.55, 0.65)
    s = _class_style(rng, FURNITURE)
    parts = [_part((0, D / 2, 0.45), (W / 2, D / 2, 0.45), FURNITURE, s)]
    for _ in range(int(rng.integers(1, 4))):
        w, h = rng.uniform(0.15, 0.45), rng.uniform(0.1, 0.4)
        x = rng.uniform(-W / 2 + w, W / 2 - w)
        parts.append(_part((x, D / 2, 0.9 + h / 2), (w / 2, min(D / 2 - 0.05, 0.2), h / 2), OBJECTS, _class_style(rng, OBJECTS)))
    top = min(H_room - 0.05, 2.3)
    bottom = 1.5
    if top - bottom > 0.3:
        parts.append(_part((0, 0.18, (top + bottom) / 2), (W / 2, 0.18, (top - bottom) / 2), FURNITURE, s))
    return parts, W, D


def _wall_picture(rng) -> tuple[list[dict], float, float]:
    w, h = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.8)
    return [_part((0, 0.015, rng.uniform(1.3, 1.8)), (w / 2, 0.015, h / 2), OBJECTS, _class_style(rng, OBJECTS))], w, 0.03


def _ceiling_lamp(rng, H: float) -> list[dict]:
    """A pendant (OBJECTS) hanging from the ceiling, local xy origin."""
    drop = rng.uniform(0.3, 0.7)
    s = _style(rng, (0.9, 0.9, 0.85), patterns=(PATTERN_PLAIN,))
    return [_part((0, 0, H - drop / 2), (0.01, 0.01, drop / 2), OBJECTS, s), _part((0, 0, H - drop - 0.08), (0.18, 0.18, 0.08), OBJECTS, s)]


# ---------------------------------------------------------------------------------------------
# placement


def _rot(yaw: float, xy: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


class _Placer:
    """Rejection sampling of non-overlapping furniture footprints inside the room."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator) -> None:
        self.lo, self.hi, self.rng = lo, hi, rng
        self.rects: list[tuple[float, float, float, float]] = []
        self.items: list[dict] = []
        self.support: list[tuple[float, float, float, float, float]] = []
        self.any_yaw = False
        """Free-standing furniture at any yaw (v3) instead of right angles plus a little noise."""

    def _fits(self, rect, ignore: int = -1, clearance: float = 0.05) -> bool:
        x0, y0, x1, y1 = rect
        if x0 < self.lo[0] - 1e-6 or y0 < self.lo[1] - 1e-6 or x1 > self.hi[0] + 1e-6 or y1 > self.hi[1] + 1e-6:
            return False
        for k, (a0, b0, a1, b1) in enumerate(self.rects):
            if k == ignore:
                continue
            if x0 < a1 + clearance and a0 < x1 + clearance and y0 < b1 + clearance and b0 < y1 + clearance:
                return False
        return True

    def _world(self, parts, anchor_xy, yaw, local_rect):
        """Transform template parts; returns (world parts, world AABB of the local footprint)."""
        (lx0, ly0, lx1, ly1) = local_rect
        corners = np.array([[lx0, ly0], [lx1, ly0], [lx0, ly1], [lx1, ly1]])
        wc = _rot(yaw, corners) + anchor_xy
        rect = (wc[:, 0].min(), wc[:, 1].min(), wc[:, 0].max(), wc[:, 1].max())
        out = []
        for p in parts:
            q = dict(p)
            c = p["center"]
            xy = _rot(yaw, c[:2]) + anchor_xy
            q["center"] = np.array([xy[0], xy[1], c[2]])
            q["yaw"] = float(yaw) + float(q.pop("yaw_local", 0.0))
            out.append(q)
        return out, rect

    def add(self, parts) -> None:
        """Append the parts of one placed item, tagged with a new instance number (draws nothing
        from the generator)."""
        n = 1 + max((it.get("instance", -1) for it in self.items), default=-1)
        self.items.extend(dict(p, instance=n) for p in parts)

    def commit(self, parts, rect, footprint: bool = True) -> int:
        self.add(parts)
        if footprint:
            self.rects.append(rect)
            return len(self.rects) - 1
        return -1

    def wall_pose(self, W: float, D: float, tries: int = 30):
        """A pose against a random wall for a ``W`` wide, ``D`` deep item, or None."""
        for _ in range(tries):
            wall = int(self.rng.integers(4))
            if wall in (0, 1):
                span0, span1 = self.lo[1], self.hi[1]
            else:
                span0, span1 = self.lo[0], self.hi[0]
            if span1 - span0 < W + 0.2:
                continue
            a = self.rng.uniform(span0 + W / 2 + 0.05, span1 - W / 2 - 0.05)
            if wall == 0:
                anchor, yaw = np.array([self.lo[0], a]), -np.pi / 2
            elif wall == 1:
                anchor, yaw = np.array([self.hi[0], a]), np.pi / 2
            elif wall == 2:
                anchor, yaw = np.array([a, self.lo[1]]), 0.0
            else:
                anchor, yaw = np.array([a, self.hi[1]]), np.pi
            yield anchor, yaw, (-W / 2, 0.0, W / 2, D)

    def free_pose(self, W: float, D: float, tries: int = 30, margin: float = 0.3):
        for _ in range(tries):
            r = max(W, D) / 2 + margin
            if self.hi[0] - self.lo[0] < 2 * r or self.hi[1] - self.lo[1] < 2 * r:
                return
            anchor = np.array([self.rng.uniform(self.lo[0] + r, self.hi[0] - r), self.rng.uniform(self.lo[1] + r, self.hi[1] - r)])
            if self.any_yaw and self.rng.random() < 0.6:
                yaw = float(self.rng.uniform(0, 2 * np.pi))
            else:
                yaw = float(self.rng.integers(4)) * np.pi / 2 + self.rng.normal(0, 0.12)
            yield anchor, yaw, (-W / 2, -D / 2, W / 2, D / 2)

    def place(self, parts, W, D, where: str, top_z: float | None = None) -> tuple | None:
        gen = self.wall_pose(W, D) if where == "wall" else self.free_pose(W, D)
        for anchor, yaw, lrect in gen:
            wparts, rect = self._world(parts, anchor, yaw, lrect)
            if self._fits(rect):
                idx = self.commit(wparts, rect)
                if top_z is not None:
                    self.support.append((*rect, top_z))
                return anchor, yaw, lrect, idx
        return None


def _place_chairs_around(placer: _Placer, rng, table_anchor, table_yaw, W, D, n: int, chair=_chair) -> None:
    style = _class_style(rng, CHAIR)
    slots = [(x, -1) for x in np.linspace(-W / 2 + 0.3, W / 2 - 0.3, max(1, int(W // 0.6)))]
    slots += [(x, 1) for x in np.linspace(-W / 2 + 0.3, W / 2 - 0.3, max(1, int(W // 0.6)))]
    rng.shuffle(slots)
    placed = 0
    for x, side in slots:
        if placed >= n:
            break
        parts, cw, cd = chair(rng, style)
        # chair's front (+y local) faces the table; its centre sits just off the table edge
        local = np.array([x, side * (D / 2 + cd / 2 + rng.uniform(0.0, 0.15))])
        anchor = _rot(table_yaw, local) + table_anchor
        yaw = table_yaw + (0.0 if side < 0 else np.pi) + rng.normal(0, 0.1)
        wparts, rect = placer._world(parts, anchor, yaw, (-cw / 2, -cd / 2, cw / 2, cd / 2))
        if placer._fits(rect, clearance=0.02):
            placer.commit(wparts, rect)
            placed += 1


def _place_on_supports(placer: _Placer, rng, n: int, v3: bool = False) -> None:
    for _ in range(n):
        if not placer.support:
            return
        x0, y0, x1, y1, z = placer.support[int(rng.integers(len(placer.support)))]
        if v3 and rng.random() < 0.6:  # world v3: any clutter item (stacks, cylinders, bowls)
            from tgsformer_core.data._furniture_v3 import clutter_item

            parts, w, d = clutter_item(rng, z)
            if x1 - x0 < w + 0.1 or y1 - y0 < d + 0.1:
                continue
            c = np.array([rng.uniform(x0 + w / 2 + 0.05, x1 - w / 2 - 0.05), rng.uniform(y0 + d / 2 + 0.05, y1 - d / 2 - 0.05)])
            wparts, _ = placer._world(parts, c, float(rng.uniform(0, np.pi)), (-w / 2, -d / 2, w / 2, d / 2))
            placer.add(wparts)
            continue
        w, d, h = rng.uniform(0.08, 0.35), rng.uniform(0.08, 0.3), rng.uniform(0.05, 0.35)
        if x1 - x0 < w + 0.1 or y1 - y0 < d + 0.1:
            continue
        # axis-aligned placement inside the (AABB of the) support top, shrunk for rotated tops
        cx = rng.uniform(x0 + w / 2 + 0.05, x1 - w / 2 - 0.05)
        cy = rng.uniform(y0 + d / 2 + 0.05, y1 - d / 2 - 0.05)
        placer.add([_part((cx, cy, z + h / 2), (w / 2, d / 2, h / 2), OBJECTS, _class_style(rng, OBJECTS)) | {"yaw": float(rng.uniform(0, np.pi))}])


def _place_floor_clutter(placer: _Placer, rng, n: int, v3: bool = False) -> None:
    for _ in range(n):
        if v3 and rng.random() < 0.5:
            from tgsformer_core.data._furniture_v3 import clutter_item

            parts, w, d = clutter_item(rng)
            placer.place(parts, w, d, "wall" if rng.random() < 0.6 else "free")
            continue
        w, d, h = rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.5), rng.uniform(0.1, 0.7)
        parts = [_part((0, 0, h / 2), (w / 2, d / 2, h / 2), OBJECTS, _class_style(rng, OBJECTS))]
        placer.place(parts, w, d, "wall" if rng.random() < 0.6 else "free")


def _shell_boxes(rng, lo, hi, windows: list[Window], wall_style: dict, floor_style: dict, ceil_style: dict) -> BoxSet:
    t = WALL_THICKNESS_M
    glo, ghi = lo - t, hi + t
    c_xy = (glo[:2] + ghi[:2]) / 2
    h_xy = (ghi[:2] - glo[:2]) / 2
    zc = (glo[2] + ghi[2]) / 2
    hz = (ghi[2] - glo[2]) / 2
    items = [
        _part((c_xy[0], c_xy[1], lo[2] - t / 2), (h_xy[0], h_xy[1], t / 2), FLOOR, floor_style),
        _part((c_xy[0], c_xy[1], hi[2] + t / 2), (h_xy[0], h_xy[1], t / 2), CEILING, ceil_style),
        _part((lo[0] - t / 2, c_xy[1], zc), (t / 2, h_xy[1], hz), WALL, wall_style),
        _part((hi[0] + t / 2, c_xy[1], zc), (t / 2, h_xy[1], hz), WALL, wall_style),
        _part((c_xy[0], lo[1] - t / 2, zc), (h_xy[0], t / 2, hz), WALL, wall_style),
        _part((c_xy[0], hi[1] + t / 2, zc), (h_xy[0], t / 2, hz), WALL, wall_style),
    ]
    pane = dict(color_a=np.array([0.8, 0.88, 0.95]), color_b=np.array([0.8, 0.88, 0.95]), pattern=0, pattern_scale=1.0, phase=np.zeros(2))
    for w in windows:
        am, ah = (w.a0 + w.a1) / 2, (w.a1 - w.a0) / 2
        zm, zh = (w.z0 + w.z1) / 2, (w.z1 - w.z0) / 2
        if w.wall == 0:
            c, h = (lo[0] - t / 2, am, zm), (t / 2, ah, zh)
        elif w.wall == 1:
            c, h = (hi[0] + t / 2, am, zm), (t / 2, ah, zh)
        elif w.wall == 2:
            c, h = (am, lo[1] - t / 2, zm), (ah, t / 2, zh)
        else:
            c, h = (am, hi[1] + t / 2, zm), (ah, t / 2, zh)
        items.append(_part(c, h, WINDOW, pane))
    for it in items:
        it["yaw"] = 0.0
    return BoxSet.from_list(items)


def _snap(x: float) -> float:
    return round(x / GRID_STEP_M) * GRID_STEP_M


def _wall_part(x0: float, y0: float, x1: float, y1: float, z0: float, z1: float, style: dict) -> dict:
    """An axis-aligned WALL box over the world xy rectangle and height range."""
    return _part(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2), WALL, wall_style_copy(style)) | {"yaw": 0.0}


def wall_style_copy(style: dict) -> dict:
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in style.items()}


def _wall_with_door(axis: int, at: float, span: tuple[float, float], door: tuple[float, float], H: float, door_h: float, style: dict) -> list[dict]:
    """A full-height partition wall across the room at ``x = at`` (axis 0) or ``y = at`` (axis 1),
    ``span`` along the other axis, with a door opening ``door = (a0, a1)`` up to ``door_h``."""
    t = WALL_THICKNESS_M
    segs = [(span[0], door[0], 0.0, H), (door[1], span[1], 0.0, H), (door[0], door[1], door_h, H)]
    out = []
    for a0, a1, z0, z1 in segs:
        if a1 - a0 < 1e-6 or z1 - z0 < 1e-6:
            continue
        if axis == 0:
            out.append(_wall_part(at - t / 2, a0, at + t / 2, a1, z0, z1, style))
        else:
            out.append(_wall_part(a0, at - t / 2, a1, at + t / 2, z0, z1, style))
    return out


def _cut_out(rng, lo, hi, shape: str) -> tuple[float, float, float, float]:
    """The void rectangle of an L (a corner) or U (a notch in the middle of one side)."""
    Lx, Ly = hi[0] - lo[0], hi[1] - lo[1]
    cx = _snap(rng.uniform(0.35, 0.55) * Lx)
    cy = _snap(rng.uniform(0.35, 0.55) * Ly)
    if shape == "L":
        sx, sy = int(rng.integers(2)), int(rng.integers(2))
        x0, x1 = (lo[0], lo[0] + cx) if sx == 0 else (hi[0] - cx, hi[0])
        y0, y1 = (lo[1], lo[1] + cy) if sy == 0 else (hi[1] - cy, hi[1])
        return (x0, y0, x1, y1)
    # U: a notch of width ~1/3 of one side, from that side inwards
    if rng.random() < 0.5:
        w = _snap(Lx / 3)
        x0 = _snap(lo[0] + (Lx - w) / 2)
        return (x0, lo[1], x0 + w, lo[1] + cy) if rng.random() < 0.5 else (x0, hi[1] - cy, x0 + w, hi[1])
    w = _snap(Ly / 3)
    y0 = _snap(lo[1] + (Ly - w) / 2)
    return (lo[0], y0, lo[0] + cx, y0 + w) if rng.random() < 0.5 else (hi[0] - cx, y0, hi[0], y0 + w)


def _void_walls(void, lo, hi, H, style) -> list[dict]:
    """WALL boxes along the void's borders that face the room (not the room's outer walls)."""
    t = WALL_THICKNESS_M
    x0, y0, x1, y1 = void
    out = []
    if x0 > lo[0] + 1e-6:
        out.append(_wall_part(x0, y0, x0 + t, y1, 0.0, H, style))
    if x1 < hi[0] - 1e-6:
        out.append(_wall_part(x1 - t, y0, x1, y1, 0.0, H, style))
    if y0 > lo[1] + 1e-6:
        out.append(_wall_part(x0, y0, x1, y0 + t, 0.0, H, style))
    if y1 < hi[1] - 1e-6:
        out.append(_wall_part(x0, y1 - t, x1, y1, 0.0, H, style))
    return out


def _in_voids(x: float, y: float, voids) -> bool:
    return any(v[0] - 0.1 <= x <= v[2] + 0.1 and v[1] - 0.1 <= y <= v[3] + 0.1 for v in voids)


class _Makers:
    """The furniture templates :func:`build_room` draws from (v2's; v3 swaps in its variants)."""

    bed = staticmethod(_bed)
    sofa = staticmethod(_sofa)
    table = staticmethod(_table)
    chair = staticmethod(_chair)
    office_chair = staticmethod(_office_chair)
    stool = staticmethod(_stool)
    cabinet = staticmethod(_cabinet)
    tv_stand = staticmethod(_tv_stand)
    wall_tv = staticmethod(_wall_tv)


def _v3_makers() -> type:
    from tgsformer_core.data import _furniture_v3 as f

    class _MakersV3(_Makers):
        bed = staticmethod(f.bed)
        sofa = staticmethod(f.sofa)
        table = staticmethod(f.table)
        chair = staticmethod(f.chair)
        office_chair = staticmethod(f.office_chair)
        stool = staticmethod(f.stool)
        cabinet = staticmethod(f.cabinet)
        tv_stand = staticmethod(f.tv_stand)
        wall_tv = staticmethod(f.wall_tv)

    return _MakersV3


def _assign_style_groups(items: list[dict]) -> None:
    """``style_group``: parts that share one drawn style (the same ``color_a`` array) form a group
    (draws nothing from the generator)."""
    ids: dict[int, int] = {}
    for it in items:
        it["style_group"] = ids.setdefault(id(it["color_a"]), len(ids))


def build_room(
    rng: np.random.Generator,
    size_xy_m: tuple[float, float] = (3.0, 7.0),
    height_m: tuple[float, float] = (2.4, 3.0),
    shape: str = "box",
    variant: str = "v2",
    independent_share: float = 0.75,
) -> Room:
    """Sample one furnished room of floor plan ``shape`` (one of :data:`ROOM_SHAPES`) and
    geometry ``variant`` (one of :data:`ROOM_VARIANTS`; ``independent_share``: v3's share of
    instances whose appearance is drawn independently of their class)."""
    if shape not in ROOM_SHAPES:
        raise InputError(f"shape: expected one of {ROOM_SHAPES}, got {shape!r}")
    if variant not in ROOM_VARIANTS:
        raise InputError(f"variant: expected one of {ROOM_VARIANTS}, got {variant!r}")
    v3 = variant == "v3"
    mk = _v3_makers() if v3 else _Makers
    if shape == "corridor":
        Lx, Ly = _snap(rng.uniform(1.4, 2.4)), _snap(rng.uniform(5.0, 9.0))
        if rng.random() < 0.5:
            Lx, Ly = Ly, Lx
    elif shape == "open_plan":
        Lx, Ly = _snap(rng.uniform(6.0, 9.5)), _snap(rng.uniform(5.0, 8.0))
    elif shape in ("L", "U", "two_rooms"):
        Lx, Ly = _snap(rng.uniform(max(4.5, size_xy_m[0]), max(8.0, size_xy_m[1]))), _snap(rng.uniform(max(4.0, size_xy_m[0]), max(7.0, size_xy_m[1])))
    else:
        Lx = _snap(rng.uniform(*size_xy_m))
        Ly = _snap(rng.uniform(*size_xy_m))
    H = _snap(rng.uniform(*height_m))
    x0 = GRID_STEP_M * int(rng.integers(-25, 26))
    y0 = GRID_STEP_M * int(rng.integers(-25, 26))
    lo = np.array([x0, y0, 0.0])
    hi = np.array([x0 + Lx, y0 + Ly, H])

    wood, walls = _FLOOR_BASE_COLORS, _WALL_BASE_COLORS
    floor_style = _style(
        rng, wood[int(rng.integers(len(wood)))], patterns=(PATTERN_CHECKER, PATTERN_STRIPES, PATTERN_NOISE, PATTERN_TILES, PATTERN_GRAIN), scale=(0.15, 0.6)
    )
    wall_style = _style(rng, walls[int(rng.integers(len(walls)))], patterns=(PATTERN_PLAIN, PATTERN_NOISE, PATTERN_STRIPES, PATTERN_TILES), scale=(0.2, 1.0))
    wall_style["color_b"] = np.clip(wall_style["color_a"] * rng.uniform(0.85, 0.95), 0, 1)
    ceil_style = _style(rng, (0.95, 0.95, 0.94), patterns=(PATTERN_PLAIN, PATTERN_NOISE, PATTERN_TILES), scale=(0.3, 1.0))
    ceil_style["color_b"] = np.clip(ceil_style["color_a"] * 0.93, 0, 1)

    # floor plan: voids (L / U), interior walls (void borders, partition with a door, divider)
    voids: list[tuple[float, float, float, float]] = []
    inner: list[dict] = []
    if shape in ("L", "U"):
        voids.append(_cut_out(rng, lo, hi, shape))
        inner += _void_walls(voids[0], lo, hi, H, wall_style)
    elif shape == "two_rooms":
        axis = 0 if Lx >= Ly else 1
        a_lo, a_hi = lo[axis], hi[axis]
        at = _snap(rng.uniform(a_lo + 0.4 * (a_hi - a_lo), a_lo + 0.6 * (a_hi - a_lo)))
        o = 1 - axis
        dw = rng.uniform(0.8, 1.2)
        d0 = _snap(rng.uniform(lo[o] + 0.4, hi[o] - 0.4 - dw))
        inner += _wall_with_door(axis, at, (lo[o], hi[o]), (d0, d0 + _snap(dw)), H, min(H - 0.2, rng.uniform(2.0, 2.2)), wall_style)
    elif shape == "open_plan" and rng.random() < 0.8:
        axis = int(rng.integers(2))
        o = 1 - axis
        at = _snap(rng.uniform(lo[axis] + 0.35 * (hi[axis] - lo[axis]), lo[axis] + 0.65 * (hi[axis] - lo[axis])))
        frac = rng.uniform(0.3, 0.55)
        if rng.random() < 0.5:
            span = (lo[o], _snap(lo[o] + frac * (hi[o] - lo[o])))
        else:
            span = (_snap(hi[o] - frac * (hi[o] - lo[o])), hi[o])
        inner += _wall_with_door(axis, at, span, (span[1], span[1]), H, H, wall_style)

    # windows: 1-3 openings in the outer walls, never overlapping on one wall nor on a void
    windows: list[Window] = []
    for _ in range(int(rng.integers(1, 4 if shape != "open_plan" else 6))):
        wall = int(rng.integers(4))
        span0, span1 = (lo[1], hi[1]) if wall in (0, 1) else (lo[0], hi[0])
        width = rng.uniform(0.8, 2.0)
        if span1 - span0 < width + 0.8:
            continue
        a0 = rng.uniform(span0 + 0.3, span1 - 0.3 - width)
        sill = rng.uniform(0.5, 1.0)
        top = min(H - 0.2, sill + rng.uniform(1.0, 1.6))
        if any(w.wall == wall and a0 < w.a1 + 0.2 and w.a0 < a0 + width + 0.2 for w in windows):
            continue
        fixed = {0: lo[0], 1: hi[0], 2: lo[1], 3: hi[1]}[wall]
        ends = [(fixed, a0), (fixed, a0 + width)] if wall in (0, 1) else [(a0, fixed), (a0 + width, fixed)]
        ends.append(((ends[0][0] + ends[1][0]) / 2, (ends[0][1] + ends[1][1]) / 2))
        if any(_in_voids(x, y, voids) for x, y in ends) or any(_in_voids(x, y, [_part_rect(p)]) for p in inner for x, y in ends):
            continue
        windows.append(Window(wall, a0, a0 + width, sill, top))

    placer = _Placer(lo[:2], hi[:2], rng)
    placer.any_yaw = v3
    for v in voids:
        placer.rects.append(v)
    for p in inner:
        placer.commit([p], _part_rect(p))
    if v3:
        from tgsformer_core.data._furniture_v3 import window_frames

        for p in window_frames(rng, windows, lo, hi):
            placer.commit([p], _part_rect(p))

    n_groups = {"open_plan": 2, "corridor": 0}.get(shape, 1)
    if shape == "two_rooms":
        n_groups = 2
    for g in range(n_groups):
        if rng.random() < (0.5 if g == 0 else 0.35):
            parts, W, D = mk.bed(rng)
            placer.place(parts, W, D, "wall", top_z=0.55 if v3 else None)
        if rng.random() < 0.65:
            parts, W, D = mk.sofa(rng)
            placer.place(parts, W, D, "wall" if rng.random() < 0.7 else "free", top_z=0.45 if v3 else None)
        if rng.random() < 0.7:
            if rng.random() < 0.5:
                parts, W, D = mk.wall_tv(rng)
                for anchor, yaw, _lrect in placer.wall_pose(W, 0.3):
                    wparts, rect = placer._world(parts, anchor, yaw, (-W / 2, 0.0, W / 2, 0.3))
                    if placer._fits(rect):
                        placer.commit(wparts, rect, footprint=False)
                        break
            else:
                parts, W, D, Hs = mk.tv_stand(rng)
                placer.place(parts, W, D, "wall", top_z=None)
        for _ in range(int(rng.integers(1, 3))):
            kind = "coffee" if rng.random() < 0.3 else "dining"
            parts, W, D, Ht = mk.table(rng, kind)
            where = "wall" if (kind == "dining" and rng.random() < 0.35) else "free"
            if where == "wall":
                desk_monitor = rng.random() < 0.5
                if desk_monitor:
                    parts = parts + _desk_monitor(rng, Ht, D)
                parts = [dict(p, center=p["center"] + np.array([0.0, D / 2, 0.0])) for p in parts]
                res = placer.place(parts, W, D, "wall", top_z=Ht)
                if res is not None and rng.random() < 0.8:
                    anchor, yaw, _, _ = res
                    centre = anchor + _rot(yaw, np.array([0.0, D / 2]))
                    # a desk: one chair (or an office chair) in front of it
                    _place_chairs_around(placer, rng, centre, yaw + np.pi, W, D, 1, mk.chair)
            else:
                res = placer.place(parts, W, D, "free", top_z=Ht)
                if res is not None and kind == "dining":
                    anchor, yaw, _, _ = res
                    _place_chairs_around(placer, rng, anchor, yaw, W, D, int(rng.integers(1, 5)), mk.chair)
    if shape == "open_plan" or (shape != "corridor" and rng.random() < 0.2):
        W = rng.uniform(1.5, 3.0)
        parts, W, D = _counter(rng, W, H)
        placer.place(parts, W, D, "wall")
        for _ in range(int(rng.integers(0, 3))):
            parts, cw, cd = mk.stool(rng)
            placer.place(parts, cw, cd, "free")
    for _ in range(int(rng.integers(1, 4 if shape != "corridor" else 5))):
        parts, W, D, Hc = mk.cabinet(rng)
        has_top = Hc < 1.3 and not any(p["label"] == OBJECTS for p in parts)
        placer.place(parts, W, D, "wall", top_z=Hc if has_top else None)
    for _ in range(int(rng.integers(0, 3))):
        maker = (mk.chair, mk.office_chair, mk.stool)[int(rng.integers(3))]
        parts, cw, cd = maker(rng)
        placer.place(parts, cw, cd, "free")
    for _ in range(int(rng.integers(0, 3))):
        maker = _floor_lamp if rng.random() < 0.5 else _plant
        parts, w, d = maker(rng)
        placer.place(parts, w, d, "wall" if rng.random() < 0.6 else "free")
    for _ in range(int(rng.integers(0, 4))):  # pictures: no footprint
        parts, w, d = _wall_picture(rng)
        for anchor, yaw, lrect in placer.wall_pose(w, d):
            wparts, rect = placer._world(parts, anchor, yaw, lrect)
            if not _in_voids(*((rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2), voids) and not any(
                w_.wall in (0, 1, 2, 3) for w_ in windows if _rect_hits_window(rect, w_, lo, hi)
            ):
                placer.add(wparts)
                break
    for _ in range(int(rng.integers(0, 3))):  # pendants from the ceiling, seen when looking up
        xy = np.array([rng.uniform(lo[0] + 0.5, hi[0] - 0.5), rng.uniform(lo[1] + 0.5, hi[1] - 0.5)])
        if _in_voids(xy[0], xy[1], voids):
            continue
        wparts, _ = placer._world(_ceiling_lamp(rng, H), xy, 0.0, (-0.18, -0.18, 0.18, 0.18))
        placer.add(wparts)
    _place_on_supports(placer, rng, int(rng.integers(2, 8)) + (int(rng.integers(2, 8)) if v3 else 0), v3)
    _place_floor_clutter(placer, rng, int(rng.integers(2, 9)), v3)

    for it in placer.items:
        it.setdefault("yaw", 0.0)
    _assign_style_groups(placer.items)
    boxes = BoxSet.from_list(placer.items)
    shell = _shell_boxes(rng, lo, hi, windows, wall_style, floor_style, ceil_style)
    n_lights = int(rng.integers(1, 4))
    lights = []
    while len(lights) < n_lights:
        p = np.array([rng.uniform(lo[0] + 0.5, hi[0] - 0.5), rng.uniform(lo[1] + 0.5, hi[1] - 0.5), H - 0.3])
        if not _in_voids(p[0], p[1], voids) or len(lights) == 0 and not voids:
            lights.append(p)
    gains = rng.uniform(0.6, 1.6, n_lights) / np.sqrt(n_lights)
    kelvin = rng.uniform(-1.0, 1.0)  # warm (-1) .. cold (+1) light
    tint = np.array([1.0 - 0.12 * kelvin, 1.0, 1.0 + 0.12 * kelvin]) * rng.uniform(0.97, 1.03, 3)

    def as_style(d: dict) -> SurfaceStyle:
        return SurfaceStyle(d["color_a"], d["color_b"], d["pattern"], d["pattern_scale"], d["phase"])

    room = Room(
        lo=lo,
        hi=hi,
        windows=windows,
        boxes=boxes,
        shell=shell,
        floor_style=as_style(floor_style),
        wall_style=as_style(wall_style),
        ceiling_style=as_style(ceil_style),
        sky_color=np.clip(np.array([0.72, 0.82, 0.95]) + rng.normal(0, 0.04, 3), 0, 1),
        light_pos=lights[0],
        light_gain=float(gains[0]),
        ambient=float(rng.uniform(0.2, 0.5)),
        exposure=float(rng.uniform(0.7, 1.3)),
        support_top=list(placer.support),
        shape=shape,
        voids=voids,
        light_positions=np.array(lights),
        light_gains=gains,
        tint=tint,
    )
    if v3:
        from tgsformer_core.data._appearance import repaint_independent

        repaint_independent(room, rng, independent_share)
    return room


def _part_rect(p: dict) -> tuple[float, float, float, float]:
    """World xy AABB of an axis-aligned part (interior walls)."""
    c, h = p["center"], p["half"]
    return (c[0] - h[0], c[1] - h[1], c[0] + h[0], c[1] + h[1])


def _rect_hits_window(rect, w: Window, lo, hi) -> bool:
    x0, y0, x1, y1 = rect
    if w.wall in (0, 1):
        near = abs((lo[0] if w.wall == 0 else hi[0]) - (x0 + x1) / 2) < 0.2
        return near and y0 < w.a1 and w.a0 < y1
    near = abs((lo[1] if w.wall == 2 else hi[1]) - (y0 + y1) / 2) < 0.2
    return near and x0 < w.a1 and w.a0 < x1
