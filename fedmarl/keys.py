"""The key layout on the bus, in one place.

Everything of run ``<run>`` lives under ``fedmarl/<run>/``::

    state/<uav>              per-tick StateMsg of one UAV
    fed/up/<group>/<uav>     LocalUpdate of one member
    fed/global/<group>       GlobalModel of one group
    ctl/<sender>/<kind>      Control messages of one sender (``coordinator`` or a UAV): start, stop, ready, ...
    episodes/<uav>           EpisodeReport rows of the UAV that reports them, and learner summaries
    alive/<uav>              liveliness token of one process (``coordinator`` for the coordinator)

Names (run, UAV, group, kind) are single key chunks of letters, digits, ``_``, ``.`` and ``-``;
functions ending in ``_all`` return key expressions with ``*`` for subscribing.

Every key names the one process that may put on it (``fed/global`` is the coordinator's), so a
receiver can check a message's ``sender`` against its key and Zenoh's access control can allow
each process its own keys only (docs/security.md).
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


COORDINATOR = "coordinator"
"""The coordinator's name: the ``sender`` of its messages, its control keys and its token."""


OBSERVER = "observer"
"""The name of a read-only watcher (``fedmarl watch``): its certificate's common name in secure
mode. It owns no key and declares no liveliness token, so the swarm never counts it."""


def ctl(run: str, sender: str, kind: str) -> str:
    """``ctl/<sender>/<kind>``: a control message of kind ``kind`` sent by ``sender``."""
    return f"{run_prefix(run)}/ctl/{_n(sender, 'sender')}/{_n(kind, 'kind')}"


def ctl_from(run: str, sender: str) -> str:
    """Every control message of one sender (a UAV subscribes to the coordinator's only)."""
    return ctl(run, sender, "*")


def ctl_all(run: str) -> str:
    return ctl(run, "*", "*")


def episodes(run: str, uav: str) -> str:
    return f"{run_prefix(run)}/episodes/{_n(uav, 'uav')}"


def episodes_all(run: str) -> str:
    return episodes(run, "*")


def alive(run: str, uav: str) -> str:
    return f"{run_prefix(run)}/alive/{_n(uav, 'uav')}"


def alive_all(run: str) -> str:
    return alive(run, "*")


def observed(run: str) -> list[str]:
    """What an observer subscribes to: every UAV's state and episodes, the federation's updates
    and global models, and what the coordinator says (the access control grants it these only)."""
    return [state_all(run), episodes_all(run), fed_up_all(run), fed_global_all(run), ctl_from(run, COORDINATOR)]


class Key(NamedTuple):
    """A parsed concrete key: ``kind`` is ``state``, ``fed_up``, ``fed_global``, ``ctl``,
    ``episodes`` or ``alive``; ``name`` the UAV, group or control kind; ``group``
    the group of a ``fed_up`` / ``fed_global`` key; ``sender`` who alone may put on it."""

    run: str
    kind: str
    name: str | None = None
    group: str | None = None
    sender: str | None = None


def parse(key: str) -> Key:
    """The parts of a concrete key of this layout; ValueError for anything else."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT or not all(_CHUNK.match(p) for p in parts[1:]):
        raise ValueError(f"not a fedmarl key: {key!r}")
    run, rest = parts[1], parts[2:]
    head = rest[0]
    if head in ("state", "alive", "episodes") and len(rest) == 2:
        return Key(run, head, rest[1], None, rest[1])
    if head == "ctl" and len(rest) == 3:
        return Key(run, "ctl", rest[2], None, rest[1])
    if head == "fed" and len(rest) == 4 and rest[1] == "up":
        return Key(run, "fed_up", rest[3], rest[2], rest[3])
    if head == "fed" and len(rest) == 3 and rest[1] == "global":
        return Key(run, "fed_global", rest[2], rest[2], COORDINATOR)
    raise ValueError(f"not a fedmarl key: {key!r}")
