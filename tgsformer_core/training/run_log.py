"""Loss curves of a run: appended to a CSV as training goes, plotted to PNG."""

from __future__ import annotations

import csv
import math
from collections import deque
from pathlib import Path


class CsvLog:
    """Append rows (dicts) to ``path``; the header is fixed by the first row written.

    On resume, rows with ``step`` beyond the resumed step are dropped, so a curve never holds the
    same step twice.
    """

    def __init__(self, path: str | Path, resume_step: int | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fields: list[str] | None = None
        if resume_step is not None and self.path.exists():
            rows = read_csv(self.path)
            kept = [r for r in rows if float(r.get("step", 0)) <= resume_step]
            if kept:
                self.fields = list(kept[0].keys())
                with self.path.open("w", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=self.fields)
                    w.writeheader()
                    w.writerows(kept)
            else:
                self.path.unlink()
        elif self.path.exists():
            self.path.unlink()

    def write(self, row: dict[str, float | int | str]) -> None:
        new = self.fields is None
        if new:
            self.fields = list(row.keys())
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def running_mean(values: list[float], window: int) -> list[float]:
    """Mean of the last ``window`` finite values at each position (fewer at the start; NaN
    where there is none yet): the trend line of a noisy loss curve."""
    out, tail = [], deque(maxlen=window)
    for v in values:
        if not math.isnan(v):
            tail.append(v)
        out.append(sum(tail) / len(tail) if tail else math.nan)
    return out


def plot_curves(csv_path: str | Path, png_path: str | Path, keys: list[str] | None = None, title: str = "") -> Path:
    """Plot every numeric column (or ``keys``) against ``step`` on a log y axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_csv(csv_path)
    png_path = Path(png_path)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    if rows:
        steps = [float(r["step"]) for r in rows]
        cols = keys or [k for k in rows[0] if k not in ("step", "epoch", "lr", "time_s", "grad_norm", "memory", "scene_pos", "scene_frame")]
        for k in cols:
            ys = []
            for r in rows:
                try:
                    ys.append(float(r[k]))
                except (KeyError, ValueError):
                    ys.append(math.nan)
            if not any(y > 0 for y in ys if not math.isnan(y)):
                continue  # a disabled term (all zero) has no place on a log axis
            ax.plot(steps, ys, label=k, lw=2 if k == "total" else 1, alpha=0.5 if k == "total" else 1.0)
            if k == "total" and len(ys) >= 20:
                window = max(5, len(ys) // 20)
                ax.plot(steps, running_mean(ys, window), color="black", lw=1.5, label=f"total, running mean of {window} points")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    return png_path
