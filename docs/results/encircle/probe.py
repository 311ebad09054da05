"""What a trained encircle team does: its learners' greedy actions flown on the scenario core.

    python docs/results/encircle/probe.py RUN [--interval K]     e.g. RUN = docs/results/encircle/k4_g09_s0

200 test episodes (episode 0 of 200 worlds, seed 1000; the actions held for K ticks, the
run's learner.decision_interval). Prints the outcome rates and, at a few ticks, the defenders'
mean distance to the asset, the intruder's, the defenders' mean speed and how many worlds are
still flying; then the mean and spread of the first action (acceleration, turn). A team that
parks at the asset shows its distance falling to ~2.5 m (`levels.py`, policy "park").
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

import sim  # noqa: E402
from agents.policy import Policy  # noqa: E402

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
        alive &= ~end
        world = j.world
    print({key: round(float(v.mean()), 3) for key, v in outcome.items()})
    print(
        "first action (accel, turn): mean",
        first.reshape(-1, 2).mean(0).round(2),
        "std",
        first.reshape(-1, 2).std(0).round(2),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
