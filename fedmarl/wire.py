"""The wire codec: a few typed messages as msgpack maps, numpy arrays as (dtype, shape, bytes).

Every message is a msgpack map ``{"v": 1, "type": ..., "run": ..., "sender": ..., <fields>}``;
an array is the 3-element msgpack array ``[dtype name, [dims...], raw little-endian C-order
bytes]`` with the dtype from :data:`DTYPES`. docs/wire.md is the reference for other
implementations. No pickle, no msgpack extension types.

:func:`decode` validates every field, type and size and raises :class:`WireError` — and only
that — for anything malformed, so a receiver counts and drops a bad message instead of
crashing. :func:`encode` ends every map with ``"crc"``: the CRC-32 of the bytes between the
map's header and that entry, so a flipped bit or a cut payload fails to decode instead of
decoding to other values (a map without it, from a third party, is taken unchecked). Decoded arrays are zero-copy, read-only views of the payload (``np.frombuffer``);
copy one before writing to it. Unknown extra keys in a map are ignored (room to add optional
fields without a version bump); a missing or mistyped field is an error.
"""

from __future__ import annotations

import dataclasses
import math
import re
import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar

import msgpack
import numpy as np

__all__ = [
    "VERSION",
    "DTYPES",
    "MAX_MESSAGE_BYTES",
    "WireError",
    "StateMsg",
    "LocalUpdate",
    "GlobalModel",
    "Control",
    "ControlRecord",
    "CONTROL_RECORDS",
    "Poll",
    "Start",
    "Pause",
    "Stop",
    "Bye",
    "Ready",
    "Halted",
    "Started",
    "Done",
    "EpisodeReport",
    "MESSAGE_TYPES",
    "SAMPLE_MESSAGES",
    "encode",
    "decode",
]

VERSION = 1
#: Largest payload :func:`decode` accepts (bytes).
MAX_MESSAGE_BYTES = 256 * 1024 * 1024
MAX_NAME = 256  # run, sender, group, kind, tensor and column names (characters)
MAX_TEXT = 65536  # any other string
MAX_DIMS = 8
MAX_ITEMS = 1 << 20  # entries of any list or map
MAX_DEPTH = 4  # nesting of Control.data values
MAX_LEARNER_VALUES = 32  # statistics in one learner summary (EpisodeReport.learner)

#: Allowed array dtypes, by wire name; all are carried little-endian.
DTYPES: dict[str, np.dtype] = {
    name: np.dtype(name).newbyteorder("<")
    for name in (
        "bool",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "float16",
        "float32",
        "float64",
    )
}
_CODES: dict[np.dtype, str] = {dt: name for name, dt in DTYPES.items()}
_STAT_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_F32 = np.dtype("<f4")
_F64 = np.dtype("<f8")


class WireError(ValueError):
    """A message cannot be encoded, or a payload is not a valid message."""


# --------------------------------------------------------------------------- messages


