"""The key layout on the bus, in one place.

Everything of run ``<run>`` lives under ``fedmarl/<run>/``::

    state/<uav>              per-tick StateMsg of one UAV
    fed/up/<group>/<uav>     LocalUpdate of one member
    fed/global/<group>       GlobalModel of one group
    ctl/<kind>               Control messages (membership, start, stop, halt, resume, schedule, ...)
    episodes                 EpisodeReport rows
    metrics/<uav>            Metrics of one process
    alive/<uav>              liveliness token of one process (``coordinator`` for the coordinator)

Names (run, UAV, group, kind) are single key chunks of letters, digits, ``_``, ``.`` and ``-``;
functions ending in ``_all`` return key expressions with ``*`` for subscribing.
"""

from __future__ import annotations

import re
from typing import NamedTuple

ROOT = "fedmarl"
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")


def check_name(name: str, what: str = "name") -> str:
    """``name`` if it is a valid single key chunk, else ValueError naming ``what``."""
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise ValueError(f"{what} {name!r}: use letters, digits, '_', '.', '-' only (it becomes a key chunk)")
    return name


def _n(name: str, what: str) -> str:
    return name if name == "*" else check_name(name, what)


def run_prefix(run: str) -> str:
    """``fedmarl/<run>``: subscribe to ``run_prefix(run) + "/**"`` for everything of a run."""
    return f"{ROOT}/{check_name(run, 'run')}"


def state(run: str, uav: str) -> str:
    return f"{run_prefix(run)}/state/{_n(uav, 'uav')}"


def state_all(run: str) -> str:
    return state(run, "*")


def fed_up(run: str, group: str, uav: str) -> str:
    return f"{run_prefix(run)}/fed/up/{_n(group, 'group')}/{_n(uav, 'uav')}"


def fed_up_all(run: str, group: str = "*") -> str:
    return fed_up(run, group, "*")


def fed_global(run: str, group: str) -> str:
    return f"{run_prefix(run)}/fed/global/{_n(group, 'group')}"


def fed_global_all(run: str) -> str:
    return fed_global(run, "*")


def ctl(run: str, kind: str) -> str:
    return f"{run_prefix(run)}/ctl/{_n(kind, 'kind')}"


def ctl_all(run: str) -> str:
    return ctl(run, "*")


def episodes(run: str) -> str:
    return f"{run_prefix(run)}/episodes"


def metrics(run: str, uav: str) -> str:
    return f"{run_prefix(run)}/metrics/{_n(uav, 'uav')}"


def metrics_all(run: str) -> str:
    return metrics(run, "*")


def alive(run: str, uav: str) -> str:
    return f"{run_prefix(run)}/alive/{_n(uav, 'uav')}"


def alive_all(run: str) -> str:
    return alive(run, "*")


class Key(NamedTuple):
    """A parsed concrete key: ``kind`` is ``state``, ``fed_up``, ``fed_global``, ``ctl``,
    ``episodes``, ``metrics`` or ``alive``; ``name`` the UAV, group or control kind; ``group``
    the group of a ``fed_up`` key."""

    run: str
    kind: str
    name: str | None = None
    group: str | None = None


def parse(key: str) -> Key:
    """The parts of a concrete key of this layout; ValueError for anything else."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not all(_CHUNK.match(p) for p in parts[1:]):
        raise ValueError(f"not a fedmarl key: {key!r}")
    run, rest = parts[1], parts[2:]
    head = rest[0]
    if head in ("state", "metrics", "alive", "ctl") and len(rest) == 2:
        return Key(run, head, rest[1])
    if head == "episodes" and len(rest) == 1:
        return Key(run, "episodes")
    if head == "fed" and len(rest) == 4 and rest[1] == "up":
        return Key(run, "fed_up", rest[3], rest[2])
    if head == "fed" and len(rest) == 3 and rest[1] == "global":
        return Key(run, "fed_global", rest[2], rest[2])
    raise ValueError(f"not a fedmarl key: {key!r}")
