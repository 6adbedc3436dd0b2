"""CPU thread settings of the online pipeline: how many torch / OpenMP threads, and how they wait.

The node, ``tgsformer run`` and the demo call :func:`prepare_openmp` before anything imports
torch and :func:`configure_threads` once before the first frame. Why (measured with
``benchmarks/bench_step_vs_baseline.py`` on a 2-core VM, docs/benchmarks.md): a mapping step is
hundreds of small ATen ops, each a parallel region; with 2 OpenMP threads on 2 cores, one busy
process beside the mapper (a robot's drivers, SLAM, a planner) stalls every region's barrier on
the thread that lost its core, and libgomp's default active waiting spins the other thread
meanwhile, so the step took 4-6x longer than on a quiet machine. One thread per step (the default)
never waits for a descheduled partner, and passive waiting (``OMP_WAIT_POLICY=PASSIVE``) makes idle
OpenMP threads sleep instead of spinning when more threads are asked for.

No torch import at module level: :func:`prepare_openmp` must run before libgomp reads its
environment, which happens when torch is first imported.
"""

from __future__ import annotations

import os
import sys

from tgsformer_core.errors import InputError

DEFAULT_THREADS = 1
"""Threads used when neither a ``threads`` setting nor ``OMP_NUM_THREADS`` asks otherwise: the
fastest setting with one busy process beside the mapper on a 2-core machine (docs/benchmarks.md)."""

DEFAULT_WAIT_POLICY = "PASSIVE"
"""``OMP_WAIT_POLICY`` set by :func:`prepare_openmp` unless the environment already has one."""


def prepare_openmp(wait_policy: str = DEFAULT_WAIT_POLICY) -> bool:
    """Set ``OMP_WAIT_POLICY`` (unless already set) for the OpenMP runtime torch will load.

    Must run before the process first imports torch (libgomp reads its environment once, when
    it is loaded). Returns True when the setting can still take effect, False when torch was
    already imported (then the runtime keeps whatever it started with).
    """
    if wait_policy.upper() not in ("PASSIVE", "ACTIVE"):
        raise InputError(f"wait_policy: expected 'PASSIVE' or 'ACTIVE', got {wait_policy!r}")
    if "torch" in sys.modules:
        return False
    os.environ.setdefault("OMP_WAIT_POLICY", wait_policy.upper())
    return True


def resolve_threads(threads: int | None) -> int:
    """Threads to use: ``threads`` if > 0, else ``OMP_NUM_THREADS`` when set to a positive
    integer, else :data:`DEFAULT_THREADS`."""
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 0):
        raise InputError(f"threads: expected an int >= 0 (0 = OMP_NUM_THREADS or {DEFAULT_THREADS}), got {threads!r}")
    if threads:
        return threads
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) > 0:
        return int(env)
    return DEFAULT_THREADS


def configure_threads(threads: int | None = None) -> int:
    """Apply :func:`resolve_threads` to torch's intra-op pool (``torch.set_num_threads``) and
    return the number applied. Threads started later (the node's worker) use it too."""
    n = resolve_threads(threads)
    import torch

    torch.set_num_threads(n)
    return n


def thread_settings() -> dict[str, object]:
    """What is in effect, for logs and JSON summaries: torch threads and OpenMP's wait policy."""
    import torch

    return {"torch_threads": torch.get_num_threads(), "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "(runtime default)")}
