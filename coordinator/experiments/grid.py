"""A sweep's cells: the ``--grid`` and ``--seeds`` parsed, one named cell per grid point and
seed, the ``--set`` list each cell runs with (the order rules are in ``sweep``'s docstring),
the validated :class:`Sweep` and what a cell's directory says of it (:func:`cell_status`).
Nothing here runs a cell (``sweep``) or tabulates one (``tables``)."""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from fedmarl.config import ConfigError

MAX_NAME = 150
EVAL_DIR = "eval"  # an eval cell's `fedmarl eval --out`, beside cell.log and cell.json


# --------------------------------------------------------------------------- parsing


def split_values(text: str) -> list[str]:
    """``"a,[1,2],'x,y'"`` → ``["a", "[1,2]", "'x,y'"]``: commas inside brackets or quotes stay."""
    out, cur, depth, quote = [], [], 0, None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(items) -> dict[str, list[str]]:
    """``["k=v1,v2", ...]`` → ``{k: [v1, v2]}`` (keys in the order given)."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("--grid", f"{item!r}: expected KEY=V1,V2,..., e.g. faults.team.loss=0,0.1,0.3")
        if key in grid:
            raise ConfigError(f"--grid {key}", "given twice; list all its values in one --grid")
        if key == "run.seed":
            raise ConfigError("--grid run.seed", "use --seeds for seeds")
        vals = split_values(values)
        if any(v == "" for v in vals):
            raise ConfigError(f"--grid {key}", f"empty value in {values!r}")
        if len(set(vals)) != len(vals):
            raise ConfigError(f"--grid {key}", f"repeated value in {values!r}")
        grid[key] = vals
    return grid


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in split_values(text)]
    except ValueError:
        raise ConfigError("--seeds", f"expected comma-separated integers, e.g. 0,1,2, got {text!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ConfigError("--seeds", f"expected distinct integers >= 0, got {text!r}")
    return seeds


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "_"


def point_name(params: dict[str, str]) -> str:
    """The filesystem-safe name of a grid point (``base`` for no grid keys)."""
    name = "__".join(f"{safe_name(k)}={safe_name(v)}" for k, v in params.items()) or "base"
    if len(name) > MAX_NAME:
        name = name[: MAX_NAME - 9] + "-" + hashlib.sha256(repr(params).encode()).hexdigest()[:8]
    return name


def key_of(item: str) -> str:
    return item.partition("=")[0].strip()


def _under(key: str, table: str) -> bool:
    return key.startswith(table + ".")


def cell_overrides(base_sets, params: dict[str, str]) -> list[str]:
    """The ``--set`` list of a grid point: base items, grid values (shallow keys first), then
    the base items under a grid key, so a table set on the grid (a preset) keeps those knobs."""
    keys = list(params)
    grid = [f"{k}={params[k]}" for k in sorted(keys, key=lambda k: k.count("."))]  # stable
    late = [s for s in base_sets if any(_under(key_of(s), k) for k in keys)]
    return [s for s in base_sets if s not in late] + grid + late


@dataclass
class Cell:
    """One run of the sweep: a grid point and a seed."""

    params: dict[str, str]
    seed: int
    name: str
    dir: Path
    point: str

    @property
    def sets(self) -> list[str]:
        return [f"{k}={v}" for k, v in self.params.items()] + [f"run.seed={self.seed}"]


def make_cells(grid: dict[str, list[str]], seeds: list[int], root: Path) -> list[Cell]:
    cells, names = [], {}
    keys = list(grid)
    for combo in itertools.product(*[grid[k] for k in keys]):
        params = dict(zip(keys, combo))
        point = point_name(params)
        if point in names and names[point] != params:  # two values that sanitize alike
            point = point[: MAX_NAME - 9] + "-" + hashlib.sha256(repr(params).encode()).hexdigest()[:8]
        names[point] = params
        for s in seeds:
            name = f"{point}__seed={s}"
            cells.append(Cell(params, s, name, root / name, point))
    return cells


# --------------------------------------------------------------------------- the sweep


@dataclass
class EvalSpec:
    """Eval mode: what every cell evaluates, and how."""

    source: str  # RUN_DIR|CHECKPOINT, resolved
    episodes: int
    policy: str = "uav"
    sample: bool = False  # `fedmarl eval --sample`: actions drawn from a stochastic policy

    def doc(self) -> dict:
        doc = {"source": self.source, "episodes": self.episodes, "policy": self.policy}
        return doc | ({"sample": True} if self.sample else {})  # (a greedy sweep keeps its old digest)


@dataclass
class Sweep:
    """A validated sweep: what to run and where (``eval`` set: every cell evaluates, trains nothing)."""

    config: str | None  # CONFIG as given to the cells (a file made absolute)
    sets: list[str]
    grid: dict[str, list[str]]
    seeds: list[int]
    mode: str
    root: Path
    cells: list[Cell]
    jobs: int
    procs_per_cell: int
    last: float | int = 0.2
    outcome_keys: list[str] = field(default_factory=list)
    eval: EvalSpec | None = None


def read_json(p: Path):
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def cell_status(cell: Cell, ev: EvalSpec | None = None) -> str:
    """``completed``, ``new`` (nothing there), or the half-finished run's status (``stopped``,
    ``failed``, ``unfinished`` when it has no summary). An eval cell is completed when its
    ``eval/eval.json`` is there for its seed and episode count (written last, only on success)."""
    if ev is not None:
        doc = read_json(cell.dir / EVAL_DIR / "eval.json")
        if doc is not None and doc.get("episodes") == ev.episodes and doc.get("seed") == cell.seed:
            return "completed"
        return "unfinished" if (cell.dir / EVAL_DIR).exists() else "new"
    s = read_json(cell.dir / "summary.json")
    if s is not None:
        return str(s.get("status"))
    return "unfinished" if (cell.dir / "episodes.csv").exists() or (cell.dir / "config.toml").exists() else "new"
