"""World v3 furniture: shapes that vary within a class (legs, backs, arms, cylinders, composites).

Each maker has the signature and local frame of its v2 counterpart in :mod:`._scene` (x along
the front, +y the front direction, z up; wall items have their back at ``y = 0``, free-standing
items are centred) and picks one of several shape variants, the v2 box shape among them, so a
class is never one silhouette. Cylinders (round tables, pedestals, stools, vases, bins) are
12-pointed prisms: three boxes of the same half extent rotated by 0, 30 and 60 degrees about z
(the world's only primitive is the yaw-rotated box; at 0.08 m voxels the union reads as round).
Appearance here is still the class palette of v2; world v3 repaints most instances afterwards
(:func:`._appearance.repaint_boxes`).
"""

from __future__ import annotations

import numpy as np

from tgsformer_core.data._scene import (
    BED,
    CHAIR,
    FURNITURE,
    OBJECTS,
    SOFA,
    TABLE,
    TVS,
    WINDOW,
    Window,
    _bed,
    _cabinet,
    _chair,
    _class_style,
    _office_chair,
    _part,
    _sofa,
    _stool,
    _style,
    _table,
    _tv_stand,
    _wall_tv,
)


def cylinder(c, r: float, hz: float, label: int, style: dict, yaw0: float = 0.0) -> list[dict]:
    """Three boxes (half ``0.9 r, 0.9 r, hz``) at yaws ``yaw0 + 0, 30, 60`` deg: a round prism."""
    return [_part(c, (0.9 * r, 0.9 * r, hz), label, style) | {"yaw_local": yaw0 + k * np.pi / 6} for k in range(3)]


def _legs(W: float, D: float, y0: float, h: float, leg: float, label: int, style: dict, inset: float = 0.0) -> list[dict]:
    """Four ``leg`` square legs of height ``h`` under a ``W x D`` top whose back edge is at ``y0``."""
    out = []
    for sx in (-1, 1):
        for sy in (0, 1):
            y = y0 + inset + leg / 2 + sy * (D - 2 * inset - leg)
            out.append(_part((sx * (W / 2 - inset - leg / 2), y, h / 2), (leg / 2, leg / 2, h / 2), label, style))
    return out


# ---------------------------------------------------------------------------------------------
# beds (wall items, back at y = 0)


def bed(rng) -> tuple[list[dict], float, float]:
    kind = int(rng.integers(4))
    if kind == 0:
        return _bed(rng)
    W, D = rng.uniform(0.9, 2.0), rng.uniform(1.9, 2.2)
    s, s2 = _class_style(rng, BED), _class_style(rng, BED)
    if kind == 1:  # frame on legs, thin mattress, slim headboard
        hl = rng.uniform(0.15, 0.35)
        parts = _legs(W, D, 0.0, hl, 0.06, BED, s)
        parts.append(_part((0, D / 2, hl + 0.04), (W / 2, D / 2, 0.04), BED, s))
        parts.append(_part((0, D / 2 + 0.03, hl + 0.08 + 0.1), (W / 2 - 0.03, D / 2 - 0.05, 0.1), BED, s2))
        hb = rng.uniform(0.7, 1.3)
        parts.append(_part((0, 0.03, hb / 2), (W / 2, 0.03, hb / 2), BED, s))
        top = hl + 0.28
    elif kind == 2:  # low platform bed, no headboard, duvet overhanging
        hp = rng.uniform(0.12, 0.25)
        parts = [_part((0, D / 2, hp / 2), (W / 2 - 0.05, D / 2 - 0.05, hp / 2), BED, s)]
        parts.append(_part((0, D / 2, hp + 0.12), (W / 2, D / 2, 0.12), BED, s2))
        top = hp + 0.24
    else:  # four-poster with a footboard
        hb = rng.uniform(0.9, 1.4)
        parts = [_part((0, D / 2, 0.2), (W / 2, D / 2, 0.2), BED, s), _part((0, D / 2 + 0.02, 0.5), (W / 2 - 0.04, D / 2 - 0.06, 0.1), BED, s2)]
        parts.append(_part((0, D - 0.03, 0.35), (W / 2, 0.03, 0.35), BED, s))
        ph = rng.uniform(1.4, 2.0)
        for sx in (-1, 1):
            for y in (0.04, D - 0.04):
                parts.append(_part((sx * (W / 2 - 0.04), y, ph / 2), (0.04, 0.04, ph / 2), BED, s))
        parts.append(_part((0, 0.03, hb / 2), (W / 2, 0.03, hb / 2), BED, s))
        top = 0.6
    for k in range(int(rng.integers(0, 3))):  # pillows / folded blankets
        px = (k - 0.5) * W / 2 if W > 1.3 else 0.0
        parts.append(_part((px, 0.3, top + 0.07), (min(0.3, W / 4), 0.16, 0.07), OBJECTS, _class_style(rng, OBJECTS)))
    return parts, W, D


