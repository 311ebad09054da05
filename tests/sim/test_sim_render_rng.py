"""Rendering to RGB and PNG, and the counter-based random numbers."""

from __future__ import annotations

import numpy as np
import pytest
from fedmarl.sim import rng
from fedmarl.sim.render import save_episode_png

from fedmarl import sim


def test_rgb_array_frames_and_episode_png(tmp_path):
    env = sim.make("encircle_v0", render_mode="rgb_array", max_steps=20)
    env.reset(seed=1)
    snaps = [env.snapshot()]
    while env.agents:
        env.step({a: np.ones(2, np.float32) for a in env.agents})
        snaps.append(env.snapshot())
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0  # something was drawn
    for items, name in ((snaps, "snaps.png"), ([frame], "frame.png")):
        path = save_episode_png(items, tmp_path / name)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        save_episode_png([], tmp_path / "empty.png")


def test_render_without_mode_returns_none():
    env = sim.make("encircle_v0")
    env.reset(seed=0)
    assert env.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        sim.make("encircle_v0", render_mode="human")


def test_counter_based_uniforms():
    k = rng.world_keys(7, np.arange(1000), np.zeros(1000, dtype=np.int64))
    assert len(np.unique(k)) == 1000
    u = rng.uniforms(k, 8)
    assert u.shape == (1000, 8) and u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01 and abs(u.var() - 1 / 12) < 0.005
    np.testing.assert_array_equal(u, rng.uniforms(rng.world_keys(7, np.arange(1000), 0), 8))
    assert not np.array_equal(u, rng.uniforms(rng.world_keys(8, np.arange(1000), 0), 8))
    assert not np.array_equal(k, rng.world_keys(7, np.arange(1000), 1))
    assert rng.world_keys(-1, [0], [0]).dtype == np.uint64 and rng.world_keys(2**80, [0], [0]).shape == (1,)
    with pytest.raises(TypeError):
        rng.world_keys(1.5, [0], [0])
