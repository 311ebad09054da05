"""Team-link faults on the trained dogfight policies (002 Table 6's communication rows, extended):
the sweeps of links.sh, collected per training seed and tabled over the seeds.

    bash scripts/dogfight/links.sh RUN                  # RUN/links/<grid>/ (fedmarl sweep --eval)
    python scripts/dogfight/links.py collect RUN ...    # small artifacts: docs/results/dogfight/links/<run>/
    python scripts/dogfight/links.py                    # links.md, links.csv and links.png there
    python scripts/dogfight/links.py --dir mix2 ...     # another set of seeds, in docs/results/dogfight/mix2/

With ``--sample`` the same for the sampled sweeps (``links.sh RUN "" --sample``, actions drawn
from the policy): RUN/links_sampled/ in, links_sampled/<run>/ and links_sampled.{md,csv,png} out.

Each cell is 100 greedy episodes (test seed 1000) of one run's last learner against medium red
with one property of blue's team link changed. A figure is the mean over the training seeds with
the 95 % Student-t half-width (n/a below two). "vs perfect" is the change of blue's win rate
from the grid's no-fault level, pooled over every seed's episodes, with its 95 % normal interval:
the question is whether a fault moves the policy at all ("loss vs perfect" likewise for its
losses, which have more room to move than a low win rate).
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
from collections import defaultdict
from pathlib import Path

from fedmarl.coordinator.experiments.evaluate import evaluated_rows
from fedmarl.coordinator.experiments.stats import mean_ci

HERE = Path(__file__).resolve().parents[2] / "docs" / "results" / "dogfight"

# grid -> (the swept key, its label, the unit of a level)
GRIDS = {
    "latency": ("faults.team.latency_ms", "team-link latency", "ms"),
    "loss": ("faults.team.loss_p", "team-link loss", "p"),
    "blackout": ("faults.team.blackout_every_s", "2 s blackout every", "s (0 = never)"),
}


def variant(sample: bool) -> str:
    """The name of a sweep's folders and files: greedy ``links``, sampled ``links_sampled``."""
    return "links_sampled" if sample else "links"


def collect(run: Path, sample: bool = False, root: Path = HERE) -> None:
    """``RUN/<variant>/<grid>/``: the sweep's tables and every cell's evaluated episodes, in ``root``."""
    for grid in GRIDS:
        src = run / variant(sample) / grid
        if not (src / "cells.csv").is_file():
            print(f"{run.name}: no finished {grid} sweep in {src}")
            continue
        dest = root / variant(sample) / run.name / grid
        dest.mkdir(parents=True, exist_ok=True)
        for f in ("cells.csv", "results.md"):
            shutil.copy2(src / f, dest / f)
        for cell in sorted(p for p in src.iterdir() if (p / "eval" / "episodes.csv").is_file()):
            (dest / cell.name).mkdir(exist_ok=True)
            for f in ("episodes.csv", "eval.json"):
                shutil.copy2(cell / "eval" / f, dest / cell.name / f)


def _episodes(cell_dir: Path) -> tuple[int, int, int]:
    """(wins, losses, episodes) of blue in one cell's evaluated episodes."""
    rows = evaluated_rows(cell_dir)[1]
    return sum(float(r["winner"]) > 0 for r in rows), sum(float(r["winner"]) < 0 for r in rows), len(rows)


def gather(sample: bool = False, root: Path = HERE) -> dict[str, dict[float, list[tuple[int, int, int]]]]:
    """grid -> level -> one (wins, losses, episodes) per training seed collected in ``root``."""
    out: dict[str, dict[float, list]] = {g: defaultdict(list) for g in GRIDS}
    src = root / variant(sample)
    for run in sorted(p for p in src.iterdir() if p.is_dir()) if src.is_dir() else []:
        for grid, (key, _, _) in GRIDS.items():
            d = run / grid
            if not (d / "cells.csv").is_file():
                continue
            for row in csv.DictReader(open(d / "cells.csv")):
                out[grid][float(row[key])].append(_episodes(d / row["cell"]))
    return out


def _diff_ci(a: list[tuple[int, int, int]], b: list[tuple[int, int, int]], i: int = 0) -> tuple[float, float]:
    """Pooled difference b - a of the rate of outcome ``i`` (0 wins, 1 losses) in points, and
    its 95 % normal half-width."""
    wa, na = sum(x[i] for x in a), sum(x[2] for x in a)
    wb, nb = sum(x[i] for x in b), sum(x[2] for x in b)
    pa, pb = wa / na, wb / nb
    se = math.sqrt(pa * (1 - pa) / na + pb * (1 - pb) / nb)
    return 100 * (pb - pa), 100 * 1.96 * se


