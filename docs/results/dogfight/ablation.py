"""Dogfight ablations (issue 13): a training run that changes one thing of the recipe, beside
the tables' seed that shares its seed.

    RUN=runs/dogfight/NAME_s0 bash docs/results/dogfight/train.sh 0 0 run.max_ticks=... KEY=VALUE ...
    python docs/results/dogfight/ablation.py collect runs/dogfight/NAME_s0   # artifacts into ablations/
    python docs/results/dogfight/ablation.py                                 # ablations/table.md

Each ablation lives in ``ablations/<run>/`` (the layout of the tables' seeds, kept apart so that
the tables pool only the recipe's seeds). The table gives, per ablation and evaluation cell,
blue's win / loss / draw % over its 100 episodes, greedy and sampled (``tables.py eval
--sample``), beside the recipe's seed of the same number (``ppo_s<seed>``). A run that started
from another (``run.init_from``: training continued) counts that run's world-steps too.
"""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from tables import CELLS, ROOT, cell_figures, collect, eval_dir  # noqa: E402

ABLATIONS = HERE / "ablations"
SHOWN = ["vs_random", "vs_easy", "vs_medium", "vs_hard", "vs_self"]


def _wld(run: Path, cell: str, sample: bool) -> str:
    e = eval_dir(run, cell, sample)
    if not (e / "episodes.csv").is_file():
        return "–"
    f = cell_figures(e)
    return f"{f['win %']:.0f}/{f['loss %']:.0f}/{f['draw %']:.0f}"


def world_steps(run: Path, cfg: dict) -> int:
    """The world-steps behind ``run``'s policy: its own, plus those of the run it started from
    (``run.init_from``, a directory here such as ``docs/results/dogfight/ppo_s0``), recursively."""
    steps = json.loads((run / "summary.json").read_text()).get("world_steps", 0)
    src = cfg.get("run", {}).get("init_from", "")
    if src:
        src_dir = ROOT / src
        steps += world_steps(src_dir, tomllib.loads((src_dir / "config.toml").read_text()))
    return steps


def changes(cfg: dict, base_cfg: dict) -> list[str]:
    """The scenario and learner keys where ``cfg`` differs from its recipe seed, and a warm start."""
    changed = [
        f"{sec}.{k} = {v!r}"
        for sec in ("scenario", "learner")
        for k, v in cfg.get(sec, {}).items()
        if base_cfg.get(sec, {}).get(k) != v
    ]
    src = cfg.get("run", {}).get("init_from", "")
    return changed + ([f"started from {Path(src).name}"] if src else [])


def table() -> None:
    lines = [
        "| run | what it changes | world-steps | actions | " + " | ".join(SHOWN) + " |",
        "|" + "---|" * (len(SHOWN) + 4),
    ]
    for run in sorted(p for p in ABLATIONS.iterdir() if (p / "summary.json").is_file()):
        cfg = tomllib.loads((run / "config.toml").read_text())
        seed = cfg["run"]["seed"]
        base = HERE / f"ppo_s{seed}"
        base_cfg = tomllib.loads((base / "config.toml").read_text())
        what = ", ".join(changes(cfg, base_cfg)) or "nothing"
        for name, r, c, w in ((run.name, run, cfg, what), (base.name, base, base_cfg, "the recipe")):
            for sample in (False, True):
                cells = " | ".join(_wld(r, cell, sample) for cell in SHOWN)
                mode = "sampled" if sample else "greedy"
                lines.append(f"| {name} | {w} | {world_steps(r, c):,} | {mode} | {cells} |")
    (ABLATIONS / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    if sys.argv[1:2] == ["collect"]:
        for run in sys.argv[2:]:
            collect(Path(run), ABLATIONS)
    else:
        assert set(SHOWN) <= set(CELLS)
        table()
