"""Tables 2-3 of 001 from the artifacts beside this script (no runs/ needed).

    python docs/results/avoid/table.py                  # writes results.csv and table.md here
    python docs/results/avoid/table.py collect RUN_DIR  # copy a run's artifacts in (below)

Every sub-folder `<config>_s<seed>/` is what one training seed left, laid out as a run
directory that `fedmarl eval` takes: `config.toml`, `summary.json` (episodes, world-steps,
wall time), `checkpoints/agents/<uav>/` (the learner checkpoints, without replay buffers) and
`eval.json` / `eval.md` (`fedmarl eval RUN --episodes 200`: greedy, no learning, fresh seeds).
A row is one config; each figure is the mean over its training seeds with the 95 % Student-t
half-width (n/a below two seeds).
"""

from __future__ import annotations

import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from coordinator.stats import mean_ci  # noqa: E402

# The papers' success rates (001 Table 2: MAD3QN at 2-6 UAVs; Table 3: 6 UAVs, 4 obstacles).
PAPER = {"avoid_mad3qn_n2": 99.5, "avoid_mad3qn_n3": 99.5, "avoid_mad3qn_n4": 99.0, "avoid_mad3qn_n5": 98.5,
         "avoid_mad3qn_n6": 98.0, "avoid_d3qn_n6": 83.5, "avoid_madqn_n6": 86.5, "avoid_idqn_n6": 79.5,
         "avoid_random_n6": 3.0}
ORDER = list(PAPER)
# (column, eval metric, scale): success and the two collision kinds in % of episodes, then means.
COLUMNS = [("success %", "success_rate", 100.0), ("UAV-UAV collisions / episode", "collisions_uav", 1.0),
           ("UAV-obstacle collisions / episode", "collisions_obstacle", 1.0),
           ("path m", "path_length", 1.0), ("flight time s", "flight_time", 1.0)]


def metric(m: dict, key: str) -> float:
    """An eval metric under either name (``x`` for counts, ``x_rate`` for 0/1 outcomes)."""
    for k in (key, f"{key}_rate"):
        if k in m:
            return float(m[k])
    return float("nan")


def fmt(values: list[float], scale: float, digits: int) -> str:
    ci = mean_ci([v * scale for v in values])
    if ci.n == 0:
        return "–"
    hw = "n/a" if ci.n < 2 else f"{ci.half_width:.{digits}f}"
    return f"{ci.mean:.{digits}f} ± {hw}"


def collect(run_dir: Path) -> Path:
    """Copy a finished, evaluated run's small artifacts here as ``<run name>/``."""
    import shutil

    dest = HERE / run_dir.name
    (dest / "checkpoints" / "agents").mkdir(parents=True, exist_ok=True)
    for name in ("config.toml", "summary.json"):
        shutil.copy2(run_dir / name, dest / name)
    evals = sorted((run_dir / "eval").glob("*/eval.json"), key=lambda p: p.stat().st_mtime)
    if not evals:
        raise SystemExit(f"{run_dir}: no eval/*/eval.json; run `fedmarl eval {run_dir} --episodes 200` first")
    for name in ("eval.json", "eval.md"):
        shutil.copy2(evals[-1].parent / name, dest / name)
    for agent in sorted((run_dir / "checkpoints" / "agents").iterdir()):
        if not (agent / "meta.json").is_file():
            continue
        meta = json.loads((agent / "meta.json").read_text())
        target = dest / "checkpoints" / "agents" / agent.name
        if meta.get("has_buffer"):  # a stopped run kept its replay: keep the model only
            from agents.learners import load_learner

            load_learner(agent).save(target, include_buffer=False)
        else:
            shutil.copytree(agent, target, dirs_exist_ok=True)
    return dest


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "collect":
        print(collect(Path(sys.argv[2])))
        return 0
    runs = defaultdict(list)
    for d in sorted(HERE.glob("*_s[0-9]*")):
        if (d / "eval.json").is_file():
            runs[d.name.rsplit("_s", 1)[0]].append(d)
    rows = []
    for config in [c for c in ORDER if c in runs] + sorted(set(runs) - set(ORDER)):
        evals = [json.loads((d / "eval.json").read_text()) for d in runs[config]]
        sums = [json.loads((d / "summary.json").read_text()) for d in runs[config] if (d / "summary.json").is_file()]
        row = {"config": config, "seeds": " ".join(d.name.rsplit("_s", 1)[1] for d in runs[config]),
               "paper success %": PAPER.get(config, "")}
        for col, key, scale in COLUMNS:
            row[col] = fmt([metric(e["metrics"], key) for e in evals], scale, 1 if scale == 100.0 else 2)
        row["episodes trained"] = " / ".join(str(s.get("episodes", "?")) for s in sums)
        row["world-steps"] = " / ".join(f"{s.get('world_steps', 0) / 1e6:.2f} M" for s in sums)
        row["wall min"] = " / ".join(f"{s.get('wall_s', 0) / 60:.0f}" for s in sums)
        rows.append(row)
    if not rows:
        print("no <config>_s<seed>/eval.json here yet", file=sys.stderr)
        return 1
    cols = list(rows[0])
    with open(HERE / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
