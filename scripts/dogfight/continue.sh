#!/usr/bin/env bash
# A continuation: a policy (by default seed SEED's 2.4 M-world-step one, runs/dogfight/long_w32_sSEED
# from long.sh; `run.init_from=DIR` among the sets names another) trained on for 15,000 ticks at
# 32 worlds (480,032 world-steps) with the given changes, then evaluated against random and
# medium, greedy and sampled.
#   bash scripts/dogfight/continue.sh NAME SEED [KEY=VALUE ...]       runs/dogfight/NAME
#   e.g. bash scripts/dogfight/continue.sh cont_mix_s1 1 scenario.red_policy=random+medium
# train.sh does the work (a stopped run resumes on the next call).
set -euo pipefail
name=$1; seed=$2; shift 2
RUN=runs/dogfight/$name CELLS=vs_random,vs_medium exec bash scripts/dogfight/train.sh "$seed" 0 \
    run.max_ticks=15000 scenario.worlds=32 run.init_from="runs/dogfight/long_w32_s$seed" \
    run.name="$name" "$@"
