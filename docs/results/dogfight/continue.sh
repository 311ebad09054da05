#!/usr/bin/env bash
# A continuation ablation (issue 13): one seed's 2.4 M-world-step policy (docs/results/dogfight/
# long/long_w32_sSEED, actor only) trained on for 15,000 ticks at 32 worlds (480,032 world-steps)
# with the given changes, then evaluated against random and medium, greedy and sampled.
#   bash docs/results/dogfight/continue.sh NAME SEED [KEY=VALUE ...]
#   e.g. bash docs/results/dogfight/continue.sh cont_mix_s1 1 scenario.red_policy=random+medium
#        bash docs/results/dogfight/continue.sh cont_s1 1          # the control: nothing changed
# train.sh does the work (a stopped run resumes on the next call). Then
# `python docs/results/dogfight/ablation.py collect runs/dogfight/NAME` and
# `python docs/results/dogfight/ablation.py` (ablations/table.md, beside long_w32_sSEED).
set -euo pipefail
name=$1; seed=$2; shift 2
RUN=runs/dogfight/$name CELLS=vs_random,vs_medium exec bash docs/results/dogfight/train.sh "$seed" 0 \
    run.max_ticks=15000 scenario.worlds=32 run.init_from="docs/results/dogfight/long/long_w32_s$seed" \
    run.name="$name" "$@"
