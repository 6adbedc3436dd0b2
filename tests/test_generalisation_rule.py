"""The issue-24 selection rule (tgsformer_core.evaluation.generalisation) on results.json files
written the way ``tgsformer eval --protocol embodied`` writes them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tgsformer_core.classes import OCCUPIED_CLASS_NAMES
from tgsformer_core.errors import InputError
from tgsformer_core.evaluation.generalisation import (
    Candidate,
    SelectionRule,
    choose,
    load_scores,
    main,
    parse_candidate,
    table,
)

# r17's start and four candidates as docs/training.md reports them (IoU, mIoU per set; percent);
# the start is not a candidate, its choosing mean (42.36) is the bar
R17_START = {"val8": (65.08, 50.12), "unseen8": (59.23, 29.85), "ua8": (60.26, 40.18), "v3val8": (58.04, 31.71), "rc8": (62.81, 45.25)}
R17 = {
    "a0.25": (0.25, {"val8": (64.36, 49.75), "unseen8": (59.06, 29.94), "ua8": (59.83, 40.36), "v3val8": (57.25, 31.20), "rc8": (63.09, 45.73)}),
    "a0.5": (0.5, {"val8": (63.35, 48.69), "unseen8": (58.83, 29.85), "ua8": (58.53, 39.82), "v3val8": (55.66, 30.09), "rc8": (62.34, 45.39)}),
    "a0.75": (0.75, {"val8": (62.63, 46.52), "unseen8": (58.61, 29.36), "ua8": (57.43, 39.43), "v3val8": (53.42, 29.92), "rc8": (61.09, 44.28)}),
    "s2": (1.0, {"val8": (61.11, 45.42), "unseen8": (58.33, 28.96), "ua8": (55.68, 38.56), "v3val8": (51.78, 28.81), "rc8": (60.44, 43.03)}),
}
R17_RULE = SelectionRule(min_val8_miou=47.5, min_floor_iou=60.56, bar=42.36)


def _write(prefix: Path, sets: dict[str, tuple[float, float]], tvs: float = 0.0) -> Path:
    """One eval_generalisation.sh output: per set a results.json whose per-class IoUs average to
    the set's mIoU (tvs fixed, the rest equal)."""
    for name, (iou, miou) in sets.items():
        n = len(OCCUPIED_CLASS_NAMES)
        rest = (miou / 100 * n - tvs / 100) / (n - 1)
        per_class = {k: (tvs / 100 if k == "tvs" else rest) for k in OCCUPIED_CLASS_NAMES}
        g = {"iou": iou / 100, "miou": miou / 100, "per_class": per_class, "absent_classes": []}
        d = prefix / name
        d.mkdir(parents=True, exist_ok=True)
        (d / "results.json").write_text(json.dumps({"embodied": {"tgsformer": {"global": g}}}))
    return prefix


def _r17(tmp_path: Path, **changed) -> list[Candidate]:
    cands = []
    for name, (alpha, sets) in R17.items():
        sets = {**sets, **changed.get(name, {})}
        cands.append(Candidate(name, alpha, load_scores(_write(tmp_path / name, sets))))
    return cands


def test_r17_as_documented_only_alpha_025_eligible_and_not_taken(tmp_path):
    d = choose(_r17(tmp_path), R17_RULE)
    assert d.pick is not None and d.pick.name == "a0.25"
    assert d.pick.choosing_miou == pytest.approx((49.75 + 31.20 + 45.73) / 3)
    assert not d.taken  # 42.23 <= 42.36, as docs/training.md says
    assert d.reasons["a0.5"].startswith("mean val8/v3val8 IoU 59.5") and d.reasons["a0.5"].endswith("< 60.56")
    assert "val8 mIoU 46.52 < 47.50" in d.reasons["a0.75"]
    assert "val8 mIoU 45.42" in d.reasons["s2"]
    assert d.as_json()["pick"] == "a0.25" and d.as_json()["taken"] is False


def test_bar_decides_taken(tmp_path):
    d = choose(_r17(tmp_path), SelectionRule(47.5, 60.56, bar=42.0))
    assert d.pick.name == "a0.25" and d.taken


