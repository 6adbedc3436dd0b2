"""Appearance rules of a built :class:`~._scene.Room`: repaint instances without touching geometry.

Three rules (``SyntheticConfig.appearance``):

* ``"class"`` (world v2): every instance keeps the colour its class palette gave it
  (``_scene._CLASS_BASE_COLORS``): colour alone identifies most classes.
* ``"independent"`` (world v3, :func:`repaint_independent`): each style group (one instance, or a
  matching set such as a dining table's chairs; ``BoxSet.style_group``) is repainted, with
  probability ``share``, with a colour, a second colour, a texture pattern and a specularity drawn
  from one distribution for every class (:func:`random_style`); the others keep their class
  palette. The room's floor, walls and ceiling are repainted the same way (ceilings at half the
  share: most real ceilings are white).
* ``"swapped"`` (the ``unseen_appearance`` split, :func:`repaint_swapped`): every instance is
  painted with **another class's** palette (:data:`SWAPPED_PALETTE`, a derangement: beds in the
  TVs' near-black, TVs in the beds' pale colours, ...), floors in the walls' palette and walls in
  the floors' wood palette, drawn from a generator the training streams never use. A rule never
  used in training.

All three keep every box, label and the camera path, so a ``"swapped"`` scene has exactly the
ground truth of the ``"class"`` scene of the same seed, split and index.
"""

from __future__ import annotations

import colorsys

import numpy as np

from tgsformer_core.data._scene import (
    _FLOOR_BASE_COLORS,
    _WALL_BASE_COLORS,
    BED,
    CHAIR,
    FURNITURE,
    OBJECTS,
    PATTERN_CHECKER,
    PATTERN_GRAIN,
    PATTERN_NOISE,
    PATTERN_PLAIN,
    PATTERN_STRIPES,
    PATTERN_TILES,
    SOFA,
    TABLE,
    TVS,
    WALL,
    BoxSet,
    Room,
    SurfaceStyle,
    _class_style,
    _style,
)

APPEARANCE_RULES: tuple[str, ...] = ("class", "independent", "swapped")

SWAPPED_PALETTE: dict[int, int] = {BED: TVS, TVS: BED, SOFA: OBJECTS, OBJECTS: SOFA, CHAIR: FURNITURE, FURNITURE: TABLE, TABLE: CHAIR}
"""``unseen_appearance``: class -> the class whose palette paints it (no class keeps its own)."""

_ALL_PATTERNS = (PATTERN_PLAIN, PATTERN_CHECKER, PATTERN_STRIPES, PATTERN_NOISE, PATTERN_TILES, PATTERN_GRAIN)


def random_style(rng: np.random.Generator) -> dict:
    """A class-independent appearance: HSV colour (hue, saturation uniform, value 0.06-1), a
    second colour (a shade of the first or, half the time, another random colour), any texture
    pattern at 0.03-0.6 m, and a Blinn-Phong highlight on 40 % of draws."""
    h, s, v = rng.uniform(0, 1), rng.uniform(0, 1) ** 0.8, rng.uniform(0.06, 1.0)
    a = np.array(colorsys.hsv_to_rgb(h, s, v))
    if rng.random() < 0.5:
        b = np.clip(a * rng.uniform(0.5, 1.3) + rng.normal(0, 0.03, 3), 0.0, 1.0)
    else:
        b = np.array(colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.06, 1.0)))
    glossy = rng.random() < 0.4
    return dict(
        color_a=a,
        color_b=b,
        pattern=int(rng.choice(_ALL_PATTERNS)),
        pattern_scale=float(np.exp(rng.uniform(np.log(0.03), np.log(0.6)))),
        phase=rng.uniform(0, 2 * np.pi, 2),
        specular=float(rng.uniform(0.15, 0.8)) if glossy else 0.0,
        shininess=float(rng.uniform(8.0, 80.0)),
    )


def _apply(boxes: BoxSet, idx: np.ndarray, st: dict) -> None:
    boxes.color_a[idx] = st["color_a"]
    boxes.color_b[idx] = st["color_b"]
    boxes.pattern[idx] = st["pattern"]
    boxes.pattern_scale[idx] = st["pattern_scale"]
    boxes.phase[idx] = st["phase"]
    boxes.specular[idx] = st.get("specular", 0.0)
    boxes.shininess[idx] = st.get("shininess", 16.0)


def _surface(st: dict) -> SurfaceStyle:
    return SurfaceStyle(np.asarray(st["color_a"]), np.asarray(st["color_b"]), int(st["pattern"]), float(st["pattern_scale"]), np.asarray(st["phase"]))


def _set_walls(room: Room, st: dict) -> None:
    room.wall_style = _surface(st)
    w = room.boxes.label == WALL  # interior walls (void borders, partitions) match the shell walls
    if w.any():
        _apply(room.boxes, np.flatnonzero(w), st | {"specular": 0.0})


def style_groups(boxes: BoxSet) -> list[np.ndarray]:
    """Indices of the boxes of each style group, in order of first appearance (WALL boxes excluded)."""
    inst = np.where(boxes.label == WALL, -1, boxes.style_group)
    _, first = np.unique(inst, return_index=True)
    return [np.flatnonzero(inst == inst[i]) for i in sorted(first) if inst[i] >= 0]


def repaint_independent(room: Room, rng: np.random.Generator, share: float) -> None:
    """World v3's rule (module docstring), in place; draws only from ``rng``."""
    for idx in style_groups(room.boxes):
        if rng.random() < share:
            _apply(room.boxes, idx, random_style(rng))
        elif rng.random() < 0.2:
            room.boxes.specular[idx] = rng.uniform(0.1, 0.5)
            room.boxes.shininess[idx] = rng.uniform(8.0, 60.0)
    if rng.random() < share:
        st = random_style(rng)
        room.floor_style = _surface(st)
    if rng.random() < share:
        st = random_style(rng)
        st["color_b"] = np.clip(st["color_a"] * rng.uniform(0.85, 0.95), 0, 1)
        _set_walls(room, st)
    if rng.random() < share / 2:
        room.ceiling_style = _surface(random_style(rng))


def repaint_swapped(room: Room, rng: np.random.Generator) -> None:
    """The ``unseen_appearance`` rule (module docstring), in place; draws only from ``rng``."""
    for idx in style_groups(room.boxes):
        label = int(room.boxes.label[idx[0]])
        if label in SWAPPED_PALETTE:
            _apply(room.boxes, idx, _class_style(rng, SWAPPED_PALETTE[label]))
        else:  # window frames and the like: any colour
            _apply(room.boxes, idx, random_style(rng) | {"specular": 0.0})
    floor = _style(
        rng,
        _WALL_BASE_COLORS[int(rng.integers(len(_WALL_BASE_COLORS)))],
        patterns=(PATTERN_PLAIN, PATTERN_NOISE, PATTERN_STRIPES, PATTERN_TILES),
        scale=(0.2, 1.0),
    )
    room.floor_style = _surface(floor)
    wall = _style(
        rng,
        _FLOOR_BASE_COLORS[int(rng.integers(len(_FLOOR_BASE_COLORS)))],
        patterns=(PATTERN_CHECKER, PATTERN_STRIPES, PATTERN_NOISE, PATTERN_TILES, PATTERN_GRAIN),
        scale=(0.15, 0.6),
    )
    _set_walls(room, wall)
    room.ceiling_style = _surface(
        _style(rng, _WALL_BASE_COLORS[int(rng.integers(len(_WALL_BASE_COLORS)))], patterns=(PATTERN_PLAIN, PATTERN_NOISE), scale=(0.3, 1.0))
    )
