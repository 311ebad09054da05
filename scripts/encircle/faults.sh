#!/usr/bin/env bash
# A trained encircle policy under degraded team links (docs/experiments.md §3),
# the five fault families of §3 made by `fedmarl sweep --eval` (3 evaluation seeds: the run's
# seed + 1000, 1001, 1002).
#   bash scripts/encircle/faults.sh SRC OUT [EPISODES] [POLICY]
#   e.g. bash scripts/encircle/faults.sh runs/table5/encircle_maddpg_3v1_s0 runs/study/t5_maddpg_3v1 100
# POLICY: uav (each defender its own last actor, the default) or global (the federation's last
# global model on every defender, the figure held to the bar): fedmarl sweep --policy, which
# refuses anything else.
# Each family lands in OUT/<family> (results.csv, cells.csv, plots); a rerun skips finished cells.
set -euo pipefail
src=$1; out=$2; episodes=${3:-100}; policy=${4:-uav}
F=(fedmarl sweep --eval "$src" --policy "$policy" --episodes "$episodes" --jobs 1)
"${F[@]}" --out "$out/latency" --grid faults.team.latency_ms=0,100,200,500,1000
"${F[@]}" --out "$out/loss" --grid faults.team.loss_p=0,0.3,0.6,0.9
"${F[@]}" --out "$out/bursts" --set faults.team.loss=gilbert_elliott --set faults.team.ge_r=0.2 \
  --set faults.team.ge_k=1.0 --set faults.team.ge_h=0.0 --grid faults.team.ge_p=0,0.05,0.1,0.25
"${F[@]}" --out "$out/blackout" --set faults.team.blackout_duration_s=5.0 --grid faults.team.blackout_every_s=0,30,15,7.5
"${F[@]}" --out "$out/sense_latency" --grid faults.sense.latency_ms=0,100,200,500
