"""World-steps per second with learning, in `fedmarl debug` and `fedmarl run`, beside their bounds.

    .venv/bin/python benchmarks/bench_training.py                    # every shipped config
    .venv/bin/python benchmarks/bench_training.py --base /tmp/base   # and an older tree beside it
    .venv/bin/python benchmarks/bench_training.py --cases avoid_4uav+shared,default --ticks 400

For each case (a shipped config, plus ``avoid_4uav+shared``: fed off, ``learner.shared``, the
issue's bar) it prints

* ``debug`` / ``run``: world-steps/s of the real runtime with learning (``summary.json``'s
  steady figure: ticks from the first to the last, per UAV, median over UAVs, times W), for
  ``--ticks`` ticks with ``learner.learning_starts`` lowered to one batch, so that nearly every
  tick learns (the learning itself is as shipped);
* ``sim``: the vectorized simulator alone (``fedmarl.sim.make_vec`` at the same W, random actions);
* ``learn``: the learners alone, per tick as the runtime feeds them (each learner gets one
  W-row batch per agent that feeds it, then one ``update()``), over every learner of the swarm;
  an on-policy learner is timed over at least one whole rollout and its update, so that the
  update's cost is spread over the ticks that fill it;
* ``bound``: world-steps/s if a tick cost nothing but the simulator's step and those updates
  (``1 / (1/sim + 1/learn)``, one CPU); ``ratio`` is the runtime's figure over it;
* ``ws/CPU-s`` (debug): world-steps per CPU second of the swarm's process, which a machine
  busy with other jobs disturbs much less than the wall-clock figure; ``ratio (CPU)`` is it
  over the bound. The bounds are timed in CPU seconds of this process (one thread: the same
  as wall seconds on a quiet machine), so they hold on a busy one too.

With ``--base DIR`` every runtime figure is measured for that tree too, with the interpreter
of its own virtualenv (``DIR/.venv/bin/python``, in which DIR is installed: ``python -m venv
DIR/.venv && DIR/.venv/bin/pip install -e DIR``), the two interleaved repeat by repeat so that a busy machine slows both alike; ``x base`` is
the ratio of the medians. The machine this was written on has 2 CPUs shared with other jobs:
read the ratios, not the absolute figures.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SHARED = "avoid_4uav+shared"
EXTRA = {SHARED: ("avoid_4uav", ["fed.enabled=false", "learner.shared=true"], ("debug",))}


def shipped() -> list[str]:
    return sorted(p.stem for p in (ROOT / "fedmarl" / "configs").glob("*.toml"))


def case_config(case: str) -> tuple[str, list[str], tuple[str, ...]]:
    """(config name, overrides, modes it runs in)."""
    if case in EXTRA:
        return EXTRA[case]
    if case.endswith(".toml"):  # a config file (e.g. benchmarks/configs/default_at_issue19.toml)
        return str(Path(case).resolve()), [], ("debug", "run")
    return case, [], ("debug", "run")


def plan_of(cfg_name: str, sets: list[str]):
    from fedmarl.coordinator.plan import plan_from_config

    from fedmarl.config import load_config

    return plan_from_config(load_config(cfg_name, sets), None, "debug")


def warm_sets(plan) -> list[str]:
    """Lower ``learning_starts`` to one batch (where the learner has both) so the ticks learn."""
    try:
        from fedmarl.agents.learners import learner_config_cls

        cls = learner_config_cls(plan.config.learner.algo)
    except (KeyError, ValueError):
        return []
    fields = getattr(cls, "__dataclass_fields__", {})
    if "learning_starts" in fields and "batch_size" in fields:
        batch = plan.learner_params.get("batch_size", fields["batch_size"].default)
        return [f"learner.learning_starts={int(batch)}"]
    return []


def ticks_for(plan, ticks: int) -> int:
    """``ticks``, or for an on-policy learner (``ON_POLICY``: it learns once per rollout) enough
    ticks to fill one rollout and take its update, as the learner bound does."""
    from collections import Counter

    from fedmarl.agents.learners import learner_config_cls

    try:
        cls = learner_config_cls(plan.config.learner.algo)
    except (KeyError, ValueError):
        return ticks
    if not getattr(cls, "ON_POLICY", False) or not _has(plan, "buffer_size"):
        return ticks
    size = int(plan.learner_params.get("buffer_size", cls.__dataclass_fields__["buffer_size"].default))
    sc, W = plan.scenario, plan.config.scenario.worlds
    team_sizes = Counter(sc.teams[sc.entity_index(u)] for u in plan.learning)  # a shared learner's feeders
    streams = W * (max(team_sizes.values(), default=1) if plan.shared else 1)
    return max(ticks, -(-size // streams) + 20)


# --------------------------------------------------------------------------- the runtime

# `fedmarl` itself, with the CPU time of the debug scheduler (`fedmarl.coordinator.debug.drive`: every
# tick, after the agents and learners are built) written beside the summary: on a machine
# shared with other jobs, CPU seconds per world-step move much less than wall seconds do.
DRIVER = r"""
import json, sys, time
import fedmarl.coordinator.debug as D
_drive = D.drive
def drive(coord, agents, *a, **k):
    t0 = time.process_time()
    try:
        return _drive(coord, agents, *a, **k)
    finally:
        out = sys.argv[sys.argv.index("--out") + 1]
        open(out + "/bench_cpu.json", "w").write(json.dumps({"cpu_s": time.process_time() - t0}))
