"""What a receiver admits from the bus: the checks after the wire schema (issue 15).

The wire decoder (:mod:`fedmarl.wire`) says whether bytes are *a* message; these screens say
whether it is a message *this* receiver should act on:

- attribution: the message is of this run, came on a key of its own type, and its ``sender``
  is the one process the key names (``state/<uav>`` only from ``<uav>``, ``fed/global/*``
  only from the coordinator, ``ctl/<sender>/<kind>`` only from ``<sender>`` with that kind);
- protocol: a control message is of a kind its sender's role sends, with the fields the
  coordinator's protocol gives that kind (right types, counters >= 0, one entry per world);
- the receiver's own state: a state message's shape, tick (the barrier's window) and bounds
  (:meth:`Screen.state`); an episode row's columns and its world's episode counter
  (:func:`episode_row_problem`).

Everything refused is counted by reason (:attr:`Screen.drops`) and nothing here raises on
any input, so a forged or malformed message can neither crash a process nor write a row.
Without authentication (``transport.secure = false``) a process that names itself right is
still believed; docs/security.md says what secure mode adds.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Iterable
from typing import Any

import numpy as np

from fedmarl import keys, wire

__all__ = ["Screen", "control_problem", "episode_row_problem", "COORDINATOR_KINDS", "MEMBER_KINDS", "position_limit"]

COORDINATOR = keys.COORDINATOR

# In `fedmarl debug` the in-process receivers of one message get the very same ``bytes`` object
# from the in-memory bus: it is decoded, and a state message's values are checked, once for all
# of them. Both are pure functions of the bytes (the decoded arrays are read-only views of them),
# so each receiver gets what decoding it alone would give; only identical objects hit (the
# bytes are kept alive beside their message, so an id is never reused while it is here). In
# `run` every message reaches a process once and these only miss.
_MEMO = 64  # entries; a tick's state messages of a swarm of a dozen UAVs
_decoded: dict[int, tuple[bytes, Any]] = {}
_checked: dict[int, tuple[Any, tuple, tuple | None]] = {}  # id(msg) -> (msg, the check's parameters, refusal)


def _remember(memo: dict, key: int, value: tuple) -> None:
    memo[key] = value
    if len(memo) > _MEMO:
        del memo[next(iter(memo))]


def _decode(data) -> Any:
    if type(data) is not bytes:
        return wire.decode(data)
    hit = _decoded.get(id(data))
    if hit is not None and hit[0] is data:
        return hit[1]
    msg = wire.decode(data)  # a WireError is not remembered
    _remember(_decoded, id(data), (data, msg))
    return msg


# ---------------------------------------------------------------------------- the protocol

_BIG = 1 << 53  # counters beyond this are no run's (and would overflow the next message's int64)


def _nat(v: Any) -> bool:
    return type(v) is int and 0 <= v < _BIG


def _text(v: Any) -> bool:
    return type(v) is str


def _num(v: Any) -> bool:
    return (type(v) is int or type(v) is float) and not (type(v) is float and math.isinf(v))


def _names(v: Any) -> bool:
    return type(v) is list and all(type(x) is str and keys._CHUNK.match(x) for x in v) and len(set(v)) == len(v)


def _rows(v: Any) -> bool:
    return type(v) is list and all(
        type(r) is dict and all(x is None or type(x) in (bool, int, float, str) for x in r.values()) for r in v
    )


def _counts(v: Any, worlds: int) -> bool:
    return type(v) is list and len(v) == worlds and all(_nat(x) for x in v)


_CHECKS: dict[str, Any] = {
    wire.NAT: _nat,
    wire.TEXT: _text,
    wire.NUM: _num,
    wire.NAMES: _names,
    wire.ROWS: _rows,
    wire.COUNTS: "counts",
    wire.DROPS: "drops",
}


def _kinds(from_coordinator: bool) -> dict[str, tuple[dict, dict]]:
    """kind -> (required fields, optional fields) of the records one side sends, each field's
    ``data`` key mapped to its check (``wire``'s field metadata: one place says the protocol)."""
    table = {}
    for kind, cls in wire.CONTROL_RECORDS.items():
        if cls.FROM_COORDINATOR != from_coordinator:
            continue
        need, opt = {}, {}
        for f in dataclasses.fields(cls):
            (need if f.default is dataclasses.MISSING else opt)[cls.data_key(f)] = _CHECKS[f.metadata["check"]]
        table[kind] = (need, opt)
    return table


COORDINATOR_KINDS: dict[str, tuple[dict, dict]] = _kinds(True)
"""The control kinds only the coordinator sends, and their ``data`` fields."""

MEMBER_KINDS: dict[str, tuple[dict, dict]] = _kinds(False)
"""The control kinds a UAV sends (``uav`` names the sender itself), and their ``data`` fields."""


def _field_ok(check: Any, v: Any, worlds: int) -> bool:
    if check == "counts":
        return _counts(v, worlds)
    if check == "drops":
        return type(v) is dict and all(_nat(x) for x in v.values())
    return check(v)


def control_problem(msg: wire.Control, worlds: int, names: Iterable[str]) -> str | None:
    """Why ``msg`` breaks the coordinator's protocol (wrong kind for its sender, a missing or
    mistyped field, a member that is not a UAV of the run), or ``None``."""
    table = COORDINATOR_KINDS if msg.sender == COORDINATOR else MEMBER_KINDS
    spec = table.get(msg.kind)
    if spec is None:
        return f"kind {msg.kind!r} is not sent by {'the coordinator' if msg.sender == COORDINATOR else 'a UAV'}"
    need, opt = spec
    d = msg.data
    for k, check in need.items():
        if k not in d or not _field_ok(check, d[k], worlds):
            return f"{msg.kind}: field {k!r} missing or mistyped"
    for k, check in opt.items():
        if d.get(k) is not None and not _field_ok(check, d[k], worlds):
            return f"{msg.kind}: field {k!r} mistyped"
    if "uav" in d and msg.sender != COORDINATOR and d["uav"] != msg.sender:
        return f"{msg.kind}: uav {d['uav']!r} is not its sender {msg.sender!r}"
    if msg.kind == "start":
        known = set(names)
        if not d["members"] or not set(d["members"]) <= known:
            return "start: members must be UAVs of this run"
    return None


# ---------------------------------------------------------------------------- episode rows

_FIXED = {
    "world": "nat",
    "episode": "nat",
    "status": "done",
    "end_tick": "nat",
    "length": "nat",
    "terminated": "bool",
    "truncated": "bool",
    "mean_return": "finite",
}


def episode_row_problem(row: dict, columns: Iterable[str], next_episode: np.ndarray) -> str | None:
    """Why a reported episode row must not be written, or ``None``.

    Every column of the run's episodes.csv must be there with its type (counters naturals,
    ``mean_return`` finite, the scenario's outcomes and returns numbers, NaN allowed), the world
    one of the run's, and the episode the next of that world's counter (``<=``: an older one is
    a repeat, which the append-only CSV skips). Episodes of a world end one after another, and
    every number below the counter is already a row (done, or aborted at a restart).
    """
    worlds = len(next_episode)
    for c in columns:
        if c not in row:
            return f"missing column {c!r}"
        v, want = row[c], _FIXED.get(c, "number")
        if want == "nat":
            ok = _nat(v)
        elif want == "bool":
            ok = type(v) is bool
        elif want == "done":
            ok = v == "done"
        elif want == "finite":
            ok = (type(v) is int or type(v) is float) and math.isfinite(v)
        else:
            ok = type(v) is int or type(v) is float
        if not ok:
            return f"column {c!r}: {v!r} is not what the run writes there"
    w, k = row["world"], row["episode"]
    if w >= worlds:
        return f"world {w} of {worlds}"
    if k > int(next_episode[w]):
        return f"episode {k} of world {w}: that world's next episode is {int(next_episode[w])}"
    if row["length"] > row["end_tick"] + 1:
        return f"length {row['length']} longer than the run up to tick {row['end_tick']}"
    return None


# ---------------------------------------------------------------------------- state bounds


def position_limit(scenario: Any) -> float | None:
    """How far from the origin (m, per axis) a state row's ``x, y`` (its first two columns) may
    be: twice the arena's half-size of ``scenario.render_info`` (the scenarios clamp positions
    to their walls; a missile may leave for a tick), or ``None`` when it draws no arena."""
    try:
        world = scenario.reset(0, np.arange(1), np.zeros(1, dtype=np.int64))
        arena = scenario.render_info(world, 0).get("arena")
    except Exception:  # a scenario without these: only the finiteness check applies
        return None
    if arena is None:
        return None
    a = np.abs(np.asarray(arena, dtype=np.float64))
    return float(2.0 * a.max()) if a.size and np.isfinite(a).all() else None


# ---------------------------------------------------------------------------- the screen

_TYPE_OF_KEY = {
    "state": wire.StateMsg,
    "fed_up": wire.LocalUpdate,
    "fed_global": wire.GlobalModel,
    "ctl": wire.Control,
    "episodes": wire.EpisodeReport,
}


class Screen:
    """Decodes and admits what one process receives; counts every refusal by reason.

    Args:
        run: the run id.
        me: this process's name (``coordinator`` or the UAV); its own echoes are skipped, uncounted.
        names: the run's UAVs (senders other than the coordinator must be one of them).
        worlds: W (control messages carry one counter per world).
        shapes: UAV index -> the shapes of its state message's ``state`` (``[W, k*D]``), ``obs``
            and ``action`` arrays (agents only; :meth:`for_agent` works them out).
        pos_limit: bound on the ``x, y`` columns of state rows (:func:`position_limit`).
        row_dim: D, the columns of one entity row (to find each owned row's ``x, y``).
    """

    def __init__(
        self,
        run: str,
        me: str,
        names: Iterable[str],
        worlds: int,
        shapes: dict[int, tuple[tuple, tuple, tuple]] | None = None,
        pos_limit: float | None = None,
        row_dim: int | None = None,
    ):
        self.run, self.me, self.worlds = run, me, int(worlds)
        self.names = list(names)
        self._known = set(self.names) | {COORDINATOR}
        self._shapes = dict(shapes or {})
        self._pos_limit = pos_limit
        self._row_dim = row_dim
        self.drops: Counter = Counter()
        """Refused messages by reason: ``malformed``, ``key``, ``run``, ``type``, ``sender``,
        ``stranger``, ``protocol``, ``shape``, ``tick``, ``bounds``, ``conflict``, ``shed`` (never
        decoded: the receive queue had no room), and whatever
        the receiver adds (``row``, ``round``, ...)."""
        self.last_reason: str | None = None
        """What the latest refusal said (for an event)."""
        self._parsed: dict[str, keys.Key | None] = {}

    @classmethod
    def for_agent(cls, run: str, uav: str, scenario: Any, worlds: int) -> Screen:
        """The screen of UAV ``uav``'s process: the run's processes, their message shapes and
        the arena's bound, from the scenario (duck-typed: ``fedmarl`` does not import ``sim``)."""
        ents = list(scenario.entities)
        procs = list(scenario.process_entities)
        d = int(scenario.entity_dim)
        shapes = {
            j: (
                (worlds, len(scenario.owned_rows(j)) * d),
                (worlds, scenario.observation_space(j).shape[0]),
                (worlds, int(scenario.act_dim)),
            )
            for j in procs
        }
        return cls(
            run, uav, [ents[j] for j in procs], worlds, shapes=shapes, pos_limit=position_limit(scenario), row_dim=d
        )

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())

    def count_shed(self, shed: int) -> None:
        """Take the receive queue's count of what it shed (``Subscription.shed``: a flooded key
        over its share, or a full queue) as the ``shed`` reason."""
        if shed > self.drops["shed"]:
            self.drops["shed"] = shed
            self.last_reason = "shed: the receive queue was full for a key or in all"

    def drop(self, reason: str, detail: str | None = None) -> None:
        self.drops[reason] += 1
        self.last_reason = f"{reason}: {detail}" if detail else reason

    def _key(self, key: str) -> keys.Key | None:
        k = self._parsed.get(key, False)
        if k is False:
            try:
                k = keys.parse(key)
            except ValueError:
                k = None
            if len(self._parsed) > 4096:  # a flood of made-up keys must not grow this
                self._parsed.clear()
            self._parsed[key] = k
        return k

    def admit(self, key: str, data: bytes) -> Any:
        """The decoded message if it is attributable and within the protocol, else ``None``."""
        k = self._key(key)
        if k is None:
            self.drop("key", key[:80])
            return None
        if k.sender == self.me:  # our own echo (or someone else using our keys: we act on neither)
            return None
        try:
            msg = _decode(data)
        except wire.WireError as e:
            self.drop("malformed", str(e)[:80])
            return None
        if k.run != self.run or msg.run != self.run:
            self.drop("run", f"{msg.run!r} on {key}")
            return None
        if type(msg) is not _TYPE_OF_KEY[k.kind]:
            self.drop("type", f"{msg.TYPE} on {key}")
            return None
        if msg.sender != k.sender:
            self.drop("sender", f"{msg.sender!r} on {key}")
            return None
        if k.sender not in self._known:
            self.drop("stranger", k.sender)
            return None
        if k.kind == "ctl":
            if msg.kind != k.name:
                self.drop("key", f"kind {msg.kind!r} on {key}")
                return None
            why = control_problem(msg, self.worlds, self.names)
            if why is not None:
                self.drop("protocol", why)
                return None
        elif k.group is not None and msg.group != k.group:
            self.drop("key", f"group {msg.group!r} on {key}")
            return None
        return msg

    def state(self, msg: wire.StateMsg, j: int | None, epoch: int, tick: int, running: bool, held: dict | None) -> bool:
        """Whether the state message ``msg`` of UAV index ``j`` goes to the barrier at ``tick``.

        Its arrays must have the sender's shapes and be finite, with every row's ``x, y``
        within the bound. Old ticks and other epochs are what retransmissions bring: skipped,
        not counted. A tick past ``tick + 1`` cannot be a member's in lockstep (nobody gets two
        ticks ahead of a process whose message it needs): counted while running (before a
        start the barrier's tick is not known yet: skipped, the sender retransmits). A second,
        different message for a tick already held is a conflict: the first is kept.
        """
        if j is None or j not in self._shapes:
            self.drop("stranger", msg.sender)
            return False
        params = (self._shapes[j], self._pos_limit, self._row_dim)
        hit = _checked.get(id(msg))
        if hit is not None and hit[0] is msg and hit[1] == params:
            refusal = hit[2]
        else:
            refusal = self._content_problem(msg, *params)
            _remember(_checked, id(msg), (msg, params, refusal))
        if refusal is not None:
            self.drop(*refusal)
            return False
        if msg.epoch != epoch or msg.tick < tick:
            return False
        if msg.tick > tick + 1:
            if running:
                self.drop("tick", f"{msg.sender} at tick {msg.tick}, the barrier at {tick}")
            return False
        prev = held.get(j) if held else None
        if prev is not None:
            if not np.array_equal(prev.state, msg.state):
                self.drop("conflict", f"two states of {msg.sender} for tick {msg.tick}")
            return False  # a retransmission, or a second voice: the first stays
        return True

    @staticmethod
    def _content_problem(msg: wire.StateMsg, shapes: tuple, lim: float | None, row_dim: int | None) -> tuple | None:
        """``(reason, detail)`` if a state message's arrays are not the sender's shapes, not
        finite or beyond the arena's bound; None if they pass (a pure function of the message)."""
        state_shape, obs_shape, act_shape = shapes
        s, obs, act = msg.state, msg.obs, msg.action
        if s.shape != state_shape or obs is None or obs.shape != obs_shape or act is None or act.shape != act_shape:
            return "shape", f"{msg.sender}: state {s.shape}"
        # This runs for every peer every tick: one sum per array (NaN and Inf carry through a
        # sum; a finite state so large its sum overflows is refused too), in plain Python for
        # the small messages of a few worlds, where numpy's per-call cost dominates.
        small = s.size + obs.size + act.size <= 1024
        if small:
            vals = s.ravel().tolist()
            total = sum(vals) + sum(obs.ravel().tolist()) + sum(act.ravel().tolist())
        else:
            total = float(s.sum()) + float(obs.sum()) + float(act.sum())
        if not math.isfinite(total):
            return "bounds", f"{msg.sender}: non-finite values"
        d = row_dim
        if lim is not None and d:
            if small:  # rows of D columns, x and y first
                xs, ys = vals[0::d], vals[1::d]
                far = max(max(xs), -min(xs), max(ys), -min(ys)) > lim
            else:
                xy = s.reshape(s.shape[0], -1, d)[:, :, :2]
                far = xy.max() > lim or xy.min() < -lim
            if far:
                return "bounds", f"{msg.sender}: position beyond {lim:g}"
        return None
