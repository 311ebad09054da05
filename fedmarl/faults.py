"""Deterministic link-fault models: latency, jitter, loss, blackouts, partitions, bandwidth.

A link is ``(src, dst, link_class)`` with class ``team`` (UAV↔UAV state), ``sense`` (what a UAV
senses of others) or ``fed`` (agent↔coordinator parameters). Its knobs are a :class:`LinkFaults`
(per class, optionally overridden per link), and :meth:`FaultModel.decide` turns one message into
a :class:`Delivery`.

Determinism. ``decide`` is a pure function of ``(run seed, link, message index, simulated send
time, size)``: every random draw is a counter-based hash (SplitMix64) of a per-link, per-purpose
key and the message index — nothing is consumed from a stream, so the answer does not depend
on which process asks, how often, or in which order. Gilbert–Elliott loss is a Markov chain
over the message index; its state at index ``n`` is computed from the same hashed draws in
blocks from index 0 and cached (block end states only), so it is pure as well.

Bandwidth queues and "no reordering" need what happened to earlier messages, so they live in
:class:`Link`, a small per-link state machine fed in message-index order. It stays
deterministic because everything it reads — the pure decision, the simulated send time and the
message size — is a fact of the simulation, identical in every process that feeds it (in this
runtime: the receiver, which gets every message of the tick barrier).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import threading
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from fedmarl.schema import ConfigError, coerce

__all__ = [
    "LINK_CLASSES",
    "DROP_CAUSES",
    "COMM_COLUMNS",
    "LinkFaults",
    "LinkOverride",
    "Blackout",
    "Partition",
    "FaultsConfig",
    "PRESETS",
    "Delivery",
    "LinkCounters",
    "Link",
    "FaultModel",
]

LINK_CLASSES = ("team", "sense", "fed")
#: Drop causes in order of precedence (the first that applies is recorded).
DROP_CAUSES = ("partition", "blackout", "queue", "loss")

# Tail index of the Pareto (Lomax) jitter; 3 keeps the variance finite but the tail heavy.
PARETO_SHAPE = 3.0


def _prob(name: str, p: float) -> None:
    if not (0.0 <= p <= 1.0):
        raise ConfigError(name, f"expected a probability in [0, 1], got {p!r}")


def _nonneg(name: str, x: float) -> None:
    if not (x >= 0.0) or math.isnan(x):
        raise ConfigError(name, f"expected a number >= 0, got {x!r}")


def _windows(name: str, windows) -> None:
    for i, (a, b) in enumerate(windows):
        if not (a < b):
            raise ConfigError(f"{name}[{i}]", f"expected [start_s, end_s] with start_s < end_s, got {[a, b]}")


def _periodic(prefix: str, every: float, duration: float, offset: float) -> None:
    _nonneg(f"{prefix}every_s", every)
    _nonneg(f"{prefix}duration_s", duration)
    _nonneg(f"{prefix}offset_s", offset)
    if every > 0 and duration > every:
        raise ConfigError(f"{prefix}duration_s", f"must be <= {prefix}every_s ({every}), got {duration}")


@dataclass(frozen=True, kw_only=True)
class LinkFaults:
    """The knobs of one link class (or one link). Times are simulated; the default is a perfect link."""

    preset: str = "perfect"
    """Preset these knobs start from (``perfect``, ``good``, ``degraded``, ``contested``); knobs given beside it win."""
    latency_ms: float = 0.0
    """Fixed one-way delay."""
    jitter_ms: float = 0.0
    """Spread of the random extra delay: uniform ±jitter, normal std, or pareto mean (see ``jitter_dist``)."""
    jitter_dist: Literal["uniform", "normal", "pareto"] = "uniform"
    """Jitter distribution; pareto is a Lomax excess (shape 3) with mean ``jitter_ms``. Delays are clipped at 0."""
    reorder: bool = True
    """Whether a later message may overtake an earlier one (False: FIFO, applied by :class:`Link`)."""
    loss: Literal["bernoulli", "gilbert_elliott"] = "bernoulli"
    """Loss model: independent (``loss_p``) or bursty two-state Markov chain (``ge_*``)."""
    loss_p: float = 0.0
    """Bernoulli loss probability per message."""
    ge_p: float = 0.0
    """Gilbert–Elliott: probability good → bad per message."""
    ge_r: float = 1.0
    """Gilbert–Elliott: probability bad → good per message (mean bad burst = 1/r)."""
    ge_k: float = 1.0
    """Gilbert–Elliott: delivery probability in the good state (loss 1 − k)."""
    ge_h: float = 0.0
    """Gilbert–Elliott: delivery probability in the bad state (loss 1 − h)."""
    blackout_every_s: float = 0.0
    """Periodic blackout period (0 = none); blackouts are [offset + k·every, offset + k·every + duration)."""
    blackout_duration_s: float = 0.0
    """Length of each periodic blackout."""
    blackout_offset_s: float = 0.0
    """Start of the first periodic blackout."""
    blackout_windows: tuple[tuple[float, float], ...] = ()
    """Explicit blackout windows ``[[start_s, end_s], ...]``, half-open."""
    bandwidth_bytes_s: float = 0.0
    """Link rate in bytes/s (0 = unlimited); adds size/rate, and queueing in :class:`Link`."""
    queue_bytes: int = 0
    """Sender queue limit in bytes (0 = unlimited); a message that does not fit is tail-dropped."""
    duplicate_p: float = 0.0
    """Probability that a message is delivered twice (the copy has its own delay)."""
    corrupt_p: float = 0.0
    """Probability that a message arrives corrupted. Decided in simulated time like a loss, and
    for the view it is one: the message is counted (``corrupted`` in comm.csv) and never seen, as
    a payload failing its decoder would be. No bits are flipped on the wire (the tick barrier
    needs every message intact); the decoders are tested with real corrupted bytes instead."""
    noise_std: float = 0.0
    """Position noise (metres, std of a normal draw) on what the receiver learns from each state
    message of this link: added to the ``x, y`` of every row the message carries, drawn once per
    message (a pure function of the link and the tick), so the view holds a noisy fix until the
    next message arrives. The referee and, by default, the critics still see the truth. Only
    ``team`` and ``sense`` links carry positions; ``fed`` refuses it."""

    def __post_init__(self) -> None:
        if self.preset not in PRESET_NAMES:
            raise ConfigError("preset", f"unknown preset {self.preset!r}; expected one of: {', '.join(PRESET_NAMES)}")
        for name in ("latency_ms", "jitter_ms", "bandwidth_bytes_s", "noise_std"):
            _nonneg(name, getattr(self, name))
        for name in ("loss_p", "ge_p", "ge_r", "ge_k", "ge_h", "duplicate_p", "corrupt_p"):
            _prob(name, getattr(self, name))
        _periodic("blackout_", self.blackout_every_s, self.blackout_duration_s, self.blackout_offset_s)
        _windows("blackout_windows", self.blackout_windows)
        if self.queue_bytes < 0:
            raise ConfigError("queue_bytes", f"expected an integer >= 0, got {self.queue_bytes}")
        if self.queue_bytes and not self.bandwidth_bytes_s:
            raise ConfigError("queue_bytes", "a queue limit needs bandwidth_bytes_s > 0")

    @property
    def perfect(self) -> bool:
        """True when every message is delivered at once, unchanged."""
        return _knobs(self) == _PERFECT_KNOBS

    @classmethod
    def __config_pre__(cls, value: Any, path: str) -> Any:
        """A preset name, or a table whose ``preset`` key (if any) supplies the knobs not given."""
        where = path
        if isinstance(value, str):
            value = {"preset": value}
        elif isinstance(value, dict):
            where = f"{path}.preset" if path else "preset"
        if isinstance(value, dict) and "preset" in value:
            name = value["preset"]
            name = getattr(name, "parsed", name)  # a --set value
            if not isinstance(name, str) or name not in PRESETS:
                raise ConfigError(where, f"unknown preset {name!r}; expected one of: {', '.join(PRESET_NAMES)}")
            value = {**_knobs(PRESETS[name]), **value, "preset": name}
        return value

    def __config_dump__(self) -> Any:
        """The preset name alone when no knob differs from it, else the preset and the differences."""
        base = _knobs(PRESETS.get(self.preset, LinkFaults()))
        diff = {k: v for k, v in _knobs(self).items() if base.get(k) != v}
        if not diff:
            return self.preset
        return {"preset": self.preset, **diff}


def _knobs(f: LinkFaults) -> dict[str, Any]:
    return {x.name: getattr(f, x.name) for x in dataclasses.fields(f) if x.name != "preset"}


PRESET_NAMES = ("perfect", "good", "degraded", "contested")
_PERFECT_KNOBS: dict[str, Any] = {}  # filled below, once LinkFaults can be built
PRESETS: dict[str, LinkFaults] = {}


def _make_presets() -> None:
    PRESETS["perfect"] = LinkFaults()
    _PERFECT_KNOBS.update(_knobs(PRESETS["perfect"]))
    # A clean short-range radio link.
    PRESETS["good"] = LinkFaults(preset="good", latency_ms=5.0, jitter_ms=2.0, jitter_dist="normal", loss_p=0.01)
    # A congested or distant link: tens of ms, bursty loss of ~11 % on average.
    PRESETS["degraded"] = LinkFaults(
        preset="degraded",
        latency_ms=50.0,
        jitter_ms=20.0,
        jitter_dist="normal",
        loss="gilbert_elliott",
        ge_p=0.05,
        ge_r=0.3,
        ge_k=0.99,
        ge_h=0.3,
        duplicate_p=0.005,
    )
    # Jamming: heavy-tailed delay, ~32 % bursty loss, 1 s blackouts every 10 s, 1 Mbit/s.
    PRESETS["contested"] = LinkFaults(
        preset="contested",
        latency_ms=150.0,
        jitter_ms=75.0,
        jitter_dist="pareto",
        loss="gilbert_elliott",
        ge_p=0.1,
        ge_r=0.2,
        ge_k=0.97,
        ge_h=0.1,
        blackout_every_s=10.0,
        blackout_duration_s=1.0,
        blackout_offset_s=5.0,
        bandwidth_bytes_s=125_000.0,
        queue_bytes=262_144,
        duplicate_p=0.01,
        corrupt_p=0.01,
    )


_make_presets()


def _check_classes(classes: tuple[str, ...]) -> None:
    for i, c in enumerate(classes):
        if c not in LINK_CLASSES:
            raise ConfigError(f"classes[{i}]", f"expected one of {', '.join(LINK_CLASSES)}, got {c!r}")


@dataclass(frozen=True, kw_only=True)
class LinkOverride:
    """Knobs for the links that match (``*`` matches any); later overrides win over earlier ones."""

    src: str = "*"
    """Sender name (entity or ``coordinator``) or ``*``."""
    dst: str = "*"
    """Receiver name or ``*``."""
    link_class: str = "*"
    """``team``, ``sense``, ``fed`` or ``*``."""
    preset: str | None = None
    """Start from this preset instead of the class's knobs."""
    knobs: dict[str, Any] = field(default_factory=dict, metadata={"free": True})
    """Any :class:`LinkFaults` knob, written beside the keys above (``latency_ms = 200``)."""

    def __post_init__(self) -> None:
        if self.link_class != "*" and self.link_class not in LINK_CLASSES:
            raise ConfigError("link_class", f"expected one of *, {', '.join(LINK_CLASSES)}, got {self.link_class!r}")
        if self.preset is not None and self.preset not in PRESETS:
            raise ConfigError("preset", f"unknown preset {self.preset!r}; expected one of: {', '.join(PRESET_NAMES)}")
        hints = {f.name: f for f in dataclasses.fields(LinkFaults)}
        types_ = _link_fault_types()
        knobs = {}
        for k, v in self.knobs.items():
            if k not in hints or k == "preset":
                raise ConfigError(
                    k, f"unknown link-fault knob; expected one of: {', '.join(n for n in hints if n != 'preset')}"
                )
            knobs[k] = coerce(types_[k], v, k)
        object.__setattr__(self, "knobs", knobs)
        self.apply(LinkFaults())  # validates the combination

    def matches(self, src: str, dst: str, link_class: str) -> bool:
        return self.src in ("*", src) and self.dst in ("*", dst) and self.link_class in ("*", link_class)

    def apply(self, base: LinkFaults) -> LinkFaults:
        """``base`` (or this override's preset) with this override's knobs."""
        if self.preset is not None:
            base = PRESETS[self.preset]
        return dataclasses.replace(base, **self.knobs)