D.drive = drive
from fedmarl.cli import main
sys.exit(main(sys.argv[1:]))
"""


def python_of(tree: Path) -> str:
    """The interpreter that imports ``tree``'s fedmarl: this one for this tree, else the tree's
    own ``.venv`` (where it is installed)."""
    if tree.resolve() == ROOT:
        return sys.executable
    py = tree / ".venv" / "bin" / "python"
    if not py.is_file():
        raise SystemExit(
            f"--base {tree}: no {py}; make one with fedmarl installed from that tree: "
            f"python -m venv {tree}/.venv && {tree}/.venv/bin/pip install -e {tree}"
        )
    return str(py)


def runtime_ws(tree: Path, mode: str, cfg_name: str, sets: list[str], ticks: int, timeout: float):
    """``(steady world-steps/s, world-steps per CPU second or None)`` of one `fedmarl MODE` run
    of ``tree``; None when it failed. The CPU figure is for debug only (one process)."""
    with tempfile.TemporaryDirectory(prefix="bench_training_") as d:
        out = Path(d) / "run"
        cmd = [
            python_of(tree),
            "-c",
            DRIVER,
            mode,
            cfg_name,
            "--out",
            str(out),
            "--quiet",
            "--set",
            f"run.max_ticks={ticks}",
            "--set",
            "run.episodes=1000000",
            "--set",
            "run.name=bench",
        ]
        for s in sets:
            cmd += ["--set", s]
        env = dict(os.environ)
        try:
            p = subprocess.run(cmd, cwd=str(tree), env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            print(f"    {mode} {cfg_name} ({tree}): timed out after {timeout:.0f} s", file=sys.stderr)
            return None
        summary = out / "summary.json"
        if p.returncode != 0 or not summary.is_file():
            tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
            print(f"    {mode} {cfg_name} ({tree}): failed ({p.returncode}): {' | '.join(tail)}", file=sys.stderr)
            return None
        summ = json.loads(summary.read_text())
        cpu = out / "bench_cpu.json"
        per_cpu = summ["world_steps"] / json.loads(cpu.read_text())["cpu_s"] if cpu.is_file() else None
        return summ.get("steady_world_steps_per_s"), per_cpu


# --------------------------------------------------------------------------- the bounds


def sim_ws(plan, seconds: float) -> float:
    """World-steps/s of ``fedmarl.sim.make_vec`` at the run's W under uniform random actions."""
    from fedmarl import sim

    cfg = plan.config
    venv = sim.make_vec(cfg.scenario.name, num_worlds=cfg.scenario.worlds, **dict(cfg.scenario.params))
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    space = venv.single_action_space
    W, n, a = venv.num_worlds, venv.n_agents, venv.act_dim

    def actions():
        if hasattr(space, "n"):
            return rng.integers(0, space.n, size=(W, n, a)).astype(np.float32)
        if hasattr(space, "nvec"):
            return (rng.random((W, n, a)) * np.asarray(space.nvec)).astype(np.int64).astype(np.float32)
        return rng.uniform(-1.0, 1.0, (W, n, a)).astype(np.float32)

    for _ in range(20):
        venv.step(actions())
    steps, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        for _ in range(20):
            venv.step(actions())
        steps += 20
    return steps * W / (time.process_time() - t0)


