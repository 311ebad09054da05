#!/usr/bin/env bash
# One ablation cell of the avoid tables: train CONFIG at SEED with the given sets, select, evaluate.
#   bash scripts/avoid/ablation.sh NAME CONFIG SEED [KEY=VALUE ...]
# then `python scripts/avoid/table.py collect runs/avoid_abl/NAME ablations/` and `table.py ablations`.
set -eu
name=$1; cfg=$2; seed=$3; shift 3
sets=(); for s in "$@"; do sets+=(--set "$s"); done
run=runs/avoid_abl/$name
mkdir -p runs/avoid_abl
[ -f $run/summary.json ] || fedmarl debug $cfg --set run.seed=$seed --set run.name=$name "${sets[@]}" --out $run > runs/avoid_abl/$name.log 2>&1
fedmarl select $run --episodes 100 >> runs/avoid_abl/$name.log 2>&1
fedmarl eval $run/checkpoints/best --episodes 200 --seed 1000 --out $run/eval_test_best > /dev/null
fedmarl eval $run/checkpoints/agents --episodes 200 --seed 1000 --out $run/eval_test_final > /dev/null
echo "$name done"
