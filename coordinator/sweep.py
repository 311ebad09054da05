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

Each cell runs as a subprocess (``python -m coordinator.cli run|debug ...``), so one crashing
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

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from coordinator import stats
from fedmarl import config as fconfig
from fedmarl.config import ConfigError

MANIFEST = "sweep.json"
CELL_LOG = "cell.log"
CELL_JSON = "cell.json"
EVAL_DIR = "eval"  # an eval cell's `fedmarl eval --out`, beside cell.log and cell.json
MAX_NAME = 150
RESULT_METRICS_FIRST = ("mean_return", "std_return")


# --------------------------------------------------------------------------- parsing


def split_values(text: str) -> list[str]:
    """``"a,[1,2],'x,y'"`` → ``["a", "[1,2]", "'x,y'"]``: commas inside brackets or quotes stay."""
    out, cur, depth, quote = [], [], 0, None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(items) -> dict[str, list[str]]:
    """``["k=v1,v2", ...]`` → ``{k: [v1, v2]}`` (keys in the order given)."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("--grid", f"{item!r}: expected KEY=V1,V2,..., e.g. faults.team.loss=0,0.1,0.3")
        if key in grid:
            raise ConfigError(f"--grid {key}", "given twice; list all its values in one --grid")
        if key == "run.seed":
            raise ConfigError("--grid run.seed", "use --seeds for seeds")
        vals = split_values(values)
        if any(v == "" for v in vals):
            raise ConfigError(f"--grid {key}", f"empty value in {values!r}")
        if len(set(vals)) != len(vals):
            raise ConfigError(f"--grid {key}", f"repeated value in {values!r}")
        grid[key] = vals
    return grid


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in split_values(text)]
    except ValueError:
        raise ConfigError("--seeds", f"expected comma-separated integers, e.g. 0,1,2, got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ConfigError("--seeds", f"expected distinct integers >= 0, got {text!r}")
    return seeds


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "_"


def point_name(params: dict[str, str]) -> str:
    """The filesystem-safe name of a grid point (``base`` for no grid keys)."""
    name = "__".join(f"{_safe(k)}={_safe(v)}" for k, v in params.items()) or "base"
    if len(name) > MAX_NAME:
        name = name[:MAX_NAME - 9] + "-" + hashlib.sha256(repr(params).encode()).hexdigest()[:8]
    return name


def _key_of(item: str) -> str:
    return item.partition("=")[0].strip()


def _under(key: str, table: str) -> bool:
    return key.startswith(table + ".")


def cell_overrides(base_sets, params: dict[str, str]) -> list[str]:
    """The ``--set`` list of a grid point: base items, grid values (shallow keys first), then
    the base items under a grid key, so a table set on the grid (a preset) keeps those knobs."""
    keys = list(params)
    grid = [f"{k}={params[k]}" for k in sorted(keys, key=lambda k: k.count("."))]  # stable
    late = [s for s in base_sets if any(_under(_key_of(s), k) for k in keys)]
    return [s for s in base_sets if s not in late] + grid + late


@dataclass
class Cell:
    """One run of the sweep: a grid point and a seed."""

    params: dict[str, str]
    seed: int
    name: str
    dir: Path
    point: str

    @property
    def sets(self) -> list[str]:
        return [f"{k}={v}" for k, v in self.params.items()] + [f"run.seed={self.seed}"]


def make_cells(grid: dict[str, list[str]], seeds: list[int], root: Path) -> list[Cell]:
    cells, names = [], {}
    keys = list(grid)
    for combo in itertools.product(*[grid[k] for k in keys]):
        params = dict(zip(keys, combo))
        point = point_name(params)
        if point in names and names[point] != params:  # two values that sanitize alike
            point = point[:MAX_NAME - 9] + "-" + hashlib.sha256(repr(params).encode()).hexdigest()[:8]
        names[point] = params
        for s in seeds:
            name = f"{point}__seed={s}"
            cells.append(Cell(params, s, name, root / name, point))
    return cells


# --------------------------------------------------------------------------- the sweep


@dataclass
class EvalSpec:
    """Eval mode: what every cell evaluates, and how."""

    source: str  # RUN_DIR|CHECKPOINT, resolved
    episodes: int
    policy: str = "uav"

    def doc(self) -> dict:
        return {"source": self.source, "episodes": self.episodes, "policy": self.policy}


@dataclass
class Sweep:
    """A validated sweep: what to run and where (``eval`` set: every cell evaluates, trains nothing)."""

    config: str | None  # CONFIG as given to the cells (a file made absolute)
    sets: list[str]
    grid: dict[str, list[str]]
    seeds: list[int]
    mode: str
    root: Path
    cells: list[Cell]
    jobs: int
    procs_per_cell: int
    last: float | int = 0.2
    outcome_keys: list[str] = field(default_factory=list)
    eval: EvalSpec | None = None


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


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _check_modes(config, mode, last, eval_source, episodes, policy) -> str:
    """The sweep's mode (``debug``, ``run`` or ``eval``), refusing flags of the other kind."""
    if eval_source is None:
        for flag, v in (("--episodes", episodes), ("--policy", policy)):
            if v is not None:
                raise ConfigError(flag, "only with --eval RUN_DIR|CHECKPOINT (it sets what each cell evaluates)")
        mode = mode or "debug"
        if mode not in ("run", "debug"):
            raise ConfigError("--mode", f"expected 'run' or 'debug', got {mode!r}")
        return mode
    if config is not None:
        raise ConfigError("--eval", f"evaluates with the trained run's config.toml; drop CONFIG ({config!r}) "
                                    "and change it with --set")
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
        return (f"faults.{cls}.loss is {lf.loss!r}, so the Gilbert–Elliott knobs do nothing; add "
                f"--set faults.{cls}.loss=gilbert_elliott (or a preset that uses it: degraded, contested)")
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
        say(f"sweep: warning: grid points {', '.join(point_name(p) for p in same[:4])}"
            f"{' …' if len(same) > 4 else ''} resolve to the same config: --grid {', '.join(keys)} has no effect "
            "there (does it need another key? e.g. ge_* apply only with faults.<class>.loss=gilbert_elliott)")