def _transition(rng, learner, W: int, act_space):
    from fedmarl.agents.learners import Transition

    n, od, sd = learner.n_agents, learner.obs_dim, max(learner.state_dim, 1)
    if hasattr(act_space, "n"):
        act = rng.integers(0, act_space.n, (W, 1)).astype(np.float32)
    elif hasattr(act_space, "nvec"):
        act = (rng.random((W, len(act_space.nvec))) * np.asarray(act_space.nvec)).astype(np.int64).astype(np.float32)
    else:
        act = rng.uniform(-1, 1, (W,) + act_space.shape).astype(np.float32)
    ja = np.repeat(act[:, None], n, axis=1)
    return Transition(
        obs=rng.uniform(-1, 1, (W, od)).astype(np.float32),
        action=act,
        reward=rng.normal(size=W).astype(np.float32),
        next_obs=rng.uniform(-1, 1, (W, od)).astype(np.float32),
        terminated=rng.random(W) < 0.005,
        truncated=np.zeros(W, bool),
        state=rng.uniform(-1, 1, (W, sd)).astype(np.float32)[:, : learner.state_dim] if learner.state_dim else None,
        joint_action=ja,
        next_state=rng.uniform(-1, 1, (W, sd)).astype(np.float32)[:, : learner.state_dim]
        if learner.state_dim
        else None,
        next_joint_obs=rng.uniform(-1, 1, (W, n, od)).astype(np.float32),
    )


def learn_ws(plan, seconds: float) -> float | None:
    """World-steps/s if a tick were nothing but feeding and updating every learner of the swarm."""
    if plan.config.learner.algo == "random" or not plan.learning:
        return None
    import dataclasses

    from fedmarl.coordinator.build import build_learner

    W = plan.config.scenario.worlds
    sc = plan.scenario
    # Who trains, and how many agents feed each learner per tick.
    if plan.shared:
        teams: dict[str, list[str]] = {}
        for u in plan.learning:
            teams.setdefault(sc.teams[sc.entity_index(u)], []).append(u)
        trainers = [(members[0], len(members)) for members in teams.values()]
    else:
        trainers = [(u, 1) for u in plan.learning]
    rng = np.random.default_rng(0)
    total = 0.0
    built = {}
    for uav, feeds in trainers:
        key = (sc.teams[sc.entity_index(uav)], feeds)
        if key in built:  # teammates have the same networks and batch: time one, count each
            total += built[key]
            continue
        p = dataclasses.replace(
            plan,
            learner_params={**plan.learner_params, **({"learning_starts": 1} if _has(plan, "learning_starts") else {})},
        )
        learner = build_learner(p, uav)
        space = sc.action_space(sc.entity_index(uav))
        batches = [[_transition(rng, learner, W, space) for _ in range(feeds)] for _ in range(8)]

        if feeds > 1 and hasattr(learner, "feed_streams"):
            learner.feed_streams(list(range(feeds)))  # a team's step is all its members' batches

        def tick(i) -> bool:
            for s, b in enumerate(batches[i % 8]):
                learner.observe(dataclasses.replace(b, stream=s))
            return bool(learner.update())

        for i in range(10):
            tick(i)
        # Until `seconds` have passed and an update was taken in the window: an on-policy
        # learner updates once per rollout, so its window spans a whole one.
        n, learned, t0 = 0, False, time.process_time()
        while time.process_time() - t0 < seconds or not learned:
            learned = tick(n) or learned
            n += 1
        built[key] = (time.process_time() - t0) / n
        total += built[key]
    return W / total


