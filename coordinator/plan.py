"""From a config to a plan: validate everything, resolve what follows from it, once.

All validation happens here — an unknown key or bad value anywhere (the scenario's and the
learner's own keys included, and ``run.init_from``'s source) fails in :func:`plan_new`,
naming the key, before any process starts. A :class:`Plan` is what the builder
(``fedmarl.coordinator.build``) makes the parts of a run from; nothing here builds a part.
"""

from __future__ import annotations

import math
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from fedmarl.agents.learners import learner_config_cls  # torch-free: the configs and the registry
from fedmarl.coordinator.loggers import check as check_log_packages
from fedmarl.coordinator.policy_sources import KEY as INIT_FROM
from fedmarl.coordinator.policy_sources import Source, initial_policies, resolve_source
from fedmarl.coordinator.runfiles import RunFiles

from fedmarl import config as fconfig
from fedmarl import sim
from fedmarl.config import Config, ConfigError
from fedmarl.schema import build_dataclass

# `learner.algo` for UAVs that act uniformly at random and learn nothing (baselines, benchmarks).
NO_LEARNER = "random"

# `[learner]` keys read by the runtime rather than by the learner itself.
RUNTIME_LEARNER_KEYS = {
    "critic_input": ("truth", "view"),  # what the centralized critic sees (CTDE default: truth)
    "shared": (False, True),  # one learner per team fed by every member (debug); federation stands in (run)
    "decision_interval": "an integer >= 1",  # physics ticks per decision, the action held between (agents.decisions)
    "gamma_per_second": "0 < gamma_per_second <= 1",  # the discount as a horizon in seconds; sets learner.gamma
}


@dataclass
class Plan:
    """A validated run: the config and everything derived from it once."""

    config: Config
    run_dir: Path | None
    run_id: str
    scenario: object
    entities: list[str]
    """The UAVs, one process each (a scenario's other entities, e.g. missiles, belong to one of them)."""
    learning: list[str]
    groups: dict[str, list[str]]
    learner_params: dict
    critic_input: str
    rundir: RunFiles | None = None
    decision_interval: int = 1
    """Physics ticks per decision of a learning entity (``learner.decision_interval``): its action
    is held in between; scripted entities and the referee stay at every tick."""
    shared: bool = False
    """Centralized parameter sharing: one learner per team, fed by all members, trained once per tick
    (``learner.shared`` in debug mode; in the other modes federation stands in and this is False)."""
    resume: dict | None = None
    mode: str = "run"
    episode_columns: list[str] = field(default_factory=list)
    opponents: list[str] = field(default_factory=list)
    """UAVs that fly a frozen copy of the first team's policy (``run.self_play_every``): in
    ``learning`` (their returns are columns) but learning nothing."""
    initial_policies: dict | None = field(default=None, repr=False, compare=False)
    """``run.init_from``'s policies per learning UAV, once loaded (:func:`warm_start`)."""

    @property
    def dt(self) -> float:
        return float(self.scenario.dt)

    @property
    def deadline_ticks(self) -> int:
        return max(1, math.ceil(self.config.fed.deadline_ms / 1000.0 / self.dt - 1e-9))

    def group_of(self, uav: str) -> str | None:
        for g, members in self.groups.items():
            if uav in members:
                return g
        return None


def _validate_scenario(cfg: Config):
    name = cfg.scenario.name
    reg = sim.registry()
    if name not in reg:
        raise ConfigError("scenario.name", f"unknown scenario {name!r}; known: {', '.join(sorted(reg))}")
    spec = reg[name]
    params = dict(cfg.scenario.params)
    sc_cfg = build_dataclass(spec.config_cls, params, "scenario")
    try:
        return spec.scenario_cls(sc_cfg)
    except (TypeError, ValueError) as exc:
        raise ConfigError("scenario", str(exc)) from None


