#!/usr/bin/env bash
# One training seed of the dogfight tables: the dogfight_5v5 recipe (one PPO policy for blue,
# Table 1's values, curiosity on) in debug against scripted medium red, resumable, then every
# evaluation cell of scripts/dogfight/tables.py, greedy and sampled.
#   bash scripts/dogfight/train.sh SEED [EPISODES] [SETS...]     e.g. train.sh 0 2000
# EPISODES 0 = no episode limit (then give run.max_ticks=N). RUN=dir names another run directory
# (an ablation: RUN=runs/dogfight/nocuriosity_s0 train.sh 0 0 learner.curiosity_strength=0 ...).
# CELLS=vs_random,vs_medium evaluates only those cells (tables.py eval --cells).
set -euo pipefail
seed=$1; episodes=${2:-2000}; shift 2 || shift $#
sets=(); for s in "$@"; do sets+=(--set "$s"); done
run=${RUN:-runs/dogfight/ppo_s$seed}
mkdir -p runs/dogfight
status() { python -c "import json,sys; print(json.load(open(sys.argv[1])).get('status', ''))" "$run/summary.json" 2>/dev/null || true; }
if [ ! -d "$run" ]; then
  fedmarl debug dogfight_5v5 --set run.seed="$seed" --set run.episodes="$episodes" \
      "${sets[@]}" --out "$run" >> "$run.log" 2>&1 || true
elif [ "$(status)" != completed ]; then
  # a run stopped with Ctrl-C (SIGINT to its `fedmarl debug` process) goes on where it was;
  # SETS apply to a fresh start only
  fedmarl debug --resume "$run" >> "$run.log" 2>&1 || true
fi
if [ "$(status)" = completed ]; then
  cells=(); [ -n "${CELLS:-}" ] && cells=(--cells "$CELLS")
  python scripts/dogfight/tables.py eval "${cells[@]}" "$run"
  python scripts/dogfight/tables.py eval --sample "${cells[@]}" "$run"
  echo "$run done"
else
  echo "$run stopped at status '$(status)' (run this again to resume)"
fi