def _link_fault_types() -> dict[str, Any]:
    return typing.get_type_hints(LinkFaults)


@dataclass(frozen=True, kw_only=True)
class Blackout:
    """A blackout of some UAVs (every link to or from them) or, with no ``nodes``, of everyone."""

    nodes: tuple[str, ...] = ()
    """Names whose links go dark; empty = global."""
    classes: tuple[str, ...] = ()
    """Link classes affected; empty = all."""
    every_s: float = 0.0
    """Period of a periodic blackout (0 = none)."""
    duration_s: float = 0.0
    """Length of each periodic blackout."""
    offset_s: float = 0.0
    """Start of the first periodic blackout."""
    windows: tuple[tuple[float, float], ...] = ()
    """Explicit windows ``[[start_s, end_s], ...]``, half-open."""

    def __post_init__(self) -> None:
        _check_classes(self.classes)
        _periodic("", self.every_s, self.duration_s, self.offset_s)
        _windows("windows", self.windows)


@dataclass(frozen=True, kw_only=True)
class Partition:
    """Groups that cannot hear each other during ``[start_s, end_s)``; unlisted names are not cut off."""

    groups: tuple[tuple[str, ...], ...]
    """``[["defender_0", "defender_1"], ["defender_2", "coordinator"]]``."""
    start_s: float = 0.0
    """When the partition begins."""
    end_s: float = math.inf
    """When it heals (``inf`` = never)."""
    classes: tuple[str, ...] = ()
    """Link classes affected; empty = all."""

    def __post_init__(self) -> None:
        _check_classes(self.classes)
        if not self.start_s < self.end_s:
            raise ConfigError("end_s", f"must be > start_s ({self.start_s}), got {self.end_s}")
        seen: dict[str, int] = {}
        for gi, g in enumerate(self.groups):
            for name in g:
                if name in seen and seen[name] != gi:
                    raise ConfigError(f"groups[{gi}]", f"{name!r} is in two groups")
                seen[name] = gi


