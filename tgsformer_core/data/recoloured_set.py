"""A class-recoloured copy of an Occ-ScanNet-format dataset (issue 24): a *choosing* set for
palette independence.

Every frame's image goes through the training-time class-region recolouring
(:func:`~tgsformer_core.data.class_recolour.class_recolour`, labels from the frame's own depth,
pose and target by :func:`~tgsformer_core.data.class_recolour.recolour_labels` under the same
config), with one seeded
generator per frame; every other file (depth, pickles, the EmbodiedOcc tree, the generator's
config) is hard-linked, so both protocols evaluate the same scenes, labels and cameras as the
source, only with the classes' colours drawn apart.

It uses a rule the training stream uses (the recolouring), not ``unseen_appearance``'s (a
permutation of the class palettes before rendering, from a generator no training stream draws
from), so choosing a run on a recoloured val set leaves ``unseen_appearance`` unseen.

    python -m tgsformer_core.data.recoloured_set --src data/synth2_val8 --out data/synth2_val8_rc --seed 1
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from tgsformer_core.data._io import load_frame
from tgsformer_core.data.class_recolour import ClassRecolourConfig, add_recolour_arguments, class_recolour, recolour_config_from_args, recolour_labels
from tgsformer_core.errors import DataError, InputError

MANIFEST = "recoloured_set.json"
"""The copy's record of its source, seed and recolouring strength."""


def frame_seed(seed: int, scene: str, frame: str) -> int:
    """The generator seed of one frame: fixed by ``(seed, scene, frame)``, not by the order frames
    are visited in."""
    return (seed * 1_000_003 + zlib.crc32(f"{scene}/{frame}".encode())) % (2**63)


def recolour_frame(
    occ_root: Path,
    scene: str,
    frame: str,
    seed: int,
    config: ClassRecolourConfig,
) -> tuple[Path, np.ndarray]:
    """``(image path, [H, W, 3] uint8 RGB)``: the frame's image at its stored size, recoloured."""
    f = load_frame(occ_root, scene, frame, None)  # the stored size
    labels = recolour_labels(f["depth"], f["K"], f["T_world_cam"], f["voxel_origin"], f["target"], config)
    g = torch.Generator().manual_seed(frame_seed(seed, scene, frame))
    out = class_recolour(f["image"], labels, g, config)  # [3, H, W] in [0, 1]
    return Path(f["image_path"]), (out.permute(1, 2, 0).numpy() * 255.0 + 0.5).clip(0, 255).astype(np.uint8)


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:  # another filesystem, or no hard links there
        shutil.copy2(src, dst)


def recolour_dataset(
    src: Path,
    out: Path,
    seed: int,
    config: ClassRecolourConfig | None = None,
    jpeg_quality: int = 92,
    progress: bool = True,
) -> dict:
    """Write the recoloured copy of ``src`` to ``out`` (which must not exist yet) and return its
    manifest (also written to ``out / MANIFEST``). Images are written at ``jpeg_quality`` (the
    synthetic generator's 92); the source's images are JPEGs already, so the copy's are encoded
    twice."""
    cfg = config or ClassRecolourConfig(p_class=1.0)
    src, out = Path(src), Path(out)
    occ_src = src / "occscannet"
    if not (occ_src / "gathered_data").is_dir():
        raise InputError(f"{src}: no occscannet/gathered_data (expected an Occ-ScanNet-format dataset root)")
    if out.exists():
        raise InputError(f"{out}: exists; the copy is written to a new folder only")
    frames = sorted((p.parent.name, p.stem) for p in (occ_src / "gathered_data").glob("*/*.pkl"))
    if not frames:
        raise DataError(f"{occ_src / 'gathered_data'}: no frame pickles")
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    recoloured: dict[Path, np.ndarray] = {}
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc=f"recolouring {src.name}", unit="frame")
    for scene, frame in it:
        img_path, rgb = recolour_frame(occ_src, scene, frame, seed, cfg)
        recoloured[img_path.resolve()] = rgb
    for path in sorted(p for p in src.rglob("*") if p.is_file()):
        dst = tmp / path.relative_to(src)
        rgb = recoloured.get(path.resolve())
        if rgb is None:
            _link_or_copy(path, dst)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(rgb).save(dst, format="JPEG", quality=jpeg_quality)
    manifest = {
        "source": str(src),
        "seed": seed,
        "class_recolour": asdict(cfg),
        "jpeg_quality": jpeg_quality,
        "frames": len(frames),
        "rule": "tgsformer_core.data.class_recolour (the training rule: recolour_labels, class_recolour), one generator per frame (frame_seed)",
    }
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.rename(out)
    return manifest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tgsformer_core.data.recoloured_set", description=__doc__.split("\n\n")[0])
    p.add_argument("--src", required=True, help="Occ-ScanNet-format dataset root (e.g. data/synth2_val8)")
    p.add_argument("--out", required=True, help="new folder for the copy")
    p.add_argument("--seed", type=int, default=1)
    add_recolour_arguments(p, "--", ClassRecolourConfig(p_class=1.0), rename={"p_class": "p-class"})
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    try:
        cfg = recolour_config_from_args(args)
        manifest = recolour_dataset(Path(args.src), Path(args.out), args.seed, cfg, progress=args.progress)
    except (InputError, DataError) as e:
        print(f"recoloured_set: {e}", file=sys.stderr)
        return 2
    print(json.dumps(manifest, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
