"""The run config: frozen keyword-only dataclasses, loaded from TOML, overridden with ``--set``.

``load_config(None)`` is the packaged ``default.toml`` (encircle_v0, three MATD3 defenders in
one federation group against a scripted APF intruder); ``load_config("name")`` a packaged
``fedmarl/configs/<name>.toml``; ``load_config("path/to/file.toml")`` a file. Overrides are
``"a.b=value"`` strings whose value is read as a TOML literal and coerced to the field's type
(``run.seed=3``, ``fed.params=actor,critic``, ``faults.team=degraded``,
``faults.team.latency_ms=80``). ``[scenario]`` and ``[learner]`` take free keys, collected in
``params`` and validated later against the scenario's or learner's own config class with
:func:`build_dataclass`. :func:`dump_toml` writes a config back; loading that text gives an
equal config.

To add a setting: add a field with a default and a docstring to the right dataclass below;
loading, ``--set``, validation and dumping follow from the type annotation.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from fedmarl.faults import FaultsConfig
from fedmarl.schema import ConfigError, Override, build_dataclass, dumps_toml, parse_literal, to_plain

__all__ = [
    "ConfigError",
    "build_dataclass",
    "Config",
    "ScenarioConfig",
    "LearnerConfig",
    "FedConfig",
    "TransportConfig",
    "FaultsConfig",
    "RunConfig",
    "LogConfig",
    "load_config",
    "loads_config",
    "dump_toml",
    "list_configs",
    "shipped_configs",
]

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def _positive(name: str, x: float) -> None:
    if not x > 0:
        raise ConfigError(name, f"expected a number > 0, got {x!r}")


SAVE_BUFFERS = ("interrupted", "always", "never")
PIN_CPUS = ("auto", "always", "never")


def _at_least(name: str, x: int, lo: int) -> None:
    if x < lo:
        raise ConfigError(name, f"expected an integer >= {lo}, got {x!r}")


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """``[scenario]``: which world to simulate."""

    name: str = "encircle_v0"
    """Registered scenario (``fedmarl.sim.registry()``)."""
    worlds: int = 8
    """W: independent worlds every process steps at once (one message per tick carries all W)."""
    params: dict[str, Any] = field(default_factory=dict, metadata={"free": True})
    """The scenario's own keywords (``n_defenders = 3``), written beside the keys above."""

    def __post_init__(self) -> None:
        _at_least("worlds", self.worlds, 1)


@dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """``[learner]``: the learning algorithm of the learning UAVs."""

    algo: str = "matd3"
    """Learner name (``fedmarl.agents.learners``): matd3, maddpg, d3qn, ppo, ..."""
    params: dict[str, Any] = field(default_factory=dict, metadata={"free": True})
    """The learner's own keywords (``lr_actor = 1e-4``), written beside ``algo``."""


PARAM_GROUPS = ("actor", "critic", "target")  # what ``fed.params`` may name, for every learner


