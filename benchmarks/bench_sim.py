"""Throughput of encircle_v0 (3v1, random defender actions, APF intruder) beside its peers.

    .venv/bin/python benchmarks/bench_sim.py            # (a), (b) and (c), medians of 5 repeats
    .venv/bin/python benchmarks/bench_sim.py --check    # exit 1 if a bar is missed
    .venv/bin/python benchmarks/bench_sim.py --no-extra # (a) and (b) only

(a) `fedmarl.sim.make` ParallelEnv, one world, vs mpe2 `simple_tag_v4` (`simple_tag_v3` before mpe2
    1.2; 3 adversaries, 1 good agent, 2 obstacles, continuous actions) as a ParallelEnv: steps
    per second. Bar: >= 5x mpe2.
(b) `fedmarl.sim.make_vec` with W = 4096 on one thread vs VMAS `simple_tag` (same teams) with W = 4096
    on one torch thread: world-steps per second. Bar: >= 2x VMAS.

(c) Informational, no peer and no bar: avoid_v0 (6 UAVs) and dogfight_v0 (5v5, red scripted)
    as ParallelEnv W=1 (steps/s) and make_vec W=1024 (world-steps/s), random agent actions.

All runs are in this process, interleaved repeat by repeat so machine load hits them alike;
each figure is the median over repeats of units per CPU-second. Actions are drawn before timing from a pool, so the
timing is the simulator's (resets included where episodes end). mpe2 and VMAS are the
`bench` extra (`pip install -e ".[bench]"`, pinned there): a peer that cannot be imported
fails the benchmark (exit 2) naming it, unless `--no-peers` says to measure ours alone.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# One thread everywhere, before numpy / torch load their thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402  (after the thread settings above)

from fedmarl import sim  # noqa: E402

POOL = 256


def _timed(run, min_seconds: float) -> float:
    """Units per CPU-second of `run(k) -> units`, growing k until one call lasts min_seconds.

    CPU time of this process (one thread), not wall time: other jobs on a shared machine
    then do not count against whichever run they happened to overlap.
    """
    k = 16
    while True:
        t0 = time.process_time()
        units = run(k)
        dt = time.process_time() - t0
        if dt >= min_seconds:
            return units / dt
        k *= 2 if dt < min_seconds / 4 else 1
        k = max(k, int(k * min_seconds / max(dt, 1e-9)))


def bench_sim_parallel(seed: int):
    env = sim.make("encircle_v0", n_defenders=3, n_intruders=1)
    rng = np.random.default_rng(seed)
    pool = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.possible_agents} for _ in range(POOL)]
    env.reset(seed=seed)

    def run(k):
        for i in range(k):
            if not env.agents:
                env.reset()
            env.step(pool[i % POOL])
        return k

    return run


def mpe2_simple_tag():
    """mpe2's simple_tag module: ``simple_tag_v4`` (mpe2 >= 1.2), else ``simple_tag_v3``."""
    try:
        from mpe2 import simple_tag_v4 as tag
    except ImportError:
        from mpe2 import simple_tag_v3 as tag
    return tag


def bench_mpe2(seed: int):
    tag = mpe2_simple_tag()
    env = tag.parallel_env(num_good=1, num_adversaries=3, num_obstacles=2, max_cycles=300, continuous_actions=True)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pool = [
        {a: rng.uniform(0, 1, env.action_space(a).shape).astype(np.float32) for a in env.possible_agents}
        for _ in range(POOL)
    ]

    def run(k):
        for i in range(k):
            if not env.agents:
                env.reset()
            env.step(pool[i % POOL])
        return k

    return run


def bench_sim_vec(seed: int, worlds: int):
    venv = sim.make_vec("encircle_v0", num_worlds=worlds, n_defenders=3, n_intruders=1)
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pool = [rng.uniform(-1, 1, (worlds, venv.n_agents, venv.act_dim)).astype(np.float32) for _ in range(8)]

    def run(k):
        for i in range(k):
            venv.step(pool[i % 8])
        return k * worlds

    return run


def bench_vmas(seed: int, worlds: int):
    import torch

    torch.set_num_threads(1)
    import vmas

    env = vmas.make_env(
        "simple_tag",
        num_envs=worlds,
        device="cpu",
        continuous_actions=True,
        seed=seed,
        num_good_agents=1,
        num_adversaries=3,
    )
    env.reset()
    gen = torch.Generator().manual_seed(seed)
    pool = [[torch.rand(worlds, 2, generator=gen) * 2 - 1 for _ in env.agents] for _ in range(8)]

    def run(k):
        with torch.no_grad():
            for i in range(k):
                env.step(pool[i % 8])
        return k * worlds

    return run


def _random_actions(space, rng, shape):
    """`shape` random actions of `space`: uniform in a Box, the index column for a Discrete one."""
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        return rng.integers(0, space.n, shape).astype(np.float32)
    return rng.uniform(space.low.min(), space.high.max(), shape).astype(np.float32)


