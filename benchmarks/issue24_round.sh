#!/usr/bin/env bash
# One round of issue 24's fine-tuning (r17's recipe; docs/training.md), from nothing or from
# where it stopped: every step is skipped when its output exists, and the two training stages
# resume from their last checkpoint. A round's state lives in the gitignored data/ and runs/,
# which a new VM may not have: the fourteenth session found both gone and started r18 again.
#
#   ROUND=r18 START=tgsformer_core/checkpoints/tiny V3_SEEDS="40 41 42" V2_WORLD=v2_independent V2_SEEDS="24 25" \
#       RULE=47.5,60.56,42.36 nohup setsid benchmarks/issue24_round.sh >> runs/r18.log 2>&1 &
#
# 1. the training rooms: 80 per seed, v3 (data/synth3_sS) and V2_WORLD (data/synth2_sS for v2,
#    data/synth2i_sS for v2_independent), two workers;
# 2. stage 1: 3,000 steps from START on all of them (benchmarks/train_v3_stage1.sh, both cores,
#    S1_FLAGS: by default the recolouring at rc8's strength, r17's recipe);
# 3. stage 2: one epoch on the first two v3 sets and the v2 sets (r12's recipe: lr x0.3, warm-up 50);
# 4. the weights at alpha 0.25 / 0.5 / 0.75 between START and stage 2's end;
# 5. benchmarks/eval_generalisation.sh on START and the five checkpoints, two at a time (it builds
#    the five evaluation sets when missing);
# 6. the round's table and the rule's decision (tgsformer_core.evaluation.generalisation), with
#    RULE as docs/training.md wrote it before the round started.
# A dry run of steps 1-4 (no evaluation), beside nothing else: ROUND=dry START=tgsformer_core/checkpoints/tiny
#   V3_SEEDS="900 901" V2_SEEDS=902 N_ROOMS=1 S1_STEPS=2 EVALUATE=0 benchmarks/issue24_round.sh
# On this 2-core VM: rooms 14 min, stage 1 about 62 min, stage 2 about 70 min (9,600 steps at
# 0.44 s; 0.27 s on the thirteenth session's VM), the evaluations 15 min.
set -euo pipefail
cd "$(dirname "$0")/.."
: "${ROUND:?ROUND=rN names the runs}" "${START:?START: the checkpoint the round starts from}"
: "${V3_SEEDS:?V3_SEEDS: three seeds never trained on}" "${V2_SEEDS:?V2_SEEDS: two seeds never trained on}"
V2_WORLD=${V2_WORLD:-v2}
PY=${PY:-.venv/bin/python}
N_ROOMS=${N_ROOMS:-80}
S1_FLAGS=${S1_FLAGS---class-recolour --class-recolour-p 1 --class-recolour-min-blend 0.8 --class-recolour-max-blend 1 --class-recolour-shade-offset 0.1 --class-recolour-fill-px 4 --class-recolour-fill-missing-depth}
case "$V2_WORLD" in
    v2) v2_prefix=synth2_s ;;
    v2_independent) v2_prefix=synth2i_s ;;
    *) echo "issue24_round: V2_WORLD must be v2 or v2_independent, got $V2_WORLD" >&2; exit 2 ;;
esac
stamp() { echo "$ROUND $1 $(date -u +%H:%M:%S)"; }
v3_roots=() v2_roots=()
for s in $V3_SEEDS; do v3_roots+=("data/synth3_s$s"); done
for s in $V2_SEEDS; do v2_roots+=("data/$v2_prefix$s"); done
[ "${#v3_roots[@]}" -ge 2 ] || { echo "issue24_round: V3_SEEDS needs at least two seeds" >&2; exit 2; }

stamp rooms
gen() {  # root world seed
    [ -f "$1/synthetic_config.json" ] || "$PY" -m tgsformer_core.data.synthetic --out "$1" --world "$2" --seed "$3" --train "$N_ROOMS" --val 0 --workers 2 --no-progress
}
for s in $V3_SEEDS; do gen "data/synth3_s$s" v3 "$s"; done
for s in $V2_SEEDS; do gen "data/$v2_prefix$s" "$V2_WORLD" "$s"; done

stamp stage1
RUN=runs/${ROUND}_s1 DATA=${v3_roots[0]} ALSO="${v3_roots[*]:1} ${v2_roots[*]}" INIT=$START LR=2e-4 STEPS=${S1_STEPS:-3000} THREADS=2 N_TRAIN=$N_ROOMS \
    FLAGS="$S1_FLAGS" benchmarks/train_v3_stage1.sh

stamp stage2
also=()
for root in "${v3_roots[1]}" "${v2_roots[@]}"; do also+=(--also-data "$root"); done
"$PY" -m tgsformer_core.training.train --data "${v3_roots[0]}" "${also[@]}" --out "runs/${ROUND}_s2" --stage 2 \
    --init "runs/${ROUND}_s1/checkpoint" --epochs 1 --stage2-lr-mult 0.3 --warmup 50 --class-weights inverse_log \
    --checkpoint-every 200 --threads 2 --no-progress

stamp interpolate
for a in 0.25 0.5 0.75; do
    [ -f "runs/${ROUND}_a$a/model.safetensors" ] || "$PY" -m tgsformer_core.training.interpolate "$START" "runs/${ROUND}_s2/checkpoint" --alpha "$a" --out "runs/${ROUND}_a$a"
done

[ "${EVALUATE:-1}" = 1 ] || { stamp "done (EVALUATE=0)"; exit 0; }
stamp evaluate
E=benchmarks/eval_generalisation.sh
SETS_ONLY=1 "$E"  # the five sets first, so that two evaluations never build one together
pairs=("$START:start runs/${ROUND}_s1/checkpoint:s1" "runs/${ROUND}_s2/checkpoint:s2 runs/${ROUND}_a0.25:a0.25" "runs/${ROUND}_a0.5:a0.5 runs/${ROUND}_a0.75:a0.75")
for pair in "${pairs[@]}"; do
    for item in $pair; do
        "$E" "${item%%:*}" "runs/gen_eval_${ROUND}_${item#*:}" > "runs/gen_eval_${ROUND}_${item#*:}.log" 2>&1 &
    done
    wait
done

stamp table
args=()
for a in 0.25 0.5 0.75; do args+=("a$a=runs/gen_eval_${ROUND}_a$a@$a"); done
"$PY" -m tgsformer_core.evaluation.generalisation table --start "start=runs/gen_eval_${ROUND}_start@0" "${args[@]}" \
    "s2=runs/gen_eval_${ROUND}_s2@1" ${RULE:+--rule "$RULE"} | tee "runs/${ROUND}_table.md"
echo "stage-1 diagnosis (chooses nothing):"
"$PY" -m tgsformer_core.evaluation.generalisation table "s1=runs/gen_eval_${ROUND}_s1@1"
stamp done
