"""avoid_v0's global_state_many (what the debug swarm shares) equals global_state per ego, bit for bit."""

import numpy as np
import pytest

from fedmarl import sim


@pytest.mark.parametrize("n,m", [(4, 4), (6, 4), (2, 0), (5, 3)])
@pytest.mark.parametrize("W", [1, 3, 8])
def test_global_state_many_is_global_state_per_ego(n, m, W):
    sc = sim.make_core("avoid_v0", n_uavs=n, n_obstacles=m)
    rng = np.random.default_rng(W * 10 + n)
    world = sc.reset(0, np.arange(W), rng.integers(0, 100, W))
    for k in range(12):
        acts = rng.integers(0, 9, (W, n, 1)).astype(np.float32)
        world = world.advanced(sc.step_entities(world.ent, np.arange(n), acts, world))
        if k % 4 == 0:  # inactive rows are zeros in both
            world = world.with_active(int(rng.integers(n)), False, worlds=[0])
        egos = list(range(n))[::-1] if k % 2 else list(range(n))
        many = sc.global_state_many(world, egos)
        assert many.shape == (W, n, sc.state_dim) and many.dtype == np.float32
        for i, e in enumerate(egos):
            assert many[:, i].tobytes() == sc.global_state(world, e).tobytes()
