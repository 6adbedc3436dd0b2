#!/usr/bin/env bash
# The issue-24 comparison: one checkpoint, embodied protocol, full TGSFormer, on four 4-scene sets
# (the same scenes for every before / after row; see docs/training.md#generalisation-sets):
#   val4     v2 val scenes 9000-9003, seed 0          (the first 4 of the shipped model's 12 val rooms)
#   unseen4  --world unseen val scenes 9000-9003, seed 1 (the first 4 of the 10-room unseen split)
#   ua4      --world unseen_appearance, seed 0: val4's layouts, labels and cameras, swapped palettes
#   v3val4   --world v3 val scenes 9000-9003, seed 0
# Only val4 / v3val4 may choose a run; unseen4 and ua4 only report.
# usage: benchmarks/eval_generalisation.sh [CHECKPOINT|shipped] [OUT_PREFIX]   (CPU, one thread, nice)
set -euo pipefail
cd "$(dirname "$0")/.."
CKPT=${1:-shipped}
OUT=${2:-runs/gen_eval_${CKPT//\//_}}
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
gen() {  # name world seed
    [ -f "data/$1/synthetic_config.json" ] || nice -n 10 "$PY" -m tgsformer_core.data.synthetic --out "data/$1" --train 0 --val 4 --workers 1 --no-progress --world "$2" --seed "$3"
}
gen synth2_val4 v2 0
gen synth2_unseen4 unseen 1
gen synth2_unseen_app4 unseen_appearance 0
gen synth3_val4 v3 0
ck=()
[ "$CKPT" = shipped ] || ck=(--checkpoint "$CKPT")
for set in val4:synth2_val4 unseen4:synth2_unseen4 ua4:synth2_unseen_app4 v3val4:synth3_val4; do
    name=${set%%:*} data=${set#*:}
    [ -f "$OUT/$name/results.json" ] && continue
    /usr/bin/time -f "$name %e s" nice -n 10 "$PY" -m tgsformer_core.evaluation.evaluate --data "data/$data" "${ck[@]}" \
        --protocol embodied --variants tgsformer --out "$OUT/$name" --no-progress
done
for name in val4 unseen4 ua4 v3val4; do echo "== $name"; cat "$OUT/$name/tables.md" 2>/dev/null || true; done
