"""MAD3QN's learning speed at 4 UAVs, `debug` beside `run`, from docs/results/avoid/bench.

    python benchmarks/bench_learning.py --config avoid_mad3qn_n4 --episodes 2500 \
        --out runs/bench_avoid/n4 --json runs/bench_avoid/bench.json      # bench.json, bench.log
    python scripts/avoid/table.py collect runs/bench_avoid/mad3qn_n4_{run,debug}_s0 bench
    python scripts/avoid/bench_table.py                                   # docs/results/avoid/bench/bench.md

`bench.json` is the benchmark's output; each mode's training figures (ticks, world-steps, wall
time) are its run's own `summary.json`, copied with the run into `avoid_mad3qn_n4_<mode>_s0/`
(`bench.json`'s `wall_s` of this run still counted the snapshots' greedy evaluations, which
came after the training; the script now reports the training alone).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[2] / "docs" / "results" / "avoid" / "bench"


def main() -> int:
    bench = json.loads((HERE / "bench.json").read_text())
    lines = [
        "| mode | variant | world-steps/s | ms / tick | training wall s (2,500 episodes) | world-steps | "
        f"first snapshot ≥ {bench['target']:.0%} greedy (100 validation episodes) | its greedy success | "
        "episodes to it | world-steps to it | wall s to it | federation rounds |",
        "|" + "---|" * 12,
    ]
    variant = {
        "debug": "one shared network and replay (`learner.shared`)",
        "run": "one process per UAV, own replay, FedAvg of Q and target nets every 5 ticks",
    }
    for r in bench["results"]:
        s = json.loads((HERE / f"avoid_mad3qn_n4_{r['mode']}_s0" / "summary.json").read_text())
        hit = r["reached"] or {}
        lines.append(
            f"| {r['mode']} | {variant[r['mode']]} | {s['world_steps_per_s']:.0f} | "
            f"{1e3 * s['wall_s'] / s['ticks']:.0f} | {s['wall_s']:.0f} | {s['world_steps'] / 1e6:.2f} M | "
            f"{'e_' + format(hit['episodes'], '07d') if hit else 'not reached'} | "
            f"{100 * hit['greedy_success']:.0f} % | {hit.get('episodes', '–')} | "
            f"{hit['world_steps'] / 1e6:.2f} M | {hit['wall_s']:.0f} | {s.get('rounds', 0)} |"
            if hit
            else f"| {r['mode']} | not reached | | | | |"
        )
    (HERE / "bench.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
