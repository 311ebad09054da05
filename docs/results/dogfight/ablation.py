"""Dogfight ablations (issue 13): a training run that changes one thing of the recipe, beside
the tables' seed that shares its seed.

    RUN=runs/dogfight/NAME_s0 bash docs/results/dogfight/train.sh 0 0 run.max_ticks=... KEY=VALUE ...
    python docs/results/dogfight/ablation.py collect runs/dogfight/NAME_s0   # artifacts into ablations/
    python docs/results/dogfight/ablation.py                                 # ablations/table.md

Each ablation lives in ``ablations/<run>/`` (the layout of the tables' seeds, kept apart so that
the tables pool only the recipe's seeds). The table gives, per ablation and evaluation cell,
blue's win / loss / draw % over its 100 episodes, beside the recipe's seed of the same number
(``ppo_s<seed>``).
"""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from tables import CELLS, cell_figures, collect  # noqa: E402

ABLATIONS = HERE / "ablations"
SHOWN = ["vs_random", "vs_easy", "vs_medium", "vs_hard", "vs_self"]


def _wld(run: Path, cell: str) -> str:
    e = run / f"eval_{cell}"
    if not (e / "episodes.csv").is_file():
        return "–"
    f = cell_figures(e)
    return f"{f['win %']:.0f}/{f['loss %']:.0f}/{f['draw %']:.0f}"


def table() -> None:
    lines = [
        "| run | what it changes | world-steps | " + " | ".join(SHOWN) + " |",
        "|" + "---|" * (len(SHOWN) + 3),
    ]
    for run in sorted(p for p in ABLATIONS.iterdir() if (p / "summary.json").is_file()):
        cfg = tomllib.loads((run / "config.toml").read_text())
        seed = cfg["run"]["seed"]
        base = HERE / f"ppo_s{seed}"
        base_cfg = tomllib.loads((base / "config.toml").read_text())
        changed = [
            f"{sec}.{k} = {v!r}"
            for sec in ("scenario", "learner")
            for k, v in cfg.get(sec, {}).items()
            if base_cfg.get(sec, {}).get(k) != v
        ]
        for name, r, what in ((run.name, run, ", ".join(changed) or "nothing"), (base.name, base, "the recipe")):
            s = json.loads((r / "summary.json").read_text())
            cells = " | ".join(_wld(r, c) for c in SHOWN)
            lines.append(f"| {name} | {what} | {s.get('world_steps', 0):,} | {cells} |")
    (ABLATIONS / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    if sys.argv[1:2] == ["collect"]:
        for run in sys.argv[2:]:
            collect(Path(run), ABLATIONS)
    else:
        assert set(SHOWN) <= set(CELLS)
        table()
