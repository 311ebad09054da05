"""The learners of one swarm stepping side by side in threads, as `fedmarl debug`'s learn pool
does (``run.learn_workers``), against one after another: the learners alone, no runtime.

    .venv/bin/python benchmarks/bench_learn_pool.py default avoid_4uav --ticks 100 --repeats 3

For each config: every learner of the swarm is fed one W-row batch per tick and updated
(``learning_starts`` lowered to 1), once in this thread one learner after another, once with
each update handed to a pool of ``--workers`` threads and awaited. Torch releases the GIL inside
its kernels, so the ratio says how much of an update is kernel time that can overlap; the
Python around the kernels (dispatch, autograd, the optimizer) runs one thread at a time.
The swarm's plan and the learners' batches are bench_training.py's, imported from this folder
(Python puts a script's own folder first on its path).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from bench_training import _transition, plan_of


def learners_of(config: str):
    from fedmarl.coordinator.build import build_learner

    plan = plan_of(config, [])
    p = dataclasses.replace(plan, learner_params={**plan.learner_params, "learning_starts": 1})
    rng = np.random.default_rng(0)
    out = []
    for u in plan.learning:
        learner = build_learner(p, u)
        space = plan.scenario.action_space(plan.scenario.entity_index(u))
        batch = _transition(rng, learner, plan.config.scenario.worlds, space)
        for _ in range(40):  # past the warm-up: every tick takes a step
            learner.observe(batch)
            learner.update()
        out.append((learner, batch))
    return out


def one_after_another(learners, ticks: int) -> float:
    t0 = time.perf_counter()
    for _ in range(ticks):
        for learner, batch in learners:
            learner.observe(batch)
            learner.update()
    return (time.perf_counter() - t0) / ticks


def side_by_side(learners, ticks: int, pool: ThreadPoolExecutor) -> float:
    t0 = time.perf_counter()
    for _ in range(ticks):
        pending = []
        for learner, batch in learners:
            learner.observe(batch)
            pending.append(pool.submit(learner.update))
        for f in pending:
            f.result()
    return (time.perf_counter() - t0) / ticks


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("configs", nargs="+", help="shipped config names or TOML paths")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3, help="measurements of each (median)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    pool = ThreadPoolExecutor(args.workers, initializer=torch.set_num_threads, initargs=(1,))
    print("| config | learners | one after another, ms/tick | side by side, ms/tick | ratio |")
    print("|---|---|---|---|---|")
    for cfg in args.configs:
        learners = learners_of(cfg)
        seq, par = [], []
        for _ in range(args.repeats):  # interleaved, so a busy machine slows both alike
            seq.append(one_after_another(learners, args.ticks))
            par.append(side_by_side(learners, args.ticks, pool))
        s, p = statistics.median(seq), statistics.median(par)
        print(f"| {cfg} | {len(learners)} | {s * 1e3:.2f} | {p * 1e3:.2f} | {s / p:.2f}x |", flush=True)
    pool.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
