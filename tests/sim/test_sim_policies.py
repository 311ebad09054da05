"""The APF intruder (§1.3) and the random policy."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import sim
from tests.sim.sim_helpers import world_of

FAR = [(-40.0, 40.0), (-40.0, -40.0), (-45.0, 0.0)]  # defenders well off the intruder's way
START = (40.0, 0.0, 4.0, np.pi, 0.0)  # 40 m east of the asset, heading at it


def _fly(core, defenders, steps=300):
    """Defenders hold still (full brake); the APF drives the intruder. Returns its track."""
    w = world_of(core, defenders + [START])
    acts = np.zeros((1, core.n_entities, 2), dtype=np.float32)
    acts[:, : core.n_def, 0] = -1.0
    track = []
    for t in range(steps):
        acts[:, 3] = core.scripted_policy(w, 3)
        j = core.tick(w, acts)
        w = j.world
        track.append(w.ent[0, 3, :2].copy())
        if j.terminated[0] or j.truncated[0]:
            return np.array(track), t + 1, {k: float(v[0]) for k, v in j.outcome.items()}
    return np.array(track), steps, None


def test_apf_reaches_the_asset_with_no_defender_in_the_way(core3):
    track, ticks, outcome = _fly(core3, FAR)
    assert outcome is not None and outcome["intrusion"] == 1.0 and outcome["collision"] == 0.0
    # 40 m at up to 8 m/s: about 5 s = 100 ticks, along the straight line.
    assert ticks <= 120
    assert np.abs(track[:, 1]).max() < 0.1


def test_apf_is_pushed_off_by_a_defender_on_its_path(core3):
    _, free_ticks, _ = _fly(core3, FAR)
    blocker = (20.0, 0.3)
    track, ticks, outcome = _fly(core3, [blocker] + FAR[1:])
    gap = np.hypot(track[:, 0] - blocker[0], track[:, 1] - blocker[1])
    assert gap.min() > 2 * core3.config.d_saf  # it turned away in time: no collision
    assert np.abs(track[:, 1]).max() > 5.0  # it went around
    assert ticks > free_ticks + 20  # and lost time doing it
    assert outcome is None or outcome["collision"] == 0.0


def test_apf_reads_only_what_the_intruder_senses(core3):
    w = world_of(core3, [(30.0, 0.5)] + FAR[1:] + [START])
    near = core3.scripted_policy(w, 3)
    unseen = core3.scripted_policy(w.with_active(0, False), 3)
    free = core3.scripted_policy(world_of(core3, FAR + [START]), 3)
    assert not np.array_equal(near, unseen)
    np.testing.assert_array_equal(unseen, free)
    assert near.dtype == np.float32 and near.shape == (1, 2) and np.all(np.abs(near) <= 1)


def test_random_policy_is_uniform_bounded_and_counter_based():
    core = sim.make_core("encircle_v0", intruder_policy="random")
    w = core.reset(3, np.arange(64), np.zeros(64, dtype=np.int64))
    a = core.scripted_policy(w, 3)
    assert a.shape == (64, 2) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(a, core.scripted_policy(w, 3))  # same (key, tick, entity): same draw
    later = core.scripted_policy(w.replace(t=w.t + 1), 3)
    assert not np.array_equal(a, later)
    draws = np.concatenate([core.scripted_policy(w.replace(t=w.t + k), 3) for k in range(50)])
    assert abs(draws.mean()) < 0.05 and 0.3 < draws.var() < 0.37  # U(-1, 1): mean 0, variance 1/3
    rng = np.random.default_rng(0)
    assert np.all(np.abs(core.scripted_policy(w, 3, rng)) <= 1)


@settings(max_examples=300, deadline=None)
@given(
    pos=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    psi=st.floats(-np.pi, np.pi),
    om=st.floats(-3, 3),
    threats=st.lists(st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.booleans()), min_size=0, max_size=4),
)
def test_inlined_one_world_apf_equals_the_lane_apf(pos, psi, om, threats):
    """`apf_action_scalar` (the ParallelEnv's path) against apf_force + force_to_action in both lanes."""
    from fedmarl.sim.lanes import ArrayLanes, ScalarLanes
    from fedmarl.sim.policies import apf_action_scalar, apf_force, force_to_action

    p = sim.make_core("encircle_v0").apf
    x, y = pos
    c, s = np.cos(np.array([psi])).tolist()[0], np.sin(np.array([psi])).tolist()[0]
    th = [(x - tx, y - ty, float(np.sqrt((x - tx) ** 2 + (y - ty) ** 2)), k) for tx, ty, k in threats]
    fast = apf_action_scalar(x, y, x * x + y * y, th, c, s, om, p)
    fx, fy = apf_force(ScalarLanes, x, y, x * x + y * y, th, p)
    lane = force_to_action(ScalarLanes, fx, fy, c, s, om, p)
    A = lambda q: np.array([q])  # noqa: E731
    fxa, fya = apf_force(ArrayLanes, A(x), A(y), A(x * x + y * y), [(A(a), A(b), A(d), A(k)) for a, b, d, k in th], p)
    arr = force_to_action(ArrayLanes, fxa, fya, A(c), A(s), A(om), p)
    assert np.array(fast).tobytes() == np.array(lane).tobytes() == np.array([float(q[0]) for q in arr]).tobytes()
