"""`fedmarl sweep`: a grid of configs × seeds, one run directory per cell, then a results table.

    fedmarl sweep [CONFIG] --grid KEY=V1,V2,... [--grid ...] [--seeds 0,1,2] [--mode run|debug]
                  [--jobs J] [--last K] [--out DIR] [--set k=v ...]
    fedmarl sweep --eval RUN_DIR|CHECKPOINT [--episodes N] [--policy uav|global] --grid ... [...]

With ``--eval`` (eval mode) nothing is trained: every cell is one ``fedmarl eval SOURCE --set
<cell> --seed S --episodes N --out <cell>/eval`` of the same trained policy, the seeds are the
evaluation seeds (default: the run's seed + 1000, 1001, 1002, as ``fedmarl eval``), the metrics
are over all N evaluated episodes (from ``<cell>/eval/episodes.csv``) and there are no learning
curves. The default directory is then ``<run>/eval/sweep-<digest>``.

Layout of the sweep directory (default ``<run.out>/sweep-<run.name>-<digest>`` of CONFIG, --set,
--mode and the grid's keys, so the same command — or one with more values or seeds — finds it):

    sweep.json                 the manifest: base config, --set, grid, seeds, mode, cells
    <k1=v1__k2=v2__seed=S>/    one run directory per cell, with cell.log (the cell's output)
                               and cell.json (its overrides and every attempt)
    cells.csv                  one row per finished cell: its metrics over the last K episodes
                               (training: and its federation rounds, from rounds.csv)
    results.csv, results.md    mean and 95 % CI over seeds per grid point
    plots/<metric>_vs_<key>.png, plots/curves/<grid point>.png

Every value is passed to the cell as ``--set KEY=VALUE``, so it parses exactly as ``--set``
does; values split at commas outside brackets and quotes (``--grid 'fed.params=["actor"],
["actor","critic"]'``). Every cell's config is validated before anything runs.

Each cell runs as a subprocess (``python -m fedmarl run|debug ...``), so one crashing
cell does not stop the sweep. On a rerun a cell whose ``summary.json`` says ``completed`` is
skipped; a half-finished run-mode cell with a checkpoint is resumed (``fedmarl run --resume``,
no row written twice), any other half-finished cell is restarted from scratch (its log kept).
``--jobs`` is capped at cores ÷ processes per cell (one for debug and eval, one per UAV for run).
Run-mode cells running side by side each get CPUs of their own (Linux): their launchers pin
their UAV processes within them (``run.pin_cpus``), instead of every cell piling on CPU 0.

Override order: a cell's ``--set`` list is the base ``--set`` items, then its grid values, a
table key before its sub-keys (``faults.team=degraded`` before ``faults.team.latency_ms=100``,
whatever the order of the ``--grid`` flags), then the base items under a grid key — so a
preset on the grid never wipes the knobs given beside it. Before anything runs, a fault knob
the link model does not read in any cell fails (``ge_p`` without ``loss=gilbert_elliott``:
:func:`inert`), and one unread in some cells, or two grid points that resolve to the same
config, are reported.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from fedmarl.agents.process import can_pin, cores, cpu_sets
from fedmarl.coordinator.experiments import evaluate, stats
from fedmarl.coordinator.experiments.grid import (
    EVAL_DIR,
    Cell,
    EvalSpec,
    Sweep,
    cell_overrides,
    cell_status,
    key_of,
    make_cells,
    parse_grid,
    parse_seeds,
    point_name,
    read_json,
)
from fedmarl.coordinator.experiments.tables import write_results
from fedmarl.coordinator.plan import check_loggers, plan_from_config
from fedmarl.coordinator.policy_sources import resolve_source
from fedmarl.coordinator.progress import Bar, hms

from fedmarl import config as fconfig
from fedmarl.config import ConfigError
from fedmarl.rundir import RunDir

MANIFEST = "sweep.json"
CELL_LOG = "cell.log"
CELL_JSON = "cell.json"


# --------------------------------------------------------------------------- the sweep


def _config_arg(source: str | None) -> str | None:
    if source is None:
        return None
    p = Path(source)
    if p.is_file() or source.endswith(".toml") or "/" in source:
        return str(p.resolve())
    return source


def _blame(exc: ConfigError, keys) -> ConfigError:
    """Name the --grid key a config error comes from."""
    for k in keys:
        if exc.path and (k == exc.path or k.startswith(exc.path + ".") or exc.path.startswith(k + ".")):
            return ConfigError(f"--grid {k}", str(exc))
    return exc


def _check_modes(config, mode, last, eval_source, episodes, policy, sample=False) -> str:
    """The sweep's mode (``debug``, ``run`` or ``eval``), refusing flags of the other kind."""
    if eval_source is None:
        for flag, v in (("--episodes", episodes), ("--policy", policy), ("--sample", sample or None)):
            if v is not None:
                raise ConfigError(flag, "only with --eval RUN_DIR|CHECKPOINT (it sets what each cell evaluates)")
        mode = mode or "debug"
        if mode not in ("run", "debug"):
            raise ConfigError("--mode", f"expected 'run' or 'debug', got {mode!r}")
        return mode
    if config is not None:
        raise ConfigError(
            "--eval", f"evaluates with the trained run's config.toml; drop CONFIG ({config!r}) and change it with --set"
        )
    if mode not in (None, "debug"):
        raise ConfigError("--mode", "an evaluation runs in the debug runtime; drop --mode with --eval")
    if last is not None:
        raise ConfigError("--last", "with --eval the metrics are over all the evaluated episodes (--episodes)")
    if episodes is not None and episodes < 1:
        raise ConfigError("--episodes", f"expected at least 1, got {episodes}")
    if policy not in (None, "uav", "global"):
        raise ConfigError("--policy", f"expected 'uav' or 'global', got {policy!r}")
    return "eval"


