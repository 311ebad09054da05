"""encircle_v0's fixed observation slots (obs_teammates / obs_intruders) and the owned_rows hook."""

from __future__ import annotations

import numpy as np
import pytest

from fedmarl import sim
from tests.sim.sim_helpers import world_of

MATE, OPP = 3, 4  # features per teammate / intruder slot
OWN = 5  # own block: x, y, vx, vy, psi


def _blocks(obs, k_mates, k_opps):
    """Split one defender observation into (own, [mate slots], [intruder slots], gap)."""
    mates = [obs[OWN + MATE * k : OWN + MATE * (k + 1)] for k in range(k_mates)]
    o = OWN + MATE * k_mates
    opps = [obs[o + OPP * k : o + OPP * (k + 1)] for k in range(k_opps)]
    return obs[:OWN], mates, opps, obs[o + OPP * k_opps :]


def test_default_equals_explicit_counts_bit_for_bit():
    a, b = (
        sim.make_vec("encircle_v0", num_worlds=3),
        sim.make_vec("encircle_v0", num_worlds=3, obs_teammates=2, obs_intruders=1),
    )
    oa, ob = a.reset(seed=4), b.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(40):
        assert oa.tobytes() == ob.tobytes()
        act = rng.uniform(-1, 1, (3, 3, 2)).astype(np.float32)
        oa, ob = a.step(act)[0], b.step(act)[0]


def test_two_v_one_with_three_slots_has_the_three_v_one_size_and_zero_pads_the_missing_mate():
    core3 = sim.make_core("encircle_v0")
    padded = sim.make_core("encircle_v0", n_defenders=2, obs_teammates=2)
    plain = sim.make_core("encircle_v0", n_defenders=2)
    assert padded.observation_space(0).shape == core3.observation_space(0).shape == (16,)
    rows = [(5.0, 0.0, 2.0, 0.3), (-4.0, 3.0, 1.0, -1.0), (30.0, 10.0, 5.0, 2.0)]
    op, oo = padded.observe(world_of(padded, rows), 0)[0], plain.observe(world_of(plain, rows), 0)[0]
    own, mates, opps, gap = _blocks(op, 2, 1)
    own0, mates0, opps0, gap0 = _blocks(oo, 1, 1)
    np.testing.assert_array_equal(own, own0)
    np.testing.assert_array_equal(mates[0], mates0[0])  # the real teammate keeps its slot
    np.testing.assert_array_equal(mates[1], 0.0)  # the missing one is zeros, as if inactive
    assert np.any(mates[0] != 0.0)
    np.testing.assert_array_equal(opps[0], opps0[0])
    np.testing.assert_array_equal(gap, gap0)


@pytest.mark.parametrize("far", [1, 2, 3])
def test_four_v_one_with_two_slots_keeps_the_two_nearest_in_entity_order(far):
    slotted = sim.make_core("encircle_v0", n_defenders=4, obs_teammates=2)
    full = sim.make_core("encircle_v0", n_defenders=4)
    assert slotted.observation_space(0).shape == (16,)
    rows = [
        (0.0, 0.0, 1.0, 0.2),
        (6.0, 0.0, 2.0, 1.0),
        (0.0, -7.0, 3.0, -2.0),
        (-8.0, 1.0, 0.5, 3.0),
        (30.0, 20.0, 4.0, 1.0),
    ]
    x, y, *rest = rows[far]
    rows[far] = (x * 4, y * 4, *rest)  # teammate `far` is now the farthest from defender_0
    w_s, w_f = world_of(slotted, rows), world_of(full, rows)
    o_s, o_f = slotted.observe(w_s, 0)[0], full.observe(w_f, 0)[0]
    _, mates, opps, gap = _blocks(o_s, 2, 1)
    _, mates_f, opps_f, gap_f = _blocks(o_f, 3, 1)
    kept = [k for k, j in enumerate((1, 2, 3)) if j != far]
    for slot, k in enumerate(kept):
        np.testing.assert_array_equal(mates[slot], mates_f[k])
    np.testing.assert_array_equal(opps[0], opps_f[0])
    np.testing.assert_array_equal(gap, gap_f)


