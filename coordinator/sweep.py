"""`fedmarl sweep`: a grid of configs × seeds, one run directory per cell, then a results table.

    fedmarl sweep [CONFIG] --grid KEY=V1,V2,... [--grid ...] [--seeds 0,1,2] [--mode run|debug]
                  [--jobs J] [--last K] [--out DIR] [--set k=v ...]

Layout of the sweep directory (default ``<run.out>/sweep-<run.name>-<digest>`` of CONFIG, --set,
--mode and the grid's keys, so the same command — or one with more values or seeds — finds it):

    sweep.json                 the manifest: base config, --set, grid, seeds, mode, cells
    <k1=v1__k2=v2__seed=S>/    one run directory per cell, with cell.log (the cell's output)
                               and cell.json (its overrides and every attempt)
    cells.csv                  one row per finished cell: its metrics over the last K episodes
    results.csv, results.md    mean and 95 % CI over seeds per grid point
    plots/<metric>_vs_<key>.png, plots/curves/<grid point>.png

Every value is passed to the cell as ``--set KEY=VALUE``, so it parses exactly as ``--set``
does; values split at commas outside brackets and quotes (``--grid 'fed.params=["actor"],
["actor","critic"]'``). Every cell's config is validated before anything runs.

Each cell runs as a subprocess (``python -m coordinator.cli run|debug ...``), so one crashing
cell does not stop the sweep. On a rerun a cell whose ``summary.json`` says ``completed`` is
skipped; a half-finished run-mode cell with a checkpoint is resumed (``fedmarl run --resume``,
no row written twice), any other half-finished cell is restarted from scratch (its log kept).
``--jobs`` is capped at cores ÷ processes per cell (one for debug, one per UAV for run).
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
class Sweep:
    """A validated sweep: what to run and where."""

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


def plan_sweep(config: str | None, grid_items, seeds: str = "0,1,2", mode: str = "debug", jobs: int = 1,
               out: str | None = None, sets=(), last="0.2", say=print) -> Sweep:
    """Parse and validate everything (every cell's config); create nothing yet."""
    from coordinator import assemble

    if mode not in ("run", "debug"):
        raise ConfigError("--mode", f"expected 'run' or 'debug', got {mode!r}")
    if jobs < 1:
        raise ConfigError("--jobs", f"expected at least 1, got {jobs}")
    try:
        last_v = stats.parse_last(last)
    except ValueError as exc:
        raise ConfigError("--last", str(exc)) from None
    grid = parse_grid(grid_items)
    seed_list = parse_seeds(seeds)
    cfg_arg = _config_arg(config)
    sets = list(sets)
    if any(s.partition("=")[0].strip() == "run.seed" for s in sets):
        raise ConfigError("--set run.seed", "use --seeds for seeds")
    base = fconfig.load_config(cfg_arg, sets)  # a bad base --set is not the grid's fault
    base_plan = assemble.plan_from_config(base, None, mode)
    keys = list(grid)
    outcome: list[str] = list(base_plan.scenario.outcome_keys)
    procs = 1
    for combo in itertools.product(*[grid[k] for k in keys]):
        extra = [f"{k}={v}" for k, v in zip(keys, combo)]
        try:
            cfg = fconfig.load_config(cfg_arg, sets + extra)
            plan = assemble.plan_from_config(cfg, None, mode)
        except ConfigError as exc:
            raise _blame(exc, keys) from None
        outcome += [k for k in plan.scenario.outcome_keys if k not in outcome]
        procs = max(procs, len(plan.entities) if mode == "run" else 1)
    if out:
        root = Path(out)
    else:
        # Not the values nor the seeds: adding some later reuses the finished cells.
        digest = hashlib.sha256(json.dumps([cfg_arg, sets, mode, sorted(grid)]).encode()).hexdigest()[:8]
        root = Path(base.run.out) / f"sweep-{base.run.name}-{digest}"
    n = cores()
    cap = max(1, n // procs)
    if jobs > cap:
        what = f"a run-mode cell runs {procs} processes" if mode == "run" else "a debug cell is one process"
        say(f"sweep: --jobs {jobs} would oversubscribe {n} cores ({what}); running {cap} at a time")
        jobs = cap
    cells = make_cells(grid, seed_list, root)
    return Sweep(cfg_arg, sets, grid, seed_list, mode, root, cells, jobs, procs, last_v, outcome)


def _read_json(p: Path):
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def cell_status(cell: Cell) -> str:
    """``completed``, ``new`` (nothing there), or the half-finished run's status (``stopped``,
    ``failed``, ``unfinished`` when it has no summary)."""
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
    if resume:
        return cli + ["run", "--resume", str(cell.dir), "--quiet"]
    cmd = cli + [sw.mode] + ([sw.config] if sw.config else [])
    for s in sw.sets + cell.sets:
        cmd += ["--set", s]
    return cmd + ["--out", str(cell.dir), "--quiet"]


def _check_manifest(sw: Sweep) -> None:
    old = _read_json(sw.root / MANIFEST)
    if old is None:
        return
    for k, mine in (("config", sw.config), ("sets", sw.sets), ("mode", sw.mode)):
        if old.get(k) != mine:
            raise ConfigError("--out", f"{sw.root} holds a sweep with {k} = {old.get(k)!r}, not {mine!r}; "
                                       "choose another --out")


def write_manifest(sw: Sweep, status: dict[str, str]) -> None:
    from fedmarl.rundir import RunDir

    doc = {"format": "fedmarl.sweep", "version": 1, "config": sw.config, "sets": sw.sets, "grid": sw.grid,
           "seeds": sw.seeds, "mode": sw.mode, "last": sw.last, "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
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
    status = {c.name: cell_status(c) for c in sw.cells}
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
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
                running.append(_Running(c, proc, action, time.monotonic(), log))
                say(f"sweep: {action} {c.name}")
            time.sleep(0.05)
            for r in list(running):
                rc = r.proc.poll()
                if rc is None:
                    continue
                running.remove(r)
                r.log.close()
                wall = time.monotonic() - r.t0
                st = cell_status(r.cell)
                status[r.cell.name] = st
                _record_attempt(r.cell, r.action, rc, wall, st, r.proc.args)
                finished += 1
                head = f"sweep: [{finished}/{len(todo)}] {r.cell.name}"
                if st == "completed":
                    s = _read_json(r.cell.dir / "summary.json") or {}
                    say(f"{head}: completed in {wall:.1f}s, {s.get('episodes', '?')} episodes, "
                        f"success {s.get('success_rate', math.nan):.3f}, return {s.get('mean_return', math.nan):.2f}")
                else:
                    failed.append(r.cell)
                    say(f"{head}: {st} (exit {rc}) after {wall:.1f}s; see {r.cell.dir / CELL_LOG}")
                write_manifest(sw, status)
    finally:
        signal.signal(signal.SIGINT, old)
        if running:
            _stop(running, say)
            for r in running:
                status[r.cell.name] = cell_status(r.cell)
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


def metric_columns(outcome_kinds: dict[str, str]) -> list[str]:
    return [*RESULT_METRICS_FIRST, *[stats.metric_name(k, v) for k, v in outcome_kinds.items()],
            "mean_length", "convergence_episode"]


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
    from coordinator import plots, report
    from fedmarl.rundir import RunDir

    rd = RunDir(sw.root)
    runs = {}
    for c in sw.cells:
        if cell_status(c) == "completed":
            runs[c.name] = report.load_run(c.dir)
    kinds = stats.outcome_kinds([r for run in runs.values() for r in stats.tail(run.rows, sw.last)],
                                sw.outcome_keys)
    metrics = metric_columns(kinds)
    keys = list(sw.grid)
    cell_rows = []
    per_cell = {}
    for c in sw.cells:
        if c.name not in runs:
            continue
        m = report.run_metrics(runs[c.name], sw.outcome_keys, sw.last, kinds)
        per_cell[c.name] = m
        cell_rows.append({"cell": c.name, **c.params, "seed": c.seed, **m})
    rd.write_text_atomic("cells.csv", _csv_text(cell_rows, ["cell", *keys, "seed", "episodes", *metrics,
                                                            "world_steps", "wall_s"]))
    points: dict[str, dict] = {}
    for c in sw.cells:
        points.setdefault(c.point, {"params": c.params, "cells": []})["cells"].append(c)
    table, agg = [], {}
    for point, d in points.items():
        done = [c for c in d["cells"] if c.name in per_cell]
        ivs = {m: stats.mean_ci([per_cell[c.name].get(m, math.nan) for c in done]) for m in metrics}
        agg[point] = ivs
        row = {**d["params"], "seeds": len(done), "of_seeds": len(d["cells"])}
        for m, iv in ivs.items():
            row[f"{m}_mean"], row[f"{m}_ci95"] = iv.mean, iv.half_width
        table.append(row)
    cols = [*keys, "seeds", "of_seeds"] + [f"{m}_{s}" for m in metrics for s in ("mean", "ci95")]
    csv_path = rd.write_text_atomic("results.csv", _csv_text(table, cols))
    md = [f"# Sweep results: {sw.root.name}", "",
          f"Mean ± 95 % CI (Student t) over seeds {sw.seeds} of each cell's last "
          f"{_last_text(sw.last)} episodes; mode `{sw.mode}`, config `{sw.config or 'default'}`"
          + (f", `--set {' '.join(sw.sets)}`" if sw.sets else "") + ".", "",
          "| " + " | ".join([*keys, "seeds", *metrics]) + " |",
          "|" + "---|" * (len(keys) + 1 + len(metrics))]
    for point, d in points.items():
        n_done = sum(1 for c in d["cells"] if c.name in per_cell)
        md.append("| " + " | ".join([*[_md(d["params"][k]) for k in keys], f"{n_done}/{len(d['cells'])}",
                                      *[_pm(agg[point][m]) for m in metrics]]) + " |")
    md_path = rd.write_text_atomic("results.md", "\n".join(md) + "\n")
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
                                              note=f"mean ± 95% CI over {len(sw.seeds)} seeds"))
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
    return {"csv": csv_path, "md": md_path, "plots": made, "table": table}


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")  # a value must not end its table cell


def _last_text(last) -> str:
    return f"{100 * last:g} %" if isinstance(last, float) else str(last)
