"""The avoid_v0 fault study's compact table from the sweeps' results.csv beside this script.

    python docs/results/avoid_faults/table.py     # writes table.md here

Each `<family>/results.csv` is what `fedmarl sweep --eval` wrote (mean and 95 % CI over the
three evaluation seeds of 100 episodes each); `<family>/plots/` are its plots.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
FAMILIES = {
    "latency": "faults.team.latency_ms",
    "loss": "faults.team.loss_p",
    "ge": "faults.team.ge_p",
    "blackout": "faults.team.blackout_duration_s",
}
# (column, metric): the sweeps name a 0/1 outcome `<key>_rate` and a count `<key>`.
METRICS = [
    ("success", "success_rate"),
    ("UAV-UAV collisions / episode", "collisions_uav"),
    ("UAV-obstacle collisions / episode", "collisions_obstacle"),
    ("mean return", "mean_return"),
]


def cell(row: dict, key: str) -> str:
    for k in (key, f"{key}_rate"):
        if f"{k}_mean" in row and row[f"{k}_mean"] != "":
            m, hw = float(row[f"{k}_mean"]), row.get(f"{k}_ci95", "")
            return f"{m:.3f} ± {float(hw):.3f}" if hw not in ("", "nan") else f"{m:.3f}"
    return "–"


def main() -> int:
    lines = ["| fault | value | " + " | ".join(c for c, _ in METRICS) + " |", "|" + "---|" * (2 + len(METRICS))]
    for family, key in FAMILIES.items():
        path = HERE / family / "results.csv"
        if not path.is_file():
            continue
        with open(path, newline="") as f:
            rows = sorted(csv.DictReader(f), key=lambda r: float(r[key]))
        for r in rows:
            lines.append(f"| {family} | {r[key]} | " + " | ".join(cell(r, m) for _, m in METRICS) + " |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
