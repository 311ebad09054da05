"""Tables 4, 5 and 6 of 002 from trained dogfight runs: win / loss / draw, duration, accuracy, kills.

    bash scripts/dogfight/train.sh SEED [EPISODES]      # one training seed, in runs/dogfight
    python scripts/dogfight/tables.py eval RUN ...      # the evaluation cells of each run
    python scripts/dogfight/tables.py eval --sample --cells vs_random,vs_medium RUN ...
    python scripts/dogfight/tables.py collect RUN ...   # their artifacts in docs/results/dogfight/mix2/
    python scripts/dogfight/tables.py                   # results.csv, tables.md there, and the dogfight page
    python scripts/dogfight/tables.py --dir NAME ...    # another set of seeds, in docs/results/dogfight/NAME/

Each cell is `fedmarl eval RUN --episodes 100 --seed 1000` (greedy, no learning) of the run's
last learner with one change: the opponent (Table 4: random, the rule-based levels, and the
policy itself — red flying the same policy, "MADRL vs MADRL") or, for Table 5, the team size
(1v1, 2v2, 7v7, 10v10 against the rule-based red, the 5v5 policy flown zero-shot by every blue
fighter) or, for Table 6, what both teams sense (observation delay, sensor range). A row is a
cell; each figure is the mean over the training seeds with the 95 % Student-t half-width (n/a
below two). Win / loss / draw are blue's, in % of episodes.

With ``--sample`` a cell is `fedmarl eval --sample` instead, in ``RUN/eval_sampled_<cell>/``:
every fighter's actions drawn from the PPO policy's distribution, as in training and as
ML-Agents' inference does by default (the paper trained with ML-Agents), not its mode. The
tables then show both, the sampled rows marked. Each row's ``zoo`` column names the row of
docs/results/zoo.toml whose entries (one per seed) re-fly that cell's evaluation.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

from fedmarl.coordinator.experiments.evaluate import evaluated_rows
from fedmarl.coordinator.experiments.stats import mean_ci

ROOT = Path(__file__).resolve().parents[2]
HERE = ROOT / "docs" / "results" / "dogfight"
FINAL = "mix2"  # the published set of seeds (the default --dir); its tables go into the page too
PAGE = ROOT / "docs" / "results" / "dogfight.md"

EPISODES, SEED = 100, 1000
# cell -> the `--set`s of its evaluation
CELLS = {
    "vs_random": ["scenario.red_policy=random"],
    "vs_easy": ["scenario.red_policy=easy"],
    "vs_medium": ["scenario.red_policy=medium"],
    "vs_hard": ["scenario.red_policy=hard"],
    "vs_self": ["scenario.red_agents=true", "run.self_play_every=1"],
    # Table 5 flies the 5v5 policy on both sides (its "5 vs. 5 (trained)" row is Table 4's MADRL vs MADRL)
    **{
        f"size_{k}v{k}": [
            "scenario.red_agents=true",
            "run.self_play_every=1",
            f"scenario.n_blue={k}",
            f"scenario.n_red={k}",
        ]
        for k in (1, 2, 7, 10)
    },
}
# Table 6's two rows that change what a frozen policy sees (both teams alike, red at its default
# medium, named so that a policy trained against a mix of levels is evaluated against medium
# too): the paper gives neither value, these are ours. A delay of 5 ticks is 0.5 s of
# observation latency on hostiles; a detection range of 12 u is just beyond the weapon's 10 u
# and below the 22 u between the teams at the start, so both sides must search before they shoot.
CELLS |= {
    "t6_delay": ["scenario.red_policy=medium", "scenario.sensor_delay=5"],
    "t6_partial": ["scenario.red_policy=medium", "scenario.detection_range=12"],
}
TABLE4 = ["vs_self", "vs_hard", "vs_medium", "vs_easy", "vs_random"]
TABLE6 = ["vs_medium", "t6_delay", "t6_partial"]
TABLE5 = ["size_1v1", "size_2v2", "vs_self", "size_7v7", "size_10v10"]
# The paper's team A win / loss / draw % (002 Tables 4 and 5; its "rule-based" opponent, one
# level, set beside our medium, red's default).
PAPER = {
    "vs_self": (25, 60, 15),
    "vs_medium": (36, 52, 12),
    "vs_random": (89, 0, 11),
    "size_1v1": (0, 4, 96),
    "size_2v2": (69, 10, 21),
    "size_7v7": (26, 66, 8),
    "size_10v10": (14, 78, 8),
    "t6_delay": (22, 62, 16),
    "t6_partial": (60, 14, 26),
}


def eval_dir(run: Path, cell: str, sample: bool = False) -> Path:
    return run / (f"eval_sampled_{cell}" if sample else f"eval_{cell}")


def evaluate(run: Path, sample: bool = False, cells: list[str] | None = None) -> None:
    """Every cell (or ``cells``) of one trained run, into ``RUN/eval_<cell>/`` (kept if already
    there); with ``sample``, actions drawn from the policy, into ``RUN/eval_sampled_<cell>/``."""
    for cell in cells or list(CELLS):
        out = eval_dir(run, cell, sample)
        if (out / "eval.json").is_file():
            continue
        args = [sys.executable, "-m", "fedmarl", "eval", str(run), "--episodes", str(EPISODES)]
        args += ["--seed", str(SEED), "--out", str(out)] + [x for s in CELLS[cell] for x in ("--set", s)]
        subprocess.run(args + (["--sample"] if sample else []), cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        keep_small(out)
        print(f"{run.name} {cell}{' sampled' if sample else ''} done")


def keep_small(out: Path) -> None:
    """Of an evaluation's directory, what the tables read (eval.json, episodes.csv)."""
    for f in out.iterdir():
        if f.name not in ("eval.json", "episodes.csv"):
            shutil.rmtree(f) if f.is_dir() else f.unlink()


