#!/usr/bin/env bash
# The avoid_v0 fault study on the selected 6-UAV MAD3QN policy (docs/experiments.md, section 4):
#   bash scripts/studies/avoid_faults/run.sh [RUNS]       (default RUNS=runs/faults_best)
#   FIRST=DIR bash ...   also sweeps an earlier policy DIR with the team link nearly cut (blind_first)
# Sweeps the team link of the selected policy (checkpoints/best of docs/results/avoid/avoid_mad3qn_n6_s0:
# pointing `--eval` at the run directory would fly its *last* network, checkpoints/agents), trains one
# cell under faults.team=degraded with the shipped recipe, selects its snapshot as train.sh does, flies
# both policies on perfect and degraded links, and copies the small artifacts (no weights) to
# docs/results/avoid_faults/best_mad3qn_n6_s0; then
#   python scripts/studies/avoid_faults/table.py
set -euo pipefail
O=${1:-runs/faults_best}
HERE=docs/results/avoid_faults/best_mad3qn_n6_s0
B=docs/results/avoid/avoid_mad3qn_n6_s0/checkpoints/best
F="fedmarl sweep --episodes 100 --set scenario.worlds=25 --jobs 1"   # seeds: the run's seed + 1000..1002
$F --eval $B --out $O/latency  --grid faults.team.latency_ms=0,100,250,500,1000,2000,3000,5000
$F --eval $B --out $O/loss     --grid faults.team.loss_p=0,0.1,0.3,0.5
$F --eval $B --out $O/ge       --grid faults.team.ge_p=0.02,0.1,0.3 --set faults.team.loss=gilbert_elliott \
                               --set faults.team.ge_r=0.3 --set faults.team.ge_h=0       # bursts of ~3 messages
$F --eval $B --out $O/blackout --grid faults.team.blackout_duration_s=0,5,10 --set faults.team.blackout_every_s=30
# the diagnostic: a team that hears (almost) nothing of itself
$F --eval $B --out $O/blind       --grid faults.team.loss_p=0.9,0.99,1.0
[ -z "${FIRST:-}" ] || $F --eval "$FIRST" --out $O/blind_first --grid faults.team.loss_p=0.9,0.99,1.0
# one training cell under degraded team links (the shipped recipe, 5,000 episodes), selected as train.sh does
R=runs/avoid/mad3qn_n6_degraded_s0
mkdir -p runs/avoid
[ -f $R/summary.json ] || fedmarl debug avoid_mad3qn_n6 --set faults.team=degraded --set run.seed=0 \
    --set run.name=mad3qn_n6_degraded_s0 --out $R > $R.log 2>&1
[ -f $R/select/selection.json ] || fedmarl select $R --episodes 100 >> $R.log 2>&1
[ -f $R/eval_test_best/eval.json ] || fedmarl eval $R/checkpoints/best --episodes 200 --seed 1000 --out $R/eval_test_best > /dev/null
[ -f $R/eval_test_final/eval.json ] || fedmarl eval $R/checkpoints/agents --episodes 200 --seed 1000 --out $R/eval_test_final > /dev/null
$F --eval $B                 --out $O/trained_perfect  --grid faults.team=perfect,degraded
$F --eval $R/checkpoints/best --out $O/trained_degraded --grid faults.team=perfect,degraded
# the small artifacts: per sweep its results, per-seed cells and three plots; the run directory without replay
copy() {  # copy SWEEP DEST
  mkdir -p $2/plots
  cp $O/$1/results.csv $O/$1/results.md $O/$1/cells.csv $2/
  for m in success_rate collisions_uav collisions_obstacle; do cp $O/$1/plots/${m}*_vs_*.png $2/plots/ 2>/dev/null || true; done
}
for s in latency loss ge blackout blind trained_perfect trained_degraded; do copy $s $HERE/$s; done
[ -z "${FIRST:-}" ] || copy blind_first docs/results/avoid_faults/blind      # beside that policy's own sweeps
D=docs/results/avoid_faults/best_mad3qn_n6_degraded_s0     # the degraded run's small artifacts, no weights
mkdir -p $D/select $D/eval_test_best $D/eval_test_final
cp $R/config.toml $R/summary.json $D/
cp $R/select/selection.{csv,json,png} $D/select/
for e in eval_test_best eval_test_final; do cp $R/$e/eval.{json,md} $D/$e/; done
