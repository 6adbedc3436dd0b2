#!/usr/bin/env bash
# The issue-24 comparison: one checkpoint, embodied protocol, full TGSFormer, on five 8-scene sets
# (the same scenes for every before / after row; see docs/training.md#generalisation-sets):
#   val8     v2 val scenes 9000-9007, seed 0            (the first 8 of the shipped model's 12 val rooms)
#   unseen8  --world unseen val scenes 9000-9007, seed 1 (the first 8 of the 10-room unseen split)
#   ua8      --world unseen_appearance, seed 0: val8's layouts, labels and cameras, swapped palettes
#   v3val8   --world v3 val scenes 9000-9007, seed 0
#   rc8      val8, every class recoloured by the training rule at full strength (p 1, blend 0.8-1, shade offset 0.1, outlines filled; tgsformer_core.data.recoloured_set, seed 1)
# Only val8 / v3val8 (and, from r17 on, rc8) may choose a run; unseen8 and ua8 only report.
# usage: benchmarks/eval_generalisation.sh [CHECKPOINT|shipped] [OUT_PREFIX]   (CPU, one thread, nice)
# SETS_ONLY=1 builds the five sets and evaluates nothing.
# A rule over several outputs: python -m tgsformer_core.evaluation.generalisation table NAME=OUT_PREFIX@ALPHA ... --rule ...
set -euo pipefail
cd "$(dirname "$0")/.."
CKPT=${1:-shipped}
OUT=${2:-runs/gen_eval_${CKPT//\//_}}
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
gen() {  # name world seed
    [ -f "data/$1/synthetic_config.json" ] || nice -n 10 "$PY" -m tgsformer_core.data.synthetic --out "data/$1" --train 0 --val 8 --workers 1 --no-progress --world "$2" --seed "$3"
}
gen synth2_val8 v2 0
gen synth2_unseen8 unseen 1
gen synth2_unseen_app8 unseen_appearance 0
gen synth3_val8 v3 0
[ -f data/synth2_val8_rc/recoloured_set.json ] || nice -n 10 "$PY" -m tgsformer_core.data.recoloured_set --src data/synth2_val8 --out data/synth2_val8_rc --seed 1 --p-class 1 --min-blend 0.8 --max-blend 1 --shade-offset 0.1 --fill-px 4 --fill-missing-depth --no-progress
[ -z "${SETS_ONLY:-}" ] || exit 0  # SETS_ONLY=1: build the sets and stop
ck=()
[ "$CKPT" = shipped ] || ck=(--checkpoint "$CKPT")
for set in val8:synth2_val8 unseen8:synth2_unseen8 ua8:synth2_unseen_app8 v3val8:synth3_val8 rc8:synth2_val8_rc; do
    name=${set%%:*} data=${set#*:}
    [ -f "$OUT/$name/results.json" ] && continue
    /usr/bin/time -f "$name %e s" nice -n 10 "$PY" -m tgsformer_core.evaluation.evaluate --data "data/$data" "${ck[@]}" \
        --protocol embodied --variants tgsformer --out "$OUT/$name" --no-progress
done
"$PY" -m tgsformer_core.evaluation.generalisation summary "$OUT"