@dataclass(frozen=True, kw_only=True)
class FedConfig:
    """``[fed]``: federated averaging within groups of homogeneous learners."""

    enabled: bool = True
    """Run federation rounds at all (False: every UAV learns alone)."""
    grouping: Literal["team", "all"] = "team"
    """One group per team of learning UAVs, named after the team (``defender``), or one group ``all``."""
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Explicit groups ``{name = [entities]}``; when given, replaces ``grouping``."""
    round_every: float = 1.0
    """Episodes per world between rounds (unless ``round_every_ticks`` is set)."""
    round_every_ticks: int = 0
    """When > 0, a round every this many ticks instead of by episodes: episodes end in bursts and
    last up to their time limit, so a federation standing in for one shared network
    (``learner.shared`` in ``run``) needs rounds on a clock of its own."""
    round_every_updates: int = 0
    """When > 0 (on-policy learners: PPO and its kin), a round right after every this many of
    the learner's updates instead of by episodes or ticks: the members' policies are averaged
    as each rollout is consumed, so the next rollout starts from the team's policy."""
    strategy: Literal["fedavg", "fedavgm", "median", "trimmed_mean"] = "fedavg"
    """Aggregation (``fedmarl.strategies``)."""
    server_lr: float = 1.0
    """FedAvgM server learning rate."""
    momentum: float = 0.9
    """FedAvgM server momentum."""
    trim_ratio: float = 0.1
    """Trimmed mean: fraction cut from each end per coordinate, in [0, 0.5)."""
    quorum: float = 1.0
    """Fraction of a group's members whose updates must arrive by the deadline, in (0, 1]."""
    deadline_ms: float = 1000.0
    """Simulated time after a round opens within which updates count."""
    params: tuple[str, ...] = ("actor",)
    """Which parameter groups are averaged: ``["actor"]``, ``["actor", "critic"]``, ..."""
    mode: Literal["sync", "async", "buffered"] = "sync"
    """``sync``: rounds (every member's update of a round, then one aggregate, adopted at the
    round's tick + ``deadline_ms``). ``async`` (FedAsync, Xie et al. 2019): each update that
    reaches the coordinator is folded into the global model as it arrives, in simulated time,
    mixed in by ``async_alpha`` times a function of its staleness (``staleness``), and members
    adopt a newer global when the ``fed`` downlink delivers it. ``buffered`` (FedBuff, Nguyen et
    al. 2022): the arrivals' steps are buffered and applied every ``buffer_size`` arrivals,
    whatever their round. docs/internals.md, "Federation modes"."""
    staleness: Literal["constant", "polynomial", "hinge"] = "polynomial"
    """FedAsync's staleness function s(τ) of how many global versions an update missed (τ):
    ``constant`` 1; ``polynomial`` (τ + 1)^-a; ``hinge`` 1 for τ <= b, else 1 / (a (τ - b) + 1),
    with a = ``staleness_decay`` and b = ``staleness_hinge`` (``async`` and ``buffered`` modes)."""
    staleness_decay: float = 0.5
    """a of the staleness function (FedAsync: 0.5 for the polynomial, 10 for the hinge)."""
    staleness_hinge: int = 4
    """b of the hinge: versions an update may miss at full weight (FedAsync: 4)."""
    max_staleness: int = 8
    """An update based on a global model more than this many versions old is rejected and
    counted (``stale`` in rounds.csv), in ``async`` and ``buffered`` modes."""
    async_alpha: float = 0.6
    """FedAsync's mixing weight α: the global moves to (1 - α s(τ)) x + α s(τ) x_update."""
    buffer_size: int = 2
    """FedBuff's K: the arrivals aggregated at once in ``buffered`` mode."""
    partial: bool = False
    """``sync``: a round that misses its quorum is closed with whoever arrived by the deadline
    (``partial`` in rounds.csv) instead of leaving every member's model as it is."""
    retries: int = 0
    """Times a member retransmits an update its uplink lost, each ``deadline_ms`` / 2 after the
    last try (0-3; ``retried`` and ``recovered`` in rounds.csv). Decided in simulated time like
    the first try: the coordinator plays the retransmissions through the same link."""
    max_update_norm: float = 3.0
    """Bound on an update's L2 distance from the current global model (over the averaged
    tensors), applied before aggregation in every strategy; 0 = no bound. With no global yet
    the distance is from the round's coordinate-wise median (and a relative bound scales with
    the median of the updates' norms). Honest updates of the default run stay below 1.2 in
    round 1 and 0.15 after, so 3 touches none of them and holds a poisoned one to 3x the
    model's size. Each clip or rejection is a ``screened`` entry of rounds.csv and an event.
    (A member's claimed ``samples`` is always capped at one transition per world per tick
    since its last update.)"""
    update_norm: Literal["relative", "absolute", "median_step"] = "relative"
    """``relative``: the bound is ``max_update_norm`` times the global model's L2 norm;
    ``absolute``: ``max_update_norm`` itself; ``median_step``: ``max_update_norm`` times the
    median distance of the round's updates from the global (the honest majority's step: holds a
    persistent minority to a few honest steps per round, where a bound relative to the model's
    size lets one of three members double the model each round; docs/experiments.md)."""
    norm_action: Literal["clip", "reject"] = "clip"
    """An update beyond the bound is pulled back onto it (norm-clipped FedAvg) or left out."""
    min_step_cosine: float = -1.0
    """Leave out an update whose step from the global model points away from the round's
    coordinate-wise median step: cosine similarity below this (-1 = off; 0 leaves out any step
    against the majority's). What catches a sign-flipped update, which every norm bound passes;
    honest steps on avoid_v0 stay above 0.47 (``fedmarl.strategies.screen_directions``). Needs a
    global model and 3 or more updates in the round."""
    byzantine: tuple[str, ...] = ()
    """Members that publish poisoned updates instead of their own (robustness studies,
    ``fedmarl.agents.attack``); each must be a learning UAV in a federation group."""
    byzantine_attack: Literal["scale", "sign_flip", "random"] = "scale"
    """What a Byzantine member sends: its step scaled by ``byzantine_scale``, its step reversed,
    or Gaussian noise shaped like the model."""
    byzantine_scale: float = 100.0
    """The factor of the ``scale`` attack."""

    def __post_init__(self) -> None:
        _positive("round_every", self.round_every)
        _at_least("round_every_ticks", self.round_every_ticks, 0)
        _at_least("round_every_updates", self.round_every_updates, 0)
        if self.round_every_ticks > 0 and self.round_every_updates > 0:
            raise ConfigError("round_every_updates", "set round_every_ticks or round_every_updates, not both")
        _positive("deadline_ms", self.deadline_ms)
        _positive("server_lr", self.server_lr)
        if not 0.0 <= self.momentum < 1.0:
            raise ConfigError("momentum", f"expected a number in [0, 1), got {self.momentum!r}")
        if not -1.0 <= self.min_step_cosine <= 1.0:
            raise ConfigError("min_step_cosine", f"expected a number in [-1, 1], got {self.min_step_cosine!r}")
        if not 0.0 <= self.trim_ratio < 0.5:
            raise ConfigError("trim_ratio", f"expected a number in [0, 0.5), got {self.trim_ratio!r}")
        if not 0.0 < self.quorum <= 1.0:
            raise ConfigError("quorum", f"expected a fraction in (0, 1], got {self.quorum!r}")
        _positive("staleness_decay", self.staleness_decay)
        _at_least("staleness_hinge", self.staleness_hinge, 0)
        _at_least("max_staleness", self.max_staleness, 0)
        if not 0.0 < self.async_alpha <= 1.0:
            raise ConfigError("async_alpha", f"expected a number in (0, 1], got {self.async_alpha!r}")
        _at_least("buffer_size", self.buffer_size, 1)
        if not 0 <= self.retries <= 3:
            raise ConfigError("retries", f"expected 0 to 3 retransmissions, got {self.retries!r}")
        if self.mode != "sync" and self.strategy != "fedavg":
            raise ConfigError(
                "strategy",
                f"fed.mode = {self.mode!r} folds updates its own way (FedAsync / FedBuff); "
                f"fed.strategy = {self.strategy!r} is for sync rounds",
            )
        if self.partial and self.mode != "sync":
            raise ConfigError(
                "partial", f"closes a sync round that missed its quorum; fed.mode = {self.mode!r} has no quorum"
            )
        if not (self.max_update_norm >= 0 and self.max_update_norm < float("inf")):
            raise ConfigError(
                "max_update_norm", f"expected a finite number >= 0 (0: no bound), got {self.max_update_norm!r}"
            )
        if not self.params:
            raise ConfigError("params", 'expected at least one parameter group, e.g. ["actor"]')
        unknown = [g for g in self.params if g not in PARAM_GROUPS]
        if unknown:  # every learner names its networks' groups so (agents.learners.base.Learner.groups)
            raise ConfigError("params", f"unknown parameter group(s) {unknown}; expected some of {list(PARAM_GROUPS)}")
        if not (abs(self.byzantine_scale) < float("inf")):
            raise ConfigError("byzantine_scale", f"expected a finite number, got {self.byzantine_scale!r}")
        if len(set(self.byzantine)) != len(self.byzantine):
            raise ConfigError("byzantine", f"names a member twice: {list(self.byzantine)}")
        for name, members in self.groups.items():
            if not _NAME.match(name):
                raise ConfigError(f"groups.{name}", "group names may hold only letters, digits, '_', '.', '-'")
            if not members:
                raise ConfigError(f"groups.{name}", "expected at least one member")


