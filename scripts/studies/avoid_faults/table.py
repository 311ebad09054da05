"""The avoid_v0 fault study's tables from the sweeps' results.csv files in docs/results/avoid_faults.

    python scripts/studies/avoid_faults/table.py     # writes every table.md / trained.md there

Two policies were swept (docs/experiments.md, section 4):

- ``best_mad3qn_n6_s0/``: the selected 6-UAV MAD3QN policy of the second avoid stop
  (``docs/results/avoid/avoid_mad3qn_n6_s0/checkpoints/best``, 99.5 % on the 200 test
  episodes). Its sweeps are ``best_mad3qn_n6_s0/<family>/``; ``best_mad3qn_n6_s0/trained_perfect``
  and ``trained_degraded`` fly it and the policy trained under degraded team links
  (``best_mad3qn_n6_degraded_s0/``, the run directory) on perfect and degraded links.
  Tables: ``best_mad3qn_n6_s0/table.md`` and ``best_mad3qn_n6_s0/trained.md``;
  ``compare.md`` sets both policies side by side, cell by cell.
- an earlier 85.5 % policy (its weights no longer kept): its sweeps are ``<family>/`` here,
  its trained comparison ``trained_mad3qn_n6_s0`` / ``trained_mad3qn_n6_degraded_s0``. Tables:
  ``table.md`` and ``trained.md`` here.

Each ``results.csv`` is what ``fedmarl sweep --eval`` wrote (mean and 95 % CI, Student t, over
the three evaluation seeds of 100 episodes each), ``cells.csv`` its per-seed rows (the "failed
episodes" column pools them; the first policy's sweeps predate it and show "–");
``<family>/plots/`` are its plots. ``scripts/studies/avoid_faults/run.sh`` made and copied
everything in ``best_mad3qn_n6_s0/``.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[3] / "docs" / "results" / "avoid_faults"
FAMILIES = {
    "latency": "faults.team.latency_ms",
    "loss": "faults.team.loss_p",
    "ge": "faults.team.ge_p",
    "blackout": "faults.team.blackout_duration_s",
    "blind": "faults.team.loss_p",
}  # the diagnostic: a team that hears (almost) nothing of itself
# (column, metric): the sweeps name a 0/1 outcome `<key>_rate` and a count `<key>`.
METRICS = [
    ("success", "success_rate"),
    ("UAV-UAV collisions / episode", "collisions_uav"),
    ("UAV-obstacle collisions / episode", "collisions_obstacle"),
    ("mean return", "mean_return"),
]
# (folder of the fault sweeps, [(trained-comparison folder, "trained on" label)])
STUDIES = [
    (
        HERE,
        [
            ("trained_mad3qn_n6_s0", "perfect links (5,000 episodes)"),
            ("trained_mad3qn_n6_degraded_s0", "degraded links (2,268 episodes)"),
        ],
    ),
    (
        HERE / "best_mad3qn_n6_s0",
        [
            ("trained_perfect", "perfect links (5,000 episodes, selected)"),
            ("trained_degraded", "degraded links (5,000 episodes, selected)"),
        ],
    ),
]


def cell(row: dict, key: str) -> str:
    for k in (key, f"{key}_rate"):
        if f"{k}_mean" in row and row[f"{k}_mean"] != "":
            m, hw = float(row[f"{k}_mean"]), row.get(f"{k}_ci95", "")
            return f"{m:.3f} ± {float(hw):.3f}" if hw not in ("", "nan") else f"{m:.3f}"
    return "–"


def read(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def failed(folder: Path, key: str) -> dict[str, tuple[int, int]]:
    """value -> (failed episodes, episodes), pooled over the evaluation seeds of ``cells.csv``."""
    path = folder / "cells.csv"
    out: dict[str, tuple[int, int]] = {}
    if not path.is_file():
        return out
    for r in read(path):
        n = int(float(r["episodes"]))
        f, t = out.get(r[key], (0, 0))
        out[r[key]] = (f + round((1.0 - float(r["success_rate"])) * n), t + n)
    return out


def fault_table(folder: Path) -> list[str]:
    lines = [
        "| fault | value | " + " | ".join(c for c, _ in METRICS) + " | failed episodes |",
        "|" + "---|" * (3 + len(METRICS)),
    ]
    for family, key in FAMILIES.items():
        path = folder / family / "results.csv"
        if not path.is_file():
            continue
        fails = failed(folder / family, key)
        for r in sorted(read(path), key=lambda r: float(r[key])):
            f, n = fails.get(r[key], (None, None))
            lines.append(
                f"| {family} | {r[key]} | "
                + " | ".join(cell(r, m) for _, m in METRICS)
                + (f" | {f} / {n} |" if f is not None else " | – |")
            )
    return lines


def trained_table(folder: Path, cells: list[tuple[str, str]]) -> list[str]:
    lines = [
        "| trained on | success, perfect links | success, degraded links "
        "| UAV–UAV collisions / episode, perfect | UAV–UAV collisions / episode, degraded "
        "| UAV–obstacle collisions / episode, perfect | UAV–obstacle collisions / episode, degraded |",
        "|" + "---|" * 7,
    ]
    for name, label in cells:
        path = folder / name / "results.csv"
        if not path.is_file():
            continue
        by = {r["faults.team"]: r for r in read(path)}
        p, d = by.get("perfect", {}), by.get("degraded", {})
        lines.append(
            f"| {label} | {cell(p, 'success_rate')} | {cell(d, 'success_rate')} "
            f"| {cell(p, 'collisions_uav')} | {cell(d, 'collisions_uav')} "
            f"| {cell(p, 'collisions_obstacle')} | {cell(d, 'collisions_obstacle')} |"
        )
    return lines


def compare_table(first: Path, best: Path) -> list[str]:
    """Both policies cell by cell: success and UAV-UAV / UAV-obstacle collisions per episode."""
    lines = [
        "| fault | value | success, first policy | success, selected policy "
        "| UAV–UAV collisions / episode, first | UAV–UAV, selected "
        "| UAV–obstacle collisions / episode, first | UAV–obstacle, selected |",
        "|" + "---|" * 8,
    ]
    for family, key in FAMILIES.items():
        a, b = first / family / "results.csv", best / family / "results.csv"
        if not (a.is_file() and b.is_file()):
            continue
        ra, rb = {float(r[key]): r for r in read(a)}, {float(r[key]): r for r in read(b)}
        for v in sorted(set(ra) & set(rb)):
            x, y = ra[v], rb[v]
            lines.append(
                f"| {family} | {x[key]} | {cell(x, 'success_rate')} | {cell(y, 'success_rate')} "
                f"| {cell(x, 'collisions_uav')} | {cell(y, 'collisions_uav')} "
                f"| {cell(x, 'collisions_obstacle')} | {cell(y, 'collisions_obstacle')} |"
            )
    return lines


def main() -> int:
    for folder, cells in STUDIES:
        if not folder.is_dir():
            continue
        for name, lines in (("table.md", fault_table(folder)), ("trained.md", trained_table(folder, cells))):
            if len(lines) <= 2:
                continue
            (folder / name).write_text("\n".join(lines) + "\n")
            print(f"## {(folder / name).relative_to(HERE.parents[2])}\n")
            print("\n".join(lines) + "\n")
    lines = compare_table(HERE, HERE / "best_mad3qn_n6_s0")
    (HERE / "compare.md").write_text("\n".join(lines) + "\n")
    print("## docs/results/avoid_faults/compare.md\n\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
