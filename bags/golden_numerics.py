"""Judging a golden mismatch: float rounding at a threshold, or a real change?

The golden bag's outputs are a deterministic function of its inputs *given* every discrete
decision the network takes. Two kinds of decision sit on a threshold that float rounding can
cross on another CPU:

- **internal voxel keys** (``floor(x / voxel)`` in the GSE's sparse self-encoding, CAVF and the
  memory's hash, :mod:`tgsformer_core.geometry.voxel_decisions`): with millimetre depth one lifted
  Gaussian in 120 has a camera-frame ``z`` exactly on a 0.12 m face, and MKL's AVX-512 and AVX2
  ``sgemm`` kernels round the world -> camera transform to different sides of it. One such flip
  changes a Gaussian's sparse neighbourhood and moves class probabilities of nearby voxels by
  up to ~0.1 (measured: flipping one of the 38 near-face decisions of the golden replay, frame 3,
  reproduces the AVX-512 recording exactly on an AVX2 CPU; see the closing note of issue 23);
- **the output argmax** (empty vs a class, or class vs class): a voxel whose two best
  probabilities are within rounding of each other.

:func:`explain` therefore replays the inputs offline (the node's own pipeline, one thread) and
accepts a mismatch only when it is reproduced *exactly* by flipping at most ``max_flips``
internal decisions that lie within ``tol_ulps`` float32 epsilons of their face, after which every
voxel that still differs has a top-2 probability margin <= ``prob_tol``, at most
``max(min_threshold_flips, threshold_flip_fraction * voxels)`` per frame. Anything else (a weight
changed, a frame dropped, a class swapped) stays unexplained and fails the check.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tgsformer_core.numerics import machine_numerics

NUMERICS_FILE = "numerics.json"
"""Sidecar of the golden bag: the recording machine's numerics and near-threshold decisions."""

TOL_ULPS = 16.0
"""Internal decisions within this many float32 epsilons (of the point's largest coordinate, at
least 1 m) of a voxel face may be flipped. Measured on the golden replay: camera-frame means
differ by <= 1.4e-6 m (about 3-6 ulps at 2-5 m) between ``ATEN_CPU_CAPABILITY=default``,
``ONEDNN_MAX_CPU_ISA=SSE41``, ``MKL_CBWR=COMPATIBLE``, ``TGSFORMER_NATIVE=0`` and the defaults;
the decision that differs between the AVX-512 and AVX2 CPUs was 1.1 ulps from its face."""

PROB_TOL = 1e-4
"""A voxel may flip between classes (or empty) when its top-2 probability margin is at most this.
Measured: class probabilities differ by <= 4.8e-6 between the settings above; 20x that."""

MAX_FLIPS = 3
"""At most this many internal decisions flipped to explain a replay."""

MIN_THRESHOLD_FLIPS = 4
THRESHOLD_FLIP_FRACTION = 0.005
"""Per frame, at most ``max(4, 0.5% of the recorded voxels)`` output-threshold flips."""

VOXEL_M = 0.08


@dataclass
class MarginGrid:
    """Top-2 class probability margin of every voxel of one frame's local grid, by voxel key.

    The grid's voxel ``(i, j, k)`` has key ``first_key + (i, j, k)`` (checked when built), so a
    lookup is index arithmetic, not a table of every voxel."""

    first_key: np.ndarray  # [3] int64 key of voxel (0, 0, 0)
    margin: np.ndarray  # [X, Y, Z] float32

    @classmethod
    def from_probs(cls, probs: torch.Tensor, grid) -> MarginGrid:  # probs: [X, Y, Z, C]
        top2 = torch.topk(probs, 2, dim=-1).values
        margin = (top2[..., 0] - top2[..., 1]).numpy()
        keys = voxel_key(grid.centers().reshape(-1, 3).numpy()).reshape(*margin.shape, 3)
        first = keys[0, 0, 0]
        idx = np.stack(np.meshgrid(*[np.arange(n) for n in margin.shape], indexing="ij"), axis=-1)
        if not np.array_equal(keys, first + idx):
            raise ValueError("local grid: voxel keys are not first_key + index")
        return cls(first, margin)

    def get(self, key: tuple[int, int, int], default: float = np.inf) -> float:
        i = np.asarray(key, dtype=np.int64) - self.first_key
        if (i < 0).any() or (i >= self.margin.shape).any():
            return default
        return float(self.margin[tuple(i)])

    def below(self, threshold: float) -> dict[tuple[int, int, int], float]:
        """``{key: margin}`` of the voxels whose margin is below ``threshold``."""
        idx = np.argwhere(self.margin < threshold)
        return {tuple(int(v) for v in self.first_key + i): float(self.margin[tuple(i)]) for i in idx}


