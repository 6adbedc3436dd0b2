"""Temporal-Occ-ScanNet batching (TGSFormer supplementary, "Temporal-Occ-ScanNet Variant").

Frames are grouped by scene (keeping their order in the dataset, which is frame order for our
loaders), each scene is cut into consecutive fixed-length windows, and a window shorter than the
target length is padded *scene-consistently*: first with the frames just before it in the same
scene (nearest first), then with the frames just after it, and, if the scene has fewer frames
than the window, by repeating its frames in place (earlier frames get the extra copies), so the
window stays in temporal order: a 2-frame scene ``[a, b]`` in a 5-frame window gives
``[a, a, a, b, b]``. Windows are shuffled as whole groups, never frame by frame.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch

from tgsformer_core.errors import InputError


def pad_window(frames: list[int], start: int, stop: int, window: int) -> list[int]:
    """The window ``frames[start:stop]`` padded to ``window`` items with the rule above.

    Args:
        frames: one scene's dataset indices in temporal order.
        start, stop: the chunk's bounds in ``frames`` (``0 <= start < stop <= len(frames)``).
        window: target length (``>= 1``).
    """
    n = len(frames)
    if window < 1:
        raise InputError(f"window: expected >= 1, got {window}")
    if not 0 <= start < stop <= n:
        raise InputError(f"start, stop: expected 0 <= start < stop <= {n}, got {start}, {stop}")
    lo, hi = start, stop
    need = window - (hi - lo)
    while need > 0 and lo > 0:  # earlier neighbours first
        lo -= 1
        need -= 1
    while need > 0 and hi < n:  # then later ones
        hi += 1
        need -= 1
    span = frames[lo:hi]
    if need <= 0:
        return span
    m = len(span)  # the whole scene is shorter than the window: repeat frames in place
    reps = [window // m + (1 if i < window % m else 0) for i in range(m)]
    return [f for f, r in zip(span, reps) for _ in range(r)]


def scene_windows(frames: list[int], window: int) -> list[list[int]]:
    """All padded windows of one scene (consecutive chunks of ``window`` frames)."""
    return [pad_window(frames, s, min(s + window, len(frames)), window) for s in range(0, len(frames), window)]


class TemporalWindowSampler:
    """Batch sampler yielding fixed-length, scene-consistent windows of dataset indices.

    Args:
        scene_of_index: scene name of every dataset index (``dataset.scene_of_index()``).
        window: frames per window.
        shuffle: shuffle the order of windows (as groups) with ``seed`` and the epoch.
        seed: shuffle seed; :meth:`set_epoch` changes the permutation per epoch.

    Use as ``DataLoader(dataset, batch_sampler=sampler, collate_fn=collate_frames)``.
    """

    def __init__(self, scene_of_index: list[str], window: int, shuffle: bool = True, seed: int = 0) -> None:
        if window < 1:
            raise InputError(f"window: expected >= 1, got {window}")
        self.window = int(window)
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.epoch = 0
        by_scene: dict[str, list[int]] = {}
        for i, s in enumerate(scene_of_index):
            by_scene.setdefault(s, []).append(i)
        self.windows: list[list[int]] = [w for frames in by_scene.values() for w in scene_windows(frames, self.window)]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.windows)

    def __iter__(self) -> Iterator[list[int]]:
        order = range(len(self.windows))
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
            order = torch.randperm(len(self.windows), generator=g).tolist()
        for k in order:
            yield list(self.windows[k])
