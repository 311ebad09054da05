"""The encircle ablations of issue 14 (docs/results.md, "Encircle: the decision interval").

    bash docs/results/encircle/ablation.sh NAME CONFIG SEED EPISODES [KEY=VALUE ...]   # one cell
    python docs/results/encircle/table.py collect runs/encircle_abl/NAME_sSEED ...     # their artifacts here
    python docs/results/encircle/table.py                                               # table.md, results.csv

A row is a cell (NAME), each figure the mean over its seeds with the 95 % Student-t half-width
(n/a below two seeds): success over the last 500 training episodes, and success, collision,
intrusion and return of the last learners on 200 greedy test episodes (seed 1000), and success
and collision of the federation's last global model on the same episodes (cells since 2026-12-22).
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT))

from fedmarl.agents.policy import export_policy  # noqa: E402
from fedmarl.coordinator.experiments.stats import mean_ci  # noqa: E402

LAST = 500


def collect(run_dir: Path) -> Path:
    """Copy a trained and evaluated cell's small artifacts (config, summary, episodes, the last
    learners' actors, the test evaluation) into ``HERE/<run name>``."""
    dest = HERE / run_dir.name
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    for f in ("config.toml", "summary.json", "episodes.csv"):
        shutil.copy2(run_dir / f, dest / f)
    copy_policies_and_eval(run_dir, dest)
    return dest


def copy_policies_and_eval(run_dir: Path, dest: Path) -> None:
    """The last learners' actors, the last global model (``checkpoints/latest.json`` and the
    file it names, so ``fedmarl eval DEST --policy global`` flies it) and the test evaluations
    of both (``eval_test``, ``eval_global``) of ``run_dir``, into ``dest``."""
    agents = run_dir / "checkpoints" / "agents"
    for uav in sorted(p for p in agents.iterdir() if p.is_dir()):
        # the actor alone (agents.policy.export_policy): what `fedmarl eval` flies, ~1/30 of the size
        export_policy(uav, dest / "checkpoints" / "agents" / uav.name)
    latest = run_dir / "checkpoints" / "latest.json"
    if latest.is_file():
        shutil.copy2(latest, dest / "checkpoints" / "latest.json")
        for entry in json.loads(latest.read_text()).values():
            (dest / entry["file"]).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(run_dir / entry["file"], dest / entry["file"])
    for ev in ("eval_test", "eval_global"):
        (dest / ev).mkdir(exist_ok=True)
        for f in ("eval.json", "eval.md"):
            if (run_dir / ev / f).is_file():
                shutil.copy2(run_dir / ev / f, dest / ev / f)


def _train_success(d: Path) -> float:
    with open(d / "episodes.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["status"] == "done"]
    rows.sort(key=lambda r: int(r["end_tick"]))
    last = rows[-LAST:]
    return 100.0 * sum(float(r["success"]) for r in last) / max(len(last), 1)


def _fmt(values: list[float], digits: int = 1) -> str:
    ci = mean_ci(values)
    hw = "n/a" if ci.n < 2 else f"{ci.half_width:.{digits}f}"
    return f"{ci.mean:.{digits}f} ± {hw}"


def main() -> int:
    if sys.argv[1:2] == ["collect"]:
        if len(sys.argv) < 3:
            raise SystemExit("collect: name the run directories to collect (runs/encircle_abl/NAME_sSEED ...)")
        for run in sys.argv[2:]:
            print(collect(Path(run)))
        return 0
    cells = defaultdict(list)
    for d in sorted(HERE.glob("*_s[0-9]*")):
        if (d / "eval_test" / "eval.json").is_file():
            cells[d.name.rsplit("_s", 1)[0]].append(d)
    head = [
        "cell", "seeds", "train success % (last 500)", "test success %", "test collision %",
        "test intrusion %", "test return", "global model: test success % / collision %", "episodes",
        "world-steps", "wall min",
    ]  # fmt: skip
    rows = []
    for name, ds in cells.items():
        ev = [json.loads((d / "eval_test" / "eval.json").read_text())["metrics"] for d in ds]
        sm = [json.loads((d / "summary.json").read_text()) for d in ds]
        # cells collected before 2026-12-22 kept no global model's evaluation: "–" unless every seed has one
        has_global = all((d / "eval_global" / "eval.json").is_file() for d in ds)
        gl = [json.loads((d / "eval_global" / "eval.json").read_text())["metrics"] for d in ds] if has_global else []
        rows.append(
            [
                name,
                " ".join(d.name.rsplit("_s", 1)[1] for d in ds),
                _fmt([_train_success(d) for d in ds]),
                _fmt([100 * m["success_rate"] for m in ev]),
                _fmt([100 * m.get("collision_rate", float("nan")) for m in ev]),
                _fmt([100 * m.get("intrusion_rate", float("nan")) for m in ev]),
                _fmt([m["mean_return"] for m in ev]),
                (
                    f"{_fmt([100 * m['success_rate'] for m in gl])} / {_fmt([100 * m['collision_rate'] for m in gl])}"
                    if gl
                    else "–"
                ),
                " / ".join(str(s["episodes"]) for s in sm),
                " / ".join(f"{s['world_steps'] / 1e6:.2f} M" for s in sm),
                " / ".join(f"{s['wall_s'] / 60:.0f}" for s in sm),
            ]
        )
    with open(HERE / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(rows)
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]
    (HERE / "table.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
