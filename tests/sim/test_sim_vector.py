"""The vectorized core: shapes, per-world auto-reset, infos, departed entities."""

from __future__ import annotations

import numpy as np
import pytest

from fedmarl import sim


def test_shapes_and_dtypes():
    venv = sim.make_vec("encircle_v0", num_worlds=7)
    obs = venv.reset(seed=0)
    assert obs.shape == (7, 3, 16) and obs.dtype == np.float32
    obs, rew, term, trunc, info = venv.step(np.zeros((7, 3, 2), np.float32))
    assert obs.shape == (7, 3, 16) and rew.shape == (7, 3) and term.shape == (7,) and trunc.shape == (7,)
    assert term.dtype == bool and trunc.dtype == bool
    assert set(info["agent"]) >= {"success", "collision", "intrusion", "timeout"}
    assert all(v.shape == (7, 3) for v in info["agent"].values())
    assert all(v.shape == (7,) for v in info["outcome"].values())
    assert venv.state().shape == (7, 28)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((7, 2, 2)))
    with pytest.raises(ValueError, match="NaN"):
        venv.step(np.full((7, 3, 2), np.nan))


def test_intruder_agents_pad_the_narrower_observation():
    venv = sim.make_vec("encircle_v0", num_worlds=2, intruders_as_agents=True)
    obs = venv.reset(seed=0)
    assert venv.agents == ["defender_0", "defender_1", "defender_2", "intruder_0"]
    assert obs.shape == (2, 4, 18)  # intruder obs is 18 wide, defenders' 16 padded with zeros
    np.testing.assert_array_equal(obs[:, :3, 16:], 0.0)


def test_each_world_resets_alone_with_the_next_episode_number():
    venv = sim.make_vec("encircle_v0", num_worlds=4, max_steps=30)
    venv.reset(seed=9)
    rng = np.random.default_rng(0)
    seen_done = np.zeros(4, dtype=bool)
    for _ in range(70):
        before = venv.world.ent.copy()
        obs, rew, term, trunc, info = venv.step(rng.uniform(-1, 1, (4, 3, 2)).astype(np.float32))
        done = info["done"]
        np.testing.assert_array_equal(done, term | trunc)
        for w in np.flatnonzero(done):
            seen_done[w] = True
            fresh = venv.core.reset(9, [w], [venv.episodes[w]])
            np.testing.assert_array_equal(venv.world.ent[w], fresh.ent[0])
            assert venv.world.t[w] == 0
            assert not np.array_equal(info["final_obs"][w], obs[w])
        alive = ~done
        assert np.all(venv.world.t[alive] > 0)
        assert not np.array_equal(before[alive], venv.world.ent[alive]) or not alive.any()
    assert seen_done.all() and np.all(venv.episodes >= 2)


def test_departed_entity_is_frozen_and_ignored():
    venv = sim.make_vec("encircle_v0", num_worlds=3)
    venv.reset(seed=2)
    venv.set_active("defender_1", False)
    row = venv.world.ent[:, 1].copy()
    obs, rew, *_ = venv.step(np.ones((3, 3, 2), np.float32))
    np.testing.assert_array_equal(venv.world.ent[:, 1], row)  # nobody steps a departed UAV
    np.testing.assert_array_equal(rew[:, 1], 0.0)
    np.testing.assert_array_equal(obs[:, 0, 5:8], 0.0)  # defender_0 sees no defender_1: zeros
    for _ in range(400):
        venv.step(np.ones((3, 3, 2), np.float32))
    assert np.all(venv.episodes >= 1) and not venv.world.active[:, 1].any()  # stays departed across resets


def test_parallel_env_drops_a_departed_agent():
    env = sim.make("encircle_v0")
    env.reset(seed=0)
    env.set_active("defender_2", False)
    assert env.agents == ["defender_0", "defender_1"]
    obs, rew, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert set(obs) == {"defender_0", "defender_1"}
    env.reset()
    assert "defender_2" not in env.agents
    env.set_active("defender_2", True)
    env.reset()
    assert env.agents == env.possible_agents
