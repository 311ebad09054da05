"""Slow: the encircle recipe learns to capture on 2v1 (docs/results/encircle.md, "The configs").

Run with ``pytest tests/coordinator/test_encircle_learning.py -m slow`` (~6-12 min on one core).
``encircle_matd3_2v1`` (k = 4, γ 0.9 per second, OU σ 0.5, a collision that does not end the
episode and costs 200 per second of contact, the twin target ½min + ½max; Table 4 otherwise)
trained in debug for 3,000 episodes at seed 0 (the docs' cell ``rec200_2v1_s0``, 2026-12-24:
66.5 % on the test episodes, 39.4 % over its last 500 training episodes), then its last
learners flown greedily on 200 test episodes (seed 1000). The bar is 35 % success, about twice
the no-learning level of 2v1 (idle defenders 18.5 %, random actions 19.0 %:
docs/results/encircle/levels_collision_goes_on.csv), which the untrained learners are checked to
sit at, so a pass means something was learned. Seed 0 is the one this
test holds, not a claim that every seed learns by then (on the rules before 2026-12-24, one
seed of three stayed at 19.5 %).
"""

from __future__ import annotations

import pytest
from fedmarl.coordinator.experiments import evaluate
from fedmarl.coordinator.plan import plan_new
from fedmarl.coordinator.runners import run_debug

from tests.coordinator.conftest import untrained_success

pytestmark = pytest.mark.slow

THRESHOLD = 0.35
NO_LEARNING = 0.25  # above idle (18.0 %) and random (18.5 %) by more than 200 episodes' noise
EPISODES = 3000


@pytest.mark.timeout(3600)
def test_matd3_recipe_captures_on_2v1_within_3000_episodes(tmp_path):
    before = untrained_success("encircle_matd3_2v1", tmp_path, episodes=200)
    assert before < NO_LEARNING
    plan = plan_new("encircle_matd3_2v1", [f"run.episodes={EPISODES}"], tmp_path / "run", "debug")
    assert plan.decision_interval == 4
    assert run_debug(plan, show_progress=False) == 0
    metrics = evaluate.evaluate(plan.run_dir, episodes=200, out=tmp_path / "e1")["metrics"]
    assert metrics["success_rate"] >= THRESHOLD, (
        f"greedy test success {metrics['success_rate']:.0%} (collision {metrics['collision_rate']:.0%}, "
        f"intrusion {metrics['intrusion_rate']:.0%}) after {EPISODES} episodes (untrained {before:.0%})"
    )