def _validate_shared(cfg: Config, mode: str) -> bool:
    """Whether this plan builds one learner per team (``learner.shared``).

    The papers' shared network and replay exist only where the whole team lives in one
    process (debug), and there it replaces federation. Where every UAV is its own process
    (run, agent, coordinator), the team's federation stands in for it: ``fed.enabled`` must be
    on, and its rounds (``fed.round_every_ticks``) should be frequent (docs/results/avoid.md says how
    often the avoid configs federate and why)."""
    shared = cfg.learner.params.get("shared", False)
    if not isinstance(shared, bool):
        raise ConfigError("learner.shared", f"expected true or false, got {shared!r}")
    if cfg.learner.algo == NO_LEARNER:
        # No learner to share; like the other learner keys of the config being overridden
        # (`--set learner.algo=random` on a shared config: its no-learning level), it does not apply.
        return False
    if shared and mode != "debug" and not cfg.fed.enabled:
        raise ConfigError(
            "learner.shared",
            "one learner for a whole team lives in one process: in `fedmarl run` "
            "federation stands in for it, so set fed.enabled=true (or use `fedmarl debug`)",
        )
    return shared and mode == "debug"


SELF_PLAY_NEEDS = (
    "the opponent is a copy of the team's one learner, which lives in one process: "
    "use `fedmarl debug` with learner.shared = true"
)


def _validate_self_play(cfg: Config, scenario, mode: str, learning: list[str]) -> list[str]:
    """The UAVs a self-play copy flies (``run.self_play_every``): the learning UAVs of every team
    but the first; [] when off. The copy is of a learner in this process: not for the modes of
    one process per UAV (``run_debug`` checks that the team's learner is shared)."""
    if not cfg.run.self_play_every:
        return []
    teams = list(dict.fromkeys(scenario.teams[e] for e in scenario.learning))
    if len(teams) < 2:
        raise ConfigError(
            "run.self_play_every",
            f"self-play needs a second team of agents to fly the copy; {cfg.scenario.name} has agents of "
            f"{teams} only (dogfight: scenario.red_agents = true)",
        )
    if mode != "debug":
        raise ConfigError("run.self_play_every", SELF_PLAY_NEEDS)
    first = [e for e in scenario.learning if scenario.teams[e] == teams[0]]
    for e in scenario.learning:
        if scenario.teams[e] != teams[0] and (
            scenario.observation_space(e) != scenario.observation_space(first[0])
            or scenario.action_space(e) != scenario.action_space(first[0])
        ):
            raise ConfigError(
                "run.self_play_every",
                f"{scenario.entities[e]} observes or acts unlike {scenario.entities[first[0]]}: it cannot fly its policy",
            )
    return [u for u in learning if scenario.teams[scenario.entity_index(u)] != teams[0]]


def _decision_interval(params: dict) -> int:
    """``learner.decision_interval`` (popped from ``params``): physics ticks per decision."""
    k = params.pop("decision_interval", 1)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ConfigError(
            "learner.decision_interval",
            f"expected an integer >= 1 (physics ticks per decision; 1 = every tick), got {k!r}",
        )
    return k


def _gamma_per_second(params: dict, k: int, dt: float) -> None:
    """``learner.gamma_per_second`` (popped from ``params``) becomes ``learner.gamma``, the
    discount per decision: ``gamma_per_second ** (k · dt)``. Exclusive with ``learner.gamma``."""
    if "gamma_per_second" not in params:
        return
    g = params.pop("gamma_per_second")
    if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0.0 < g <= 1.0:
        raise ConfigError("learner.gamma_per_second", f"expected a number with 0 < gamma_per_second <= 1, got {g!r}")
    if "gamma" in params:
        raise ConfigError(
            "learner.gamma_per_second",
            f"learner.gamma (= {params['gamma']!r}, per decision) is set too: set one of learner.gamma "
            "and learner.gamma_per_second, not both",
        )
    params["gamma"] = float(g) ** (k * dt)


def _validate_learner(cfg: Config, needed: bool = True, dt: float = 1.0) -> tuple[dict, str, int]:
    """The learner's own keys, validated against its config class, the critic's input and the
    decision interval; ``needed=False`` (a scripted UAV's process, whose run was validated when
    it was created) skips the torch import. ``dt``: the scenario's seconds per tick."""
    params = dict(cfg.learner.params)
    params.pop("shared", None)  # checked by _validate_shared
    critic_input = params.pop("critic_input", "truth")
    if critic_input not in RUNTIME_LEARNER_KEYS["critic_input"]:
        raise ConfigError(
            "learner.critic_input", f"expected one of {RUNTIME_LEARNER_KEYS['critic_input']}, got {critic_input!r}"
        )
    k = _decision_interval(params)
    _gamma_per_second(params, k, dt)
    if cfg.learner.algo == NO_LEARNER:
        # No learner, so no hyperparameters; those of the config being overridden
        # (`--set learner.algo=random` on a MATD3 config) simply do not apply. The decision
        # interval does: the random policy acts at the rate a learner would.
        return {}, critic_input, k
    if not needed:
        return params, critic_input, k
    try:
        cls = learner_config_cls(cfg.learner.algo)
    except (KeyError, ValueError) as exc:
        raise ConfigError("learner.algo", str(exc).strip("'\"")) from None
    built = build_dataclass(cls, params, "learner")
    if k > 1 and cls.ON_POLICY:
        raise ConfigError(
            "learner.decision_interval",
            f"{cfg.learner.algo} learns on-policy, and its GAE chain stops at the place-holder rows of "
            "the worlds between two decisions; decision intervals > 1 are for the off-policy learners",
        )
    return {k_: getattr(built, k_) for k_ in params}, critic_input, k


