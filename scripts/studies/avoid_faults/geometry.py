"""Why team-link faults move the selected 6-UAV MAD3QN policy so little: how near the UAVs come.

    python scripts/studies/avoid_faults/geometry.py run [--first DIR]   # flies, writes geometry.csv
    python scripts/studies/avoid_faults/geometry.py                     # geometry.md from geometry.csv

(both in docs/results/avoid_faults/best_mad3qn_n6_s0/). Flies the selected policy
(docs/results/avoid/avoid_mad3qn_n6_s0/checkpoints/best; and, on perfect links, with ``--first``,
an earlier 85.5 % policy, whose weights are no longer kept in the tree) on the test seed 1000 (100 episodes, 25 worlds) on perfect links and with every team message lost
(``faults.team.loss_p=1``: each teammate stays at its spawn point in the view, flying at 15 m/s
toward its goal and never arriving; the spawn points lie on the 380-420 m ring, beyond the 250 m
sensing range from the centre but near the goals across it), and, for reference, the
scenario's scripted straight flight (every UAV "greedy": turn to the goal, 15 m/s) on the same
seed, worlds and episode indices, records the joint truth at the referee and, per UAV and flying
tick (until it arrives), measures on the joint truth (not on what the policy sees):

- ``in_view``: another flying UAV within the sensing range R_s = 250 m (its sector block of the
  observation is not zero);
- ``near_60`` / ``near_30``: another UAV (flying or parked at its goal) within 60 / 30 m
  (collision: 15 m);
- ``min_sep_m``: per episode the closest approach of any two UAVs (median over episodes);
- ``same_side``: the share of a team's UAVs that pass the arena's centre on the team's majority
  side (their path left or right of their own start-goal line, sign of the mean cross product
  over the flight): 1.0 means all pass alike, a roundabout; 0.5 is as many each way;
- ``right_side``: the share of UAVs whose path lies right of their start-goal line: they pass
  right of the centre, keeping it on their left (all of them: a counter-clockwise roundabout,
  as in right-hand traffic; none: clockwise).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
HERE = ROOT / "docs" / "results" / "avoid_faults" / "best_mad3qn_n6_s0"
POLICY = ROOT / "docs/results/avoid/avoid_mad3qn_n6_s0/checkpoints/best"
SEED, EPISODES, WORLDS, R_S = 1000, 100, 25, 250.0
X, Y, V, PSI, ARRIVED = 0, 1, 2, 3, 7
CASES = [
    ("selected policy, perfect links", POLICY, []),
    ("selected policy, no team message (loss_p = 1)", POLICY, ["faults.team.loss_p=1.0"]),
]
FIRST = "first policy (85.5 %), perfect links"  # with --first DIR
COLS = ["case", "episodes", "in_view", "near_60", "near_30", "min_sep_m", "same_side", "right_side", "success"]


def measure(episodes: list[np.ndarray]) -> dict:
    """``episodes``: per episode the joint truth [T + 1, N, D] (start state first)."""
    in_view, near60, near30, flying_ticks, min_sep, same, right, n_uav = 0, 0, 0, 0, [], [], 0, 0
    for ent in episodes:
        pos, arrived = ent[:, :, [X, Y]], ent[:, :, ARRIVED] > 0.5
        d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)  # [T, N, N]
        n = d.shape[1]
        d[:, np.arange(n), np.arange(n)] = np.inf
        flying = ~arrived
        d_fly = np.where(flying[:, None, :], d, np.inf)  # to flying others only
        f = flying[1:]  # the ticks each UAV flew (after the start state)
        in_view += int((d_fly[1:].min(axis=2) < R_S)[f].sum())
        near60 += int((d[1:].min(axis=2) < 60.0)[f].sum())
        near30 += int((d[1:].min(axis=2) < 30.0)[f].sum())
        flying_ticks += int(f.sum())
        both = flying[:, :, None] | flying[:, None, :]  # a pair counts while at least one flies
        min_sep.append(float(np.where(both, d, np.inf).min()))
        start, goal_dir = pos[0], pos[-1] - pos[0]  # start-to-end (≈ start-goal) line per UAV
        rel = pos - start[None]
        cross = goal_dir[None, :, 0] * rel[:, :, 1] - goal_dir[None, :, 1] * rel[:, :, 0]
        side = np.sign(cross.mean(axis=0))  # +1: passed on the left of its line, -1: right
        left = float((side > 0).sum())
        same.append(max(left, n - left) / n)
        right += int((side < 0).sum())
        n_uav += n
    return {
        "episodes": len(episodes),
        "in_view": in_view / flying_ticks,
        "near_60": near60 / flying_ticks,
        "near_30": near30 / flying_ticks,
        "min_sep_m": float(np.median(min_sep)),
        "same_side": float(np.mean(same)),
        "right_side": right / n_uav,
    }


def fly_policy(policy: Path, sets: list[str], tag: str) -> tuple[list[np.ndarray], float]:
    from fedmarl.coordinator.experiments import evaluate

    rec = evaluate.TrajectoryRecorder()
    out = ROOT / "runs" / "geometry" / tag
    res = evaluate.evaluate(
        str(policy), sets=[f"scenario.worlds={WORLDS}", *sets], episodes=EPISODES, seed=SEED, out=out, recorder=rec
    )
    per_world = EPISODES // WORLDS
    keys = [(w, k) for k in range(per_world) for w in range(WORLDS)]
    eps = [np.stack([e for e, _t, _a in rec.frames[key]]) for key in keys]
    return eps, float(res["metrics"]["success_rate"])


def fly_straight() -> tuple[list[np.ndarray], float]:
    from fedmarl import sim

    venv = sim.make_vec("avoid_v0", num_worlds=EPISODES, n_uavs=6, n_obstacles=4, n_scripted=5, scripted="greedy")
    venv.reset(SEED)
    core, agent = venv.core, int(venv._agent_idx[0])
    frames, done, ok = (
        [[venv.world.ent[w].copy()] for w in range(EPISODES)],
        np.zeros(EPISODES, bool),
        np.zeros(EPISODES),
    )
    while not done.all():
        act = np.asarray(core.scripted_policy(venv.world, agent), dtype=np.float32).reshape(EPISODES, 1, -1)
        before = venv.world.ent.copy()
        _, _, _, _, info = venv.step(act)
        first = info["done"] & ~done & (info["episode"] == 0)
        for w in np.flatnonzero(~done):
            # a world that ended its episode has been reset: keep its last state before the reset
            frames[w].append(venv.world.ent[w].copy() if not first[w] else before[w])
        ok[first] = info["outcome"]["success"][first]
        done |= first
    return [np.stack(f) for f in frames], float(ok.mean())


def run(first: Path | None = None) -> int:
    rows = []
    cases = CASES + ([(FIRST, first, [])] if first else [])
    for i, (name, policy, sets) in enumerate(cases):
        eps, succ = fly_policy(policy, sets, f"case{i}")
        rows.append({"case": name, **measure(eps), "success": succ})
        print(rows[-1], flush=True)
    eps, succ = fly_straight()
    rows.append({"case": "scripted straight flight (greedy), no learning", **measure(eps), "success": succ})
    print(rows[-1], flush=True)
    with open(HERE / "geometry.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
    return table()


def table() -> int:
    with open(HERE / "geometry.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    pct = lambda v: f"{100 * float(v):.1f} %"  # noqa: E731
    lines = [
        "| flown | episodes | success | flying ticks with a teammate in view (< 250 m) | ... within 60 m "
        "| ... within 30 m | closest approach per episode, median | UAVs passing the centre on the team's "
        "majority side | UAVs passing right of the centre (it on their left) |",
        "|" + "---|" * 9,
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['episodes']} | {pct(r['success'])} | {pct(r['in_view'])} | "
            f"{pct(r['near_60'])} | {pct(r['near_30'])} | {float(r['min_sep_m']):.0f} m | "
            f"{pct(r['same_side'])} | {pct(r['right_side'])} |"
        )
    (HERE / "geometry.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["run"] and args[1:2] in ([], ["--first"]) and len(args) in (1, 3):
        sys.exit(run(Path(args[2]) if len(args) == 3 else None))
    if args:
        sys.exit(f"usage: python {sys.argv[0]} [run [--first DIR]]")
    sys.exit(table())
