#!/usr/bin/env bash
# One run of Table 5: CONFIG at SEED for the paper's 25,000 episodes in debug,
# resumable across sessions, then 200 greedy test episodes (seed 1000): of the last learners
# (each defender its own, eval_test/) and of the federation's last global model (eval_global/).
#   bash scripts/encircle/table5.sh CONFIG SEED [KEY=VALUE ...]
#   e.g. bash scripts/encircle/table5.sh encircle_matd3_3v1 0
# The run lives in runs/table5/CONFIG_sSEED with run.save_buffers=always, so a stop with Ctrl-C
# (SIGINT: `pkill -INT -f "fedmarl debug.*encircle"` before a session ends, which matches a
# resumed run too) keeps every replay buffer, and the next call of this script resumes it where
# it was (`fedmarl debug --resume`).
# A run directory without a summary (the process was killed) resumes from its last round's
# checkpoint, without its replay. KEY=VALUE sets apply to a fresh start only.
set -euo pipefail
cfg=$1; seed=$2; shift 2
sets=(); for s in "$@"; do sets+=(--set "$s"); done
out=runs/table5; run=$out/${cfg}_s$seed
mkdir -p "$out"
status() { python -c "import json,sys; print(json.load(open(sys.argv[1])).get('status', ''))" "$run/summary.json" 2>/dev/null || true; }
if [ ! -d "$run" ]; then
  fedmarl debug "$cfg" --set run.seed="$seed" --set run.name="${cfg}_s$seed" --set run.save_buffers=always \
      "${sets[@]}" --out "$run" >> "$run.log" 2>&1 || true
elif [ "$(status)" != completed ]; then
  fedmarl debug --resume "$run" >> "$run.log" 2>&1 || true
fi
if [ "$(status)" = completed ]; then
  [ -f "$run/eval_test/eval.json" ] || fedmarl eval "$run" --episodes 200 --seed 1000 --out "$run/eval_test" > /dev/null
  [ -f "$run/eval_global/eval.json" ] || fedmarl eval "$run" --policy global --episodes 200 --seed 1000 \
      --out "$run/eval_global" > /dev/null
  echo "$cfg seed $seed done"
else
  echo "$cfg seed $seed stopped at status '$(status)' (run this again to resume)"
fi