# ---------------------------------------------------------------------------------------------
# sofas (wall items, back at y = 0)


def sofa(rng) -> tuple[list[dict], float, float]:
    kind = int(rng.integers(4))
    if kind == 0:
        return _sofa(rng)
    s = _class_style(rng, SOFA)
    if kind == 1:  # on legs, thin arms, separate seat cushions
        W, D = rng.uniform(1.2, 2.2), rng.uniform(0.75, 0.95)
        hl = rng.uniform(0.1, 0.2)
        parts = _legs(W, D, 0.0, hl, 0.05, SOFA, s, inset=0.03)
        parts.append(_part((0, D / 2, hl + 0.07), (W / 2, D / 2, 0.07), SOFA, s))
        n = int(rng.integers(2, 4))
        cw = (W - 0.2) / n
        sc = _class_style(rng, SOFA) if rng.random() < 0.5 else s
        for k in range(n):
            parts.append(_part((-W / 2 + 0.1 + cw * (k + 0.5), D / 2 + 0.08, hl + 0.14 + 0.07), (cw / 2 - 0.01, D / 2 - 0.1, 0.07), SOFA, sc))
        hb = rng.uniform(0.35, 0.6)
        parts.append(_part((0, 0.08, hl + 0.14 + hb / 2), (W / 2, 0.08, hb / 2), SOFA, s))
        for sx in (-1, 1):
            parts.append(_part((sx * (W / 2 - 0.04), D / 2, hl + 0.25), (0.04, D / 2, 0.11), SOFA, s))
        return parts, W, D
    if kind == 2:  # L-shaped sectional: a long seat and a chaise at one end
        W, D = rng.uniform(2.0, 2.8), rng.uniform(0.85, 1.0)
        ext = rng.uniform(0.6, 0.9)
        sx = rng.choice([-1, 1])
        parts = [_part((0, D / 2 + 0.1, 0.22), (W / 2, D / 2 - 0.1, 0.22), SOFA, s), _part((0, 0.1, 0.42), (W / 2, 0.1, 0.42), SOFA, s)]
        parts.append(_part((sx * (W / 2 - 0.4), D + ext / 2, 0.22), (0.4, ext / 2, 0.22), SOFA, s))
        return parts, W, D + ext
    # armless bench sofa / loveseat, low back
    W, D = rng.uniform(1.0, 1.8), rng.uniform(0.6, 0.8)
    parts = [_part((0, D / 2, 0.2), (W / 2, D / 2, 0.2), SOFA, s), _part((0, 0.07, 0.55), (W / 2, 0.07, 0.15), SOFA, s)]
    if rng.random() < 0.6:
        parts.append(_part((rng.uniform(-W / 4, W / 4), 0.25, 0.52), (0.18, 0.07, 0.15), OBJECTS, _class_style(rng, OBJECTS)))
    return parts, W, D


# ---------------------------------------------------------------------------------------------
# tables (free-standing, centred)


