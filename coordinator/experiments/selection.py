"""`fedmarl select`: pick a run's best learner snapshot on validation episodes.

    fedmarl select RUN_DIR [--episodes N] [--seed S] [--metric KEY]

A run trained with ``run.snapshot_every = K`` keeps its learners every K world-episodes
(``checkpoints/snapshots/e_NNNNNNN/<uav>``). DQN-style learners swing between good and bad
policies from one few hundred episodes to the next, so the last one is not always the best
(Stable-Baselines3's ``EvalCallback``, Tianshou's ``save_best_fn``): this command evaluates
every snapshot and the final learners greedily with ``fedmarl eval`` on *validation* episodes —
seed = the run's seed + 2000, never the seed + 1000 that ``fedmarl eval`` reports on by default
— and copies the best to ``checkpoints/best``, which ``fedmarl eval`` takes like a run.

Best = highest ``--metric`` (default: the scenario's ``success_rate``, else ``mean_return``);
ties go to the higher mean return, then to the later snapshot.

Outputs in ``RUN_DIR/select/``: ``selection.csv`` (one row per candidate), ``selection.json``
(the choice and how it was made), ``selection.png`` (metric against training episodes) and
each candidate's evaluation (``<label>/eval.json``).
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

from fedmarl.coordinator.experiments import evaluate
from fedmarl.coordinator.experiments.plots import metric_vs_param
from fedmarl.coordinator.progress import Bar
from fedmarl.coordinator.runfiles import replace_dir

from fedmarl import config as fconfig
from fedmarl import streams
from fedmarl.config import ConfigError

VALIDATION_SEED_OFFSET = streams.VALIDATION_SEED_OFFSET  # (fedmarl.streams)
FINAL = "final"


def candidates(run_dir: Path) -> list[tuple[str, Path, int | None]]:
    """``(label, directory of learner checkpoints, world-episodes trained)``, oldest first; the
    final learners last (their episodes from summary.json when the run wrote one)."""
    out = []
    snaps = run_dir / "checkpoints" / "snapshots"
    if snaps.is_dir():
        for d in sorted(snaps.iterdir()):
            if d.is_dir() and d.name.startswith("e_") and d.name[2:].isdigit():
                out.append((d.name, d, int(d.name[2:])))
    final = run_dir / "checkpoints" / "agents"
    if final.is_dir():
        done = None
        summary = run_dir / "summary.json"
        if summary.is_file():
            done = json.loads(summary.read_text()).get("episodes")
        out.append((FINAL, final, int(done) if isinstance(done, (int, float)) else None))
    return out


def _evaluate_all(cands, rows: list, episodes: int, s: int, metric: str | None, run_dir: Path, bar) -> None:
    """Every candidate on the validation episodes, a row each into ``rows``."""
    for i, (label, path, e_done) in enumerate(cands):
        res = evaluate.evaluate(path, [], episodes=episodes, seed=s, out=run_dir / "select" / label)
        m = res["metrics"]
        key = metric or ("success_rate" if "success_rate" in m else "mean_return")
        if key not in m:
            raise ConfigError("--metric", f"{key!r} is not an evaluation metric here; have {sorted(m)}")
        rows.append(
            {
                "label": label,
                "episodes_trained": "" if e_done is None else e_done,
                "metric": key,
                "value": float(m[key]),
                "mean_return": float(m["mean_return"]),
                "path": str(path),
            }
        )
        bar.say(f"select: {i + 1}/{len(cands)} {label}: {key} {m[key]:.4g}")
        bar.update(1)


def select(
    run_dir, episodes: int = 100, seed: int | None = None, metric: str | None = None, say=print, quiet: bool = False
) -> dict:
    """Evaluate every candidate of ``run_dir``, copy the best to ``checkpoints/best``; returns
    what selection.json holds. Its progress (a bar over the candidates on a terminal, a line per
    candidate) goes to ``say``, none of it with ``quiet``."""
    run_dir = Path(run_dir).resolve()
    if not (run_dir / "config.toml").is_file():
        raise FileNotFoundError(f"{run_dir}: not a run directory (no config.toml)")
    cands = candidates(run_dir)
    if not cands:
        raise FileNotFoundError(
            f"{run_dir}: no learner checkpoints to choose from (train with run.snapshot_every > 0 to keep snapshots)"
        )
    cfg = fconfig.load_config(run_dir / "config.toml")
    s = cfg.run.seed + VALIDATION_SEED_OFFSET if seed is None else int(seed)
    rows = []
    bar = Bar(len(cands), "snapshot", desc="select", enabled=not quiet, say=say)
    try:
        _evaluate_all(cands, rows, episodes, s, metric, run_dir, bar)
    finally:
        bar.close()
    best = max(range(len(rows)), key=lambda i: (rows[i]["value"], rows[i]["mean_return"], i))
    chosen = rows[best]
    replace_dir(run_dir / "checkpoints" / "best", lambda tmp: shutil.copytree(chosen["path"], tmp))
    out = run_dir / "select"
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    (out / "selection.csv").write_text(buf.getvalue())
    result = {
        "chosen": chosen["label"],
        "metric": chosen["metric"],
        "value": chosen["value"],
        "episodes_trained": chosen["episodes_trained"],
        "validation_seed": s,
        "validation_episodes": episodes,
        "best": str(run_dir / "checkpoints" / "best"),
        "candidates": rows,
    }
    (out / "selection.json").write_text(json.dumps(result, indent=2) + "\n")
    xs = [r["episodes_trained"] if r["episodes_trained"] != "" else r["label"] for r in rows]
    if all(isinstance(x, int) for x in xs):
        metric_vs_param(
            out / "selection.png",
            "world-episodes trained",
            chosen["metric"],
            xs,
            {"validation": [(r["value"], 0.0) for r in rows]},
            note=f"{episodes} validation episodes per point, seed {s}; chosen: {chosen['label']}",
        )
    return result
