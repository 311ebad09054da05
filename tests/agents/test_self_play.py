"""Self-play: the opponent is a frozen copy of the learner's greedy policy, refreshed on the
swarm's episode counter and only then."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from fedmarl.agents.self_play import SelfPlayOpponent

from tests.agents.conftest import small_learner


def test_the_copy_is_frozen_between_refreshes_and_catches_up_at_each(rng):
    learner = small_learner("ppo", curiosity_strength=0.0)
    opp = SelfPlayOpponent(learner, every=10)
    agent = SimpleNamespace(prog=SimpleNamespace(e_done=0))
    opp.follow(agent)
    obs = rng.normal(size=(5, learner.obs_dim)).astype(np.float32)
    start = learner.policy.act(obs)
    np.testing.assert_array_equal(opp(obs), start)
    with torch.no_grad():
        for p in learner.actor.parameters():  # the learner moves on
            p.add_(0.5)
    moved = learner.policy.act(obs)
    assert not np.array_equal(moved, start)
    agent.prog.e_done = 9
    np.testing.assert_array_equal(opp(obs), start)  # frozen until the 10th world-episode
    agent.prog.e_done = 10
    np.testing.assert_array_equal(opp(obs), moved)
    assert opp.refreshes == 1
    with torch.no_grad():
        for p in learner.actor.parameters():
            p.add_(0.5)
    agent.prog.e_done = 19
    np.testing.assert_array_equal(opp(obs), moved)  # the copy does not follow the live network
    with pytest.raises(ValueError, match="expected >= 1"):
        SelfPlayOpponent(learner, every=0)
