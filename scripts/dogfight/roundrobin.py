"""Scripted dogfight opponents against each other: a round-robin table.

    python scripts/dogfight/roundrobin.py [--episodes 200] [--seed 0] [--set key=value ...]

Every ordered pair (blue level, red level) of random / easy / medium / hard plays `--episodes`
5v5 episodes of dogfight_v0 (one batch of that many worlds, each to its first end), both teams
scripted. Writes roundrobin.csv (wins, losses, draws of blue per pair, and per side its missiles:
launched, hits, duds = the seeker did not acquire, misses = expired with the target alive) and
roundrobin.md in docs/results/dogfight, with each level's record against the others over both sides and each
level's missile hit and miss rates. Pure `sim`: no torch, no zenoh.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np
from fedmarl.sim.scenarios.dogfight_v0 import ALIVE, COOL, DUD, FIRED

from fedmarl import sim

HERE = Path(__file__).resolve().parents[2] / "docs" / "results" / "dogfight"

LEVELS = ("random", "easy", "medium", "hard")


def play(blue: str, red: str, episodes: int, seed: int, **kw) -> dict[str, int]:
    core = sim.make_core("dogfight_v0", blue_agents=False, red_agents=False, blue_policy=blue, red_policy=red, **kw)
    W, F, nb = episodes, core.n_fighters, core.n_blue
    S = nb * core.n_slots  # blue's missile slots come first
    world = core.reset(seed, np.arange(W), np.zeros(W, dtype=np.int64))
    winner = np.full(W, np.nan)
    done = np.zeros(W, dtype=bool)
    none = np.zeros((W, 0, core.act_dim), dtype=np.float32)
    n = {f"{t}_{k}": 0 for t in ("blue", "red") for k in ("launched", "hits", "duds", "misses")}
    while not done.all():
        j = core.tick(world, core.joint_actions(world, [], none))
        live = ~done[:, None]
        launched = (j.world.ent[:, :F, FIRED] == 2.0) & live
        mr = j.world.ent[:, F:]
        dud = (mr[..., ALIVE] > 0.5) & (mr[..., COOL] == 1.0) & (mr[..., DUD] > 0.5) & live  # first tick of flight
        miss = j.info["evaded"][:, :F] * live  # counted at the target: the other team's misses
        for t, me, them, slots in (
            ("blue", slice(0, nb), slice(nb, F), slice(0, S)),
            ("red", slice(nb, F), slice(0, nb), slice(S, None)),
        ):
            n[f"{t}_launched"] += int(launched[:, me].sum())
            n[f"{t}_hits"] += int((j.info["hit"][:, me] * live).sum())
            n[f"{t}_duds"] += int(dud[:, slots].sum())
            n[f"{t}_misses"] += int(miss[:, them].sum())
        end = (j.terminated | j.truncated) & ~done
        winner[end] = j.outcome["winner"][end]
        done |= end
        world = j.world
    return {
        "blue_wins": int((winner == 1).sum()),
        "red_wins": int((winner == -1).sum()),
        "draws": int((winner == 0).sum()),
        **n,
    }


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a dogfight_v0 config field")
    ap.add_argument("--out", default=str(HERE))
    args = ap.parse_args(argv)
    kw = {k: _value(v) for k, v in (s.split("=", 1) for s in args.set)}
    rows, t0 = [], time.time()
    for blue in LEVELS:
        for red in LEVELS:
            r = play(blue, red, args.episodes, args.seed, **kw)
            rows.append({"blue": blue, "red": red, **r})
            print(
                f"{blue:>6} vs {red:<6}  blue wins {r['blue_wins']:4d}  red wins {r['red_wins']:4d}  "
                f"draws {r['draws']:4d}   ({time.time() - t0:.0f} s)",
                flush=True,
            )
    out = Path(args.out)
    with open(out / "roundrobin.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    # Each level's record against each other level, both sides pooled (2 x episodes games).
    lines = [
        f"dogfight_v0 5v5, both teams scripted, {args.episodes} episodes per side and pair, seed {args.seed}"
        + (f", {' '.join(args.set)}" if args.set else "")
        + ":",
        "",
        "| level \\ against | " + " | ".join(LEVELS) + " |",
        "|---|" + "---|" * len(LEVELS),
    ]
    for a in LEVELS:
        cells = []
        for b in LEVELS:
            ab = next(r for r in rows if r["blue"] == a and r["red"] == b)
            ba = next(r for r in rows if r["blue"] == b and r["red"] == a)
            wins, losses = ab["blue_wins"] + ba["red_wins"], ab["red_wins"] + ba["blue_wins"]
            draws = ab["draws"] + ba["draws"]
            cells.append(f"{wins}-{losses}-{draws}")
        lines.append(f"| **{a}** | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Each cell: wins-losses-draws of the row's level against the column's, over both sides.",
        "",
        "Missiles of each level over all its games: launched, hit (of launched), seeker duds (of launched),",
        "missed = expired with the target alive (of launched; a missile whose target died first is neither):",
        "",
        "| level | launched | hit | dud | missed |",
        "|---|---|---|---|---|",
    ]
    for a in LEVELS:
        tot = dict.fromkeys(("launched", "hits", "duds", "misses"), 0)
        for r in rows:
            for side in ("blue", "red"):
                if r[side] == a:
                    for k in tot:
                        tot[k] += r[f"{side}_{k}"]
        pct = lambda k: f"{100.0 * tot[k] / max(tot['launched'], 1):.1f} %"  # noqa: E731
        lines.append(f"| {a} | {tot['launched']} | {pct('hits')} | {pct('duds')} | {pct('misses')} |")
    (out / "roundrobin.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