@dataclass(frozen=True, kw_only=True)
class FaultsConfig:
    """``[faults]``: the knobs of each link class, per-link overrides, blackouts and partitions."""

    team: LinkFaults = field(default_factory=LinkFaults)
    """UAV↔UAV state messages: a preset name or a table of knobs."""
    sense: LinkFaults = field(default_factory=LinkFaults)
    """What a UAV senses of others (non-teammates)."""
    fed: LinkFaults = field(default_factory=LinkFaults)
    """Agent↔coordinator parameter traffic (index = round)."""
    links: tuple[LinkOverride, ...] = ()
    """Per-link overrides (``[[faults.links]]``), applied in order."""
    blackouts: tuple[Blackout, ...] = ()
    """Per-UAV or global blackouts (``[[faults.blackouts]]``)."""
    partitions: tuple[Partition, ...] = ()
    """Partitions (``[[faults.partitions]]``)."""

    def __post_init__(self) -> None:
        if self.fed.noise_std:
            raise ConfigError(
                "fed.noise_std",
                "federation messages carry parameters, not positions; position noise is for the team and sense links",
            )


# --------------------------------------------------------------------------- random draws

_M64 = (1 << 64) - 1
_GAMMA = 0x9E3779B97F4A7C15
_INV53 = 1.0 / (1 << 53)