LINK_CLASSES = ("team", "sense", "fed")


def inert(cfg, key: str) -> str | None:
    """Why the fault knob ``key`` (``faults.<class>.<knob>``) does nothing in ``cfg``, or None.

    The link model (``fedmarl.faults``) reads ``ge_*`` only with ``loss = "gilbert_elliott"``,
    ``loss_p`` only with ``"bernoulli"``, a blackout's duration and offset only with a period,
    and ``jitter_dist`` only with some jitter: a grid over such a knob would run identical cells.
    """
    parts = key.split(".")
    if len(parts) != 3 or parts[0] != "faults" or parts[1] not in LINK_CLASSES:
        return None
    cls, knob = parts[1], parts[2]
    lf = getattr(cfg.faults, cls)
    if knob in ("ge_p", "ge_r", "ge_k", "ge_h") and lf.loss != "gilbert_elliott":
        return (
            f"faults.{cls}.loss is {lf.loss!r}, so the Gilbert–Elliott knobs do nothing; add "
            f"--set faults.{cls}.loss=gilbert_elliott (or a preset that uses it: degraded, contested)"
        )
    if knob == "loss_p" and lf.loss != "bernoulli":
        src = f" (preset {lf.preset!r})" if lf.preset != "perfect" else ""
        return f"faults.{cls}.loss is {lf.loss!r}{src}, so loss_p does nothing; add --set faults.{cls}.loss=bernoulli"
    if knob in ("blackout_duration_s", "blackout_offset_s") and lf.blackout_every_s == 0:
        return f"faults.{cls}.blackout_every_s is 0 (no periodic blackouts); add e.g. --set faults.{cls}.blackout_every_s=30"
    if knob == "blackout_every_s" and lf.blackout_duration_s == 0:
        return f"faults.{cls}.blackout_duration_s is 0 (blackouts of no length); add e.g. --set faults.{cls}.blackout_duration_s=5"
    if knob == "jitter_dist" and lf.jitter_ms == 0:
        return f"faults.{cls}.jitter_ms is 0; add e.g. --set faults.{cls}.jitter_ms=20"
    return None