@dataclass(frozen=True, kw_only=True)
class TransportConfig:
    """``[transport]``: how processes talk."""

    bus: Literal["zenoh", "memory"] = "zenoh"
    """Zenoh between processes, or the in-memory bus (single-process debug mode only)."""
    mode: Literal["peer", "client"] = "peer"
    """Zenoh session mode; ``client`` to go through a router (multi-host star)."""
    listen: tuple[str, ...] = ()
    """Zenoh endpoints a hand-started process (`fedmarl coordinator`, `fedmarl agent`) listens on
    when it is given no ``--listen``, e.g. ``["tcp/0.0.0.0:7447"]``. `fedmarl run` picks its own
    on ``host`` (see ``base_port``)."""
    connect: tuple[str, ...] = ()
    """Zenoh endpoints a hand-started process connects to (a router or the coordinator) when it
    is given no ``--connect``."""
    zenoh_config: str | None = None
    """Path to your own Zenoh JSON5 config, passed through (then multicast scouting is yours to set)."""
    shared_memory: bool = False
    """Zenoh shared memory for large messages on one host."""
    lease_ms: int = 1000
    """Zenoh link lease: how soon a frozen peer is declared gone."""
    coordinator_grace_ms: int = 3000
    """How long a UAV whose coordinator vanished waits for it to come back before it saves and
    exits. A UAV process that was frozen (SIGSTOP, a stalled host) wakes to find every link's
    lease expired; its links come back within about a lease, and with them the coordinator,
    which then takes it back at the next epoch. A coordinator that is really gone costs this
    long more at exit."""
    base_port: int = 0
    """`fedmarl run`: the coordinator listens on this TCP port of ``host`` and the UAVs on the
    next ones, in entity order (0 = free ports chosen at start; a port in use then fails the run)."""
    host: str = "127.0.0.1"
    """Address the launcher's processes listen on."""
    secure: bool = False
    """Mutual TLS on every Zenoh link (``tls/`` endpoints) with a certificate per process named
    by its role or UAV id, and Zenoh access control from the run's plan: each process may put
    on its own keys only (docs/security.md). `fedmarl run` makes the certificates itself."""
    certs: str | None = None
    """Directory of the run's certificates (``fedmarl certs DIR --run CONFIG``); none: the run
    directory's ``certs/``."""

    def __post_init__(self) -> None:
        _at_least("lease_ms", self.lease_ms, 1)
        _at_least("coordinator_grace_ms", self.coordinator_grace_ms, 0)
        if not 0 <= self.base_port <= 65535:
            raise ConfigError("base_port", f"expected a TCP port in [0, 65535], got {self.base_port}")


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """``[run]``: identity, budget and outputs of one run."""

    name: str = "default"
    """Run id: the run directory's name and the key prefix ``fedmarl/<name>/`` on the bus."""
    seed: int = 0
    """Seed of everything: episodes, learners, fault decisions."""
    episodes: int = 64
    """Budget in world-episodes, counted over all worlds (0 = no limit)."""
    max_ticks: int | None = None
    """Optional budget in ticks."""
    out: str = "runs"
    """Directory that holds run directories (``<out>/<name>/``)."""
    checkpoint_every: int = 1
    """Federation rounds between checkpoints of the global models and the server's state: 1 = a
    checkpoint per round, 0 = only at the end (the run's end always writes one)."""
    log_every: int = 10
    """World-episodes between progress lines where stderr is not a terminal (a log, a pipe); a
    terminal gets one live line instead."""
    snapshot_every: int = 0
    """World-episodes between snapshots of every learner (``checkpoints/snapshots/e_NNNNNNN/<uav>``,
    without replay buffers), for ``fedmarl select`` to pick the best on validation episodes
    (0 = none)."""
    self_play_every: int = 0
    """Self-play (``fedmarl debug`` with ``learner.shared``): every learning team but the first
    flies a frozen copy of the first team's policy, refreshed each time the swarm's completed
    world-episodes pass a multiple of this (0 = off; dogfight: ``scenario.red_agents = true``).
    At ``fedmarl eval`` (> 0) a team without a trained policy of its own flies the first team's."""
    threads: int = 1
    """Torch threads per learner process."""
    init_from: str = ""
    """A trained policy the learners' acting networks start from (a curriculum: 2v1, then 3v1):
    anything `fedmarl eval` takes (a run directory, a directory of learner checkpoints, one);
    each learning UAV takes its own policy there, or its team's k-th mod n. Critics, optimizers
    and replay start fresh; a resumed run loads its own checkpoints instead. Empty: from scratch."""
    learn_workers: int = 0
    """`fedmarl debug`: worker threads that take the gradient steps of the learners no two
    agents share, side by side while the scheduler runs the others' ticks (0 = one per CPU the
    process may use; 1 = each in the scheduler's thread, one after another). Only the speed
    changes: every step is awaited before its learner is read, so the rows are the same bytes."""
    save_buffers: str = "interrupted"
    """When a learner's last checkpoint also keeps its replay buffer (and n-step windows), so a
    resumed run learns on where it was instead of warming up again: ``interrupted`` (the run
    stopped before its budget: Ctrl-C, a lost coordinator), ``always`` (also when it completes:
    to train it for longer), ``never``. Round checkpoints never hold it (it is large)."""
    pin_cpus: str = "auto"
    """Whether `fedmarl run` pins each UAV process to ``threads`` CPUs of those it may use,
    round-robin (Linux): ``auto`` when the processes fill the CPUs (no migrations: ~20 %
    shorter ticks there), and never on a roomier machine, where other runs may be using
    the CPUs it would pick; ``always``; ``never`` (the OS places them)."""

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ConfigError("name", f"may hold only letters, digits, '_', '.', '-', got {self.name!r}")
        _at_least("seed", self.seed, 0)
        _at_least("episodes", self.episodes, 0)
        if self.max_ticks is not None:
            _at_least("max_ticks", self.max_ticks, 1)
        _at_least("checkpoint_every", self.checkpoint_every, 0)
        _at_least("log_every", self.log_every, 1)
        _at_least("snapshot_every", self.snapshot_every, 0)
        _at_least("self_play_every", self.self_play_every, 0)
        _at_least("threads", self.threads, 1)
        _at_least("learn_workers", self.learn_workers, 0)
        if self.pin_cpus not in PIN_CPUS:
            raise ConfigError("pin_cpus", f"expected one of {', '.join(PIN_CPUS)}, got {self.pin_cpus!r}")
        if self.save_buffers not in SAVE_BUFFERS:
            raise ConfigError("save_buffers", f"expected one of {', '.join(SAVE_BUFFERS)}, got {self.save_buffers!r}")

    @property
    def dir(self) -> Path:
        """The run directory ``<out>/<name>``."""
        return Path(self.out) / self.name


