"""ScanNet's ``.sens`` files (SensorData format version 4), read as a stream, and written for tests.

Layout (little-endian; written from the format's description, see ``docs/scannet.md``):

- header: ``version`` uint32 (4), ``strlen`` uint64 + ``sensor_name`` bytes, ``intrinsic_color``,
  ``extrinsic_color``, ``intrinsic_depth``, ``extrinsic_depth`` (16 float32 each, 4x4 row-major),
  ``color_compression_type`` int32 (-1 unknown, 0 raw, 1 png, 2 jpeg), ``depth_compression_type``
  int32 (-1 unknown, 0 raw_ushort, 1 zlib_ushort, 2 occi_ushort), ``color_width``,
  ``color_height``, ``depth_width``, ``depth_height`` (uint32 each), ``depth_shift`` float32
  (depth units per metre, 1000 = millimetres), ``num_frames`` uint64;
- ``num_frames`` records: ``camera_to_world`` (16 float32), ``timestamp_color``,
  ``timestamp_depth``, ``color_size_bytes``, ``depth_size_bytes`` (uint64 each), then the colour
  bytes and the depth bytes.

Bytes after the last record (ScanNet's C++ writer may append IMU records) are ignored. Frames are
read one at a time (memory bounded by one frame); a frame skipped by ``stride`` is seeked over,
not decoded. Supported: colour raw / png / jpeg, depth raw_ushort / zlib_ushort; anything else,
a file that is not version 4, or a truncated file is a one-line :class:`~bags.errors.SourceError`.
Poses with non-finite values (lost tracking: ``-inf``) are skipped and listed in
``skipped_frame_ids``, as for the folder layouts.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from bags.errors import SourceError
from bags.sources import SourceFrame, T_color_depth_from_extrinsics, _check_rigid, _intrinsics_3x3

SENS_VERSION = 4
COLOR_COMPRESSION = {-1: "unknown", 0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {-1: "unknown", 0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
SUPPORTED_COLOR = (0, 1, 2)
SUPPORTED_DEPTH = (0, 1)
_MAX_NAME = 4096
_MAX_SIDE = 16384
_HEAD_FIXED = struct.Struct("<64f2i4IfQ")  # 4 matrices, 2 compression types, 4 sizes, depth_shift, num_frames
_FRAME_HEAD = struct.Struct("<16f4Q")


@dataclass(frozen=True)
class SensHeader:
    """The header of a ``.sens`` file (matrices ``[4, 4] float64`` from the stored float32)."""

    sensor_name: str
    intrinsic_color: np.ndarray
    extrinsic_color: np.ndarray
    intrinsic_depth: np.ndarray
    extrinsic_depth: np.ndarray
    color_compression: int
    depth_compression: int
    color_hw: tuple[int, int]
    depth_hw: tuple[int, int]
    depth_shift: float
    num_frames: int
    version: int = SENS_VERSION


@dataclass(frozen=True)
class SensFrame:
    """One record: pose, timestamps (as stored, ScanNet: microseconds) and the encoded bytes."""

    index: int
    camera_to_world: np.ndarray  # [4, 4] float64 (from float32); -inf where tracking was lost
    timestamp_color: int
    timestamp_depth: int
    color_bytes: bytes
    depth_bytes: bytes


def _read(f: BinaryIO, n: int, path: Path, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise SourceError(f"{path}: truncated .sens file: {what} needs {n} bytes, only {len(data)} left")
    return data


def read_header(f: BinaryIO, path: Path) -> SensHeader:
    """Parse and check the header at the start of ``f`` (left positioned at the first frame)."""
    head = f.read(12)
    if len(head) < 12:
        raise SourceError(f"{path}: not a ScanNet .sens file: {len(head)} bytes, too short for a header")
    version, strlen = struct.unpack("<IQ", head)
    if version != SENS_VERSION or strlen > _MAX_NAME:
        raise SourceError(f"{path}: not a ScanNet .sens file (version {version}, sensor name length {strlen}; expected version {SENS_VERSION})")
    name = _read(f, strlen, path, "the sensor name").decode("utf-8", errors="replace")
    vals = _HEAD_FIXED.unpack(_read(f, _HEAD_FIXED.size, path, "the header"))
    mats = [np.array(vals[16 * i : 16 * i + 16], dtype=np.float64).reshape(4, 4) for i in range(4)]
    c_comp, d_comp, cw, ch, dw, dh, shift, n = vals[64:]
    if c_comp not in SUPPORTED_COLOR:
        raise SourceError(f"{path}: unsupported colour compression type {c_comp} ({COLOR_COMPRESSION.get(c_comp, 'not a known type')}); supported: raw, png, jpeg")
    if d_comp not in SUPPORTED_DEPTH:
        raise SourceError(f"{path}: unsupported depth compression type {d_comp} ({DEPTH_COMPRESSION.get(d_comp, 'not a known type')}); supported: raw_ushort, zlib_ushort")
    if not all(0 < v <= _MAX_SIDE for v in (cw, ch, dw, dh)):
        raise SourceError(f"{path}: not a usable .sens file: image sizes colour {cw}x{ch}, depth {dw}x{dh}")
    if not (np.isfinite(shift) and shift > 0):
        raise SourceError(f"{path}: depth_shift: expected a finite number > 0, got {shift}")
    return SensHeader(name, *mats, c_comp, d_comp, (ch, cw), (dh, dw), float(shift), int(n))


def iter_records(path: Path | str, decode: Callable[[int], bool] | None = None) -> Iterator[tuple[SensHeader, SensFrame | None]]:
    """``(header, frame)`` for each record in file order; ``frame`` is None (its bytes seeked over)
    where ``decode(index)`` is False. ``SourceError`` on a bad header or a truncated record."""
    path = Path(path)
    size = path.stat().st_size
    with path.open("rb") as f:
        header = read_header(f, path)
        for i in range(header.num_frames):
            vals = _FRAME_HEAD.unpack(_read(f, _FRAME_HEAD.size, path, f"frame {i}'s record header"))
            n_color, n_depth = vals[18], vals[19]
            left = size - f.tell()
            if n_color + n_depth > left:
                raise SourceError(f"{path}: truncated .sens file: frame {i} of {header.num_frames} needs {n_color + n_depth} bytes, only {left} left")
            if decode is not None and not decode(i):
                f.seek(n_color + n_depth, io.SEEK_CUR)
                yield header, None
                continue
            T = np.array(vals[:16], dtype=np.float64).reshape(4, 4)
            color = _read(f, n_color, path, f"frame {i}'s colour")
            depth = _read(f, n_depth, path, f"frame {i}'s depth")
            yield header, SensFrame(i, T, int(vals[16]), int(vals[17]), color, depth)


def read_header_of(path: Path | str) -> SensHeader:
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: .sens file does not exist")
    with path.open("rb") as f:
        return read_header(f, path)


def decode_color(header: SensHeader, data: bytes, where: str) -> np.ndarray:
    """``[H, W, 3] uint8`` RGB of one frame's colour bytes."""
    H, W = header.color_hw
    if header.color_compression == 0:
        if len(data) != H * W * 3:
            raise SourceError(f"{where}: raw colour has {len(data)} bytes, expected {H * W * 3} ({W}x{H}x3)")
        return np.frombuffer(data, dtype=np.uint8).reshape(H, W, 3).copy()
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            rgb = np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except (OSError, UnidentifiedImageError, ValueError) as err:
        raise SourceError(f"{where}: cannot decode the {COLOR_COMPRESSION[header.color_compression]} colour image: {err}") from err
    if rgb.shape[:2] != (H, W):
        raise SourceError(f"{where}: colour image is {rgb.shape[1]}x{rgb.shape[0]}, the header says {W}x{H}")
    return rgb


