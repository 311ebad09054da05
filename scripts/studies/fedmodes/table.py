"""The federation-modes study's tables and plots, from the artifacts in docs/results/fedmodes.

    bash scripts/studies/fedmodes/run.sh                 # every sweep, in runs/fedmodes
    python scripts/studies/fedmodes/table.py collect     # each sweep's small artifacts: docs/results/fedmodes
    python scripts/studies/fedmodes/table.py             # table.md, success_vs_*.png, staleness.png there

Each sub-folder `<variant>-<factor>/` is what one `fedmarl sweep` left: its `results.csv` /
`results.md` (mean and 95 % CI over the seeds per grid point, the last 20 % of each cell's
episodes), `cells.csv` (one row per cell), `staleness.csv` (how many aggregated updates had
each staleness, per cell, from its rounds.csv) and, per cell, its `config.toml` and
`summary.json`. The trained models stay in runs/fedmodes (``fedmarl eval CELL --policy global``).
The latency sweeps have no 0 point: it is the loss sweep's loss 0 cell (no fault at all).
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from collections import Counter, defaultdict
from pathlib import Path

from fedmarl.coordinator.experiments.stats import mean_ci, staleness_values

ROOT = Path(__file__).resolve().parents[3]
HERE = ROOT / "docs" / "results" / "fedmodes"

RUNS = ROOT / "runs" / "fedmodes"
VARIANTS = [
    ("sync", "sync rounds (quorum 1.0)"),
    ("partial", "sync, partial rounds"),
    ("async", "async (FedAsync)"),
    ("buffered", "buffered (FedBuff, K = 2)"),
]
FACTORS = [
    ("loss", "faults.fed.loss_p", "fed-link loss p"),
    ("latency", "faults.fed.latency_ms", "fed-link latency (ms)"),
]
METRICS = [
    ("success_rate", "success, last 20 % of the episodes (%)", 100.0, "{:.1f}"),
    ("whole_success", "success over every episode (%): how fast it learned", 100.0, "{:.1f}"),
    ("mean_return", "mean return, last 20 %", 1.0, "{:.1f}"),
    ("fed_quorum_rate", "rounds with a new model", 100.0, "{:.0f} %"),
    ("fed_staleness_mean", "mean staleness", 1.0, "{:.2f}"),
]


def _read(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def collect(runs: Path = RUNS) -> None:
    for sweep in sorted(p for p in runs.iterdir() if (p / "sweep.json").is_file()):
        dst = HERE / sweep.name
        if dst.exists():
            shutil.rmtree(dst)
        dst.mkdir()
        for f in ("results.csv", "results.md", "cells.csv", "sweep.json"):
            if (sweep / f).is_file():
                shutil.copy2(sweep / f, dst / f)
        hist = []
        for cell in json.loads((sweep / "sweep.json").read_text())["cells"]:
            src = sweep / cell["dir"]
            if not (src / "summary.json").is_file():
                continue
            out = dst / cell["dir"]
            out.mkdir()
            for f in ("config.toml", "summary.json"):
                shutil.copy2(src / f, out / f)
            # (no weights: docs/ keeps the study's tables and configs, under its size budget)
            counts = Counter(staleness_values(_read(src / "rounds.csv")))
            value = next(iter(cell["params"].values()))
            hist += [
                {"cell": cell["dir"], "value": value, "seed": cell["seed"], "staleness": t, "count": n}
                for t, n in sorted(counts.items())
            ]
        with open(dst / "staleness.csv", "w", newline="") as f:
            w = csv.DictWriter(f, ["cell", "value", "seed", "staleness", "count"])
            w.writeheader()
            w.writerows(hist)
        print(f"collected {sweep.name}")


def _points() -> dict:
    """(variant, factor) -> fault value -> results.csv row (the latency sweeps get the loss
    sweep's no-fault point as their 0)."""
    out: dict = {}
    for v, _ in VARIANTS:
        for f, key, _ in FACTORS:
            p = HERE / f"{v}-{f}" / "results.csv"
            out[(v, f)] = {float(r[key]): r for r in _read(p)} if p.is_file() else {}
        if 0.0 in out[(v, "loss")]:
            out[(v, "latency")].setdefault(0.0, out[(v, "loss")][0.0])
    return out


def _whole_run(v: str, f: str) -> dict:
    """fault value -> the success over every episode of its cells (``summary.json``: how fast
    they learned, beside the last 20 %), mean and CI over the seeds."""
    by_value: dict = defaultdict(list)
    for s in (HERE / f"{v}-{f}").glob("*/summary.json"):
        value = float(s.parent.name.split("__")[0].split("=", 1)[1])
        by_value[value].append(json.loads(s.read_text())["success_rate"])
    if f == "latency":  # its 0 is the loss sweep's no-fault point
        for s in (HERE / f"{v}-loss").glob("faults.fed.loss_p=0__*/summary.json"):
            by_value[0.0].append(json.loads(s.read_text())["success_rate"])
    out = {}
    for value, xs in by_value.items():
        iv = mean_ci(xs)
        out[value] = {"whole_success_mean": str(iv.mean), "whole_success_ci95": str(iv.half_width)}
    return out


def _fmt(row: dict | None, metric: str, scale: float, pattern: str) -> str:
    if row is None or row.get(f"{metric}_mean") in (None, "", "nan"):
        return "–"
    m = float(row[f"{metric}_mean"]) * scale
    ci = row.get(f"{metric}_ci95")
    text = pattern.format(m)
    if ci not in (None, "", "nan"):
        text += " ± " + pattern.split(" ")[0].format(float(ci) * scale)
    return f"{text} ({row['seeds']})"


def table() -> str:
    pts = _points()
    lines = []
    for f, _, label in FACTORS:
        values = sorted({x for v, _ in VARIANTS for x in pts[(v, f)]})
        for v, _ in VARIANTS:
            whole = _whole_run(v, f)
            for x, r in pts[(v, f)].items():
                r.update(whole.get(x, {}))
        for metric, mlabel, scale, pattern in METRICS:
            lines.append(f"**{mlabel}** against {label} (mean ± 95 % CI over seeds; seeds in brackets)\n")
            lines.append("| variant | " + " | ".join(f"{x:g}" for x in values) + " |")
            lines.append("|---|" + "---|" * len(values))
            for v, vlabel in VARIANTS:
                lines.append(
                    f"| {vlabel} | "
                    + " | ".join(_fmt(pts[(v, f)].get(x), metric, scale, pattern) for x in values)
                    + " |"
                )
            lines.append("")
    return "\n".join(lines)


def plots() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = _points()
    for f, _, label in FACTORS:
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        for v, vlabel in VARIANTS:
            xs = sorted(pts[(v, f)])
            if not xs:
                continue
            ys = [100 * float(pts[(v, f)][x]["success_rate_mean"]) for x in xs]
            es = [100 * float(pts[(v, f)][x]["success_rate_ci95"] or 0) for x in xs]
            ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=vlabel)
        ax.set_xlabel(label)
        ax.set_ylabel("success, last 20 % of episodes (%)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(HERE / f"success_vs_{f}.png", dpi=110)
        plt.close(fig)
    fig, axes = plt.subplots(1, len(VARIANTS), figsize=(12, 3.2), sharey=True)
    for ax, (v, vlabel) in zip(axes, VARIANTS):
        by_value: dict = defaultdict(Counter)
        p = HERE / f"{v}-loss" / "staleness.csv"
        for r in _read(p) if p.is_file() else []:
            by_value[float(r["value"])][int(r["staleness"])] += int(r["count"])
        width = 0.8 / max(len(by_value), 1)
        for k, (x, c) in enumerate(sorted(by_value.items())):
            total = sum(c.values())
            taus = sorted(c)
            ax.bar([t + k * width for t in taus], [c[t] / total for t in taus], width, label=f"loss {x:g}")
        ax.set_title(vlabel, fontsize=9)
        ax.set_xlabel("staleness (versions)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("share of aggregated updates")
    fig.tight_layout()
    fig.savefig(HERE / "staleness.png", dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> None:
    if argv[:1] == ["collect"]:
        collect(Path(argv[1]) if len(argv) > 1 else RUNS)
        return
    text = table()
    (HERE / "table.md").write_text(text + "\n")
    plots()
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
