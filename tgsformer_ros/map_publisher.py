"""The mapper's global-map outputs, built and published off the worker thread.

Topics (all latched: reliable + transient_local, depth 1, in ``map_frame``):

``~/map`` (PointCloud2)
    The full snapshot: every occupied voxel of the block-sparse global map (occupancy cloud
    layout of :mod:`msg_conversions.pointcloud`).
``~/map_updates`` (PointCloud2, same layout)
    Only the blocks whose content changed since the previous publish. For each changed block
    it first carries one *clear point*: ``label = 0`` (the empty class, never an occupied voxel)
    at the block's centre, with ``confidence`` = the block's edge in metres. A consumer keeping
    its own copy drops every voxel inside that cube (``floor(p / edge)`` is the block index), then
    adds the occupied points that follow (a block emptied by the update has no points after its
    clear point). Applying every update in order to an empty map gives ``~/map``.
``~/map_markers`` (MarkerArray)
    One ``CUBE_LIST`` per (block, class) with a stable id (``ns = "map"``), one colour per class
    (``colors`` empty), sent only for the (block, class) pairs that changed, with ``DELETE`` for
    those that vanished, so RViz redraws only those. Every ``map_markers_full_period_s`` (and
    after a reset, a load or a decimation change) every marker is resent, so a late-joining
    viewer converges. Past ``max_marker_voxels`` voxels the cubes are decimated (every k-th voxel
    of each block); the first time and whenever k changes this is logged, and the diagnostics
    carry ``map_marker_decimation``.
``~/objects`` (vision_msgs/Detection3DArray) and ``~/object_markers`` (MarkerArray)
    The object layer (:class:`~tgsformer_core.mapping.objects.ObjectLayer`), brought up to date
    from the same changed blocks right after the re-splat and published only when the reported
    objects changed (and after a reset / load); markers carry ``DELETE`` for vanished objects
    (:mod:`msg_conversions.detections`). Off with ``publish_objects: false``.

Threading: :class:`MapPublisher` runs its own thread. Each period it takes the model lock only
to gather a consistent snapshot (``MappingPipeline.map_prepare``: the journal of changed
primitives plus copies of the primitives the dirty blocks need), releases it, re-splats the dirty
blocks and builds / publishes the messages while the worker maps the next frame.
:meth:`MapPublisher.request` publishes at once (after ``load_map_on_start`` and ``~/reset``).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from visualization_msgs.msg import MarkerArray

from msg_conversions.markers import cube_list_marker, delete_all_marker, delete_marker, marker_array_from_occupancy
from msg_conversions.pointcloud import msg_from_occupancy


class MapMessages:
    """Message builders over a :class:`~tgsformer_core.mapping.block_map.BlockMap` (no node).

    Keeps the marker ids: one per (block, class) for as long as that pair has voxels.

    Args:
        frame_id: the map frame.
        max_marker_voxels: cube budget of the markers (0: no cap).
    """

    def __init__(self, frame_id: str, max_marker_voxels: int = 500_000) -> None:
        self.frame_id = frame_id
        self.max_marker_voxels = int(max_marker_voxels)
        self.decimation = 1
        self._ids: dict[tuple[int, int], int] = {}
        self._block_classes: dict[int, set[int]] = {}
        self._free: list[int] = []
        self._next = 1  # id 0 is the DELETEALL of the namespace

    # -- point clouds ------------------------------------------------------------------------
    def full_map(self, bm, min_confidence: float, stamp):
        c, lab, conf = bm.occupied(min_confidence)
        return msg_from_occupancy(c, lab, conf, stamp, self.frame_id)

    def updates(self, bm, changed: list[int], min_confidence: float, stamp):
        """``~/map_updates`` for the ``changed`` blocks (see the module docstring)."""
        edge = bm.block_size_m
        centres = (bm.block_origin_m(changed) + edge / 2).astype(np.float32)
        c, lab, conf = bm.occupied(min_confidence, changed)
        pts = np.concatenate([centres, c]) if len(changed) else c
        labels = np.concatenate([np.zeros(len(changed), np.uint16), lab])
        confs = np.concatenate([np.full(len(changed), edge, np.float32), conf])
        return msg_from_occupancy(pts, labels, confs, stamp, self.frame_id)

    # -- markers -----------------------------------------------------------------------------
    def _id(self, key: tuple[int, int]) -> int:
        mid = self._ids.get(key)
        if mid is None:
            mid = self._free.pop() if self._free else self._next
            if mid == self._next:
                self._next += 1
            self._ids[key] = mid
        return mid

    def decimation_for(self, n_voxels: int) -> int:
        if self.max_marker_voxels <= 0 or n_voxels <= self.max_marker_voxels:
            return 1
        return math.ceil(n_voxels / self.max_marker_voxels)

    def markers(self, bm, changed: list[int], min_confidence: float, stamp, full: bool = False) -> tuple[MarkerArray, int]:
        """Markers for the ``changed`` blocks (every block when ``full``); returns the array and
        the number of cubes in it."""
        keys = sorted(set(bm.blocks) | set(self._block_classes)) if full else changed
        markers = []
        if full and not bm.blocks and self._block_classes:
            markers.append(delete_all_marker(stamp, self.frame_id))
            self._ids.clear()
            self._block_classes.clear()
            self._free.clear()
            self._next = 1
            keys = []
        cubes = 0
        k = self.decimation
        for key in keys:
            block = bm.blocks.get(key)
            now: set[int] = set()
            if block is not None:
                centers, labels, conf = bm.occupied(min_confidence, [key])
                if k > 1:
                    sel = np.arange(len(labels)) % k == 0
                    centers, labels = centers[sel], labels[sel]
                for cls in np.unique(labels).tolist():
                    pts = centers[labels == cls]
                    markers.append(cube_list_marker(pts, cls, self._id((key, cls)), bm.voxel_size_m, stamp, self.frame_id))
                    cubes += len(pts)
                    now.add(cls)
            for cls in self._block_classes.get(key, set()) - now:
                mid = self._ids.pop((key, cls))
                self._free.append(mid)
                markers.append(delete_marker(mid, stamp, self.frame_id))
            if now:
                self._block_classes[key] = now
            else:
                self._block_classes.pop(key, None)
        arr = MarkerArray()
        arr.markers = markers
        return arr, cubes

    @property
    def n_markers(self) -> int:
        return len(self._ids)


class MapPublisher:
    """See the module docstring.

    Args:
        pipeline: the node's ``MappingPipeline``.
        lock: the node's model lock.
        publish: ``publish(publisher, msg)`` (the node's, which is silent during shutdown).
        pubs: ``{"map", "map_updates", "map_markers"}`` publishers, plus ``"objects"`` and
            ``"object_markers"`` for the object layer (absent: the layer is not published).
        cfg: ``() -> MapperConfig`` (read every period: parameters may change at run time).
        now: ``() -> builtin_interfaces/Time`` stamp of the outputs.
        count / log: the node's problem counters and rate-limited logger.
        viz: optional Rerun visualiser (``log_global_map``).
        on_published: optional ``(centers [M, 3] map frame, labels [M], stamp) -> None`` called on
            this thread after each publish with the map just published (the node's projected 2D
            map); its failure is counted as ``publish_errors`` like the map's own.
    """

    def __init__(
        self,
        pipeline,
        lock: threading.Lock,
        publish: Callable,
        pubs: dict[str, Any],
        cfg: Callable,
        now: Callable,
        count: Callable[[str], None],
        log,
        viz=None,
        on_published: Callable | None = None,
    ) -> None:
        self.pipeline = pipeline
        self.lock = lock
        self._publish = publish
        self.pubs = pubs
        self._cfg = cfg
        self._now = now
        self._count = count
        self._log = log
        self.viz = viz
        self.on_published = on_published
        c = cfg()
        self.messages = MapMessages(c.map_frame, c.max_marker_voxels)
        from tgsformer_core.mapping.objects import ObjectLayer

        self.objects = ObjectLayer(c.object_config())
        self.objects_lock = threading.Lock()
        """Held while the object layer is updated; :meth:`find_objects` takes it to read."""
        self._objects_published_version = -1
        self._object_ids: set[int] = set()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._force_full = True
        self._last_full_markers = 0.0
        self._thread: threading.Thread | None = None
        self._stats_lock = threading.Lock()
        self._publish_ms: deque[float] = deque(maxlen=100)
        self.stats: dict[str, Any] = {
            "map_publishes": 0,
            "map_blocks": 0,
            "map_voxels": 0,
            "map_changed_blocks": 0,
            "map_publish_ms": 0.0,
            "map_gather_ms": 0.0,
            "map_marker_decimation": 1,
            "map_markers": 0,
            "objects": 0,
            "objects_update_ms": 0.0,
            "objects_merges": 0,
            "objects_splits": 0,
            "objects_reidentified": 0,
        }
        self.published = threading.Event()
        """Set after each publish (tests wait on it)."""

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="tgsformer-map-publisher", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def request(self, full: bool = True) -> None:
        """Publish as soon as possible (the latched outputs after a load / reset)."""
        if full:
            self._force_full = True
        self._wake.set()

    def _loop(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            period = float(self._cfg().map_publish_period_s)
            wait = 0.5 if period <= 0 else max(0.0, last + period - time.monotonic())
            woken = self._wake.wait(wait)
            self._wake.clear()
            if self._stop.is_set():
                return
            if not woken and (period <= 0 or time.monotonic() - last < period):
                continue
            try:
                self.publish_once()
            except Exception as e:  # noqa: BLE001 -- the map stays unpublished; mapping goes on
                self._count("publish_errors")
                self._log.error("publish_errors", f"~/map not published: {type(e).__name__}: {e}")
            last = time.monotonic()

    def publish_once(self) -> None:
        """Bring the block map up to date and publish ``~/map``, ``~/map_updates``, markers."""
        cfg = self._cfg()
        t0 = time.perf_counter()
        stamp = self._now()
        if cfg.output_mode != "splat":
            with self.lock:
                m = self.pipeline.map_voxels(cfg.output_mode)
            self._publish(self.pubs["map"], msg_from_occupancy(m.centers, m.labels, m.confidences, stamp, cfg.map_frame))
            if cfg.publish_markers:
                self._publish(self.pubs["map_markers"], marker_array_from_occupancy(m.centers, m.labels, m.voxel_size_m, stamp, cfg.map_frame, ns="map"))
            if self.on_published is not None:
                self.on_published(m.centers, m.labels, stamp)
            self._record(t0, 0.0, 0, len(m), len(m))
            return
        with self.lock:
            t_lock = time.perf_counter()
            job = self.pipeline.map_prepare()
            gather_s = time.perf_counter() - t_lock
        self.pipeline.map_apply(job)
        bm = self.pipeline.block_map
        changed = bm.take_changed()
        minc = self.pipeline.min_confidence
        msgs = self.messages
        msgs.frame_id = cfg.map_frame
        msgs.max_marker_voxels = int(cfg.max_marker_voxels)
        self._publish(self.pubs["map"], msgs.full_map(bm, minc, stamp))
        if changed or self._force_full:
            self._publish(self.pubs["map_updates"], msgs.updates(bm, changed, minc, stamp))
        if cfg.publish_markers:
            k = msgs.decimation_for(bm.n_voxels)
            full = self._force_full or k != msgs.decimation
            if cfg.map_markers_full_period_s > 0 and time.monotonic() - self._last_full_markers >= cfg.map_markers_full_period_s:
                full = True
            if k != msgs.decimation:
                if k > 1:
                    self._log.warning(
                        "map_marker_decimation",
                        f"~/map_markers: {bm.n_voxels} voxels exceed max_marker_voxels={msgs.max_marker_voxels}: drawing every {k}-th voxel of each block",
                    )
                msgs.decimation = k
            if changed or full:
                arr, _ = msgs.markers(bm, changed, minc, stamp, full=full)
                if arr.markers:
                    self._publish(self.pubs["map_markers"], arr)
            if full:
                self._last_full_markers = time.monotonic()
        self._publish_objects(cfg, bm, changed, stamp)
        self._force_full = False
        if (self.viz is not None and bm.n_voxels) or self.on_published is not None:
            c, lab, _ = bm.occupied(minc)
            if self.viz is not None and bm.n_voxels:
                self.viz.log_global_map(c, lab)
            if self.on_published is not None:
                self.on_published(c, lab, stamp)
        self._record(t0, gather_s, len(changed), len(bm), bm.n_voxels)

    def _publish_objects(self, cfg, bm, changed: list[int], stamp) -> None:
        """Update the object layer from ``changed`` and publish ``~/objects`` / markers on change."""
        if not cfg.publish_objects or "objects" not in self.pubs:
            return
        t0 = time.perf_counter()
        stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        with self.objects_lock:
            self.objects.configure(cfg.object_config())
            self.objects.update(bm, changed, stamp_ns)
            version = self.objects.version
            objs = self.objects.objects() if version != self._objects_published_version or self._force_full else None
            counters = self.objects.counters
        ms = (time.perf_counter() - t0) * 1e3
        with self._stats_lock:
            self.stats.update(objects_update_ms=round(ms, 2), objects_merges=counters.merges, objects_splits=counters.splits, objects_reidentified=counters.reidentified)
            if objs is not None:
                self.stats["objects"] = len(objs)
        if objs is None:
            return
        from msg_conversions.detections import msg_from_objects, object_markers  # vision_msgs: built by make venv

        self._publish(self.pubs["objects"], msg_from_objects(objs, stamp, cfg.map_frame))
        ids = {o.id for o in objs}
        if "object_markers" in self.pubs and (objs or self._object_ids):
            self._publish(self.pubs["object_markers"], object_markers(objs, sorted(self._object_ids - ids), stamp, cfg.map_frame))
        self._object_ids = ids
        self._objects_published_version = version
        if self.viz is not None and hasattr(self.viz, "log_objects"):
            self.viz.log_objects(objs)

    def find_objects(self, class_name: str = "", point_m=None, radius_m: float = 0.0, max_results: int = 0):
        """``ObjectLayer.find`` under the layer's lock (any thread, e.g. the ``~/find_objects`` service)."""
        with self.objects_lock:
            return self.objects.find(class_name, point_m, radius_m, max_results)

    def _record(self, t0: float, gather_s: float, changed: int, blocks: int, voxels: int) -> None:
        ms = (time.perf_counter() - t0) * 1e3
        with self._stats_lock:
            self._publish_ms.append(ms)
            self.stats.update(
                map_publishes=self.stats["map_publishes"] + 1,
                map_blocks=blocks,
                map_voxels=voxels,
                map_changed_blocks=changed,
                map_publish_ms=round(ms, 1),
                map_publish_p50_ms=round(float(np.percentile(self._publish_ms, 50)), 1),
                map_gather_ms=round(gather_s * 1e3, 1),
                map_marker_decimation=self.messages.decimation,
                map_markers=self.messages.n_markers,
            )
        self.published.set()

    def snapshot_stats(self) -> dict[str, Any]:
        with self._stats_lock:
            return dict(self.stats)
