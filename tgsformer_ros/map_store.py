"""Map persistence of the mapper node: ``~/save_map``, ``load_map_on_start``, ``save_map_on_shutdown``.

Every operation takes the model lock (the worker may be mid-frame) and reports instead of
raising: a bad path or a full disk must not take the node down.
"""

from __future__ import annotations

import threading
from pathlib import Path


class MapStore:
    """Saves / loads the pipeline's Gaussian memory.

    Args:
        pipeline: the node's :class:`~tgsformer_core.runtime.pipeline.MappingPipeline`.
        lock: the node's model lock (held while the memory is read or replaced).
        logger: an rclpy logger.
    """

    def __init__(self, pipeline, lock: threading.Lock, logger) -> None:
        self.pipeline = pipeline
        self.lock = lock
        self.logger = logger

    def save(self, path: str) -> tuple[bool, str]:
        """Write the memory to ``path`` (atomically, see ``GaussianMemory.save``): ``(ok, message)``."""
        if not path:
            return False, "parameter map_path is empty: set it (ros2 param set <node> map_path /path/map.safetensors)"
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            with self.lock:
                self.pipeline.save_map(path)
                n = self.pipeline.num_primitives
        except Exception as e:  # noqa: BLE001 -- a bad path / full disk is reported, the node goes on
            return False, f"could not save map to {path}: {type(e).__name__}: {e}"
        return True, f"saved {n} primitives to {path}"

    def load_at_start(self, path: str) -> None:
        p = Path(path)
        if not p.exists():
            self.logger.warning(f"load_map_on_start: {p} does not exist; starting with an empty map")
            return
        try:
            with self.lock:
                self.pipeline.load_map(p)
            self.logger.info(f"loaded map {p} ({self.pipeline.num_primitives} primitives)")
        except Exception as e:  # noqa: BLE001 -- a corrupt file leaves the node with an empty map
            self.logger.error(f"could not load map {p}: {type(e).__name__}: {e}; starting with an empty map (the file is left untouched)")

    def save_on_shutdown(self, path: str) -> None:
        ok, message = self.save(path)
        if ok:
            self.logger.info(f"on shutdown: {message}")
        else:
            self.logger.error(f"on shutdown: {message}")
