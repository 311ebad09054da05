"""Whole debug runs at W = 1 write the same bytes with the one-world fast path as without it.

`UavAgent.USE_ONE_WORLD = False` runs every tick through the scenario's pure functions (the
reference); the default uses encircle_v0's scalar process path (`EncircleOneProcess`), and
for every scenario the view tracker's and perfect links' shortcuts. Faults, a scripted random
intruder, intruder agents, learning with federation, a member leaving mid-run, and the
scenarios without a fast path (avoid, dogfight) must all give identical run directories.
"""

from __future__ import annotations

import pytest
from fedmarl.agents.stepper import OneWorldStepper
from fedmarl.agents.uav import UavAgent
from fedmarl.coordinator.build import build_agent, build_coordinator
from fedmarl.coordinator.plan import plan_from_config, plan_new
from fedmarl.coordinator.runners import run_debug

from fedmarl.bus import MemoryBus, MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import FAULTY, TINY, drive_with_a_death

RANDOM = ["learner.algo=random", "scenario.worlds=1", "fed.enabled=false", "run.episodes=1000000"]
FILES = ("episodes.csv", "comm.csv")


def _run(tmp_path, name: str, sets: list[str], fast: bool, monkeypatch, config=None) -> dict[str, bytes]:
    monkeypatch.setattr(UavAgent, "USE_ONE_WORLD", fast)
    plan = plan_new(config, sets, str(tmp_path / f"{name}_{int(fast)}"), mode="debug")
    assert run_debug(plan, show_progress=False) == 0
    return {f: (plan.run_dir / f).read_bytes() for f in FILES + ("rounds.csv",) if (plan.run_dir / f).exists()}


CASES = {
    "faults": RANDOM + ["run.max_ticks=500", *FAULTY],
    "random_intruder": RANDOM + ["run.max_ticks=300", "scenario.intruder_policy=random", "scenario.max_steps=40"],
    "intruder_agents": RANDOM
    + ["run.max_ticks=300", "scenario.intruders_as_agents=true", "scenario.n_intruders=2", "scenario.max_steps=50"],
    "avoid": RANDOM + ["scenario.n_uavs=2", "scenario.n_obstacles=2", "scenario.max_steps=60", "run.max_ticks=200"],
    "dogfight": RANDOM + ["scenario.n_blue=2", "scenario.n_red=2", "scenario.max_steps=100", "run.max_ticks=300"],
    "decision_interval": RANDOM + ["run.max_ticks=300", "scenario.max_steps=41", "learner.decision_interval=4"],
}
CONFIG = {"avoid": "avoid_4uav", "dogfight": "dogfight_5v5"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fast_path_run_equals_the_general_path(tmp_path, monkeypatch, case):
    fast = _run(tmp_path, case, CASES[case], True, monkeypatch, CONFIG.get(case))
    ref = _run(tmp_path, case, CASES[case], False, monkeypatch, CONFIG.get(case))
    assert set(FILES) <= set(fast) and fast == ref
    assert fast["episodes.csv"].count(b"\n") > 2, "no episode ended: a weak test"


def test_fast_path_with_learning_and_federation(tmp_path, monkeypatch):
    sets = [s for s in TINY if not s.startswith("scenario.worlds")] + ["scenario.worlds=1", "run.episodes=6"]
    fast = _run(tmp_path, "learn", sets, True, monkeypatch)
    ref = _run(tmp_path, "learn", sets, False, monkeypatch)
    assert fast == ref and fast["rounds.csv"].count(b"\n") > 1


def test_fast_path_with_a_decision_interval(tmp_path, monkeypatch):
    """Learning at k = 4 (agents.decisions) through the one-world path: the held actions go
    through the scenario's scalar step as any other action."""
    sets = [s for s in TINY if not s.startswith("scenario.worlds")] + ["scenario.worlds=1", "run.episodes=6"]
    sets += ["learner.n_step=1", "learner.decision_interval=4", "scenario.max_steps=41"]
    fast = _run(tmp_path, "k4", sets, True, monkeypatch)
    ref = _run(tmp_path, "k4", sets, False, monkeypatch)
    assert fast == ref and fast["rounds.csv"].count(b"\n") > 1


def _member_dies(tmp_path, fast: bool, monkeypatch) -> dict[str, bytes]:
    monkeypatch.setattr(UavAgent, "USE_ONE_WORLD", fast)
    cfg = load_config(None, RANDOM + ["scenario.n_defenders=3", "run.max_ticks=400", "scenario.max_steps=60"])
    plan = plan_from_config(cfg, tmp_path / f"dies_{int(fast)}", "debug")
    hub = MemoryHub()
    coord = build_coordinator(plan, MemoryBus(hub))
    agents = [build_agent(plan, u, MemoryBus(hub)).open() for u in plan.entities]
    assert all(isinstance(a.stepper, OneWorldStepper) == fast for a in agents)
    drive_with_a_death(coord, agents, victim=agents[1], at_pass=120)
    assert coord.members == ["defender_0", "defender_2", "intruder_0"]
    return {f: (plan.run_dir / f).read_bytes() for f in FILES}


def test_fast_path_when_a_member_leaves(tmp_path, monkeypatch):
    """The swarm goes on without defender_1 (its row inactive: the general path) and comes
    out the same either way."""
    fast = _member_dies(tmp_path, True, monkeypatch)
    assert fast == _member_dies(tmp_path, False, monkeypatch)
    assert b"aborted" in fast["episodes.csv"]
