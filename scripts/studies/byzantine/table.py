"""The Byzantine study's table from the artifacts in docs/results/byzantine.

    bash scripts/studies/byzantine/run.sh 1of3 SEED           # every cell of one seed, in runs/byzantine
    python scripts/studies/byzantine/table.py collect          # each finished cell's artifacts: docs/results/byzantine
    python scripts/studies/byzantine/table.py                  # results.csv, table.md and byzantine.png there

Every sub-folder `<setting>_<cell>_s<seed>/` is what one cell left: `config.toml`,
`summary.json`, `eval_test/eval.json` (200 test episodes, seed 1000, every UAV flying the last
global model) and `screen.json` (the update screen's counts over the run, from its rounds.csv);
the trained models stay in runs/byzantine (``fedmarl eval CELL --policy global``). A row is one cell; each figure is the mean over its
seeds with the 95 % Student-t half-width (n/a below two seeds).
"""

from __future__ import annotations

import csv
import json
import re
import shutil
import sys
from collections import defaultdict
from pathlib import Path

from fedmarl.coordinator.experiments.stats import mean_ci

ROOT = Path(__file__).resolve().parents[3]
HERE = ROOT / "docs" / "results" / "byzantine"

RUNS = ROOT / "runs" / "byzantine"
NAME = re.compile(r"^(?P<setting>\d+of\d+)_(?P<cell>.+)_s(?P<seed>\d+)$")
ATTACKS = ["scale", "sign_flip", "random"]
DEFENCES = [
    ("fedavg", "FedAvg, no screen"),
    ("screened", "FedAvg, median-step screen, clip"),
    ("rejected", "FedAvg, median-step screen, reject"),
    ("directed", "FedAvg, median-step screen, reject, and steps against the median (cosine < 0)"),
    ("median", "coordinate-wise median"),
    ("trimmed", "trimmed mean"),
]


def collect(runs: Path = RUNS) -> None:
    for run in sorted(runs.iterdir()):
        if not (run.is_dir() and NAME.match(run.name) and (run / "eval_test" / "eval.json").exists()):
            continue
        dst = HERE / run.name
        if dst.exists():
            shutil.rmtree(dst)
        (dst / "eval_test").mkdir(parents=True)
        for f in ("config.toml", "summary.json"):
            shutil.copy2(run / f, dst / f)
        shutil.copy2(run / "eval_test" / "eval.json", dst / "eval_test" / "eval.json")
        # (no weights: docs/ keeps the study's tables and configs, under its size budget)
        with open(run / "rounds.csv", newline="") as f:
            rounds = list(csv.DictReader(f))
        screen = {k: sum(int(r[k] or 0) for r in rounds) for k in ("capped", "clipped", "rejected", "dropped")}
        screen["rounds"] = len(rounds)
        (dst / "screen.json").write_text(json.dumps(screen, indent=1) + "\n")
        print(f"collected {run.name}")


def _per_episode(metrics: dict, key: str) -> float:
    """An outcome's mean per episode (eval names a column that held only 0/1 ``<key>_rate``)."""
    return metrics[key] if key in metrics else metrics[f"{key}_rate"]


def cells() -> dict[tuple[str, str], list[dict]]:
    out: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for d in sorted(HERE.iterdir()):
        m = NAME.match(d.name)
        if not (m and (d / "eval_test" / "eval.json").exists()):
            continue
        ev = json.loads((d / "eval_test" / "eval.json").read_text())["metrics"]
        summary = json.loads((d / "summary.json").read_text())
        screen = json.loads((d / "screen.json").read_text())
        out[(m["setting"], m["cell"])].append(
            {
                "seed": int(m["seed"]),
                "success": 100 * ev["success_rate"],
                "return": ev["mean_return"],
                "collisions": _per_episode(ev, "collisions_uav") + _per_episode(ev, "collisions_obstacle"),
                "train_last100": 100 * summary["last_100_success"],
                "wall_s": summary["wall_s"],
                **screen,
            }
        )
    return out


def _fmt(values, digits=1) -> str:
    ci = mean_ci(values)
    if ci.n == 0:
        return "n/a"
    hw = "n/a" if ci.n < 2 else f"{ci.half_width:.{digits}f}"
    return f"{ci.mean:.{digits}f} ± {hw}"


def order(setting: str) -> list[tuple[str, str]]:
    rows = [("honest", "honest (no attacker), FedAvg")]
    rows += [(f"honest_{d}", f"honest (no attacker), {label}") for d, label in DEFENCES if d in ("median", "trimmed")]
    for a in ATTACKS:
        rows += [(f"{a}_{d}", f"{a}: {label}") for d, label in DEFENCES]
    return rows


def table() -> None:
    data = cells()
    lines, csv_rows = [], []
    for setting in sorted({s for s, _ in data}):
        honest = data.get((setting, "honest"), [])
        lines += [
            f"### {setting.replace('of', ' of ')} members attacking",
            "",
            "| cell | seeds | test success % | test return | collisions / episode | train success, last 100 % "
            "| clipped | rejected |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for cell, label in order(setting):
            rs = data.get((setting, cell))
            if not rs:
                continue
            n = len(rs)
            mean = lambda k: sum(r[k] for r in rs) / n  # noqa: E731
            lines.append(
                f"| {label} | {n} | {_fmt([r['success'] for r in rs])} | {_fmt([r['return'] for r in rs])} "
                f"| {_fmt([r['collisions'] for r in rs], 3)} | {_fmt([r['train_last100'] for r in rs])} "
                f"| {mean('clipped'):.0f} | {mean('rejected'):.0f} |"
            )
            for r in rs:
                csv_rows.append({"setting": setting, "cell": cell, **r})
        if honest:
            lines.append("")
            lines.append(
                f"Honest run: {_fmt([r['success'] for r in honest])} % over seeds {sorted(r['seed'] for r in honest)}."
            )
        lines.append("")
    (HERE / "table.md").write_text("\n".join(lines))
    if csv_rows:
        with open(HERE / "results.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(csv_rows[0]))
            w.writeheader()
            w.writerows(csv_rows)
    plot(data)
    print((HERE / "table.md").read_text())


def plot(data) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = sorted({s for s, _ in data})
    fig, axes = plt.subplots(1, len(settings), figsize=(7 * len(settings), 4.2), squeeze=False)
    for ax, setting in zip(axes[0], settings):
        labels, means, errs = [], [], []
        for cell, _label in order(setting):
            rs = data.get((setting, cell))
            if not rs:
                continue
            ci = mean_ci([r["success"] for r in rs])
            labels.append(cell.replace("_", "\n", 1))
            means.append(ci.mean)
            errs.append(0.0 if ci.n < 2 else ci.half_width)
        colors = ["tab:green"] + ["tab:red" if "fedavg" in lab else "tab:blue" for lab in labels[1:]]
        ax.bar(range(len(labels)), means, yerr=errs, color=colors, capsize=3)
        ax.set_xticks(range(len(labels)), labels, fontsize=7)
        ax.set_ylabel("test success % (200 episodes, global model)")
        ax.set_ylim(0, 105)
        ax.set_title(f"avoid_v0, {setting.replace('of', ' of ')} members attacking (mean, 95 % CI over seeds)")
        if means:
            ax.axhline(means[0], color="tab:green", lw=0.8, ls="--")
    fig.tight_layout()
    fig.savefig(HERE / "byzantine.png", dpi=110)


if __name__ == "__main__":
    if sys.argv[1:2] == ["collect"]:
        collect(Path(sys.argv[2]) if len(sys.argv) > 2 else RUNS)
    else:
        table()