def test_unknown_teammates_are_not_kept_and_spare_slots_are_zero():
    core = sim.make_core("encircle_v0", n_defenders=4, obs_teammates=2)
    full = sim.make_core("encircle_v0", n_defenders=4)
    rows = [(0.0, 0.0), (3.0, 0.0), (0.0, 20.0), (-4.0, 0.0), (30.0, 20.0)]
    age = np.zeros((1, 5), dtype=np.int64)
    age[0, 1] = -1  # defender_0 never heard of defender_1, the nearest
    o = core.observe(world_of(core, rows), 0, age)[0]
    of = full.observe(world_of(full, rows), 0, age)[0]
    _, mates, _, _ = _blocks(o, 2, 1)
    _, mates_f, _, _ = _blocks(of, 3, 1)
    np.testing.assert_array_equal(mates[0], mates_f[1])  # defender_2 (kept: only two are known)
    np.testing.assert_array_equal(mates[1], mates_f[2])  # defender_3
    age[0, 2] = -1
    o = core.observe(world_of(core, rows), 0, age)[0]
    _, mates, _, _ = _blocks(o, 2, 1)
    np.testing.assert_array_equal(mates[0], mates_f[2])
    np.testing.assert_array_equal(mates[1], 0.0)


def test_intruder_slots_pad_and_keep_the_nearest():
    pad = sim.make_core("encircle_v0", obs_intruders=2)
    one = sim.make_core("encircle_v0")
    assert pad.observation_space(0).shape == (20,)
    rows = [(5.0, 0.0), (-5.0, 0.0), (0.0, 6.0), (30.0, 10.0, 3.0, 2.0)]
    _, _, opps, _ = _blocks(pad.observe(world_of(pad, rows), 1)[0], 2, 2)
    _, _, opps1, _ = _blocks(one.observe(world_of(one, rows), 1)[0], 2, 1)
    np.testing.assert_array_equal(opps[0], opps1[0])
    np.testing.assert_array_equal(opps[1], 0.0)

    trim = sim.make_core("encircle_v0", n_intruders=2, obs_intruders=1)
    both = sim.make_core("encircle_v0", n_intruders=2)
    rows = [(5.0, 0.0), (-5.0, 0.0), (0.0, 6.0), (40.0, 0.0, 3.0, 2.0), (-20.0, 5.0, 1.0, 0.5)]
    _, _, opps, _ = _blocks(trim.observe(world_of(trim, rows), 0)[0], 2, 1)
    _, _, opps2, _ = _blocks(both.observe(world_of(both, rows), 0)[0], 2, 2)
    np.testing.assert_array_equal(opps[0], opps2[1])  # intruder_1 is the nearer to defender_0


def test_slotted_w_worlds_equal_single_worlds():
    kw = {"n_defenders": 4, "obs_teammates": 2, "obs_intruders": 2, "max_steps": 60}
    W = 4
    venv = sim.make_vec("encircle_v0", num_worlds=W, **kw)
    envs = [sim.make("encircle_v0", world_index=w, **kw) for w in range(W)]
    obs = venv.reset(seed=3)
    singles = [e.reset(seed=3)[0] for e in envs]
    rng = np.random.default_rng(1)
    for _ in range(130):
        for w, e in enumerate(envs):
            assert np.stack([singles[w][a] for a in e.possible_agents]).tobytes() == obs[w].tobytes()
        acts = rng.uniform(-1, 1, (W, 4, 2)).astype(np.float32)
        obs = venv.step(acts)[0]
        for w, e in enumerate(envs):
            o = e.step(dict(zip(e.possible_agents, acts[w])))[0]
            singles[w] = e.reset()[0] if not e.agents else o