def voxel_set_of(xyz: np.ndarray, labels: np.ndarray, voxel_m: float = VOXEL_M) -> set[tuple[int, int, int, int]]:
    """``{(kx, ky, kz, label)}`` of voxel centres ``xyz: [N, 3]`` (metres) with ``labels: [N]``."""
    return {(a, b, c, int(lab)) for (a, b, c), lab in zip(voxel_key(xyz, voxel_m).tolist(), np.asarray(labels).tolist(), strict=True)}


@dataclass
class Replay:
    """One offline replay: per stamp the occupied voxel set and the local probabilities."""

    voxels: dict[int, set[tuple[int, int, int, int]]]
    margins: dict[int, MarginGrid]
    """Per stamp: top-2 probability margin of every local-grid voxel."""
    near: list[Any]
    """Near-face internal decisions seen (``NearFaceDecision``)."""
    frame_of_call: list[int]
    """Frame index of each ``voxel_keys`` call."""
    flipped: list[Any]


@dataclass
class Explanation:
    """Outcome of :func:`explain`."""

    explained: bool
    flips: list[Any] = field(default_factory=list)
    """Internal decisions flipped (``NearFaceDecision``, as seen on this machine)."""
    threshold_flips: dict[int, list[tuple[tuple[int, int, int, int], str, float]]] = field(default_factory=dict)
    """Per stamp: ``(voxel, 'recorded only' | 'replayed only', margin)`` tolerated at the argmax."""
    problems: list[str] = field(default_factory=list)
    runs: int = 0

    def summary(self) -> str:
        lines = []
        for d in self.flips:
            lines.append(
                f"internal decision flipped: {d.site} call {d.call} row {d.row} axis {'xyz'[d.axis]}: "
                f"{d.coord_m:.9f} m is {d.margin_m:.2e} m from a voxel face (key {d.key})"
            )
        n = sum(len(v) for v in self.threshold_flips.values())
        if n:
            worst = max(m for v in self.threshold_flips.values() for _, _, m in v)
            lines.append(f"output-threshold flips: {n} voxels, largest top-2 margin {worst:.2e} (tolerance {PROB_TOL:g})")
        return "\n".join(lines) + ("\n" if lines else "") + f"({self.runs} offline replays)"


def voxel_key(xyz: np.ndarray, voxel_m: float = VOXEL_M) -> np.ndarray:
    """``[N, 3]`` voxel centres (metres) -> ``[N, 3] int64`` keys ``floor(xyz / voxel_m)`` (float64).

    Centres lie half a voxel from every face, so the key is far from any rounding question."""
    return np.floor(np.asarray(xyz, dtype=np.float64) / voxel_m).astype(np.int64)


def input_frames(bag: Path) -> list:
    """The golden bag's synchronised input frames (``bags.run.BagFrame``), in stamp order."""
    from bags.run import iter_bag_frames

    return list(iter_bag_frames(Path(bag)))


def load_pipeline(checkpoint: str | None = None):
    from tgsformer_core.runtime.pipeline import MappingPipeline

    return MappingPipeline.from_checkpoint(checkpoint, device="cpu")