def _levels(grid: str, data) -> list[float]:
    """A grid's levels from the perfect link on: ascending, but blackouts from never (0) to ever
    more often (20, 10, 5 s between them)."""
    levels = sorted(data[grid])
    if grid == "blackout" and 0.0 in levels:
        levels = [0.0] + sorted((v for v in levels if v != 0.0), reverse=True)
    return levels


def table(sample: bool = False, root: Path = HERE) -> None:
    data = gather(sample, root)
    lines, rows = [], []
    for grid, (key, label, unit) in GRIDS.items():
        order = _levels(grid, data)
        if not order:
            continue
        base = data[grid][order[0]]
        lines += [
            f"### {label} ({unit})",
            "",
            "| level | seeds | win % | loss % | draw % | win vs perfect, pooled (points) | loss vs perfect |",
        ]
        lines.append("|---|---|---|---|---|---|---|")
        for lv in order:
            per_seed = data[grid][lv]
            win = mean_ci([100 * w / n for w, _, n in per_seed])
            loss = mean_ci([100 * lo / n for _, lo, n in per_seed])
            draw = mean_ci([100 * (n - w - lo) / n for w, lo, n in per_seed])
            d, h = _diff_ci(base, per_seed)
            dl, hl = _diff_ci(base, per_seed, 1)
            f = lambda c: f"{c.mean:.1f} ± {'n/a' if c.n < 2 else f'{c.half_width:.1f}'}"  # noqa: E731
            vs = "— | —" if per_seed is base else f"{d:+.1f} ± {h:.1f} | {dl:+.1f} ± {hl:.1f}"
            lines.append(f"| {lv:g} | {len(per_seed)} | {f(win)} | {f(loss)} | {f(draw)} | {vs} |")
            rows.append(
                {
                    "grid": grid,
                    "key": key,
                    "level": lv,
                    "seeds": len(per_seed),
                    "win_pct": win.mean,
                    "win_ci95": win.half_width,
                    "loss_pct": loss.mean,
                    "draw_pct": draw.mean,
                    "win_vs_perfect": None if per_seed is base else d,
                    "win_vs_perfect_ci95": None if per_seed is base else h,
                    "loss_vs_perfect": None if per_seed is base else dl,
                    "loss_vs_perfect_ci95": None if per_seed is base else hl,
                }
            )
        lines.append("")
    name = variant(sample)
    (root / f"{name}.md").write_text("\n".join(lines))
    with open(root / f"{name}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["grid"])
        w.writeheader()
        w.writerows(rows)
    print("\n".join(lines))
    plot(data, sample, root)


def plot(data, sample: bool = False, root: Path = HERE) -> None:
    """Win % (top) and loss % (bottom) against each grid's level: every seed (grey) and the mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grids = [g for g in GRIDS if data[g]]
    fig, axes = plt.subplots(2, len(grids), figsize=(4.2 * len(grids), 6.2), sharey="row", squeeze=False)
    for col, grid in enumerate(grids):
        _, label, unit = GRIDS[grid]
        levels = _levels(grid, data)
        x = list(range(len(levels)))
        for row, (i, what) in enumerate(((0, "win"), (1, "loss"))):
            ax = axes[row][col]
            rates = [[100 * r[i] / r[2] for r in data[grid][lv]] for lv in levels]
            for s in range(max(len(r) for r in rates)):
                ax.plot(x, [r[s] if s < len(r) else math.nan for r in rates], color="0.7", lw=1, marker=".")
            cis = [mean_ci(r) for r in rates]
            h = [c.half_width if c.n > 1 else 0.0 for c in cis]
            ax.errorbar(
                x,
                [c.mean for c in cis],
                yerr=h,
                color=f"C{row}",
                lw=2,
                marker="o",
                capsize=3,
                label="mean over seeds, 95 % CI",
            )
            ax.set_xticks(x, [f"{v:g}" for v in levels])
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"blue {what} % vs medium")
            if row == 1:
                ax.set_xlabel(f"{label} ({unit})")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.suptitle(
        f"Team-link faults on the trained dogfight policies, {'sampled' if sample else 'greedy'} actions"
        " (100 episodes per seed and level; grey: each seed)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(root / f"{variant(sample)}.png", dpi=110)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="table", choices=("table", "collect"))
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("--sample", action="store_true", help="the sampled sweeps (links.sh RUN '' --sample)")
    ap.add_argument(
        "--dir", default="", help="collect into / table from this folder of docs/results/dogfight (e.g. mix2)"
    )
    a = ap.parse_intermixed_args(argv)  # `collect --sample RUN ...` as well as `collect RUN ... --sample`
    root = HERE / a.dir if a.dir else HERE
    if a.what == "collect":
        root.mkdir(exist_ok=True)
    elif not root.is_dir():
        ap.error(f"--dir {a.dir}: no folder {root}")
    for run in a.runs:
        collect(run, a.sample, root)
    if a.what == "table":
        table(a.sample, root)


if __name__ == "__main__":
    main()
