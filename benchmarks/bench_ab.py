"""Paired A/B of encircle_v0's simulator paths between two source trees (e.g. main and a worktree).

    .venv/bin/python benchmarks/bench_ab.py BEFORE_TREE AFTER_TREE [--pairs 12]

Each tree runs under its own virtualenv's interpreter, ``TREE/.venv/bin/python``, in which that
tree is installed (``python -m venv TREE/.venv && TREE/.venv/bin/pip install -e TREE``); a child
checks that the ``fedmarl.sim`` it imported is the tree's.

On a loaded 2-core machine the figures of `bench_sim.py` swing by more than a refactor changes
them. Here each measurement is a short run in a fresh subprocess of one tree, the two trees
alternate (ABBA order), and the figure is the median over pairs of after / before, so a slow
second hits both sides of a pair alike. Paths, each in units per CPU-second:

* `parallel`: `fedmarl.sim.make("encircle_v0")` ParallelEnv steps (3v1, one world, APF intruder);
* `process`: the one-world pieces a UAV process of the runtime runs per tick, for every entity
  (`EncircleOneProcess`: judge, observe, scripted action, own step);
* `vector`: `fedmarl.sim.make_vec` world-steps at W = 4096.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess

# One child run, under the tree's own interpreter: `python -c _CHILD TREE PATH` prints one figure.
_CHILD = r"""
import os, sys, time
root, path = os.path.realpath(sys.argv[1]), sys.argv[2]
import numpy as np
from fedmarl import sim

from fedmarl.sim.core import World
assert os.path.realpath(sim.__file__).startswith(root + os.sep), (sim.__file__, root)
rng = np.random.default_rng(0)
clock = time.process_time
if path == "parallel":
    env = sim.make("encircle_v0")
    pool = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.possible_agents} for _ in range(256)]
    env.reset(seed=0)
    t0, n = clock(), 6000
    for i in range(n):
        if not env.agents:
            env.reset()
        env.step(pool[i % 256])
    print(n / (clock() - t0))
elif path == "process":
    core = sim.make_core("encircle_v0")
    env = sim.make("encircle_v0")
    env.reset(seed=1)
    parts = [core.one_world_stepper([list(range(core.n_def))]).for_process(e) for e in range(core.n_entities)]
    worlds = []
    for _ in range(200):
        if not env.agents:
            env.reset()
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        worlds.append((env.world.ent.copy(), env.world.t.copy(), env.world.static))
    t0, n = clock(), 0
    while n < 1500:
        for ent, t, static in worlds:
            w = World(ent, t, static)
            for p in parts:
                p.judge(w), p.observe(w), p.scripted(w), p.step_own(w, [0.1, -0.2])
            n += 1
    print(n / (clock() - t0))
else:
    venv = sim.make_vec("encircle_v0", num_worlds=4096)
    venv.reset(seed=0)
    pool = [rng.uniform(-1, 1, (4096, venv.n_agents, 2)).astype(np.float32) for _ in range(8)]
    t0, n = clock(), 0
    while clock() - t0 < 1.5:
        venv.step(pool[n % 8])
        n += 1
    print(n * 4096 / (clock() - t0))
"""

PATHS = ("parallel", "process", "vector")


def _one(tree: str, path: str) -> float:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([_python(tree), "-c", _CHILD, tree, path], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"bench_ab: {path} in {tree} failed:\n{out.stderr.strip()}")
    return float(out.stdout)


def _python(tree: str) -> str:
    return os.path.join(tree, ".venv", "bin", "python")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", help="source tree measured first in each pair")
    ap.add_argument("after")
    ap.add_argument("--pairs", type=int, default=12)
    args = ap.parse_args()
    for tree in (args.before, args.after):
        if not os.path.isfile(os.path.join(tree, "sim", "__init__.py")):
            ap.error(f"{tree} is not a source tree (no sim/__init__.py)")
        if not os.path.isfile(_python(tree)):
            ap.error(
                f"{tree} has no .venv/bin/python; make one with the tree installed: "
                f"python -m venv {tree}/.venv && {tree}/.venv/bin/pip install -e {tree}"
            )
    for path in PATHS:
        before, after = [], []
        for k in range(args.pairs):
            order = ((before, args.before), (after, args.after))
            for figures, tree in order if k % 2 == 0 else order[::-1]:
                figures.append(_one(tree, path))
        ratios = [a / b for a, b in zip(after, before)]
        print(
            f"{path:9s} before {statistics.median(before):12,.0f}  after {statistics.median(after):12,.0f}"
            f"  per CPU-s (medians)   after / before, median of {args.pairs} pairs: {statistics.median(ratios):.3f}"
        )


if __name__ == "__main__":
    main()