def cell_figures(path: Path) -> dict[str, float]:
    """Blue's win / loss / draw % and the per-episode means of one evaluation's episodes."""
    rows = evaluated_rows(path)[1]  # exactly the evaluated episodes
    n = len(rows)
    win = sum(float(r["winner"]) > 0 for r in rows)
    loss = sum(float(r["winner"]) < 0 for r in rows)

    def mean(key):
        vals = [float(r[key]) for r in rows if r[key] not in ("", "nan")]
        return sum(vals) / len(vals) if vals else float("nan")

    shots = sum(float(r["blue_shots"]) for r in rows)
    hits = sum(float(r["blue_hits"]) for r in rows)
    return {
        "win %": 100 * win / n,
        "loss %": 100 * loss / n,
        "draw %": 100 * (n - win - loss) / n,
        "duration s": mean("duration"),
        "accuracy %": 100 * hits / shots if shots else float("nan"),
        "kills / episode": mean("blue_kills"),
        "losses / episode": mean("red_kills"),
        "episodes": n,
    }


def zoo_id(cell: str, sample: bool) -> str:
    """The zoo row of a cell: ``vs_random`` sampled -> ``dogfight-vs-random-sampled``."""
    return "dogfight-" + cell.replace("_", "-") + ("-sampled" if sample else "")


def collect(run: Path, root: Path = HERE / FINAL) -> None:
    """A run's small artifacts in ``root`` (the published seeds: mix2/): config, summary, the last
    learner's policy (what `fedmarl eval` flies: no critic, optimizer or rollout), evaluations."""
    dest = root / run.name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("config.toml", "summary.json"):
        shutil.copy2(run / f, dest / f)
    src = run / "checkpoints" / "agents"
    for agent in sorted(p for p in src.iterdir() if (p / "meta.json").is_file()):
        from fedmarl.agents.policy import export_policy  # the actor alone: 2 of the checkpoint's 17 MB

        export_policy(agent, dest / "checkpoints" / "agents" / agent.name)
    for cell in CELLS:
        for sample in (False, True):
            e = eval_dir(run, cell, sample)
            if (e / "eval.json").is_file():
                eval_dir(dest, cell, sample).mkdir(exist_ok=True)
                for f in ("eval.json", "episodes.csv"):
                    shutil.copy2(e / f, eval_dir(dest, cell, sample) / f)


