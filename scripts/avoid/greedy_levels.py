"""No-learning level of avoid_v0 that a learned policy must beat: every UAV flies the scenario's
scripted "greedy" policy (turn toward the goal, hold 15 m/s), blind to the others and to the
obstacles. 200 episodes per team size (episode 0 of 200 worlds, seed 1000).

    python scripts/avoid/greedy_levels.py      # docs/results/avoid/greedy_levels.csv
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from fedmarl import sim

HERE = Path(__file__).resolve().parents[2] / "docs" / "results" / "avoid"

EPISODES, SEED = 200, 1000


def level(n: int) -> dict:
    venv = sim.make_vec("avoid_v0", num_worlds=EPISODES, n_uavs=n, n_obstacles=4, n_scripted=n - 1, scripted="greedy")
    venv.reset(SEED)
    core, agent = venv.core, int(venv._agent_idx[0])
    done = np.zeros(EPISODES, dtype=bool)
    out = {k: np.zeros(EPISODES) for k in ("success", "collisions_uav", "collisions_obstacle", "timeout")}
    while not done.all():
        act = np.asarray(core.scripted_policy(venv.world, agent), dtype=np.float32).reshape(EPISODES, 1, -1)
        _, _, _, _, info = venv.step(act)
        first = info["done"] & ~done & (info["episode"] == 0)
        for k in out:
            out[k][first] = info["outcome"][k][first]
        done |= first
    return {"n_uavs": n, **{k: round(float(v.mean()), 4) for k, v in out.items()}}


def main() -> int:
    rows = [level(n) for n in range(2, 7)]
    with open(HERE / "greedy_levels.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