def plan_sweep(config: str | None, grid_items, seeds: str | None = None, mode: str | None = None, jobs: int = 1,
               out: str | None = None, sets=(), last=None, say=print, eval_source=None, episodes: int | None = None,
               policy: str | None = None) -> Sweep:
    """Parse and validate everything (every cell's config); create nothing yet. ``eval_source``
    (RUN_DIR|CHECKPOINT) makes it an eval sweep of that policy."""
    from coordinator import assemble, evaluate

    mode = _check_modes(config, mode, last, eval_source, episodes, policy)
    if jobs < 1:
        raise ConfigError("--jobs", f"expected at least 1, got {jobs}")
    try:
        last_v = stats.parse_last("0.2" if last is None else last)
    except ValueError as exc:
        raise ConfigError("--last", str(exc)) from None
    grid = parse_grid(grid_items)
    sets = list(sets)
    if any(_key_of(s) == "run.seed" for s in sets):
        raise ConfigError("--set run.seed", "use --seeds for seeds")
    ev, fixed, plan_mode = None, [], mode
    if mode == "eval":
        src = evaluate.resolve_source(eval_source)
        ev = EvalSpec(str(src.path), evaluate.DEFAULT_EPISODES if episodes is None else int(episodes),
                      policy or "uav")
        cfg_arg = str(src.run_dir / "config.toml")  # the trained run's config, as `fedmarl eval` reads it
        fixed, plan_mode = ["fed.enabled=false"], "debug"  # what evaluate.eval_sets adds
    else:
        cfg_arg = _config_arg(config)
    base = fconfig.load_config(cfg_arg, sets + fixed)  # a bad base --set is not the grid's fault
    base_plan = assemble.plan_from_config(base, None, plan_mode)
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
            plan = assemble.plan_from_config(cfg, None, plan_mode)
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
            say(f"sweep: warning: --grid {k} has no effect in {len(where)} of {n_points} grid points"
                + (f" (those with {', '.join(others[:6])})" if others else "") + f": {where[0][1]}")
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
        what = {"run": f"a run-mode cell runs {procs} processes", "debug": "a debug cell is one process",
                "eval": "an eval cell is one process"}[mode]
        say(f"sweep: --jobs {jobs} would oversubscribe {n} cores ({what}); running {cap} at a time")
        jobs = cap
    cells = make_cells(grid, seed_list, root)
    return Sweep(None if ev else cfg_arg, sets, grid, seed_list, mode, root, cells, jobs, procs, last_v, outcome, ev)