def table(root: Path = HERE / FINAL) -> None:
    """Tables 4, 5 and 6 over the runs collected in ``root`` (tables.md and results.csv there;
    for the published set, the dogfight page's tables too)."""
    runs = sorted(p for p in root.iterdir() if p.is_dir() and (p / "summary.json").is_file())
    per_cell = defaultdict(list)  # (cell, sampled) -> one figure dict per seed
    seeds = defaultdict(list)  # (cell, sampled) -> the training seed of each
    for run in runs:
        seed = tomllib.loads((run / "config.toml").read_text())["run"]["seed"]
        for cell in CELLS:
            for sample in (False, True):
                if (eval_dir(run, cell, sample) / "episodes.csv").is_file():
                    per_cell[cell, sample].append(cell_figures(eval_dir(run, cell, sample)))
                    seeds[cell, sample].append(seed)
    keys = ["win %", "loss %", "draw %", "duration s", "accuracy %", "kills / episode", "losses / episode"]
    lines, out = [], []
    tables = (
        ("Table 4: against each opponent (5v5)", TABLE4),
        ("Table 5: zero-shot team sizes", TABLE5),
        ("Table 6: what the policy sees, against medium (the paper's reference row is 16/70/14)", TABLE6),
    )
    for title, cells in tables:
        head = "| cell | seeds | paper W/L/D % | " + " | ".join(keys) + " | win % per seed | zoo |"
        lines += [f"### {title}", "", head, "|" + "---|" * (len(keys) + 5)]
        for cell in cells:
            for sample in (False, True):
                figs = per_cell.get((cell, sample), [])
                if sample and not figs:
                    continue
                cis = {k: mean_ci([f[k] for f in figs]) for k in keys}
                fmt = [
                    f"{c.mean:.1f} ± {'n/a' if c.n < 2 else f'{c.half_width:.1f}'}" if c.n else "–"
                    for c in cis.values()
                ]
                paper = "/".join(map(str, PAPER[cell])) if cell in PAPER else ""
                name = f"{cell}, sampled" if sample else cell
                per_seed = ", ".join(f"{f['win %']:.0f}" for f in figs)
                sd = " ".join(map(str, seeds[cell, sample]))
                lines.append(
                    f"| {name} | {sd} | {paper} | " + " | ".join(fmt) + f" | {per_seed} | `{zoo_id(cell, sample)}` |"
                )
                out.append(
                    {"cell": cell, "actions": "sampled" if sample else "greedy", "seeds": len(figs)}
                    | {k: cis[k].mean for k in keys}
                )
        lines.append("")
    (root / "tables.md").write_text("\n".join(lines))
    if root.resolve() == (HERE / FINAL).resolve():
        _into_page("\n".join(lines))
    with open(root / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["cell", "actions", "seeds", *keys])
        w.writeheader()
        w.writerows(out)
    print("\n".join(lines))
    summaries = {r.name: json.loads((r / "summary.json").read_text()) for r in runs}
    for name, s in summaries.items():
        print(f"{name}: {s.get('world_steps', 0):,} world-steps, {s.get('wall_s', 0) / 60:.0f} min")


def _into_page(md: str) -> None:
    """The tables into docs/results/dogfight.md between ``<!-- dogfight-tables -->`` markers."""
    text = PAGE.read_text() if PAGE.is_file() else ""
    start, end = "<!-- dogfight-tables -->", "<!-- /dogfight-tables -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        print(f"{PAGE} has no {start} … {end}: tables.md only", file=sys.stderr)
        return
    PAGE.write_text(text[: i + len(start)] + "\n" + md.strip() + "\n" + text[j:])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="table", choices=("table", "eval", "collect"))
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("--sample", action="store_true", help="eval: actions drawn from the policy (fedmarl eval --sample)")
    ap.add_argument("--cells", help="eval: comma-separated cells (default: all)")
    ap.add_argument(
        "--dir", default=FINAL, help=f"collect into / table from this folder of docs/results/dogfight (default {FINAL})"
    )
    a = ap.parse_intermixed_args(argv)  # (flags between the verb and the runs)
    cells = a.cells.split(",") if a.cells else None
    unknown = sorted(set(cells or ()) - set(CELLS))
    if unknown:
        ap.error(f"unknown cells {unknown}; expected some of {sorted(CELLS)}")
    if a.dir != FINAL and a.what == "eval":
        ap.error("--dir is for collect and table; eval writes into each RUN")
    root = HERE / a.dir
    if a.what == "collect":
        root.mkdir(exist_ok=True)
    elif a.what == "table" and not root.is_dir():
        ap.error(f"--dir {a.dir}: no folder {root}")
    if a.what == "table":
        table(root)
    for run in a.runs:
        if a.what == "eval":
            evaluate(run, a.sample, cells)
        else:
            collect(run, root)


if __name__ == "__main__":
    main()
