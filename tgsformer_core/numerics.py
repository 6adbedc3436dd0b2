"""What decides this machine's floating-point results: the CPU's vector instruction sets, the
kernels torch dispatches to, and the environment variables that change either.

Two x86_64 CPUs give different float32 bits for the same matrix product when their MKL / oneDNN /
ATen kernels differ (AVX-512 vs AVX2 accumulate in other orders). ``tgsformer doctor`` prints
:func:`machine_numerics`; the golden bag stores it beside its outputs (``bags/golden_numerics.py``).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

NUMERICS_ENV_VARS: tuple[str, ...] = (
    "ATEN_CPU_CAPABILITY",  # torch's vectorised ATen kernels: default | avx2 | avx512
    "ONEDNN_MAX_CPU_ISA",  # oneDNN (convolutions): e.g. SSE41, AVX2, AVX512_CORE
    "DNNL_MAX_CPU_ISA",  # the older name of the same
    "MKL_CBWR",  # MKL conditional numerical reproducibility: COMPATIBLE, AVX2, ...
    "MKL_ENABLE_INSTRUCTIONS",  # MKL's highest instruction set
    "NPY_DISABLE_CPU_FEATURES",  # numpy's SIMD dispatch (numpy 2.4: groups such as X86_V3, X86_V4)
    "OMP_NUM_THREADS",  # threads change reduction order
    "MKL_NUM_THREADS",
    "TGSFORMER_NATIVE",  # 0: the torch path instead of our C kernels
)
"""Environment variables that change which kernels compute (and so the float bits)."""

_ISA_PREFIXES = ("sse4", "avx", "fma", "f16c", "amx")


def cpu_flags() -> tuple[str, list[str]]:
    """``(model name, vector ISA flags)`` of the first CPU in ``/proc/cpuinfo`` (Linux; elsewhere
    ``(platform.processor(), [])``)."""
    model, flags = platform.processor() or platform.machine(), []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and model in ("", platform.processor(), platform.machine()):
                model = value.strip()
            elif key in ("flags", "Features") and not flags:
                flags = value.split()
    except OSError:
        pass
    return model, sorted(f for f in flags if f.startswith(_ISA_PREFIXES))


def numerics_env() -> dict[str, str]:
    """The :data:`NUMERICS_ENV_VARS` that are set, with their values."""
    return {k: os.environ[k] for k in NUMERICS_ENV_VARS if k in os.environ}


def machine_numerics() -> dict[str, Any]:
    """CPU, vector ISA, torch's CPU capability and BLAS, and the numerics variables in force."""
    import torch

    model, isa = cpu_flags()
    cfg = torch.__config__.show()
    blas = "mkl" if "BLAS_INFO=mkl" in cfg else next((part.split("=", 1)[1] for part in cfg.split(", ") if part.startswith("BLAS_INFO=")), "unknown")
    return {
        "cpu": model,
        "machine": platform.machine(),
        "vector_isa": isa,
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "blas": blas,
        "threads": torch.get_num_threads(),
        "env": numerics_env(),
    }
