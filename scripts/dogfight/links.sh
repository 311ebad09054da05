#!/usr/bin/env bash
# Team-link faults on a trained dogfight policy: `fedmarl sweep --eval`, 100
# episodes per cell on the test seed 1000, red medium (named, for policies trained against a mix). Each grid varies one
# property of the blue team's data link (what the fighters hear of each other: the teammate block
# of the observation), from perfect:
#   latency  0, 100, 300, 1000 ms (1, 3, 10 ticks late)
#   loss     independent loss of 0, 30, 60, 90 % of the teammates' state messages
#   blackout 2 s without any team link every 20, 10, 5 s (0 = never)
#   bash scripts/dogfight/links.sh RUN [OUT] [--sample]     e.g. links.sh runs/dogfight/ppo_s0
# --sample draws the actions from the policy (fedmarl eval --sample) instead of flying its mode;
# OUT then defaults to RUN/links_sampled.
# Results: OUT/<grid>/results.csv and summary.md (fedmarl sweep's own).
set -euo pipefail
run=${1:?usage: links.sh RUN [OUT] [--sample]}; out=${2:-$run/links}; sample=()
if [ "${3:-}" = --sample ]; then sample=(--sample); out=${2:-$run/links_sampled}
elif [ -n "${3:-}" ]; then echo "links.sh: third argument must be --sample, not ${3}" >&2; exit 2; fi
sweep=(fedmarl sweep --eval "$run" "${sample[@]}" --episodes 100 --seeds 1000 --set scenario.red_policy=medium)
"${sweep[@]}" --out "$out/latency" --grid faults.team.latency_ms=0,100,300,1000
"${sweep[@]}" --out "$out/loss" --grid faults.team.loss_p=0,0.3,0.6,0.9
"${sweep[@]}" --out "$out/blackout" --set faults.team.blackout_duration_s=2.0 --grid faults.team.blackout_every_s=0,20,10,5
