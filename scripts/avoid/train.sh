#!/usr/bin/env bash
# One cell of the avoid tables: train CONFIG with SEED in debug, pick the best snapshot on
# validation episodes (seed + 2000), then evaluate the best and the last learners on the test
# episodes (200, seed 1000, as the papers' 200 Monte Carlo runs).
#   bash scripts/avoid/train.sh CONFIG SEED [OUT]        e.g. avoid_mad3qn_n4 1
# Every table row: `xargs -P 2 -L 1 bash scripts/avoid/train.sh < scripts/avoid/jobs.txt`
set -euo pipefail
cfg=$1; seed=$2; out=${3:-runs/avoid}
name=${cfg#avoid_}_s${seed}
run=$out/$name
if [ ! -f "$run/summary.json" ]; then
  fedmarl debug "$cfg" --set run.seed="$seed" --set run.name="$name" --out "$run" > "$out/$name.log" 2>&1
fi
if grep -q '"algo": "random"' "$run/summary.json" 2>/dev/null || grep -q 'algo = "random"' "$run/config.toml"; then
  [ -f "$run/eval_test_final/eval.json" ] || fedmarl eval "$run" --episodes 200 --out "$run/eval_test_final" > /dev/null
else
  [ -f "$run/select/selection.json" ] || fedmarl select "$run" --episodes 100 >> "$out/$name.log" 2>&1
  [ -f "$run/eval_test_best/eval.json" ] || \
    fedmarl eval "$run/checkpoints/best" --episodes 200 --seed 1000 --out "$run/eval_test_best" > /dev/null
  [ -f "$run/eval_test_final/eval.json" ] || \
    fedmarl eval "$run/checkpoints/agents" --episodes 200 --seed 1000 --out "$run/eval_test_final" > /dev/null
fi
echo "$name done"
