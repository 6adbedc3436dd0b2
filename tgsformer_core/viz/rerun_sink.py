"""Rerun visualisation of a mapping run: camera, images, Gaussians, local occupancy, global map.

Used by the ROS mapper node, the offline runner (``tgsformer run``) and the demo. The caller hands
over plain arrays (numpy or torch, any device); nothing from the model is needed. ``rerun`` is
imported lazily inside this module, so ``import tgsformer_core`` never loads it.

Entity layout (map frame = REP-103 world: x forward, y left, z up)::

    world                      static: ViewCoordinates FLU + AnnotationContext (12 classes)
    world/camera               Transform3D (T_world_cam, camera-optical -> world) + Pinhole (RDF)
    world/camera/image         RGB (JPEG-compressed unless ``jpeg_quality=None``)
    world/camera/depth         DepthImage, float metres (meter=1.0) or uint16 mm (meter=1000)
    world/gaussians            Ellipsoids3D (only with ``log_gaussians=True``)
    world/local_occupancy      occupied voxels of the current local grid (Boxes3D / Points3D)
    world/map                  occupied voxels of the global map (Boxes3D, capped)
    metrics/<name>             Scalars time series (latency_ms, primitives, memory_mb, ...)
    log                        TextLog

Timelines: ``frame`` (sequence = frame index) and ``sensor_time`` (the frame's ``header.stamp``,
nanoseconds, exact). Rerun's own ``log_time`` is kept as well.

Dimension letters: N Gaussians, M voxels, C classes (12, index 0 = empty), H, W image pixels.
"""

from __future__ import annotations

import logging
import subprocess
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from tgsformer_core.classes import CLASS_NAMES, PALETTE
from tgsformer_core.errors import InputError
from tgsformer_core.viz._arrays import (
    _check_shape,
    _float_array,
    _label_array,
    _np,
    _xyzw_from_wxyz,
    subsample_indices,
)
from tgsformer_core.viz.server import (
    DEFAULT_GRPC_PORT,
    DEFAULT_WEB_PORT,
    _ViewerServer,
    loopback_host,
)

_log = logging.getLogger(__name__)

SINKS: tuple[str, ...] = ("save", "spawn", "serve", "memory")
"""Accepted values of ``RerunVisualizer(sink=...)``."""

TEXT_LEVELS: tuple[str, ...] = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")

DEPTH_ENCODINGS: tuple[str, ...] = ("float32", "uint16_mm")
"""``float32``: metres as given (``meter=1``, 4 B/pixel). ``uint16_mm``: rounded millimetres
(``meter=1000``, 2 B/pixel, halves the biggest part of a frame; depths beyond 65.535 m -> 0)."""

# entity paths (one place; tests and callers import these)
WORLD = "world"
CAMERA = "world/camera"
IMAGE = "world/camera/image"
DEPTH = "world/camera/depth"
GAUSSIANS = "world/gaussians"
LOCAL_OCCUPANCY = "world/local_occupancy"
MAP = "world/map"
OBJECTS = "world/objects"
METRICS = "metrics"
TEXT_LOG = "log"

LOCAL_BOXES_MAX: int = 50_000
"""Above this many occupied local voxels, ``world/local_occupancy`` is drawn as points (cheaper to
log and render) instead of boxes."""

_FLUSH_TIMEOUT_S = 30.0


