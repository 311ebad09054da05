"""The model zoo: every published policy of the results pages, by name.

    fedmarl eval zoo:<row>/<seed> [--episodes N] [--seed S] [--set k=v ...] [--zoo PATH]

The manifest, ``docs/results/zoo.toml``, has one ``[[entry]]`` per published policy and
training seed: the table row it stands behind (``row``, the id the page's table carries in its
``zoo`` column or row), the training ``seed``, the ``page`` and ``table``, the ``scenario`` and
shipped ``config`` it was trained from, its ``path`` (a run directory, a learner checkpoint or a
global model, as ``fedmarl eval`` takes), the committed ``eval`` file its figure was read from,
the ``figure`` the page gives for it (eval metrics of that file), and ``[entry.args]``: the
evaluation arguments that made the figure (``episodes``, ``seed``, ``policy``, ``sample``,
``set``). Paths are relative to the manifest's folder. ``fedmarl eval zoo:<row>/<seed>``
applies the entry's arguments as if they were given on the command line; the user's own
``--episodes``, ``--seed``, ``--policy`` and ``--set`` (after the entry's) override them.

Where the manifest is looked for, the first that exists:

1. ``--zoo PATH`` (``fedmarl eval``), the ``manifest`` argument here;
2. the ``FEDMARL_ZOO`` environment variable;
3. ``docs/results/zoo.toml`` of the source tree the ``fedmarl`` package was imported from (a
   checkout, or an editable install of one);
4. ``docs/results/zoo.toml`` under the current directory (an installed wheel, run in a checkout).

Every field is checked when the manifest is read; an error names the manifest, the entry and
the field. Only the standard library here: the manifest is TOML (``tomllib``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import fedmarl
from fedmarl.config import ConfigError

PREFIX = "zoo:"
ENV = "FEDMARL_ZOO"
RELATIVE = Path("docs") / "results" / "zoo.toml"
ROW = re.compile(r"^[a-z0-9][a-z0-9._-]*$")
POLICIES = ("uav", "global")
FIELDS = {"row", "seed", "page", "table", "scenario", "config", "path", "eval", "figure", "args"}
ARGS = {"episodes", "seed", "policy", "sample", "set"}


@dataclass(frozen=True)
class Entry:
    """One published policy at one training seed."""

    row: str
    seed: int
    page: str
    table: str
    scenario: str
    config: str
    path: Path  # absolute: what `fedmarl eval` flies
    eval_file: Path  # absolute: the committed eval.json the figure comes from
    figure: dict[str, float]
    episodes: int
    eval_seed: int
    policy: str = "uav"
    sample: bool = False
    sets: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ref(self) -> str:
        return f"{PREFIX}{self.row}/{self.seed}"

    def eval_args(self, episodes=None, seed=None, policy=None, sample=False, sets=()) -> dict:
        """``fedmarl eval``'s arguments: the entry's, overridden by those given (None: not given);
        the given ``sets`` come after the entry's, so they win. ``sample`` can only be added."""
        return {
            "source": str(self.path),
            "episodes": self.episodes if episodes is None else int(episodes),
            "seed": self.eval_seed if seed is None else int(seed),
            "policy": self.policy if policy is None else policy,
            "sample": bool(self.sample or sample),
            "sets": [*self.sets, *sets],
        }

    def default_out(self, args: dict) -> Path:
        """``runs/zoo/<row>_s<seed>/<digest of the arguments>``: never inside the manifest's tree."""
        digest = hashlib.sha256(json.dumps([self.ref, args], sort_keys=True).encode()).hexdigest()[:10]
        return Path("runs") / "zoo" / f"{self.row}_s{self.seed}" / digest


def is_ref(arg) -> bool:
    """Whether a SOURCE argument names a zoo entry (``zoo:<row>/<seed>``)."""
    return isinstance(arg, str) and arg.startswith(PREFIX)


def manifest_path(explicit: str | Path | None = None) -> Path:
    """The manifest to read (the module docstring's order); FileNotFoundError listing where it looked."""
    if explicit is not None:
        p = Path(explicit)
        if not p.is_file():
            raise FileNotFoundError(f"--zoo {explicit}: no such manifest")
        return p
    env = os.environ.get(ENV)
    if env:
        if not Path(env).is_file():
            raise FileNotFoundError(f"{ENV}={env}: no such manifest")
        return Path(env)
    tried = [Path(fedmarl.__file__).resolve().parents[1] / RELATIVE, Path.cwd() / RELATIVE]
    for p in tried:
        if p.is_file():
            return p
    raise FileNotFoundError(
        "no zoo manifest: looked in " + ", ".join(str(p) for p in tried) + f"; give --zoo PATH or set {ENV}"
    )


def load(manifest: str | Path | None = None) -> list[Entry]:
    """Every entry of the manifest, each field checked (ConfigError naming the entry and field)."""
    path = manifest_path(manifest)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"not valid TOML: {exc}") from None
    extra = sorted(set(doc) - {"entry"})
    if extra:
        raise ConfigError(str(path), f"unknown top-level keys {extra}; expected only [[entry]] tables")
    raw = doc.get("entry")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(str(path), "no [[entry]] tables")
    base = path.resolve().parent
    out, seen = [], {}
    for i, e in enumerate(raw):
        entry = _entry(e, base, f"{path}, entry {i + 1}")
        key = (entry.row, entry.seed)
        if key in seen:
            raise ConfigError(f"{path}, entry {i + 1}", f"{entry.ref} is already entry {seen[key]}")
        seen[key] = i + 1
        out.append(entry)
    return out