def decode_depth_mm(header: SensHeader, data: bytes, where: str) -> np.ndarray:
    """``[H, W] uint16`` millimetres of one frame's depth bytes (``depth_shift`` applied)."""
    H, W = header.depth_hw
    if header.depth_compression == 1:
        try:
            data = zlib.decompress(data)
        except zlib.error as err:
            raise SourceError(f"{where}: cannot decompress the zlib depth: {err}") from err
    if len(data) != H * W * 2:
        raise SourceError(f"{where}: depth has {len(data)} bytes, expected {H * W * 2} ({W}x{H} uint16)")
    raw = np.frombuffer(data, dtype="<u2").reshape(H, W)
    if header.depth_shift == 1000.0:
        return raw.astype(np.uint16, copy=True)
    return np.clip(np.round(raw.astype(np.float64) * (1000.0 / header.depth_shift)), 0, 65535).astype(np.uint16)


@dataclass
class SensSequence:
    """A ``.sens`` file with the interface of :class:`bags.sources.Sequence` (frames streamed)."""

    src: Path
    header: SensHeader
    layout: str = "sens"
    gt: dict | None = None
    has_depth: bool = True
    notes: list[str] = field(default_factory=list)
    skipped_frame_ids: list[str] = field(default_factory=list)

    @property
    def scene(self) -> str:
        return self.src.stem

    def __len__(self) -> int:
        return self.header.num_frames

    @property
    def frame_ids(self) -> list[str]:
        return [str(i) for i in range(self.header.num_frames)]

    @property
    def K_color(self) -> np.ndarray:
        return _intrinsics_3x3(self.header.intrinsic_color, f"{self.src}: intrinsic_color")

    @property
    def K_depth(self) -> np.ndarray:
        return _intrinsics_3x3(self.header.intrinsic_depth, f"{self.src}: intrinsic_depth")

    @property
    def T_color_depth(self) -> np.ndarray:
        return T_color_depth_from_extrinsics(self.header.extrinsic_color, self.header.extrinsic_depth, f"{self.src}")

    def __iter__(self) -> Iterator[SourceFrame]:
        return self.frames()

    def frames(self, stride: int = 1, max_frames: int | None = None) -> Iterator[SourceFrame]:
        """Every ``stride``-th frame with a finite pose, decoded, at most ``max_frames``."""
        if not isinstance(stride, int) or stride < 1:
            raise ValueError(f"stride: expected an int >= 1, got {stride!r}")
        if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
            raise ValueError(f"max_frames: expected None or an int >= 1, got {max_frames!r}")
        self.skipped_frame_ids = []
        K_color, K_depth, T_cd = self.K_color, self.K_depth, self.T_color_depth
        n = 0
        for header, rec in iter_records(self.src, decode=lambda i: i % stride == 0):
            if rec is None:
                continue
            if max_frames is not None and n >= max_frames:
                return
            if not np.isfinite(rec.camera_to_world).all():
                self.skipped_frame_ids.append(str(rec.index))
                continue
            where = f"{self.src}: frame {rec.index}"
            _check_rigid(rec.camera_to_world, where)
            n += 1
            yield SourceFrame(
                index=rec.index, frame_id=str(rec.index), rgb=decode_color(header, rec.color_bytes, where), K_color=K_color,
                T_world_cam=rec.camera_to_world, depth_mm=decode_depth_mm(header, rec.depth_bytes, where), K_depth=K_depth,
                T_color_depth=T_cd,
            )  # fmt: skip


