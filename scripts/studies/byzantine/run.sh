#!/usr/bin/env bash
# Byzantine study on avoid_v0 (4 obstacles), the UAVs federated in debug:
# each its own D3QN learner and replay, FedAvg every 5 ticks, one gradient step per tick.
#   bash scripts/studies/byzantine/run.sh SETTING SEED [EPISODES]
#   SETTING  1of3: 3 UAVs, uav_2 attacking;  2of8: 8 UAVs, uav_6 and uav_7 attacking
#   CELLS="honest scale_fedavg ..." (optional, in the environment) runs only the cells named
# Cells: honest; and each attack (scale x100, sign_flip, random) under FedAvg without a screen,
# FedAvg with the median-step screen (an update beyond 3x the round's median step clipped onto
# it, or rejected; "directed": rejected, and also any update whose step points against the
# round's median step, fed.min_step_cosine = 0), the coordinate-wise median and, at 8 members, the trimmed mean (2 trimmed at
# each end; at 3 members a trimmed mean that trims one at each end is the median, bit for bit:
# seed 0's scale cells of both are identical, so 1of3 runs only the median).
# Each cell is evaluated with the group's last global model for every UAV (--policy global),
# 200 episodes on the test seed 1000. Results: python scripts/studies/byzantine/table.py
#
# Budget (chosen for 2 cores, the same in every cell): 1,000 episodes at one gradient step per
# tick. The honest 3-UAV federation flies 92-98 % of its training episodes home between episodes
# 400 and 1,000 at seed 0 (runs/byzcal), so an attack has a learning policy to spoil.
set -euo pipefail
setting=$1; seed=$2; episodes=${3:-1000}; out=runs/byzantine
# 2of8 adds a learning rate falling linearly from 1e-3 to 1e-4 over the budget
# (learner.lr_decay_episodes): at the constant rate the honest 8-UAV run peaked at 57 % of its
# training episodes around episode 650 and collapsed to 0 % on test (the UAVs hover till the
# time limit); with the decay it ends at 81 % (training, last 100) and 79 % on test (the honest
# cell at seed 0), as the decay kept the last avoid network the best in the avoid ablations (docs/notebook/avoid.md).
case $setting in
  1of3) n=3; byz='["uav_2"]'; trim=0.34; recipe=() ;;
  2of8) n=8; byz='["uav_6", "uav_7"]'; trim=0.25; recipe=(--set learner.lr_decay_episodes="$episodes") ;;
  *) echo "SETTING must be 1of3 or 2of8, got $setting" >&2; exit 2 ;;
esac
mkdir -p "$out"
base=(--set scenario.n_uavs=$n --set learner.shared=false --set learner.gradient_steps=1
      --set run.episodes="$episodes" --set run.snapshot_every=0 --set run.seed="$seed" "${recipe[@]}")
cell() {  # name, sets...
  local name=$1; shift
  if [ -n "${CELLS:-}" ] && [[ " $CELLS " != *" $name "* ]]; then return; fi
  local run=$out/${setting}_${name}_s$seed
  if [ -d "$run" ] && ! grep -q '"status": "completed"' "$run/summary.json" 2>/dev/null; then
    rm -rf "$run"  # stopped or killed part-way: a cell is short, train it again from the start
  fi
  [ -f "$run/summary.json" ] || fedmarl debug avoid_mad3qn_n3 "${base[@]}" "$@" --out "$run" > "$run.log" 2>&1
  [ -f "$run/eval_test/eval.json" ] || fedmarl eval "$run" --policy global --episodes 200 --seed 1000 \
      --out "$run/eval_test" > /dev/null
  echo "$setting $name seed $seed done"
}
cell honest --set fed.max_update_norm=0
# The robust aggregators with nobody attacking: what each costs by itself (2of8 only).
[ "$setting" = 1of3 ] || cell honest_median --set fed.strategy=median --set fed.max_update_norm=0
[ "$setting" = 1of3 ] || cell honest_trimmed --set fed.strategy=trimmed_mean --set fed.trim_ratio=$trim \
    --set fed.max_update_norm=0
for attack in scale sign_flip random; do
  att=(--set "fed.byzantine=$byz" --set fed.byzantine_attack=$attack)
  cell ${attack}_fedavg "${att[@]}" --set fed.max_update_norm=0
  cell ${attack}_screened "${att[@]}" --set fed.update_norm=median_step
  cell ${attack}_rejected "${att[@]}" --set fed.update_norm=median_step --set fed.norm_action=reject
  cell ${attack}_directed "${att[@]}" --set fed.update_norm=median_step --set fed.norm_action=reject \
      --set fed.min_step_cosine=0
  cell ${attack}_median "${att[@]}" --set fed.strategy=median --set fed.max_update_norm=0
  [ "$setting" = 1of3 ] || cell ${attack}_trimmed "${att[@]}" --set fed.strategy=trimmed_mean \
      --set fed.trim_ratio=$trim --set fed.max_update_norm=0
done
