"""Object layer: instances of the object classes as connected components of the global map.

An *object* is a 26-connected, class-consistent component of the block map's occupied voxels
(:class:`~tgsformer_core.mapping.block_map.BlockMap`) whose class is one of
:data:`OBJECT_CLASSES` (chair, bed, sofa, table, tvs, furniture, objects; never floor, wall,
ceiling, window) and whose voxels have class probability >= ``min_voxel_confidence``. Components
are tracked whatever their size; they are *reported* when they have at least ``min_voxels``
voxels and a mean class probability >= ``min_mean_confidence`` (:class:`ObjectConfig`).

Each reported object (:class:`MapObject`) has a centroid, a gravity-aligned oriented box (yaw
from the minimum-area rectangle of its voxel centres' xy footprint, z from the voxels, both
widened by one voxel so the box covers the voxels, not only their centres), voxel count, volume,
mean class probability, first / last seen stamps and a **stable id**.

Incremental update (:meth:`ObjectLayer.update`) from the blocks whose content changed (what
``BlockMap.take_changed`` returns):

1. the *affected* components are those with a voxel in a changed block or in one of its 26
   neighbour blocks (only those can touch a voxel of a changed block);
2. their voxels outside the changed blocks plus the object voxels now inside the changed blocks
   are relabelled into components (26-neighbourhood, same class);
3. the new components take the ids of the old ones by voxel overlap (same voxel, whatever the
   class: an id names a physical object whose class the map may revise),
   greedily, largest overlap first: an old component overlapping several new ones keeps its id on
   the largest and the others are new objects (a *split*); a new component overlapping several
   old ones takes the id of the largest overlap and the others retire (a *merge*); old
   components without overlap vanish.

No other component can change (none of its voxels is in or next to a changed block), so the
result is the components a full recomputation over the whole map finds
(tests/test_objects.py checks incremental == full on random maps), and the work follows the
changed blocks and the objects touching them, not the map size.

Dimension letters: M voxels, K components. Voxel keys are the packed global voxel indices of
:func:`tgsformer_core.geometry.cavf.pack_keys` (voxel ``i`` spans ``[i v, (i + 1) v)``); the
packing is linear, so ``key + delta`` is a neighbour's key.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
import torch

from tgsformer_core.checks import check_in_range
from tgsformer_core.classes import CLASS_NAMES
from tgsformer_core.errors import ConfigError, InputError
from tgsformer_core.geometry.cavf import KEY_BITS, pack_keys, unpack_keys

OBJECT_CLASSES: tuple[str, ...] = ("chair", "bed", "sofa", "table", "tvs", "furniture", "objects")
"""Classes whose components are objects (floor, wall, ceiling, window are structure)."""
OBJECT_LABELS: tuple[int, ...] = tuple(CLASS_NAMES.index(c) for c in OBJECT_CLASSES)

_STEP = np.array([1 << (2 * KEY_BITS), 1 << KEY_BITS, 1], dtype=np.int64)
_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) != (0, 0, 0)], dtype=np.int64)
_DELTAS_26 = _OFFSETS @ _STEP  # [26] packed-key deltas of the 26 neighbours
_DELTAS_FWD = _DELTAS_26[_DELTAS_26 > 0]  # [13] one of each neighbour pair
_DELTAS_27 = np.concatenate([[0], _DELTAS_26])


@dataclass
class ObjectConfig:
    """Thresholds of the object layer (the node's ``objects_*`` parameters)."""

    min_voxel_confidence: float = 0.3
    """A voxel takes part in an object only when its class probability is at least this."""
    min_voxels: int = 60
    """An object is reported when it has at least this many voxels (60 voxels: 31 litres at 0.08 m;
    tuned on the val scenes, docs/objects.md)."""
    min_mean_confidence: float = 0.4
    """An object is reported when the mean class probability of its voxels is at least this."""
    min_part_voxels: int = 400
    """A class-consistent part of a cluster (26-connected object voxels of any object class) is an
    object of its own only with at least this many voxels; smaller parts join the cluster's largest
    such part, and a cluster without one is one object of its probability-weighted majority class.
    1 = every class-consistent component is an object (no absorption). 400 (tuned on val): a bed or
    sofa part labelled table / furniture / objects by the map's noise stays in the bed or sofa."""
    reid_updates: int = 10
    """A vanished component's id is held this many updates: a new component (no overlap with a live
    one) that overlaps the vanished one's last voxels takes its id back (*re-identified*), so an
    object whose voxels dip below ``min_voxel_confidence`` for a few frames keeps its id. 0 = off
    (every vanished id retires for good)."""

    def __post_init__(self) -> None:
        check_in_range("min_voxel_confidence", self.min_voxel_confidence, 0.0, 1.0, error=ConfigError)
        check_in_range("min_mean_confidence", self.min_mean_confidence, 0.0, 1.0, error=ConfigError)
        for name in ("min_voxels", "min_part_voxels"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, int) or x < 1:
                raise ConfigError(f"{name}: expected an int >= 1, got {x!r}")
        x = self.reid_updates
        if isinstance(x, bool) or not isinstance(x, int) or x < 0:
            raise ConfigError(f"reid_updates: expected an int >= 0, got {x!r}")


@dataclass
class MapObject:
    """One reported object (world / map frame, metres)."""

    id: int
    """Stable id: kept while the object persists (by voxel overlap); an id that vanished is taken
    back only by a component overlapping its last voxels within ``reid_updates`` updates, never
    given to another object."""
    label: int
    """Class label (5..11, :data:`OBJECT_LABELS`)."""
    centroid_m: np.ndarray  # [3] float64 mean of the voxel centres
    center_m: np.ndarray  # [3] float64 centre of the oriented box
    size_m: np.ndarray  # [3] float64 box extent along its own x, y and world z
    yaw_rad: float
    """Box x axis = ``(cos yaw, sin yaw, 0)``; in ``[-pi/4, pi/4)``."""
    n_voxels: int
    volume_m3: float
    mean_probability: float
    first_seen_ns: int
    last_seen_ns: int

    @property
    def class_name(self) -> str:
        return CLASS_NAMES[self.label]

    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        """The box orientation (rotation about world z by :attr:`yaw_rad`), ROS order."""
        return (0.0, 0.0, math.sin(self.yaw_rad / 2), math.cos(self.yaw_rad / 2))

    def to_dict(self) -> dict:
        """JSON-ready dict (``tgsformer objects --json``)."""
        return {
            "id": self.id, "class": self.class_name, "label": self.label,
            "centroid_m": [round(float(x), 4) for x in self.centroid_m],
            "center_m": [round(float(x), 4) for x in self.center_m],
            "size_m": [round(float(x), 4) for x in self.size_m],
            "yaw_rad": round(float(self.yaw_rad), 5),
            "n_voxels": self.n_voxels, "volume_m3": round(self.volume_m3, 5),
            "mean_probability": round(self.mean_probability, 4),
            "first_seen_ns": self.first_seen_ns, "last_seen_ns": self.last_seen_ns,
        }  # fmt: skip


@dataclass
class _Component:
    keys: np.ndarray  # [M] int64 sorted packed voxel keys
    blocks: np.ndarray  # [M] int64 packed block key of each voxel
    label: int
    confidences: np.ndarray  # [M] float32 probability of each voxel's own class
    voxel_labels: np.ndarray  # [M] uint16 each voxel's own (map) class
    cluster: int  # the cluster (26-connected object voxels of any class) it is part of
    first_seen_ns: int
    last_seen_ns: int
    geometry: MapObject | None = None  # filled for components big enough to be reported


@dataclass
class ObjectEvents:
    """Object events: new ids, vanished ids, merges (ids retired into another), splits (new ids
    split off an old one), re-identifications (a vanished id taken back, not counted as created)."""

    created: int = 0
    removed: int = 0
    merges: int = 0
    splits: int = 0
    reidentified: int = 0

    def add(self, other: ObjectEvents) -> None:
        for name in ("created", "removed", "merges", "splits", "reidentified"):
            setattr(self, name, getattr(self, name) + getattr(other, name))


@dataclass
class UpdateStats(ObjectEvents):
    """What one :meth:`ObjectLayer.update` did."""

    changed_blocks: int = 0
    affected_components: int = 0
    relabelled_voxels: int = 0
    reported_changed: bool = False


@dataclass
class ObjectCounters(ObjectEvents):
    """Totals since the layer was made (or reset)."""

    updates: int = 0


# -- stateless functions ------------------------------------------------------------------------
def voxel_keys(ijk: np.ndarray) -> np.ndarray:
    """``[M, 3] int64`` global voxel indices -> ``[M] int64`` packed keys."""
    if ijk.ndim != 2 or ijk.shape[1] != 3:
        raise InputError(f"ijk: expected [M, 3], got {list(ijk.shape)}")
    return pack_keys(torch.from_numpy(np.ascontiguousarray(ijk, dtype=np.int64))).numpy()


def key_indices(keys: np.ndarray) -> np.ndarray:
    """Inverse of :func:`voxel_keys`."""
    return unpack_keys(torch.from_numpy(np.ascontiguousarray(keys, dtype=np.int64))).numpy()


def connected_components(keys: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Component index of each voxel: 26-connected and same label.

    Args:
        keys: ``[M] int64`` packed voxel keys, unique (any order).
        labels: ``[M]`` class of each voxel.

    Returns:
        ``[M] int64`` component index ``0..K-1``, numbered in the order of each component's
        smallest key (deterministic whatever the input order).
    """
    if keys.shape != labels.shape or keys.ndim != 1:
        raise InputError(f"keys, labels: expected two [M] arrays, got {list(keys.shape)} and {list(labels.shape)}")
    m = keys.shape[0]
    if m == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(keys, kind="stable")
    sk, sl = keys[order], labels[order]
    ea, eb = [], []
    for d in _DELTAS_FWD:
        q = sk + d
        j = np.searchsorted(sk, q)
        j_ok = j < m
        hit = np.zeros(m, bool)
        hit[j_ok] = sk[j[j_ok]] == q[j_ok]
        i = np.nonzero(hit)[0]
        i = i[sl[i] == sl[j[i]]]
        ea.append(i)
        eb.append(j[i])
    a = np.concatenate(ea)
    b = np.concatenate(eb)
    parent = np.arange(m, dtype=np.int64)
    while a.size:
        pa, pb = parent[a], parent[b]
        lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
        diff = lo != hi
        if not diff.any():
            break
        np.minimum.at(parent, hi[diff], lo[diff])  # hook roots onto the smaller root
        while True:  # pointer jumping: every voxel points at its root
            pp = parent[parent]
            if np.array_equal(pp, parent):
                break
            parent = pp
    _, comp_sorted = np.unique(parent, return_inverse=True)  # roots are the smallest sorted index
    out = np.empty(m, np.int64)
    out[order] = comp_sorted
    return out


def extract_objects(keys: np.ndarray, labels: np.ndarray, confidences: np.ndarray, min_part_voxels: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Objects of a set of object voxels (the module docstring's definition).

    Clusters are the 26-connected components of all the voxels (any object class); parts are the
    26-connected same-class components (each inside one cluster). A part with at least
    ``min_part_voxels`` voxels is *kept*: it is an object, and the cluster's other voxels join its
    largest kept part (ties: the part with the smallest key). A cluster without a kept part is one
    object whose class has the largest sum of voxel probabilities (ties: the lower label).

    Args:
        keys: ``[M] int64`` packed voxel keys, unique (any order).
        labels: ``[M]`` class of each voxel.
        confidences: ``[M]`` probability of each voxel's class.

    Returns:
        ``(object [M] int64 index 0..K-1 numbered by each object's smallest key, label [K] int64,
        cluster [K] int64 index 0..Q-1 of each object's cluster)``.
    """
    if keys.ndim != 1 or labels.shape != keys.shape or confidences.shape != keys.shape:
        raise InputError(f"keys, labels, confidences: expected three [M] arrays, got {list(keys.shape)}, {list(labels.shape)}, {list(confidences.shape)}")
    m = keys.shape[0]
    if m == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    labels = labels.astype(np.int64)
    part = connected_components(keys, labels)
    cl = connected_components(keys, np.zeros(m, np.int64))
    n_part, n_cl = int(part.max()) + 1, int(cl.max()) + 1
    p_size = np.bincount(part, minlength=n_part)
    p_label = np.zeros(n_part, np.int64)
    p_label[part] = labels
    p_cl = np.zeros(n_part, np.int64)
    p_cl[part] = cl
    kept = p_size >= min_part_voxels
    # each cluster's largest kept part (parts are numbered by smallest key: ties -> smallest key)
    best = np.full(n_cl, -1, np.int64)
    kp = np.nonzero(kept)[0]
    order = kp[np.lexsort((kp, -p_size[kp]))]  # by size desc, then part index
    rev = order[::-1]
    best[p_cl[rev]] = rev  # the last write per cluster wins: the first in ``order``
    target = np.where(kept[part], part, best[cl])  # [M] kept part of each voxel, -1 = none
    # clusters without a kept part: one object, probability-weighted majority class
    lone = target < 0
    obj_key = np.where(lone, n_part + cl, target)  # a kept part's index, or n_part + cluster index
    k_label = np.concatenate([p_label, np.zeros(n_cl, np.int64)])
    k_cl = np.concatenate([p_cl, np.arange(n_cl)])
    if lone.any():
        w = np.zeros((n_cl, int(labels.max()) + 1))
        np.add.at(w, (cl[lone], labels[lone]), confidences[lone].astype(np.float64))
        k_label[n_part:] = np.argmax(w, axis=1)  # ties: the lower label
    # number the objects by their smallest key
    uniq, inv = np.unique(obj_key, return_inverse=True)
    pos = np.empty(m, np.int64)
    pos[np.argsort(keys, kind="stable")] = np.arange(m)
    first = np.full(len(uniq), m, np.int64)
    np.minimum.at(first, inv, pos)
    rank = np.empty(len(uniq), np.int64)
    rank[np.argsort(first)] = np.arange(len(uniq))
    obj = rank[inv]
    o_label = np.empty(len(uniq), np.int64)
    o_label[rank] = k_label[uniq]
    o_cl = np.empty(len(uniq), np.int64)
    o_cl[rank] = k_cl[uniq]
    return obj, o_label, o_cl


def oriented_box(centers_m: np.ndarray, voxel_size_m: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Gravity-aligned box around voxels: ``(center [3], size [3], yaw)``.

    Yaw is that of the minimum-area rectangle of the xy voxel centres (one candidate per convex
    hull edge), folded into ``[-pi/4, pi/4)``; the extents cover the voxels (centres +- half a
    voxel along each box axis).

    Args:
        centers_m: ``[M, 3]`` voxel centres (M >= 1), metres.
    """
    if centers_m.ndim != 2 or centers_m.shape[1] != 3 or centers_m.shape[0] == 0:
        raise InputError(f"centers_m: expected [M >= 1, 3], got {list(centers_m.shape)}")
    xy = np.unique(np.round(centers_m[:, :2].astype(np.float64), 6), axis=0)
    hull = _convex_hull(xy)
    yaw = 0.0
    if len(hull) >= 3:
        e = np.roll(hull, -1, axis=0) - hull
        ang = np.mod(np.arctan2(e[:, 1], e[:, 0]), np.pi / 2)
        ang = np.unique(np.round(ang, 9))
        c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
        u = hull[:, 0][None] * c + hull[:, 1][None] * s  # [A, H] coordinates along each box x
        w = -hull[:, 0][None] * s + hull[:, 1][None] * c
        area = (u.max(1) - u.min(1) + voxel_size_m) * (w.max(1) - w.min(1) + voxel_size_m)
        yaw = float(ang[int(np.argmin(area))])
    if yaw >= np.pi / 4:
        yaw -= np.pi / 2
    c, s = math.cos(yaw), math.sin(yaw)
    u = xy[:, 0] * c + xy[:, 1] * s
    w = -xy[:, 0] * s + xy[:, 1] * c
    # a voxel's half extent along a rotated axis is v/2 (|cos| + |sin|); v/2 keeps boxes tight
    half = voxel_size_m / 2
    u0, u1, w0, w1 = u.min() - half, u.max() + half, w.min() - half, w.max() + half
    z0, z1 = float(centers_m[:, 2].min()) - half, float(centers_m[:, 2].max()) + half
    cu, cw = (u0 + u1) / 2, (w0 + w1) / 2
    center = np.array([cu * c - cw * s, cu * s + cw * c, (z0 + z1) / 2])
    size = np.array([u1 - u0, w1 - w0, z1 - z0])
    return center, size, yaw


def _convex_hull(xy: np.ndarray) -> np.ndarray:
    """``[H, 2]`` counter-clockwise hull of unique sorted-able points (monotone chain)."""
    pts = xy[np.lexsort((xy[:, 1], xy[:, 0]))]
    if len(pts) <= 2:
        return pts

    def half(points):
        out: list = []
        for p in points:
            while len(out) >= 2 and (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0]) <= 1e-12:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def box_corners(center_m: np.ndarray, size_m: np.ndarray, yaw_rad: float) -> np.ndarray:
    """``[8, 3]`` corners of a gravity-aligned box."""
    s = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)]) * size_m
    c, si = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.stack([c * s[:, 0] - si * s[:, 1], si * s[:, 0] + c * s[:, 1], s[:, 2]], 1) + center_m


def objects_json(objects: Iterable[MapObject]) -> str:
    """``{"objects": [...]}`` JSON text of ``objects`` (:meth:`MapObject.to_dict` each)."""
    import json

    return json.dumps({"objects": [o.to_dict() for o in objects]}, indent=2) + "\n"


# -- the layer ----------------------------------------------------------------------------------
class ObjectLayer:
    """Objects of a :class:`~tgsformer_core.mapping.block_map.BlockMap`, kept up to date from its
    changed blocks (see the module docstring). One owner calls :meth:`update`; not thread-safe.

    Args:
        cfg: thresholds (:class:`ObjectConfig`).
    """

    def __init__(self, cfg: ObjectConfig | None = None) -> None:
        self.cfg = cfg or ObjectConfig()
        self.counters = ObjectCounters()
        self.version = 0
        """Incremented whenever the reported objects change (publish on change)."""
        self._comps: dict[int, _Component] = {}
        self._block_comps: dict[int, set[int]] = {}
        self._cluster_comps: dict[int, set[int]] = {}
        self._next_id = 1
        self._next_cluster = 0
        self._rebuild = False
        self._vanished: dict[int, tuple[np.ndarray, int, int]] = {}
        """id -> (sorted voxel keys when it vanished, the update count then, first seen stamp):
        ids a new component may take back within ``reid_updates`` updates."""

    # -- configuration / state ---------------------------------------------------------------
    def configure(self, cfg: ObjectConfig) -> None:
        """New thresholds: the next :meth:`update` recomputes every block (ids kept by overlap)."""
        if cfg != self.cfg:
            voxel_rule = (cfg.min_voxel_confidence, cfg.min_voxels, cfg.min_part_voxels) != (self.cfg.min_voxel_confidence, self.cfg.min_voxels, self.cfg.min_part_voxels)
            self.cfg = replace(cfg)
            self._rebuild = self._rebuild or voxel_rule
            self.version += 1

    def reset(self) -> None:
        self._comps.clear()
        self._block_comps.clear()
        self._cluster_comps.clear()
        self._vanished.clear()
        self.counters = ObjectCounters()
        self._rebuild = False
        self.version += 1

    def __len__(self) -> int:
        """Reported objects."""
        return sum(1 for c in self._comps.values() if self._reported(c))

    @property
    def n_components(self) -> int:
        """Tracked components, reported or not."""
        return len(self._comps)

    def _reported(self, c: _Component) -> bool:
        return c.geometry is not None and c.geometry.mean_probability >= self.cfg.min_mean_confidence

    def objects(self) -> list[MapObject]:
        """The reported objects, by id."""
        return [c.geometry for _, c in sorted(self._comps.items()) if self._reported(c)]

    def object_keys(self, object_id: int) -> np.ndarray:
        """``[M] int64`` sorted packed voxel keys of a tracked component."""
        return self._comps[object_id].keys

    def partition(self) -> list[tuple[int, tuple[int, ...]]]:
        """Every tracked component as ``(label, voxel keys)``, sorted: comparable across layers."""
        return sorted((c.label, tuple(c.keys.tolist())) for c in self._comps.values())

    # -- queries -----------------------------------------------------------------------------
    def find(self, class_name: str = "", point_m: Iterable[float] | None = None, radius_m: float = 0.0, max_results: int = 0) -> list[tuple[MapObject, float]]:
        """Reported objects of ``class_name`` ('' = any object class) as ``(object, distance)``:
        nearest centroid to ``point_m`` first (within ``radius_m`` when > 0), or by decreasing
        mean probability (distance 0) without a point; at most ``max_results`` (0 = all)."""
        if class_name and class_name not in OBJECT_CLASSES:
            raise InputError(f"class_name: expected '' or one of {', '.join(OBJECT_CLASSES)}, got {class_name!r}")
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise InputError(f"radius_m: expected a finite number >= 0, got {radius_m!r}")
        objs = [o for o in self.objects() if not class_name or o.class_name == class_name]
        if point_m is None:
            out = [(o, 0.0) for o in sorted(objs, key=lambda o: (-o.mean_probability, o.id))]
        else:
            p = np.asarray(list(point_m), dtype=np.float64)
            if p.shape != (3,) or not np.isfinite(p).all():
                raise InputError(f"point_m: expected 3 finite numbers, got {p.tolist()}")
            d = [(o, float(np.linalg.norm(o.centroid_m - p))) for o in objs]
            out = sorted((x for x in d if radius_m <= 0 or x[1] <= radius_m), key=lambda x: (x[1], x[0].id))
        return out[:max_results] if max_results > 0 else out

    # -- the update --------------------------------------------------------------------------
    def update(self, bm, changed: Iterable[int], stamp_ns: int = 0) -> UpdateStats:
        """Bring the objects up to date after ``bm``'s ``changed`` blocks (packed block keys)
        changed content; ``stamp_ns`` becomes the first / last seen stamp of what changed."""
        ch = set(int(k) for k in changed)
        if self._rebuild:
            ch |= set(bm.blocks) | set(self._block_comps)
            self._rebuild = False
        st = UpdateStats(changed_blocks=len(ch))
        self.counters.updates += 1
        if not ch:
            return st
        ch_arr = np.array(sorted(ch), dtype=np.int64)
        near = np.unique((ch_arr[:, None] + _DELTAS_27[None]).ravel())
        touched = {cid for b in near.tolist() for cid in self._block_comps.get(b, ())}
        # whole clusters: absorption depends on every part of a cluster
        affected = sorted({cid for t in touched for cid in self._cluster_comps[self._comps[t].cluster]})
        st.affected_components = len(affected)
        # voxels: the affected components' outside the changed blocks + the changed blocks' new ones
        old = [self._comps[c] for c in affected]
        parts_k, parts_b, parts_l, parts_c = [], [], [], []
        for c in old:
            keep = ~np.isin(c.blocks, ch_arr)
            parts_k.append(c.keys[keep])
            parts_b.append(c.blocks[keep])
            parts_l.append(c.voxel_labels[keep])
            parts_c.append(c.confidences[keep])
        nk, nb, nl, nc = self._object_voxels(bm, ch_arr)
        keys = np.concatenate(parts_k + [nk])
        blocks = np.concatenate(parts_b + [nb])
        labels = np.concatenate(parts_l + [nl])
        confs = np.concatenate(parts_c + [nc])
        st.relabelled_voxels = int(keys.shape[0])
        comp, obj_label, obj_cluster = extract_objects(keys, labels, confs, self.cfg.min_part_voxels)
        n_new = int(comp.max()) + 1 if comp.size else 0
        # overlap of each new component with each old one: same voxel key (any class)
        pairs: dict[tuple[int, int], int] = {}
        if old and n_new:
            ok = np.concatenate([c.keys for c in old])
            oid = np.concatenate([np.full(len(c.keys), cid, np.int64) for cid, c in zip(affected, old)])
            o_order = np.argsort(ok, kind="stable")
            ok, oid = ok[o_order], oid[o_order]
            j = np.searchsorted(ok, keys)
            j_ok = j < len(ok)
            hit = np.zeros(len(keys), bool)
            hit[j_ok] = ok[j[j_ok]] == keys[j_ok]
            if hit.any():
                pk = comp[hit] * (self._next_id + 1) + oid[j[hit]]
                u, cnt = np.unique(pk, return_counts=True)
                for p, n in zip(u.tolist(), cnt.tolist()):
                    pairs[(p // (self._next_id + 1), p % (self._next_id + 1))] = n
        # greedy association, largest overlap first (ties: older id, then lower component)
        new_id: dict[int, int] = {}
        taken: set[int] = set()
        for (k, oidx), _n in sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0][1], kv[0][0])):
            if k in new_id or oidx in taken:
                continue
            new_id[k] = oidx
            taken.add(oidx)
        sources: dict[int, list[int]] = {}
        for k, o in pairs:
            sources.setdefault(k, []).append(o)
        new_with_overlap = set(sources)
        old_with_overlap = {o for _, o in pairs}
        st.splits = sum(1 for k in new_with_overlap if k not in new_id)
        st.merges = sum(1 for o in old_with_overlap if o not in taken)
        st.removed = sum(1 for o in affected if o not in taken)
        reid = self._reidentify(keys, comp, n_new, new_id, taken)
        st.reidentified = len(reid)
        # replace the affected components
        first_seen: dict[int, int] = {}
        for cid in affected:
            c = self._comps.pop(cid)
            first_seen[cid] = c.first_seen_ns
            members = self._cluster_comps.get(c.cluster)
            if members is not None:
                members.discard(cid)
                if not members:
                    del self._cluster_comps[c.cluster]
            for b in np.unique(c.blocks).tolist():
                s = self._block_comps.get(b)
                if s is not None:
                    s.discard(cid)
                    if not s:
                        del self._block_comps[b]
        reported_before = {cid: self._comps_geometry_key(c) for cid, c in zip(affected, old) if self._reported(c)}
        old_by_id = dict(zip(affected, old))
        order = np.argsort(comp, kind="stable")
        bounds = np.searchsorted(comp[order], np.arange(n_new + 1))
        reported_after: dict[int, tuple] = {}
        for k in range(n_new):
            idx = order[bounds[k] : bounds[k + 1]]
            kk = keys[idx]
            so = np.argsort(kk)
            idx = idx[so]
            cid = new_id.get(k)
            in_changed = bool(np.isin(blocks[idx], ch_arr).any())
            if cid is None and k in reid:
                cid, fs = reid[k]
                ls = int(stamp_ns)
            elif cid is None:
                cid = self._next_id
                self._next_id += 1
                st.created += 1
                # a split part keeps the earliest stamp of what it came from
                fs = min([first_seen[o] for o in sources.get(k, [])], default=int(stamp_ns))
                ls = int(stamp_ns)
            else:
                prev = old_by_id[cid]
                fs = min([prev.first_seen_ns] + [first_seen[o] for o in sources[k]])
                ls = int(stamp_ns) if in_changed else prev.last_seen_ns
            c = _Component(keys[idx], blocks[idx], int(obj_label[k]), confs[idx], labels[idx], self._next_cluster + int(obj_cluster[k]), fs, ls)
            c.geometry = self._geometry(cid, c, bm.voxel_size_m)
            self._comps[cid] = c
            self._cluster_comps.setdefault(c.cluster, set()).add(cid)
            for b in np.unique(c.blocks).tolist():
                self._block_comps.setdefault(b, set()).add(cid)
            if self._reported(c):
                reported_after[cid] = self._comps_geometry_key(c)
        self._next_cluster += int(obj_cluster.max()) + 1 if n_new else 0
        if self.cfg.reid_updates > 0:
            for cid, c in zip(affected, old):
                if cid not in taken:
                    self._vanished[cid] = (c.keys, self.counters.updates, c.first_seen_ns)  # a component's keys are sorted
        st.reported_changed = reported_before != reported_after
        if st.reported_changed:
            self.version += 1
        self.counters.add(st)
        return st

    def _reidentify(self, keys: np.ndarray, comp: np.ndarray, n_new: int, new_id: dict[int, int], taken: set[int]) -> dict[int, tuple[int, int]]:
        """New components without a live id (``k`` not in ``new_id``) that overlap the last voxels
        of an id vanished in the last ``reid_updates`` updates take it back, greedily by overlap
        (ties: older id). Expired ids are dropped. Returns ``{component: (id, first seen stamp)}``.

        Args:
            keys: ``[M]`` int64 packed voxel keys of this update's relabelled voxels.
            comp: ``[M]`` their new component index (0 .. n_new - 1).
        """
        now = self.counters.updates
        for cid in [c for c, (_, t, _) in self._vanished.items() if now - t > self.cfg.reid_updates]:
            del self._vanished[cid]
        if not self._vanished or not n_new:
            return {}
        free = ~np.isin(comp, np.array(list(new_id), dtype=np.int64))
        vids = [v for v in self._vanished if v not in taken]
        if not vids or not free.any():
            return {}
        vk = np.concatenate([self._vanished[v][0] for v in vids])
        vt = np.concatenate([np.full(len(self._vanished[v][0]), self._vanished[v][1], np.int64) for v in vids])
        vi = np.concatenate([np.full(len(self._vanished[v][0]), v, np.int64) for v in vids])
        # a voxel held by several vanished ids votes for the one that held it last
        order = np.lexsort((-vt, vk))
        vk, vi = vk[order], vi[order]
        first = np.ones(len(vk), bool)
        first[1:] = vk[1:] != vk[:-1]
        vk, vi = vk[first], vi[first]
        fk, fc = keys[free], comp[free]
        j = np.searchsorted(vk, fk)
        ok = j < len(vk)
        hit = np.zeros(len(fk), bool)
        hit[ok] = vk[j[ok]] == fk[ok]
        if not hit.any():
            return {}
        base = int(vi.max()) + 1
        u, cnt = np.unique(fc[hit] * base + vi[j[hit]], return_counts=True)
        pairs = [(int(n), int(p % base), int(p // base)) for p, n in zip(u.tolist(), cnt.tolist())]
        out: dict[int, tuple[int, int]] = {}
        used: set[int] = set()
        for _n, vid, k in sorted(pairs, key=lambda p: (-p[0], p[1], p[2])):
            if k in out or vid in used:
                continue
            out[k] = (vid, self._vanished[vid][2])
            used.add(vid)
        for vid in used:
            del self._vanished[vid]
        return out

    def rebuild(self, bm, stamp_ns: int = 0) -> UpdateStats:
        """Recompute every block of ``bm`` (ids kept by overlap): the full recomputation."""
        self._rebuild = True
        return self.update(bm, (), stamp_ns)

    @staticmethod
    def _comps_geometry_key(c: _Component) -> tuple:
        g = c.geometry
        return (c.label, c.keys.tobytes(), c.confidences.tobytes(), g.first_seen_ns if g else 0)

    def _object_voxels(self, bm, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(voxel keys, block keys, labels, confidences)`` of the object voxels of ``keys``'s blocks."""
        ks = [k for k in keys.tolist() if k in bm.blocks]
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint16), np.zeros(0, np.float32))
        if not ks:
            return empty
        B = bm.block_voxels
        blks = [bm.blocks[k] for k in ks]
        counts = np.array([len(b) for b in blks], np.int64)
        f = np.concatenate([b.index for b in blks]).astype(np.int64)
        lab = np.concatenate([b.labels for b in blks])
        conf = np.concatenate([b.confidences for b in blks])
        bkey = np.repeat(np.array(ks, np.int64), counts)
        keep = np.isin(lab, OBJECT_LABELS) & (conf >= self.cfg.min_voxel_confidence)
        if not keep.any():
            return empty
        f, lab, conf, bkey = f[keep], lab[keep], conf[keep], bkey[keep]
        b3 = key_indices(bkey)
        ijk = b3 * B + np.stack([f // (B * B), (f // B) % B, f % B], 1)
        return voxel_keys(ijk), bkey, lab.astype(np.uint16), conf.astype(np.float32)

    def _geometry(self, cid: int, c: _Component, voxel_size_m: float) -> MapObject | None:
        n = len(c.keys)
        if n < self.cfg.min_voxels:
            return None
        centers = (key_indices(c.keys) + 0.5) * voxel_size_m
        center, size, yaw = oriented_box(centers, voxel_size_m)
        return MapObject(
            id=cid, label=c.label, centroid_m=centers.mean(0), center_m=center, size_m=size, yaw_rad=yaw,
            n_voxels=n, volume_m3=n * voxel_size_m**3, mean_probability=float(c.confidences.mean()),
            first_seen_ns=c.first_seen_ns, last_seen_ns=c.last_seen_ns,
        )  # fmt: skip
