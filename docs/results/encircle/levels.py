"""No-learning levels of encircle_v0 that a learned team must beat: the defenders idle (zero
action: they stay at rest where they spawn) or act uniformly at random, against the scripted
APF intruder. 200 episodes per team size (episode 0 of 200 worlds, seed 1000), the scenario's
defaults otherwise (what encircle_matd3_{2v1,3v1} train on).

    python docs/results/encircle/levels.py      # writes levels.csv here
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

import sim  # noqa: E402

EPISODES, SEED = 200, 1000
KEYS = ("success", "collision", "intrusion", "timeout")


def level(n_def: int, policy: str) -> dict:
    venv = sim.make_vec("encircle_v0", num_worlds=EPISODES, n_defenders=n_def, n_intruders=1)
    venv.reset(SEED)
    rng = np.random.default_rng(SEED)
    shape = (EPISODES, venv.n_agents, venv.single_action_space.shape[0])
    done = np.zeros(EPISODES, dtype=bool)
    out = {k: np.zeros(EPISODES) for k in KEYS}
    while not done.all():
        act = np.zeros(shape, np.float32) if policy == "idle" else rng.uniform(-1, 1, shape).astype(np.float32)
        _, _, _, _, info = venv.step(act)
        first = info["done"] & ~done & (info["episode"] == 0)
        for k in out:
            out[k][first] = info["outcome"][k][first]
        done |= first
    return {"team": f"{n_def}v1", "policy": policy, **{k: round(float(v.mean()), 4) for k, v in out.items()}}


def main() -> int:
    rows = [level(n, p) for n in (2, 3) for p in ("idle", "random")]
    with open(HERE / "levels.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