# One independent key per purpose, so draws for different decisions never coincide.
_STREAMS = (
    "loss",
    "ge",
    "jitter",
    "jitter2",
    "dup",
    "dup_jitter",
    "dup_jitter2",
    "corrupt",
    "corrupt_bit",
    "noise",
    "noise2",
)


def _mix64(x: int) -> int:
    """SplitMix64's finalizer: a bijective avalanche mix of a 64-bit integer."""
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9 & _M64
    x = (x ^ (x >> 27)) * 0x94D049BB133111EB & _M64
    return x ^ (x >> 31)


def _mix64_np(x: np.ndarray) -> np.ndarray:
    """:func:`_mix64` over a uint64 array (wrapping arithmetic, same results)."""
    x = x ^ (x >> np.uint64(30))
    x = x * np.uint64(0xBF58476D1CE4E5B9)
    x = x ^ (x >> np.uint64(27))
    x = x * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _key(*parts: Any) -> int:
    """A stable 64-bit key (Python's ``hash`` of a str differs between processes)."""
    text = "\x1f".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little")


def _uniform(key: int, index: int) -> float:
    """The draw in [0, 1) of counter ``index`` under ``key``."""
    return (_mix64((key + (index + 1) * _GAMMA) & _M64) >> 11) * _INV53


