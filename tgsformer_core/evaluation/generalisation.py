"""Issue 24's generalisation sets and the rule that chooses a run on them.

``benchmarks/eval_generalisation.sh CHECKPOINT PREFIX`` evaluates one checkpoint (embodied
protocol, full TGSFormer) on five 8-scene sets and writes ``PREFIX/<set>/results.json``
(docs/training.md#generalisation-sets). This module reads those files back and applies a
selection rule written before the run started:

* a candidate is **eligible** if its val8 mIoU and its mean val8 / v3val8 IoU reach the rule's
  floors;
* the eligible candidate with the highest mean mIoU over the **choosing** sets (val8, v3val8,
  rc8) wins; candidates within ``tie`` of it go to the smallest interpolation α (the one closest
  to the start);
* the winner replaces the shipped model only if its mean is above the rule's ``bar``.

unseen8 and ua8 are read and shown, never used to choose.

    python -m tgsformer_core.evaluation.generalisation summary runs/gen_eval_r18_s2
    python -m tgsformer_core.evaluation.generalisation table --start shipped=runs/gen_eval_shipped@0 \\
        a0.25=runs/gen_eval_r18_a0.25@0.25 s2=runs/gen_eval_r18_s2@1 --rule 47.5,60.56,42.36

The start (the shipped model) is a table row, not a candidate: the rule's bar is its score.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from tgsformer_core.classes import OCCUPIED_CLASS_NAMES
from tgsformer_core.errors import InputError

GENERALISATION_SETS: tuple[str, ...] = ("val8", "unseen8", "ua8", "v3val8", "rc8")
"""The five sets in the order every table shows them."""
CHOOSING_SETS: tuple[str, ...] = ("val8", "v3val8", "rc8")
"""The sets whose mean mIoU chooses a run (from r17 on)."""
IOU_FLOOR_SETS: tuple[str, ...] = ("val8", "v3val8")
"""The sets whose mean IoU an eligible run keeps above the rule's floor."""
GAP_SETS: tuple[str, str] = ("val8", "ua8")
"""The issue's done-when gap: val mIoU minus unseen_appearance mIoU (reported, never choosing)."""


@dataclass(frozen=True)
class SetScore:
    """One set's embodied scores, in percent. ``per_class``: class name -> IoU; ``absent``: the
    classes with neither ground truth nor prediction (counted as 0 in ``miou``)."""

    iou: float
    miou: float
    per_class: dict[str, float]
    absent: tuple[str, ...]

    @property
    def miou_present(self) -> float:
        present = [v for k, v in self.per_class.items() if k not in self.absent]
        return sum(present) / len(present) if present else 0.0


def load_scores(prefix: Path | str) -> dict[str, SetScore]:
    """The sets of ``prefix`` (an ``eval_generalisation.sh`` output) that have a ``results.json``."""
    out: dict[str, SetScore] = {}
    for name in GENERALISATION_SETS:
        path = Path(prefix) / name / "results.json"
        if not path.exists():
            continue
        try:
            g = json.loads(path.read_text())["embodied"]["tgsformer"]["global"]
        except (KeyError, json.JSONDecodeError) as e:
            raise InputError(f"{path}: not an embodied tgsformer evaluation ({e})") from e
        out[name] = SetScore(
            iou=100.0 * g["iou"],
            miou=100.0 * g["miou"],
            per_class={k: 100.0 * v for k, v in g["per_class"].items()},
            absent=tuple(g.get("absent_classes", ())),
        )
    return out


@dataclass(frozen=True)
class Candidate:
    """One checkpoint under a rule: its ``name`` in tables, its interpolation ``alpha`` between the
    start (0) and the run's end (1), and its scores."""

    name: str
    alpha: float
    scores: dict[str, SetScore]

    def _mean(self, sets: tuple[str, ...], attr: str) -> float | None:
        if any(s not in self.scores for s in sets):
            return None
        return sum(getattr(self.scores[s], attr) for s in sets) / len(sets)

    @property
    def choosing_miou(self) -> float | None:
        """Mean mIoU over :data:`CHOOSING_SETS` (``None`` if one is missing)."""
        return self._mean(CHOOSING_SETS, "miou")

    @property
    def floor_iou(self) -> float | None:
        """Mean IoU over :data:`IOU_FLOOR_SETS`."""
        return self._mean(IOU_FLOOR_SETS, "iou")

    @property
    def gap(self) -> float | None:
        """val8 mIoU minus ua8 mIoU (reported only)."""
        a, b = GAP_SETS
        if a not in self.scores or b not in self.scores:
            return None
        return self.scores[a].miou - self.scores[b].miou


