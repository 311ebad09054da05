"""The runners of the one-process verbs: `fedmarl debug` (the whole swarm on the in-memory bus),
`fedmarl agent` (one UAV process) and `fedmarl coordinator` (only the coordinator).
`fedmarl run` is the launcher's (``fedmarl.coordinator.launcher``)."""

from __future__ import annotations

import os
import signal
import sys
import time

from fedmarl.agents.process import cores, serve
from fedmarl.coordinator.build import build_agent, build_coordinator, open_bus
from fedmarl.coordinator.debug import drive
from fedmarl.coordinator.loggers import open_loggers
from fedmarl.coordinator.plan import SELF_PLAY_NEEDS, Plan
from fedmarl.coordinator.progress import Progress
from fedmarl.coordinator.summary import write_summary

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import Config, ConfigError
from fedmarl.security import identity_of


def run_debug(plan: Plan, show_progress: bool = True) -> int:
    """Everything in this process on the in-memory bus (`fedmarl debug`)."""
    hub = MemoryHub()  # one medium; one bus handle per simulated process, as with Zenoh sessions
    buses = [MemoryBus(hub) for _ in range(len(plan.entities) + 1)]
    progress = Progress(enabled=show_progress, every_episodes=plan.config.run.log_every)
    t0 = time.monotonic()
    if plan.opponents and not plan.shared:
        raise ConfigError("run.self_play_every", SELF_PLAY_NEEDS)
    loggers = open_loggers(plan)
    coord = build_coordinator(plan, buses[0], on_progress=progress, loggers=loggers)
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
            from fedmarl.agents.self_play import SelfPlayOpponent  # lazy: torch (a frozen policy)

            if opponent is None:
                opponent = SelfPlayOpponent(next(iter(team_learner.values())), plan.config.run.self_play_every)
            built[u] = build_agent(plan, u, b, policy=opponent)
            opponent.follow(built[u])
    agents = [built[u] for u in plan.entities]
    plan.rundir.write_json(
        "processes.json",
        {
            "coordinator_endpoint": "memory",
            "processes": [{"role": "debug", "uav": None, "pid": os.getpid(), "endpoint": "memory"}],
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
        loggers.close()
    progress.close(coord.progress())
    write_summary(plan, coord, wall_s=time.monotonic() - t0)
    return exit_status(plan, coord)


def learn_workers(cfg: Config) -> int:
    """The threads `fedmarl debug` takes gradient steps in (``run.learn_workers``; 0: one per CPU)."""
    if cfg.run.learn_workers > 0:
        return cfg.run.learn_workers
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
    bus = open_bus(plan.config, listen, connect, identity=identity_of(plan, "coordinator"))
    progress = Progress(enabled=show_progress, every_episodes=plan.config.run.log_every)
    t0 = time.monotonic()
    interrupted = []
    old = signal.signal(signal.SIGINT, lambda *a: interrupted.append(1))
    loggers = open_loggers(plan)
    try:
        coord = build_coordinator(plan, bus, on_progress=progress, loggers=loggers)
        coord.spec.start_timeout_s = 3600.0
        coord.serve(stop_check=lambda: bool(interrupted))  # a stop finishes within 30 s (Coordinator)
    finally:
        signal.signal(signal.SIGINT, old)
        bus.close()
        loggers.close()
    progress.close(coord.progress())
    write_summary(plan, coord, wall_s=time.monotonic() - t0)
    return exit_status(plan, coord)
