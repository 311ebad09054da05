#!/usr/bin/env bash
# The README's GIFs (docs/img/<scenario>.gif): one evaluation episode of each scenario's published
# policy beside the same episode flown by an untrained one, the team links drawn by state.
#
#   scripts/make_gifs.sh [encircle|avoid|dogfight ...]     (default: all three; PY=python to pick one)
#
# "Untrained" is the same config's learners as built, before any update: a debug run of the
# trained run's config.toml stopped after a few ticks (no learning starts that soon), evaluated
# like the trained one, on the same evaluation episode (seed and world), under the same links.
# Each video is `fedmarl eval SOURCE --episodes 1 --video X.gif`; `python -m fedmarl.sim.video
# stack` puts the two side by side.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python}
OUT=${OUT:-docs/img}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$OUT"

# gif NAME TRAINED_SOURCE RUN_DIR SECONDS [eval flags...]   (SECONDS: the GIF's length; "" = the longer episode)
gif() {
    local name=$1 src=$2 run=$3 seconds=$4
    shift 4
    "$PY" -m fedmarl debug "$run/config.toml" --set run.max_ticks=8 --set run.episodes=0 \
        --set scenario.worlds=1 --set run.init_from= --set run.threads=1 --quiet --out "$TMP/$name-untrained"
    "$PY" -m fedmarl eval "$src" --episodes 1 --quiet "$@" --out "$TMP/$name-eval-trained" --video "$TMP/$name-trained.gif"
    "$PY" -m fedmarl eval "$TMP/$name-untrained" --episodes 1 --quiet "$@" --out "$TMP/$name-eval-untrained" \
        --video "$TMP/$name-untrained.gif"
    "$PY" -m fedmarl.sim.video stack "$TMP/$name-trained.gif" "$TMP/$name-untrained.gif" \
        --label trained --label untrained ${seconds:+--seconds "$seconds"} --out "$OUT/$name.gif"
}

for s in "${@:-encircle avoid dogfight}"; do
    for name in $s; do
        case $name in
        encircle) # Table 5's MATD3 2v1 (seed 0), its final learners, over degraded team links
            r=docs/results/encircle/table5/encircle_matd3_2v1_s0
            gif encircle "$r" "$r" "" --set faults.team=degraded ;;
        avoid) # Table 2's MAD3QN with 6 UAVs (seed 0), its selected policy; UAVs 0-2 cut off from 3-5
            # for 15 s. The untrained UAVs hover where they spawned until the 500 s timeout: 6 s shown.
            r=docs/results/avoid/avoid_mad3qn_n6_s0
            gif avoid "$r/checkpoints/best" "$r" 6 --set 'faults.partitions=[{groups=[["uav_0","uav_1","uav_2"],["uav_3","uav_4","uav_5"]], start_s=10.0, end_s=25.0}]' ;;
        dogfight) # the final PPO 5v5 (3.36 M world-steps), sampled actions, against scripted medium red,
            # perfect links; a frame every 0.2 s, so it plays at twice the speed
            r=docs/results/dogfight/mix2/cont_mix2_s0
            gif dogfight "$r" "$r" "" --sample --set scenario.red_policy=medium --video-every 2 ;;
        *) echo "make_gifs.sh: unknown scenario $name (encircle, avoid, dogfight)" >&2; exit 2 ;;
        esac
    done
done
du -b "$OUT"/*.gif