def table(rng, kind: str) -> tuple[list[dict], float, float, float]:
    form = int(rng.integers(4))
    if form == 0:
        return _table(rng, kind)
    Ht = rng.uniform(0.38, 0.5) if kind == "coffee" else rng.uniform(0.68, 0.8)
    s = _class_style(rng, TABLE)
    th = rng.uniform(0.025, 0.06)
    if form == 1:  # round top on a pedestal column and foot
        r = rng.uniform(0.35, 0.55) if kind == "coffee" else rng.uniform(0.45, 0.7)
        parts = cylinder((0, 0, Ht - th / 2), r, th / 2, TABLE, s)
        parts += cylinder((0, 0, (Ht - th) / 2), rng.uniform(0.04, 0.08), (Ht - th) / 2, TABLE, s)
        parts += cylinder((0, 0, 0.02), rng.uniform(0.2, 0.3), 0.02, TABLE, s)
        return parts, 2 * r, 2 * r, Ht
    W, D = (rng.uniform(0.8, 1.3), rng.uniform(0.45, 0.8)) if kind == "coffee" else (rng.uniform(0.9, 2.0), rng.uniform(0.6, 1.0))
    parts = [_part((0, 0, Ht - th / 2), (W / 2, D / 2, th / 2), TABLE, s)]
    if form == 2:  # trestle: two panel legs and a stretcher
        for sx in (-1, 1):
            parts.append(_part((sx * (W / 2 - 0.12), 0, (Ht - th) / 2), (0.03, D / 2 - 0.08, (Ht - th) / 2), TABLE, s))
        parts.append(_part((0, 0, 0.25), (W / 2 - 0.12, 0.03, 0.03), TABLE, s))
    else:  # apron and slim legs set in, or a lower shelf (coffee)
        leg = rng.uniform(0.03, 0.07)
        parts += [dict(p, center=p["center"] + np.array([0, -D / 2, 0])) for p in _legs(W, D, 0.0, Ht - th, leg, TABLE, s, inset=0.05)]
        parts.append(_part((0, 0, Ht - th - 0.05), (W / 2 - 0.05, D / 2 - 0.05, 0.05), TABLE, s))
        if kind == "coffee":
            parts.append(_part((0, 0, 0.12), (W / 2 - 0.06, D / 2 - 0.06, 0.015), TABLE, s))
    return parts, W, D, Ht


# ---------------------------------------------------------------------------------------------
# chairs (free-standing, centred, front +y)


def chair(rng, style: dict | None = None) -> tuple[list[dict], float, float]:
    kind = int(rng.integers(4))
    if kind == 0:
        return _chair(rng, style)
    s = style or _class_style(rng, CHAIR)
    W, D, hs = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.55), rng.uniform(0.42, 0.5)
    if kind == 1:  # slatted back, tapered legs set in
        parts = [_part((0, 0, hs - 0.02), (W / 2, D / 2, 0.02), CHAIR, s)]
        parts += [dict(p, center=p["center"] + np.array([0, -D / 2, 0])) for p in _legs(W, D, 0.0, hs - 0.04, 0.035, CHAIR, s, inset=0.02)]
        hb = rng.uniform(0.35, 0.55)
        for sx in (-1, 1):
            parts.append(_part((sx * (W / 2 - 0.03), -D / 2 + 0.02, hs + hb / 2), (0.02, 0.02, hb / 2), CHAIR, s))
        parts.append(_part((0, -D / 2 + 0.02, hs + hb - 0.04), (W / 2, 0.02, 0.04), CHAIR, s))
        for k in range(int(rng.integers(2, 5))):
            parts.append(_part((-W / 3 + k * 0.12, -D / 2 + 0.02, hs + hb / 2), (0.015, 0.012, hb / 2 - 0.05), CHAIR, s))
        return parts, W, D
    if kind == 2:  # upholstered armchair: a block seat, thick back and arms
        W, D = rng.uniform(0.7, 0.95), rng.uniform(0.7, 0.9)
        hs = rng.uniform(0.38, 0.45)
        parts = [
            _part((0, 0.05, hs / 2), (W / 2 - 0.1, D / 2 - 0.05, hs / 2), CHAIR, s),
            _part((0, -D / 2 + 0.1, rng.uniform(0.4, 0.5)), (W / 2, 0.1, 0.4), CHAIR, s),
        ]
        for sx in (-1, 1):
            parts.append(_part((sx * (W / 2 - 0.08), 0, 0.3), (0.08, D / 2, 0.3), CHAIR, s))
        return parts, W, D
    # round-seat chair on a cylinder column with a curved (two-box) back
    r = rng.uniform(0.2, 0.27)
    parts = cylinder((0, 0, hs - 0.03), r, 0.03, CHAIR, s)
    parts += cylinder((0, 0, (hs - 0.06) / 2), 0.035, (hs - 0.06) / 2, CHAIR, s)
    parts += cylinder((0, 0, 0.02), r * 0.9, 0.02, CHAIR, s)
    hb = rng.uniform(0.25, 0.4)
    for a in (-0.45, 0.45):
        parts.append(_part((np.sin(a) * r * 0.7, -np.cos(a) * r * 0.85, hs + hb / 2), (r * 0.4, 0.02, hb / 2), CHAIR, s) | {"yaw_local": a})
    return parts, 2 * r, 2 * r


