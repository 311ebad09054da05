"""Shared fixtures for the agents tests: one torch thread, tiny synthetic transitions."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from fedmarl.agents.learners import Transition

torch.set_num_threads(1)

BOX1 = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
BOX2 = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


def random_transition(rng: np.random.Generator, learner, b: int = 8, explore: bool = True) -> Transition:
    """B transitions with random observations, actions from ``learner.act`` and random rewards."""
    o, s, n = learner.obs_dim, max(learner.state_dim, 1), learner.n_agents
    obs = rng.normal(size=(b, o)).astype(np.float32)
    act = learner.act(obs, explore=explore)
    others = rng.uniform(-1, 1, size=(b, n - 1, act.shape[1])).astype(np.float32)
    if not isinstance(learner.action_space, gym.spaces.Box):
        others = np.zeros_like(others)  # only MATD3/MADDPG read the joint action
    return Transition(
        obs=obs,
        action=act,
        reward=rng.normal(size=b).astype(np.float32),
        next_obs=rng.normal(size=(b, o)).astype(np.float32),
        terminated=rng.random(b) < 0.1,
        truncated=rng.random(b) < 0.05,
        state=rng.normal(size=(b, s)).astype(np.float32),
        joint_action=np.concatenate([act[:, None], others], axis=1),
        next_state=rng.normal(size=(b, s)).astype(np.float32),
        next_joint_obs=rng.normal(size=(b, n, o)).astype(np.float32),
    )


# Small, fast settings per algorithm: the tests exercise the code paths, not the paper's sizes.
SMALL = {
    "matd3": dict(actor_hidden=(16, 16), critic_hidden=(32, 32), batch_size=32, learning_starts=32, buffer_size=1000),
    "maddpg": dict(actor_hidden=(16, 16), critic_hidden=(32, 32), batch_size=32, learning_starts=32, buffer_size=1000),
    "mad3qn": dict(hidden=(16, 16), batch_size=32, learning_starts=32, buffer_size=1000, target_update_every=3),
    "d3qn": dict(hidden=(16, 16), batch_size=32, learning_starts=32, buffer_size=1000, target_update_every=3),
    "madqn": dict(hidden=(16, 16), batch_size=32, learning_starts=32, buffer_size=1000, target_update_every=3),
    "idqn": dict(hidden=(16, 16), batch_size=32, learning_starts=32, buffer_size=1000, target_update_every=3),
    "ppo": dict(hidden=(16, 16), buffer_size=64, minibatch_size=16, epochs=2),
    "ippo": dict(hidden=(16, 16), buffer_size=64, minibatch_size=16, epochs=2),
    "mappo": dict(hidden=(16, 16), buffer_size=64, minibatch_size=16, epochs=2),
}

SPACES = {
    "matd3": BOX2,
    "maddpg": BOX2,
    "mad3qn": gym.spaces.Discrete(5),
    "d3qn": gym.spaces.Discrete(5),
    "madqn": gym.spaces.Discrete(5),
    "idqn": gym.spaces.Discrete(5),
    "ppo": BOX2,
    "ippo": gym.spaces.Discrete(5),
    "mappo": gym.spaces.MultiDiscrete([3, 4]),
}


def small_learner(algo: str, seed: int = 0, **overrides):
    from fedmarl.agents.learners import make_learner

    return make_learner(
        algo, obs_dim=6, action_space=SPACES[algo], state_dim=9, n_agents=3, seed=seed, **{**SMALL[algo], **overrides}
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