def _groups(cfg: Config, scenario) -> dict[str, list[str]]:
    learning = [scenario.entities[e] for e in scenario.learning]
    if not cfg.fed.enabled or not learning:
        return {}
    if cfg.fed.groups:
        groups = {g: list(m) for g, m in cfg.fed.groups.items()}
        for g, members in groups.items():
            for m in members:
                if m not in learning:
                    raise ConfigError(f"fed.groups.{g}", f"{m!r} is not a learning UAV; those are {learning}")
        return groups
    if cfg.fed.grouping == "all":
        return {"all": learning}
    groups: dict[str, list[str]] = {}
    for e in scenario.learning:
        groups.setdefault(scenario.teams[e], []).append(scenario.entities[e])
    return groups


def _run_id(name: str) -> str:
    rid = re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-")
    return rid or "run"


def _validate_byzantine(cfg: Config, groups: dict[str, list[str]]) -> None:
    """``fed.byzantine`` names federated members only (a poisoned update needs a federation)."""
    members = {m for ms in groups.values() for m in ms}
    for u in cfg.fed.byzantine:
        if u not in members:
            raise ConfigError(
                "fed.byzantine",
                f"{u!r} is not a member of a federation group "
                f"(members: {sorted(members) or 'none: federation is off'})",
            )


def plan_from_config(
    cfg: Config, run_dir: Path | None, mode: str, run_id: str | None = None, uav: str | None = None
) -> Plan:
    """Validate ``cfg``; ``uav`` names the one UAV a process is for (a scripted one needs no torch)."""
    scenario = _validate_scenario(cfg)
    needed = uav is None or uav in [scenario.entities[e] for e in scenario.learning]
    learner_params, critic_input, interval = _validate_learner(cfg, needed, float(scenario.dt))
    shared = _validate_shared(cfg, mode)
    groups = {} if shared else _groups(cfg, scenario)  # a shared learner is the whole team's: nothing to average
    if groups and cfg.fed.round_every_updates > 0 and not learner_config_cls(cfg.learner.algo).ON_POLICY:
        raise ConfigError(
            "fed.round_every_updates",
            f"rounds after updates are for on-policy learners (ppo, ippo, mappo), not {cfg.learner.algo}: "
            "an off-policy learner updates every tick, so use fed.round_every_ticks",
        )
    entities = [scenario.entities[e] for e in scenario.process_entities]
    learning = [scenario.entities[e] for e in scenario.learning if scenario.entities[e] in entities]
    _validate_byzantine(cfg, groups)
    rid = run_id or _run_id(run_dir.name if run_dir is not None else cfg.run.name)
    cols = [
        "world",
        "episode",
        "status",
        "end_tick",
        "length",
        "terminated",
        "truncated",
        "mean_return",
        *scenario.outcome_keys,
        *[f"return_{u}" for u in learning],
    ]
    opponents = _validate_self_play(cfg, scenario, mode, learning)
    plan = Plan(
        config=cfg,
        run_dir=run_dir,
        run_id=rid,
        scenario=scenario,
        entities=entities,
        learning=learning,
        groups=groups,
        learner_params=learner_params,
        critic_input=critic_input,
        decision_interval=interval,
        mode=mode,
        shared=shared,
        episode_columns=cols,
        opponents=opponents,
    )
    if run_dir is not None:
        plan.rundir = RunFiles(run_dir, episode_columns=cols)
    return plan


