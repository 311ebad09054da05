"""`fedmarl report`: learning curves, a comparison table and trajectories of finished runs.

    fedmarl report RUN_DIR... [--out DIR] [--last K] [--eval-episodes N] [--seed S] [--set k=v ...]

Writes to ``--out`` (default ``RUN_DIR/report`` for one run, else ``<parent>/report-<digest>``):

    report.md                    everything below, with the pictures inline
    comparison.csv / .md         one row per run: totals, metrics over its last K episodes,
                                 episodes to convergence; and the evaluation's metrics
    learning_curves.png          every run's mean return (and success) per episode, overlaid
    curves/<run>.png             the same per run
    trajectories/<run>_best.png  the evaluation episode with the highest mean return,
    trajectories/<run>_worst.png and the one with the lowest, drawn by ``fedmarl.sim.render``
    eval/<run>/                  that evaluation (``fedmarl eval`` output)

Trajectories: each run's trained policy is evaluated (``fedmarl.coordinator.experiments.evaluate``, the debug
runtime: faults given with ``--set`` apply) with a :class:`~coordinator.experiments.evaluate.TrajectoryRecorder`
on the referee, which keeps the joint true state of every tick of every evaluated episode.
The evaluation is deterministic in (checkpoint, config, seed), so these are exactly the
episodes a replay from their seeds would give; recording them during the one evaluation run
saves running it twice. (``sim``'s ParallelEnv would replay the same episodes with perfect
links only; the runtime does it under any fault setting.)
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from fedmarl.coordinator.experiments import evaluate, plots, stats
from fedmarl.sim.render import save_episode_png

from fedmarl import config as fconfig
from fedmarl.rundir import RunDir

CURVES = "curves"
TRAJ = "trajectories"


@dataclass
class RunData:
    """A run directory's rows and totals."""

    path: Path
    name: str
    rows: list[dict]  # done episodes, in the order they finished
    outcome_keys: list[str]
    summary: dict = field(default_factory=dict)
    config: object = None


def _outcome_from_header(header: list[str]) -> list[str]:
    """The scenario's outcome columns: between ``mean_return`` and the per-UAV returns."""
    if "mean_return" not in header:
        return []
    rest = header[header.index("mean_return") + 1 :]
    return [c for c in rest if not c.startswith("return_")]


def load_run(path) -> RunData:
    """Read ``episodes.csv``, ``summary.json`` and ``config.toml`` of a run directory."""
    p = Path(path)
    ep = p / "episodes.csv"
    if not (p / "config.toml").is_file():
        raise FileNotFoundError(f"{p} is not a run directory (no config.toml)")
    rows, header = [], []
    if ep.is_file():
        with ep.open(newline="", encoding="utf-8") as f:
            r = csv.DictReader(f)
            rows = list(r)
            header = list(r.fieldnames or [])
    summary = {}
    if (p / "summary.json").is_file():
        summary = json.loads((p / "summary.json").read_text(encoding="utf-8"))
    try:
        cfg = fconfig.load_config(p / "config.toml")
    except fconfig.ConfigError:
        cfg = None
    return RunData(p, p.name, stats.done_in_order(rows), _outcome_from_header(header), summary, cfg)


def curve_window(n: int) -> int:
    """Moving-average window for ``n`` episodes: a tenth of them, between 1 and 100."""
    return max(1, min(100, n // 10))


def run_metrics(run: RunData, outcome_keys=None, last=0.2, kinds=None) -> dict:
    """Metrics of the last ``last`` episodes (a fraction or a count), episodes to convergence of
    the mean return, and the run's world steps and wall time."""
    keys = list(outcome_keys if outcome_keys is not None else run.outcome_keys)
    tail = stats.tail(run.rows, last)
    m = stats.episode_metrics(tail, keys, kinds)
    ret = [float(r["mean_return"]) for r in run.rows]
    conv = stats.convergence_episode(ret, curve_window(len(ret)), max(1, len(tail)))
    m["convergence_episode"] = float(conv) if conv is not None else math.nan
    m["world_steps"] = run.summary.get("world_steps", math.nan)
    m["wall_s"] = run.summary.get("wall_s", math.nan)
    return m


def _unique_names(runs: list[RunData]) -> None:
    seen: dict[str, int] = {}
    for r in runs:
        seen[r.name] = seen.get(r.name, 0) + 1
    for r in runs:
        if seen[r.name] > 1:
            r.name = f"{r.path.parent.name}_{r.name}"


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "\\|")  # a value must not end its table cell


def _table(rows: list[dict], cols: list[str]) -> tuple[str, str]:
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if isinstance(r.get(c), float) and not math.isfinite(r[c]) else r.get(c)) for c in cols})
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    md += ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return out.getvalue(), "\n".join(md) + "\n"


def _panels(runs: list[RunData]):
    panels = [("mean return", [(r.name, [float(x["mean_return"]) for x in r.rows]) for r in runs])]
    if any("success" in r.outcome_keys for r in runs):
        panels.append(("success", [(r.name, [float(x.get("success") or 0.0) for x in r.rows]) for r in runs]))
    return panels


def _can_eval(run: RunData) -> str | None:
    """Why the run's policy cannot be evaluated, or None."""
    if run.config is None:
        return "its config.toml does not load"
    if run.config.learner.algo == "random":
        return None
    if not (run.path / "checkpoints" / "agents").is_dir():
        return "it has no learner checkpoints"
    return None