def _warn_same(configs: dict[str, list[dict]], say) -> None:
    """Say which grid points resolve to one config: some grid key does nothing there."""
    for same in configs.values():
        if len(same) < 2:
            continue
        keys = [k for k in same[0] if len({p[k] for p in same}) > 1]
        say(
            f"sweep: warning: grid points {', '.join(point_name(p) for p in same[:4])}"
            f"{' …' if len(same) > 4 else ''} resolve to the same config: --grid {', '.join(keys)} has no effect "
            "there (does it need another key? e.g. ge_* apply only with faults.<class>.loss=gilbert_elliott)"
        )


def plan_sweep(
    config: str | None,
    grid_items,
    seeds: str | None = None,
    mode: str | None = None,
    jobs: int = 1,
    out: str | None = None,
    sets=(),
    last=None,
    say=print,
    eval_source=None,
    episodes: int | None = None,
    policy: str | None = None,
    sample: bool = False,
) -> Sweep:
    """Parse and validate everything (every cell's config); create nothing yet. ``eval_source``
    (RUN_DIR|CHECKPOINT) makes it an eval sweep of that policy (``sample``: its actions drawn)."""
    mode = _check_modes(config, mode, last, eval_source, episodes, policy, sample)
    if jobs < 1:
        raise ConfigError("--jobs", f"expected at least 1, got {jobs}")
    try:
        last_v = stats.parse_last("0.2" if last is None else last)
    except ValueError as exc:
        raise ConfigError("--last", str(exc)) from None
    grid = parse_grid(grid_items)
    sets = list(sets)
    if any(key_of(s) == "run.seed" for s in sets):
        raise ConfigError("--set run.seed", "use --seeds for seeds")
    ev, fixed, plan_mode = None, [], mode
    if mode == "eval":
        src = resolve_source(eval_source)
        ev = EvalSpec(
            str(src.path), evaluate.DEFAULT_EPISODES if episodes is None else int(episodes), policy or "uav", sample
        )
        cfg_arg = str(src.run_dir / "config.toml")  # the trained run's config, as `fedmarl eval` reads it
        fixed, plan_mode = ["fed.enabled=false"], "debug"  # what evaluate.eval_sets adds
    else:
        cfg_arg = _config_arg(config)
    base = fconfig.load_config(cfg_arg, sets + fixed)  # a bad base --set is not the grid's fault
    base_plan = plan_from_config(base, None, plan_mode)
    if seeds is None:
        first = base.run.seed + evaluate.EVAL_SEED_OFFSET if ev else 0  # eval: not the training episodes
        seeds = ",".join(str(first + i) for i in range(3))
    seed_list = parse_seeds(seeds)
    keys = list(grid)
    outcome: list[str] = list(base_plan.scenario.outcome_keys)
    procs = 1
    resolved: dict[str, list[dict]] = {}
    inert_at: dict[str, list[tuple[dict, str]]] = {k: [] for k in keys}
    n_points = 0
    for combo in itertools.product(*[grid[k] for k in keys]):
        params = dict(zip(keys, combo))
        try:
            cfg = fconfig.load_config(cfg_arg, cell_overrides(sets, params) + fixed)
            plan = plan_from_config(cfg, None, plan_mode)
            if mode != "eval":  # (a training cell opens its loggers; an evaluation none)
                check_loggers(cfg)
        except ConfigError as exc:
            raise _blame(exc, keys) from None
        outcome += [k for k in plan.scenario.outcome_keys if k not in outcome]
        procs = max(procs, len(plan.entities) if mode == "run" else 1)
        resolved.setdefault(fconfig.dump_toml(cfg), []).append(params)
        n_points += 1
        for k in keys:
            why = inert(cfg, k)
            if why:
                inert_at[k].append((params, why))
    for k, where in inert_at.items():  # a knob that does nothing in every cell is a mistake
        if where and len(where) == n_points:
            raise ConfigError(f"--grid {k}", f"has no effect in any cell: {where[0][1]}")
        if where:
            others = sorted({f"{o}={p[o]}" for p, _ in where for o in keys if o != k})
            say(
                f"sweep: warning: --grid {k} has no effect in {len(where)} of {n_points} grid points"
                + (f" (those with {', '.join(others[:6])})" if others else "")
                + f": {where[0][1]}"
            )
    _warn_same(resolved, say)
    if out:
        root = Path(out)
    elif ev:
        digest = hashlib.sha256(json.dumps([ev.doc(), sets, sorted(grid)]).encode()).hexdigest()[:8]
        root = src.run_dir / "eval" / f"sweep-{digest}"
    else:
        # Not the values nor the seeds: adding some later reuses the finished cells.
        digest = hashlib.sha256(json.dumps([cfg_arg, sets, mode, sorted(grid)]).encode()).hexdigest()[:8]
        root = Path(base.run.out) / f"sweep-{base.run.name}-{digest}"
    n = cores()
    cap = max(1, n // procs)
    if jobs > cap:
        what = {
            "run": f"a run-mode cell runs {procs} processes",
            "debug": "a debug cell is one process",
            "eval": "an eval cell is one process",
        }[mode]
        say(f"sweep: --jobs {jobs} would oversubscribe {n} cores ({what}); running {cap} at a time")
        jobs = cap
    cells = make_cells(grid, seed_list, root)
    return Sweep(None if ev else cfg_arg, sets, grid, seed_list, mode, root, cells, jobs, procs, last_v, outcome, ev)


def _resumable(cell: Cell, mode: str) -> bool:
    if mode != "run":
        return False  # a debug run has no --resume; it restarts
    meta = read_json(cell.dir / CELL_JSON) or {}
    attempts = meta.get("attempts", [])
    if attempts and attempts[-1].get("action") == "resume" and attempts[-1].get("status") != "completed":
        return False  # resuming failed once: start over
    ck = cell.dir / "checkpoints"
    return (ck / "latest.json").is_file() or (ck / "agents").is_dir()


def _restart_clean(cell: Cell) -> None:
    """Remove a half-finished run, keeping its log (appended to by the next attempt)."""
    for p in cell.dir.iterdir():
        if p.name in (CELL_LOG, CELL_JSON):
            continue
        shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()


def command(sw: Sweep, cell: Cell, resume: bool) -> list[str]:
    cli = [sys.executable, "-m", "fedmarl"]
    sets = cell_overrides(sw.sets, cell.params)
    if sw.eval is not None:
        cmd = (
            cli
            + [
                "eval",
                sw.eval.source,
                "--episodes",
                str(sw.eval.episodes),
                "--seed",
                str(cell.seed),
                "--policy",
                sw.eval.policy,
            ]
            + (["--sample"] if sw.eval.sample else [])
        )
        for s in sets:
            cmd += ["--set", s]
        return cmd + ["--out", str(cell.dir / EVAL_DIR)]
    if resume:
        return cli + ["run", "--resume", str(cell.dir), "--quiet"]
    cmd = cli + [sw.mode] + ([sw.config] if sw.config else [])
    for s in sets + [f"run.seed={cell.seed}"]:
        cmd += ["--set", s]
    return cmd + ["--out", str(cell.dir), "--quiet"]


def _check_manifest(sw: Sweep) -> None:
    old = read_json(sw.root / MANIFEST)
    if old is None:
        return
    for k, mine in (
        ("config", sw.config),
        ("sets", sw.sets),
        ("mode", sw.mode),
        ("eval", sw.eval.doc() if sw.eval else None),
    ):
        if old.get(k) != mine:
            raise ConfigError(
                "--out", f"{sw.root} holds a sweep with {k} = {old.get(k)!r}, not {mine!r}; choose another --out"
            )


def write_manifest(sw: Sweep, status: dict[str, str]) -> None:
    doc = {
        "format": "fedmarl.sweep",
        "version": 1,
        "config": sw.config,
        "sets": sw.sets,
        "grid": sw.grid,
        "seeds": sw.seeds,
        "mode": sw.mode,
        "eval": sw.eval.doc() if sw.eval else None,
        "last": None if sw.eval else sw.last,
        "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "cells": [
            {
                "name": c.name,
                "dir": c.name,
                "params": c.params,
                "seed": c.seed,
                "overrides": c.sets,
                "status": status.get(c.name, "new"),
            }
            for c in sw.cells
        ],
    }
    RunDir(sw.root).write_json_atomic(MANIFEST, doc)