def _uniform_np(key: int, start: int, n: int) -> np.ndarray:
    idx = np.arange(start + 1, start + n + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        x = np.uint64(key) + idx * np.uint64(_GAMMA)
        return (_mix64_np(x) >> np.uint64(11)).astype(np.float64) * _INV53


def _ns(t: float) -> int:
    # Integer nanoseconds make tick times (k * dt) fall exactly on window edges.
    return round(t * 1e9)


# --------------------------------------------------------------------------- decisions


@dataclass(frozen=True, slots=True)
class Delivery:
    """What happens to one message: dropped (and why), or delivered after ``delay_s``."""

    dropped: str | None = None
    """``None`` if delivered, else one of :data:`DROP_CAUSES`."""
    delay_s: float = 0.0
    """Simulated one-way delay (transmission + propagation [+ queueing in :class:`Link`])."""
    duplicate: bool = False
    """A second copy arrives too, after ``duplicate_delay_s``."""
    duplicate_delay_s: float = 0.0
    """Delay of the copy."""
    corrupt: bool = False
    """The payload arrives with one bit flipped (see :meth:`FaultModel.corrupt_payload`)."""

    @property
    def delivered(self) -> bool:
        return self.dropped is None


_DELIVERED = Delivery()

_GE_BLOCK = 4096
_GE_CACHE = 32  # blocks of states kept per link (128 KiB); end states of all blocks are kept


class _Schedule:
    """Periodic blackouts and windows as integer-nanosecond tests."""

    __slots__ = ("every", "duration", "offset", "windows")

    def __init__(self, every_s: float, duration_s: float, offset_s: float, windows):
        self.every = _ns(every_s)
        self.duration = _ns(duration_s)
        self.offset = _ns(offset_s)
        self.windows = [(_ns(a), _ns(b)) for a, b in windows]

    def empty(self) -> bool:
        return not (self.every and self.duration) and not self.windows

    def covers(self, t: int) -> bool:
        if self.every and self.duration and t >= self.offset and (t - self.offset) % self.every < self.duration:
            return True
        return any(a <= t < b for a, b in self.windows)


class _LinkStatic:
    """Everything about one link that does not change: knobs, keys, schedules, GE cache."""

    def __init__(self, seed: int, src: str, dst: str, link_class: str, faults: LinkFaults, cfg: FaultsConfig):
        self.faults = faults
        self.perfect_faults = faults.perfect
        self.keys = {s: _key("fedmarl.faults", seed, link_class, src, dst, s) for s in _STREAMS}
        sched = [
            _Schedule(
                faults.blackout_every_s, faults.blackout_duration_s, faults.blackout_offset_s, faults.blackout_windows
            )
        ]
        for b in cfg.blackouts:
            if (not b.classes or link_class in b.classes) and (not b.nodes or src in b.nodes or dst in b.nodes):
                sched.append(_Schedule(b.every_s, b.duration_s, b.offset_s, b.windows))
        self.blackouts = [s for s in sched if not s.empty()]
        self.partitions = []
        for p in cfg.partitions:
            if p.classes and link_class not in p.classes:
                continue
            gs = [i for i, g in enumerate(p.groups) if src in g]
            gd = [i for i, g in enumerate(p.groups) if dst in g]
            if gs and gd and gs[0] != gd[0]:
                end = math.inf if math.isinf(p.end_s) else _ns(p.end_s)
                self.partitions.append((_ns(p.start_s), end))
        self.perfect = self.perfect_faults and not self.blackouts and not self.partitions
        self._ge_ends: list[bool] = []  # state after the last index of each computed block
        self._ge_blocks: dict[int, bytes] = {}  # recent blocks, state per index
        self._lock = threading.Lock()

    def ge_bad(self, index: int) -> bool:
        """Gilbert–Elliott state at ``index`` (True = bad); the chain starts good before index 0."""
        b, i = divmod(index, _GE_BLOCK)
        with self._lock:
            block = self._ge_blocks.get(b)
            if block is None:
                while len(self._ge_ends) < b:
                    self._ge_block(len(self._ge_ends))
                block = self._ge_block(b)
            return bool(block[i])

    def _ge_block(self, b: int) -> bytes:
        f = self.faults
        bad = self._ge_ends[b - 1] if b > 0 else False
        u = _uniform_np(self.keys["ge"], b * _GE_BLOCK, _GE_BLOCK).tolist()
        p, r = f.ge_p, f.ge_r
        out = bytearray(_GE_BLOCK)
        for j, x in enumerate(u):
            bad = (x >= r) if bad else (x < p)
            out[j] = bad
        if len(self._ge_ends) == b:
            self._ge_ends.append(bad)
        if len(self._ge_blocks) >= _GE_CACHE:
            self._ge_blocks.pop(next(iter(self._ge_blocks)))
        self._ge_blocks[b] = data = bytes(out)
        return data


def _drop_cause(st: _LinkStatic, index: int, t: int) -> str | None:
    """Why message ``index`` sent at ``t`` (ns) is dropped by the pure decision, or None: the
    first of partition, blackout, loss that applies (the queue is :class:`Link`'s)."""
    if any(a <= t < b for a, b in st.partitions):
        return "partition"
    for s in st.blackouts:
        if s.covers(t):
            return "blackout"
    f = st.faults
    if f.loss == "bernoulli":
        lost = f.loss_p > 0.0 and _uniform(st.keys["loss"], index) < f.loss_p
    else:
        keep = f.ge_h if st.ge_bad(index) else f.ge_k
        lost = keep < 1.0 and _uniform(st.keys["loss"], index) >= keep
    return "loss" if lost else None


def _corrupted(st: _LinkStatic, index: int) -> bool:
    f = st.faults
    return f.corrupt_p > 0.0 and _uniform(st.keys["corrupt"], index) < f.corrupt_p


def _jitter(f: LinkFaults, u1: float, u2: float) -> float:
    """Propagation delay in seconds from two uniforms."""
    lat, jit = f.latency_ms, f.jitter_ms
    if jit == 0.0:
        return lat * 1e-3
    if f.jitter_dist == "uniform":
        d = lat + jit * (2.0 * u1 - 1.0)
    elif f.jitter_dist == "normal":
        d = lat + jit * math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)
    else:  # Lomax with mean `jit`: scale (shape - 1) * jit
        d = lat + jit * (PARETO_SHAPE - 1.0) * ((1.0 - u1) ** (-1.0 / PARETO_SHAPE) - 1.0)
    return max(d, 0.0) * 1e-3


