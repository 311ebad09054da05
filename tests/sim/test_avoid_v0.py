"""avoid_v0: API, rewards, arrival / collision referee, kinematics, sector observation, determinism."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from fedmarl.sim.core import World
from fedmarl.sim.scenarios.avoid_v0 import ARRIVED, AVOID_DIM, DPSI, DV, HITS_OBS, HITS_UAV, PATH, PSI, TIME, V, X, Y
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test

from fedmarl import sim

KEEP = 4  # action index: keep heading and speed


def _equal(a, b):
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


def make_world(core, rows, goals, obstacles=(), *, t=1, active=None):
    """A one-world World: `rows` per UAV as {column: value}, goals [(x, y)], obstacles [(x, y, r)]."""
    ent = np.zeros((1, core.n_entities, AVOID_DIM))
    for e, r in enumerate(rows):
        for col, val in r.items():
            ent[0, e, col] = val
    static = {
        "key": np.array([7], dtype=np.uint64),
        "goals": np.asarray(goals, dtype=np.float64).reshape(1, -1, 2),
        "obstacles": np.asarray(obstacles, dtype=np.float64).reshape(1, -1, 3),
    }
    act = None if active is None else np.asarray(active, dtype=bool).reshape(1, -1)
    return World(ent, np.array([t]), static, act)


def uav(x, y, v=0.0, psi=0.0, **more):
    r = {X: x, Y: y, V: v, PSI: psi}
    r.update({globals()[k.upper()]: val for k, val in more.items()})
    return r


def judge_move(core, before, after, goals, obstacles=(), t=1, active=None):
    """Judge the tick from state `before` to `after` (rows as for make_world)."""
    prev = make_world(core, before, goals, obstacles, t=t - 1, active=active)
    now = make_world(core, after, goals, obstacles, t=t, active=active)
    return core.judge(prev, now, np.full((1, core.n_entities, 1), KEEP, np.float32))


def info(j, key, e):
    return float(j.info[key][0, e])


# -- PettingZoo ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"n_uavs": 2, "n_obstacles": 0},
        {"n_uavs": 3, "n_scripted": 1},
        {"n_uavs": 4, "scripted": "random", "n_scripted": 2},
    ],
)
def test_parallel_api_and_seed(kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(sim.make("avoid_v0", **kw), num_cycles=300)
    parallel_seed_test(lambda: sim.make("avoid_v0", **kw), num_cycles=150)


def test_agents_spaces_and_sizes():
    env = sim.make("avoid_v0", n_uavs=5, n_obstacles=3)
    assert env.possible_agents == [f"uav_{i}" for i in range(5)]
    obs, _ = env.reset(seed=1)
    assert env.observation_space("uav_0").shape == (52,) and obs["uav_3"].shape == (52,)
    assert env.action_space("uav_0").n == 9
    assert env.state().shape == (8 * 5 + 3 * 3,)
    env2 = sim.make("avoid_v0", n_uavs=3, n_scripted=1)
    assert env2.possible_agents == ["uav_0", "uav_1"]
    assert sim.make_core("avoid_v0", n_sectors=4).observation_space(0).shape == (28,)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"n_uavs": 0}, "n_uavs"),
        ({"n_obstacles": -1}, "n_obstacles"),
        ({"R_c": 0}, "R_c"),
        ({"scripted": "apf"}, "scripted"),
        ({"n_scripted": 3, "n_uavs": 3}, "n_scripted"),
        ({"obstacle_r_max": 400.0}, "obstacle_r_max"),
        ({"n_uavs": 200}, "n_uavs"),
        ({"v_init": 30.0}, "v_init"),
        ({"n_uavs": 2.5}, "n_uavs"),
    ],
)
def test_bad_config_names_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        sim.make_core("avoid_v0", **kw)


# -- spawn: paths cross, flights as long as the papers' -----------------------------------------


def test_spawns_cross_and_flights_are_about_800_m():
    core = sim.make_core("avoid_v0")
    w = core.reset(3, np.arange(50), np.zeros(50, dtype=np.int64))
    start, goal = w.ent[..., :2], w.static["goals"]
    d = np.linalg.norm(goal - start, axis=-1)
    assert 700 < d.min() and d.max() < 860 and abs(d.mean() - 800) < 30
    mid = (start + goal) / 2  # straight paths cross near the centre
    assert np.linalg.norm(mid, axis=-1).max() < 120
    for a in (start, goal):
        gaps = np.linalg.norm(a[:, :, None] - a[:, None, :], axis=-1) + np.eye(6) * 1e9
        assert gaps.min() > 2 * core.config.R_c
    obst = w.static["obstacles"]
    clear = np.linalg.norm(start[:, :, None] - obst[:, None, :, :2], axis=-1) - obst[:, None, :, 2]
    assert clear.min() > core.config.R_c + core.config.R_g
    # Headed at the goal (± the spawn noise) at cruise speed.
    to_goal = np.arctan2(goal[..., 1] - start[..., 1], goal[..., 0] - start[..., 0])
    off = np.angle(np.exp(1j * (w.ent[..., PSI] - to_goal)))
    assert np.abs(off).max() <= core.config.spawn_heading_noise + 1e-9
    assert np.all(w.ent[..., V] == core.config.v_init)


def test_greedy_uav_alone_flies_about_55_s():
    core = sim.make_core("avoid_v0", n_uavs=1, n_obstacles=0)
    w = core.reset(0, np.arange(20), np.zeros(20, dtype=np.int64))
    out = None
    for _ in range(200):
        j = core.tick(w, core.scripted_policy(w, 0, None)[:, None, :])
        w = j.world
        if j.terminated.all():
            out = j.outcome
            break
    assert out is not None and np.all(out["success"] == 1.0)
    assert 45 <= out["flight_time"].mean() <= 65 and 760 <= out["path_length"].mean() <= 860


# -- rewards, each term on a constructed state ----------------------------------------------------


def test_reward_terms_on_constructed_states():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=1)
    c = core.config
    goals = [(500.0 - 100, 0.0), (0.0, -300.0)]
    obst = [(0.0, 200.0, 25.0)]
    # uav_0 flies 10 m toward its goal heading straight at it; uav_1 far from everything, heading away.
    before = [uav(0.0, 0.0, 10.0, 0.0), uav(0.0, -100.0, 10.0, np.pi / 2)]
    after = [uav(10.0, 0.0, 10.0, 0.0), uav(0.0, -90.0, 10.0, np.pi / 2)]
    j = judge_move(core, before, after, goals, obst)
    assert info(j, "r_goal", 0) == 0.0
    assert info(j, "r_dist", 0) == pytest.approx(c.C_d * 10.0 / (c.v_max * c.dt))
    assert info(j, "r_dist", 1) == pytest.approx(-c.C_d * 10.0 / (c.v_max * c.dt))
    assert info(j, "r_head", 0) == pytest.approx(c.C_h)
    assert info(j, "r_head", 1) == pytest.approx(-c.C_h)
    assert info(j, "r_coll", 0) == 0.0 and info(j, "r_smooth", 0) == 0.0
    for e in range(2):
        terms = sum(info(j, k, e) for k in ("r_goal", "r_dist", "r_head", "r_coll", "r_smooth"))
        assert j.rewards[0, e] == pytest.approx(terms)


def test_goal_reward_and_fly_through_arrival():
    core = sim.make_core("avoid_v0", n_uavs=1, n_obstacles=0)
    goal = [(100.0, 0.0)]
    # Both ends 24 m from the goal, but the segment passes 5 m from it.
    j = judge_move(core, [uav(76.0, 5.0, 25.0)], [uav(124.0, 5.0, 25.0)], goal)
    assert info(j, "r_goal", 0) == core.config.C_g and info(j, "arrived", 0) == 1.0
    j = judge_move(core, [uav(76.0, 25.0, 25.0)], [uav(124.0, 25.0, 25.0)], goal)  # 25 m > R_g
    assert info(j, "r_goal", 0) == 0.0 and info(j, "arrived", 0) == 0.0


def test_uav_and_obstacle_conflicts_are_penalized_every_tick_and_counted_once():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=1)
    c = core.config
    goals = [(400.0, 0.0), (-400.0, 0.0)]
    obst = [(0.0, 300.0, 25.0)]
    far_b, far_a = [uav(0.0, 0.0, 10.0), uav(100.0, 0.0, 10.0)], [uav(0.0, 0.0, 10.0), uav(40.0, 0.0, 10.0)]
    j = judge_move(core, far_b, far_a, goals, obst)
    assert info(j, "conflict_uav", 0) == 0.0 and info(j, "r_coll", 0) == 0.0
    near = [uav(0.0, 0.0, 10.0), uav(14.0, 0.0, 10.0)]
    j = judge_move(core, far_a, near, goals, obst)
    for e in range(2):
        assert info(j, "conflict_uav", e) == 1.0 and info(j, "r_coll", e) == c.C_uav
        assert j.world.ent[0, e, HITS_UAV] == 1.0
    assert j.outcome["collisions_uav"][0] == 1.0  # one pair
    # Still in conflict on the next tick: penalized again, not counted again.
    counted = [{**r, HITS_UAV: 1.0} for r in near]
    j = judge_move(core, counted, counted, goals, obst)
    assert info(j, "r_coll", 0) == c.C_uav and j.world.ent[0, 0, HITS_UAV] == 1.0
    # Obstacle: within R_c of the surface (distance to centre < r + R_c).
    j = judge_move(
        core, [uav(0.0, 250.0, 10.0), uav(-200.0, 0.0)], [uav(0.0, 262.0, 10.0), uav(-200.0, 0.0)], goals, obst
    )
    assert info(j, "conflict_obs", 0) == 1.0 and info(j, "r_coll", 0) == c.C_obs and info(j, "conflict_obs", 1) == 0.0
    assert j.world.ent[0, 0, HITS_OBS] == 1.0 and j.outcome["collisions_obstacle"][0] == 1.0
    j = judge_move(
        core, [uav(0.0, 250.0, 10.0), uav(-200.0, 0.0)], [uav(0.0, 259.0, 10.0), uav(-200.0, 0.0)], goals, obst
    )
    assert info(j, "conflict_obs", 0) == 0.0  # 16 m from the surface


def test_head_on_uavs_cannot_tunnel_through_each_other():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0)
    goals = [(400.0, 0.0), (-400.0, 0.0)]
    # They swap places within one tick: 40 m apart before and after, crossing in the middle.
    j = judge_move(
        core,
        [uav(-20.0, 0.0, 25.0), uav(20.0, 0.0, 25.0, np.pi)],
        [uav(20.0, 0.0, 25.0), uav(-20.0, 0.0, 25.0, np.pi)],
        goals,
    )
    assert info(j, "conflict_uav", 0) == 1.0 and info(j, "conflict_uav", 1) == 1.0


def test_smoothness_counts_changes_of_the_steps():
    core = sim.make_core("avoid_v0", n_uavs=1, n_obstacles=0)
    c = core.config
    goal = [(400.0, 0.0)]
    j = judge_move(core, [uav(0.0, 0.0, 10.0, dpsi=1.0, dv=0.0)], [uav(10.0, 0.0, 10.0, dpsi=-1.0, dv=1.0)], goal)
    assert info(j, "r_smooth", 0) == pytest.approx(c.C_s * 3.0)  # |-1 - 1| + |1 - 0|
    j = judge_move(core, [uav(0.0, 0.0, 10.0, dpsi=1.0, dv=1.0)], [uav(10.0, 0.0, 10.0, dpsi=1.0, dv=1.0)], goal)
    assert info(j, "r_smooth", 0) == 0.0


# -- arrival stops, success -----------------------------------------------------------------------


def test_arrival_stops_the_uav_and_it_stays_an_obstacle():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0)
    goals = [(100.0, 0.0), (-400.0, 0.0)]
    j = judge_move(
        core,
        [uav(85.0, 0.0, 20.0, dpsi=1.0), uav(-300.0, 0.0, 10.0)],
        [uav(95.0, 0.0, 20.0, dpsi=1.0), uav(-310.0, 0.0, 10.0)],
        goals,
    )
    row = j.world.ent[0, 0]
    assert row[ARRIVED] == 1.0 and row[V] == 0.0 and row[DPSI] == 0.0
    assert not j.terminated[0]  # uav_1 still flying
    acts = np.full((1, 2, 1), 8.0, np.float32)  # turn and speed up: an arrived UAV ignores it
    stepped = core.step_entities(j.world.ent, np.arange(2), acts, j.world)
    assert _equal(stepped[0, 0], row)
    assert not core.alive(j.world)[0, 0] and core.alive(j.world)[0, 1]
    # A flying UAV that comes close to the parked one is in a UAV conflict; the parked one gets no reward.
    parked = uav(95.0, 0.0, arrived=1.0)
    j2 = judge_move(core, [parked, uav(60.0, 0.0, 20.0)], [parked, uav(85.0, 0.0, 20.0)], goals)
    assert info(j2, "conflict_uav", 1) == 1.0 and j2.rewards[0, 0] == 0.0
    assert info(j2, "r_coll", 1) == core.config.C_uav


def test_success_needs_everyone_home_and_no_collision_ever():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0)
    goals = [(100.0, 0.0), (-100.0, 0.0)]
    before = [uav(80.0, 0.0, 10.0), uav(-300.0, 0.0, arrived=1.0)]
    after = [uav(90.0, 0.0, 10.0), uav(-300.0, 0.0, arrived=1.0)]
    j = judge_move(core, before, after, goals)
    assert j.terminated[0] and not j.truncated[0] and j.outcome["success"][0] == 1.0 and j.outcome["arrived"][0] == 2.0
    hit = [{**r, HITS_OBS: 1.0} for r in before]
    j = judge_move(core, hit, [{**r, HITS_OBS: 1.0} for r in after], goals)
    assert j.terminated[0] and j.outcome["success"][0] == 0.0 and j.outcome["collisions_obstacle"][0] == 2.0
    # Not home yet: neither ended nor a success, until the time limit truncates.
    j = judge_move(core, [uav(0.0, 0.0, 10.0), before[1]], [uav(10.0, 0.0, 10.0), after[1]], goals, t=core.max_steps)
    assert not j.terminated[0] and j.truncated[0] and j.outcome["timeout"][0] == 1.0 and j.outcome["success"][0] == 0.0


def test_terminate_on_collision_ends_the_episode():
    goals = [(400.0, 0.0), (-400.0, 0.0)]
    b, a = [uav(0.0, 0.0, 10.0), uav(40.0, 0.0, 10.0)], [uav(0.0, 0.0, 10.0), uav(10.0, 0.0, 10.0)]
    assert not judge_move(sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0), b, a, goals).terminated[0]
    assert judge_move(
        sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0, terminate_on_collision=True), b, a, goals
    ).terminated[0]


def test_outcome_path_length_and_flight_time_per_uav():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0)
    goals = [(400.0, 0.0), (-400.0, 0.0)]
    rows = [uav(0.0, 0.0, 10.0, path=123.0, time=12.0), uav(0.0, 100.0, 10.0, path=77.0, time=8.0)]
    j = judge_move(core, rows, rows, goals)
    o = j.outcome
    assert o["path_length_0"][0] == 123.0 and o["path_length_1"][0] == 77.0
    assert o["flight_time_0"][0] == 12.0 and o["flight_time_1"][0] == 8.0
    assert o["path_length"][0] == 100.0 and o["flight_time"][0] == 10.0
    assert all(v.shape == (1,) and v.dtype == np.float64 for v in o.values())


def test_inactive_uav_is_ignored():
    core = sim.make_core("avoid_v0", n_uavs=3, n_obstacles=0)
    goals = [(100.0, 0.0), (-400.0, 0.0), (0.0, 400.0)]
    rows_b = [uav(80.0, 0.0, 10.0), uav(-300.0, 0.0, arrived=1.0), uav(85.0, 0.0, 10.0)]
    rows_a = [uav(90.0, 0.0, 10.0), uav(-300.0, 0.0, arrived=1.0), uav(92.0, 0.0, 10.0)]
    j = judge_move(core, rows_b, rows_a, goals, active=[True, True, False])
    assert info(j, "conflict_uav", 0) == 0.0 and j.rewards[0, 2] == 0.0
    assert j.terminated[0] and j.outcome["success"][0] == 1.0  # the departed UAV is not waited for
    view = make_world(core, rows_a, goals, active=[True, True, False])
    o = core.observe(view, 0)[0].reshape(-1)
    assert not np.any(o[4:])  # the inactive neighbour right ahead is not seen


# -- kinematics -------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-500, 500),
    y=st.floats(-500, 500),
    v=st.floats(0, 25),
    psi=st.floats(-np.pi, np.pi),
    a=st.integers(0, 8),
    arrived=st.booleans(),
)
def test_kinematic_limits(x, y, v, psi, a, arrived):
    core = sim.make_core("avoid_v0", n_uavs=1)
    c = core.config
    w = make_world(core, [uav(x, y, v, psi, arrived=float(arrived), path=5.0, time=3.0)], [(0.0, 0.0)])
    new = core.step_entities(w.ent, np.arange(1), np.array([[[a]]], np.float32), w)[0, 0]
    if arrived:
        assert _equal(new, w.ent[0, 0])
        return
    s_psi, s_v = a // 3 - 1, a % 3 - 1
    assert new[DPSI] == s_psi and new[DV] == s_v
    turn = np.angle(np.exp(1j * (new[PSI] - psi)))
    assert abs(turn - s_psi * np.deg2rad(c.heading_step_deg)) < 1e-9 and -np.pi <= new[PSI] <= np.pi
    assert c.v_min <= new[V] <= c.v_max and abs(new[V] - v) <= c.speed_step + 1e-12
    assert new[V] == pytest.approx(np.clip(v + s_v * c.speed_step, c.v_min, c.v_max))
    assert -c.arena_size / 2 <= new[X] <= c.arena_size / 2 and -c.arena_size / 2 <= new[Y] <= c.arena_size / 2
    flown = np.hypot(new[X] - x, new[Y] - y)
    assert flown <= new[V] * c.dt + 1e-9 and new[PATH] == pytest.approx(5.0 + flown) and new[TIME] == 3.0 + c.dt


def test_action_indices_are_read_robustly():
    core = sim.make_core("avoid_v0")
    sp, sv = core.action_steps(np.array([[0], [4], [8], [5], [np.nan], [11], [-3], [2.6]], np.float32))
    assert sp.tolist() == [-1, 0, 1, 0, 0, 1, -1, 0] and sv.tolist() == [-1, 0, 1, 1, 0, 1, -1, -1]


# -- sector observation -----------------------------------------------------------------------


def test_sector_observation_on_a_constructed_state():
    core = sim.make_core("avoid_v0", n_uavs=6, n_obstacles=1)
    c = core.config
    R = c.sense_range
    rows = [
        uav(0.0, 0.0, 10.0, 0.0),  # the observer, nose east
        uav(100.0, 0.0, 20.0, np.pi / 2),  # ahead: sector 0, heading 90° left of ours
        uav(0.0, 50.0, 5.0, np.pi),  # left: sector 2
        uav(180.0, 10.0, 25.0, 0.0),  # also sector 0 but farther: not the one shown
        uav(-300.0, 0.0, 10.0),  # behind but out of range
        uav(-40.0, 0.0, 0.0, arrived=1.0),  # parked behind: an obstacle in sector 4
    ]
    goals = [(0.0, 400.0)] + [(400.0, 400.0)] * 5
    obst = [(0.0, -100.0, 25.0)]  # right: sector 6, surface 75 m away
    o = core.observe(make_world(core, rows, goals, obst), 0)[0]
    np.testing.assert_allclose(o[:4], [10 / c.v_max, 0.0, 400 / core.diag, 0.5], atol=1e-6)
    sec = o[4:].reshape(8, 6)
    np.testing.assert_allclose(sec[0], [20 / c.v_max, 0.5, 1 - 100 / R, 0.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sec[2], [5 / c.v_max, 1.0, 1 - 50 / R, 0.5, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sec[4], [0.0, 0.0, 0.0, 0.0, 1 - 40 / R, 1.0], atol=1e-6)
    np.testing.assert_allclose(sec[6], [0.0, 0.0, 0.0, 0.0, 1 - 75 / R, -0.5], atol=1e-6)
    for k in (1, 3, 5, 7):
        assert not np.any(sec[k])
    # Never heard of uav_1: the farther uav_3 takes sector 0.
    age = np.zeros((1, 6), dtype=np.int64)
    age[0, 1] = -1
    sec = core.observe(make_world(core, rows, goals, obst), 0, age)[0, 4:].reshape(8, 6)
    np.testing.assert_allclose(sec[0, :3], [1.0, 0.0, 1 - np.hypot(180, 10) / R], atol=1e-6)


def test_sector_boundaries():
    core = sim.make_core("avoid_v0")
    deg = np.deg2rad([0.0, 22.4, 22.6, 90.0, 179.9, -179.9, -22.6, -22.4, -90.0])
    assert core.sector_of(deg).tolist() == [0, 0, 1, 2, 4, 4, 7, 0, 6]


def test_observe_many_rows_equal_observe():
    core = sim.make_core("avoid_v0")
    w = core.reset(2, np.arange(3), np.zeros(3, dtype=np.int64))
    for _ in range(20):
        w = core.tick(w, np.random.default_rng(0).integers(0, 9, (3, 6, 1)).astype(np.float32)).world
    many = core.observe_many(w, range(6))
    for e in range(6):
        assert _equal(many[:, e], core.observe(w, e))


# -- determinism ------------------------------------------------------------------------------


@pytest.mark.parametrize("worlds", [1, 4])
def test_each_uav_alone_equals_all_at_once(worlds):
    core = sim.make_core("avoid_v0")
    w = core.reset(5, np.arange(worlds), np.zeros(worlds, dtype=np.int64))
    rng = np.random.default_rng(1)
    for _ in range(80):
        acts = rng.integers(0, 9, (worlds, 6, 1)).astype(np.float32)
        together = core.step_entities(w.ent, core._all_idx, acts, w)
        alone = np.concatenate(
            [core.step_entities(w.ent[:, [e]], np.array([e]), acts[:, [e]], w) for e in range(6)], axis=1
        )
        assert _equal(together, alone)
        w = core.judge(w, w.advanced(together), acts).world


def test_w_worlds_equal_w_single_envs_across_episodes():
    W, kw = 4, {"n_uavs": 3, "n_obstacles": 2, "max_steps": 40}
    venv = sim.make_vec("avoid_v0", num_worlds=W, **kw)
    envs = [sim.make("avoid_v0", world_index=w, **kw) for w in range(W)]
    obs = venv.reset(seed=8)
    singles = [e.reset(seed=8)[0] for e in envs]
    live = [list(e.agents) for e in envs]
    rng = np.random.default_rng(2)
    ends = 0
    for _ in range(130):
        acts = rng.integers(0, 9, (W, 3, 1)).astype(np.float32)
        for w, e in enumerate(envs):
            for a in live[w]:
                assert _equal(singles[w][a], obs[w, e.possible_agents.index(a)])
        obs, rew, term, trunc, info = venv.step(acts)
        for w, e in enumerate(envs):
            o, r, te, tr, _ = e.step({a: acts[w, e.possible_agents.index(a), 0] for a in e.agents})
            for a in r:
                assert _equal(r[a], rew[w, e.possible_agents.index(a)])
            assert bool(term[w] or trunc[w]) == (not e.agents)
            if not e.agents:
                ends += 1
                singles[w] = e.reset()[0]
            else:
                singles[w] = o
            live[w] = list(e.agents)
    assert ends >= W and np.array_equal(venv.episodes, [e._episode for e in envs])


def test_same_seed_same_rollout_other_seed_other():
    def rollout(seed):
        env = sim.make("avoid_v0")
        env.reset(seed=seed)
        rng = np.random.default_rng(3)
        trace = []
        for _ in range(120):
            if not env.agents:
                env.reset()
            env.step({a: int(rng.integers(0, 9)) for a in env.agents})
            trace.append(env.world.ent.copy())
        return np.stack(trace)

    a, b, c = rollout(4), rollout(4), rollout(5)
    assert _equal(a, b) and not np.array_equal(a, c)


def test_reset_of_one_world_equals_its_row_in_a_batch():
    core = sim.make_core("avoid_v0")
    batch = core.reset(9, np.arange(6), np.arange(6) % 2)
    for w in range(6):
        alone = core.reset(9, [w], [w % 2])
        assert _equal(alone.ent[0], batch.ent[w])
        for k in ("goals", "obstacles", "key"):
            assert _equal(alone.static[k][0], batch.static[k][w])


# -- scripted policies and drawing ------------------------------------------------------------


def test_scripted_policies():
    core = sim.make_core("avoid_v0", n_uavs=2, n_obstacles=0)
    w = make_world(core, [uav(0.0, 0.0, 10.0, 0.0), uav(0.0, 0.0, 15.0, 0.0)], [(0.0, 300.0), (300.0, 1.0)])
    assert core.scripted_policy(w, 0, None)[0, 0] == 3 * 2 + 2  # goal on the left, too slow: turn left, speed up
    assert core.scripted_policy(w, 1, None)[0, 0] == KEEP  # goal ahead at cruise speed
    rnd = sim.make_core("avoid_v0", scripted="random")
    w = rnd.reset(0, np.arange(64), np.zeros(64, dtype=np.int64))
    a = rnd.scripted_policy(w, 3, None)
    assert a.shape == (64, 1) and a.dtype == np.float32 and set(np.unique(a)) <= set(range(9)) and len(np.unique(a)) > 5
    assert _equal(a, rnd.scripted_policy(w, 3, None))  # counter-based: the same draw in every process


def test_greedy_beats_random_at_reaching_goals():
    def arrived(policy):
        core = sim.make_core("avoid_v0", scripted=policy)
        w = core.reset(1, np.arange(16), np.zeros(16, dtype=np.int64))
        for _ in range(120):
            w = core.tick(w, np.stack([core.scripted_policy(w, e, None) for e in range(6)], axis=1)).world
        return (w.ent[..., ARRIVED] > 0.5).mean()

    assert arrived("greedy") > 0.9 > 0.2 > arrived("random")


def test_snapshot_and_render_show_obstacles_and_goals():
    env = sim.make("avoid_v0", render_mode="rgb_array", n_uavs=3, n_obstacles=2)
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: KEEP for a in env.agents})
    snap = env.snapshot()
    assert snap["pos"].shape == (3, 2) and list(snap["circle_kind"]) == ["obstacle"] * 2 + ["goal"] * 3
    np.testing.assert_array_equal(snap["circles"][:2], env.world.static["obstacles"][0])
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8


def test_sharded_loop_equals_one_process_tick():
    """The runtime's loop: each 'process' steps only its own row; the judge runs on the joint truth."""
    core = sim.make_core("avoid_v0", n_uavs=4, n_obstacles=3)
    w_one = w_sh = core.reset(2, [0], [0])
    rng = np.random.default_rng(4)
    arrivals = 0
    for _t in range(90):
        greedy = np.stack([core.scripted_policy(w_one, e, None) for e in range(4)], axis=1)
        acts = np.where(rng.random((1, 4, 1)) < 0.2, rng.integers(0, 9, (1, 4, 1)), greedy).astype(np.float32)
        j1 = core.tick(w_one, acts)
        rows = [
            core.step_entities(
                w_sh.ent[:, [e]],
                np.array([e]),
                acts[:, [e]],
                World(w_sh.ent.copy(), w_sh.t.copy(), dict(w_sh.static), w_sh.active.copy()),
            )
            for e in range(4)
        ]
        j2 = core.judge(w_sh, w_sh.advanced(np.concatenate(rows, axis=1)), acts)
        assert (
            _equal(j1.world.ent, j2.world.ent)
            and _equal(j1.rewards, j2.rewards)
            and _equal(j1.info_array, j2.info_array)
        )
        for e in range(4):
            assert _equal(core.observe(j1.world, e), core.observe(j2.world, e))
        w_one, w_sh = j1.world, j2.world
        arrivals = int((w_one.ent[..., ARRIVED] > 0.5).sum())
        if j1.terminated[0] or j1.truncated[0]:
            break
    assert arrivals >= 2  # the comparison covered UAVs that arrived and stopped


def test_config_fields_documented_and_unknown_keywords_named():
    import dataclasses

    from fedmarl.sim.core import field_docs

    cls = sim.registry()["avoid_v0"].config_cls
    docs = field_docs(cls)
    assert not [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    with pytest.raises(TypeError, match="n_uav'"):
        sim.make("avoid_v0", n_uav=3)
