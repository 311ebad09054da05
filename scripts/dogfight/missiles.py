"""Where the scripted opponents' missiles go: hits, seeker duds, evasions.

    python scripts/dogfight/missiles.py [--episodes 100] [--seed 0] [--set key=value ...]

Plays every ordered pair of easy / medium / hard (5v5 dogfight_v0, both teams scripted, as
roundrobin.py) and follows each missile from launch to its end: hit, missed (expired with its
target alive: out of life or out of the arena) or void (its target died first). Per level,
over all its games: guided missiles (the seeker acquired) and duds, and how each ended; then
the same by the level of the target. A guided missile that missed is one the target evaded.
Pure `sim`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from fedmarl.sim.scenarios.dogfight_v0 import ALIVE, COOL, TARGET, X, Y

from fedmarl import sim

try:
    from fedmarl.sim.scenarios.dogfight_v0 import DUD
except ImportError:  # the model before the seeker: every missile guided
    DUD = None

LEVELS = ("easy", "medium", "hard")
KINDS = ("guided", "dud")
ENDS = ("hit", "missed", "void")


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def follow(blue: str, red: str, episodes: int, seed: int, **kw) -> dict:
    """Counts `{team: {kind: {end: n}}}` of the missiles of one pair's episodes."""
    core = sim.make_core("dogfight_v0", blue_agents=False, red_agents=False, blue_policy=blue, red_policy=red, **kw)
    c, W, F, nb = core.config, episodes, core.n_fighters, core.n_blue
    S = nb * core.n_slots
    world = core.reset(seed, np.arange(W), np.zeros(W, dtype=np.int64))
    done = np.zeros(W, dtype=bool)
    none = np.zeros((W, 0, core.act_dim), dtype=np.float32)
    n = {t: {k: dict.fromkeys(ENDS, 0) for k in KINDS} for t in ("blue", "red")}
    rows = np.arange(W)[:, None]
    while not done.all():
        acts = core.joint_actions(world, [], none)
        now = world.advanced(core.step_entities(world.ent, np.arange(core.n_entities), acts, world))
        j = core.judge(world, now, acts)
        # The referee's hit test (closest approach during the tick), repeated per missile.
        mr = now.ent[:, F:]
        fly = mr[..., ALIVE] > 0.5
        ti = np.maximum(mr[..., TARGET], 0.0).astype(np.intp)
        t_alive = now.ent[rows, ti, ALIVE] > 0.5
        was = world.ent[:, F:, ALIVE] > 0.5
        own = world.ent[:, core._owner[F:]]
        x0, y0 = np.where(was, world.ent[:, F:, X], own[..., X]), np.where(was, world.ent[:, F:, Y], own[..., Y])
        rx0, ry0 = x0 - world.ent[rows, ti, X], y0 - world.ent[rows, ti, Y]
        ddx, ddy = (mr[..., X] - now.ent[rows, ti, X]) - rx0, (mr[..., Y] - now.ent[rows, ti, Y]) - ry0
        tau = np.clip(-(rx0 * ddx + ry0 * ddy) / np.maximum(ddx * ddx + ddy * ddy, 1e-12), 0.0, 1.0)
        cx, cy = rx0 + tau * ddx, ry0 + tau * ddy
        hit = fly & t_alive & (cx * cx + cy * cy <= c.hit_radius**2)
        ended = fly & (j.world.ent[:, F:, ALIVE] < 0.5) & ~done[:, None]
        dud = (mr[..., DUD] > 0.5) if DUD is not None else np.zeros_like(fly)
        for t, sl in (("blue", slice(0, S)), ("red", slice(S, None))):
            for k, kmask in (("guided", ~dud), ("dud", dud)):
                e = ended[:, sl] & kmask[:, sl]
                n[t][k]["hit"] += int((e & hit[:, sl]).sum())
                n[t][k]["missed"] += int((e & ~hit[:, sl] & t_alive[:, sl]).sum())
                n[t][k]["void"] += int((e & ~hit[:, sl] & ~t_alive[:, sl]).sum())
        assert not (fly & (mr[..., COOL] < 1.0)).any()
        done |= j.terminated | j.truncated
        world = j.world
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a dogfight_v0 config field")
    args = ap.parse_args(argv)
    kw = {k: _value(v) for k, v in (s.split("=", 1) for s in args.set)}
    tot = {a: {k: dict.fromkeys(ENDS, 0) for k in KINDS} for a in LEVELS}
    at = {a: {k: dict.fromkeys(ENDS, 0) for k in KINDS} for a in LEVELS}  # by the target's level
    for blue in LEVELS:
        for red in LEVELS:
            n = follow(blue, red, args.episodes, args.seed, **kw)
            for side, level, target in (("blue", blue, red), ("red", red, blue)):
                for k in KINDS:
                    for e in ENDS:
                        tot[level][k][e] += n[side][k][e]
                        at[target][k][e] += n[side][k][e]
    print(
        f"dogfight_v0 5v5, every pair of easy / medium / hard, {args.episodes} episodes per side, seed {args.seed}"
        + (f", {' '.join(args.set)}" if args.set else "")
        + ":\n"
    )
    pct = lambda c, m: " / ".join(f"{100.0 * c[e] / max(m, 1):.1f} %" for e in ENDS)  # noqa: E731
    for title, table in (("shooter", tot), ("target", at)):
        print(f"| {title} | missiles | duds | guided: hit / missed (evaded) / void | duds: hit / missed / void |")
        print("|---|---|---|---|---|")
        for a in LEVELS:
            g, d = table[a]["guided"], table[a]["dud"]
            ng, nd = sum(g.values()), sum(d.values())
            print(f"| {a} | {ng + nd} | {100.0 * nd / max(ng + nd, 1):.1f} % | {pct(g, ng)} | {pct(d, nd)} |")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