class RerunVisualizer:
    """Logs one mapping run to Rerun through its own ``RecordingStream`` (never the global one, so
    several visualisers or tests can live in one process).

    Args:
        app_id: rerun application id.
        sink: ``'save'`` (write an ``.rrd`` to ``path``), ``'spawn'`` (start a native viewer on
            ``port``), ``'serve'`` (gRPC proxy on ``port`` + web viewer on ``web_port``, both bound
            to the loopback ``host`` only; see :attr:`url` / :attr:`web_url`), ``'memory'`` (keep
            everything in memory, read it with :meth:`memory_bytes`; for tests).
        path: ``.rrd`` file for ``sink='save'`` (parent folders are created).
        host: bind address for ``sink='serve'``; loopback only, ``0.0.0.0`` raises ValueError.
        port: gRPC port for 'serve' / viewer port for 'spawn' (default 9876).
        log_images: log RGB and depth images (the camera transform and pinhole are always logged).
        log_gaussians: enable :meth:`log_gaussians` (off by default: large and slow to view).
        max_map_boxes: most voxels drawn for the global map; beyond it a deterministic random
            subset is drawn and a warning is logged once.
        voxel_size_m: edge of the drawn voxels, metres (per-call override on the log methods).
        recording_id: rerun recording id (a fresh one if ``None``).
        jpeg_quality: JPEG quality of the RGB image (1..100); ``None`` logs raw pixels.
        max_gaussians: most Gaussians drawn per call; beyond it a deterministic random subset.
        gaussian_sigmas: ellipsoid half-size in standard deviations (``scales`` are std devs).
        web_port: web-viewer HTTP port for 'serve' (default 9090).
        blueprint: send a default layout (3D world view, camera view, metrics plots).
        depth_encoding: ``'float32'`` (metres, default) or ``'uint16_mm'`` (half the bytes); see
            :data:`DEPTH_ENCODINGS`.
    """

    def __init__(
        self,
        app_id: str = "tgsformer",
        sink: str = "save",
        path: str | Path | None = None,
        host: str = "127.0.0.1",
        port: int | None = None,
        log_images: bool = True,
        log_gaussians: bool = False,
        max_map_boxes: int = 200_000,
        voxel_size_m: float = 0.08,
        recording_id: str | None = None,
        *,
        jpeg_quality: int | None = 80,
        max_gaussians: int = 100_000,
        gaussian_sigmas: float = 1.0,
        web_port: int | None = None,
        blueprint: bool = True,
        depth_encoding: str = "float32",
    ) -> None:
        import rerun as rr

        if sink not in SINKS:
            raise InputError(f"sink: expected one of {SINKS}, got {sink!r}")
        if not (voxel_size_m > 0):
            raise InputError(f"voxel_size_m: expected > 0, got {voxel_size_m!r}")
        if int(max_map_boxes) < 1:
            raise InputError(f"max_map_boxes: expected >= 1, got {max_map_boxes!r}")
        if int(max_gaussians) < 1:
            raise InputError(f"max_gaussians: expected >= 1, got {max_gaussians!r}")
        if jpeg_quality is not None and not 1 <= int(jpeg_quality) <= 100:
            raise InputError(f"jpeg_quality: expected 1..100 or None, got {jpeg_quality!r}")
        if depth_encoding not in DEPTH_ENCODINGS:
            raise InputError(f"depth_encoding: expected one of {DEPTH_ENCODINGS}, got {depth_encoding!r}")
        if not (gaussian_sigmas > 0):
            raise InputError(f"gaussian_sigmas: expected > 0, got {gaussian_sigmas!r}")
        for name, p in (("port", port), ("web_port", web_port)):
            if p is not None and not 1 <= int(p) <= 65535:
                raise InputError(f"{name}: expected 1..65535 or None, got {p!r}")
        if sink == "save" and path is None:
            raise InputError("path: expected an .rrd path for sink='save', got None")
        if sink == "serve":
            host = loopback_host(host)

        self._rr = rr
        self.sink = sink
        self.path = Path(path) if path is not None else None
        self.host = host
        self.log_images = bool(log_images)
        self._gaussians_enabled = bool(log_gaussians)
        self.max_map_boxes = int(max_map_boxes)
        self.max_gaussians = int(max_gaussians)
        self.voxel_size_m = float(voxel_size_m)
        self.jpeg_quality = None if jpeg_quality is None else int(jpeg_quality)
        self.gaussian_sigmas = float(gaussian_sigmas)
        self.depth_encoding = depth_encoding
        self._frame_index: int | None = None
        self._stamp_ns: int | None = None
        self._map_cap_warned = False
        self._local_kind: str | None = None
        self._closed = False
        self._server: _ViewerServer | None = None
        self._memory = None

        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        bp = self._blueprint() if blueprint else None
        if sink == "save":
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(self.path, default_blueprint=bp)
        elif sink == "spawn":
            self.rec.spawn(port=int(port or DEFAULT_GRPC_PORT), default_blueprint=bp)
        elif sink == "serve":
            self._server = _ViewerServer(host, int(port or DEFAULT_GRPC_PORT), int(web_port or DEFAULT_WEB_PORT))
            try:
                self.rec.connect_grpc(self._server.grpc_url, default_blueprint=bp)
            except Exception:
                self._server.stop()
                raise
            _log.info("rerun web viewer at %s", self._server.web_url)
        else:  # memory
            self._memory = self.rec.memory_recording()
            if bp is not None:
                self.rec.send_blueprint(bp)
        self._log_static()

    # ---------------------------------------------------------------- set-up
    def _blueprint(self):
        import rerun.blueprint as rrb

        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin=WORLD, name="world"),
                rrb.Vertical(
                    rrb.Spatial2DView(origin=CAMERA, name="camera"),
                    rrb.TimeSeriesView(origin=METRICS, name="metrics"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    def _log_static(self) -> None:
        rr = self._rr
        infos = [rr.AnnotationInfo(id=i, label=name, color=tuple(int(c) for c in PALETTE[i])) for i, name in enumerate(CLASS_NAMES)]
        # FLU = REP-103 (x forward, y left, z up): a right-handed z-up frame like RIGHT_HAND_Z_UP
        # (which is RFU), but with the axes named as the map frame has them.
        self.rec.log(WORLD, rr.ViewCoordinates.FLU, rr.AnnotationContext(infos), static=True)

    @property
    def url(self) -> str | None:
        """gRPC URL of the 'serve' sink (``rerun <url>`` opens a native viewer on it)."""
        return self._server.grpc_url if self._server else None

    @property
    def web_url(self) -> str | None:
        """Browser URL of the 'serve' sink's web viewer."""
        return self._server.web_url if self._server else None

    @property
    def server_pid(self) -> int | None:
        """Process id of the 'serve' sink's viewer server (None for other sinks)."""
        return self._server.proc.pid if self._server else None

    # ---------------------------------------------------------------- time
    def set_time(self, frame_index: int, stamp_ns: int) -> None:
        """Set the ``frame`` and ``sensor_time`` timelines for everything logged next (any thread).

        ``stamp_ns`` is the frame's ``header.stamp`` in nanoseconds (kept exact)."""
        if int(frame_index) < 0:
            raise InputError(f"frame_index: expected >= 0, got {frame_index!r}")
        if int(stamp_ns) < 0:
            raise InputError(f"stamp_ns: expected >= 0 ns, got {stamp_ns!r}")
        self._frame_index, self._stamp_ns = int(frame_index), int(stamp_ns)
        self._apply_time()

    def _apply_time(self) -> None:
        # rerun's time cursor is per thread: re-apply ours so any thread logs at the right time
        if self._closed:
            raise RuntimeError("RerunVisualizer: already closed")
        if self._frame_index is not None:
            self.rec.set_time("frame", sequence=self._frame_index)
            self.rec.set_time("sensor_time", timestamp=np.datetime64(self._stamp_ns, "ns"))

    # ---------------------------------------------------------------- frames
    def log_frame(
        self,
        frame_index: int,
        stamp_ns: int,
        rgb: Any | None,  # [H, W, 3] uint8 RGB, or None
        depth_m: Any | None,  # [H, W] float metres (0 / NaN = no depth), or None
        K: Any,  # [3, 3] intrinsics of the image, pixels
        T_world_cam: Any,  # [4, 4] camera-optical (x right, y down, z forward) -> world
        image_hw: tuple[int, int] | None = None,
    ) -> None:
        """Set the timelines to this frame and log the camera pose, pinhole and images.

        ``image_hw`` is the pinhole resolution; it defaults to the RGB (else depth) shape and must
        match both when given. Images are skipped when ``log_images=False``."""
        rr = self._rr
        K_ = _float_array("K", K, (3, 3))
        T = _float_array("T_world_cam", T_world_cam, (4, 4))
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-5):
            raise InputError(f"T_world_cam: expected last row [0, 0, 0, 1], got {T[3].tolist()}")
        rgb_a = depth_a = None
        if rgb is not None:
            rgb_a = _np("rgb", rgb)
            _check_shape("rgb", rgb_a, (None, None, 3))
            if rgb_a.dtype != np.uint8:
                raise InputError(f"rgb: expected dtype uint8, got {rgb_a.dtype}")
        if depth_m is not None:
            depth_a = _np("depth_m", depth_m)
            if depth_a.ndim == 3 and depth_a.shape[-1] == 1:
                depth_a = depth_a[..., 0]
            _check_shape("depth_m", depth_a, (None, None))
            if not np.issubdtype(depth_a.dtype, np.floating):
                raise InputError(f"depth_m: expected float metres, got dtype {depth_a.dtype}")
        hw = None if image_hw is None else (int(image_hw[0]), int(image_hw[1]))
        for name, a in (("rgb", rgb_a), ("depth_m", depth_a)):
            if a is None:
                continue
            if hw is None:
                hw = a.shape[:2]
            elif tuple(a.shape[:2]) != hw:
                raise InputError(f"{name}: expected [H, W] = {list(hw)} (image_hw / rgb), got {list(a.shape[:2])}")
        if hw is None:
            raise InputError("image_hw: expected (H, W) when neither rgb nor depth_m is given, got None")

        self.set_time(frame_index, stamp_ns)
        self.rec.log(
            CAMERA,
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.Pinhole(image_from_camera=K_, resolution=[hw[1], hw[0]], camera_xyz=rr.ViewCoordinates.RDF),
        )
        if not self.log_images:
            return
        if rgb_a is not None:
            self.rec.log(IMAGE, self._rgb_archetype(rgb_a))
        if depth_a is not None:
            self.rec.log(DEPTH, self._depth_archetype(depth_a))

    def _depth_archetype(self, depth_m: np.ndarray):
        rr = self._rr
        if self.depth_encoding == "uint16_mm":
            mm = np.rint(depth_m * 1000.0)  # NaN stays NaN and fails the range test below
            ok = (mm > 0) & (mm <= 65535)
            return rr.DepthImage(np.where(ok, mm, 0).astype(np.uint16), meter=1000.0)
        if depth_m.dtype != np.float32:
            depth_m = depth_m.astype(np.float32)
        if not np.isfinite(depth_m).all():  # copy only when needed
            depth_m = np.where(np.isfinite(depth_m), depth_m, np.float32(0.0))
        return rr.DepthImage(depth_m, meter=1.0)

    def _rgb_archetype(self, rgb: np.ndarray):
        rr = self._rr
        if self.jpeg_quality is None:
            return rr.Image(rgb, color_model="RGB")
        try:
            from PIL import Image as PILImage
        except ImportError:  # pragma: no cover - pillow is a dependency; rerun's own path then
            return rr.Image(rgb, color_model="RGB").compress(jpeg_quality=self.jpeg_quality)
        # Same encoding as rr.Image(...).compress(), minus its arrow round trip (~3x faster).
        buf = BytesIO()
        PILImage.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=self.jpeg_quality)
        return rr.EncodedImage(contents=buf.getvalue(), media_type="image/jpeg")

    # ---------------------------------------------------------------- 3D content
    def log_gaussians(
        self,
        means: Any,  # [N, 3] world metres
        scales: Any,  # [N, 3] std devs along the Gaussian's axes, metres, > 0
        rotations_wxyz: Any,  # [N, 4] unit quaternions, wxyz
        labels: Any,  # [N] int class 0..11 (typically argmax(sem_logits) + 1)
        opacities: Any | None = None,  # [N] in [0, 1], drawn as alpha
    ) -> None:
        """Ellipsoids coloured by class (``gaussian_sigmas`` std devs); no-op unless
        ``log_gaussians=True``. Beyond ``max_gaussians`` a deterministic random subset is drawn."""
        if not self._gaussians_enabled:
            return
        rr = self._rr
        m = _float_array("means", means, (None, 3))
        n = m.shape[0]
        s = _float_array("scales", scales, (n, 3))
        q = _float_array("rotations_wxyz", rotations_wxyz, (n, 4))
        lab = _label_array("labels", labels, n)
        op = None
        if opacities is not None:
            op = _float_array("opacities", opacities, (n,))
            if op.size and (op.min() < 0 or op.max() > 1):
                raise InputError(f"opacities: expected values in [0, 1], got min {op.min():g} max {op.max():g}")
        if n and s.min() <= 0:
            raise InputError(f"scales: expected > 0 metres, got min {s.min():g}")
        idx = subsample_indices(n, self.max_gaussians)
        if idx is not None:
            m, s, q, lab = m[idx], s[idx], q[idx], lab[idx]
            op = op[idx] if op is not None else None
        colors = None
        if op is not None:
            colors = np.empty((len(lab), 4), dtype=np.uint8)
            colors[:, :3] = PALETTE[lab]
            colors[:, 3] = np.round(op * 255).astype(np.uint8)
        self._apply_time()
        self.rec.log(
            GAUSSIANS,
            rr.Ellipsoids3D(
                centers=m,
                half_sizes=s * np.float32(self.gaussian_sigmas),
                quaternions=rr.Quaternion(xyzw=_xyzw_from_wxyz(q)),
                class_ids=lab,
                colors=colors,
                fill_mode="solid",
            ),
        )

    def log_local_occupancy(
        self,
        centers: Any,  # [M, 3] world metres, voxel centres
        labels: Any,  # [M] int 0..11
        voxel_size_m: float | None = None,
    ) -> None:
        """Occupied voxels of the current local grid under ``world/local_occupancy``: boxes, or
        points when there are more than :data:`LOCAL_BOXES_MAX`."""
        rr = self._rr
        c, lab, half = self._voxels(centers, labels, voxel_size_m)
        kind = "boxes" if len(c) <= LOCAL_BOXES_MAX else "points"
        self._apply_time()
        parts = []
        if self._local_kind is not None and self._local_kind != kind:  # hide the other kind
            parts.append(rr.Points3D.cleared() if kind == "boxes" else rr.Boxes3D.cleared())
        if kind == "boxes":
            parts.append(rr.Boxes3D(centers=c, half_sizes=[[half] * 3], class_ids=lab, fill_mode="solid"))
        else:
            parts.append(rr.Points3D(c, radii=half, class_ids=lab))
        self.rec.log(LOCAL_OCCUPANCY, *parts)
        self._local_kind = kind

    def log_global_map(
        self,
        centers: Any,  # [M, 3] world metres, voxel centres
        labels: Any,  # [M] int 0..11
        voxel_size_m: float | None = None,
    ) -> None:
        """The global map's occupied voxels as boxes under ``world/map``, at most
        ``max_map_boxes`` of them (deterministic random subset; a warning is logged once)."""
        rr = self._rr
        c, lab, half = self._voxels(centers, labels, voxel_size_m)
        idx = subsample_indices(len(c), self.max_map_boxes)
        if idx is not None:
            if not self._map_cap_warned:
                self._map_cap_warned = True
                msg = f"global map has {len(c)} occupied voxels, drawing a random {self.max_map_boxes} (max_map_boxes)"
                _log.warning(msg)
                self.log_text(msg, level="WARN")
            c, lab = c[idx], lab[idx]
        self._apply_time()
        self.rec.log(MAP, rr.Boxes3D(centers=c, half_sizes=[[half] * 3], class_ids=lab, fill_mode="solid"))

    def log_objects(self, objects: Any) -> None:
        """Objects of the object layer (``MapObject`` list) as oriented boxes under
        ``world/objects``, class-coloured, labelled ``"<class> #<id> <score>"``."""
        import math

        rr = self._rr
        objs = list(objects)
        self._apply_time()
        if not objs:
            self.rec.log(OBJECTS, rr.Clear(recursive=False))
            return
        self.rec.log(
            OBJECTS,
            rr.Boxes3D(
                centers=[o.center_m.tolist() for o in objs],
                half_sizes=[(o.size_m / 2).tolist() for o in objs],
                quaternions=[rr.Quaternion(xyzw=[0.0, 0.0, math.sin(o.yaw_rad / 2), math.cos(o.yaw_rad / 2)]) for o in objs],
                class_ids=[int(o.label) for o in objs],
                labels=[f"{o.class_name} #{o.id} {o.mean_probability:.2f}" for o in objs],
                show_labels=True,
            ),
        )

    def _voxels(self, centers: Any, labels: Any, voxel_size_m: float | None):
        c = _float_array("centers", centers, (None, 3))
        lab = _label_array("labels", labels, c.shape[0])
        v = self.voxel_size_m if voxel_size_m is None else float(voxel_size_m)
        if not (v > 0):
            raise InputError(f"voxel_size_m: expected > 0, got {voxel_size_m!r}")
        return c, lab, 0.5 * v

    # ---------------------------------------------------------------- metrics / text
    def log_scalars(self, **values: float) -> None:
        """One point per name on the ``metrics/<name>`` time series (e.g. ``latency_ms=12.3``)."""
        rr = self._rr
        self._apply_time()
        for name, value in values.items():
            try:
                f = float(value)
            except (TypeError, ValueError) as e:
                raise InputError(f"{name}: expected a number, got {value!r}") from e
            self.rec.log(f"{METRICS}/{name}", rr.Scalars(f))

    def log_text(self, text: str, level: str = "INFO") -> None:
        """A line on the ``log`` entity (``level`` in TRACE/DEBUG/INFO/WARN/ERROR/CRITICAL)."""
        lvl = str(level).upper()
        if lvl == "WARNING":
            lvl = "WARN"
        if lvl not in TEXT_LEVELS:
            raise InputError(f"level: expected one of {TEXT_LEVELS}, got {level!r}")
        self._apply_time()
        self.rec.log(TEXT_LOG, self._rr.TextLog(str(text), level=lvl))

    # ---------------------------------------------------------------- lifecycle
    def flush(self) -> None:
        """Block until everything logged so far reached the sink."""
        if not self._closed:
            self.rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)

    def memory_bytes(self) -> bytes:
        """Everything logged so far as ``.rrd`` bytes (``sink='memory'`` only; drains the buffer)."""
        if self._memory is None:
            raise InputError(f"sink: expected 'memory' for memory_bytes(), got {self.sink!r}")
        self.rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
        return self._memory.drain_as_bytes()

    def close(self) -> None:
        """Flush, finalise the ``.rrd`` (footer) / drop the connection, stop a 'serve' server.
        Idempotent; logging afterwards raises RuntimeError. A 'memory' sink stays readable."""
        if self._closed:
            return
        try:
            self.rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
            if self._memory is None:
                self.rec.disconnect()
        finally:
            self._closed = True
            if self._server is not None:
                self._server.stop()

    def __enter__(self) -> RerunVisualizer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten 'serve' child must not outlive us
        server = getattr(self, "_server", None)
        if server is not None:
            try:
                server.stop()
            except (OSError, subprocess.SubprocessError) as err:  # interpreter shutdown: say it, never raise from __del__
                _log.debug("rerun server not stopped cleanly: %s", err)
