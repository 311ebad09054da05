"""Slow: the papers' shared-network MAD3QN learns collision avoidance (avoid_v0, 2 UAVs).

Run with ``pytest tests/coordinator/test_avoid_learning.py -m slow`` (~6-10 min on one core).
The docs' 2-UAV recipe (``fedmarl debug avoid_mad3qn_n2``: 4 obstacles, 32 worlds, 4 gradient
steps per tick, a replay of 3e5, ``learner.shared``: one Q-network and one replay for both
UAVs, as 001 trains them) on the papers' 5,000 episodes, snapshots every 250; ``fedmarl select``
keeps the best on 100 validation episodes (seed + 2000); that one must reach ≥ 95 % success
(all arrived, no collision) on 200 greedy test episodes (seed + 1000). docs/results/avoid
measured 99 % validation and 97.0 % test for seed 0 (at 2,000 episodes the best snapshot made
98 % validation but 94 % test, so the full budget it is). No-learning level on the same test:
the untrained network (checked below, so a pass means something was learned).
"""

from __future__ import annotations

import pytest
from fedmarl.coordinator.experiments import evaluate, selection
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.runners import run_debug

from tests.coordinator.conftest import untrained_success

pytestmark = pytest.mark.slow

THRESHOLD = 0.95
EPISODES = 5000


@pytest.mark.timeout(3600)
def test_shared_mad3qn_flies_two_uavs_home_within_the_papers_budget(tmp_path):
    before = untrained_success("avoid_mad3qn_n2", tmp_path, episodes=64)
    assert before < 0.2
    plan = plan_new("avoid_mad3qn_n2", [f"run.episodes={EPISODES}"], tmp_path / "run", "debug")
    assert plan.shared and plan.config.run.snapshot_every == 250
    assert run_debug(plan, show_progress=False) == 0
    chosen = selection.select(plan.run_dir, episodes=100, say=lambda *_: None)
    best = plan.run_dir / "checkpoints" / "best"
    after = evaluate.evaluate(best, episodes=200, out=tmp_path / "e1")["metrics"]["success_rate"]
    assert after >= THRESHOLD, (
        f"greedy test success {after:.0%} of {chosen['chosen']} "
        f"(validation {chosen['value']:.0%}) after {EPISODES} episodes (untrained {before:.0%})"
    )
