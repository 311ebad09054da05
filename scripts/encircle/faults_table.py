"""The fault study of a trained encircle policy (docs/experiments.md §3): one table of every family.

    bash scripts/encircle/faults.sh runs/table5/encircle_maddpg_3v1_s0 runs/study/t5_maddpg_3v1 96
    python scripts/encircle/faults_table.py collect runs/study/t5_maddpg_3v1   # docs/results/encircle/faults_maddpg_3v1
    python scripts/encircle/faults_table.py                                    # its faults.md
    python scripts/encircle/faults_table.py --dir NAME collect STUDY           # another study, in
    python scripts/encircle/faults_table.py --dir NAME                         # docs/results/encircle/NAME

Each family's ``results.csv`` (made by ``fedmarl sweep --eval``: mean and 95 % Student-t
half-width over the three evaluation seeds, the run's seed + 1000, 1001, 1002) is kept in
``<dir>/<family>/``; the table has a
row per level: success, return, collision and intrusion rates.
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "encircle"
HERE = RESULTS / "faults_maddpg_3v1"  # --dir NAME picks another
FAMILIES = {  # family: (swept key, label)
    "latency": ("faults.team.latency_ms", "team latency (ms)"),
    "loss": ("faults.team.loss_p", "team loss p"),
    "bursts": ("faults.team.ge_p", "team bursts: Gilbert-Elliott p (mean burst 5)"),
    "blackout": ("faults.team.blackout_every_s", "5 s team blackouts every (s, 0 = none)"),
    "sense_latency": ("faults.sense.latency_ms", "sensing latency (ms)"),
}


def collect(study: Path, here: Path = HERE) -> None:
    for fam in FAMILIES:
        src = study / fam / "results.csv"
        if src.is_file():
            (here / fam).mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, here / fam / "results.csv")
            print(f"collected {fam}")


def table(here: Path = HERE) -> str:
    lines = [
        "| fault | level | seeds | success % | return | collision % | intrusion % |",
        "|---|---|---|---|---|---|---|",
    ]
    for fam, (key, label) in FAMILIES.items():
        f = here / fam / "results.csv"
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
    (here / "faults.md").write_text(md)
    return md


def main() -> int:
    args, here = sys.argv[1:], HERE
    if args[:1] == ["--dir"]:
        if len(args) < 2 or not args[1] or "/" in args[1]:
            print("faults_table.py: --dir takes a folder name under docs/results/encircle/", file=sys.stderr)
            return 2
        here, args = RESULTS / args[1], args[2:]
    if len(args) == 2 and args[0] == "collect":
        collect(Path(args[1]), here)
        return 0
    if args:
        print(f"faults_table.py: unknown arguments {args}; see the docstring", file=sys.stderr)
        return 2
    if not here.is_dir():
        print(f"faults_table.py: {here} does not exist (collect a study into it first)", file=sys.stderr)
        return 2
    print(table(here))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
