"""§1.2 kinematics: no action sequence breaks a limit; the Euler step is what it says."""

from __future__ import annotations

import numpy as np
from fedmarl.sim.kinematics import UnicycleLimits, step_unicycle
from hypothesis import given, settings
from hypothesis import strategies as st

DT, HALF = 0.05, 50.0
LIMS = UnicycleLimits.of([(6.0, -1.5, 1.5, 1.5, 3.0), (8.0, -3.0, 3.0, 2.5, 6.0)])  # defender, intruder
TOL = 1e-9

action = st.floats(allow_nan=True, allow_infinity=True, width=32)
state = st.tuples(
    st.floats(-HALF, HALF), st.floats(-HALF, HALF), st.floats(0.0, 1.0), st.floats(-np.pi, np.pi), st.floats(-1.0, 1.0)
)


@settings(max_examples=60, deadline=None)
@given(
    start=st.lists(state, min_size=2, max_size=2),
    actions=st.lists(st.lists(st.tuples(action, action), min_size=2, max_size=2), min_size=1, max_size=60),
)
def test_no_action_sequence_breaks_a_limit(start, actions):
    s = np.array(start, dtype=np.float64)[None]  # [1, 2, 5]; speed/omega scaled into the limits below
    s[..., 2] *= LIMS.v_max
    s[..., 4] *= LIMS.omega_max
    for a in actions:
        u = np.array(a, dtype=np.float32)[None]
        s2 = step_unicycle(s, u, LIMS, DT, HALF)
        x, y, v, psi, om = (s2[0, :, i] for i in range(5))
        assert np.all(np.isfinite(s2))
        assert np.all((v >= 0) & (v <= LIMS.v_max))
        assert np.all(np.abs(om) <= LIMS.omega_max)
        acc = (v - s[0, :, 2]) / DT
        assert np.all((acc >= LIMS.a_min - TOL) & (acc <= LIMS.a_max + TOL))
        alpha = (om - s[0, :, 4]) / DT
        assert np.all(np.abs(alpha) <= LIMS.alpha_max + TOL)
        assert np.all(np.abs(psi) <= np.pi + TOL)
        assert np.all((np.abs(x) <= HALF) & (np.abs(y) <= HALF))
        moved = np.hypot(x - s[0, :, 0], y - s[0, :, 1])
        assert np.all(moved <= s[0, :, 2] * DT + TOL)
        s = s2


@settings(max_examples=40, deadline=None)
@given(w=st.integers(1, 7), steps=st.integers(1, 30), seed=st.integers(0, 2**31))
def test_one_world_and_many_worlds_give_the_same_bits(w, steps, seed):
    rng = np.random.default_rng(seed)
    cols = [
        rng.uniform(-40, 40, (w, 2)),
        rng.uniform(-40, 40, (w, 2)),
        rng.uniform(0, 6, (w, 2)),
        rng.uniform(-np.pi, np.pi, (w, 2)),
        rng.uniform(-1, 1, (w, 2)),
    ]
    s = np.stack(cols, axis=-1)  # [w, 2 entities, 5]
    for _ in range(steps):
        u = rng.uniform(-1.5, 1.5, (w, 2, 2)).astype(np.float32)
        together = step_unicycle(s, u, LIMS, DT, HALF)
        one_by_one = np.concatenate(
            [
                step_unicycle(s[i : i + 1, e : e + 1], u[i : i + 1, e : e + 1], LIMS.take([e]), DT, HALF)
                for i in range(w)
                for e in range(2)
            ]
        ).reshape(w, 2, 5)
        assert together.tobytes() == one_by_one.tobytes()
        s = together