@pytest.mark.parametrize("kw", [{"obs_teammates": -2}, {"obs_intruders": 0}, {"obs_teammates": 1.5}])
def test_bad_slot_counts_name_the_field(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        sim.make_core("encircle_v0", **kw)


def test_owned_rows_default_is_the_own_row():
    core = sim.make_core("encircle_v0")
    for e in range(core.n_entities):
        np.testing.assert_array_equal(core.owned_rows(e), [e])


def test_the_asset_frame_own_block_by_hand():
    """own_frame "asset": the asset's distance/h and bearing/π from the heading, speed, turn
    rate and heading; the other blocks and the wall gap as in the world frame."""
    world_core = sim.make_core("encircle_v0", n_defenders=2)
    core = sim.make_core("encircle_v0", n_defenders=2, own_frame="asset")
    h = core.config.arena_size / 2
    # defender_0 at (3, 4) heading along +y: the asset, at the origin, lies behind on its left
    # (bearing +π - atan2(4, 3) from the nose); defender_1 at (-10, 0) heading +x, at the asset.
    rows = [(3.0, 4.0, 2.0, np.pi / 2, 0.75), (-10.0, 0.0, 6.0, 0.0, -1.5), (30.0, 10.0, 5.0, 2.0)]
    world = world_of(core, rows)
    obs, ref = core.observe(world, 0)[0], world_core.observe(world, 0)[0]
    w_max = core.config.defender_omega_max
    want = [5.0 / h, (np.pi / 2 + np.arctan2(4.0, 3.0)) / np.pi, 2.0 / 6.0, 0.75 / w_max, 0.5]
    np.testing.assert_allclose(obs[:OWN], want, rtol=1e-6)
    np.testing.assert_array_equal(obs[OWN:], ref[OWN:])
    one = core.observe(world, 1)[0]
    np.testing.assert_allclose(one[:OWN], [10.0 / h, 0.0, 1.0, -1.5 / w_max, 0.0], atol=1e-7)
    with pytest.raises(ValueError, match="own_frame"):
        sim.make_core("encircle_v0", own_frame="body")


def test_obs_range_squashes_distances_and_positions_by_hand():
    """obs_range R: a distance d is d/(d + R), a position p is p/(|p| + R), in the observation
    and in the critic's state; angles, speeds and the wall gap stay as they were."""
    R = 10.0
    linear = sim.make_core("encircle_v0", n_defenders=2)
    core = sim.make_core("encircle_v0", n_defenders=2, obs_range=R)
    rows = [(3.0, 4.0, 2.0, np.pi / 2, 0.75), (-10.0, 0.0, 6.0, 0.0, -1.5), (30.0, 10.0, 5.0, 2.0)]
    world = world_of(core, rows)
    obs, ref = core.observe(world, 0)[0], linear.observe(world, 0)[0]
    own, (mate,), (opp,), gap = _blocks(obs, 1, 1)
    r_own = _blocks(ref, 1, 1)
    np.testing.assert_allclose(own[:2], [3.0 / 15.0, 4.0 / 15.0], rtol=1e-6)
    np.testing.assert_array_equal(own[2:], r_own[0][2:])
    d_mate, d_opp = np.hypot(13.0, 4.0), np.hypot(27.0, 6.0)
    np.testing.assert_allclose([mate[0], opp[0]], [d_mate / (d_mate + R), d_opp / (d_opp + R)], rtol=1e-6)
    np.testing.assert_array_equal(mate[1:], r_own[1][0][1:])
    np.testing.assert_array_equal(opp[1:], r_own[2][0][1:])
    np.testing.assert_array_equal(gap, r_own[3])
    state, state_ref = core.global_state(world, 0)[0], linear.global_state(world, 0)[0]
    r_int = np.hypot(30.0, 10.0)
    np.testing.assert_allclose(state[0::7], [3.0 / 15.0, -10.0 / 20.0, 30.0 / (r_int + R)], rtol=1e-6)
    np.testing.assert_allclose(state[1::7], [4.0 / 15.0, 0.0, 10.0 / (r_int + R)], rtol=1e-6, atol=1e-7)
    for k in range(2, 7):
        np.testing.assert_array_equal(state[k::7], state_ref[k::7])
    with pytest.raises(ValueError, match="obs_range"):
        sim.make_core("encircle_v0", obs_range=-1.0)
