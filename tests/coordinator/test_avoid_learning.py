"""Slow: the papers' shared-network MAD3QN learns collision avoidance on a small avoid_v0.

Run with ``pytest tests/coordinator/test_avoid_learning.py -m slow``. Two UAVs with crossing
goals and one obstacle in the way, 8 worlds, through the debug runtime (``learner.shared``:
one Q-network and one replay for both UAVs, as 001 trains them) with avoid_mad3qn_n2's
settings, except the budget: 600 episodes with ε decaying over the first 200. Then 48 greedy
evaluation episodes on fresh seeds must reach ≥ 85 % success (all arrived, no collision).
No-learning levels on the same evaluation: random actions 0 %, the untrained network ~0 %
(checked below, so a pass means something was learned).
"""

from __future__ import annotations

import pytest

from coordinator import assemble, evaluate

pytestmark = pytest.mark.slow

SETS = ["scenario.n_obstacles=1", "run.episodes=600", "learner.eps_decay_episodes=200", "run.seed=3"]
THRESHOLD = 0.85


@pytest.mark.timeout(3600)
def test_shared_mad3qn_learns_to_fly_two_uavs_home(tmp_path):
    untrained = assemble.plan_new("avoid_mad3qn_n2", [*SETS, "run.episodes=1"], tmp_path / "untrained", "debug")
    assert assemble.run_debug(untrained, show_progress=False) == 0
    before = evaluate.evaluate(untrained.run_dir, episodes=48, out=tmp_path / "e0")["metrics"]["success_rate"]
    assert before < 0.2
    plan = assemble.plan_new("avoid_mad3qn_n2", SETS, tmp_path / "run", "debug")
    assert plan.shared
    assert assemble.run_debug(plan, show_progress=False) == 0
    after = evaluate.evaluate(plan.run_dir, episodes=48, out=tmp_path / "e1")["metrics"]["success_rate"]
    assert after >= THRESHOLD, f"greedy success {after:.0%} after 600 episodes (untrained {before:.0%})"