@dataclass(frozen=True)
class SelectionRule:
    """A rule as docs/training.md writes it before a run: the floors, the bar the winner's
    choosing mean must exceed, and the tie width that sends a choice to the smaller α."""

    min_val8_miou: float
    min_floor_iou: float
    bar: float
    tie: float = 0.05

    @classmethod
    def parse(cls, text: str) -> SelectionRule:
        """``"MIN_VAL8_MIOU,MIN_MEAN_IOU,BAR[,TIE]"`` (percent)."""
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError as e:
            raise InputError(f"rule: expected numbers 'MIN_VAL8_MIOU,MIN_MEAN_IOU,BAR[,TIE]', got {text!r}") from e
        if len(values) not in (3, 4):
            raise InputError(f"rule: expected 3 or 4 numbers 'MIN_VAL8_MIOU,MIN_MEAN_IOU,BAR[,TIE]', got {text!r}")
        return cls(*values)

    def ineligible_because(self, c: Candidate) -> str | None:
        """Why ``c`` is not eligible, or ``None`` if it is."""
        if c.choosing_miou is None or c.floor_iou is None:
            missing = [s for s in (*CHOOSING_SETS, *IOU_FLOOR_SETS) if s not in c.scores]
            return f"not evaluated on {', '.join(dict.fromkeys(missing))}"
        if c.scores["val8"].miou < self.min_val8_miou:
            return f"val8 mIoU {c.scores['val8'].miou:.2f} < {self.min_val8_miou:.2f}"
        if c.floor_iou < self.min_floor_iou:
            return f"mean {'/'.join(IOU_FLOOR_SETS)} IoU {c.floor_iou:.2f} < {self.min_floor_iou:.2f}"
        return None


@dataclass(frozen=True)
class Decision:
    """What a rule made of its candidates: the ``pick`` (``None`` if none is eligible), whether it
    is ``taken`` (its choosing mean above the bar), and why each other candidate was not picked."""

    pick: Candidate | None
    taken: bool
    reasons: dict[str, str]

    def as_json(self) -> dict:
        return {
            "pick": None if self.pick is None else self.pick.name,
            "pick_alpha": None if self.pick is None else self.pick.alpha,
            "pick_choosing_miou": None if self.pick is None else round(self.pick.choosing_miou, 2),
            "taken": self.taken,
            "reasons": self.reasons,
        }