def _read_json(p: Path):
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def cell_status(cell: Cell, ev: EvalSpec | None = None) -> str:
    """``completed``, ``new`` (nothing there), or the half-finished run's status (``stopped``,
    ``failed``, ``unfinished`` when it has no summary). An eval cell is completed when its
    ``eval/eval.json`` is there for its seed and episode count (written last, only on success)."""
    if ev is not None:
        doc = _read_json(cell.dir / EVAL_DIR / "eval.json")
        if doc is not None and doc.get("episodes") == ev.episodes and doc.get("seed") == cell.seed:
            return "completed"
        return "unfinished" if (cell.dir / EVAL_DIR).exists() else "new"
    s = _read_json(cell.dir / "summary.json")
    if s is not None:
        return str(s.get("status"))
    return "unfinished" if (cell.dir / "episodes.csv").exists() or (cell.dir / "config.toml").exists() else "new"


def _resumable(cell: Cell, mode: str) -> bool:
    if mode != "run":
        return False  # a debug run has no --resume; it restarts
    meta = _read_json(cell.dir / CELL_JSON) or {}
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
    cli = [sys.executable, "-m", "coordinator.cli"]
    sets = cell_overrides(sw.sets, cell.params)
    if sw.eval is not None:
        cmd = cli + ["eval", sw.eval.source, "--episodes", str(sw.eval.episodes), "--seed", str(cell.seed),
                     "--policy", sw.eval.policy]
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
    old = _read_json(sw.root / MANIFEST)
    if old is None:
        return
    for k, mine in (("config", sw.config), ("sets", sw.sets), ("mode", sw.mode),
                    ("eval", sw.eval.doc() if sw.eval else None)):
        if old.get(k) != mine:
            raise ConfigError("--out", f"{sw.root} holds a sweep with {k} = {old.get(k)!r}, not {mine!r}; "
                                       "choose another --out")


def write_manifest(sw: Sweep, status: dict[str, str]) -> None:
    from fedmarl.rundir import RunDir

    doc = {"format": "fedmarl.sweep", "version": 1, "config": sw.config, "sets": sw.sets, "grid": sw.grid,
           "seeds": sw.seeds, "mode": sw.mode, "eval": sw.eval.doc() if sw.eval else None,
           "last": None if sw.eval else sw.last, "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "cells": [{"name": c.name, "dir": c.name, "params": c.params, "seed": c.seed,
                      "overrides": c.sets, "status": status.get(c.name, "new")} for c in sw.cells]}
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
    from agents.process import can_pin, cpu_sets

    if sw.mode != "run" or sw.jobs < 2 or not can_pin():
        return None
    return cpu_sets(sw.jobs, sw.procs_per_cell, sorted(os.sched_getaffinity(0)))