def open_sens_sequence(src: Path | str) -> SensSequence:
    """Open ``src`` (a ``.sens`` file); the header is read and checked now, frames when iterated."""
    src = Path(src)
    return SensSequence(src, read_header_of(src))


# ----------------------------------------------------------------------------------------------
# Writing (tests, benchmarks): the same layout
# ----------------------------------------------------------------------------------------------
def encode_color(rgb: np.ndarray, compression: int = 2, quality: int = 95) -> bytes:
    if compression == 0:
        return np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG" if compression == 2 else "PNG", quality=quality)
    return buf.getvalue()


def encode_depth(depth_raw: np.ndarray, compression: int = 1) -> bytes:
    data = np.ascontiguousarray(depth_raw, dtype="<u2").tobytes()
    return zlib.compress(data, 1) if compression == 1 else data


def pack_header(h: SensHeader) -> bytes:
    name = h.sensor_name.encode()
    mats = [float(v) for m in (h.intrinsic_color, h.extrinsic_color, h.intrinsic_depth, h.extrinsic_depth) for v in np.asarray(m, dtype=np.float32).reshape(-1)]
    (ch, cw), (dh, dw) = h.color_hw, h.depth_hw
    return struct.pack("<IQ", h.version, len(name)) + name + _HEAD_FIXED.pack(*mats, h.color_compression, h.depth_compression, cw, ch, dw, dh, h.depth_shift, h.num_frames)


def pack_frame(T: np.ndarray, timestamp_color: int, timestamp_depth: int, color: bytes, depth: bytes) -> bytes:
    head = _FRAME_HEAD.pack(*(float(v) for v in np.asarray(T, dtype=np.float32).reshape(-1)), timestamp_color, timestamp_depth, len(color), len(depth))
    return head + color + depth


def write_sens(path: Path | str, header: SensHeader, frames: Iterator[tuple[np.ndarray, int, int, bytes, bytes]]) -> Path:
    """Write ``header`` then each ``(camera_to_world, timestamp_color, timestamp_depth,
    colour bytes, depth bytes)``; ``header.num_frames`` must be their number."""
    path = Path(path)
    n = 0
    with path.open("wb") as f:
        f.write(pack_header(header))
        for rec in frames:
            f.write(pack_frame(*rec))
            n += 1
    if n != header.num_frames:
        raise ValueError(f"header.num_frames is {header.num_frames} but {n} frames were written")
    return path
