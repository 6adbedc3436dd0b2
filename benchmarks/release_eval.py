"""The release evaluation of a checkpoint: the runs behind docs/eval_synthetic_val.md and
docs/eval_synthetic_unseen.md, and those two pages (and docs/efficiency.png) written from them.

val (v2 world, seed 0, 12 rooms): the local protocol, then the embodied protocol once per variant
(no_temporal, tgsformer_c, no_cavf, tgsformer), one process each (the same numbers as one
``--protocol both --variants all``); unseen (``--world unseen --seed 1``, 10 rooms): both
protocols for tgsformer and no_temporal. Every run is ``tgsformer eval`` with one torch thread,
``--jobs`` of them at a time; a run whose ``results.json`` exists is not repeated, so an
interrupted release evaluation resumes.

    .venv/bin/tgsformer generate --out data/synth2_val12 --world v2 --seed 0 --train 0 --val 12
    .venv/bin/tgsformer generate --out data/synth2_unseen10 --world unseen --seed 1 --train 0 --val 10
    .venv/bin/python benchmarks/release_eval.py --checkpoint runs/r4_s2/checkpoint --out runs/release_r4 \\
        --recipe "issue 24, fourth session: ..."
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tgsformer_core.classes import OCCUPIED_CLASS_NAMES
from tgsformer_core.evaluation.evaluate import VARIANTS as VAL_VARIANTS
from tgsformer_core.evaluation.evaluate import EmbodiedTrace, plot_efficiency

ROOT = Path(__file__).resolve().parents[1]
UNSEEN_VARIANTS = "tgsformer,no_temporal"  # the unseen run's ``--variants``, as its page quotes it

VAL_TITLE = "# Synthetic val split (12 rooms, 360 frames, never seen in training)"
UNSEEN_TITLE = (
    "# Generalisation split (`--world unseen`: 10 rooms of U-shaped floor plans and corridors, camera at 0.35-0.75 m;"
    " never used in training or to choose a run)"
)


def _machine() -> str:
    """'2-core AMD EPYC' from this machine's CPU model name and core count."""
    name = platform.processor() or "CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()}-core {name}"


def runs(val_data: str, unseen_data: str) -> list[tuple[str, list[str]]]:
    """(run name, ``tgsformer eval`` arguments without checkpoint and out) in page order."""
    out = [("val_local", ["--data", val_data, "--protocol", "local"])]
    out += [(f"val_embodied_{v}", ["--data", val_data, "--protocol", "embodied", "--variants", v]) for v in VAL_VARIANTS]
    out.append(("unseen_both", ["--data", unseen_data, "--protocol", "both", "--variants", UNSEEN_VARIANTS]))
    return out


def run_one(name: str, args: list[str], checkpoint: str, out: Path) -> Path:
    """One evaluation into ``out/name`` (skipped when its results.json exists); returns that folder."""
    folder = out / name
    if (folder / "results.json").exists():
        return folder
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = ["nice", "-n", "10", sys.executable, "-m", "tgsformer_core.evaluation.evaluate", *args, "--checkpoint", checkpoint, "--out", str(folder), "--no-progress"]
    log = out / f"{name}.log"
    with log.open("w") as fh:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, stdout=fh, stderr=subprocess.STDOUT, check=False)
    if proc.returncode != 0 or not (folder / "results.json").exists():
        raise RuntimeError(f"{name} failed (exit {proc.returncode}); see {log}")
    print(f"{name}: done", flush=True)
    return folder


def write_pages(out: Path, checkpoint: str, recipe: str, val_data: str, unseen_data: str, docs: Path) -> None:
    """docs/eval_synthetic_val.md and docs/eval_synthetic_unseen.md from the runs' tables.md."""
    when = f"{datetime.date.today().isoformat()}, {_machine()}, 1 thread"
    val_tables = "\n".join((out / name / "tables.md").read_text().strip() + "\n" for name, _ in runs(val_data, unseen_data)[:-1])
    (docs / "eval_synthetic_val.md").write_text(
        f"{VAL_TITLE}\n\nShipped `tiny` checkpoint ({recipe}; recipe in the [model card](model_card.md#recipe-of-the-shipped-model)), "
        f"from `tgsformer eval --data {val_data} --checkpoint {checkpoint} --protocol local` and `--protocol embodied --variants V` for each "
        f"variant (one process per protocol / variant, same numbers as one `--protocol both --variants all`; {when}; "
        f"written by `benchmarks/release_eval.py`).\n\n{val_tables}"
    )
    unseen_tables = (out / "unseen_both" / "tables.md").read_text().strip() + "\n"
    (docs / "eval_synthetic_unseen.md").write_text(
        f"{UNSEEN_TITLE}\n\nShipped `tiny` checkpoint ({recipe}), from `tgsformer eval --data {unseen_data} --checkpoint {checkpoint} "
        f"--protocol both --variants {UNSEEN_VARIANTS}` ({when}; written by `benchmarks/release_eval.py`).\n\n{unseen_tables}"
    )