@dataclass(frozen=True, kw_only=True)
class LogConfig:
    """``[log]``: where the run's scalars go. The CSV files are always written (``episodes.csv``,
    ``rounds.csv``, ``comm.csv`` and ``learner.csv``); these add other sinks of the same scalars,
    each a package of its own, checked before anything runs (``coordinator/loggers.py``)."""

    tensorboard: bool = False
    """TensorBoard event files in ``<run dir>/tb/``: per episode (step = completed world-episodes)
    its return, success, length, outcomes, per-UAV returns and the moving averages of the
    progress line; per federation round (step = round) the accepted, dropped, late, rejected,
    stale and screened updates; per learner summary (step = world-episodes) each learning UAV's
    losses, Q values or entropy; at the end each link's counters. Needs ``pip install
    fedmarl[tb]``; ``tensorboard --logdir runs`` shows them."""
    wandb: bool = False
    """The same scalars to Weights & Biases (``pip install wandb``; ``wandb login`` or
    ``WANDB_MODE=offline``), in project ``wandb_project``, run named after the run directory."""
    wandb_project: str = "fedmarl"
    """The W&B project of ``wandb``."""
    mlflow: bool = False
    """The same scalars to MLflow (``pip install mlflow``), as metrics of an MLflow run named after
    the run directory, in experiment ``mlflow_experiment``."""
    mlflow_experiment: str = "fedmarl"
    """The MLflow experiment of ``mlflow``."""
    mlflow_uri: str = ""
    """The MLflow tracking URI; empty: MLflow's own default (``MLFLOW_TRACKING_URI`` or ``./mlruns``)."""
    learner_every: int = 10
    """World-episodes between the learner summaries each learning UAV sends the coordinator with
    its episode reports: the mean of every statistic its learner returned (losses, Q values, PPO's
    entropy, DQN's epsilon, ...) over its gradient steps since the last, into ``learner.csv`` and
    every logger (0 = none). Never in ``episodes.csv`` or ``rounds.csv``."""

    def __post_init__(self) -> None:
        _at_least("learner_every", self.learner_every, 0)
        for name in ("wandb_project", "mlflow_experiment"):
            if not getattr(self, name).strip():
                raise ConfigError(name, "expected a non-empty name")


