"""Native (plain C) kernels of the inference hot paths, built on first use and called via ctypes.

Why C and not a torch extension: the sources include no Python or torch headers, so one
``cc -O3 -shared`` call builds them in about a second (a ``torch.utils.cpp_extension``
build takes about a minute and ``torch.compile`` 14-80 s per process start on these machines),
and the library loads in microseconds. The torch implementations stay the reference, the
autograd path and the fallback: every kernel is tested against them
(``tests/test_native_kernels.py``).

Build: ``$CC`` (default ``cc``) ``-O3 -std=c99 -fPIC -shared -ffp-contract=off`` (no
``-march=native`` and no fused multiply-add contraction, so every host of one architecture gets
the same floating-point results), into ``$TGSFORMER_NATIVE_CACHE`` (default
``$XDG_CACHE_HOME/tgsformer/native`` or ``~/.cache/tgsformer/native``), one file per source hash,
compiler and platform, written atomically (concurrent first uses are safe). Without a working C
compiler, or with ``TGSFORMER_NATIVE=0``, the ``*_kernel()`` functions return None and callers
use the torch path; the reason is logged once per kernel (``native_status()`` reports it).

Kernels: ``splat_grid.c`` (``geometry.splat.splat_to_grid``), ``deformable_sample.c``
(``models.encoder_block.deformable_sample``), ``max_last_dim.c`` (``max_last_dim``: the per-voxel
class argmax of ``runtime.pipeline.occupied_from_probs``), ``depth_register.c``
(``geometry.depth_registration.register_depth``).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

log = logging.getLogger("tgsformer.native")

SOURCE_DIR = Path(__file__).resolve().parent
CFLAGS = ("-O3", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off")

_lock = threading.Lock()
_libs: dict[str, ctypes.CDLL | None] = {}
_status: dict[str, str] = {}


def native_enabled() -> bool:
    """False when ``TGSFORMER_NATIVE`` is ``0`` / ``false`` / ``off`` / ``no``."""
    return os.environ.get("TGSFORMER_NATIVE", "1").strip().lower() not in ("0", "false", "off", "no")


def cache_dir() -> Path:
    """Where built libraries are kept (see the module docstring)."""
    if os.environ.get("TGSFORMER_NATIVE_CACHE"):
        return Path(os.environ["TGSFORMER_NATIVE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tgsformer" / "native"


def _compiler() -> str | None:
    cc = os.environ.get("CC", "cc")
    return shutil.which(cc) or shutil.which("gcc") or shutil.which("clang")


def _build(name: str) -> Path:
    """Compile ``<name>.c`` into the cache (when not there yet) and return the library path."""
    src = SOURCE_DIR / f"{name}.c"
    cc = _compiler()
    if cc is None:
        raise OSError("no C compiler found ($CC, cc, gcc, clang)")
    text = src.read_bytes()
    key = hashlib.sha256(text + repr((cc, CFLAGS, platform.machine(), platform.system())).encode()).hexdigest()[:16]
    out_dir = cache_dir()
    lib = out_dir / f"{name}-{key}.so"
    if lib.is_file():
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".so", dir=out_dir)
    os.close(fd)
    try:
        res = subprocess.run([cc, *CFLAGS, "-o", tmp, str(src), "-lm"], capture_output=True, text=True, timeout=120)
        if res.returncode != 0:
            raise OSError(f"{Path(cc).name} failed on {src.name}: {res.stderr.strip()[-500:]}")
        os.replace(tmp, lib)  # atomic: a concurrent build of the same key writes the same bytes
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


def load(name: str) -> ctypes.CDLL | None:
    """The library built from ``<name>.c``, or None (disabled, or no compiler; logged once)."""
    with _lock:
        if name in _libs:
            return _libs[name]
        lib = None
        if not native_enabled():
            _status[name] = "disabled (TGSFORMER_NATIVE=0)"
        else:
            try:
                path = _build(name)
                lib = ctypes.CDLL(str(path))
                _status[name] = f"loaded {path}"
            except (OSError, subprocess.SubprocessError) as e:
                _status[name] = f"unavailable: {e}"
                log.warning("native kernel %s unavailable, using the torch implementation: %s", name, e)
        _libs[name] = lib
        return lib


def native_status() -> dict[str, str]:
    """``{kernel: 'loaded <path>' | 'disabled ...' | 'unavailable: <reason>'}`` of the kernels used so far."""
    with _lock:
        return dict(_status)


_i64, _f64, _ptr = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p


def _bind(name: str, symbol: str, restype, argtypes: list):
    """``symbol`` of the library built from ``<name>.c`` with its C signature, or None."""
    lib = load(name)
    if lib is None:
        return None
    fn = getattr(lib, symbol)  # ctypes caches the function object per library: set once
    if fn.argtypes is None:
        fn.restype, fn.argtypes = restype, argtypes
    return fn


def splat_grid_kernel():
    """``(tgs_splat_grid, tgs_splat_finish)`` of ``splat_grid.c``, or None."""
    fn = _bind("splat_grid", "tgs_splat_grid", _i64, [_i64, _ptr, _ptr, _ptr, _i64, _f64, _f64, _f64, _f64, _i64, _i64, _i64, _f64, _ptr, _ptr])
    return None if fn is None else (fn, _bind("splat_grid", "tgs_splat_finish", None, [_i64, _i64, _ptr, _ptr]))


def deformable_sample_kernel():
    """``tgs_deformable_sample`` of ``deformable_sample.c``, or None."""
    return _bind("deformable_sample", "tgs_deformable_sample", None, [_i64, _i64, _i64, _i64, _i64, _ptr, _ptr, _ptr, _ptr, _ptr])


def max_last_dim_kernel():
    """``tgs_max_last_dim`` of ``max_last_dim.c``, or None."""
    return _bind("max_last_dim", "tgs_max_last_dim", None, [_i64, _i64, _ptr, _ptr, _ptr])


def max_last_dim(x):
    """``torch.max(x, -1)`` (values, indices) of a float32 CPU tensor through the C loop, or None
    when the kernel is unavailable (or ``x`` does not qualify: other dtype / device, needs grad)."""
    import torch

    if x.dtype != torch.float32 or x.device.type != "cpu" or x.dim() < 1 or x.shape[-1] == 0 or (x.requires_grad and torch.is_grad_enabled()):
        return None
    fn = max_last_dim_kernel()
    if fn is None:
        return None
    xc = x.detach().contiguous()
    C = xc.shape[-1]
    V = xc.numel() // C
    values = torch.empty(xc.shape[:-1], dtype=torch.float32)
    indices = torch.empty(xc.shape[:-1], dtype=torch.int64)
    fn(V, C, xc.data_ptr(), values.data_ptr(), indices.data_ptr())
    return values, indices


def depth_register_kernel():
    """``tgs_depth_register`` of ``depth_register.c``, or None."""
    return _bind(
        "depth_register", "tgs_depth_register", _i64,
        [_i64, _i64, _ptr, _ptr, _ptr, _ptr, _ptr, _f64, _f64, _f64, _f64, _f64, _i64, _i64, _i64, _f64, _ptr],
    )  # fmt: skip
