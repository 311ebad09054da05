"""Tables 2-3 of 001 from the artifacts in docs/results/avoid (no runs/ needed).

    bash scripts/avoid/train.sh avoid_mad3qn_n4 1          # one cell: train, select, evaluate
    python scripts/avoid/table.py collect RUN_DIR          # copy a cell's artifacts in (below)
    python scripts/avoid/table.py                          # results.csv, table.md, the avoid page's table
    python scripts/avoid/table.py collect RUN_DIR ablations/   # an ablation's artifacts
    python scripts/avoid/table.py ablations                # ablations/results.csv and table.md

Every sub-folder `docs/results/avoid/<config>_s<seed>/` is what one training seed left:
`config.toml`, `summary.json` (episodes, world-steps, wall time), `checkpoints/best/<uav>/`
(the snapshot `fedmarl select` kept on 100 validation episodes, seed + 2000, without its replay
buffer: what `fedmarl eval` flies); `select/selection.{csv,json,png}`; `eval_test_best/` and
`eval_test_final/` (`fedmarl eval ... --episodes 200 --seed 1000`: greedy, no learning, the test
episodes, of the selected snapshot and of the last network; the last network itself is not
kept). A row is one config; each figure is the mean over its training seeds with the 95 %
Student-t half-width (n/a below two seeds); its `zoo` column names the row of
docs/results/zoo.toml whose entries re-fly the selected policy of each seed.
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from collections import defaultdict
from pathlib import Path

from fedmarl.coordinator.experiments.stats import mean_ci

ROOT = Path(__file__).resolve().parents[2]
HERE = ROOT / "docs" / "results" / "avoid"
PAGE = ROOT / "docs" / "results" / "avoid.md"

# The papers' success rates (001 Table 2: MAD3QN at 2-6 UAVs; Table 3: 6 UAVs, 4 obstacles).
PAPER = {
    "avoid_mad3qn_n2": 99.5,
    "avoid_mad3qn_n3": 99.5,
    "avoid_mad3qn_n4": 99.0,
    "avoid_mad3qn_n5": 98.5,
    "avoid_mad3qn_n6": 98.0,
    "avoid_d3qn_n6": 83.5,
    "avoid_madqn_n6": 86.5,
    "avoid_idqn_n6": 79.5,
    "avoid_random_n6": 3.0,
}
ORDER = list(PAPER)
# (column, eval metric, scale) of the selected policy's test evaluation.
COLUMNS = [
    ("UAV-UAV collisions / episode", "collisions_uav", 1.0),
    ("UAV-obstacle collisions / episode", "collisions_obstacle", 1.0),
    ("path m", "path_length", 1.0),
    ("flight time s", "flight_time", 1.0),
]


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


def _copy_learners(src: Path, dest: Path) -> None:
    """Learner checkpoints without replay buffers."""
    for agent in sorted(src.iterdir()):
        if not (agent / "meta.json").is_file():
            continue
        target = dest / agent.name
        if json.loads((agent / "meta.json").read_text()).get("has_buffer"):
            from fedmarl.agents.learners import load_learner

            load_learner(agent).save(target, include_buffer=False)
        else:
            shutil.copytree(agent, target, dirs_exist_ok=True)


def collect(run_dir: Path, root: Path = HERE) -> Path:
    """Copy a trained, selected and evaluated cell's small artifacts into ``root`` as ``<config>_s<seed>/``."""
    name = "avoid_" + run_dir.name if not run_dir.name.startswith("avoid_") else run_dir.name
    dest = root / name
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    for f in ("config.toml", "summary.json"):
        shutil.copy2(run_dir / f, dest / f)
    if (run_dir / "checkpoints" / "best").is_dir():  # the selected snapshot; the last network is not kept
        _copy_learners(run_dir / "checkpoints" / "best", dest / "checkpoints" / "best")
    if (run_dir / "select").is_dir():
        (dest / "select").mkdir()
        for f in ("selection.csv", "selection.json", "selection.png"):
            if (run_dir / "select" / f).is_file():
                shutil.copy2(run_dir / "select" / f, dest / "select" / f)
    for ev in ("eval_test_best", "eval_test_final"):
        if (run_dir / ev / "eval.json").is_file():
            (dest / ev).mkdir()
            for f in ("eval.json", "eval.md"):
                shutil.copy2(run_dir / ev / f, dest / ev / f)
    return dest


