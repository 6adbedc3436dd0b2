"""``tgsformer bench``: run the benchmark scripts of ``benchmarks/`` and print their tables."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

BENCHMARKS = {
    "geometry": "bench_geometry.py",
    "model": "bench_model.py",
    "node": "bench_node.py",
    "visualize": "bench_visualize.py",
    "scale": "bench_scale.py",
}
ROOT = Path(__file__).resolve().parents[1] / "benchmarks"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tgsformer bench", description=__doc__)
    p.add_argument("which", nargs="*", default=["geometry"], help=f"benchmarks to run: {', '.join(BENCHMARKS)} or all")
    p.add_argument("--args", default="", help="extra arguments passed to each script (quoted)")
    args = p.parse_args(argv)
    names = list(BENCHMARKS) if args.which == ["all"] else args.which
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"tgsformer bench: unknown benchmark(s) {unknown}; expected {', '.join(BENCHMARKS)} or all", file=sys.stderr)
        return 2
    if not ROOT.is_dir():
        print(f"tgsformer bench: {ROOT} not found (benchmarks ship with the source checkout, not the wheel)", file=sys.stderr)
        return 2
    rc = 0
    for n in names:
        print(f"## {n}\n", flush=True)
        rc |= subprocess.call([sys.executable, str(ROOT / BENCHMARKS[n]), *args.args.split()])
    return rc


if __name__ == "__main__":
    sys.exit(main())
