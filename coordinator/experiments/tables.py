"""A sweep's results: ``cells.csv`` (one row per finished cell), ``results.csv`` / ``results.md``
(mean and 95 % CI over seeds per grid point) and the plots, from the cells' run directories."""

from __future__ import annotations

import csv
import io
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from fedmarl.coordinator.experiments import evaluate, plots, report, stats
from fedmarl.coordinator.experiments.grid import EVAL_DIR, Cell, Sweep, cell_status, point_name, safe_name
from fedmarl.coordinator.plan import NO_LEARNER

from fedmarl.rundir import RunDir

RESULT_METRICS_FIRST = ("mean_return", "std_return")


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
    if sw.eval is not None:
        doc, rows = evaluate.evaluated_rows(c.dir / EVAL_DIR)
        return _Done(rows, eval=doc)
    run = report.load_run(c.dir)
    cfg = run.config  # federating: fed on and something that learns (a random team sends no updates)
    fed = cfg is not None and bool(cfg.fed.enabled) and cfg.learner.algo != NO_LEARNER
    return _Done(stats.tail(run.rows, sw.last), run=run, rounds=_read_rows(c.dir / "rounds.csv"), fed=fed)


def _cell_metrics(sw: Sweep, d: _Done, kinds: dict[str, str], fed: bool) -> dict:
    if d.eval is not None:  # every evaluated episode, with the kinds of the whole sweep
        timing = d.eval.get("timing") or {}
        return {
            **stats.episode_metrics(d.rows, sw.outcome_keys, kinds),
            "world_steps": timing.get("world_steps", math.nan),
            "wall_s": timing.get("wall_s", math.nan),
        }
    m = report.run_metrics(d.run, sw.outcome_keys, sw.last, kinds)
    return {**m, **stats.round_metrics(d.rounds or [])} if fed else m


def _csv_text(rows: list[dict], cols: list[str]) -> str:
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if (isinstance(r.get(c), float) and not math.isfinite(r[c])) else r.get(c)) for c in cols})
    return out.getvalue()


def _pm(iv: stats.Interval) -> str:
    if not math.isfinite(iv.mean):
        return "–"
    if not math.isfinite(iv.half_width):
        return f"{iv.mean:.4g}"
    return f"{iv.mean:.4g} ± {iv.half_width:.2g}"


def write_results(sw: Sweep) -> dict:
    """``cells.csv``, ``results.csv``, ``results.md`` and the plots, from the finished cells."""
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
    rd.write_text_atomic(
        "cells.csv", _csv_text(cell_rows, ["cell", *keys, "seed", "episodes", *metrics, "world_steps", "wall_s"])
    )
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
        what = (
            f"Mean ± 95 % CI (Student t) over evaluation seeds {sw.seeds} of {sw.eval.episodes} episodes of "
            f"`{sw.eval.source}` (policy `{sw.eval.policy}`) per cell; no learning"
        )
    else:
        what = (
            f"Mean ± 95 % CI (Student t) over seeds {sw.seeds} of each cell's last {_last_text(sw.last)} "
            f"episodes; mode `{sw.mode}`, config `{sw.config or 'default'}`"
            + ("; fed_* over all the run's rounds (rounds.csv)" if fed else "")
        )
    md = [
        f"# Sweep results: {sw.root.name}",
        "",
        what + (f", `--set {' '.join(sw.sets)}`" if sw.sets else "") + ".",
        "",
        "| " + " | ".join([*keys, "seeds", *metrics]) + " |",
        "|" + "---|" * (len(keys) + 1 + len(metrics)),
    ]
    for point, d in points.items():
        n_done = sum(1 for c in d["cells"] if c.name in per_cell)
        md.append(
            "| "
            + " | ".join(
                [
                    *[_md(d["params"][k]) for k in keys],
                    f"{n_done}/{len(d['cells'])}",
                    *[_pm(agg[point][m]) for m in metrics],
                ]
            )
            + " |"
        )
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
            made.append(
                plots.metric_vs_param(
                    sw.root / "plots" / f"{m}_vs_{safe_name(p)}.png", p, m, sw.grid[p], lines, note=note
                )
            )
    if sw.eval is None:
        made += _curves(sw, points, {n: d.run for n, d in done.items()})
    return {"csv": csv_path, "md": md_path, "plots": made, "table": table}


def _curves(sw: Sweep, points: dict, runs: dict) -> list[Path]:
    """Training only: learning curves per grid point, one line per seed."""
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
        made.append(
            plots.learning_curves(
                sw.root / "plots" / "curves" / f"{point}.png", panels, window=report.curve_window(n), title=point
            )
        )
    return made


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")  # a value must not end its table cell


def _last_text(last) -> str:
    return f"{100 * last:g} %" if isinstance(last, float) else str(last)