class FaultModel:
    """The fault decisions of one run.

    Args:
        run_seed: the run's seed (``run.seed``).
        config: the ``[faults]`` table; ``None`` = perfect links everywhere.
    """

    def __init__(self, run_seed: int, config: FaultsConfig | None = None):
        self.seed = int(run_seed)
        self.config = config if config is not None else FaultsConfig()
        self._static: dict[tuple[str, str, str], _LinkStatic] = {}
        self._links: dict[tuple[str, str, str], Link] = {}
        self._lock = threading.Lock()

    def faults_for(self, src: str, dst: str, link_class: str) -> LinkFaults:
        """The knobs of link ``src → dst`` of ``link_class``, after per-link overrides."""
        if link_class not in LINK_CLASSES:
            raise ValueError(f"unknown link class {link_class!r}; expected one of {LINK_CLASSES}")
        f = getattr(self.config, link_class)
        for o in self.config.links:
            if o.matches(src, dst, link_class):
                f = o.apply(f)
        return f

    def _link_static(self, src: str, dst: str, link_class: str) -> _LinkStatic:
        k = (src, dst, link_class)
        st = self._static.get(k)
        if st is None:
            with self._lock:
                st = self._static.get(k)
                if st is None:
                    st = self._static[k] = _LinkStatic(
                        self.seed, src, dst, link_class, self.faults_for(src, dst, link_class), self.config
                    )
        return st

    def decide(
        self, src: str, dst: str, link_class: str, index: int, send_time_s: float, size_bytes: int = 0
    ) -> Delivery:
        """The fate of message ``index`` (≥ 0, e.g. the tick or the round) on link ``src → dst``.

        Pure: the same arguments give the same answer in any process, in any order. The delay
        includes transmission time ``size / bandwidth`` but not queueing (see :class:`Link`).
        A message lost on the air still reports the delay it would have had.
        """
        st = self._link_static(src, dst, link_class)
        if st.perfect:
            return _DELIVERED
        if index < 0:
            raise ValueError(f"message index must be >= 0, got {index}")
        cause = _drop_cause(st, index, _ns(send_time_s))
        if cause is not None and cause != "loss":  # partition, blackout: nothing goes out
            return Delivery(dropped=cause)
        f = st.faults
        keys = st.keys
        tx = size_bytes / f.bandwidth_bytes_s if f.bandwidth_bytes_s > 0.0 else 0.0
        delay = tx + _jitter(f, _uniform(keys["jitter"], index), _uniform(keys["jitter2"], index))
        if cause is not None:
            return Delivery(dropped="loss", delay_s=delay)
        dup = f.duplicate_p > 0.0 and _uniform(keys["dup"], index) < f.duplicate_p
        dup_delay = (
            tx + _jitter(f, _uniform(keys["dup_jitter"], index), _uniform(keys["dup_jitter2"], index)) if dup else 0.0
        )
        corrupt = _corrupted(st, index)
        return Delivery(dropped=None, delay_s=delay, duplicate=dup, duplicate_delay_s=dup_delay, corrupt=corrupt)

    def reaches(self, src: str, dst: str, link_class: str, index: int, send_time_s: float) -> bool:
        """Whether message ``index`` of link ``src → dst`` gets through by :meth:`decide` alone: not
        dropped (partition, blackout, loss) and not corrupted; a delay does not stop it. Pure, so
        every process agrees on any link's answer (and cheaper than ``decide``: no delay drawn).
        The bandwidth queue's tail drops are not seen here: they depend on the link's history,
        which only its :class:`Link` holds."""
        st = self._link_static(src, dst, link_class)
        if st.perfect:
            return True
        if index < 0:
            raise ValueError(f"message index must be >= 0, got {index}")
        return _drop_cause(st, index, _ns(send_time_s)) is None and not _corrupted(st, index)

    def never_drops(self, src: str, dst: str, link_class: str) -> bool:
        """True when :meth:`decide` delivers every message of the link at once: no knob set on it,
        and no blackout or partition reaches it (then :meth:`reaches` is always True)."""
        return self._link_static(src, dst, link_class).perfect

    def position_noise(self, src: str, dst: str, link_class: str, index: int, shape) -> np.ndarray | None:
        """The position noise of message ``index`` on link ``src → dst``: ``shape`` normal draws
        of std ``noise_std`` (float64), or ``None`` when the link has none. Pure, like :meth:`decide`."""
        st = self._link_static(src, dst, link_class)
        std = st.faults.noise_std
        if not std > 0.0:
            return None
        if index < 0:
            raise ValueError(f"message index must be >= 0, got {index}")
        n = int(np.prod(shape))
        u1 = _uniform_np(st.keys["noise"], index * n, n)
        u2 = _uniform_np(st.keys["noise2"], index * n, n)
        z = np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
        return (std * z).reshape(shape)

    def corrupt_payload(self, src: str, dst: str, link_class: str, index: int, payload: bytes) -> bytes:
        """``payload`` with one bit flipped, the bit chosen deterministically from the link and index."""
        if not payload:
            return payload
        st = self._link_static(src, dst, link_class)
        bit = int(_uniform(st.keys["corrupt_bit"], index) * len(payload) * 8)
        out = bytearray(payload)
        out[bit >> 3] ^= 1 << (bit & 7)
        return bytes(out)

    def link(self, src: str, dst: str, link_class: str) -> Link:
        """The stateful shaper and counters of one link (one object per link per model)."""
        k = (src, dst, link_class)
        lk = self._links.get(k)
        if lk is None:
            with self._lock:
                lk = self._links.setdefault(k, Link(self, src, dst, link_class))
        return lk

    def counter_rows(self) -> list[dict[str, Any]]:
        """One row of comm.csv per link used through :meth:`link`, sorted by link."""
        return [self._links[k].counters.row() for k in sorted(self._links)]


