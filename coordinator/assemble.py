"""From a config to running objects: validate everything, then build agents and coordinator.

All validation happens in :func:`plan_new` — an unknown key or bad value anywhere (the
scenario's and the learner's own keys included) fails here, naming the key, before any
process starts.
"""

from __future__ import annotations

import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fedmarl.agents.learners import learner_config_cls  # torch-free: the configs and the registry
from fedmarl.coordinator.runfiles import RunFiles

from fedmarl import config as fconfig
from fedmarl import sim, strategies, streams
from fedmarl.config import Config, ConfigError
from fedmarl.faults import FaultModel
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
    """``run.init_from``'s policies per learning UAV, once loaded (``fedmarl.coordinator.warm_start``)."""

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
    on, and its rounds (``fed.round_every_ticks``) should be frequent (docs/results.md says how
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
    from fedmarl.agents.uav import process_entities  # no torch: agents.uav imports numpy and fedmarl only

    entities = [scenario.entities[e] for e in process_entities(scenario)]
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
        from fedmarl.coordinator.warm_start import initial_policies

        try:
            initial_policies(plan)
        except ConfigError:
            if not existed:
                import shutil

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
    plan.resume = plan.rundir.read_resume() or {}
    plan.rundir.event("resume", state=bool(plan.resume))
    return plan


# --------------------------------------------------------------------------- building


def open_bus(cfg: Config, listen, connect, zenoh_config=None, identity=None):
    """A Zenoh session on ``listen`` / ``connect`` (the command line's ``--listen`` / ``--connect``),
    or, where those are empty, on ``transport.listen`` / ``transport.connect``."""
    if cfg.transport.bus == "memory":
        raise ConfigError(
            "transport.bus", "the in-memory bus joins processes of one interpreter only: use `fedmarl debug` for it"
        )
    from fedmarl.zenoh_bus import ZenohBus

    return ZenohBus(
        listen=list(listen) or list(cfg.transport.listen),
        connect=list(connect) or list(cfg.transport.connect),
        zenoh_config=zenoh_config or cfg.transport.zenoh_config,
        shared_memory=cfg.transport.shared_memory,
        lease_ms=cfg.transport.lease_ms,
        mode=cfg.transport.mode,
        identity=identity,
    )


def fault_model(plan: Plan) -> FaultModel:
    return FaultModel(plan.config.run.seed, plan.config.faults)


def learner_seed(plan: Plan, uav: str) -> int:
    e = plan.scenario.entity_index(uav)
    return int(streams.sequence(plan.config.run.seed, streams.LEARNER, e).generate_state(1)[0])


def build_learner(plan: Plan, uav: str):
    import torch
    from fedmarl.agents.learners import make_learner

    torch.set_num_threads(plan.config.run.threads)
    sc = plan.scenario
    e = plan.scenario.entity_index(uav)
    team = sc.teams[e]
    peers = [j for j in sc.learning if sc.teams[j] == team]
    return make_learner(
        plan.config.learner.algo,
        obs_dim=sc.observation_space(e).shape[0],
        action_space=sc.action_space(e),
        state_dim=sc.state_dim,
        n_agents=len(peers),
        seed=learner_seed(plan, uav),
        **plan.learner_params,
    )


def build_agent(plan: Plan, uav: str, bus, policy=None, shared_learner=None):
    """The UAV state machine for ``uav``: a learner for learning entities, else scripted.

    ``policy(obs) -> actions`` replaces the learner (evaluation of a trained policy: nothing
    is learned, nothing federated). ``shared_learner`` (debug mode, ``learner.shared``): the
    team's one learner, built by its first member; this UAV feeds it but does not train it.
    """
    from fedmarl.agents.uav import AgentSpec, UavAgent

    cfg = plan.config
    if uav not in plan.entities:
        raise ConfigError("--uav", f"no UAV {uav!r} in this scenario; UAVs are {plan.entities}")
    learning = uav in plan.learning and cfg.learner.algo != NO_LEARNER and policy is None
    learner = None
    if uav in plan.learning and not learning and policy is None:
        policy = random_policy(plan, uav)
    if learning and shared_learner is not None:
        learner = shared_learner
    elif learning:
        learner = build_learner(plan, uav)
        saved = plan.rundir.latest_agent_checkpoint(uav) if plan.rundir is not None else None
        if saved is not None:
            from fedmarl.agents.learners import load_learner

            learner = load_learner(saved)
        elif cfg.run.init_from:
            _start_from(learner, plan, uav)
    group = plan.group_of(uav) if learning else None
    spec = AgentSpec(
        run_id=plan.run_id,
        uav=uav,
        seed=cfg.run.seed,
        worlds=cfg.scenario.worlds,
        episodes_budget=cfg.run.episodes,
        max_ticks=cfg.run.max_ticks or 0,
        group=group,
        round_every=cfg.fed.round_every,
        round_every_ticks=cfg.fed.round_every_ticks,
        round_every_updates=cfg.fed.round_every_updates,
        deadline_ticks=plan.deadline_ticks,
        fed_params=tuple(cfg.fed.params),
        critic_input=plan.critic_input,
        learn=learning,
        updates=shared_learner is None,
        save_buffers=cfg.run.save_buffers,
        snapshot_every=cfg.run.snapshot_every,
        byzantine=cfg.fed.byzantine_attack if learning and uav in cfg.fed.byzantine else None,
        byzantine_scale=cfg.fed.byzantine_scale,
        coordinator_grace_s=cfg.transport.coordinator_grace_ms / 1000,
        fed_mode=cfg.fed.mode,
        opponents=tuple(plan.opponents),
        decision_interval=plan.decision_interval,
    )
    keeps = plan.rundir is not None and learning and shared_learner is None  # a shared learner: its first member
    saver = plan.rundir.agent_saver(uav) if keeps else None
    snapshot = plan.rundir.snapshot_saver(uav) if keeps and cfg.run.snapshot_every else None
    return UavAgent(
        spec,
        plan.scenario,
        bus,
        learner=learner,
        policy=policy,
        fault_model=fault_model(plan),
        saver=saver,
        snapshot=snapshot,
    )


def random_policy(plan: Plan, uav: str):
    """Uniform random actions from the UAV's action space, seeded per UAV (``learner.algo = "random"``)."""
    space = plan.scenario.action_space(plan.scenario.entity_index(uav))
    rng = streams.generator(plan.config.run.seed, streams.RANDOM_POLICY, plan.scenario.entity_index(uav))
    if hasattr(space, "n"):
        return lambda obs: rng.integers(0, space.n, size=(len(obs), 1)).astype(np.float32)
    # rng.uniform(lo, hi) is lo + (hi - lo) * U in float64, written out: the same numbers,
    # without uniform's broadcasting set-up (4x faster; this runs every tick of benchmark (a)).
    lo = space.low.astype(np.float32).astype(np.float64)
    span = space.high.astype(np.float32).astype(np.float64) - lo
    return lambda obs: (lo + span * rng.random((len(obs),) + lo.shape)).astype(np.float32)


def build_coordinator(plan: Plan, bus, on_progress=None):
    from fedmarl.coordinator.coordinator import Coordinator, CoordinatorSpec

    cfg = plan.config
    kwargs = strategies.strategy_knobs(cfg.fed.strategy, cfg.fed)
    spec = CoordinatorSpec(
        run_id=plan.run_id,
        expected=list(plan.entities),
        groups=plan.groups,
        success=plan.scenario.episode_success,
        worlds=cfg.scenario.worlds,
        episodes_budget=cfg.run.episodes,
        dt=plan.dt,
        strategy=cfg.fed.strategy,
        strategy_kwargs=kwargs,
        quorum=cfg.fed.quorum,
        deadline_s=cfg.fed.deadline_ms / 1000.0,
        checkpoint_every=cfg.run.checkpoint_every,
        fed=cfg.fed,
    )
    return Coordinator(
        spec, bus, plan.rundir, fault_model=fault_model(plan), resume=plan.resume, on_progress=on_progress
    )


# --------------------------------------------------------------------------- runners


def run_debug(plan: Plan, show_progress: bool = True) -> int:
    """Everything in this process on the in-memory bus (`fedmarl debug`)."""
    import signal

    from fedmarl.coordinator.debug import drive
    from fedmarl.coordinator.progress import Progress
    from fedmarl.coordinator.summary import write_summary

    from fedmarl.bus import MemoryBus, MemoryHub

    hub = MemoryHub()  # one medium; one bus handle per simulated process, as with Zenoh sessions
    buses = [MemoryBus(hub) for _ in range(len(plan.entities) + 1)]
    progress = Progress(enabled=show_progress, every_episodes=plan.config.run.log_every)
    t0 = time.monotonic()
    coord = build_coordinator(plan, buses[0], on_progress=progress)
    if plan.opponents and not plan.shared:
        raise ConfigError("run.self_play_every", SELF_PLAY_NEEDS)
    built, team_learner, opponent = {}, {}, None
    for u, b in zip(plan.entities, buses[1:]):
        if u in plan.opponents:
            continue  # below, once the first team's learner exists
        team = plan.scenario.teams[plan.scenario.entity_index(u)]
        agent = build_agent(plan, u, b, shared_learner=team_learner.get(team) if plan.shared else None)
        if plan.shared and agent.learner is not None and team not in team_learner:
            team_learner[team] = agent.learner  # the first member builds and trains it
            feed = getattr(agent.learner, "feed_streams", None)
            if feed is not None:  # on-policy: the members' batches of a tick make one rollout step
                sc = plan.scenario
                feed([j for j in sc.learning if sc.teams[j] == team and sc.entities[j] in plan.learning])
        built[u] = agent
    for u, b in zip(plan.entities, buses[1:]):
        if u in plan.opponents:
            from fedmarl.agents.self_play import SelfPlayOpponent

            if opponent is None:
                opponent = SelfPlayOpponent(next(iter(team_learner.values())), plan.config.run.self_play_every)
            built[u] = build_agent(plan, u, b, policy=opponent)
            opponent.follow(built[u])
    agents = [built[u] for u in plan.entities]
    plan.rundir.write_json(
        "processes.json",
        {
            "coordinator_endpoint": "memory",
            "processes": [{"role": "debug", "uav": None, "pid": __import__("os").getpid(), "endpoint": "memory"}],
        },
    )
    interrupted = []
    old = signal.signal(signal.SIGINT, lambda *a: interrupted.append(1))
    try:
        drive(coord, agents, stop_check=lambda: bool(interrupted), learn_workers=learn_workers(plan.config))
    finally:
        signal.signal(signal.SIGINT, old)
        for b in buses:
            b.close()
    progress.close(coord.progress())
    write_summary(plan, coord, wall_s=time.monotonic() - t0)
    return exit_status(plan, coord)


def _start_from(learner, plan: Plan, uav: str) -> None:
    """``run.init_from``: the learner's acting network from the trained policy given to ``uav``."""
    from fedmarl.coordinator.warm_start import KEY, initial_policies

    policy = initial_policies(plan)[uav]
    try:
        learner.start_from(policy)
    except ValueError as exc:
        raise ConfigError(KEY, f"{plan.config.run.init_from} for {uav}: {exc}") from exc


def learn_workers(cfg: Config) -> int:
    """The threads `fedmarl debug` takes gradient steps in (``run.learn_workers``; 0: one per CPU)."""
    if cfg.run.learn_workers > 0:
        return cfg.run.learn_workers
    from fedmarl.coordinator.experiments.sweep import cores

    return cores()


def exit_status(plan: Plan, coord) -> int:
    """The exit code of a verb that ran a coordinator, and one line on stderr unless it completed:
    0 completed, 130 stopped (resumable), 1 failed."""
    if coord.status == "stopped":
        print(
            f"stopped ({coord.stop_reason or 'stop'}); resume with: fedmarl {plan.mode} --resume {plan.run_dir}",
            file=sys.stderr,
        )
        return 130
    if coord.status != "completed":
        why = getattr(coord, "fail_reason", None) or "see events.jsonl"
        print(f"run {coord.status}: {why} ({plan.run_dir})", file=sys.stderr)
        return 1
    return 0


def run_agent(plan: Plan, uav: str, listen, connect, zenoh_config=None) -> int:
    """One UAV process (`fedmarl agent`)."""
    from fedmarl.agents.process import serve

    from fedmarl.security import identity_of

    bus = open_bus(plan.config, listen, connect, zenoh_config, identity=identity_of(plan, uav))
    try:
        agent = build_agent(plan, uav, bus)
        status = serve(agent)
    finally:
        bus.close()
    reason = agent.stop_reason
    print(f"{uav}: {status}" + (f" ({reason})" if reason and status != "completed" else ""), file=sys.stderr)
    if status == "completed":
        return 0
    if status == "stopped" and reason and not reason.startswith("no coordinator"):
        return 130  # the coordinator stopped the run before its budget: resumable
    return 1


def run_coordinator_only(plan: Plan, listen, connect, show_progress: bool = True) -> int:
    """The coordinator without launching agents (`fedmarl coordinator`; agents are started by hand)."""
    import signal

    from fedmarl.coordinator.progress import Progress
    from fedmarl.coordinator.summary import write_summary

    from fedmarl.security import identity_of

    bus = open_bus(plan.config, listen, connect, identity=identity_of(plan, "coordinator"))
    progress = Progress(enabled=show_progress, every_episodes=plan.config.run.log_every)
    t0 = time.monotonic()
    interrupted = []
    old = signal.signal(signal.SIGINT, lambda *a: interrupted.append(1))
    try:
        coord = build_coordinator(plan, bus, on_progress=progress)
        coord.spec.start_timeout_s = 3600.0
        coord.serve(stop_check=lambda: bool(interrupted))  # a stop finishes within 30 s (Coordinator)
    finally:
        signal.signal(signal.SIGINT, old)
        bus.close()
    progress.close(coord.progress())
    write_summary(plan, coord, wall_s=time.monotonic() - t0)
    return exit_status(plan, coord)