def lookup(ref: str, manifest: str | Path | None = None) -> Entry:
    """The entry ``zoo:<row>/<seed>`` names; ConfigError for an unknown or malformed name,
    FileNotFoundError when its policy is not on disk."""
    if not is_ref(ref):
        raise ConfigError("SOURCE", f"{ref!r} is not a zoo name ({PREFIX}<row>/<seed>)")
    body = ref[len(PREFIX) :]
    row, _, seed = body.partition("/")
    entries = load(manifest)
    of_row = sorted((e for e in entries if e.row == row), key=lambda e: e.seed)
    if not of_row:
        near = sorted({e.row for e in entries if e.row.split("-")[0] == row.split("-")[0]}) or sorted(
            {e.row for e in entries}
        )
        shown = ", ".join(near[:12]) + (", ..." if len(near) > 12 else "")
        raise ConfigError(ref, f"no zoo row {row!r}; rows: {shown}")
    seeds = ", ".join(e.ref for e in of_row)
    if not re.fullmatch(r"\d+", seed):
        raise ConfigError(ref, f"give the training seed after the row: {seeds}")
    hit = next((e for e in of_row if e.seed == int(seed)), None)
    if hit is None:
        raise ConfigError(ref, f"row {row!r} has no seed {seed}; it has {seeds}")
    if not hit.path.exists():
        raise FileNotFoundError(f"{ref}: its policy {hit.path} is not here (a checkout without docs/results?)")
    return hit


def _entry(e, base: Path, where: str) -> Entry:
    if not isinstance(e, dict):
        raise ConfigError(where, "an [[entry]] must be a table")
    label = f"{where} ({e.get('row', '?')}/{e.get('seed', '?')})"
    missing, extra = sorted(FIELDS - set(e)), sorted(set(e) - FIELDS)
    if missing or extra:
        raise ConfigError(label, f"missing fields {missing}" if missing else f"unknown fields {extra}")
    row = e["row"]
    if not isinstance(row, str) or not ROW.match(row):
        raise ConfigError(label, f"row: expected lower-case letters, digits, '.', '_' or '-', got {row!r}")
    for k in ("page", "table", "scenario", "config"):
        if not isinstance(e[k], str) or not e[k].strip():
            raise ConfigError(label, f"{k}: expected a non-empty string, got {e[k]!r}")
    paths = {k: _relative(e[k], base, label, k) for k in ("path", "eval")}
    figure = e["figure"]
    if not isinstance(figure, dict) or not figure:
        raise ConfigError(label, "figure: expected a table of metric = value")
    for k, v in figure.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(label, f"figure.{k}: expected a finite number, got {v!r}")
    a = e["args"]
    if not isinstance(a, dict):
        raise ConfigError(label, "args: expected a table (episodes, seed, policy, sample, set)")
    missing, extra = sorted({"episodes", "seed"} - set(a)), sorted(set(a) - ARGS)
    if missing or extra:
        raise ConfigError(label, f"args: missing {missing}" if missing else f"args: unknown fields {extra}")
    policy, sample, sets = a.get("policy", "uav"), a.get("sample", False), a.get("set", [])
    if policy not in POLICIES:
        raise ConfigError(label, f"args.policy: expected one of {POLICIES}, got {policy!r}")
    if not isinstance(sample, bool):
        raise ConfigError(label, f"args.sample: expected true or false, got {sample!r}")
    if not isinstance(sets, list) or not all(isinstance(s, str) and s.partition("=")[0].strip() for s in sets):
        raise ConfigError(label, f"args.set: expected a list of 'key=value' strings, got {sets!r}")
    if not all("=" in s for s in sets):
        raise ConfigError(label, f"args.set: every item is key=value, got {sets!r}")
    return Entry(
        row=row,
        seed=_int(e["seed"], label, "seed", 0),
        page=e["page"],
        table=e["table"],
        scenario=e["scenario"],
        config=e["config"],
        path=paths["path"],
        eval_file=paths["eval"],
        figure={k: float(v) for k, v in figure.items()},
        episodes=_int(a["episodes"], label, "args.episodes", 1),
        eval_seed=_int(a["seed"], label, "args.seed", 0),
        policy=policy,
        sample=sample,
        sets=tuple(sets),
    )


def _int(v, label: str, key: str, least: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < least:
        raise ConfigError(label, f"{key}: expected an integer ≥ {least}, got {v!r}")
    return v


def _relative(v, base: Path, label: str, key: str) -> Path:
    """A path inside the manifest's folder, given relative to it."""
    if not isinstance(v, str) or not v or Path(v).is_absolute():
        raise ConfigError(label, f"{key}: expected a path relative to the manifest's folder, got {v!r}")
    p = (base / v).resolve()
    if base != p and base not in p.parents:
        raise ConfigError(label, f"{key}: {v!r} leaves the manifest's folder")
    return p
