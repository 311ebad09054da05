"""Issue 14, item 4: the fault study of a trained 3v1 policy (docs/experiments.md §3c).

    bash docs/results/encircle/faults.sh runs/table5/encircle_maddpg_3v1_s0 runs/study/t5_maddpg_3v1 96
    python docs/results/encircle/faults_table.py collect runs/study/t5_maddpg_3v1   # results here
    python docs/results/encircle/faults_table.py                                    # faults.md

Each family's ``results.csv`` (made by ``fedmarl sweep --eval``: mean and 95 % Student-t
half-width over the evaluation seeds 1000-1002) is kept in ``HERE/<family>/``; the table has a
row per level: success, return, collision and intrusion rates.
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent / "faults_maddpg_3v1"
FAMILIES = {  # family: (swept key, label)
    "latency": ("faults.team.latency_ms", "team latency (ms)"),
    "loss": ("faults.team.loss_p", "team loss p"),
    "bursts": ("faults.team.ge_p", "team bursts: Gilbert-Elliott p (mean burst 5)"),
    "blackout": ("faults.team.blackout_every_s", "5 s team blackouts every (s, 0 = none)"),
    "sense_latency": ("faults.sense.latency_ms", "sensing latency (ms)"),
}


def collect(study: Path) -> None:
    for fam in FAMILIES:
        src = study / fam / "results.csv"
        if src.is_file():
            (HERE / fam).mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, HERE / fam / "results.csv")
            print(f"collected {fam}")


def table() -> str:
    lines = [
        "| fault | level | seeds | success % | return | collision % | intrusion % |",
        "|---|---|---|---|---|---|---|",
    ]
    for fam, (key, label) in FAMILIES.items():
        f = HERE / fam / "results.csv"
        if not f.is_file():
            continue
        with open(f) as fh:
            for r in csv.DictReader(fh):
                pct = [
                    f"{100 * float(r[m + '_mean']):.1f} ± {100 * float(r[m + '_ci95']):.1f}"
                    for m in ("success_rate", "collision_rate", "intrusion_rate")
                ]
                ret = f"{float(r['mean_return_mean']):.1f} ± {float(r['mean_return_ci95']):.1f}"
                lines.append(f"| {label} | {r[key]} | {r['seeds']} | {pct[0]} | {ret} | {pct[1]} | {pct[2]} |")
    md = "\n".join(lines) + "\n"
    (HERE / "faults.md").write_text(md)
    return md


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "collect":
        collect(Path(sys.argv[2]))
        return 0
    print(table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
