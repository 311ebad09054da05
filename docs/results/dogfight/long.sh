#!/usr/bin/env bash
# The recipe trained on (issue 13, item 4): the tables' seed SEED (docs/results/dogfight/ppo_sSEED,
# 480,008 world-steps at 8 worlds) continued for 60,000 ticks at 32 worlds (1.92 M world-steps
# more, 2.40 M in all: 12 M fighter decisions, the paper's 1e7 and a fifth), then every evaluation
# cell of tables.py, greedy and sampled.
#   bash docs/results/dogfight/long.sh SEED            # SEED 0, 1, 2
# `run.init_from` takes the actor of ppo_sSEED; the critic, the optimizer, the curiosity module
# and the rollout start fresh, and the learning rate's linear decay starts again from 2.5e-4.
# train.sh does the work: a run stopped with Ctrl-C resumes where it was on the next call.
# Then, as for the tables' seeds but in long/:
#   bash docs/results/dogfight/links.sh runs/dogfight/long_w32_sSEED '' --sample
#   python docs/results/dogfight/tables.py --dir long collect runs/dogfight/long_w32_s{0,1,2}
#   python docs/results/dogfight/tables.py --dir long              # long/tables.md, long/results.csv
#   python docs/results/dogfight/links.py --dir long --sample collect runs/dogfight/long_w32_s{0,1,2}
set -euo pipefail
seed=$1
RUN=runs/dogfight/long_w32_s$seed exec bash docs/results/dogfight/train.sh "$seed" 0 run.max_ticks=60000 \
    scenario.worlds=32 run.init_from="docs/results/dogfight/ppo_s$seed" run.name="long_w32_s$seed"
