"""No-learning levels of encircle_v0 that a learned team must beat: the defenders idle (zero
action: they stay at rest where they spawn) or act uniformly at random, against the scripted
APF intruder. 200 episodes per team size (episode 0 of 200 worlds, seed 1000), the scenario's
defaults otherwise (what encircle_matd3_{2v1,3v1} train on).

Beside them a scripted level that shows how much of the task needs a team: `park` drives each
defender straight toward the asset and stops it PARK_RADIUS m from it, on its own bearing. It
reads nothing but its own state (no teammate, no intruder), so no team-link fault can touch it.

    python scripts/encircle/levels.py                      # docs/results/encircle/levels.csv
    python scripts/encircle/levels.py --radius 1.5,4,6     # park at other radii (prints)
    python scripts/encircle/levels.py --collision-goes-on  # scenario.collision_ends=false:
                                                           # levels_collision_goes_on.csv
"""

from __future__ import annotations

import csv
import dataclasses
import sys
from pathlib import Path

import numpy as np
from fedmarl.sim.lanes import ArrayLanes
from fedmarl.sim.policies import force_to_action

from fedmarl import sim

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "encircle"
EPISODES, SEED = 200, 1000
KEYS = ("success", "collision", "intrusion", "timeout")
PARK_RADIUS = 2.5
POLICIES = ("idle", "random", "park")


def park_actions(ent: np.ndarray, n_def: int, core) -> np.ndarray:
    """``[W, n_def, 2]`` normalized actions: steer at the point PARK_RADIUS m from the asset on
    the defender's own bearing, at the speed from which full braking stops it there. The
    velocity error is a desired acceleration, turned into an action by the scenario's own
    cascade (`fedmarl.sim.policies.force_to_action`, the APF intruder's) with the defenders' limits."""
    c = core.config
    loop = dataclasses.replace(
        core.apf,
        a_min=c.defender_a_min,
        a_max=c.defender_a_max,
        omega_max=c.defender_omega_max,
        alpha_max=c.defender_alpha_max,
    )
    x, y, v, psi, om = (ent[:, :n_def, k] for k in range(5))
    r = np.maximum(np.hypot(x, y), 1e-9)
    dx, dy = x / r * PARK_RADIUS - x, y / r * PARK_RADIUS - y
    dist = np.maximum(np.hypot(dx, dy), 1e-9)
    v_ref = np.minimum(np.sqrt(2 * c.defender_a_max * dist), c.defender_v_max)
    fx = 4.0 * (v_ref * dx / dist - v * np.cos(psi))  # 4/s: the speed error closed in ~0.25 s
    fy = 4.0 * (v_ref * dy / dist - v * np.sin(psi))
    u0, u1 = force_to_action(ArrayLanes, fx, fy, np.cos(psi), np.sin(psi), om, loop)
    return np.stack([u0, u1], -1).astype(np.float32)


def level(n_def: int, policy: str, collision_ends: bool = True) -> dict:
    venv = sim.make_vec(
        "encircle_v0", num_worlds=EPISODES, n_defenders=n_def, n_intruders=1, collision_ends=collision_ends
    )
    peak_keys = venv.core.episode_peak_keys  # reported as "at any tick" (the runtime's rule)
    venv.reset(SEED)
    rng = np.random.default_rng(SEED)
    shape = (EPISODES, venv.n_agents, venv.single_action_space.shape[0])
    done = np.zeros(EPISODES, dtype=bool)
    out = {k: np.zeros(EPISODES) for k in KEYS}
    peak = {k: np.zeros(EPISODES) for k in peak_keys}
    while not done.all():
        if policy == "idle":
            act = np.zeros(shape, np.float32)
        elif policy == "random":
            act = rng.uniform(-1, 1, shape).astype(np.float32)
        else:
            act = park_actions(venv.world.ent, n_def, venv.core)
        _, _, _, _, info = venv.step(act)
        first = info["done"] & ~done & (info["episode"] == 0)
        for k in peak:
            np.maximum(peak[k], info["outcome"][k], out=peak[k])  # read once, at the episode's end
        for k in out:
            out[k][first] = (peak[k] if k in peak else info["outcome"][k])[first]
        done |= first
    return {"team": f"{n_def}v1", "policy": policy, **{k: round(float(v.mean()), 4) for k, v in out.items()}}


def main() -> int:
    global PARK_RADIUS
    if len(sys.argv) > 2 and sys.argv[1] == "--radius":  # park at other radii; levels.csv stays
        for PARK_RADIUS in (float(r) for r in sys.argv[2].split(",")):
            print(PARK_RADIUS, [level(n, "park") for n in (2, 3)])
        return 0
    goes_on = sys.argv[1:] == ["--collision-goes-on"]
    rows = [level(n, p, collision_ends=not goes_on) for n in (2, 3) for p in POLICIES]
    with open(RESULTS / ("levels_collision_goes_on.csv" if goes_on else "levels.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