class _Message:
    """Common behaviour: field-wise equality that compares arrays by dtype, shape and values."""

    __slots__ = ()
    TYPE: ClassVar[str] = ""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    __hash__ = None  # type: ignore[assignment]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        )
    if isinstance(a, dict) and isinstance(b, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


@dataclass(slots=True, kw_only=True, eq=False)
class StateMsg(_Message):
    """One UAV's state message of one tick, for all W worlds."""

    TYPE: ClassVar[str] = "state"
    run: str
    sender: str
    tick: int
    """Tick t of the run (monotonic over episodes)."""
    epoch: int = 0
    """Membership epoch (bumped whenever the swarm halts and resumes)."""
    state: np.ndarray
    """``[W, D]`` float64: own true state s_i(t)."""
    obs: np.ndarray | None = None
    """``[W, obs_dim]`` float32: o_i(t−1), for the critics."""
    action: np.ndarray | None = None
    """``[W, act_dim]`` float32: a_i(t−1). (No reward: every process referees the joint truth
    itself, so every reward is known to everyone without being sent.)"""


@dataclass(slots=True, kw_only=True, eq=False)
class LocalUpdate(_Message):
    """A member's parameters for one federation round."""

    TYPE: ClassVar[str] = "update"
    run: str
    sender: str
    group: str
    round: int
    tick: int = 0
    """Tick at which the update was made."""
    samples: int
    """Transitions learned from since the last round (the FedAvg weight)."""
    params: dict[str, np.ndarray]
    """Named float32 tensors."""
    base_round: int = -1
    """Round of the global model the member last adopted before making this update (-1: none
    yet), so staleness = round − 1 − base_round; the coordinator refuses one at or past
    ``round`` (it cannot start from a model not made yet)."""


@dataclass(slots=True, kw_only=True, eq=False)
class GlobalModel(_Message):
    """The aggregated model of one group and round; empty ``params`` = no quorum, keep your own."""

    TYPE: ClassVar[str] = "global"
    run: str
    sender: str
    group: str
    round: int
    params: dict[str, np.ndarray]
    participants: list[str] = field(default_factory=list)
    """Members whose updates were averaged, sorted. (When to adopt it is the member's own
    deterministic rule: the round's tick + ``fed.deadline_ms``, plus the downlink's simulated
    delay; nothing on the wire decides it.)"""
    version: int = -1
    """``async`` / ``buffered`` federation: the version of ``params`` (-1: a sync round's result)."""
    time_s: float = -1.0
    """``async`` / ``buffered``: the simulated time that version was made (the member adopts it
    that long plus the downlink's delay after); -1 with ``version`` >= 0: the group's latest
    model, re-sent before an epoch starts."""


@dataclass(slots=True, kw_only=True, eq=False)
class Control(_Message):
    """Coordination, the envelope of one typed control record (:class:`Start`, :class:`Ready`, ...)."""

    TYPE: ClassVar[str] = "control"
    run: str
    sender: str
    kind: str
    """One of :data:`CONTROL_RECORDS` (``poll``, ``start``, ``ready``, ...): :meth:`record` types it."""
    data: dict[str, Any] = field(default_factory=dict)
    """JSON-like: None, bool, int, float, str, and lists / maps of those (nesting ≤ 4)."""

    def record(self) -> ControlRecord:
        """This message as its typed record (:data:`CONTROL_RECORDS`); ``WireError`` for an unknown
        kind or a missing field. The field *types* are the receiver's check
        (``fedmarl.screen.control_problem``), made before it acts on a record."""
        cls = CONTROL_RECORDS.get(self.kind)
        if cls is None:
            _fail(f"control kind {self.kind!r} is not one of {sorted(CONTROL_RECORDS)}")
        return cls.from_data(self.data)

    @classmethod
    def of(cls, run: str, sender: str, record: ControlRecord) -> Control:
        """The envelope of ``record`` sent by ``sender``."""
        return cls(run=run, sender=sender, kind=record.KIND, data=record.to_data())


# --------------------------------------------------------------------------- control records
# The membership protocol (docs/wire.md, "control"): what the coordinator and a UAV tell each
# other, one record per kind. Each field's ``check`` names how a receiver validates its value
# (``fedmarl.screen``): NAT an int in [0, 2^53), TEXT a str, NUM an int or a non-infinite float,
# NAMES distinct UAV names, COUNTS one NAT per world, ROWS flat maps of scalars, DROPS a map of
# NATs. A field with a default is optional, and left out of ``data`` while it is ``None``.

NAT, TEXT, NUM, NAMES, COUNTS, ROWS, DROPS = "nat", "text", "num", "names", "counts", "rows", "drops"


def _req(check: str, key: str | None = None) -> Any:
    return field(metadata={"check": check, "key": key})


def _opt(check: str, key: str | None = None) -> Any:
    return field(default=None, metadata={"check": check, "key": key})


class ControlRecord:
    """Common behaviour of the typed control records: to and from a ``Control.data`` map."""

    __slots__ = ()
    KIND: ClassVar[str] = ""
    FROM_COORDINATOR: ClassVar[bool] = True

    @classmethod
    def data_key(cls, f: dataclasses.Field) -> str:
        return f.metadata.get("key") or f.name

    def to_data(self) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None or f.default is dataclasses.MISSING:
                out[self.data_key(f)] = v
        return out

    @classmethod
    def from_data(cls, data: dict[str, Any]) -> ControlRecord:
        kw = {}
        for f in dataclasses.fields(cls):
            k = cls.data_key(f)
            if k in data:
                kw[f.name] = data[k]
            elif f.default is dataclasses.MISSING:
                _fail(f"{cls.KIND}: field {k!r} missing")
        return cls(**kw)


@dataclass(frozen=True, slots=True, kw_only=True)
class Poll(ControlRecord):
    """Coordinator → all: who is here, and where do you stand? (start and resume handshake)"""

    KIND: ClassVar[str] = "poll"


@dataclass(frozen=True, slots=True, kw_only=True)
class Start(ControlRecord):
    """Coordinator → all: an epoch begins with these members from these counters."""

    KIND: ClassVar[str] = "start"
    epoch: int = _req(NAT)
    members: list[str] = _req(NAMES)
    tick: int = _req(NAT)
    e_done: int = _req(NAT)
    next_round: int = _req(NAT)
    next_episode: list[int] = _req(COUNTS)
    global_round: int | None = _opt(NAT, key="global")  # the round of the global model to start from


@dataclass(frozen=True, slots=True, kw_only=True)
class Pause(ControlRecord):
    """Coordinator → all: halt (membership changes); an epoch follows."""

    KIND: ClassVar[str] = "pause"
    reason: str | None = _opt(TEXT)


@dataclass(frozen=True, slots=True, kw_only=True)
class Stop(ControlRecord):
    """Coordinator → all: save and leave."""

    KIND: ClassVar[str] = "stop"
    reason: str | None = _opt(TEXT)


@dataclass(frozen=True, slots=True, kw_only=True)
class Bye(ControlRecord):
    """Coordinator → all: it has every report; the sessions may close."""

    KIND: ClassVar[str] = "bye"
    status: str | None = _opt(TEXT)


@dataclass(frozen=True, slots=True, kw_only=True)
class _Standing(ControlRecord):
    """Where a member stands: the counters every member agrees on (``Ready``, ``Halted``)."""

    FROM_COORDINATOR: ClassVar[bool] = False
    uav: str = _req(TEXT)
    epoch: int = _req(NAT)
    tick: int = _req(NAT)
    e_done: int = _req(NAT)
    next_round: int = _req(NAT)
    next_episode: list[int] = _req(COUNTS)


@dataclass(frozen=True, slots=True, kw_only=True)
class Ready(_Standing):
    """UAV → coordinator, answering a poll before its first epoch: where it stands."""

    KIND: ClassVar[str] = "ready"


@dataclass(frozen=True, slots=True, kw_only=True)
class Halted(_Standing):
    """UAV → coordinator: it stopped ticking (a member was lost, or a pause), and where it stands."""

    KIND: ClassVar[str] = "halted"
    reason: str | None = _opt(TEXT)


@dataclass(frozen=True, slots=True, kw_only=True)
class Started(ControlRecord):
    """UAV → coordinator: it runs the epoch (the acknowledgement of a start)."""

    KIND: ClassVar[str] = "started"
    FROM_COORDINATOR: ClassVar[bool] = False
    uav: str = _req(TEXT)
    epoch: int = _req(NAT)


@dataclass(frozen=True, slots=True, kw_only=True)
class Done(ControlRecord):
    """UAV → coordinator: it finished (``status``), with its counters and what its links did."""

    KIND: ClassVar[str] = "done"
    FROM_COORDINATOR: ClassVar[bool] = False
    status: str = _req(TEXT)
    uav: str | None = _opt(TEXT)
    epoch: int | None = _opt(NAT)
    tick: int | None = _opt(NAT)
    e_done: int | None = _opt(NAT)
    next_round: int | None = _opt(NAT)
    next_episode: list[int] | None = _opt(COUNTS)
    comm: list[dict] | None = _opt(ROWS)  # its receiving links' counters (comm.csv rows)
    bad_messages: int | None = _opt(NAT)
    dropped: dict[str, int] | None = _opt(DROPS)  # refusals by reason
    ticks_run: int | None = _opt(NAT)
    run_wall_s: float | None = _opt(NUM)
    compute_s: float | None = _opt(NUM)
    last_summary: int | None = _opt(NAT)  # the world-episodes of its last learner summary (EpisodeReport.learner)


CONTROL_RECORDS: dict[str, type[ControlRecord]] = {
    c.KIND: c for c in (Poll, Start, Pause, Stop, Bye, Ready, Halted, Started, Done)
}
"""Every control kind and its record."""


@dataclass(slots=True, kw_only=True, eq=False)
class EpisodeReport(_Message):
    """Rows of episodes.csv: one per finished (world, episode)."""

    TYPE: ClassVar[str] = "episodes"
    run: str
    sender: str
    rows: list[dict[str, Any]]
    """Each a map of column name to None, bool, int, float or str."""
    learner: dict[str, Any] | None = None
    """A learning UAV's summary of its gradient steps since its last (``log.learner_every``):
    ``{"episodes": e, "tick": t, "updates": n, "values": {name: mean}}`` — the swarm's completed
    world-episodes and the tick it was made at, the steps it covers, the mean of each statistic
    the learner returned over them (at most :data:`MAX_LEARNER_VALUES`, finite). ``None``: none."""


MESSAGE_TYPES: dict[str, type] = {c.TYPE: c for c in (StateMsg, LocalUpdate, GlobalModel, Control, EpisodeReport)}


# --------------------------------------------------------------------------- encoding


def _enc_array(a: Any, name: str, dtype: np.dtype | None = None) -> list:
    if dtype is not None:
        a = np.asarray(a, dtype=dtype)
    elif not isinstance(a, np.ndarray):
        a = np.asarray(a)
    dt = a.dtype
    code = _CODES.get(dt)
    if code is None:
        if dt.byteorder == ">" and dt.newbyteorder("<") in _CODES:
            a = a.astype(dt.newbyteorder("<"))
            code = _CODES[a.dtype]
        else:
            raise WireError(f"{name}: dtype {dt} is not allowed on the wire; allowed: {', '.join(DTYPES)}")
    if a.ndim > MAX_DIMS:
        raise WireError(f"{name}: {a.ndim} dimensions, at most {MAX_DIMS}")
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    return [code, list(a.shape), a.data]


def _enc_params(params: dict, name: str) -> dict:
    if not isinstance(params, dict):
        raise WireError(f"{name}: expected a dict of arrays, got {type(params).__name__}")
    out = {}
    for k, v in params.items():
        if type(k) is not str or len(k) > MAX_NAME:
            raise WireError(f"{name}: tensor names must be strings of <= {MAX_NAME} characters, got {k!r}")
        out[k] = _enc_array(v, f"{name}[{k!r}]")
    return out


def _plain(x: Any, name: str, depth: int) -> Any:
    """``x`` as JSON-like msgpack values (numpy scalars unwrapped, tuples as lists), or WireError."""
    if x is None or type(x) in (bool, int, float, str):
        return x
    if isinstance(x, np.generic):
        return _plain(x.item(), name, depth)
    if isinstance(x, bool):  # subclasses (IntEnum, str enums, ...) as their base type
        return bool(x)
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return float(x)
    if isinstance(x, str):
        return str(x)
    if depth >= MAX_DEPTH:
        raise WireError(f"{name}: nested deeper than {MAX_DEPTH}")
    if isinstance(x, (list, tuple)):
        return [_plain(v, f"{name}[{i}]", depth + 1) for i, v in enumerate(x)]
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if type(k) is not str:
                raise WireError(f"{name}: map keys must be strings, got {k!r}")
            out[k] = _plain(v, f"{name}.{k}", depth + 1)
        return out
    raise WireError(f"{name}: {type(x).__name__} cannot go on the wire (use None, bool, int, float, str, list, dict)")


def _head(m: Any) -> dict:
    return {"v": VERSION, "type": m.TYPE, "run": m.run, "sender": m.sender}


def _enc_fixed(a: Any, name: str, dt: np.dtype, code: str, ndim: int, w: int) -> list:
    """An array whose dtype and rank the schema fixes (the hot path of state messages)."""
    if type(a) is not np.ndarray or a.dtype != dt or not a.flags.c_contiguous:
        try:
            a = np.ascontiguousarray(a, dtype=dt)
        except (TypeError, ValueError) as e:
            raise WireError(f"{name}: cannot convert to {code}: {e}") from None
    shape = a.shape
    if len(shape) != ndim or (w >= 0 and shape[0] != w):
        raise WireError(
            f"{name}: expected a {ndim}-D array" + (f" with {w} worlds" if w >= 0 else "") + f", got shape {shape}"
        )
    return [code, list(shape), a.data]


def _enc_state(m: StateMsg) -> dict:
    run, sender, tick, epoch = m.run, m.sender, m.tick, m.epoch
    if not (
        type(run) is str
        and type(sender) is str
        and 0 < len(run) <= MAX_NAME
        and 0 < len(sender) <= MAX_NAME
        and type(tick) is int
        and type(epoch) is int
        and tick >= 0
        and epoch >= 0
    ):
        _check_head_out(m)  # says what is wrong
    state = _enc_fixed(m.state, "state", _F64, "float64", 2, -1)
    w = state[1][0]
    d = {"v": VERSION, "type": "state", "run": run, "sender": sender, "tick": tick, "epoch": epoch, "state": state}
    if m.obs is not None:
        d["obs"] = _enc_fixed(m.obs, "obs", _F32, "float32", 2, w)
    if m.action is not None:
        d["action"] = _enc_fixed(m.action, "action", _F32, "float32", 2, w)
    return d


def _enc_update(m: LocalUpdate) -> dict:
    d = _head(m)
    d.update(
        group=m.group,
        round=m.round,
        tick=m.tick,
        samples=m.samples,
        base_round=m.base_round,
        params=_enc_params(m.params, "params"),
    )
    return d


def _enc_global(m: GlobalModel) -> dict:
    d = _head(m)
    d.update(
        group=m.group,
        round=m.round,
        params=_enc_params(m.params, "params"),
        participants=_plain(m.participants, "participants", 0),
    )
    if type(m.version) is not int or m.version < -1:
        raise WireError(f"version: expected an int >= -1, got {m.version!r}")
    if type(m.time_s) not in (int, float) or not (math.isfinite(m.time_s) and m.time_s >= -1.0):
        raise WireError(f"time_s: expected a finite number >= -1, got {m.time_s!r}")
    # (left out where they hold their defaults, as in a sync round's result: the bytes it always had)
    if m.version != -1:
        d["version"] = int(m.version)
    if m.time_s != -1.0:
        d["time_s"] = float(m.time_s)
    return d


def _enc_control(m: Control) -> dict:
    d = _head(m)
    d.update(kind=m.kind, data=_plain(m.data, "data", 0))
    return d


def _enc_episodes(m: EpisodeReport) -> dict:
    d = _head(m)
    d["rows"] = _plain(m.rows, "rows", 0)
    if m.learner is not None:
        d["learner"] = _learner(_plain(m.learner, "learner", 0))
    return d


_ENCODERS = {
    StateMsg: _enc_state,
    LocalUpdate: _enc_update,
    GlobalModel: _enc_global,
    Control: _enc_control,
    EpisodeReport: _enc_episodes,
}


def encode(msg: Any) -> bytes:
    """``msg`` (one of the message dataclasses) as msgpack bytes.

    Arrays are converted to the field's dtype where the schema fixes one (state float64,
    obs/action float32); the result always passes :func:`decode` (round-trip checked in tests).

    Raises:
        WireError: an unknown message type, a disallowed dtype, or a value that is not wire data.
    """
    enc = _ENCODERS.get(type(msg))
    if enc is None:
        raise WireError(
            f"cannot encode {type(msg).__name__}; expected one of {', '.join(c.__name__ for c in _ENCODERS)}"
        )
    try:
        data = msgpack.packb(enc(msg), use_bin_type=True)
    except WireError:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise WireError(f"cannot encode {type(msg).__name__}: {e}") from None
    data = _seal(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(f"{type(msg).__name__} is {len(data)} bytes, more than MAX_MESSAGE_BYTES ({MAX_MESSAGE_BYTES})")
    if enc is not _enc_state:  # (state messages check their header inline, on the hot path)
        _check_head_out(msg)  # decode would reject these; say so here, where it is cheap to fix
    return data


# The integrity entry that ends every encoded map: key "crc" (fixstr) and a uint32.
_CRC_KEY = b"\xa3crc\xce"
_CRC_LEN = len(_CRC_KEY) + 4


def _map_header(data) -> tuple[int, int]:
    """(entries, header length) of the msgpack map at the start of ``data``; (-1, 0) if none."""
    b = data[0] if len(data) else 0
    if 0x80 <= b <= 0x8F:
        return b & 0x0F, 1
    if b == 0xDE and len(data) >= 3:
        return (data[1] << 8) | data[2], 3
    if b == 0xDF and len(data) >= 5:
        return int.from_bytes(data[1:5], "big"), 5
    return -1, 0


def _seal(body: bytes) -> bytes:
    """``body`` (a packed map) with one more entry, ``"crc": crc32(entries)``."""
    n, h = _map_header(body)
    crc = zlib.crc32(memoryview(body)[h:])
    n += 1
    head = (
        bytes([0x80 | n])
        if n <= 15
        else (b"\xde" + n.to_bytes(2, "big") if n < 1 << 16 else b"\xdf" + n.to_bytes(4, "big"))
    )
    return b"".join((head, memoryview(body)[h:], _CRC_KEY, crc.to_bytes(4, "big")))


def _check_crc(data, m: dict) -> None:
    """The ``crc`` entry of a decoded map must be last and match the entries before it."""
    crc = m["crc"]
    if type(crc) is not int:
        _fail(f"crc: expected an int, got {_show(crc)}")
    view = memoryview(data)
    n, h = _map_header(view)
    if len(view) < h + _CRC_LEN or view[len(view) - _CRC_LEN : len(view) - 4] != _CRC_KEY:
        _fail("crc: must be the map's last entry")
    if zlib.crc32(view[h : len(view) - _CRC_LEN]) != crc:
        _fail("crc mismatch: the payload was damaged")


_NAMES = ("run", "sender", "group", "kind")
_INTS = (("tick", 0), ("epoch", 0), ("round", 0), ("samples", 0), ("base_round", -1))


def _check_head_out(m: Any) -> None:
    for name in _NAMES:
        v = getattr(m, name, "x")
        if type(v) is not str or not 0 < len(v) <= MAX_NAME:
            raise WireError(f"{name}: expected a non-empty string of <= {MAX_NAME} characters, got {v!r}")
    for name, lo in _INTS:
        v = getattr(m, name, 0)
        if type(v) is not int or v < lo:
            raise WireError(f"{name}: expected an int >= {lo}, got {v!r}")


# --------------------------------------------------------------------------- decoding


def _fail(msg: str) -> None:
    raise WireError(msg)


def _get(m: dict, key: str) -> Any:
    try:
        return m[key]
    except KeyError:
        raise WireError(f"missing field {key!r}") from None


def _name(m: dict, key: str) -> str:
    v = _get(m, key)
    if type(v) is not str or not 0 < len(v) <= MAX_NAME:
        _fail(f"{key}: expected a non-empty string of <= {MAX_NAME} characters, got {_show(v)}")
    return v


def _int(m: dict, key: str, lo: int = 0, default: Any = None) -> int:
    v = m.get(key, default) if default is not None else _get(m, key)
    if type(v) is not int or v < lo:
        _fail(f"{key}: expected an int >= {lo}, got {_show(v)}")
    return v


def _show(v: Any) -> str:
    t = repr(v)
    return (t[:40] + "...") if len(t) > 40 else t


def _array(v: Any, name: str) -> np.ndarray:
    if type(v) is not list or len(v) != 3:
        _fail(f"{name}: expected an array [dtype, shape, data]")
    code, shape, data = v
    dt = _DTYPES_GET(code) if type(code) is str else None
    if dt is None:
        _fail(f"{name}: dtype {_show(code)} not allowed; allowed: {', '.join(DTYPES)}")
    if type(shape) is not list or len(shape) > MAX_DIMS:
        _fail(f"{name}: shape must be a list of at most {MAX_DIMS} ints, got {_show(shape)}")
    n = 1
    for s in shape:
        if type(s) is not int or s < 0:
            _fail(f"{name}: bad dimension {_show(s)} in shape")
        n *= s
    if type(data) is not bytes:
        _fail(f"{name}: data must be bytes (msgpack bin), got {type(data).__name__}")
    if n * dt.itemsize != len(data):
        _fail(f"{name}: shape {shape} of {code} needs {n * dt.itemsize} bytes, got {len(data)}")
    return _ndarray(shape, dt, data)  # a read-only view of `data`; 3x faster than frombuffer + reshape


_DTYPES_GET = DTYPES.get
_ndarray = np.ndarray


def _typed(v: Any, name: str, code: str, ndim: int) -> np.ndarray:
    """An array whose dtype and rank the schema fixes (the hot path of state messages)."""
    if type(v) is list and len(v) == 3:
        c, shape, data = v
        if c == code and type(shape) is list and len(shape) == ndim and type(data) is bytes:
            dt = DTYPES[code]
            n = dt.itemsize
            for x in shape:
                if type(x) is not int or x < 0:
                    break
                n *= x
            else:
                if n == len(data):
                    return _ndarray(shape, dt, data)
    a = _array(v, name)  # the precise complaint, or a valid array of the wrong kind
    _fail(f"{name}: expected {ndim}-D {code}, got {a.ndim}-D {_CODES[a.dtype]} of shape {a.shape}")


def _params(v: Any) -> dict[str, np.ndarray]:
    if type(v) is not dict:
        _fail("params: expected a map of arrays")
    out = {}
    for k, x in v.items():
        if type(k) is not str or len(k) > MAX_NAME:
            _fail(f"params: tensor names must be strings of <= {MAX_NAME} characters, got {_show(k)}")
        out[k] = _array(x, f"params[{k!r}]")
    return out


def _json(x: Any, name: str, depth: int) -> Any:
    t = type(x)
    if x is None or t is bool or t is int or t is float:
        return x
    if t is str:
        if len(x) > MAX_TEXT:
            _fail(f"{name}: string longer than {MAX_TEXT}")
        return x
    if depth >= MAX_DEPTH:
        _fail(f"{name}: nested deeper than {MAX_DEPTH}")
    if t is list:
        return [_json(v, name, depth + 1) for v in x]
    if t is dict:
        for k in x:
            if type(k) is not str or len(k) > MAX_NAME:
                _fail(f"{name}: keys must be strings of <= {MAX_NAME} characters, got {_show(k)}")
        return {k: _json(v, f"{name}.{k}", depth + 1) for k, v in x.items()}
    _fail(f"{name}: {t.__name__} is not wire data")


def _scalar_map(x: Any, name: str, numbers_only: bool) -> dict:
    if type(x) is not dict:
        _fail(f"{name}: expected a map")
    out = {}
    for k, v in x.items():
        if type(k) is not str or len(k) > MAX_NAME:
            _fail(f"{name}: keys must be strings of <= {MAX_NAME} characters, got {_show(k)}")
        t = type(v)
        if numbers_only:
            if t is not float and t is not int:
                _fail(f"{name}.{k}: expected a number, got {_show(v)}")
            v = float(v)
        elif not (v is None or t is bool or t is int or t is float or (t is str and len(v) <= MAX_TEXT)):
            _fail(f"{name}.{k}: expected None, bool, int, float or str, got {_show(v)}")
        out[k] = v
    return out


def _dec_state(m: dict) -> StateMsg:
    state = _typed(_get(m, "state"), "state", "float64", 2)
    w = state.shape[0]
    obs = action = None
    if (v := m.get("obs")) is not None:
        obs = _typed(v, "obs", "float32", 2)
        if obs.shape[0] != w:
            _fail(f"obs: {obs.shape[0]} worlds, state has {w}")
    if (v := m.get("action")) is not None:
        action = _typed(v, "action", "float32", 2)
        if action.shape[0] != w:
            _fail(f"action: {action.shape[0]} worlds, state has {w}")
    run, sender, tick, epoch = m.get("run"), m.get("sender"), m.get("tick"), m.get("epoch")
    if not (
        type(run) is str
        and type(sender) is str
        and 0 < len(run) <= MAX_NAME
        and 0 < len(sender) <= MAX_NAME
        and type(tick) is int
        and type(epoch) is int
        and tick >= 0
        and epoch >= 0
    ):
        run, sender, tick, epoch = _name(m, "run"), _name(m, "sender"), _int(m, "tick"), _int(m, "epoch")
    return StateMsg(run=run, sender=sender, tick=tick, epoch=epoch, state=state, obs=obs, action=action)


def _dec_update(m: dict) -> LocalUpdate:
    return LocalUpdate(
        run=_name(m, "run"),
        sender=_name(m, "sender"),
        group=_name(m, "group"),
        round=_int(m, "round"),
        tick=_int(m, "tick", default=0),
        samples=_int(m, "samples"),
        params=_params(_get(m, "params")),
        base_round=_int(m, "base_round", -1, default=-1),
    )


def _dec_global(m: dict) -> GlobalModel:
    parts = m.get("participants", [])
    if type(parts) is not list or any(type(p) is not str or len(p) > MAX_NAME for p in parts):
        _fail("participants: expected a list of names")
    time_s = m.get("time_s", -1.0)
    if type(time_s) not in (int, float) or not (math.isfinite(time_s) and time_s >= -1.0):
        _fail("time_s: expected a finite number >= -1")
    return GlobalModel(
        run=_name(m, "run"),
        sender=_name(m, "sender"),
        group=_name(m, "group"),
        round=_int(m, "round"),
        params=_params(_get(m, "params")),
        participants=parts,
        version=_int(m, "version", -1, default=-1),
        time_s=float(time_s),
    )


def _dec_control(m: dict) -> Control:
    data = m.get("data", {})
    if type(data) is not dict:
        _fail("data: expected a map")
    return Control(run=_name(m, "run"), sender=_name(m, "sender"), kind=_name(m, "kind"), data=_json(data, "data", 0))


def _dec_episodes(m: dict) -> EpisodeReport:
    rows = _get(m, "rows")
    if type(rows) is not list:
        _fail("rows: expected a list of maps")
    learner = m.get("learner")
    return EpisodeReport(
        run=_name(m, "run"),
        sender=_name(m, "sender"),
        rows=[_scalar_map(r, f"rows[{i}]", False) for i, r in enumerate(rows)],
        learner=None if learner is None else _learner(learner),
    )


def _learner(x: Any) -> dict:
    """A learner summary checked (``EpisodeReport.learner``): three counters and at most
    ``MAX_LEARNER_VALUES`` finite numbers under short names."""
    if type(x) is not dict or set(x) != {"episodes", "tick", "updates", "values"}:
        raise WireError(f"learner: expected a map of episodes, tick, updates and values, got {_show(x)}")
    out: dict[str, Any] = {}
    for k in ("episodes", "tick", "updates"):
        v = x[k]
        if type(v) is not int or not 0 <= v < 1 << 53:
            raise WireError(f"learner.{k}: expected an int >= 0, got {_show(v)}")
        out[k] = v
    values = x["values"]
    if type(values) is not dict or len(values) > MAX_LEARNER_VALUES:
        raise WireError(f"learner.values: expected a map of at most {MAX_LEARNER_VALUES} numbers, got {_show(values)}")
    vals = {}
    for k, v in values.items():
        if type(k) is not str or not _STAT_NAME.match(k):
            raise WireError(f"learner.values: names are 1-64 letters, digits, '_', '.', '-', got {_show(k)}")
        if type(v) not in (int, float) or not math.isfinite(v):
            raise WireError(f"learner.values.{k}: expected a finite number, got {_show(v)}")
        vals[k] = float(v)
    out["values"] = vals
    return out


_DECODERS = {
    "state": _dec_state,
    "update": _dec_update,
    "global": _dec_global,
    "control": _dec_control,
    "episodes": _dec_episodes,
}


def decode(data: bytes | bytearray | memoryview, max_bytes: int = MAX_MESSAGE_BYTES) -> Any:
    """The message in ``data``; arrays are read-only views of ``data`` (a ``bytes`` object is not copied).

    Raises:
        WireError: for any malformed input (truncated, wrong types, wrong version, wrong dtype,
            shape/bytes mismatch, oversized) — and nothing else.
    """
    if type(data) is bytes or type(data) is bytearray:
        n = len(data)
    elif isinstance(data, (bytes, bytearray, memoryview)):
        n = memoryview(data).nbytes
    else:
        raise WireError(f"expected bytes, got {type(data).__name__}")
    if n > max_bytes:
        raise WireError(f"message of {n} bytes exceeds the limit of {max_bytes}")
    try:
        m = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_bin_len=max_bytes,
            max_str_len=MAX_TEXT,
            max_array_len=MAX_ITEMS,
            max_map_len=MAX_ITEMS,
            max_ext_len=0,
        )
    except Exception as e:  # msgpack raises many types for bad input; all mean "malformed"
        raise WireError(f"not a msgpack message: {type(e).__name__}: {e}") from None
    if type(m) is not dict:
        raise WireError(f"expected a msgpack map, got {type(m).__name__}")
    if "crc" in m:
        _check_crc(data, m)
    v = m.get("v")
    if v != VERSION or type(v) is not int:
        raise WireError(f"unsupported schema version {_show(v)} (this is version {VERSION})")
    t = m.get("type")
    dec = _DECODERS.get(t) if type(t) is str else None
    if dec is None:
        raise WireError(f"unknown message type {_show(t)}; expected one of {', '.join(_DECODERS)}")
    try:
        return dec(m)
    except WireError:
        raise
    except Exception as e:  # a validator gap must not crash a receiver
        raise WireError(f"malformed {t} message: {type(e).__name__}: {e}") from None


def _samples() -> tuple:
    rng = np.random.default_rng(0)
    w, d, o, a = 4, 5, 12, 2
    p = {
        "actor.0.weight": rng.standard_normal((64, o)).astype(np.float32),
        "actor.0.bias": np.zeros(64, dtype=np.float32),
    }
    return (
        StateMsg(
            run="demo",
            sender="defender_0",
            tick=7,
            epoch=1,
            state=rng.standard_normal((w, d)),
            obs=rng.standard_normal((w, o)).astype(np.float32),
            action=rng.uniform(-1, 1, (w, a)).astype(np.float32),
        ),
        StateMsg(run="demo", sender="intruder_0", tick=0, state=np.zeros((w, d))),
        LocalUpdate(
            run="demo", sender="defender_1", group="defender", round=3, tick=900, samples=2400, params=p, base_round=2
        ),
        GlobalModel(
            run="demo",
            sender="coordinator",
            group="defender",
            round=3,
            params=p,
            participants=["defender_0", "defender_1"],
        ),
        GlobalModel(run="demo", sender="coordinator", group="defender", round=4, params={}),
        GlobalModel(run="demo", sender="coordinator", group="defender", round=5, params=p, version=9, time_s=12.5),
        Control(
            run="demo",
            sender="coordinator",
            kind="membership",
            data={
                "epoch": 2,
                "members": ["defender_0", "defender_1"],
                "next_episode": [3, 3, 4, 4],
                "reason": None,
                "comm": [{"src": "a", "sent": 3, "mean_delay_ms": 1.5}],
            },
        ),
        Control(run="demo", sender="coordinator", kind="stop", data={"reason": "budget"}),
        EpisodeReport(
            run="demo",
            sender="defender_0",
            rows=[
                {"world": 0, "episode": 3, "success": 1.0, "status": "done", "truncated": False, "capture_time": None}
            ],
        ),
        EpisodeReport(
            run="demo",
            sender="defender_1",
            rows=[],
            learner={"episodes": 20, "tick": 410, "updates": 37, "values": {"critic_loss": 0.25, "q1": -3.5}},
        ),
    )


#: One instance of every message type (and the optional-field variants), for tests and fuzzers.
SAMPLE_MESSAGES: tuple = _samples()
