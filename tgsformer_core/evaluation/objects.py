"""Object-level evaluation on synthetic rooms: the object layer against the generator's instances.

Ground truth (:func:`gt_objects`): one object per (placed item, class) of the room's furniture
boxes (``BoxSet.instance``; a desk with a monitor is a table and a tvs), made of the global
ground-truth voxels of that class whose centre lies in one of that item's boxes of that class.
Its centroid and gravity-aligned box come from those voxels with the same
:func:`~tgsformer_core.mapping.objects.oriented_box` the predictions use. An object counts
(*valid*) when at least :data:`MIN_OBSERVED_FRACTION` of its voxels were observed
(``mask_in_global`` of a processed frame) and it has at least :data:`GT_MIN_VOXELS` voxels; a
prediction that matches only a non-valid object is ignored (neither TP nor FP).

Prediction (embodied protocol, as ``tgsformer eval``): each scene streamed through
``model.step`` with a fresh memory; after every frame the changed primitives re-splat the
block map (:class:`~tgsformer_core.mapping.block_map.BlockMap`) and the object layer is updated
from the changed blocks, exactly as the node does. The final objects are scored:

- per class, greedy one-to-one matching (closest first) of predictions to valid objects of the
  same class at centroid distance <= 0.3 m, and separately at 3-D box IoU >= 0.25;
  precision = TP / (TP + FP), recall = TP / (TP + FN);
- id switches: after every frame each valid object is matched (0.3 m rule) to the current
  objects; a switch is a frame where it is matched to another id than the last time it was matched.

``python -m tgsformer_core.evaluation.objects --data D [--data D2 ...]`` prints the table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tgsformer_core.classes import CLASS_NAMES, IGNORE_INDEX
from tgsformer_core.mapping.objects import OBJECT_CLASSES, OBJECT_LABELS, ObjectConfig, box_corners, oriented_box

CENTROID_TOL_M = 0.3
IOU_MIN = 0.25
MIN_OBSERVED_FRACTION = 0.5
GT_MIN_VOXELS = 10
"""A ground-truth object counts only with at least this many voxels (fixed: tuning the layer's
``min_voxels`` must not change which objects count)."""
UNKNOWN_FRACTION = 0.5
"""An unmatched prediction with more than this fraction of its voxels in unknown space (outside
the scene's grid or on 255 voxels) is counted apart (``unknown_space``), not as a false positive."""


@dataclass
class GTObject:
    instance: int
    label: int
    centroid_m: np.ndarray  # [3]
    center_m: np.ndarray  # [3]
    size_m: np.ndarray  # [3]
    yaw_rad: float
    n_voxels: int
    voxel_index: np.ndarray  # [M, 3] int64 global-grid indices of its voxels

    @property
    def class_name(self) -> str:
        return CLASS_NAMES[self.label]


def gt_objects(room, global_labels: np.ndarray, origin_m: np.ndarray, voxel_size_m: float) -> list[GTObject]:
    """Ground-truth objects of ``room`` on its global grid (``global_labels: [X, Y, Z]``)."""
    boxes = room.boxes
    out = []
    dims = np.array(global_labels.shape)
    for inst in np.unique(boxes.instance).tolist():
        if inst < 0:
            continue
        for lab in np.unique(boxes.label[boxes.instance == inst]).tolist():
            if lab not in OBJECT_LABELS:
                continue
            sel: list[np.ndarray] = []
            for b in np.nonzero((boxes.instance == inst) & (boxes.label == lab))[0].tolist():
                # the voxeliser's rule (data/_voxelize.py): a box thinner than a voxel along an
                # axis is thickened to one voxel (table tops and legs, TV panels), centres inside
                he = np.maximum(boxes.half[b], 0.5 * voxel_size_m) + 1e-6
                c = box_corners(boxes.center[b], 2 * he, float(boxes.yaw[b]))
                lo = np.clip(np.floor((c.min(0) - origin_m) / voxel_size_m).astype(int), 0, dims)
                hi = np.clip(np.ceil((c.max(0) - origin_m) / voxel_size_m).astype(int) + 1, 0, dims)
                if (hi <= lo).any():
                    continue
                g = np.stack(np.meshgrid(*[np.arange(a, z) for a, z in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
                p = origin_m + (g + 0.5) * voxel_size_m - boxes.center[b]
                cs, sn = math.cos(boxes.yaw[b]), math.sin(boxes.yaw[b])
                u, w = p[:, 0] * cs + p[:, 1] * sn, -p[:, 0] * sn + p[:, 1] * cs
                inside = (np.abs(u) <= he[0]) & (np.abs(w) <= he[1]) & (np.abs(p[:, 2]) <= he[2])
                g = g[inside]
                sel.append(g[global_labels[g[:, 0], g[:, 1], g[:, 2]] == lab])
            if not sel:
                continue
            g = np.unique(np.concatenate(sel), axis=0)
            if len(g) == 0:
                continue
            centers = origin_m + (g + 0.5) * voxel_size_m
            center, size, yaw = oriented_box(centers, voxel_size_m)
            out.append(GTObject(int(inst), int(lab), centers.mean(0), center, size, yaw, len(g), g))
    return out


# -- box IoU ------------------------------------------------------------------------------------
def _clip(poly: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of convex ``poly`` left of the directed edge a -> b."""
    if len(poly) == 0:
        return poly
    side = (b[0] - a[0]) * (poly[:, 1] - a[1]) - (b[1] - a[1]) * (poly[:, 0] - a[0])
    out = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if side[i] >= 0:
            out.append(poly[i])
        if (side[i] >= 0) != (side[j] >= 0):
            t = side[i] / (side[i] - side[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out).reshape(-1, 2)


def _area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def box_iou(c1, s1, y1: float, c2, s2, y2: float) -> float:
    """3-D IoU of two gravity-aligned boxes (centre, size, yaw)."""
    r1 = box_corners(np.asarray(c1), np.asarray(s1), y1)[[0, 4, 6, 2], :2]  # counter-clockwise footprint
    r2 = box_corners(np.asarray(c2), np.asarray(s2), y2)[[0, 4, 6, 2], :2]
    inter = r1
    for i in range(4):
        inter = _clip(inter, r2[i], r2[(i + 1) % 4])
    dz = min(c1[2] + s1[2] / 2, c2[2] + s2[2] / 2) - max(c1[2] - s1[2] / 2, c2[2] - s2[2] / 2)
    vi = _area(inter) * max(0.0, dz)
    v1, v2 = float(np.prod(s1)), float(np.prod(s2))
    return vi / (v1 + v2 - vi) if vi > 0 else 0.0


# -- matching -----------------------------------------------------------------------------------
def _match(preds, gts, score) -> list[tuple[int, int]]:
    """Greedy one-to-one matching of same-class pairs whose ``score(p, g)`` (lower = better) is
    not None, best first: ``[(pred index, gt index)]``."""
    cand = []
    for i, p in enumerate(preds):
        for j, g in enumerate(gts):
            if p.label == g.label:
                s = score(p, g)
                if s is not None:
                    cand.append((s, i, j))
    used_p, used_g, out = set(), set(), []
    for _, i, j in sorted(cand):
        if i not in used_p and j not in used_g:
            used_p.add(i)
            used_g.add(j)
            out.append((i, j))
    return out


def _dist(p, g):
    d = float(np.linalg.norm(p.centroid_m - g.centroid_m))
    return d if d <= CENTROID_TOL_M else None


def _iou(p, g):
    v = box_iou(p.center_m, p.size_m, p.yaw_rad, g.center_m, g.size_m, g.yaw_rad)
    return -v if v >= IOU_MIN else None


@dataclass
class Counts:
    tp: dict = field(default_factory=lambda: dict.fromkeys(OBJECT_CLASSES, 0))
    fp: dict = field(default_factory=lambda: dict.fromkeys(OBJECT_CLASSES, 0))
    fn: dict = field(default_factory=lambda: dict.fromkeys(OBJECT_CLASSES, 0))
    unknown: dict = field(default_factory=lambda: dict.fromkeys(OBJECT_CLASSES, 0))
    """Unmatched predictions in unknown space (not FP; :data:`UNKNOWN_FRACTION`)."""

    def add(self, preds, valid, invalid, score, in_unknown=None) -> None:
        m = _match(preds, valid, score)
        matched = {i for i, _ in m}
        ignored = {i for i, _ in _match([p for k, p in enumerate(preds) if k not in matched], invalid, score)}
        rest = [k for k in range(len(preds)) if k not in matched]
        ignored_idx = {rest[i] for i in ignored}
        for i, _ in m:
            self.tp[preds[i].class_name] += 1
        for k, p in enumerate(preds):
            if k not in matched and k not in ignored_idx:
                if in_unknown is not None and in_unknown[k]:
                    self.unknown[p.class_name] += 1
                else:
                    self.fp[p.class_name] += 1
        got = {j for _, j in m}
        for j, g in enumerate(valid):
            if j not in got:
                self.fn[g.class_name] += 1

    def table(self) -> dict:
        out = {}
        for c in OBJECT_CLASSES:
            tp, fp, fn, un = self.tp[c], self.fp[c], self.fn[c], self.unknown[c]
            out[c] = {"tp": tp, "fp": fp, "fn": fn, "precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None,
                      "unknown_space": un, "precision_strict": tp / (tp + fp + un) if tp + fp + un else None}  # fmt: skip
        return out


@dataclass
class SceneRecord:
    """One val scene streamed through the model: ground truth and, per frame, the content of the
    blocks that changed (so the object layer can be replayed with any thresholds)."""

    scene: str
    shape: str
    voxel_size_m: float
    gts: list  # [GTObject]
    observed_fraction: list  # [float] per GT object
    frames: list  # per frame: {packed block key: Block or None (removed)}
    global_labels: np.ndarray  # [X, Y, Z] ground-truth labels
    origin_m: np.ndarray  # [3] world corner of the global grid


def record_scenes(data: Path, checkpoint: str | None = None, max_scenes: int | None = None, progress: bool = True) -> list[SceneRecord]:
    """Stream the val scenes of ``data`` through the model (embodied protocol, fresh memory per
    scene) and record what the object layer is fed after every frame (module docstring)."""
    import torch

    from tgsformer_core.data.embodied import EmbodiedScanNetDataset
    from tgsformer_core.data.occscannet import frame_from_batch
    from tgsformer_core.data.synthetic import SyntheticConfig, scene_room
    from tgsformer_core.mapping.block_map import BlockMap
    from tgsformer_core.models.checkpoint import load_checkpoint, shipped_checkpoint

    meta = json.loads((Path(data) / "synthetic_config.json").read_text())
    scfg = SyntheticConfig(**meta["config"])
    model, _ = load_checkpoint(checkpoint or shipped_checkpoint(), device="cpu")
    model.eval()
    ds = EmbodiedScanNetDataset(data, split="val", image_hw=tuple(model.cfg.image_hw))
    n = len(ds) if max_scenes is None else min(max_scenes, len(ds))
    out = []
    for si in range(n):
        scene = ds[si]
        index = int(scene["scene"][5:9]) - 9000
        room, _ = scene_room("val", index, int(meta["seed"]), scfg)
        labels = scene["global_labels"].numpy()
        origin = scene["global_origin"].numpy().astype(np.float64)
        v = float(scene["voxel_size_m"])
        gts = gt_objects(room, labels, origin, v)
        observed = np.zeros(labels.shape, bool)
        for fr in scene["frames"]:
            observed |= fr["mask_in_global"].numpy().astype(bool)
        frac = [float(observed[g.voxel_index[:, 0], g.voxel_index[:, 1], g.voxel_index[:, 2]].mean()) for g in gts]
        memory = model.new_memory()
        memory.track_changes()
        bm = BlockMap(v)
        frames = []
        with torch.no_grad():
            for fr in scene["frames"]:
                batch = {k: (x[None] if isinstance(x, torch.Tensor) else [x]) for k, x in fr.items()}
                model.step(frame_from_batch(batch), memory, None)
                bm.update(memory.drain_changes(), memory.query_box)
                frames.append({k: bm.blocks.get(k) for k in bm.take_changed()})
        out.append(SceneRecord(scene["scene"], room.shape, v, gts, frac, frames, labels, origin))
        if progress:
            print(f"  recorded {scene['scene']} ({room.shape}): {len(frames)} frames, {len(gts)} GT objects", file=sys.stderr, flush=True)
    return out


def _valid_split(rec: SceneRecord) -> tuple[list, list]:
    ok = [f >= MIN_OBSERVED_FRACTION and g.n_voxels >= GT_MIN_VOXELS for g, f in zip(rec.gts, rec.observed_fraction)]
    return [g for g, k in zip(rec.gts, ok) if k], [g for g, k in zip(rec.gts, ok) if not k]


def replay_scene(rec: SceneRecord, cfg: ObjectConfig, on_frame=None):
    """Feed ``rec``'s frames to a fresh object layer as the node does (one incremental update per
    frame); ``on_frame(layer, t)`` after each. Returns ``(layer, block map, update ms per frame)``."""
    from tgsformer_core.mapping.block_map import BlockMap
    from tgsformer_core.mapping.objects import ObjectLayer

    bm = BlockMap(rec.voxel_size_m)
    layer = ObjectLayer(cfg)
    ms = []
    for t, changed in enumerate(rec.frames):
        for k, b in changed.items():
            if b is None:
                bm.blocks.pop(k, None)
            else:
                bm.blocks[k] = b
        t1 = time.perf_counter()
        layer.update(bm, list(changed), t)
        ms.append((time.perf_counter() - t1) * 1e3)
        if on_frame is not None:
            on_frame(layer, t)
    return layer, bm, ms


def score_records(records: list[SceneRecord], cfg: ObjectConfig | None = None, data: str = "", progress: bool = True) -> dict:
    """Replay every recorded scene with ``cfg`` and score the final objects (module docstring)."""
    cfg = cfg or ObjectConfig()
    by_dist, by_iou = Counts(), Counts()
    switches, valid_total, scenes, update_ms = 0, 0, [], []
    t0 = time.perf_counter()
    for rec in records:
        valid, invalid = _valid_split(rec)
        last_id: dict[int, int] = {}
        sw = [0]

        def on_frame(layer, t, valid=valid, last_id=last_id, sw=sw):
            objs = layer.objects()
            for i, j in _match(objs, valid, _dist):
                if j in last_id and last_id[j] != objs[i].id:
                    sw[0] += 1
                last_id[j] = objs[i].id

        layer, _, ms = replay_scene(rec, cfg, on_frame)
        update_ms += ms
        objs = layer.objects()
        unk = [in_unknown_space(rec, layer.object_keys(o.id)) for o in objs]
        by_dist.add(objs, valid, invalid, _dist, unk)
        by_iou.add(objs, valid, invalid, _iou, unk)
        switches += sw[0]
        valid_total += len(valid)
        scenes.append({"scene": rec.scene, "shape": rec.shape, "gt_objects": len(rec.gts), "valid": len(valid), "predicted": len(objs), "id_switches": sw[0]})
        if progress:
            print(f"  {rec.scene} ({rec.shape}): {len(valid)} valid GT objects of {len(rec.gts)}, {len(objs)} predicted, {sw[0]} id switches", file=sys.stderr, flush=True)
    return {
        "data": str(data), "scenes": scenes, "centroid_0.3m": by_dist.table(), "iou_0.25": by_iou.table(),
        "id_switches": switches, "valid_gt_objects": valid_total, "object_config": dict(cfg.__dict__), "seconds": round(time.perf_counter() - t0, 1),
        "update_ms_mean": round(float(np.mean(update_ms)), 2) if update_ms else 0.0,
    }  # fmt: skip


def evaluate_objects(
    data: Path, checkpoint: str | None = None, max_scenes: int | None = None, cfg: ObjectConfig | None = None, progress: bool = True, analyse: bool = False
) -> dict:
    """Run the object evaluation on the val scenes of a generated dataset (module docstring);
    with ``analyse``, also :func:`analyse_records` (``"analysis"``) and its :func:`coverage_summary`."""
    t0 = time.perf_counter()
    records = record_scenes(data, checkpoint, max_scenes, progress)
    res = score_records(records, cfg, str(data), progress)
    if analyse:
        res["analysis"] = analyse_records(records, cfg)
        res["coverage"] = coverage_summary(res["analysis"])
    res["seconds"] = round(time.perf_counter() - t0, 1)
    return res


FOCUS_CLASSES: tuple[str, ...] = ("bed", "sofa", "table")
"""The classes of the quality goal; :func:`analyse_records` looks at these."""


def _gt_lookup(rec: SceneRecord, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth under packed world voxel keys: ``(GT object index or -1 (none) or -2 (outside
    the scene's grid) [M], GT label [M], 0 outside)``."""
    from tgsformer_core.mapping.objects import key_indices

    inst = np.full(rec.global_labels.shape, -1, np.int64)
    for gi, g in enumerate(rec.gts):
        inst[g.voxel_index[:, 0], g.voxel_index[:, 1], g.voxel_index[:, 2]] = gi
    v = rec.voxel_size_m
    g = np.round(((key_indices(keys) + 0.5) * v - rec.origin_m) / v - 0.5).astype(np.int64)
    ok = ((g >= 0) & (g < np.array(rec.global_labels.shape))).all(1)
    gi = np.full(len(keys), -2, np.int64)
    gl = np.zeros(len(keys), np.int64)
    gi[ok] = inst[g[ok, 0], g[ok, 1], g[ok, 2]]
    gl[ok] = rec.global_labels[g[ok, 0], g[ok, 1], g[ok, 2]]
    return gi, gl


def in_unknown_space(rec: SceneRecord, keys: np.ndarray) -> bool:
    """Whether more than :data:`UNKNOWN_FRACTION` of the voxels ``keys`` lie where the ground truth
    knows nothing: outside the scene's grid or on unknown (255) voxels (beyond the walls, under
    the floor, in an L / U room's cut-outs), where the voxel metrics ignore them too."""
    gi, gl = _gt_lookup(rec, keys)
    return bool(((gi == -2) | (gl == IGNORE_INDEX)).mean() > UNKNOWN_FRACTION)


def analyse_records(records: list[SceneRecord], cfg: ObjectConfig | None = None) -> dict:
    """What the layer makes of each counted bed / sofa / table, and what its false positives of
    those classes are (docs/objects.md, "Analysis").

    Per counted GT object: ``map_coverage`` = fraction of its voxels that the final map holds as
    an object voxel of its class (an upper bound on what any extraction can find), the reported
    objects with >= 3 voxels on it (class, voxels, centroid error) and whether it was matched.
    Per unmatched prediction: ``unknown_space`` (:func:`in_unknown_space`), ``free_space`` (most voxels GT-empty), ``structure`` (GT
    wall / floor / ceiling / window), ``fragment_same_class`` (most voxels on a GT object of its
    class), ``other_class`` (on a GT object of another class); GT objects that do not count are
    named so."""
    from tgsformer_core.mapping.objects import OBJECT_LABELS as OL

    cfg = cfg or ObjectConfig()
    focus = {CLASS_NAMES.index(c) for c in FOCUS_CLASSES}
    gts_out, fps_out = [], []
    for rec in records:
        layer, bm, _ = replay_scene(rec, cfg)
        valid, _ = _valid_split(rec)
        objs = layer.objects()
        m = _match(objs, valid, _dist)
        by_gt = {id(valid[j]): objs[i] for i, j in m}
        matched = {objs[i].id for i, _ in m}
        comp_gt = {o.id: _gt_lookup(rec, layer.object_keys(o.id)) for o in objs}
        centers, labels, conf = bm.occupied(cfg.min_voxel_confidence)
        from tgsformer_core.mapping.objects import voxel_keys

        pk = voxel_keys(np.floor(centers / rec.voxel_size_m).astype(np.int64))
        pgi, _ = _gt_lookup(rec, pk)
        for g in valid:
            if g.label not in focus:
                continue
            gi = rec.gts.index(g)
            cover = int(((pgi == gi) & (labels == g.label) & np.isin(labels, OL)).sum()) / g.n_voxels
            pieces = []
            for o in objs:
                n_on = int((comp_gt[o.id][0] == gi).sum())
                if n_on >= 3:
                    pieces.append({"class": o.class_name, "voxels": o.n_voxels, "on_gt": n_on, "centroid_err_m": round(float(np.linalg.norm(o.centroid_m - g.centroid_m)), 2)})
            mo = by_gt.get(id(g))
            gts_out.append({"scene": rec.scene, "class": g.class_name, "gt_voxels": g.n_voxels, "map_coverage": round(cover, 2), "pieces": sorted(pieces, key=lambda p: -p["on_gt"]),
                            "matched": mo is not None, "matched_err_m": round(float(np.linalg.norm(mo.centroid_m - g.centroid_m)), 2) if mo else None})  # fmt: skip
        for o in objs:
            if o.label not in focus or o.id in matched:
                continue
            gi, gl = comp_gt[o.id]
            top = int(np.bincount(gi + 2).argmax()) - 2
            if in_unknown_space(rec, layer.object_keys(o.id)):
                kind = "unknown_space"
            elif top == -1:
                lab = int(np.bincount(gl[gi == -1]).argmax())
                kind = "free_space" if lab == 0 else ("structure" if lab not in OL else "unassigned_object_voxels")
            else:
                gt = rec.gts[top]
                kind = ("fragment_same_class" if gt.label == o.label else "other_class") + ("" if gt in valid else "_of_uncounted")
            fps_out.append({"scene": rec.scene, "class": o.class_name, "voxels": o.n_voxels, "mean_probability": round(o.mean_probability, 2),
                            "centroid_z_m": round(float(o.centroid_m[2]), 2), "kind": kind})  # fmt: skip
    return {"gt": gts_out, "fp": fps_out}


LOW_COVERAGE = 0.2
"""A counted object whose map coverage (:func:`analyse_records`) is below this is one the map
(the model) has almost no voxel of in its class: no extraction can be expected to find it."""


def coverage_summary(analysis: dict) -> dict:
    """Per focus class of :func:`analyse_records`' ``gt`` rows: ``counted``, ``matched`` (at
    0.3 m), ``low_coverage`` (map coverage < :data:`LOW_COVERAGE`: the model's share of the misses)
    and ``mapped_unmatched`` (coverage >= that, still unmatched: the extraction's share)."""
    out = {}
    for c in FOCUS_CLASSES:
        rows = [g for g in analysis["gt"] if g["class"] == c]
        low = [g for g in rows if g["map_coverage"] < LOW_COVERAGE]
        out[c] = {
            "counted": len(rows),
            "matched": sum(g["matched"] for g in rows),
            "low_coverage": len(low),
            "mapped_unmatched": sum(1 for g in rows if g["map_coverage"] >= LOW_COVERAGE and not g["matched"]),
        }
    return out


def format_object_table(res: dict, title: str) -> str:
    def f(x):
        return "-" if x is None else f"{x:.2f}"

    lines = [f"{title}: {len(res['scenes'])} scenes, {res['valid_gt_objects']} valid GT objects, {res['id_switches']} id switches", "",
             "| class | P @0.3 m | R @0.3 m | TP / FP / FN @0.3 m | unknown space | P strict @0.3 m | P @IoU0.25 | R @IoU0.25 | TP / FP / FN @IoU0.25 |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for c in OBJECT_CLASSES:
        a, b = res["centroid_0.3m"][c], res["iou_0.25"][c]
        left = f"| {c} | {f(a['precision'])} | {f(a['recall'])} | {a['tp']} / {a['fp']} / {a['fn']} | {a['unknown_space']} | {f(a['precision_strict'])} |"
        lines.append(left + f" {f(b['precision'])} | {f(b['recall'])} | {b['tp']} / {b['fp']} / {b['fn']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tgsformer_core.evaluation.objects", description="Object-level evaluation on generated synthetic val scenes.")
    p.add_argument("--data", type=Path, action="append", required=True, help="a generated dataset (tgsformer generate); repeat for several")
    p.add_argument("--checkpoint", default=None, help="default: the shipped tiny model")
    p.add_argument("--max-scenes", type=int, default=None)
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    p.add_argument("--analyse", action="store_true", help="also the per-object analysis of bed / sofa / table (map coverage, pieces, false positives)")
    args = p.parse_args(argv)
    results = []
    for d in args.data:
        r = evaluate_objects(d, args.checkpoint, args.max_scenes, analyse=args.analyse)
        results.append(r)
        print(format_object_table(r, str(d)) + "\n")
        for c, row in r.get("coverage", {}).items():
            print(f"{c}: {row['counted']} counted, {row['matched']} matched, {row['low_coverage']} with map coverage < {LOW_COVERAGE}, {row['mapped_unmatched']} mapped but unmatched")
    if args.out:
        args.out.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