def replay_offline(pipeline, frames: list, flips=frozenset(), tol_ulps: float = TOL_ULPS, stop_after: int | None = None) -> Replay:
    """Run ``frames`` through ``pipeline`` (reset first, one torch thread, as the golden node)
    with the internal decisions ``flips`` (identities ``(call, row, axis)``) moved across their face."""
    from tgsformer_core.geometry.voxel_decisions import DecisionProbe

    captured: dict[str, Any] = {}
    model = pipeline.model
    orig_step = model.step

    def step(frame, memory, grid):
        out = orig_step(frame, memory, grid)
        captured["probs"], captured["grid"] = out.probs, grid
        return out

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    model.step = step
    voxels: dict[int, set] = {}
    margins: dict[int, MarginGrid] = {}
    frame_of_call: list[int] = []
    try:
        pipeline.reset()
        with DecisionProbe(tol_ulps=tol_ulps, flip=frozenset(flips)) as probe:
            for i, fr in enumerate(frames):
                if stop_after is not None and i > stop_after:
                    break
                res = pipeline.process(pipeline.make_frame(fr.rgb, fr.K, fr.T_world_cam, fr.depth_m, fr.stamp_ns))
                frame_of_call.extend([i] * (probe.calls - len(frame_of_call)))
                voxels[fr.stamp_ns] = voxel_set_of(res.centers, res.labels)
                margins[fr.stamp_ns] = MarginGrid.from_probs(captured["probs"], captured["grid"])
    finally:
        model.step = orig_step
        torch.set_num_threads(threads)
    return Replay(voxels, margins, list(probe.near), frame_of_call, list(probe.flipped))


def _recorded_sets(recorded: dict[int, dict[str, np.ndarray]]) -> dict[int, set]:
    return {s: voxel_set_of(cloud["xyz"], cloud["label"]) for s, cloud in recorded.items()}


def residual(
    recorded: dict[int, set], replay: Replay, recorded_margins: dict[int, dict] | None = None, prob_tol: float = PROB_TOL
) -> tuple[dict[int, list], dict[int, list], list[str]]:
    """Per stamp: mismatched voxels not within ``prob_tol`` of the argmax (on this machine's
    replay or in the recording's sidecar), the tolerated ones, and stamp-level problems."""
    problems = []
    if set(recorded) != set(replay.voxels):
        problems.append(f"stamps differ: recorded {sorted(recorded)} vs replayed {sorted(replay.voxels)}")
    bad: dict[int, list] = {}
    tolerated: dict[int, list] = {}
    for s in sorted(set(recorded) & set(replay.voxels)):
        a, b = recorded[s], replay.voxels[s]
        rec_m = (recorded_margins or {}).get(s, {})
        for v, side in [(v, "recorded only") for v in a - b] + [(v, "replayed only") for v in b - a]:
            m = min(replay.margins[s].get(v[:3], np.inf), rec_m.get(v[:3], np.inf))
            (tolerated if m <= prob_tol else bad).setdefault(s, []).append((v, side, float(m)))
        limit = max(MIN_THRESHOLD_FLIPS, int(THRESHOLD_FLIP_FRACTION * len(a)))
        if len(tolerated.get(s, [])) > limit:
            problems.append(f"stamp {s}: {len(tolerated[s])} output-threshold flips, more than the bound {limit} (of {len(a)} voxels)")
    return bad, tolerated, problems


def _first_bad_frame(stamps: list[int], bad: dict[int, list], problems: list[str]) -> int | None:
    if problems and not bad:
        return -1
    for i, s in enumerate(stamps):
        if bad.get(s):
            return i
    return None


