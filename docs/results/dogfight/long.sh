#!/usr/bin/env bash
# The recipe trained on (issue 13, item 4): the tables' seed SEED (docs/results/dogfight/ppo_sSEED,
# 480,008 world-steps at 8 worlds) continued for 60,000 ticks at 32 worlds (1.92 M world-steps
# more, 2.40 M in all: 12 M fighter decisions, the paper's 1e7 and a fifth), then every evaluation
# cell of tables.py, greedy and sampled.
#   bash docs/results/dogfight/long.sh SEED            # SEED 0, 1, 2
# `run.init_from` takes the actor of ppo_sSEED; the critic, the optimizer, the curiosity module
# and the rollout start fresh, and the learning rate's linear decay starts again from 2.5e-4.
# A run stopped with Ctrl-C (SIGINT: `pkill -INT -f "fedmarl debug.*dogfight"`, which matches a
# resumed run too) resumes where it was on the next call (`fedmarl debug --resume`). Then, as for the tables' seeds but in long/:
#   bash docs/results/dogfight/links.sh runs/dogfight/long_w32_sSEED '' --sample
#   python docs/results/dogfight/tables.py --dir long collect runs/dogfight/long_w32_s{0,1,2}
#   python docs/results/dogfight/tables.py --dir long              # long/tables.md, long/results.csv
#   python docs/results/dogfight/links.py --dir long --sample collect runs/dogfight/long_w32_s{0,1,2}
set -euo pipefail
seed=$1
run=runs/dogfight/long_w32_s$seed
mkdir -p runs/dogfight
status() { python -c "import json,sys; print(json.load(open(sys.argv[1])).get('status', ''))" "$run/summary.json" 2>/dev/null || true; }
if [ ! -d "$run" ]; then
  fedmarl debug dogfight_5v5 --set run.seed="$seed" --set run.episodes=0 --set run.max_ticks=60000 \
      --set scenario.worlds=32 --set run.init_from="docs/results/dogfight/ppo_s$seed" \
      --set run.name="long_w32_s$seed" --out "$run" >> "$run.log" 2>&1 || true
elif [ "$(status)" != completed ]; then
  fedmarl debug --resume "$run" >> "$run.log" 2>&1 || true
fi
if [ "$(status)" = completed ]; then
  python docs/results/dogfight/tables.py eval "$run"
  python docs/results/dogfight/tables.py eval --sample "$run"
  echo "$run done"
else
  echo "$run stopped at status '$(status)' (run this again to resume)"
fi