def _eval(d: Path, kind: str) -> dict | None:
    p = d / f"eval_test_{kind}" / "eval.json"
    return json.loads(p.read_text())["metrics"] if p.is_file() else None


def main() -> int:
    if len(sys.argv) in (3, 4) and sys.argv[1] == "collect":
        print(collect(Path(sys.argv[2]), HERE / sys.argv[3] if len(sys.argv) == 4 else HERE))
        return 0
    root = HERE / sys.argv[1] if len(sys.argv) == 2 else HERE
    runs = defaultdict(list)
    for d in sorted(root.glob("avoid_*_s[0-9]*")):
        if (d / "eval_test_final" / "eval.json").is_file():
            runs[d.name.rsplit("_s", 1)[0]].append(d)
    rows = []
    for config in [c for c in ORDER if c in runs] + sorted(set(runs) - set(ORDER)):
        ds = runs[config]
        best = [_eval(d, "best") or _eval(d, "final") for d in ds]  # random: no learner, no selection
        final = [_eval(d, "final") for d in ds]
        sums = [json.loads((d / "summary.json").read_text()) for d in ds]
        chosen = []
        for d in ds:
            sel = d / "select" / "selection.json"
            chosen.append(str(json.loads(sel.read_text())["episodes_trained"]) if sel.is_file() else "–")
        row = {
            "config": config,
            "seeds": " ".join(d.name.rsplit("_s", 1)[1] for d in ds),
            "paper success %": PAPER.get(config, ""),
            "success % (selected)": fmt([metric(m, "success") for m in best], 100.0, 1),
            "success % (last)": fmt([metric(m, "success") for m in final], 100.0, 1),
            "per seed (selected / last)": " · ".join(
                f"{100 * metric(b, 'success'):.1f} / {100 * metric(f, 'success'):.1f}" for b, f in zip(best, final)
            ),
        }
        for col, key, scale in COLUMNS:
            row[col] = fmt([metric(m, key) for m in best], scale, 2)
        row["selected at episode"] = " / ".join(chosen)
        val, stable = [], []
        for d in ds:
            sel = d / "select" / "selection.csv"
            if sel.is_file():
                with open(sel, newline="") as f:
                    cands = list(csv.DictReader(f))
                val.append(max(float(c["value"]) for c in cands))
                stable.append(f"{sum(float(c['value']) >= 0.9 for c in cands)}/{len(cands)}")
        row["validation % (selected)"] = fmt(val, 100.0, 1) if val else "–"
        row["snapshots ≥ 90 %"] = " / ".join(stable) or "–"
        row["world-steps"] = " / ".join(f"{s.get('world_steps', 0) / 1e6:.2f} M" for s in sums)
        row["wall min"] = " / ".join(f"{s.get('wall_s', 0) / 60:.0f}" for s in sums)
        if root == HERE:
            row["zoo"] = f"`{config.replace('_', '-')}`"
        rows.append(row)
    if not rows:
        print("no <config>_s<seed>/eval_test_final/eval.json here yet", file=sys.stderr)
        return 1
    cols = list(rows[0])
    with open(root / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    (root / "table.md").write_text("\n".join(lines) + "\n")
    if root == HERE:
        _into_page("\n".join(lines))
    print("\n".join(lines))
    return 0


def _into_page(md: str) -> None:
    """The table into docs/results/avoid.md between ``<!-- avoid-table -->`` markers."""
    text = PAGE.read_text() if PAGE.is_file() else ""
    start, end = "<!-- avoid-table -->", "<!-- /avoid-table -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        print(f"{PAGE} has no {start} … {end}: table.md only", file=sys.stderr)
        return
    PAGE.write_text(text[: i + len(start)] + "\n" + md.strip() + "\n" + text[j:])


if __name__ == "__main__":
    sys.exit(main())