def make_report(
    run_dirs, out=None, last="0.2", eval_episodes: int = 10, seed: int | None = None, sets=(), say=print
) -> dict:
    """Write the report; returns the paths made and the comparison rows."""
    if not run_dirs:
        raise FileNotFoundError("fedmarl report: give at least one run directory")
    last_v = stats.parse_last(last)
    runs = [load_run(p) for p in run_dirs]
    _unique_names(runs)
    if out:
        root = Path(out)
    elif len(runs) == 1:
        root = runs[0].path / "report"
    else:
        digest = hashlib.sha256("\n".join(str(r.path.resolve()) for r in runs).encode()).hexdigest()[:8]
        root = runs[0].path.parent / f"report-{digest}"
    rd = RunDir(root)
    keys: list[str] = []
    for r in runs:
        keys += [k for k in r.outcome_keys if k not in keys]
    kinds = stats.outcome_kinds([x for r in runs for x in stats.tail(r.rows, last_v)], keys)
    made = [
        plots.learning_curves(
            root / "learning_curves.png",
            _panels(runs),
            window=curve_window(max([len(r.rows) for r in runs] + [0])),
            title="learning curves",
        )
    ]
    for r in runs:
        made.append(
            plots.learning_curves(
                root / CURVES / f"{r.name}.png", _panels([r]), window=curve_window(len(r.rows)), title=r.name
            )
        )
    metrics = [
        "mean_return",
        "std_return",
        *[stats.metric_name(k, v) for k, v in kinds.items()],
        "mean_length",
        "convergence_episode",
    ]
    comp, ev_rows, traj = [], [], {}
    for r in runs:
        m = run_metrics(r, keys, last_v, kinds)
        cfg = r.config
        comp.append(
            {
                "run": r.name,
                "scenario": cfg.scenario.name if cfg else "",
                "algo": cfg.learner.algo if cfg else "",
                "status": r.summary.get("status", "unfinished"),
                "episodes_total": len(r.rows),
                "last_episodes": m["episodes"],
                **m,
            }
        )
        why = _can_eval(r) if eval_episodes > 0 else "no evaluation asked for"
        if why is not None:
            say(f"report: {r.name}: no trajectories ({why})")
            continue
        rec = evaluate.TrajectoryRecorder()
        res = evaluate.evaluate(
            r.path, sets, episodes=eval_episodes, seed=seed, out=root / "eval" / r.name, recorder=rec
        )
        ev_rows.append({"run": r.name, "seed": res["seed"], **res["metrics"]})
        chosen = res["rows"]
        if not chosen:
            continue
        best = max(chosen, key=lambda x: float(x["mean_return"]))
        worst = min(chosen, key=lambda x: float(x["mean_return"]))
        traj[r.name] = {}
        for tag, row in (("best", best), ("worst", worst)):
            w, k = int(row["world"]), int(row["episode"])
            path = save_episode_png(rec.snapshots(w, k), root / TRAJ / f"{r.name}_{tag}.png")
            made.append(path)
            traj[r.name][tag] = {
                "path": path,
                "world": w,
                "episode": k,
                "mean_return": float(row["mean_return"]),
                "outcome": {o: row.get(o) for o in res["outcome_keys"]},
            }
    cols = ["run", "scenario", "algo", "status", "episodes_total", "last_episodes", *metrics, "world_steps", "wall_s"]
    csv_text, md_text = _table(comp, cols)
    rd.write_text_atomic("comparison.csv", csv_text)
    parts = [
        f"Training: metrics over each run's last {_last(last_v)} episodes "
        "(convergence_episode: from where the moving average of the mean return stays "
        "within 10 % of its range of the final level).",
        "",
        md_text,
    ]
    if ev_rows:
        ecols = [
            "run",
            "seed",
            "episodes",
            "mean_return",
            "std_return",
            *[c for c in ev_rows[0] if c not in ("run", "seed", "episodes", "mean_return", "std_return")],
        ]
        e_csv, e_md = _table(ev_rows, ecols)
        rd.write_text_atomic("eval.csv", e_csv)
        parts += ["", f"Evaluation ({eval_episodes} episodes each, no learning, no exploration):", "", e_md]
    rd.write_text_atomic("comparison.md", "\n".join(parts))
    doc = [
        "# Report: " + ", ".join(r.name for r in runs),
        "",
        *parts,
        "",
        "## Learning curves",
        "",
        "![learning curves](learning_curves.png)",
        "",
    ]
    doc += [f"![{r.name}]({CURVES}/{r.name}.png)" for r in runs]
    if traj:
        doc += ["", "## Best and worst evaluation episode", ""]
        for name, d in traj.items():
            for tag, t in d.items():
                doc.append(
                    f"**{name}, {tag}** (world {t['world']}, episode {t['episode']}, mean return "
                    f"{t['mean_return']:.2f}): ![{name} {tag}]({TRAJ}/{name}_{tag}.png)"
                )
                doc.append("")
    rd.write_text_atomic("report.md", "\n".join(doc) + "\n")
    return {"root": root, "plots": made, "comparison": comp, "eval": ev_rows, "trajectories": traj}


def _last(last) -> str:
    return f"{100 * last:g} %" if isinstance(last, float) else str(last)