def plan_new(
    source, sets, out, mode: str, run_id: str | None = None, zenoh_config: str | None = None, uav: str | None = None
) -> Plan:
    """Validate a config and create its run directory (not for `agent`, which writes no rows)."""
    if zenoh_config:
        sets = list(sets) + [f'transport.zenoh_config="{zenoh_config}"']
    cfg = fconfig.load_config(source, sets)
    if mode == "agent":
        return plan_from_config(cfg, None, mode, run_id=run_id, uav=uav)
    check_loggers(cfg)
    if out:
        run_dir = Path(out)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_dir = Path(cfg.run.out) / f"{cfg.run.name}-{stamp}"
        k = 1
        while run_dir.exists():
            run_dir = Path(cfg.run.out) / f"{cfg.run.name}-{stamp}-{k}"
            k += 1
    if (run_dir / "episodes.csv").exists():
        raise ConfigError("--out", f"{run_dir} already holds a run; use --resume {run_dir} to continue it")
    existed = run_dir.exists()
    plan = plan_from_config(cfg, run_dir, mode)
    if cfg.run.init_from and cfg.learner.algo != NO_LEARNER:  # refused here, not in every UAV process
        try:
            warm_start(plan)
        except ConfigError:
            if not existed:
                shutil.rmtree(run_dir, ignore_errors=True)  # (nothing was written in it yet)
            raise
    plan.rundir.write_text("config.toml", fconfig.dump_toml(cfg))
    return plan


def plan_existing(run_dir: Path, uav: str | None = None, mode: str = "run") -> Plan:
    """The plan of a run directory (its resolved config.toml), e.g. for its agent processes."""
    path = run_dir / "config.toml"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a run directory (no config.toml)")
    return plan_from_config(fconfig.load_config(path), run_dir, mode, uav=uav)


RESUME_SETTABLE = ("run.episodes", "run.max_ticks")
"""The keys a resumed run may change: its budget (train a finished or stopped run for longer)."""


def plan_resume(run_dir: Path, sets, mode: str = "run") -> Plan:
    """The plan that continues ``run_dir``; ``sets`` may only extend the budget (``RESUME_SETTABLE``),
    which is written back to its config.toml so that the directory keeps describing the run."""
    for item in sets:
        key = item.partition("=")[0].strip()
        if key not in RESUME_SETTABLE:
            raise ConfigError(
                key or "--set",
                "a resumed run keeps its config except its budget "
                f"({', '.join(RESUME_SETTABLE)}); start a new run to change it",
            )
    if not sets:
        plan = plan_existing(run_dir, mode=mode)
    else:
        path = run_dir / "config.toml"
        if not path.is_file():
            raise FileNotFoundError(f"{run_dir} is not a run directory (no config.toml)")
        cfg = fconfig.load_config(path, sets)
        plan = plan_from_config(cfg, run_dir, mode)
        plan.rundir.write_text("config.toml", fconfig.dump_toml(cfg))
        plan.rundir.event("budget", episodes=cfg.run.episodes, max_ticks=cfg.run.max_ticks)
    check_loggers(plan.config)
    plan.resume = plan.rundir.read_resume() or {}
    plan.rundir.event("resume", state=bool(plan.resume))
    return plan


def check_loggers(cfg: Config) -> None:
    """A ``[log]`` sink whose package is missing fails here, before anything runs."""
    check_log_packages(cfg.log)


def source_plan(arg: str | Path) -> tuple[Source, Plan]:
    """A trained policy's source (``fedmarl.coordinator.policy_sources.resolve_source``) and the
    plan of the run that trained it (its config.toml, as ``fedmarl debug`` would fly it)."""
    src = resolve_source(arg)
    return src, plan_from_config(fconfig.load_config(src.run_dir / "config.toml"), None, "debug")


def warm_start(plan: Plan) -> dict:
    """``{learning UAV: agents.policy.Policy}`` of ``plan.config.run.init_from``; ConfigError
    naming the key when the source is missing, or one of its policies does not fit this run.
    Loaded once per plan (~0.8 s for an encircle run), then kept on it for every UAV it builds."""
    if plan.initial_policies is None:
        try:
            src, trained = source_plan(plan.config.run.init_from)
        except FileNotFoundError as exc:
            raise ConfigError(INIT_FROM, str(exc)) from exc
        plan.initial_policies = initial_policies(plan, src, trained)
    return plan.initial_policies
