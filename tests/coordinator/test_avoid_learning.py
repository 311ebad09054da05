"""Slow: the papers' shared-network MAD3QN learns collision avoidance (avoid_v0, 2 UAVs).

Run with ``pytest tests/coordinator/test_avoid_learning.py -m slow`` (~20 min on one core).
The docs' 2-UAV row as it was made: ``fedmarl debug avoid_mad3qn_n2`` (4 obstacles, 8 worlds,
``learner.shared``: one Q-network and one replay for both UAVs, as 001 trains them; the
papers' 5,000 episodes), then 200 greedy evaluation episodes on fresh seeds must reach ≥ 95 %
success (all arrived, no collision); docs/results/avoid measured 98.0 %. No-learning levels on
the same evaluation: random actions 0 %, the untrained network 0 % (checked below, so a pass
means something was learned).

Smaller budgets do not pass reliably (docs/results.md, "What goes wrong"): 600 episodes with
ε over 200, and 1,200 episodes, both with one obstacle and seed 3, ended at 0 %.
"""

from __future__ import annotations

import pytest

from coordinator import assemble, evaluate

pytestmark = pytest.mark.slow

THRESHOLD = 0.95


@pytest.mark.timeout(5400)
def test_shared_mad3qn_flies_two_uavs_home_within_the_papers_budget(tmp_path):
    untrained = assemble.plan_new("avoid_mad3qn_n2", ["run.episodes=1"], tmp_path / "untrained", "debug")
    assert assemble.run_debug(untrained, show_progress=False) == 0
    before = evaluate.evaluate(untrained.run_dir, episodes=48, out=tmp_path / "e0")["metrics"]["success_rate"]
    assert before < 0.2
    plan = assemble.plan_new("avoid_mad3qn_n2", [], tmp_path / "run", "debug")
    assert plan.shared
    assert assemble.run_debug(plan, show_progress=False) == 0
    after = evaluate.evaluate(plan.run_dir, episodes=200, out=tmp_path / "e1")["metrics"]["success_rate"]
    assert after >= THRESHOLD, f"greedy success {after:.0%} after 5,000 episodes (untrained {before:.0%})"