def explain(
    recorded: dict[int, dict[str, np.ndarray]],
    frames: list,
    pipeline,
    recorded_margins: dict[int, dict] | None = None,
    max_flips: int = MAX_FLIPS,
    max_runs: int = 80,
    tol_ulps: float = TOL_ULPS,
    prob_tol: float = PROB_TOL,
    unflipped: Replay | None = None,
) -> Explanation:
    """Is ``recorded`` (occupancy clouds by stamp) what ``pipeline`` gives for ``frames`` up to
    float rounding at the thresholds? Greedy, frame by frame: at the first frame that still
    differs, try each near-face internal decision up to that frame (that frame's first, then earlier ones; smallest margin first) and
    keep the first flip (in that order) that leaves no unexplained voxel up to that frame.
    ``unflipped``: this machine's replay without flips, when the caller already has it."""
    rec = _recorded_sets(recorded)
    stamps = [fr.stamp_ns for fr in frames]
    if set(rec) != set(stamps):  # a frame more or less is never a rounding question
        return Explanation(False, problems=[f"stamps differ: recorded {sorted(rec)} vs the inputs' {sorted(stamps)}"])
    flips: frozenset = frozenset()
    runs = 1
    replay = unflipped if unflipped is not None else replay_offline(pipeline, frames, flips, tol_ulps)
    while True:
        bad, tolerated, problems = residual(rec, replay, recorded_margins, prob_tol)
        k = _first_bad_frame(stamps, bad, problems)
        if k is None:
            return Explanation(True, list(replay.flipped), tolerated, [], runs)
        if k < 0 or len(flips) >= max_flips or runs >= max_runs:
            break
        tried = {d.ident for d in replay.flipped}
        cands = sorted(
            (d for d in replay.near if d.ident not in tried and replay.frame_of_call[d.call] <= k),
            # a flip shows in its own frame first: the differing frame's decisions, then earlier ones
            key=lambda d: (-replay.frame_of_call[d.call], d.margin_m / max(abs(d.coord_m), 1.0)),
        )
        best = None
        for d in cands:
            if runs >= max_runs:
                break
            trial = replay_offline(pipeline, frames, flips | {d.ident}, tol_ulps, stop_after=k)
            runs += 1
            tb, _, _ = residual({s: v for s, v in rec.items() if s in trial.voxels}, trial, recorded_margins, prob_tol)
            if not any(tb.get(s) for s in stamps[: k + 1]):
                best = d
                break
        if best is None:
            break
        flips = flips | {best.ident}
        replay = replay_offline(pipeline, frames, flips, tol_ulps)
        runs += 1
    msgs = list(problems)
    for s in sorted(bad):
        vs = bad[s]
        msgs.append(
            f"stamp {s}: {sum(1 for _, side, _ in vs if side == 'recorded only')} recorded voxels missing, "
            f"{sum(1 for _, side, _ in vs if side == 'replayed only')} extra (of {len(rec.get(s, ()))}), "
            f"not within float rounding of a threshold (smallest top-2 margin {min(m for _, _, m in vs):.3g})"
        )
    if flips or replay.near:
        msgs.append(f"after flipping {len(flips)} of {len(replay.near)} near-face internal decisions (at most {max_flips}; {runs} offline replays)")
    return Explanation(False, list(replay.flipped), tolerated, msgs, runs)


def write_sidecar(bag: Path, pipeline, frames: list, checkpoint_sha256: str | None = None) -> Path:
    """``bag/numerics.json``: the recording machine's numerics and, per stamp, its near-face
    internal decisions and the voxels whose top-2 margin is below 1e-3 (key -> margin)."""
    replay = replay_offline(pipeline, frames)
    frames_out = {}
    for i, fr in enumerate(frames):
        near = [d for d in replay.near if replay.frame_of_call[d.call] == i]
        close = replay.margins[fr.stamp_ns].below(1e-3)
        frames_out[str(fr.stamp_ns)] = {
            "near_face_decisions": [
                {"site": d.site, "call": d.call, "row": d.row, "axis": d.axis, "coord_m": d.coord_m, "margin_m": d.margin_m, "key": d.key} for d in near
            ],
            "near_threshold_voxels": [[*k, m] for k, m in sorted(close.items())],
        }
    doc = {
        "about": "written by python -m bags.golden record; read by the golden check (bags/golden_numerics.py)",
        "tol_ulps": TOL_ULPS,
        "machine": machine_numerics(),
        "checkpoint_sha256": checkpoint_sha256,
        "frames": frames_out,
    }
    path = Path(bag) / NUMERICS_FILE
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def read_sidecar(bag: Path) -> dict[str, Any] | None:
    path = Path(bag) / NUMERICS_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def recorded_margins_from(sidecar: dict[str, Any] | None) -> dict[int, dict[tuple[int, int, int], float]]:
    if not sidecar:
        return {}
    return {int(s): {(int(a), int(b), int(c)): float(m) for a, b, c, m in f["near_threshold_voxels"]} for s, f in sidecar["frames"].items()}
