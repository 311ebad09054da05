"""Dogfight ablations (issue 13): a training run that changes one thing of the recipe, beside
the tables' seed that shares its seed.

    RUN=runs/dogfight/NAME_s0 bash docs/results/dogfight/train.sh 0 0 run.max_ticks=... KEY=VALUE ...
    python docs/results/dogfight/ablation.py collect runs/dogfight/NAME_s0   # artifacts into ablations/
    python docs/results/dogfight/ablation.py                                 # ablations/table.md

Each ablation lives in ``ablations/<run>/`` (the layout of the tables' seeds, kept apart so that
the tables pool only the recipe's seeds). The table gives, per ablation and evaluation cell,
blue's win / loss / draw % over its 100 episodes, greedy and sampled (``tables.py eval
--sample``), beside the run it is measured against: the recipe's seed of the same number
(``ppo_s<seed>``), or, for a continuation of one of the longer runs or of another ablation
(``run.init_from`` naming a run under ``long/`` or ``ablations/``), that run. A run that started from another counts that run's world-steps
too. Cells an ablation was not evaluated on show "–". An ablation that became a set of seeds
with tables of its own (``mix2/``, ``SEED_SETS``) is read from there.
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
# Runs that are also a set of seeds of their own, with the full tables (`tables.py --dir mix2`):
# they show here as the ablation they are, from their folder, so their policies are kept once.
SEED_SETS = [HERE / "mix2"]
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


def changed_keys(cfg: dict, base_cfg: dict) -> list[str]:
    """The scenario and learner keys where ``cfg`` differs from ``base_cfg``."""
    return [
        f"{sec}.{k} = {v!r}"
        for sec in ("scenario", "learner")
        for k, v in cfg.get(sec, {}).items()
        if base_cfg.get(sec, {}).get(k) != v
    ]


def changes(cfg: dict, base_cfg: dict) -> list[str]:
    """Against its recipe seed: the keys it changes, and a warm start."""
    src = cfg.get("run", {}).get("init_from", "")
    return changed_keys(cfg, base_cfg) + ([f"started from {Path(src).name}"] if src else [])


def continued(cfg: dict, base_cfg: dict) -> list[str]:
    """Against the run it continues: its ticks, and the keys it changes."""
    return [f"{cfg['run'].get('max_ticks', 0):,} more ticks"] + changed_keys(cfg, base_cfg)


def baseline(cfg: dict) -> Path:
    """What an ablation is measured against: the run it continues (``run.init_from`` under
    ``long/``, or another ablation's under ``ablations/`` or a seed set), else the recipe's seed of its number."""
    src = cfg.get("run", {}).get("init_from", "")
    bases = [(HERE / "long").resolve(), ABLATIONS.resolve()] + [d.resolve() for d in SEED_SETS]
    if src and (ROOT / src).resolve().parent in bases:
        return ROOT / src
    return HERE / f"ppo_s{cfg['run']['seed']}"


def table() -> None:
    lines = [
        "| run | what it changes | world-steps | actions | " + " | ".join(SHOWN) + " |",
        "|" + "---|" * (len(SHOWN) + 4),
    ]

    def rows(name: str, run: Path, cfg: dict, what: str) -> None:
        for sample in (False, True):
            cells = " | ".join(_wld(run, cell, sample) for cell in SHOWN)
            mode = "sampled" if sample else "greedy"
            lines.append(f"| {name} | {what} | {world_steps(run, cfg):,} | {mode} | {cells} |")

    by_base: dict[Path, list[tuple[Path, dict]]] = {}
    folders = [ABLATIONS] + [d for d in SEED_SETS if d.is_dir()]
    for run in sorted(
        (p for d in folders for p in d.iterdir() if (p / "summary.json").is_file()), key=lambda p: p.name
    ):
        cfg = tomllib.loads((run / "config.toml").read_text())
        by_base.setdefault(baseline(cfg), []).append((run, cfg))
    for base, runs in by_base.items():  # each baseline once, its ablations after it
        base_cfg = tomllib.loads((base / "config.toml").read_text())
        rows(base.name, base, base_cfg, "the recipe" if base.parent == HERE else "the run it continues")
        for run, cfg in runs:
            changed = changes(cfg, base_cfg) if base.parent == HERE else continued(cfg, base_cfg)
            rows(run.name, run, cfg, ", ".join(changed) or "nothing")
    (ABLATIONS / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    if sys.argv[1:2] == ["collect"]:
        for run in sys.argv[2:]:
            collect(Path(run), ABLATIONS)
    else:
        assert set(SHOWN) <= set(CELLS)
        table()