def _record_attempt(cell: Cell, action: str, rc: int, wall: float, status: str, cmd: list[str]) -> None:
    from fedmarl.rundir import RunDir

    meta = _read_json(cell.dir / CELL_JSON) or {"name": cell.name, "params": cell.params, "seed": cell.seed,
                                                "overrides": cell.sets, "attempts": []}
    meta["attempts"].append({"action": action, "exit": rc, "status": status, "wall_s": round(wall, 3),
                             "command": cmd, "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
    RunDir(cell.dir).write_json_atomic(CELL_JSON, meta)


def run_sweep(sw: Sweep, say=print) -> int:
    """Run every unfinished cell (``sw.jobs`` at a time), then write the results. Exit code:
    0 when every cell completed, 1 when some failed, 130 when interrupted."""
    sw.root.mkdir(parents=True, exist_ok=True)
    _check_manifest(sw)
    status = {c.name: cell_status(c, sw.eval) for c in sw.cells}
    for c in sw.cells:  # a cell dir of another config (same name, other base) must not be reused
        meta = _read_json(c.dir / CELL_JSON)
        if meta is not None and meta.get("overrides") != c.sets:
            raise ConfigError("--out", f"{c.dir} was made with overrides {meta.get('overrides')}, not {c.sets}")
    write_manifest(sw, status)
    todo = [c for c in sw.cells if status[c.name] != "completed"]
    say(f"sweep: {len(sw.cells)} cells in {sw.root} ({len(sw.cells) - len(todo)} done before, {len(todo)} to run; "
        f"mode {sw.mode}, {sw.jobs} at a time)")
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
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                        preexec_fn=pin)
                running.append(_Running(c, proc, action, time.monotonic(), log, slot))
                say(f"sweep: {action} {c.name}")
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
                if st == "completed":
                    s = _brief(sw, r.cell)
                    say(f"{head}: completed in {wall:.1f}s, {s.get('episodes', '?')} episodes, "
                        f"success {s['success_rate']:.3f}, return {s['mean_return']:.2f}"
                        + (f", {s['rounds']} rounds" if "rounds" in s else ""))
                else:
                    failed.append(r.cell)
                    say(f"{head}: {st} (exit {rc}) after {wall:.1f}s; see {r.cell.dir / CELL_LOG}")
                write_manifest(sw, status)
    finally:
        signal.signal(signal.SIGINT, old)
        if running:
            _stop(running, say)
            for r in running:
                status[r.cell.name] = cell_status(r.cell, sw.eval)
                _record_attempt(r.cell, r.action, r.proc.returncode, time.monotonic() - r.t0, status[r.cell.name],
                                r.proc.args)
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
        s = (_read_json(cell.dir / EVAL_DIR / "eval.json") or {}).get("metrics", {})
    else:
        s = _read_json(cell.dir / "summary.json") or {}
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


# --------------------------------------------------------------------------- results


def metric_columns(outcome_kinds: dict[str, str], eval_mode: bool = False, fed: bool = False) -> list[str]:
    """The results' metrics: episode metrics; training adds convergence (and, when some cell
    federates, the rounds' figures); an evaluation has no learning curve to converge."""
    cols = [*RESULT_METRICS_FIRST, *[stats.metric_name(k, v) for k, v in outcome_kinds.items()], "mean_length"]
    if eval_mode:
        return cols
    return cols + ["convergence_episode"] + (list(stats.ROUND_METRICS) if fed else [])


@dataclass
class _Done:
    """A completed cell's data: the episodes its metrics are over, and what else they need."""

    rows: list[dict]
    run: object = None  # training: report.RunData (for the curves)
    rounds: list[dict] | None = None  # training: rounds.csv
    fed: bool = False  # training: the cell federated
    eval: dict | None = None  # eval: eval.json


def _read_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _load_done(sw: Sweep, c: Cell) -> _Done:
    from coordinator import assemble, evaluate, report

    if sw.eval is not None:
        doc = _read_json(c.dir / EVAL_DIR / "eval.json")
        n, w = int(doc["episodes"]), max(1, int(doc.get("worlds") or 1))
        rows = evaluate.selected_rows(_read_rows(c.dir / EVAL_DIR / "episodes.csv"), math.ceil(n / w), n)
        return _Done(rows, eval=doc)
    run = report.load_run(c.dir)
    cfg = run.config  # federating: fed on and something that learns (a random team sends no updates)
    fed = cfg is not None and bool(cfg.fed.enabled) and cfg.learner.algo != assemble.NO_LEARNER
    return _Done(stats.tail(run.rows, sw.last), run=run, rounds=_read_rows(c.dir / "rounds.csv"), fed=fed)


def _cell_metrics(sw: Sweep, d: _Done, kinds: dict[str, str], fed: bool) -> dict:
    from coordinator import report

    if d.eval is not None:  # every evaluated episode, with the kinds of the whole sweep
        timing = d.eval.get("timing") or {}
        return {**stats.episode_metrics(d.rows, sw.outcome_keys, kinds),
                "world_steps": timing.get("world_steps", math.nan), "wall_s": timing.get("wall_s", math.nan)}
    m = report.run_metrics(d.run, sw.outcome_keys, sw.last, kinds)
    return {**m, **stats.round_metrics(d.rounds or [])} if fed else m


def _csv_text(rows: list[dict], cols: list[str]) -> str:
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if (isinstance(r.get(c), float) and not math.isfinite(r[c])) else r.get(c))
                    for c in cols})
    return out.getvalue()


def _pm(iv: stats.Interval) -> str:
    if not math.isfinite(iv.mean):
        return "–"
    if not math.isfinite(iv.half_width):
        return f"{iv.mean:.4g}"
    return f"{iv.mean:.4g} ± {iv.half_width:.2g}"


