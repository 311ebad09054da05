#!/usr/bin/env bash
# One cell of the encircle ablations (issue 14): train CONFIG in debug with SEED and the given
# `--set`s for EPISODES, then evaluate its last learners and its last global model on 200 test
# episodes (seed 1000, greedy).
#   bash docs/results/encircle/ablation.sh NAME CONFIG SEED EPISODES [KEY=VALUE ...]
#   e.g. bash docs/results/encircle/ablation.sh k1_sig05 encircle_matd3_2v1 0 3000 learner.decision_interval=1
# The configs carry the recipe (k = 4, γ 0.9 per second, OU σ 0.5) since 2026-12-22; a cell
# committed here keeps the config.toml it ran with, so a cell from before says what it was.
# Cells land in runs/encircle_abl/NAME_sSEED; `python docs/results/encircle/table.py collect RUN`
# copies the small artifacts here, `python docs/results/encircle/table.py` makes table.md.
set -euo pipefail
name=$1; cfg=$2; seed=$3; episodes=$4; shift 4
sets=(); for s in "$@"; do sets+=(--set "$s"); done
out=runs/encircle_abl; run=$out/${name}_s$seed
mkdir -p "$out"
[ -f "$run/summary.json" ] || fedmarl debug "$cfg" --set run.seed="$seed" --set run.episodes="$episodes" \
    --set run.name="${name}_s$seed" "${sets[@]}" --out "$run" > "$run.log" 2>&1
[ -f "$run/eval_test/eval.json" ] || fedmarl eval "$run" --episodes 200 --seed 1000 --out "$run/eval_test" > /dev/null
# the federation's last global model too (every defender the same averaged actor)
[ -f "$run/eval_global/eval.json" ] || fedmarl eval "$run" --policy global --episodes 200 --seed 1000 \
    --out "$run/eval_global" > /dev/null
echo "$name seed $seed done"
