#!/usr/bin/env bash
# Byzantine study (issue 15, item 4) on avoid_v0, 3 UAVs federated in debug (each its own
# learner and replay, FedAvg every 5 ticks), 1 of 3 members (uav_2) attacking:
#   bash docs/results/byzantine/run.sh SEED [EPISODES]
# Cells: honest; and each attack (scale x100, sign_flip, random) under FedAvg without a screen,
# FedAvg with the median-step screen (3x the median step, clip), and the coordinate-wise median.
# Each cell is evaluated with the group's last global model for every UAV (--policy global),
# 200 episodes on the test seed 1000. Results: python docs/results/byzantine/table.py
set -euo pipefail
seed=$1; episodes=${2:-2000}; out=runs/byzantine
mkdir -p "$out"
base=(--set learner.shared=false --set run.episodes="$episodes" --set run.snapshot_every=0 --set run.seed="$seed")
cell() {  # name, sets...
  local name=$1; shift
  local run=$out/${name}_s$seed
  [ -f "$run/summary.json" ] || fedmarl debug avoid_mad3qn_n3 "${base[@]}" "$@" --out "$run" > "$run.log" 2>&1
  [ -f "$run/eval_test/eval.json" ] || fedmarl eval "$run" --policy global --episodes 200 --seed 1000 \
      --out "$run/eval_test" > /dev/null
  echo "$name seed $seed done"
}
cell honest --set fed.max_update_norm=0
for attack in scale sign_flip random; do
  byz=(--set 'fed.byzantine=["uav_2"]' --set fed.byzantine_attack=$attack)
  cell ${attack}_fedavg "${byz[@]}" --set fed.max_update_norm=0
  cell ${attack}_screened "${byz[@]}" --set fed.update_norm=median_step
  cell ${attack}_median "${byz[@]}" --set fed.strategy=median --set fed.max_update_norm=0
done