def test_reporting_sets_never_choose(tmp_path):
    # unseen8 and ua8 turned upside down: the decision is the same
    flipped = {n: {"unseen8": (10.0, 90.0 - 10 * i), "ua8": (5.0, 5.0 + 20 * i)} for i, n in enumerate(R17)}
    a = choose(_r17(tmp_path / "a"), R17_RULE)
    b = choose(_r17(tmp_path / "b", **flipped), R17_RULE)
    assert (a.pick.name, a.taken) == (b.pick.name, b.taken)


def test_highest_choosing_mean_wins_and_ties_go_to_smaller_alpha(tmp_path):
    # every candidate eligible; s2 best by 1.0, a0.75 within the tie of it
    good = {"val8": (66.0, 50.0), "v3val8": (60.0, 30.0)}
    changed = {n: dict(good, rc8=(60.0, 40.0)) for n in R17}
    changed["s2"]["rc8"] = (60.0, 43.0)
    changed["a0.75"]["rc8"] = (60.0, 42.0)  # mean 40.67 vs s2's 41.0: outside a 0.05 tie
    d = choose(_r17(tmp_path / "a", **changed), SelectionRule(47.5, 60.56, 40.0))
    assert d.pick.name == "s2" and d.taken
    changed["a0.75"]["rc8"] = (60.0, 42.9)  # 40.967: within 0.05 of 41.0 -> the smaller alpha
    d = choose(_r17(tmp_path / "b", **changed), SelectionRule(47.5, 60.56, 40.0))
    assert d.pick.name == "a0.75" and "larger alpha" in d.reasons["s2"]


def test_missing_set_is_not_eligible(tmp_path):
    sets = dict(R17["a0.25"][1])
    del sets["rc8"]
    c = Candidate("x", 0.25, load_scores(_write(tmp_path / "x", sets)))
    d = choose([c], R17_RULE)
    assert d.pick is None and not d.taken and "rc8" in d.reasons["x"]


def test_bad_inputs_are_refused(tmp_path):
    with pytest.raises(InputError, match="3 or 4 numbers"):
        SelectionRule.parse("47.5,60")
    with pytest.raises(InputError, match="NAME=PREFIX@ALPHA"):
        parse_candidate(str(tmp_path))
    with pytest.raises(InputError, match="no <set>/results.json"):
        parse_candidate(f"x={tmp_path}@0.5")
    c = Candidate("x", 0.0, {})
    with pytest.raises(InputError, match="names must differ"):
        choose([c, c], R17_RULE)
    bad = tmp_path / "bad" / "val8"
    bad.mkdir(parents=True)
    (bad / "results.json").write_text(json.dumps({"local": {}}))
    with pytest.raises(InputError, match="not an embodied tgsformer evaluation"):
        load_scores(tmp_path / "bad")


def test_cli_table_and_decision(tmp_path, capsys):
    args = [f"{n}={_write(tmp_path / n, sets, tvs=7.0)}@{alpha}" for n, (alpha, sets) in R17.items()]
    start = f"start={_write(tmp_path / 'start', R17_START)}@0"
    assert main(["table", "--start", start, *args, "--rule", "47.5,60.56,42.36"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[2].startswith("| start | 65.08 / 50.12 |") and "| 42.36 |" in out.splitlines()[2]
    rows = [line for line in out.splitlines() if line.startswith("| a0.25")]
    assert rows == ["| a0.25 | 64.36 / 49.75 | 59.06 / 29.94 | 59.83 / 40.36 | 57.25 / 31.20 | 63.09 / 45.73 | 42.23 | 60.80 | 9.39 | 7.00 |"]
    decision = json.loads(out[out.index("{") :])
    assert decision["pick"] == "a0.25" and decision["taken"] is False
    assert main(["summary", str(tmp_path / "s2")]) == 0
    summary = capsys.readouterr().out
    assert summary.splitlines()[2].startswith("| val8 | 61.11 |") and "| 45.42 | 45.42 | - |" in summary.splitlines()[2]
    assert main(["table", args[0], "--class-column", "sofas"]) == 2
    assert main(["table", f"x={tmp_path}@1"]) == 2


def test_table_shows_missing_sets():
    assert table([Candidate("none", 0.0, {})], None).splitlines()[-1] == "| none | - | - | - | - | - | - | - | - |"
