#!/usr/bin/env bash
# The recipe trained on: seed SEED's first policy (runs/dogfight/ppo_sSEED from train.sh, 480,008
# world-steps at 8 worlds) continued for 60,000 ticks at 32 worlds (1.92 M world-steps more,
# 2.40 M in all), then every evaluation cell of tables.py, greedy and sampled.
#   bash scripts/dogfight/long.sh SEED            # SEED 0, 1, 2; runs/dogfight/long_w32_sSEED
# `run.init_from` takes the actor of ppo_sSEED; the critic, the optimizer, the curiosity module
# and the rollout start fresh, and the learning rate's linear decay starts again from 2.5e-4.
# train.sh does the work: a run stopped with Ctrl-C resumes where it was on the next call.
set -euo pipefail
seed=$1
RUN=runs/dogfight/long_w32_s$seed exec bash scripts/dogfight/train.sh "$seed" 0 run.max_ticks=60000 \
    scenario.worlds=32 run.init_from="runs/dogfight/ppo_s$seed" run.name="long_w32_s$seed"