@dataclass
class _Running:
    cell: Cell
    proc: subprocess.Popen
    action: str
    t0: float
    log: object
    slot: int = 0  # which of the sweep's CPU slots it runs on


def cpu_slots(sw: Sweep) -> list[tuple[int, ...]] | None:
    """Disjoint CPUs for each of ``sw.jobs`` run-mode cells at once (``None``: leave placement
    to the cells). The cap on ``--jobs`` makes ``jobs`` × processes fit in the cores."""
    if sw.mode != "run" or sw.jobs < 2 or not can_pin():
        return None
    return cpu_sets(sw.jobs, sw.procs_per_cell, sorted(os.sched_getaffinity(0)))


def _record_attempt(cell: Cell, action: str, rc: int, wall: float, status: str, cmd: list[str]) -> None:
    meta = read_json(cell.dir / CELL_JSON) or {
        "name": cell.name,
        "params": cell.params,
        "seed": cell.seed,
        "overrides": cell.sets,
        "attempts": [],
    }
    meta["attempts"].append(
        {
            "action": action,
            "exit": rc,
            "status": status,
            "wall_s": round(wall, 3),
            "command": cmd,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
    )
    RunDir(cell.dir).write_json_atomic(CELL_JSON, meta)


def run_sweep(sw: Sweep, say=print, quiet: bool = False) -> int:
    """Run every unfinished cell (``sw.jobs`` at a time), then write the results. Exit code:
    0 when every cell completed, 1 when some failed, 130 when interrupted. Its progress (a bar
    over the cells on a terminal, a line per cell started and finished) goes to ``say``, none
    of it with ``quiet``; the results' line and the failures always."""

    sw.root.mkdir(parents=True, exist_ok=True)
    _check_manifest(sw)
    status = {c.name: cell_status(c, sw.eval) for c in sw.cells}
    for c in sw.cells:  # a cell dir of another config (same name, other base) must not be reused
        meta = read_json(c.dir / CELL_JSON)
        if meta is not None and meta.get("overrides") != c.sets:
            raise ConfigError("--out", f"{c.dir} was made with overrides {meta.get('overrides')}, not {c.sets}")
    write_manifest(sw, status)
    todo = [c for c in sw.cells if status[c.name] != "completed"]
    bar = Bar(len(todo), "cell", desc="sweep", enabled=not quiet, say=say)
    tell = bar.say
    tell(
        f"sweep: {len(sw.cells)} cells in {sw.root} ({len(sw.cells) - len(todo)} done before, {len(todo)} to run; "
        f"mode {sw.mode}, {sw.jobs} at a time)"
    )
    t_start = time.monotonic()
    interrupted = []
    old = signal.signal(signal.SIGINT, lambda *a: interrupted.append(1))
    running: list[_Running] = []
    slots = cpu_slots(sw)
    queue = list(todo)
    finished = 0
    failed = []
    try:
        while queue or running:
            if interrupted:
                break
            while queue and len(running) < sw.jobs:
                c = queue.pop(0)
                c.dir.mkdir(parents=True, exist_ok=True)
                resume = status[c.name] != "new" and _resumable(c, sw.mode)
                if status[c.name] != "new" and not resume:
                    _restart_clean(c)
                action = "resume" if resume else ("restart" if status[c.name] != "new" else "start")
                cmd = command(sw, c, resume)
                log = open(c.dir / CELL_LOG, "ab")
                log.write(f"\n=== {action} {time.strftime('%Y-%m-%dT%H:%M:%S')}: {' '.join(cmd)}\n".encode())
                log.flush()
                slot = min(set(range(sw.jobs)) - {r.slot for r in running})
                # preexec_fn is safe here: the sweep process runs no threads of its own.
                pin = (lambda cpus=slots[slot]: os.sched_setaffinity(0, cpus)) if slots else None
                proc = subprocess.Popen(
                    cmd,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                    env={**os.environ, "PYTHONUNBUFFERED": "1"},
                    preexec_fn=pin,
                )
                running.append(_Running(c, proc, action, time.monotonic(), log, slot))
                tell(f"sweep: {action} {c.name}")
            time.sleep(0.05)
            for r in list(running):
                rc = r.proc.poll()
                if rc is None:
                    continue
                running.remove(r)
                r.log.close()
                wall = time.monotonic() - r.t0
                st = cell_status(r.cell, sw.eval)
                status[r.cell.name] = st
                _record_attempt(r.cell, r.action, rc, wall, st, r.proc.args)
                finished += 1
                head = f"sweep: [{finished}/{len(todo)}] {r.cell.name}"
                left = len(todo) - finished
                eta = f"; ETA {hms((time.monotonic() - t_start) / finished * left)}" if left else ""
                if st == "completed":
                    s = _brief(sw, r.cell)
                    tell(
                        f"{head}: completed in {wall:.1f}s, {s.get('episodes', '?')} episodes, "
                        f"success {s['success_rate']:.3f}, return {s['mean_return']:.2f}"
                        + (f", {s['rounds']} rounds" if "rounds" in s else "")
                        + eta
                    )
                else:
                    failed.append(r.cell)
                    msg = f"{head}: {st} (exit {rc}) after {wall:.1f}s; see {r.cell.dir / CELL_LOG}"
                    tell(msg, always=True)
                bar.update(1, postfix=f"{len(failed)} failed" if failed else None)
                write_manifest(sw, status)
    finally:
        bar.close()
        signal.signal(signal.SIGINT, old)
        if running:
            _stop(running, say)
            for r in running:
                status[r.cell.name] = cell_status(r.cell, sw.eval)
                _record_attempt(
                    r.cell, r.action, r.proc.returncode, time.monotonic() - r.t0, status[r.cell.name], r.proc.args
                )
            write_manifest(sw, status)
    if interrupted:
        say(f"sweep: interrupted; rerun the same command (or --out {sw.root}) to continue")
        return 130
    res = write_results(sw)
    say(f"sweep: results in {res['csv']} and {res['md']}; {len(res['plots'])} plots in {sw.root / 'plots'}")
    if failed:
        say(f"sweep: {len(failed)} cells did not complete: " + ", ".join(c.name for c in failed))
        return 1
    return 0


def _brief(sw: Sweep, cell: Cell) -> dict:
    """A finished cell's progress figures (summary.json, or eval.json's metrics)."""
    if sw.eval is not None:
        s = (read_json(cell.dir / EVAL_DIR / "eval.json") or {}).get("metrics", {})
    else:
        s = read_json(cell.dir / "summary.json") or {}
    out = {k: v for k, v in s.items() if k in ("episodes", "rounds")}
    for k in ("success_rate", "mean_return"):
        v = s.get(k)
        out[k] = float(v) if isinstance(v, (int, float)) else math.nan  # null in JSON: NaN
    return out


def _stop(running: list[_Running], say) -> None:
    """Ctrl-C: ask every running cell to stop in order (it stays resumable), then make sure."""
    for r in running:
        try:
            os.killpg(r.proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + 60
    for r in running:
        try:
            r.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            say(f"sweep: {r.cell.name} did not stop; killing it")
            try:
                os.killpg(r.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            r.proc.wait()
        r.log.close()
