"""What a trained encircle team does: its learners' greedy actions flown on the scenario core.

    python scripts/encircle/probe.py RUN [--interval K]     e.g. RUN = docs/results/encircle/table5/encircle_matd3_3v1_s0

200 test episodes (episode 0 of 200 worlds, seed 1000; the actions held for K ticks, the
run's learner.decision_interval). Prints the outcome rates and, at a few ticks, the defenders'
mean distance to the asset, the intruder's, the defenders' mean speed and how many worlds are
still flying; then who the collisions were between (two defenders, or a defender and the
intruder), where the captures happened (the defenders' and the intruder's mean distance to the
asset at the capturing tick) and the mean and spread of the first action (acceleration, turn). A team that
parks at the asset shows its distance falling to ~2.5 m (`scripts/encircle/levels.py`, policy "park").
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np
from fedmarl.agents.policy import Policy

from fedmarl import sim

EPISODES, SEED = 200, 1000
AT_TICKS = (0, 20, 40, 60, 100, 140)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--interval", type=int, default=None, help="ticks per decision (default: the run's)")
    args = ap.parse_args()
    cfg = tomllib.loads((args.run / "config.toml").read_text())
    k = args.interval or int(cfg.get("learner", {}).get("decision_interval", 1))
    keywords = {key: v for key, v in cfg["scenario"].items() if key not in ("name", "worlds")}
    core = sim.make_core("encircle_v0", **keywords)
    n = core.config.n_defenders
    policies = [Policy.load(args.run / "checkpoints" / "agents" / f"defender_{i}") for i in range(n)]
    world = core.reset(SEED, np.arange(EPISODES), np.zeros(EPISODES, dtype=np.int64))
    first = np.stack([policies[i].act(core.observe(world, i)) for i in range(n)], 1)
    alive = np.ones(EPISODES, bool)
    outcome = {key: np.zeros(EPISODES) for key in ("success", "collision", "intrusion")}
    crash = {"two defenders": 0, "defender and intruder": 0}
    at_capture = []  # (defenders' mean, intruder's) distance to the asset, per capture
    print("tick  defender-asset m  intruder-asset m  defender speed m/s  flying")
    act = first
    for t in range(core.config.max_steps):
        if t % k == 0:
            act = np.stack([policies[i].act(core.observe(world, i)) for i in range(n)], 1)
        d, intruder = world.ent[:, :n], world.ent[:, n]
        if t in AT_TICKS and alive.any():
            r_def = np.hypot(d[alive, :, 0], d[alive, :, 1]).mean()
            r_int = np.hypot(intruder[alive, 0], intruder[alive, 1]).mean()
            print(f"{t:4d}  {r_def:16.1f}  {r_int:16.1f}  {d[alive, :, 2].mean():18.2f}  {int(alive.sum()):6d}")
        j = core.tick(world, core.joint_actions(world, np.arange(n), act))
        end = (j.terminated | j.truncated) & alive
        for key in outcome:
            outcome[key][end] = j.outcome[key][end]
        pos = j.world.ent[..., :2]
        for w in np.nonzero(end & (j.outcome["collision"] > 0))[0]:
            gap = np.hypot(*(pos[w, :, None] - pos[w, None, :]).transpose(2, 0, 1))
            near = gap < core.config.d_saf
            crash["two defenders"] += int(near[:n, :n][np.triu_indices(n, 1)].any())
            crash["defender and intruder"] += int(near[:n, n].any())
        for w in np.nonzero(end & (j.outcome["success"] > 0))[0]:
            r = np.hypot(pos[w, :, 0], pos[w, :, 1])
            at_capture.append((r[:n].mean(), r[n]))
        alive &= ~end
        world = j.world
    print({key: round(float(v.mean()), 3) for key, v in outcome.items()})
    print("collisions between (an episode may count in both):", crash)
    if at_capture:
        cap = np.array(at_capture)
        print(
            f"at capture ({len(cap)}): defenders {cap[:, 0].mean():.1f} m from the asset "
            f"(5-95 %: {np.percentile(cap[:, 0], 5):.1f}-{np.percentile(cap[:, 0], 95):.1f}), "
            f"intruder {cap[:, 1].mean():.1f} m"
        )
    print(
        "first action (accel, turn): mean",
        first.reshape(-1, 2).mean(0).round(2),
        "std",
        first.reshape(-1, 2).std(0).round(2),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
