#!/usr/bin/env bash
# The federation modes under fed-link faults, on avoid_v0 with 3 UAVs, each its
# own D3QN learner and replay, federated every 5 ticks (the Byzantine study's honest cell,
# docs/experiments.md section 5), trained in debug (run writes the same rows).
#   bash scripts/studies/fedmodes/run.sh [EPISODES]      (then: python scripts/studies/fedmodes/table.py)
#   VARIANTS="async buffered" bash ...                 (a subset; two shells may split the variants)
# Four variants: sync (quorum 1.0), sync with fed.partial, async (FedAsync, polynomial staleness,
# alpha 0.6), buffered (FedBuff, K = 2); each against fed-link loss {0, 0.3, 0.6} (no latency)
# and latency {200, 1000} ms (no loss). Every cell: fed.deadline_ms = 500 (a 1,000 ms link
# misses every sync deadline; dt is 1 s here), no update screen (fed.max_update_norm = 0), the
# last 20 % of the episodes for the metrics. Budget, for 2 cores: 600 episodes of at most 200
# steps (the papers' 500 make the exploring start 2.5x longer; a flight home takes ~40), epsilon
# 1 -> 0.05 over the first 300. Seeds run in the outer loop, so an interrupted
# study has whole seeds; rerunning continues where it stopped (a sweep skips finished cells).
# Global models are kept at the end only (run.checkpoint_every = 0): 127 kB a round adds up.
set -euo pipefail
episodes=${1:-600}; out=${OUT:-runs/fedmodes}; jobs=${JOBS:-2}
base=(--mode debug --jobs "$jobs" --last 0.2
      --set scenario.n_uavs=3 --set learner.shared=false --set learner.gradient_steps=1
      --set run.episodes="$episodes" --set run.snapshot_every=0 --set fed.deadline_ms=500
      --set scenario.max_steps=200 --set learner.eps_decay_episodes=300
      --set fed.max_update_norm=0 --set run.checkpoint_every=0)
for seeds in 0 0,1 0,1,2; do
  for variant in ${VARIANTS:-sync partial async buffered}; do
    case $variant in
      sync) m=(--set fed.mode=sync) ;;
      partial) m=(--set fed.mode=sync --set fed.partial=true) ;;
      async) m=(--set fed.mode=async) ;;
      buffered) m=(--set fed.mode=buffered) ;;
    esac
    fedmarl sweep avoid_mad3qn_n3 "${base[@]}" "${m[@]}" --seeds "$seeds" \
      --grid faults.fed.loss_p=0,0.3,0.6 --out "$out/$variant-loss"
    fedmarl sweep avoid_mad3qn_n3 "${base[@]}" "${m[@]}" --seeds "$seeds" \
      --grid faults.fed.latency_ms=200,1000 --out "$out/$variant-latency"
  done
done
