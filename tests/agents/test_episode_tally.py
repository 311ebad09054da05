"""An episode's outcome row: the last tick's values, or for a scenario's `episode_peak_keys`
the largest over the episode (encircle's collision when it does not end the episode)."""

from __future__ import annotations

import numpy as np
from fedmarl.agents.uav import EpisodeTally
from fedmarl.coordinator.build import build_agent
from fedmarl.coordinator.plan import plan_from_config

from fedmarl import sim
from fedmarl.config import load_config
from tests.coordinator.conftest import TINY
from tests.sim.sim_helpers import judge_rows

APART = [(-20.0, 0.0), (0.0, -30.0), (25.0, 0.0), (0.0, 30.0)]
CONTACT = [(0.0, -20.0), (1.0, -20.0), (25.0, 0.0), (0.0, 30.0)]


def _episode(core, states):
    tally = EpisodeTally.zeros(1, core.n_entities, core.episode_peak_keys)
    for t, rows in enumerate(states, start=1):
        j = judge_rows(core, rows, t=t)
        tally.add(j)
    return tally, j


def test_a_contact_early_in_the_episode_is_its_collision_outcome():
    core = sim.make_core("encircle_v0", collision_ends=False)
    tally, last = _episode(core, [APART, CONTACT, APART])
    assert last.outcome["collision"][0] == 0.0  # the last tick has none ...
    assert tally.outcome(last, "collision", 0) == 1.0  # ... the episode had one
    assert tally.outcome(last, "intrusion", 0) == 0.0 and tally.lengths[0] == 3
    tally.clear(np.array([True]))
    assert tally.peaks["collision"][0] == -np.inf and tally.lengths[0] == 0
    tally.add(judge_rows(core, APART, t=1))
    assert tally.outcome(last, "collision", 0) == 0.0  # a new episode starts clean


def test_without_peak_keys_the_row_is_the_last_ticks():
    core = sim.make_core("encircle_v0")
    tally, last = _episode(core, [APART, APART])
    assert tally.peaks == {} and tally.outcome(last, "collision", 0) == last.outcome["collision"][0] == 0.0


def test_the_uav_tallies_the_peak_keys_its_scenario_names(tmp_path):
    for ends, want in (("true", {}), ("false", {"collision"})):
        cfg = load_config(None, [*TINY, f"scenario.collision_ends={ends}"])
        plan = plan_from_config(cfg, tmp_path / ends, "debug")
        agent = build_agent(plan, "defender_0", None)
        assert set(agent.tally.peaks) == set(want)