def write_efficiency_plot(out: Path, png: Path) -> None:
    """docs/efficiency.png: the first val scene's per-frame traces of the four embodied runs in one
    plot (``plot_efficiency``, as one ``--variants all`` run draws it)."""
    traces = {}
    for v in ("tgsformer", "no_temporal", "tgsformer_c", "no_cavf"):  # the legend order of the earlier plots
        for name, t in json.loads((out / f"val_embodied_{v}" / "results.json").read_text()).get("efficiency_traces", {}).items():
            traces[name] = EmbodiedTrace(**t)
    plot_efficiency(traces, png)


CLASSES = OCCUPIED_CLASS_NAMES  # the table columns: every class but empty
VARIANT_LABELS = {"no_temporal": "no temporal fusion", "tgsformer_c": "TGSFormer-C (concatenation)", "no_cavf": "no CAVF (DTE, accumulate)", "tgsformer": "TGSFormer (full)"}


def _cells(g: dict) -> str:
    return " | ".join([f"{100 * g['iou']:.2f}", *(f"{100 * g['per_class'][c]:.2f}" for c in CLASSES), f"{100 * g['miou']:.2f}"])


def card_rows(out: Path, label: str) -> str:
    """The rows of docs/model_card.md's three result tables (val local, val embodied, unseen) for
    the runs in ``out``, each row starting with ``label``."""

    def res(name):
        return json.loads((out / name / "results.json").read_text())

    loc = res("val_local")["local"]
    lines = ["val, local:", f"| {label}, camera frustum (ISO, the paper's) | {_cells(loc['fov'])} |", f"| {label}, whole 60x60x36 box | {_cells(loc['box'])} |"]
    lines.append("val, embodied:")
    for v in VAL_VARIANTS:
        e = res(f"val_embodied_{v}")["embodied"][v]
        lines.append(f"| {label}: {VARIANT_LABELS[v]} | {_cells(e['global'])} | {e['primitives_per_frame']:,.0f} | {e['final_memory_primitives']:,.0f} | {e['final_memory_mb']:.2f} |")
    u = res("unseen_both")
    lines += ["unseen:", f"| {label}, local, camera frustum | {_cells(u['local']['fov'])} |"]
    lines += [f"| {label}, embodied, {VARIANT_LABELS[v]} | {_cells(u['embodied'][v]['global'])} |" for v in VAL_VARIANTS if v in UNSEEN_VARIANTS.split(",")]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True, type=Path, help="folder of the runs (one sub-folder each)")
    p.add_argument("--recipe", required=True, help="one line on what the checkpoint is, for the pages' headers")
    p.add_argument("--val-data", default="data/synth2_val12")
    p.add_argument("--unseen-data", default="data/synth2_unseen10")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--docs", type=Path, default=ROOT / "docs")
    p.add_argument("--card-rows", metavar="LABEL", default=None, help="only print the model card's table rows for the finished runs in --out")
    a = p.parse_args()
    if a.card_rows:
        print(card_rows(a.out, a.card_rows))
        return
    a.out.mkdir(parents=True, exist_ok=True)
    todo = runs(a.val_data, a.unseen_data)
    # the longest runs first, so that the pool's last job is a short one
    order = sorted(todo, key=lambda r: r[0] not in ("unseen_both", "val_embodied_no_cavf", "val_embodied_tgsformer_c"))
    with ThreadPoolExecutor(max_workers=a.jobs) as pool:
        for f in [pool.submit(run_one, name, args, a.checkpoint, a.out) for name, args in order]:
            f.result()
    write_pages(a.out, a.checkpoint, a.recipe, a.val_data, a.unseen_data, a.docs)
    write_efficiency_plot(a.out, a.docs / "efficiency.png")
    print(f"wrote {a.docs / 'eval_synthetic_val.md'}, {a.docs / 'eval_synthetic_unseen.md'} and {a.docs / 'efficiency.png'}")


if __name__ == "__main__":
    main()
