"""Each reward term of Table 2 and each event, on hand-built states."""

from __future__ import annotations

import numpy as np
import pytest

from fedmarl import sim
from tests.sim.sim_helpers import judge_rows, world_of

C = sim.registry()["encircle_v0"].config_cls()


def _info(j, key):
    return j.info[key][0]


def _dist(p, q):
    return float(np.hypot(p[0] - q[0], p[1] - q[1]))


FAR = [(-20.0, 0.0), (0.0, -30.0), (25.0, 0.0)]  # three defenders, well apart


def test_r1_pursuit_is_minus_lambda1_times_distance(core3):
    intr = (0.0, 30.0)
    j = judge_rows(core3, FAR + [intr])
    want = [-C.lambda1 * _dist(p, intr) for p in FAR]
    np.testing.assert_allclose(_info(j, "r1")[:3], want, rtol=1e-12)


@pytest.mark.parametrize("r, want", [(5.0, -C.lambda2 * (C.d_safe_zone - 5.0)), (14.0, -C.lambda2 * 1.0), (30.0, 0.0)])
def test_r2_expulsion_penalizes_depth_inside_the_zone(core3, r, want):
    j = judge_rows(core3, FAR + [(0.0, r)])
    np.testing.assert_allclose(_info(j, "r2")[:3], want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("y, want", [(45.0, C.lambda3 / 5.0), (49.5, C.lambda3 / C.r3_d_min), (10.0, 0.0)])
def test_r3_boundary_drive_rewards_nearness_to_the_wall_outside_the_zone(core3, y, want):
    j = judge_rows(core3, FAR + [(0.0, y)])
    np.testing.assert_allclose(_info(j, "r3")[:3], want, rtol=1e-12)


def test_r4_formation_variance_and_capped_spacing(core3):
    defs = [(0.0, 0.0), (10.0, 0.0), (0.0, 30.0)]  # teammate gaps 10, 30, 31.6
    intr = (-20.0, 10.0)
    j = judge_rows(core3, defs + [intr])
    d = np.array([_dist(p, intr) for p in defs])
    var = float(np.mean((d - d.mean()) ** 2))
    nearest_mate = [10.0, 10.0, min(30.0, _dist(defs[2], defs[1]))]
    want = [-C.lambda4 * var + C.lambda5 * min(m, C.r4_spread_cap) for m in nearest_mate]
    np.testing.assert_allclose(_info(j, "r4")[:3], want, rtol=1e-12)


def _ring(center, radius, n=3, phase=0.0):
    return [
        (center[0] + radius * np.cos(phase + 2 * np.pi * k / n), center[1] + radius * np.sin(phase + 2 * np.pi * k / n))
        for k in range(n)
    ]


def test_capture_when_every_defender_is_in_the_ring(core3):
    intr = (30.0, 0.0)
    j = judge_rows(core3, _ring(intr, 5.0) + [intr], t=40)
    assert j.terminated[0] and not j.truncated[0]
    assert j.outcome["success"][0] == 1.0 and j.outcome["collision"][0] == 0.0
    np.testing.assert_allclose(j.outcome["capture_time"][0], 40 * C.dt)
    np.testing.assert_array_equal(_info(j, "captured"), [1, 1, 1, 1])
    np.testing.assert_allclose(_info(j, "r5")[:3], C.R_capture)
    np.testing.assert_allclose(
        j.rewards[0, :3], sum(_info(j, k)[:3] for k in ("r1", "r2", "r3", "r4", "r5")), rtol=1e-12
    )


@pytest.mark.parametrize("radius", [C.d_cap + 1.0, C.d_saf - 0.5])
def test_no_capture_outside_the_ring(core3, radius):
    intr = (30.0, 0.0)
    defs = _ring(intr, 5.0)
    defs[1] = (intr[0] + radius, intr[1])
    j = judge_rows(core3, defs + [intr])
    assert j.outcome["success"][0] == 0.0
    assert np.isnan(j.outcome["capture_time"][0])
    assert bool(j.terminated[0]) == (radius < C.d_saf)  # too close is a collision instead


def test_collision_between_defenders_penalizes_the_two(core3):
    defs = [(0.0, -20.0), (1.0, -20.0), (25.0, 0.0)]
    j = judge_rows(core3, defs + [(0.0, 30.0)])
    assert j.terminated[0] and j.outcome["collision"][0] == 1.0 and j.outcome["success"][0] == 0.0
    np.testing.assert_array_equal(_info(j, "collision"), [1, 1, 0, 0])
    np.testing.assert_allclose(_info(j, "r5")[:3], [-C.R_collision, -C.R_collision, 0.0])


def test_collision_with_the_intruder(core3):
    intr = (0.0, 30.0)
    j = judge_rows(core3, [(0.0, 31.5)] + FAR[1:] + [intr])
    assert j.terminated[0] and j.outcome["collision"][0] == 1.0
    np.testing.assert_array_equal(_info(j, "collision"), [1, 0, 0, 1])


def test_a_collision_that_does_not_end_the_episode_is_charged_per_tick():
    core = sim.make_core("encircle_v0", collision_ends=False)
    assert core.episode_peak_keys == ("collision",) and sim.make_core("encircle_v0").episode_peak_keys == ()
    defs = [(0.0, -20.0), (1.0, -20.0), (25.0, 0.0)]
    j = judge_rows(core, defs + [(0.0, 30.0)])
    assert not j.terminated[0] and not j.truncated[0] and j.outcome["collision"][0] == 1.0
    np.testing.assert_array_equal(_info(j, "collision"), [1, 1, 0, 0])
    np.testing.assert_allclose(_info(j, "r5")[:3], [-C.R_collision * C.dt, -C.R_collision * C.dt, 0.0])
    # Rammed intruder: no end either; the time limit and an intrusion still end it.
    j = judge_rows(core, [(0.0, 31.5)] + FAR[1:] + [(0.0, 30.0)], t=C.max_steps)
    assert not j.terminated[0] and j.truncated[0] and j.outcome["collision"][0] == 1.0
    j = judge_rows(core, defs + [(1.0, 0.5)])
    assert j.terminated[0] and j.outcome["intrusion"][0] == 1.0
    np.testing.assert_allclose(_info(j, "r5")[:3], [-C.R_intrusion - C.R_collision * C.dt] * 2 + [-C.R_intrusion])


def test_a_ring_with_a_contact_in_it_is_no_success_with_or_without_the_end():
    intr = (30.0, 0.0)
    defs = _ring(intr, 5.0)
    defs[1] = (defs[0][0] + 1.0, defs[0][1])  # in the ring, but on top of defender_0
    for ends in (True, False):
        j = judge_rows(sim.make_core("encircle_v0", collision_ends=ends), defs + [intr])
        assert j.outcome["success"][0] == 0.0 and j.outcome["collision"][0] == 1.0
        assert bool(j.terminated[0]) == ends


def test_intruders_do_not_collide_with_each_other():
    core = sim.make_core("encircle_v0", n_intruders=2)
    j = judge_rows(core, FAR + [(0.0, 30.0), (1.0, 30.0)])
    assert not j.terminated[0] and j.outcome["collision"][0] == 0.0


def test_intrusion_ends_the_episode_with_the_penalty(core3):
    j = judge_rows(core3, FAR + [(1.0, 0.5)])
    assert j.terminated[0] and j.outcome["intrusion"][0] == 1.0
    np.testing.assert_allclose(_info(j, "r5")[:3], -C.R_intrusion)
    np.testing.assert_array_equal(_info(j, "intrusion"), [1, 1, 1, 1])


def test_timeout_truncates_without_terminating(core3):
    j = judge_rows(core3, FAR + [(0.0, 30.0)], t=C.max_steps)
    assert j.truncated[0] and not j.terminated[0] and j.outcome["timeout"][0] == 1.0
    j = judge_rows(core3, FAR + [(0.0, 30.0)], t=C.max_steps - 1)
    assert not j.truncated[0]
    intr = (30.0, 0.0)
    j = judge_rows(core3, _ring(intr, 5.0) + [intr], t=C.max_steps)  # an event on the last tick wins
    assert j.terminated[0] and not j.truncated[0]


def test_inactive_defender_is_ignored_by_the_referee(core3):
    intr = (30.0, 0.0)
    defs = _ring(intr, 5.0, n=2) + [(intr[0] + 1.0, intr[1])]  # the third would collide, and is out of the ring
    j = judge_rows(core3, defs + [intr], active=[1, 1, 0, 1])
    assert j.outcome["success"][0] == 1.0 and j.outcome["collision"][0] == 0.0
    assert j.rewards[0, 2] == 0.0 and np.all(j.info_array[5:, 0, 2] == 0.0)
    # Its distance does not enter the variance either: two defenders at 5 m -> variance 0.
    np.testing.assert_allclose(_info(j, "r4")[:2], C.lambda5 * min(_dist(defs[0], defs[1]), C.r4_spread_cap))


def test_no_capture_without_active_defenders(core3):
    intr = (30.0, 0.0)
    j = judge_rows(core3, _ring(intr, 5.0) + [intr], active=[0, 0, 0, 1])
    assert j.outcome["success"][0] == 0.0 and not j.terminated[0]


def test_observation_zero_pads_inactive_and_unheard_teammates(core3):
    world = world_of(core3, [(0.0, 0.0, 3.0), (10.0, 5.0, 2.0), (-8.0, 3.0, 1.0), (30.0, 0.0, 5.0)])
    full = core3.observe(world, 0)[0]
    mate1 = slice(5, 8)  # first teammate block: distance, bearing, speed difference
    assert np.all(full[mate1] != 0)
    gone = core3.observe(world.with_active(1, False), 0)[0]
    assert np.all(gone[mate1] == 0)
    np.testing.assert_array_equal(np.delete(gone, range(5, 8)), np.delete(full, range(5, 8)))
    age = np.array([[0, -1, 3, 0]])
    unheard = core3.observe(world, 0, age=age)[0]
    np.testing.assert_array_equal(unheard, gone)


def test_observation_reads_only_the_view(core3):
    truth = world_of(core3, [(0.0, 0.0, 3.0), (10.0, 5.0, 2.0), (-8.0, 3.0, 1.0), (30.0, 0.0, 5.0)])
    stale = truth.ent.copy()
    stale[0, 3, :2] = (20.0, -10.0)  # what defender_0 last heard of the intruder
    view = truth.replace(ent=stale)
    o_truth, o_view = core3.observe(truth, 0)[0], core3.observe(view, 0)[0]
    np.testing.assert_array_equal(o_truth[:11], o_view[:11])  # own state and teammates unchanged
    assert not np.array_equal(o_truth[11:15], o_view[11:15])
    np.testing.assert_allclose(o_view[11], np.hypot(20.0, -10.0) / (100 * np.sqrt(2)), rtol=1e-6)


def test_observation_layout_by_hand(core3):
    world = world_of(core3, [(10.0, 0.0, 3.0, np.pi / 2), (10.0, 10.0, 0.0), (-8.0, 3.0, 1.0), (40.0, 0.0, 8.0, np.pi)])
    o = core3.observe(world, 0)[0].astype(np.float64)
    np.testing.assert_allclose(o[:5], [10 / 50, 0, 0, 3 / 6, 0.5], atol=1e-6)
    # teammate 1 straight ahead (heading north, it is north): bearing 0; speed difference -3/6
    np.testing.assert_allclose(o[5:8], [10 / (100 * np.sqrt(2)), 0.0, -0.5], atol=1e-6)
    # intruder due east = 90 degrees to the right of a north heading: bearing -pi/2
    # its velocity (-8, 0) minus mine (0, 3), in my frame (forward = north, left = west)
    np.testing.assert_allclose(o[11:15], [30 / (100 * np.sqrt(2)), -0.5, -3 / 14, 8 / 14], atol=1e-6)
    np.testing.assert_allclose(o[15], 40 / 50, atol=1e-6)


def _guard_actions(ent, n, rho=4.0):
    """Scripted defenders: hold a triangle of radius `rho` round the asset, one vertex on the
    far side from the intruder (slots assigned by the cheapest permutation), unicycle steering."""
    import itertools

    D, I = ent[:, :n], ent[:, n]
    base = np.arctan2(I[:, 1], I[:, 0]) + np.pi
    slots = [(rho * np.cos(base + 2 * np.pi * k / n), rho * np.sin(base + 2 * np.pi * k / n)) for k in range(n)]
    perms = list(itertools.permutations(range(n)))
    cost = np.stack(
        [sum(np.hypot(slots[p[i]][0] - D[:, i, 0], slots[p[i]][1] - D[:, i, 1]) for i in range(n)) for p in perms], 1
    )
    pick = cost.argmin(1)
    out = np.zeros((ent.shape[0], n, 2), dtype=np.float32)
    for i in range(n):
        k = np.array([perms[q][i] for q in pick])
        tx, ty = np.choose(k, [s[0] for s in slots]), np.choose(k, [s[1] for s in slots])
        x, y, v, psi, om = (D[:, i, c] for c in range(5))
        err = np.mod(np.arctan2(ty - y, tx - x) - psi + np.pi, 2 * np.pi) - np.pi
        u1 = np.clip(
            10 * (np.clip(4 * err, -C.defender_omega_max, C.defender_omega_max) - om) / C.defender_alpha_max, -1, 1
        )
        v_ref = np.clip(np.hypot(tx - x, ty - y), 0, C.defender_v_max) * np.clip(np.cos(err), 0.2, 1)
        out[:, i] = np.stack([np.clip(4 * (v_ref - v) / C.defender_a_max, -1, 1), u1], -1)
    return out


@pytest.mark.slow
def test_a_scripted_guard_wins_against_the_apf_intruder():
    """The task is winnable with the scenario's APF gains: a 4 m triangle round the asset
    captures the intruder in most episodes (with apf_k_rep = 400 it stalled outside: ~2 %)."""
    core = sim.make_core("encircle_v0")
    W, n = 64, core.config.n_defenders
    world = core.reset(0, np.arange(W), np.zeros(W, dtype=np.int64))
    alive, success = np.ones(W, bool), np.zeros(W)
    for _ in range(core.config.max_steps):
        j = core.tick(world, core.joint_actions(world, np.arange(n), _guard_actions(world.ent, n)))
        end = (j.terminated | j.truncated) & alive
        success[end] = j.outcome["success"][end]
        alive &= ~end
        world = j.world
    assert not alive.any()
    assert success.mean() >= 0.85
