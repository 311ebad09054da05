"""From a plan to parts: the UAV agents, their learners and policies, the coordinator, the bus.

Everything here reads a validated :class:`fedmarl.coordinator.plan.Plan` and builds; nothing
is validated again (a plan's values are the checked ones).
"""

from __future__ import annotations

import numpy as np
from fedmarl.agents import learners
from fedmarl.agents.uav import AgentSpec, UavAgent
from fedmarl.coordinator.coordinator import Coordinator, CoordinatorSpec
from fedmarl.coordinator.plan import NO_LEARNER, Plan, warm_start
from fedmarl.coordinator.policy_sources import KEY as INIT_FROM

from fedmarl import strategies, streams
from fedmarl.config import Config, ConfigError
from fedmarl.faults import FaultModel
from fedmarl.zenoh_bus import ZenohBus


def open_bus(cfg: Config, listen, connect, zenoh_config=None, identity=None):
    """A Zenoh session on ``listen`` / ``connect`` (the command line's ``--listen`` / ``--connect``),
    or, where those are empty, on ``transport.listen`` / ``transport.connect``."""
    if cfg.transport.bus == "memory":
        raise ConfigError(
            "transport.bus", "the in-memory bus joins processes of one interpreter only: use `fedmarl debug` for it"
        )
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
    import torch  # lazy: torch, which a scripted UAV's process never loads

    torch.set_num_threads(plan.config.run.threads)
    sc = plan.scenario
    e = plan.scenario.entity_index(uav)
    team = sc.teams[e]
    peers = [j for j in sc.learning if sc.teams[j] == team]
    return learners.make_learner(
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
            learner = learners.load_learner(saved)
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
        learner_every=cfg.log.learner_every if learning and shared_learner is None else 0,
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


def build_coordinator(plan: Plan, bus, on_progress=None, loggers=None):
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
        learners=tuple(u for u in plan.learning if u not in plan.opponents),
    )
    return Coordinator(
        spec,
        bus,
        plan.rundir,
        fault_model=fault_model(plan),
        resume=plan.resume,
        on_progress=on_progress,
        loggers=loggers,
    )


def _start_from(learner, plan: Plan, uav: str) -> None:
    """``run.init_from``: the learner's acting network from the trained policy given to ``uav``."""
    policy = warm_start(plan)[uav]
    try:
        learner.start_from(policy)
    except ValueError as exc:
        raise ConfigError(INIT_FROM, f"{plan.config.run.init_from} for {uav}: {exc}") from exc