@dataclass(frozen=True, kw_only=True)
class Config:
    """A whole run."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    """What world to simulate."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """How the learning UAVs learn."""
    fed: FedConfig = field(default_factory=FedConfig)
    """Federation rounds."""
    transport: TransportConfig = field(default_factory=TransportConfig)
    """Bus and Zenoh settings."""
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    """Link-fault models."""
    run: RunConfig = field(default_factory=RunConfig)
    """Run identity, budget and outputs."""
    log: LogConfig = field(default_factory=LogConfig)
    """Where the run's scalars go besides its CSV files."""


# --------------------------------------------------------------------------- loading


def list_configs() -> list[str]:
    """Names of the packaged configs (``fedmarl run <name>``)."""
    root = resources.files("fedmarl") / "configs"
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def shipped_configs() -> dict[str, str]:
    """Packaged config names with the first line of their leading comment (for ``fedmarl configs``)."""
    root = resources.files("fedmarl") / "configs"
    out = {}
    for name in list_configs():
        first = next((ln for ln in (root / f"{name}.toml").read_text(encoding="utf-8").splitlines() if ln.strip()), "")
        out[name] = first.lstrip("#").strip() if first.lstrip().startswith("#") else ""
    return out


def _read_source(source: str | Path | None) -> tuple[str, str]:
    if source is None:
        source = "default"
    text_path = str(source)
    if isinstance(source, Path) or "/" in text_path or text_path.endswith(".toml") or Path(text_path).is_file():
        p = Path(source)
        if not p.is_file():
            raise ConfigError("", f"config file not found: {p}")
        return p.read_text(encoding="utf-8"), str(p)
    res = resources.files("fedmarl") / "configs" / f"{text_path}.toml"
    if not res.is_file():
        raise ConfigError(
            "",
            f"no packaged config named {text_path!r}; known: {', '.join(list_configs())} "
            "(or give a path to a .toml file)",
        )
    return res.read_text(encoding="utf-8"), f"fedmarl/configs/{text_path}.toml"