def _has(plan, name: str) -> bool:
    from fedmarl.agents.learners import learner_config_cls

    return name in getattr(learner_config_cls(plan.config.learner.algo), "__dataclass_fields__", {})


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--cases",
        default=",".join(shipped() + [SHARED]),
        help=f"comma-separated shipped config names, {SHARED} and/or config file paths (*.toml; default: all shipped)",
    )
    ap.add_argument("--modes", default="debug,run")
    ap.add_argument("--ticks", type=int, default=300, help="ticks per runtime measurement")
    ap.add_argument("--repeats", type=int, default=1, help="runtime measurements per tree (median)")
    ap.add_argument(
        "--base", type=Path, help="another tree (e.g. a `git worktree` of an older commit) to measure beside"
    )
    ap.add_argument("--bound-seconds", type=float, default=2.0, help="seconds for each bound measurement")
    ap.add_argument("--no-bounds", action="store_true", help="skip the sim and learner bounds")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds before a runtime run is given up")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    trees = [("now", ROOT)] + ([("base", args.base.resolve())] if args.base else [])
    modes = [m for m in args.modes.split(",") if m]
    rows = []
    for case in [c for c in args.cases.split(",") if c]:
        cfg_name, sets, case_modes = case_config(case)
        plan = plan_of(cfg_name, sets)
        sets = sets + warm_sets(plan)
        bound = s_ws = l_ws = None
        if not args.no_bounds:
            s_ws = sim_ws(plan, args.bound_seconds)
            l_ws = learn_ws(plan, args.bound_seconds)
            bound = 1.0 / (1.0 / s_ws + (1.0 / l_ws if l_ws else 0.0))
            print(f"{case:<22} bounds (CPU) sim {_num(s_ws)}  learn {_num(l_ws)}  bound {_num(bound)}", flush=True)
        ticks = ticks_for(plan, args.ticks)
        for mode in modes:
            if mode not in case_modes:
                continue
            got: dict[str, list[float]] = {name: [] for name, _ in trees}
            cpu: dict[str, list[float]] = {name: [] for name, _ in trees}
            for _ in range(args.repeats):
                for name, tree in trees:
                    v = runtime_ws(tree, mode, cfg_name, sets, ticks, args.timeout)
                    if v is not None:
                        got[name].append(v[0])
                        if v[1] is not None:
                            cpu[name].append(v[1])
            med = {name: statistics.median(v) if v else None for name, v in got.items()}
            med_cpu = {name: statistics.median(v) if v else None for name, v in cpu.items()}
            row = {
                "case": case,
                "mode": mode,
                "W": plan.config.scenario.worlds,
                "sim": s_ws,
                "learn": l_ws,
                "bound": bound,
                **{f"ws_{k}": v for k, v in med.items()},
                **{f"cpu_{k}": v for k, v in med_cpu.items()},
                "runs": got,
                "runs_cpu": cpu,
            }
            rows.append(row)
            print(_fmt(row, [n for n, _ in trees]), flush=True)
    print()
    print(_table(rows, [n for n, _ in trees]))
    return 0


def _num(v, nd=0) -> str:
    return "—" if v is None else f"{v:,.{nd}f}"


def _fmt(r, names) -> str:
    parts = [f"{r['case']:<22} {r['mode']:<5} W={r['W']:<3}"]
    for n in names:
        parts.append(f"{n} {_num(r.get('ws_' + n))} (per CPU-s {_num(r.get('cpu_' + n))})")
    parts.append(f"sim {_num(r['sim'])} learn {_num(r['learn'])} bound {_num(r['bound'])}")
    return "  ".join(parts)


def _table(rows, names) -> str:
    head = ["case", "mode", "W"] + [f"{n} ws/s" for n in names]
    if "base" in names:
        head.append("x base")
    head += [f"{n} ws/CPU-s" for n in names]
    if "base" in names:
        head.append("x base (CPU)")
    head += ["sim alone", "learn alone", "bound", "ratio (now)", "ratio (CPU)"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["case"], r["mode"], str(r["W"])] + [_num(r.get("ws_" + n)) for n in names]
        if "base" in names:
            a, b = r.get("ws_now"), r.get("ws_base")
            cells.append(f"{a / b:.2f}x" if a and b else "—")
        cells += [_num(r.get("cpu_" + n)) for n in names]
        if "base" in names:
            a, b = r.get("cpu_now"), r.get("cpu_base")
            cells.append(f"{a / b:.2f}x" if a and b else "—")
        ratio = r["ws_now"] / r["bound"] if r.get("ws_now") and r.get("bound") else None
        ratio_cpu = r["cpu_now"] / r["bound"] if r.get("cpu_now") and r.get("bound") else None
        cells += [_num(r["sim"]), _num(r["learn"]), _num(r["bound"])]
        cells += ["—" if x is None else f"{x:.0%}" for x in (ratio, ratio_cpu)]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
