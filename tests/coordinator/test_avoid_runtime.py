"""avoid_v0 through the runtime: discrete actions (one column holding the index), DQN learners."""

from __future__ import annotations

import pytest

from tests.coordinator.conftest import FAULTY, fedmarl, rows, sets

SMALL = [
    "scenario.n_uavs=2",
    "scenario.n_obstacles=2",
    "scenario.worlds=2",
    "scenario.max_steps=60",
    "run.episodes=4",
    "learner.batch_size=32",
    "learner.learning_starts=64",
    "learner.buffer_size=4096",
]


def test_debug_runtime_trains_mad3qn_on_avoid(tmp_path):
    fedmarl("debug", "avoid_4uav", "--quiet", "--out", str(tmp_path / "d"), *sets(SMALL))
    eps = [r for r in rows(tmp_path / "d" / "episodes.csv") if r["status"] == "done"]
    assert len(eps) >= 4
    assert {"success", "collisions_uav", "collisions_obstacle"} <= set(eps[0])
    assert {"return_uav_0", "return_uav_1"} <= set(eps[0])
    assert rows(tmp_path / "d" / "rounds.csv"), "the two DQN UAVs federate"


@pytest.mark.timeout(240)
def test_avoid_run_equals_debug_with_faults(tmp_path):
    args = ["avoid_4uav", "--quiet", *sets(SMALL, FAULTY)]
    fedmarl("run", *args, "--out", str(tmp_path / "run"))
    fedmarl("debug", *args, "--out", str(tmp_path / "debug"))
    for name in ("episodes.csv", "rounds.csv"):
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "debug" / name).read_bytes(), name