def write_results(sw: Sweep) -> dict:
    """``cells.csv``, ``results.csv``, ``results.md`` and the plots, from the finished cells."""
    from coordinator import plots
    from fedmarl.rundir import RunDir

    rd = RunDir(sw.root)
    done = {c.name: _load_done(sw, c) for c in sw.cells if cell_status(c, sw.eval) == "completed"}
    kinds = stats.outcome_kinds([r for d in done.values() for r in d.rows], sw.outcome_keys)
    fed = any(d.fed for d in done.values())
    metrics = metric_columns(kinds, eval_mode=sw.eval is not None, fed=fed)
    keys = list(sw.grid)
    cell_rows = []
    per_cell = {}
    for c in sw.cells:
        if c.name not in done:
            continue
        m = _cell_metrics(sw, done[c.name], kinds, fed)
        per_cell[c.name] = m
        cell_rows.append({"cell": c.name, **c.params, "seed": c.seed, **m})
    rd.write_text_atomic("cells.csv", _csv_text(cell_rows, ["cell", *keys, "seed", "episodes", *metrics,
                                                            "world_steps", "wall_s"]))
    points: dict[str, dict] = {}
    for c in sw.cells:
        points.setdefault(c.point, {"params": c.params, "cells": []})["cells"].append(c)
    table, agg = [], {}
    for point, d in points.items():
        ok = [c for c in d["cells"] if c.name in per_cell]
        ivs = {m: stats.mean_ci([per_cell[c.name].get(m, math.nan) for c in ok]) for m in metrics}
        agg[point] = ivs
        row = {**d["params"], "seeds": len(ok), "of_seeds": len(d["cells"])}
        for m, iv in ivs.items():
            row[f"{m}_mean"], row[f"{m}_ci95"] = iv.mean, iv.half_width
        table.append(row)
    cols = [*keys, "seeds", "of_seeds"] + [f"{m}_{s}" for m in metrics for s in ("mean", "ci95")]
    csv_path = rd.write_text_atomic("results.csv", _csv_text(table, cols))
    if sw.eval is not None:
        what = (f"Mean ± 95 % CI (Student t) over evaluation seeds {sw.seeds} of {sw.eval.episodes} episodes of "
                f"`{sw.eval.source}` (policy `{sw.eval.policy}`) per cell; no learning")
    else:
        what = (f"Mean ± 95 % CI (Student t) over seeds {sw.seeds} of each cell's last {_last_text(sw.last)} "
                f"episodes; mode `{sw.mode}`, config `{sw.config or 'default'}`"
                + ("; fed_* over all the run's rounds (rounds.csv)" if fed else ""))
    md = [f"# Sweep results: {sw.root.name}", "",
          what + (f", `--set {' '.join(sw.sets)}`" if sw.sets else "") + ".", "",
          "| " + " | ".join([*keys, "seeds", *metrics]) + " |",
          "|" + "---|" * (len(keys) + 1 + len(metrics))]
    for point, d in points.items():
        n_done = sum(1 for c in d["cells"] if c.name in per_cell)
        md.append("| " + " | ".join([*[_md(d["params"][k]) for k in keys], f"{n_done}/{len(d['cells'])}",
                                      *[_pm(agg[point][m]) for m in metrics]]) + " |")
    md_path = rd.write_text_atomic("results.md", "\n".join(md) + "\n")
    note = f"mean ± 95% CI over {len(sw.seeds)} {'evaluation ' if sw.eval else ''}seeds"
    made = []
    for p in keys:
        others = [k for k in keys if k != p]
        for m in metrics:
            lines = {}
            for combo in itertools.product(*[sw.grid[k] for k in others]):
                fixed = dict(zip(others, combo))
                label = ", ".join(f"{k}={v}" for k, v in fixed.items())
                pts = []
                for x in sw.grid[p]:
                    params = {k: (x if k == p else fixed[k]) for k in keys}
                    iv = agg[point_name(params)][m] if point_name(params) in agg else stats.mean_ci([])
                    pts.append((iv.mean, iv.half_width))
                lines[label] = pts
            made.append(plots.metric_vs_param(sw.root / "plots" / f"{m}_vs_{_safe(p)}.png", p, m, sw.grid[p], lines,
                                              note=note))
    if sw.eval is None:
        made += _curves(sw, points, {n: d.run for n, d in done.items()})
    return {"csv": csv_path, "md": md_path, "plots": made, "table": table}


def _curves(sw: Sweep, points: dict, runs: dict) -> list[Path]:
    """Training only: learning curves per grid point, one line per seed."""
    from coordinator import plots, report

    made = []
    success = next((k for k in sw.outcome_keys if k == "success"), None)
    for point, d in points.items():
        series = [(f"seed {c.seed}", runs[c.name]) for c in d["cells"] if c.name in runs]
        if not series:
            continue
        n = max(len(r.rows) for _, r in series)
        panels = [("mean return", [(lbl, [float(x["mean_return"]) for x in r.rows]) for lbl, r in series])]
        if success:
            panels.append((success, [(lbl, [stats._floats([x], success)[0] for x in r.rows]) for lbl, r in series]))
        made.append(plots.learning_curves(sw.root / "plots" / "curves" / f"{point}.png", panels,
                                          window=report.curve_window(n), title=point))
    return made


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")  # a value must not end its table cell


def _last_text(last) -> str:
    return f"{100 * last:g} %" if isinstance(last, float) else str(last)