# --------------------------------------------------------------------------- per-link state

COMM_COLUMNS = (
    "src",
    "dst",
    "class",
    "sent",
    "delivered",
    "dropped",
    *(f"dropped_{c}" for c in DROP_CAUSES),
    "duplicated",
    "corrupted",
    "mean_delay_ms",
    "max_delay_ms",
    "first_loss_s",
    "last_loss_s",
    "longest_outage_s",
    "longest_outage_from_s",
    "longest_outage_msgs",
)


@dataclass
class LinkCounters:
    """What happened on one link so far."""

    src: str
    dst: str
    link_class: str
    sent: int = 0
    delivered: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: {c: 0 for c in DROP_CAUSES})
    duplicated: int = 0
    corrupted: int = 0
    delay_sum_s: float = 0.0
    delay_max_s: float = 0.0
    # When messages were lost (dropped or corrupted), in simulated send time: the first and the
    # last, and the longest outage: a run of consecutive lost messages, from the first one's send
    # time to the next delivered one's (an outage still open at the end lasts to the last send).
    first_loss_s: float | None = None
    last_loss_s: float | None = None
    longest_outage_s: float = 0.0
    longest_outage_from_s: float | None = None
    longest_outage_msgs: int = 0
    _open_from: float | None = None
    _open_msgs: int = 0
    _last_t: float = 0.0

    @property
    def mean_delay_s(self) -> float:
        return self.delay_sum_s / self.delivered if self.delivered else 0.0

    def count(self, d: Delivery, t: float | None = None) -> None:
        """Count one message sent at simulated time ``t``: sent = delivered + dropped + corrupted
        (a corrupted message is a loss for the receiver, kept apart from the link's drops)."""
        self.sent += 1
        if t is not None:
            self._last_t = t
        if d.dropped is not None or d.corrupt:
            if d.dropped is not None:
                self.dropped[d.dropped] = self.dropped.get(d.dropped, 0) + 1
            else:
                self.corrupted += 1
            if t is not None:
                if self.first_loss_s is None:
                    self.first_loss_s = t
                self.last_loss_s = t
                if self._open_from is None:
                    self._open_from, self._open_msgs = t, 0
                self._open_msgs += 1
            return
        if self._open_from is not None and t is not None:
            self._outage(t - self._open_from, self._open_from, self._open_msgs)
            self._open_from = None
        self.delivered += 1
        self.delay_sum_s += d.delay_s
        self.delay_max_s = max(self.delay_max_s, d.delay_s)
        self.duplicated += d.duplicate

    def _outage(self, length: float, start: float, msgs: int) -> None:
        if length > self.longest_outage_s or (length == self.longest_outage_s and msgs > self.longest_outage_msgs):
            self.longest_outage_s, self.longest_outage_from_s, self.longest_outage_msgs = length, start, msgs

    def row(self) -> dict[str, Any]:
        """One row of comm.csv (columns :data:`COMM_COLUMNS`)."""
        longest = (self.longest_outage_s, self.longest_outage_from_s, self.longest_outage_msgs)
        if self._open_from is not None:  # still lost at the end: the outage lasts to the last send
            open_ = (self._last_t - self._open_from, self._open_from, self._open_msgs)
            if (open_[0], open_[2]) > (longest[0], longest[2]):
                longest = open_
        return {
            "src": self.src,
            "dst": self.dst,
            "class": self.link_class,
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": sum(self.dropped.values()),
            **{f"dropped_{c}": self.dropped.get(c, 0) for c in DROP_CAUSES},
            "duplicated": self.duplicated,
            "corrupted": self.corrupted,
            "mean_delay_ms": 1e3 * self.mean_delay_s,
            "max_delay_ms": 1e3 * self.delay_max_s,
            "first_loss_s": self.first_loss_s,
            "last_loss_s": self.last_loss_s,
            "longest_outage_s": longest[0],
            "longest_outage_from_s": longest[1],
            "longest_outage_msgs": longest[2],
        }