def bench_scenario_parallel(name: str, seed: int, **kw):
    env = sim.make(name, **kw)
    rng = np.random.default_rng(seed)
    pool = []
    for _ in range(POOL):
        acts = {}
        for a in env.possible_agents:
            sp = env.action_space(a)
            x = _random_actions(sp, rng, sp.shape or (1,))
            acts[a] = int(x[0]) if not sp.shape else x
        pool.append(acts)
    env.reset(seed=seed)

    def run(k):
        for i in range(k):
            if not env.agents:
                env.reset()
            acts = pool[i % POOL]
            env.step({a: acts[a] for a in env.agents})  # agents shot down leave the dict
        return k

    return run


def bench_scenario_vec(name: str, seed: int, worlds: int, **kw):
    venv = sim.make_vec(name, num_worlds=worlds, **kw)
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    shape = (worlds, venv.n_agents, venv.act_dim)
    pool = [_random_actions(venv.single_action_space, rng, shape) for _ in range(8)]

    def run(k):
        for i in range(k):
            venv.step(pool[i % 8])
        return k * worlds

    return run


EXTRA = {
    "avoid_v0 (6 UAVs)": ("avoid_v0", dict(n_uavs=6)),
    "dogfight_v0 (5v5)": ("dogfight_v0", dict(n_blue=5, n_red=5)),
}
EXTRA_WORLDS = 1024


def informational(seed: int, repeats: int, seconds: float) -> None:
    """(c): the other scenarios' throughput, printed only (no peer, no bar)."""
    print(f"(c) informational, random actions, {repeats} repeats of >= {seconds:.1f} CPU-s")
    runs = {}
    for label, (name, kw) in EXTRA.items():
        runs[f"{label} ParallelEnv W=1"] = (bench_scenario_parallel(name, seed, **kw), "steps/s")
        runs[f"{label} make_vec W={EXTRA_WORLDS}"] = (
            bench_scenario_vec(name, seed, EXTRA_WORLDS, **kw),
            "world-steps/s",
        )
    rates: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeats):
        for k, (run, _) in runs.items():
            rates[k].append(_timed(run, seconds))
    for k, v in rates.items():
        spread = f"[{min(v):,.0f} .. {max(v):,.0f}]"
        print(f"  {k:40s} {float(np.median(v)):14,.0f} {runs[k][1]:14s} {spread}")


class PeerMissing(RuntimeError):
    """A peer of the benchmark cannot be imported."""


def _peer(factory, *args, required: bool = True):
    try:
        return factory(*args)
    except ImportError as exc:
        if required:
            raise PeerMissing(
                f"{factory.__name__}: cannot import the peer ({exc}); install the bench extra "
                f'(pip install -e ".[bench]") or pass --no-peers to measure ours alone'
            ) from None
        print(f"  {factory.__name__}: not installed (--no-peers), no ratio")
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.0, help="minimum duration of one timed run")
    ap.add_argument("--worlds", type=int, default=4096)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--check", action="store_true", help="exit 1 when a bar is missed")
    ap.add_argument(
        "--no-extra", action="store_true", help="skip (c), the informational avoid_v0 / dogfight_v0 figures"
    )
    ap.add_argument("--no-peers", action="store_true", help="measure without a peer that is not installed (no ratio)")
    args = ap.parse_args(argv)

    print(f"numpy {np.__version__}, one thread, W={args.worlds}, {args.repeats} repeats of >= {args.seconds:.1f} CPU-s")
    try:
        mpe2_run = _peer(bench_mpe2, args.seed, required=not args.no_peers)
        vmas_run = _peer(bench_vmas, args.seed, args.worlds, required=not args.no_peers)
    except PeerMissing as exc:
        print(f"bench_sim: error: {exc}", file=sys.stderr)
        return 2
    runs = {
        "sim ParallelEnv W=1": bench_sim_parallel(args.seed),
        "mpe2 simple_tag": mpe2_run,
        f"sim make_vec W={args.worlds}": bench_sim_vec(args.seed, args.worlds),
        f"VMAS simple_tag W={args.worlds}": vmas_run,
    }
    rates: dict[str, list[float]] = {k: [] for k, v in runs.items() if v is not None}
    for _r in range(args.repeats):
        for name in rates:
            rates[name].append(_timed(runs[name], args.seconds))
    med = {k: float(np.median(v)) for k, v in rates.items()}
    unit = {k: ("world-steps/s" if "W=" in k and not k.endswith("W=1") else "steps/s") for k in med}
    for k, v in med.items():
        spread = f"[{min(rates[k]):,.0f} .. {max(rates[k]):,.0f}]"
        print(f"  {k:32s} {v:14,.0f} {unit[k]:14s} {spread}")

    ok = True
    for label, ours, peer, bar in (
        ("(a) ParallelEnv / mpe2", "sim ParallelEnv W=1", "mpe2 simple_tag", 5.0),
        ("(b) make_vec / VMAS", f"sim make_vec W={args.worlds}", f"VMAS simple_tag W={args.worlds}", 2.0),
    ):
        if peer not in med:
            print(f"  {label}: peer not installed, no ratio")
            continue
        ratio = med[ours] / med[peer]
        passed = ratio >= bar
        ok &= passed
        print(f"  {label}: {ratio:6.2f}x  (bar {bar:.0f}x: {'met' if passed else 'MISSED'})")
    if not args.no_extra:
        informational(args.seed, args.repeats, args.seconds)
    return 0 if ok or not args.check else 1


if __name__ == "__main__":
    sys.exit(main())