def choose(candidates: list[Candidate], rule: SelectionRule) -> Decision:
    """Apply ``rule`` to ``candidates`` (see the module docstring). Candidate names must differ."""
    names = [c.name for c in candidates]
    if len(set(names)) != len(names):
        raise InputError(f"candidates: names must differ, got {names}")
    reasons: dict[str, str] = {}
    eligible: list[Candidate] = []
    for c in candidates:
        why = rule.ineligible_because(c)
        if why is None:
            eligible.append(c)
        else:
            reasons[c.name] = why
    if not eligible:
        return Decision(None, False, reasons)
    best = max(c.choosing_miou for c in eligible)
    near = [c for c in eligible if c.choosing_miou >= best - rule.tie]
    pick = min(near, key=lambda c: (c.alpha, -c.choosing_miou))
    for c in eligible:
        if c is not pick:
            reasons[c.name] = f"choosing mean {c.choosing_miou:.2f}, below the pick's" if all(c is not n for n in near) else f"within {rule.tie} of the best, larger alpha"
    taken = pick.choosing_miou > rule.bar
    if not taken:
        reasons[pick.name] = f"choosing mean {pick.choosing_miou:.2f} <= bar {rule.bar:.2f}"
    return Decision(pick, taken, reasons)


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def table(candidates: list[Candidate], class_column: str | None = "tvs") -> str:
    """The markdown table of docs/training.md: each set's IoU / mIoU, the choosing mean, the
    floor IoU mean, the val8 - ua8 gap, and (``class_column``) one class's IoU on ua8."""
    head = ["checkpoint", *(f"{s} IoU / mIoU" for s in GENERALISATION_SETS), "mean of " + " / ".join(CHOOSING_SETS) + " mIoU"]
    head += ["mean " + " / ".join(IOU_FLOOR_SETS) + " IoU", "val8 - ua8 mIoU"]
    if class_column:
        head.append(f"ua8 {class_column}")
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for c in candidates:
        cells = [c.name]
        for s in GENERALISATION_SETS:
            sc = c.scores.get(s)
            cells.append("-" if sc is None else f"{sc.iou:.2f} / {sc.miou:.2f}")
        cells += [_fmt(c.choosing_miou), _fmt(c.floor_iou), _fmt(c.gap)]
        if class_column:
            ua = c.scores.get("ua8")
            cells.append("-" if ua is None else _fmt(ua.per_class.get(class_column)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary(scores: dict[str, SetScore]) -> str:
    """One checkpoint's per-class table over the sets it was evaluated on."""
    lines = ["| set | IoU | " + " | ".join(OCCUPIED_CLASS_NAMES) + " | mIoU | mIoU (present classes) | absent |"]
    lines.append("|---|" + "---:|" * (len(OCCUPIED_CLASS_NAMES) + 3) + "---|")
    for name, sc in scores.items():
        cells = " | ".join(f"{sc.per_class[k]:.2f}" for k in OCCUPIED_CLASS_NAMES)
        lines.append(f"| {name} | {sc.iou:.2f} | {cells} | {sc.miou:.2f} | {sc.miou_present:.2f} | {', '.join(sc.absent) or '-'} |")
    return "\n".join(lines)


def parse_candidate(text: str) -> Candidate:
    """``NAME=PREFIX@ALPHA`` -> the candidate read from ``PREFIX``."""
    name, sep, rest = text.partition("=")
    prefix, sep2, alpha = rest.rpartition("@")
    if not sep or not sep2 or not name:
        raise InputError(f"candidate: expected NAME=PREFIX@ALPHA, got {text!r}")
    try:
        a = float(alpha)
    except ValueError as e:
        raise InputError(f"candidate {name}: alpha must be a number, got {alpha!r}") from e
    scores = load_scores(prefix)
    if not scores:
        raise InputError(f"candidate {name}: no <set>/results.json under {prefix}")
    return Candidate(name, a, scores)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tgsformer_core.evaluation.generalisation", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_sum = sub.add_parser("summary", help="one checkpoint's per-class table")
    p_sum.add_argument("prefix", help="an eval_generalisation.sh output folder")
    p_tab = sub.add_parser("table", help="candidates' table, and with --rule the rule's decision as JSON")
    p_tab.add_argument("candidates", nargs="+", metavar="NAME=PREFIX@ALPHA")
    p_tab.add_argument("--start", metavar="NAME=PREFIX@ALPHA", help="the run's start: the table's first row, not a candidate")
    p_tab.add_argument("--rule", help="MIN_VAL8_MIOU,MIN_MEAN_IOU,BAR[,TIE] in percent (docs/training.md)")
    p_tab.add_argument("--class-column", default="tvs", help="a class whose ua8 IoU gets a column ('' for none)")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "summary":
            print(summary(load_scores(args.prefix)))
            return 0
        if args.class_column and args.class_column not in OCCUPIED_CLASS_NAMES:
            raise InputError(f"--class-column: expected one of {', '.join(OCCUPIED_CLASS_NAMES)}, got {args.class_column!r}")
        cands = [parse_candidate(t) for t in args.candidates]
        rows = [parse_candidate(args.start)] if args.start else []
        print(table(rows + cands, args.class_column or None))
        if args.rule:
            print(json.dumps(choose(cands, SelectionRule.parse(args.rule)).as_json(), indent=2))
    except InputError as e:
        print(f"generalisation: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
