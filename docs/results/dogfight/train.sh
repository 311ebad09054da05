#!/usr/bin/env bash
# One training seed of the dogfight tables (issue 13): the dogfight_5v5 recipe (one PPO policy
# for blue, Table 1's values, curiosity on) in debug against scripted medium red, then every
# evaluation cell of docs/results/dogfight/tables.py.
#   bash docs/results/dogfight/train.sh SEED [EPISODES] [SETS...]     e.g. train.sh 0 2000
# EPISODES 0 = no episode limit (then give run.max_ticks=N). RUN=dir names another run directory
# (an ablation: RUN=runs/dogfight/nocuriosity_s0 train.sh 0 0 learner.curiosity_strength=0 ...).
set -euo pipefail
seed=$1; episodes=${2:-2000}; shift 2 || shift $#
sets=(); for s in "$@"; do sets+=(--set "$s"); done
run=${RUN:-runs/dogfight/ppo_s$seed}
mkdir -p runs/dogfight
[ -f "$run/summary.json" ] || fedmarl debug dogfight_5v5 --set run.seed="$seed" --set run.episodes="$episodes" \
    "${sets[@]}" --out "$run" > "$run.log" 2>&1
python docs/results/dogfight/tables.py eval "$run"
echo "$run done"