def test_euler_step_by_hand():
    s = np.array([[[1.0, 2.0, 4.0, 0.5, 0.2], [0.0, 0.0, 0.0, 0.0, 0.0]]])
    u = np.array([[[1.0, -1.0], [0.0, 0.0]]], dtype=np.float32)  # full throttle, full left-to-right
    out = step_unicycle(s, u, LIMS, DT, HALF)[0, 0]
    np.testing.assert_allclose(out[0], 1.0 + 4.0 * np.cos(0.5) * DT)
    np.testing.assert_allclose(out[1], 2.0 + 4.0 * np.sin(0.5) * DT)
    np.testing.assert_allclose(out[2], 4.0 + 1.5 * DT)  # a_max
    np.testing.assert_allclose(out[3], 0.5 + 0.2 * DT)  # heading moves with the old omega
    np.testing.assert_allclose(out[4], 0.2 - 3.0 * DT)  # -alpha_max


def test_action_maps_onto_the_acceleration_range():
    s = np.zeros((1, 2, 5))
    s[0, :, 2] = 3.0
    for u0, want in ((-1.0, LIMS.a_min), (1.0, LIMS.a_max), (0.0, (LIMS.a_min + LIMS.a_max) / 2)):
        u = np.full((1, 2, 2), [u0, 0.0], dtype=np.float32)
        out = step_unicycle(s, u, LIMS, DT, HALF)
        np.testing.assert_allclose((out[0, :, 2] - 3.0) / DT, want, atol=1e-9)


def test_walls_clamp_position_and_keep_speed():
    s = np.array([[[49.9, 0.0, 6.0, 0.0, 0.0], [0.0, -49.95, 8.0, -np.pi / 2, 0.0]]])
    out = step_unicycle(s, np.zeros((1, 2, 2), np.float32), LIMS, DT, HALF)[0]
    assert out[0, 0] == HALF and out[1, 1] == -HALF
    np.testing.assert_allclose(out[:, 2], [6.0, 8.0])


def test_heading_wraps_to_pi():
    s = np.array([[[0.0, 0.0, 0.0, np.pi - 0.01, 1.5], [0.0, 0.0, 0.0, -np.pi + 0.01, -2.5]]])
    out = step_unicycle(s, np.zeros((1, 2, 2), np.float32), LIMS, DT, HALF)[0]
    np.testing.assert_allclose(out[:, 3], [-np.pi - 0.01 + 1.5 * DT, np.pi + 0.01 - 2.5 * DT])


_ODD = st.one_of(st.floats(-3, 3), st.sampled_from([np.nan, np.inf, -np.inf, -0.0, 1.0, -1.0]))


@settings(max_examples=300, deadline=None)
@given(
    row=st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(0, 7), st.floats(-4, 4), st.floats(-2, 2)),
    u0=_ODD,
    u1=_ODD,
)
def test_inlined_one_world_step_equals_the_lane_step(row, u0, u1):
    """`step_rows_scalar` (the ParallelEnv's path) against `unicycle_row` in both lanes."""
    from fedmarl.sim.kinematics import step_rows_scalar, unicycle_row
    from fedmarl.sim.lanes import ArrayLanes, ScalarLanes

    lim = LIMS.rows()[0]
    c, s = np.cos(np.array([row[3]])).tolist()[0], np.sin(np.array([row[3]])).tolist()[0]
    fast = step_rows_scalar([list(row)], [[u0, u1]], [lim], DT, HALF, [c], [s])[0]
    lane = unicycle_row(ScalarLanes, list(row), u0, u1, lim, DT, HALF, c, s)
    arr = unicycle_row(
        ArrayLanes,
        [np.array([q]) for q in row],
        np.array([u0]),
        np.array([u1]),
        lim,
        DT,
        HALF,
        np.array([c]),
        np.array([s]),
    )
    assert np.array(fast).tobytes() == np.array(lane).tobytes()
    # W worlds agree too, except for the sign of a heading of exactly zero: np.rint(-0.0) is -0.0
    # where Python's round gives 0 (a pre-existing difference of the two lanes, kept as is).
    np.testing.assert_array_equal(fast, [float(np.asarray(q).reshape(-1)[0]) for q in arr])