def load_config(source: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """Load a config from a packaged name, a TOML file path, or ``None`` (the default), then apply overrides.

    Raises:
        ConfigError: unknown key, wrong type or bad value, naming the dotted path.
    """
    text, origin = _read_source(source)
    return loads_config(text, overrides, origin=origin)


def loads_config(text: str, overrides: Iterable[str] = (), origin: str = "<string>") -> Config:
    """:func:`load_config` from TOML text."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("", f"{origin}: invalid TOML: {e}") from None
    _upgrade(raw)
    for item in overrides:
        apply_override(raw, item)
    return build_dataclass(Config, raw, "")


# Values a config written by an earlier version holds where nothing read them: a run directory's
# config.toml (every field resolved) still loads, with the field's default. Given as an override
# they fail like any other bad value.
_RETIRED_VALUES = {("fed", "staleness"): ("drop", "weight")}  # before fed.mode: sync rounds never read it


def _upgrade(raw: dict[str, Any]) -> None:
    for (table, key), values in _RETIRED_VALUES.items():
        t = raw.get(table)
        if isinstance(t, dict) and t.get(key) in values:
            del t[key]


def apply_override(raw: dict[str, Any], item: str) -> None:
    """Set ``a.b.c=value`` in the raw table ``raw`` (the value kept as an :class:`Override`)."""
    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError("", f"override {item!r}: expected KEY=VALUE, e.g. run.seed=3")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(key, f"override {item!r}: empty key part")
    node = raw
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if isinstance(nxt, Override):
            nxt = nxt.parsed
        if nxt is None:
            nxt = {}
        elif isinstance(nxt, str):
            nxt = {"preset": nxt}  # `faults.team = "degraded"` then `faults.team.latency_ms=80`
        elif not isinstance(nxt, dict):
            raise ConfigError(".".join(parts[: i + 1]), f"is a value ({nxt!r}), not a table; cannot set {key}")
        node[p] = nxt
        node = nxt
    value = value.strip()
    try:
        parsed = parse_literal(value)
    except ConfigError as exc:
        raise ConfigError(key, exc.message) from None
    node[parts[-1]] = Override(value, parsed)


def dump_toml(config: Config) -> str:
    """The resolved config as TOML text; :func:`loads_config` of it gives an equal config."""
    body = dumps_toml(to_plain(config))
    return "# fedmarl resolved config\n" + body + "\n"