def office_chair(rng) -> tuple[list[dict], float, float]:
    return _office_chair(rng) if rng.random() < 0.5 else chair(rng)


def stool(rng) -> tuple[list[dict], float, float]:
    if rng.random() < 0.5:
        return _stool(rng)
    r, hs = rng.uniform(0.15, 0.22), rng.uniform(0.45, 0.8)
    s = _class_style(rng, CHAIR)
    parts = cylinder((0, 0, hs - 0.03), r, 0.03, CHAIR, s)
    for k in range(3):  # three splayed legs
        a = 2 * np.pi * k / 3
        parts.append(_part((0.7 * r * np.cos(a), 0.7 * r * np.sin(a), (hs - 0.06) / 2), (0.02, 0.02, (hs - 0.06) / 2), CHAIR, s))
    return parts, 2 * r, 2 * r


# ---------------------------------------------------------------------------------------------
# storage, TVs


def cabinet(rng) -> tuple[list[dict], float, float, float]:
    kind = int(rng.integers(3))
    if kind == 0:
        return _cabinet(rng)
    s = _class_style(rng, FURNITURE)
    W, D = rng.uniform(0.5, 1.6), rng.uniform(0.35, 0.6)
    if kind == 1:  # a sideboard on legs
        hl, hb = rng.uniform(0.12, 0.3), rng.uniform(0.4, 0.7)
        parts = _legs(W, D, 0.0, hl, 0.04, FURNITURE, s, inset=0.03)
        parts.append(_part((0, D / 2, hl + hb / 2), (W / 2, D / 2, hb / 2), FURNITURE, s))
        return parts, W, D, hl + hb
    # a hutch: a deep base and a shallower, taller top with an open niche
    hb, ht = rng.uniform(0.7, 0.95), rng.uniform(0.7, 1.1)
    parts = [_part((0, D / 2, hb / 2), (W / 2, D / 2, hb / 2), FURNITURE, s), _part((0, D / 4, hb + 0.3 + ht / 2), (W / 2, D / 4, ht / 2), FURNITURE, s)]
    for sx in (-1, 1):
        parts.append(_part((sx * (W / 2 - 0.02), D / 4, hb + 0.15), (0.02, D / 4, 0.15), FURNITURE, s))
    return parts, W, D, hb + 0.3 + ht


def tv_stand(rng) -> tuple[list[dict], float, float, float]:
    if rng.random() < 0.5:
        return _tv_stand(rng)
    # a TV on its own foot on a low bench with legs, or on a narrow pedestal cabinet
    W, D, Hs = rng.uniform(0.8, 1.8), rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.7)
    s = _class_style(rng, FURNITURE)
    parts = _legs(W, D, 0.0, Hs - 0.05, 0.04, FURNITURE, s, inset=0.02) + [_part((0, D / 2, Hs - 0.025), (W / 2, D / 2, 0.025), FURNITURE, s)]
    tw = rng.uniform(0.5, min(1.4, W))
    th = tw * rng.uniform(0.5, 0.62)
    st = _class_style(rng, TVS)
    parts.append(_part((0, D / 2, Hs + 0.08 + th / 2), (tw / 2, rng.uniform(0.02, 0.06), th / 2), TVS, st))
    parts.append(_part((0, D / 2, Hs + 0.04), (0.15, 0.08, 0.04), TVS, st))
    return parts, W, D, Hs


def wall_tv(rng) -> tuple[list[dict], float, float]:
    parts, tw, d = _wall_tv(rng)
    if rng.random() < 0.5:  # on a bracket, standing off the wall
        off = rng.uniform(0.05, 0.15)
        p = parts[0]
        parts = [dict(p, center=p["center"] + np.array([0, off, 0]))]
        parts.append(
            _part((0, off / 2, p["center"][2]), (0.1, off / 2, 0.1), TVS, {k: p[k] for k in ("color_a", "color_b", "pattern", "pattern_scale", "phase")})
        )
        d = d + off
    return parts, tw, d