class Link:
    """One link's queue, FIFO order and counters; feed it the link's messages in index order."""

    def __init__(self, model: FaultModel, src: str, dst: str, link_class: str):
        self.model = model
        self.src, self.dst, self.link_class = src, dst, link_class
        self.faults = model.faults_for(src, dst, link_class)
        self.counters = LinkCounters(src, dst, link_class)
        self._last_index = -1
        self._busy_until = -math.inf  # simulated time the transmitter is busy until
        self._last_arrival = -math.inf
        # A perfect link (no faults, unlimited rate, reordering allowed) delivers everything at
        # once: send() then skips the general bookkeeping (same answer, same counters). Found
        # out at the first send (model.link() holds the model's lock while building us).
        self._perfect: bool | None = None

    def send(self, index: int, send_time_s: float, size_bytes: int = 0) -> Delivery:
        """The fate of message ``index`` including queueing (tail drop) and FIFO order; counted."""
        if index <= self._last_index:
            raise ValueError(
                f"link {self.src}->{self.dst} ({self.link_class}): index {index} after "
                f"{self._last_index}; messages must be sent in increasing index order"
            )
        self._last_index = index
        if self._perfect is None:
            f = self.faults
            self._perfect = (
                self.model._link_static(self.src, self.dst, self.link_class).perfect
                and f.bandwidth_bytes_s == 0.0
                and f.reorder
            )
        if self._perfect:  # what the general path below does with a zero-delay delivery
            c = self.counters
            c.sent += 1
            c.delivered += 1
            c.delay_sum_s += 0.0
            c.delay_max_s = max(c.delay_max_s, 0.0)
            return _DELIVERED
        d = self.model.decide(self.src, self.dst, self.link_class, index, send_time_s, size_bytes)
        f = self.faults
        if d.dropped in ("partition", "blackout"):
            self.counters.count(d, send_time_s)
            return d
        wait = 0.0
        if f.bandwidth_bytes_s > 0.0:
            start = max(send_time_s, self._busy_until)
            backlog = (start - send_time_s) * f.bandwidth_bytes_s
            if f.queue_bytes and backlog + size_bytes > f.queue_bytes:
                d = Delivery(dropped="queue")
                self.counters.count(d, send_time_s)
                return d
            self._busy_until = start + size_bytes / f.bandwidth_bytes_s
            wait = start - send_time_s
        if d.dropped is not None:  # lost on the air after using the link
            self.counters.count(d, send_time_s)
            return d
        delay = d.delay_s + wait
        if not f.reorder:
            arrival = max(send_time_s + delay, self._last_arrival)
            self._last_arrival = arrival
            delay = arrival - send_time_s
        if delay != d.delay_s or (wait and d.duplicate):
            # The copy waits in the same queue; it may still overtake (a duplicate is out of order anyway).
            d = dataclasses.replace(d, delay_s=delay, duplicate_delay_s=d.duplicate_delay_s + wait)
        self.counters.count(d, send_time_s)
        return d
