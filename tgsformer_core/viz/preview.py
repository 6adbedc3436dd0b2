"""A still picture of a Rerun recording, drawn with matplotlib (READMEs, CI logs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def render_preview_from_rrd(rrd_path: str | Path, png_path: str | Path, title: str = "") -> Path:
    """A still picture of a recording (for READMEs and CI logs, where no viewer can open).

    Reads back the last camera image and the last global map of ``rrd_path`` (entities
    ``world/camera/image`` and ``world/map``) and draws them with matplotlib: the image, a 3D view
    and a top-down view of the class-coloured map voxels.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image as PILImage
    from rerun.chunk import RrdReader

    from tgsformer_core.classes import CLASS_NAMES, PALETTE

    last_img, last_map, last_frame = None, None, -1
    for chunk in RrdReader(str(rrd_path)).stream():
        path = str(getattr(chunk, "entity_path", ""))
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if path.endswith("camera/image") and "EncodedImage:blob" in names:
            blob = batch.column("EncodedImage:blob").to_pylist()[-1]
            if blob:
                last_img = bytes(blob[0] if isinstance(blob, list) else blob)
        elif path.endswith("/map") and "Boxes3D:centers" in names:
            frame = (batch.column("frame").to_pylist() or [0])[-1] if "frame" in names else 0
            if frame is not None and frame >= last_frame:
                centers = batch.column("Boxes3D:centers").to_pylist()[-1]
                ids = batch.column("Boxes3D:class_ids").to_pylist()[-1]
                if centers:
                    last_map, last_frame = (np.asarray(centers, np.float32).reshape(-1, 3), np.asarray(ids, np.int64)), frame
    fig = plt.figure(figsize=(15, 4.6), dpi=100)
    ax0 = fig.add_subplot(1, 3, 1)
    if last_img is not None:
        ax0.imshow(PILImage.open(io.BytesIO(last_img)))
    ax0.set_title("camera (last frame)")
    ax0.axis("off")
    ax1 = fig.add_subplot(1, 3, 2, projection="3d")
    ax2 = fig.add_subplot(1, 3, 3)
    if last_map is not None:
        c, ids = last_map
        col = PALETTE[np.clip(ids, 0, len(PALETTE) - 1)] / 255.0
        ax1.scatter(c[:, 0], c[:, 1], c[:, 2], c=col, s=1.5, marker="s", depthshade=False)
        ax1.view_init(elev=35, azim=-60)
        ax1.set_box_aspect(np.ptp(c, axis=0) + 1e-3)
        order = np.argsort(c[:, 2])  # top-down: higher voxels drawn last, ceiling left out
        keep = order[ids[order] != 1]
        ax2.scatter(c[keep, 0], c[keep, 1], c=col[keep], s=2, marker="s")
        ax2.set_aspect("equal")
        present = sorted(set(ids.tolist()) - {0})
        handles = [plt.Line2D([], [], ls="", marker="s", color=PALETTE[k] / 255.0, label=CLASS_NAMES[k]) for k in present]
        ax2.legend(handles=handles, fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    ax1.set_title("global semantic map (3D)")
    ax2.set_title("global map, top-down (ceiling hidden)")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    return Path(png_path)