# ---------------------------------------------------------------------------------------------
# clutter and windows


def clutter_item(rng, z0: float = 0.0) -> tuple[list[dict], float, float]:
    """One OBJECTS item standing at height ``z0`` (centred): a box, a stack, a cylinder (vase,
    bin, bottle) or a bowl on a box."""
    s = _class_style(rng, OBJECTS)
    kind = int(rng.integers(4))
    if kind == 0:
        w, d, h = rng.uniform(0.08, 0.45), rng.uniform(0.08, 0.4), rng.uniform(0.05, 0.5)
        return [_part((0, 0, z0 + h / 2), (w / 2, d / 2, h / 2), OBJECTS, s)], w, d
    if kind == 1:  # a stack of 2-4 boxes of shrinking size, each turned
        parts, z, w = [], z0, rng.uniform(0.2, 0.45)
        for _ in range(int(rng.integers(2, 5))):
            h = rng.uniform(0.04, 0.15)
            parts.append(
                _part((rng.normal(0, 0.01), rng.normal(0, 0.01), z + h / 2), (w / 2, w * 0.35, h / 2), OBJECTS, _class_style(rng, OBJECTS))
                | {"yaw_local": rng.uniform(-0.3, 0.3)}
            )
            z += h
            w *= rng.uniform(0.75, 0.95)
        return parts, 0.5, 0.5
    if kind == 2:
        r, h = rng.uniform(0.04, 0.2), rng.uniform(0.1, 0.6)
        return cylinder((0, 0, z0 + h / 2), r, h / 2, OBJECTS, s), 2 * r, 2 * r
    w, h = rng.uniform(0.15, 0.35), rng.uniform(0.05, 0.2)
    parts = [_part((0, 0, z0 + h / 2), (w / 2, w / 2, h / 2), OBJECTS, s)]
    parts += cylinder((0, 0, z0 + h + 0.04), w * 0.45, 0.04, OBJECTS, _class_style(rng, OBJECTS))
    return parts, w, w


def window_frames(rng, windows: list[Window], lo: np.ndarray, hi: np.ndarray) -> list[dict]:
    """WINDOW-labelled frames in the room: a reveal (jambs, head, sill) ``0.1-0.3 m`` deep, an
    inner sill board and mullions across the opening, so a window is a thick structure with depth
    returns and not only the one-voxel pane in the wall (the glass stays in the shell)."""
    out: list[dict] = []
    for w in windows:
        depth = rng.uniform(0.1, 0.3)
        bar = rng.uniform(0.05, 0.1)
        s = _style(rng, (0.92, 0.92, 0.9) if rng.random() < 0.6 else (0.45, 0.32, 0.2), patterns=(0, 3, 5), scale=(0.05, 0.2))
        n_m = int(rng.integers(0, 3))
        am, ah = (w.a0 + w.a1) / 2, (w.a1 - w.a0) / 2
        zm, zh = (w.z0 + w.z1) / 2, (w.z1 - w.z0) / 2
        # in a wall frame: u along the wall, n into the room from the wall plane
        local = [
            ((w.a0 + bar / 2, zm), (bar / 2, zh), depth),  # jambs
            ((w.a1 - bar / 2, zm), (bar / 2, zh), depth),
            ((am, w.z1 - bar / 2), (ah, bar / 2), depth),  # head
            ((am, w.z0 + bar / 2), (ah + 0.05, bar / 2), depth + 0.05),  # sill, a little proud
        ]
        for k in range(n_m):  # mullions in the pane plane
            u = w.a0 + (k + 1) * (w.a1 - w.a0) / (n_m + 1)
            local.append(((u, zm), (0.025, zh), 0.06))
        for (u, z), (hu, hz), dep in local:
            if w.wall == 0:
                c, h = (lo[0] + dep / 2, u, z), (dep / 2, hu, hz)
            elif w.wall == 1:
                c, h = (hi[0] - dep / 2, u, z), (dep / 2, hu, hz)
            elif w.wall == 2:
                c, h = (u, lo[1] + dep / 2, z), (hu, dep / 2, hz)
            else:
                c, h = (u, hi[1] - dep / 2, z), (hu, dep / 2, hz)
            out.append(_part(c, h, WINDOW, s) | {"yaw": 0.0})
    return out
