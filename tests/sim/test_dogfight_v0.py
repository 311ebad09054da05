"""dogfight_v0: API, bit-identity, weapons and missiles, health, the sensor model, rewards, opponents."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from fedmarl.sim import sensors
from fedmarl.sim.core import World, field_docs
from fedmarl.sim.scenarios import dogfight_v0 as df
from fedmarl.sim.scenarios.dogfight_v0 import (
    ALIVE,
    COOL,
    FIRED,
    HEALTH,
    HITS,
    KILLS,
    PSI,
    REWARD_TERMS,
    SHOTS,
    TARGET,
    V,
    X,
    Y,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test

from fedmarl import sim

SEED = 7
_PI_2 = 0.5 * np.pi


def _equal(a, b):
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


def build(core, fighters: dict, *, t=1, W=1, seed=0) -> World:
    """W copies of one hand-built state: `fighters[e] = (x, y, psi[, v[, health]])`; others dead.

    Missile slots are free; counters zero. Each world keeps its own episode key.
    """
    w = core.reset(seed, np.arange(W), np.zeros(W, dtype=np.int64))
    ent = w.ent.copy()
    F = core.n_fighters
    ent[:, :F, ALIVE] = 0.0
    ent[:, :F, V] = 0.0
    for e, row in fighters.items():
        x, y, psi, *rest = row
        ent[:, e, [X, Y, PSI]] = x, y, psi
        ent[:, e, V] = rest[0] if rest else core.config.v_min
        ent[:, e, HEALTH] = rest[1] if len(rest) > 1 else core.config.max_health
        ent[:, e, ALIVE] = 1.0
    if core.config.sensor_delay:
        for i in range(core.config.sensor_delay):
            for q, col in enumerate((X, Y, V, PSI)):
                ent[:, :F, df.HIST + 4 * i + q] = ent[:, :F, col]
    return World(ent, np.full(W, t, dtype=np.int64), dict(w.static), np.ones(ent.shape[:2], dtype=bool))


def with_missile(core, world, shooter, slot, target, x, y, psi, flight=1.0):
    """`world` with a missile of `shooter` in flight in `slot` at (x, y) heading psi, locked on `target`."""
    ent = world.ent.copy()
    m = core._slots[shooter, slot]
    ent[:, m, [X, Y, PSI, V, ALIVE, COOL, TARGET]] = x, y, psi, core.config.missile_speed, 1.0, flight, target
    return world.replace(ent=ent)


def joint(core, W=1, **per_entity):
    """Joint actions `[W, E, 3]`: zeros except `name=(throttle, turn, fire)`."""
    a = np.zeros((W, core.n_entities, 3), dtype=np.float32)
    a[..., 2] = -1.0
    for name, act in per_entity.items():
        a[:, core.entity_index(name)] = act
    return a


def run(core, world, actions_fn, ticks):
    """`ticks` reference ticks from `world`; returns the list of Judgements."""
    out = []
    for k in range(ticks):
        j = core.tick(world, actions_fn(k))
        out.append(j)
        world = j.world
    return out


def play(blue, red, *, W=20, seed=0, **kw):
    """Both teams scripted, W worlds to their first end; returns the outcome columns."""
    core = sim.make_core("dogfight_v0", blue_agents=False, red_agents=False, blue_policy=blue, red_policy=red, **kw)
    world = core.reset(seed, np.arange(W), np.zeros(W, dtype=np.int64))
    out = {k: np.full(W, np.nan) for k in core.outcome_keys}
    done = np.zeros(W, dtype=bool)
    none = np.zeros((W, 0, 3), dtype=np.float32)
    while not done.all():
        j = core.tick(world, core.joint_actions(world, [], none))
        end = (j.terminated | j.truncated) & ~done
        for k in core.outcome_keys:
            out[k][end] = j.outcome[k][end]
        done |= end
        world = j.world
    return out


# -- API ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kw", [{}, {"n_blue": 1, "n_red": 1}, {"n_blue": 2, "n_red": 3, "red_agents": True}])
def test_parallel_api_and_seed(kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(sim.make("dogfight_v0", **kw), num_cycles=300)
    parallel_seed_test(lambda: sim.make("dogfight_v0", **kw), num_cycles=150)


@pytest.mark.parametrize("n", [1, 2, 5, 7, 10])
def test_team_sizes_construct_and_step(n):
    env = sim.make("dogfight_v0", n_blue=n, n_red=n, red_agents=True)
    assert env.possible_agents == [f"blue_{i}" for i in range(n)] + [f"red_{i}" for i in range(n)]
    core = env.core
    assert core.n_entities == 2 * n * (1 + core.config.missiles_per_fighter)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(60):
        for a, o in obs.items():
            assert o.shape == (41,) and env.observation_space(a).contains(o)
        assert env.state_space.contains(env.state())
        obs, *_ = env.step({a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents})
        if not env.agents:
            obs, _ = env.reset()


def test_spaces_entities_and_ownership():
    core = sim.make_core("dogfight_v0", missiles_per_fighter=3)
    assert core.entities[:10] == [f"blue_{i}" for i in range(5)] + [f"red_{i}" for i in range(5)]
    assert core.entities[10:13] == ["missile_blue_0_0", "missile_blue_0_1", "missile_blue_0_2"]
    assert core.learning == list(range(5)) and core.process_entities == list(range(10))
    assert core.owned_rows(6).tolist() == [6, 10 + 18, 10 + 19, 10 + 20]
    assert core.owned_rows(12).tolist() == []
    assert core.observation_space(0) is core.observation_space(4)
    assert core.observation_space(0) is not core.observation_space(5)  # one per team: observe_many batches a team
    assert core.action_space(0).shape == (3,) and core.state_dim == 9 * 10 + 5 * 30
    assert core.entity_dim == df.HIST and sim.make_core("dogfight_v0", sensor_delay=2).entity_dim == df.HIST + 8


def test_every_config_field_is_documented():
    cls = sim.registry()["dogfight_v0"].config_cls
    docs = field_docs(cls)
    assert not [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"n_blue": 0}, "n_blue"),
        ({"red_policy": "ace"}, "red_policy"),
        ({"red_policy": "random+ace"}, "red_policy"),
        ({"blue_agents": False, "blue_policy": "easy+"}, "blue_policy"),
        ({"cooldown_s": 0.1}, "cooldown_s"),
        ({"weapon_min_range": 11.0}, "weapon_min_range"),
        ({"missiles_per_fighter": 0}, "missiles_per_fighter"),
        ({"fov_deg": 400.0}, "fov_deg"),
        ({"sensor_delay": -1}, "sensor_delay"),
        ({"spawn_distance": 30.0}, "spawn_distance"),
        ({"seeker_half_angle_deg": 0.0}, "seeker_half_angle_deg"),
        ({"seeker_half_angle_deg": 200.0}, "seeker_half_angle_deg"),
    ],
)
def test_bad_config_names_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        sim.make_core("dogfight_v0", **kw)


def test_a_mix_of_levels_flies_each_level_in_its_own_worlds():
    """red_policy "random+easy+medium+easy": world w flies the (w mod 4)-th level, bit for bit
    what that level alone flies there, on worlds where the levels act differently."""
    W, levels = 8, ("random", "easy", "medium", "easy")
    mix = sim.make_core("dogfight_v0", red_policy="+".join(levels))
    alone = {lv: sim.make_core("dogfight_v0", red_policy=lv) for lv in set(levels)}
    world = mix.reset(SEED, np.arange(W), np.zeros(W, dtype=np.int64))
    blue = np.zeros((W, mix.n_blue, 3), dtype=np.float32)
    blue[..., 0] = 1.0
    differ = 0
    for _ in range(60):
        acts = {lv: alone[lv].joint_actions(world, mix.blue_idx, blue) for lv in levels}
        got = mix.joint_actions(world, mix.blue_idx, blue)
        for w in range(W):
            want = acts[levels[w % 4]][w]
            assert got[w].tobytes() == want.tobytes()
        differ += int(any(not np.array_equal(acts[a], acts[b]) for a in levels for b in levels if a < b))
        world = mix.tick(world, got).world
    assert differ > 0  # the levels did act differently, so the test could tell them apart


# -- bit identity ------------------------------------------------------------------------------


def _fresh(kw, W):
    core = sim.make_core("dogfight_v0", **kw)
    return core, core.reset(SEED, np.arange(W), np.zeros(W, dtype=np.int64))


@pytest.mark.parametrize("W", [1, 4])
def test_owned_rows_alone_equal_all_at_once(W):
    core, world = _fresh({"blue_agents": False, "blue_policy": "easy", "sensor_delay": 2}, W)
    none = np.zeros((W, 0, 3), dtype=np.float32)
    launched = 0
    for _ in range(150):
        acts = core.joint_actions(world, [], none)
        together = core.step_entities(world.ent, core._all_idx, acts, world)
        parts = np.empty_like(together)
        for e in core.process_entities:  # one process per fighter: its row and its missile slots
            rows = core.owned_rows(e)
            parts[:, rows] = core.step_entities(
                world.ent[:, rows], rows, np.repeat(acts[:, [e]], len(rows), axis=1), world
            )
        assert _equal(together, parts)
        j = core.judge(world, world.advanced(together), acts)
        launched += int((j.world.ent[:, core.n_fighters :, ALIVE] > 0.5).sum())
        world = j.world
    assert launched > 0  # missiles flew during the comparison


def _sharded(kw, actions):
    """The runtime's loop by hand: each fighter process steps its owned rows from its own view."""
    core = sim.make_core("dogfight_v0", **kw)
    world = core.reset(SEED, [0], [0])
    episode, out = 0, []
    for a in actions:
        view = lambda w: World(w.ent.copy(), w.t.copy(), dict(w.static), w.active.copy())  # noqa: E731
        acts = np.zeros((1, core.n_entities, 3), dtype=np.float32)
        acts[:, core.learning] = a
        for e in core.process_entities:
            if e not in core.learning:
                acts[:, e] = core.scripted_policy(view(world), e, None)
        ent = world.ent.copy()
        for e in core.process_entities:
            rows = core.owned_rows(e)
            ent[:, rows] = core.step_entities(
                world.ent[:, rows], rows, np.repeat(acts[:, [e]], len(rows), axis=1), view(world)
            )
        j = core.judge(world, world.advanced(ent), acts)
        obs = np.stack([core.observe(view(j.world), e) for e in core.learning], axis=1)
        out.append((obs[0], j.rewards[0, core.learning], bool(j.terminated[0]), bool(j.truncated[0])))
        world = j.world
        if j.terminated[0] or j.truncated[0]:
            episode += 1
            world = core.reset(SEED, [0], [episode])
    return out


@pytest.mark.parametrize(
    "kw",
    [
        {"n_blue": 2, "n_red": 2, "max_steps": 150},
        {
            "n_blue": 2,
            "n_red": 3,
            "red_policy": "random",
            "range_noise_std": 0.3,
            "bearing_noise_std_deg": 2.0,
            "sensor_delay": 2,
            "max_steps": 150,
        },
    ],
)
def test_parallel_env_make_vec_and_sharded_loop_agree(kw):
    rng = np.random.default_rng(1)
    env = sim.make("dogfight_v0", **kw)
    venv = sim.make_vec("dogfight_v0", num_worlds=3, **kw)
    n = len(env.possible_agents)
    actions = [rng.uniform(-1, 1, (1, n, 3)).astype(np.float32) for _ in range(330)]
    sharded = _sharded(kw, actions)
    env.reset(seed=SEED)
    venv.reset(seed=SEED)
    vacts = np.zeros((3, n, 3), dtype=np.float32)
    ends = 0
    for t, a in enumerate(actions):
        live = list(env.agents)
        obs, rew, term, trunc, _ = env.step({k: a[0, i] for i, k in enumerate(env.possible_agents) if k in live})
        vacts[0] = a[0]
        vobs, vrew, vterm, vtrunc, info = venv.step(vacts)
        s_obs, s_rew, s_term, s_trunc = sharded[t]
        for i, k in enumerate(env.possible_agents):
            if k in live:
                assert _equal(obs[k], s_obs[i]) and _equal(rew[k], s_rew[i]), (t, k)
        assert _equal(info["final_obs"][0], s_obs) and _equal(vrew[0], s_rew), t
        assert s_term == bool(vterm[0]) and s_trunc == bool(vtrunc[0]), t
        if not env.agents:
            ends += 1
            assert s_term or s_trunc
            env.reset()
    assert ends >= 1


def test_w_worlds_equal_w_single_envs():
    W, kw = 4, {"n_blue": 3, "n_red": 3, "max_steps": 120, "range_noise_std": 0.2}
    venv = sim.make_vec("dogfight_v0", num_worlds=W, **kw)
    envs = [sim.make("dogfight_v0", world_index=w, **kw) for w in range(W)]
    obs = venv.reset(seed=SEED)
    singles = [e.reset(seed=SEED)[0] for e in envs]
    rng = np.random.default_rng(2)
    for _ in range(260):
        acts = rng.uniform(-1, 1, (W, 3, 3)).astype(np.float32)
        for w, e in enumerate(envs):
            for i, a in enumerate(e.possible_agents):
                if a in singles[w]:
                    assert _equal(singles[w][a], obs[w, i])
        obs, rew, term, trunc, info = venv.step(acts)
        for w, e in enumerate(envs):
            live = list(e.agents)
            o, r, *_ = e.step({a: acts[w, i] for i, a in enumerate(e.possible_agents) if a in live})
            for i, a in enumerate(e.possible_agents):
                if a in live:
                    assert _equal(o[a], info["final_obs"][w, i]) and _equal(r[a], rew[w, i])
            if not e.agents:
                o, _ = e.reset()
            singles[w] = o


def test_same_seed_same_rollout():
    a, b = play("easy", "random", W=4, seed=3), play("easy", "random", W=4, seed=3)
    assert all(_equal(a[k], b[k]) for k in a)
    c = play("easy", "random", W=4, seed=4)
    assert not all(_equal(a[k], c[k]) for k in a)


# -- weapon, missiles, health ------------------------------------------------------------------


def _duel(**kw):
    return sim.make_core("dogfight_v0", n_blue=1, n_red=1, red_agents=True, **kw)


def test_missile_fired_at_a_target_hits_it():
    core = _duel()
    world = build(core, {0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0)}, t=0)  # red flies away at v_min
    fire, coast = joint(core, blue_0=(-1, 0, 1), red_0=(-1, 0, -1)), joint(core, blue_0=(-1, 0, -1), red_0=(-1, 0, -1))
    js = run(core, world, lambda k: fire if k == 0 else coast, 14)
    assert js[0].world.ent[0, 0, FIRED] == 2.0 and js[0].info["shot"][0, 0] == 1.0  # the shot, tick 1
    m = core._slots[0, 0]
    assert js[0].world.ent[0, m, ALIVE] == 0.0 and js[1].world.ent[0, m, ALIVE] == 1.0  # in flight one tick later
    hit_ticks = [k for k, j in enumerate(js) if j.info["hit"][0, 0] > 0]
    # 5.3 u to close at 7 u/s from tick 2, less the hit radius: the hit lands at tick 9 or 10.
    assert len(hit_ticks) == 1 and 7 <= hit_ticks[0] + 1 <= 11, hit_ticks
    j = js[hit_ticks[0]]
    assert j.info["r_hit"][0, 0] == pytest.approx(1.2) and j.info["kill"][0, 0] == 0.0
    assert j.world.ent[0, 1, HEALTH] == pytest.approx(0.5) and j.world.ent[0, m, ALIVE] == 0.0
    assert j.world.ent[0, 0, HITS] == 1.0 and j.world.ent[0, 0, SHOTS] == 1.0


def test_fast_missile_cannot_jump_through_its_target():
    core = _duel()
    prev = with_missile(core, build(core, {0: (-10.0, 0.0, 0.0), 1: (5.0, 0.3, _PI_2)}, t=4), 0, 0, 1, 4.6, 0.0, 0.0)
    now = with_missile(core, build(core, {0: (-9.9, 0.0, 0.0), 1: (5.0, 0.4, _PI_2)}, t=5), 0, 0, 1, 5.4, 0.0, 0.0)
    j = core.judge(prev, now, joint(core))
    assert j.info["hit"][0, 0] == 1.0  # neither end is within 0.5 u, the path between is


def test_missile_out_of_reach_expires_with_miss_and_evasion():
    core = _duel(missile_life_s=0.5)
    world = build(core, {0: (0.0, 0.0, 0.0), 1: (9.0, 0.0, 0.0, 3.0)}, t=0)  # flees at v_max: 3.5 u closed in 0.5 s
    fire, coast = joint(core, blue_0=(-1, 0, 1), red_0=(1, 0, -1)), joint(core, blue_0=(-1, 0, -1), red_0=(1, 0, -1))
    js = run(core, world, lambda k: fire if k == 0 else coast, 10)
    m = core._slots[0, 0]
    flying = [bool(j.world.ent[0, m, ALIVE]) for j in js]
    assert flying == [False, True, True, True, True, False, False, False, False, False]  # life 5 ticks: gone at tick 6
    j = js[5]
    assert j.info["hit"][0, 0] == 0 and j.info["r_wasted_shot"][0, 0] == pytest.approx(-0.15)
    assert j.info["r_evasion"][0, 1] == pytest.approx(0.1) and j.info["evaded"][0, 1] == 1.0
    assert sum(float(j.info["hit"][0, 0]) for j in js) == 0 and js[-1].world.ent[0, 1, HEALTH] == 1.0


def test_seeker_acquires_less_often_off_the_nose():
    """At launch the seeker acquires with probability 2^-(θ/θ½)², θ off the missile's nose; a dud flies straight."""
    W = 400
    core = _duel()
    fire = joint(core, W, blue_0=(-1, 0, 1), red_0=(-1, 0, -1))
    coast = joint(core, W, blue_0=(-1, 0, -1), red_0=(-1, 0, -1))
    m = core._slots[0, 0]
    for deg in (0.0, 10.0, 20.0, 35.0):
        th = np.deg2rad(deg)
        world = build(core, {0: (0.0, 0.0, 0.0), 1: (6.0 * np.cos(th), 6.0 * np.sin(th), th)}, t=0, W=W)
        js = run(core, world, lambda k: fire if k == 0 else coast, 3)
        row = js[1].world.ent[:, m]  # in flight since the tick after the shot
        assert np.all(row[:, ALIVE] == 1.0)
        off = row[:, df.OFF_BORESIGHT]  # measured from the launcher's position and heading a tick on
        assert np.allclose(off, off[0]) and abs(off[0] - th) < 0.02, (deg, off[0])
        p = np.exp2(-((off[0] / np.deg2rad(15.0)) ** 2))
        dud = row[:, df.DUD]
        if deg == 0.0:
            assert np.all(dud == 0.0)  # dead ahead: always acquired
        assert abs(dud.mean() - (1 - p)) <= 4 * np.sqrt(p * (1 - p) / W) + 1e-9, (deg, dud.mean(), 1 - p)
        guided = js[2].world.ent[:, m, df.OMEGA]
        assert np.all(guided[dud == 1.0] == 0.0) and (deg == 0.0 or np.all(guided[dud == 0.0] != 0.0))
        # The same seed draws the same duds; a different tick draws others.
        again = run(core, world, lambda k: fire if k == 0 else coast, 2)[1].world.ent[:, m, df.DUD]
        assert _equal(again, dud)
    wide = sim.make_core("dogfight_v0", n_blue=1, n_red=1, red_agents=True, seeker_half_angle_deg=180.0)
    assert wide._seeker_half == pytest.approx(np.pi)


@pytest.mark.parametrize(
    "pos, launches",
    [
        ((1.5, 0.0), False),
        ((2.5, 0.0), True),
        ((9.5, 0.0), True),
        ((10.5, 0.0), False),
        ((8 * np.cos(0.5), 8 * np.sin(0.5)), True),
        ((8 * np.cos(1.0), 8 * np.sin(1.0)), False),
    ],
)
def test_launch_only_inside_min_max_range_and_cone(pos, launches):
    core = _duel()
    world = build(core, {0: (0.0, 0.0, 0.0), 1: (pos[0], pos[1], 0.0)}, t=0)
    j = core.tick(world, joint(core, blue_0=(0, 0, 1)))
    assert j.world.ent[0, 0, FIRED] == (2.0 if launches else 1.0)
    assert j.info["shot"][0, 0] == 1.0
    assert j.info["r_wasted_shot"][0, 0] == pytest.approx(0.0 if launches else -0.15)


def test_cooldown_spaces_the_shots():
    core = _duel()  # cooldown 2 s = 20 ticks
    world = build(core, {0: (0.0, 0.0, 0.0), 1: (0.0, 15.0, 0.0)}, t=0)  # nothing to lock: every shot is wasted
    js = run(core, world, lambda k: joint(core, blue_0=(-1, 0.3, 1)), 50)
    shots = [k for k, j in enumerate(js) if j.info["shot"][0, 0] > 0]
    assert shots == [0, 20, 40]
    o = core.observe(js[9].world, 0)[0]
    assert o[7] == pytest.approx(0.5)  # readiness halfway through the cooldown


def test_no_free_slot_no_shot():
    core = _duel(missiles_per_fighter=1, cooldown_s=0.2, missile_life_s=3.0)
    world = build(core, {0: (0.0, 0.0, 0.0), 1: (9.0, 0.0, 0.0, 3.0)}, t=0)
    js = run(core, world, lambda k: joint(core, blue_0=(-1, 0, 1), red_0=(1, 0, -1)), 12)
    shots = [k for k, j in enumerate(js) if j.info["shot"][0, 0] > 0]
    assert shots[0] == 0 and all(k > 10 for k in shots[1:])  # the one slot is busy while its missile flies


def test_two_hits_kill_and_the_dead_leave_the_agents():
    env = sim.make("dogfight_v0", n_blue=1, n_red=2, red_agents=True)
    env.reset(seed=0)
    core = env.core
    env.world = build(core, {0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0, 1.0, 0.5), 2: (-15.0, -15.0, np.pi)}, t=0)
    died_at = None
    for k in range(20):
        obs, rew, term, trunc, infos = env.step(
            {a: np.array([-1, 0, 1 if (k == 0 and a == "blue_0") else -1], np.float32) for a in env.agents}
        )
        if "red_0" not in env.agents and died_at is None:
            died_at = k
            assert term["red_0"] and not term["blue_0"] and infos["red_0"]["died"] == 1.0
            assert infos["blue_0"]["kill"] == 1.0 and rew["blue_0"] >= 1.2 + 3.0 - 0.1
    assert died_at is not None and env.agents == ["blue_0", "red_1"]
    w = env.world
    assert w.ent[0, 1, ALIVE] == 0.0 and w.ent[0, 1, V] == 0.0 and w.ent[0, 0, KILLS] == 1.0
    x = w.ent[0, 1, X]
    env.step({a: np.array([0, 0, -1], np.float32) for a in env.agents})
    assert env.world.ent[0, 1, X] == x  # the dead stay put
    # blue_0 now senses red_1 only: its nearest-hostile slot is red_1, the second slot is zeros.
    o = core.observe(env.world, 0)[0]
    assert o[8] == 1.0 and np.all(o[15:22] == 0.0)
    assert np.all(core.observe(env.world, 1)[0] == 0.0)  # a dead fighter observes nothing


def test_collision_destroys_both():
    core = _duel()
    now = build(core, {0: (0.0, 0.0, 0.0), 1: (0.3, 0.0, np.pi)})
    j = core.judge(now, now, joint(core))
    assert j.info["died"][0].tolist()[:2] == [1.0, 1.0] and j.terminated[0] and j.outcome["winner"][0] == 0.0
    assert j.outcome["collisions"][0] == 1.0


# -- sensor model ------------------------------------------------------------------------------


def _hostile_block(core, obs, k=0):
    return obs[..., 8 + 7 * k : 15 + 7 * k]


def test_hostiles_out_of_range_or_fov_are_zeros():
    core = _duel(detection_range=10.0, fov_deg=120.0)
    near_front = build(core, {0: (0.0, 0.0, 0.0), 1: (8.0, 1.0, 0.0)})
    far_front = build(core, {0: (0.0, 0.0, 0.0), 1: (12.0, 0.0, 0.0)})
    near_behind = build(core, {0: (0.0, 0.0, 0.0), 1: (-5.0, 1.0, 0.0)})
    near_side = build(core, {0: (0.0, 0.0, 0.0), 1: (2.0, 5.0, 0.0)})  # 68° off the nose: outside ±60°
    assert _hostile_block(core, core.observe(near_front, 0)[0])[0] == 1.0
    for w in (far_front, near_behind, near_side):
        assert np.all(_hostile_block(core, core.observe(w, 0)[0]) == 0.0)
    # The default sensor sees the whole arena all around.
    full = _duel()
    assert (
        _hostile_block(full, full.observe(build(full, {0: (-19.0, -19.0, 0.0), 1: (19.0, 19.0, 0.0)}), 0)[0])[0] == 1.0
    )


def test_incoming_missile_and_teammates_blocks():
    core = sim.make_core("dogfight_v0", n_blue=2, n_red=1, red_agents=True)
    w = with_missile(
        core, build(core, {0: (0.0, 0.0, 0.0), 1: (0.0, 3.0, 0.0), 2: (10.0, 0.0, np.pi)}), 2, 0, 0, 4.0, 0.0, np.pi
    )
    o = core.observe(w, 0)[0]
    m = o[29:35]
    assert m[0] == 1.0 and m[1] == pytest.approx(4.0 / 16.0, abs=1e-6)
    assert m[2] == pytest.approx((8.0 + 1.0) / 11.0, abs=1e-6) and np.all(m[3:] == 0.0)  # closing: 8 + own 1 u/s
    t = o[35:41]
    assert t[0] == 1.0 and t[2] == pytest.approx(3.0 / core.diag, abs=1e-6) and np.all(t[3:] == 0.0)
    assert np.all(core.observe(w, 1)[0][29:35] == 0.0)  # the missile is locked on blue_0, not blue_1


def test_delay_shows_the_state_k_ticks_old():
    core = _duel(sensor_delay=3)
    world = build(core, {0: (-10.0, 0.0, 0.0), 1: (0.0, -10.0, _PI_2, 3.0)}, t=0)
    reds = [world.ent[0, 1, Y]]
    for k in range(8):
        j = core.tick(world, joint(core, blue_0=(0, 0, -1), red_0=(1, 0, -1)))
        world = j.world
        reds.append(world.ent[0, 1, Y])
        o = core.observe(world, 0)[0]
        seen_dy = _hostile_block(core, o)[2] * core.diag
        want = reds[max(len(reds) - 1 - 3, 0)] - world.ent[0, 0, Y]
        assert seen_dy == pytest.approx(want, abs=1e-4), k


def test_noise_statistics_and_reproducibility():
    sr, sb = 0.5, np.deg2rad(3.0)
    core = _duel(range_noise_std=sr, bearing_noise_std_deg=3.0)
    W = 4000
    world = build(core, {0: (0.0, 0.0, 0.0), 1: (8.0, 0.0, 0.0)}, W=W)
    h = _hostile_block(core, core.observe_many(world, [0])[:, 0]).astype(np.float64)
    rng = np.hypot(h[:, 1], h[:, 2]) * core.diag - 8.0
    brg = np.arctan2(h[:, 3], h[:, 4])
    for err, sigma in ((rng, sr), (brg, sb)):
        assert abs(err.mean()) < 3 * sigma / np.sqrt(W)
        assert abs(err.std() - sigma) < 3 * sigma / np.sqrt(2 * W)
    # Identical for one world alone and at another tick a fresh draw.
    one = core.observe(world.take([17]), 0)[0]
    assert _equal(one, core.observe_many(world, [0])[17, 0])
    later = world.replace(t=world.t + 1)
    assert not _equal(core.observe(later.take([17]), 0)[0], one)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**40), t=st.integers(0, 10**6), obs=st.integers(0, 30))
def test_sensor_normals_are_counter_based(seed, t, obs):
    keys = sim.rng.world_keys(seed, np.arange(3), np.zeros(3, dtype=np.int64))
    a = sensors.normals(sensors.noise_keys(keys, np.full(3, t), [obs, obs + 1]), 4)
    b = sensors.normals(sensors.noise_keys(keys[1:2], np.full(1, t), [obs + 1]), 4)
    assert _equal(a[0][1:2, 1:2], b[0]) and _equal(a[1][1:2, 1:2], b[1])
    assert np.all(np.isfinite(a[0])) and not _equal(a[0][:, 0], a[0][:, 1])


# -- rewards -----------------------------------------------------------------------------------


def _judge(core, fighters, *, prev=None, t=1, missiles=()):
    now = build(core, fighters, t=t)
    prev = build(core, prev or fighters, t=t - 1)
    for shooter, slot, target, x, y, psi, px, py in missiles:
        now = with_missile(core, now, shooter, slot, target, x, y, psi)
        prev = with_missile(core, prev, shooter, slot, target, px, py, psi)
    return core.judge(prev, now, joint(core))


def _r(j, term, e):
    return float(j.info[f"r_{term}"][0, e])


def test_dense_terms_by_hand():
    core = _duel()
    j = _judge(core, {0: (0.0, 0.0, 0.0), 1: (9.0, 0.0, np.pi)})
    assert _r(j, "step", 0) == pytest.approx(-0.001) and _r(j, "step", 1) == pytest.approx(-0.001)
    assert _r(j, "alignment", 0) == pytest.approx(0.02) and _r(j, "alignment", 1) == pytest.approx(0.02)
    assert _r(j, "standoff", 0) == pytest.approx(-0.02 * 0.25)
    j = _judge(core, {0: (0.0, 0.0, _PI_2), 1: (6.0, 0.0, 0.0)})
    assert _r(j, "alignment", 0) == pytest.approx(0.0, abs=1e-12) and _r(j, "standoff", 0) == 0.0
    assert _r(j, "alignment", 1) == 0.0  # red points away
    j = _judge(core, {0: (-19.0, 0.0, 0.0), 1: (19.0, 0.0, 0.0)})
    assert _r(j, "standoff", 0) == pytest.approx(-0.02 * 4.0)  # capped
    j = _judge(core, {0: (-20.0, 3.0, 0.0), 1: (5.0, 0.0, 0.0)})
    assert _r(j, "out_of_bounds", 0) == -1.0 and _r(j, "out_of_bounds", 1) == 0.0
    total = sum(_r(j, k, 0) for k in REWARD_TERMS)
    assert j.rewards[0, 0] == pytest.approx(total)


def test_team_terms_by_hand():
    core = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
    fighters = {0: (0.0, 0.0, 0.0), 1: (0.0, 1.0, 0.0), 2: (0.0, -4.0, 0.0), 3: (8.0, 0.0, 0.0), 4: (-15.0, 15.0, 0.0)}
    j = _judge(core, fighters)
    # All three blues lock red_0 (nearest their nose, in range): N = 3.
    for e in (0, 1, 2):
        assert _r(j, "focus_fire", e) == pytest.approx(0.003 * 2) and _r(j, "target_share", e) == pytest.approx(0.0015)
    assert _r(j, "focus_fire", 3) == 0.0
    # blue_0 and blue_1 are 1 u apart (< 1.6): -0.002 * 1.6 * 0.6 each; blue_2 is clear.
    assert _r(j, "spread", 0) == pytest.approx(-0.002 * 1.6 * 0.6) and _r(j, "spread", 1) == _r(j, "spread", 0)
    assert _r(j, "spread", 2) == 0.0
    fighters[2] = (0.0, -4.0, np.pi)  # blue_2 turns away: N = 2
    j = _judge(core, fighters)
    assert (
        _r(j, "focus_fire", 0) == pytest.approx(0.003)
        and _r(j, "target_share", 0) == 0.0
        and _r(j, "focus_fire", 2) == 0.0
    )


def test_team_terms_are_withheld_from_a_fighter_cut_off_from_its_team():
    """`judge(..., cut_off=)` zeroes focus fire, target share and spread of exactly the fighters
    marked, in the rewards and in the info columns; every other term and fighter is untouched."""
    fighters = {0: (0.0, 0.0, 0.0), 1: (0.0, 1.0, 0.0), 2: (0.0, -4.0, 0.0), 3: (8.0, 0.0, 0.0), 4: (-15.0, 15.0, 0.0)}
    core = sim.make_core("dogfight_v0", n_blue=3, n_red=2)
    now, prev = build(core, fighters, t=1, W=2), build(core, fighters, t=0, W=2)
    linked = core.judge(prev, now, joint(core, W=2))
    for e in (0, 1, 2):  # the scene gives every blue team terms (as in test_team_terms_by_hand)
        assert linked.info["r_focus_fire"][0, e] > 0.0 and linked.info["r_target_share"][0, e] > 0.0
    assert linked.info["r_spread"][0, 1] < 0.0
    cut = np.zeros((2, core.n_entities), dtype=bool)
    cut[0, 1] = cut[1, 0] = True  # blue_1 in world 0, blue_0 in world 1
    j = core.judge(prev, now, joint(core, W=2), cut_off=cut)
    team = [f"r_{k}" for k in df.TEAM_TERMS]
    for k in core.info_keys:
        want = np.where(cut, 0.0, linked.info[k]) if k in team else linked.info[k]
        assert _equal(j.info[k], want), k
    withheld = sum(linked.info[k] for k in team)
    np.testing.assert_allclose(j.rewards, linked.rewards - np.where(cut, withheld, 0.0), atol=1e-15)
    assert j.rewards[0, 1] != linked.rewards[0, 1] and j.rewards[1, 0] != linked.rewards[1, 0]
    assert _equal(j.world.ent, linked.world.ent) and _equal(j.terminated, linked.terminated)
    # No one cut off is every link up, bit for bit; and a mask of the wrong shape is refused.
    none_cut = core.judge(prev, now, joint(core, W=2), cut_off=np.zeros_like(cut))
    assert _equal(none_cut.rewards, linked.rewards) and _equal(none_cut.info_array, linked.info_array)
    with pytest.raises(ValueError, match="cut_off"):
        core.judge(prev, now, joint(core, W=2), cut_off=cut[:, :5])


def test_team_rewards_need_link_false_gives_the_team_terms_anyway():
    fighters = {0: (0.0, 0.0, 0.0), 1: (0.0, 1.0, 0.0), 2: (8.0, 0.0, 0.0)}
    on = sim.make_core("dogfight_v0", n_blue=2, n_red=1)
    off = sim.make_core("dogfight_v0", n_blue=2, n_red=1, team_rewards_need_link=False)
    assert on.team_link_rewards and not off.team_link_rewards
    assert not sim.make_core("avoid_v0").team_link_rewards  # nobody else reads a mask
    cut = np.ones((1, on.n_entities), dtype=bool)
    gated = on.judge(build(on, fighters, t=0), build(on, fighters), joint(on), cut)
    given = off.judge(build(off, fighters, t=0), build(off, fighters), joint(off), cut)
    assert _r(given, "focus_fire", 0) > 0.0 and _r(given, "spread", 0) < 0.0
    assert _r(gated, "focus_fire", 0) == 0.0 and _r(gated, "spread", 0) == 0.0
    assert _equal(given.rewards, _judge(off, fighters).rewards)


def test_hit_kill_and_survival_by_hand():
    core = _duel()
    fighters = {0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0, 1.0, 0.5)}
    j = _judge(core, fighters, missiles=[(0, 0, 1, 6.1, 0.0, 0.0, 5.3, 0.0)])
    assert _r(j, "hit", 0) == pytest.approx(1.2) and _r(j, "kill", 0) == pytest.approx(3.0)
    assert j.terminated[0] and j.outcome["winner"][0] == 1.0
    assert _r(j, "survival", 0) == pytest.approx(0.5) and _r(j, "survival", 1) == 0.0
    assert j.outcome["blue_kills"][0] == 1.0 and j.outcome["red_survivors"][0] == 0.0


@pytest.mark.parametrize("term", REWARD_TERMS)
def test_each_term_switches_off(term):
    kw = {f"rew_{term}": 0.0}
    scenes = {  # a state where the term is not zero
        "hit": ({0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0)}, [(0, 0, 1, 6.1, 0.0, 0.0, 5.3, 0.0)]),
        "kill": ({0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0, 1.0, 0.5)}, [(0, 0, 1, 6.1, 0.0, 0.0, 5.3, 0.0)]),
        "survival": ({0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0, 1.0, 0.5)}, [(0, 0, 1, 6.1, 0.0, 0.0, 5.3, 0.0)]),
        "wasted_shot": ({0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0)}, "expire"),
        "evasion": ({0: (0.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0)}, "expire"),
        "out_of_bounds": ({0: (-20.0, 0.0, 0.0), 1: (6.0, 0.0, 0.0)}, []),
        "collision": ({0: (0.0, 0.0, 0.0), 1: (0.2, 0.0, 0.0)}, []),
    }
    fighters, missiles = scenes.get(term, ({0: (0.0, 0.0, 0.0), 1: (9.0, 0.0, np.pi)}, []))
    if term in ("focus_fire", "target_share", "spread"):
        core_on = sim.make_core("dogfight_v0", n_blue=3, n_red=1, rew_collision=0.0)
        core_off = sim.make_core("dogfight_v0", n_blue=3, n_red=1, **kw)
        fighters = {0: (0.0, 0.0, 0.0), 1: (0.0, 1.0, 0.0), 2: (0.0, -1.0, 0.0), 3: (8.0, 0.0, 0.0)}
    else:
        extra = {"rew_collision": -1.0} if term == "collision" else {}
        core_on, core_off = _duel(**extra), _duel(**{**extra, **kw})
    res = []
    for core in (core_on, core_off):
        if missiles == "expire":
            now = with_missile(core, build(core, fighters), 0, 0, 1, 2.0, 5.0, _PI_2, flight=core._life_ticks)
            prev = with_missile(core, build(core, fighters, t=0), 0, 0, 1, 2.0, 4.2, _PI_2)
            res.append(core.judge(prev, now, joint(core)))
        else:
            res.append(_judge(core, fighters, missiles=missiles))
    on, off = res
    assert np.any(on.info[f"r_{term}"] != 0.0)
    assert np.all(off.info[f"r_{term}"] == 0.0)
    np.testing.assert_allclose(off.rewards, on.rewards - on.info[f"r_{term}"], atol=1e-12)


# -- opponents and outcomes --------------------------------------------------------------------


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_rule_based_beats_random(level):
    out = play(level, "random", W=20, seed=5)
    assert np.mean(out["winner"] == 1.0) >= 0.8, out["winner"]
    out = play("random", level, W=20, seed=6)  # and from the other side
    assert np.mean(out["winner"] == -1.0) >= 0.8, out["winner"]


# Issue 13 item 3: random < easy < medium < hard. The full table is docs/results/dogfight/roundrobin.md
# (200 episodes per side, seed 0); this checks the order on another seed, 60 episodes per side.
@pytest.mark.slow
@pytest.mark.parametrize(
    "weak, strong",
    [
        ("easy", "medium"),
        ("medium", "hard"),
        ("easy", "hard"),
        ("random", "easy"),
        ("random", "medium"),
        ("random", "hard"),
    ],
)
def test_scripted_levels_are_ordered_by_strength(weak, strong):
    W = 60
    a, b = play(strong, weak, W=W, seed=11), play(weak, strong, W=W, seed=12)
    wins = int(np.sum(a["winner"] == 1.0) + np.sum(b["winner"] == -1.0))
    losses = int(np.sum(a["winner"] == -1.0) + np.sum(b["winner"] == 1.0))
    margin = 0.9 if weak == "random" else 0.1  # of the 2W games: random loses nearly all
    assert wins - losses >= margin * 2 * W, (strong, weak, wins, losses)


def test_outcome_columns_are_consistent():
    out = play("medium", "easy", W=12, seed=2, n_blue=3, n_red=4)
    core = sim.make_core("dogfight_v0")
    assert set(out) == set(core.outcome_keys)
    for team, foes, own in (("blue", 4, 3), ("red", 3, 4)):
        shots, hits = out[f"{team}_shots"], out[f"{team}_hits"]
        assert np.all(hits <= shots) and np.all(out[f"{team}_kills"] <= foes)
        ok = shots > 0
        np.testing.assert_allclose(out[f"{team}_accuracy"][ok], hits[ok] / shots[ok])
        assert np.all(np.isnan(out[f"{team}_accuracy"][~ok]))
        assert np.all((0 <= out[f"{team}_survivors"]) & (out[f"{team}_survivors"] <= own))
    win = out["winner"]
    assert np.all((win == 1.0) <= ((out["red_survivors"] == 0) & (out["blue_survivors"] > 0)))
    assert np.all((win == -1.0) <= ((out["blue_survivors"] == 0) & (out["red_survivors"] > 0)))
    assert np.all((out["timeout"] == 1.0) <= (win == 0.0))
    assert np.all(out["duration"] > 0) and np.all(out["duration"] <= 60.0) and np.all(out["collisions"] >= 0)


def test_timeout_is_a_draw():
    core = _duel(max_steps=5)
    world = build(core, {0: (-15.0, 0.0, np.pi), 1: (15.0, 0.0, 0.0)}, t=0)
    js = run(core, world, lambda k: joint(core), 5)
    assert not any(j.terminated[0] or j.truncated[0] for j in js[:4])
    assert js[4].truncated[0] and not js[4].terminated[0] and js[4].outcome["winner"][0] == 0.0
    assert js[4].outcome["timeout"][0] == 1.0 and js[4].outcome["duration"][0] == pytest.approx(0.5)
    assert js[4].info["r_survival"][0, :2].tolist() == [0.5, 0.5]


def test_scripted_policy_reads_only_the_view():
    core = sim.make_core("dogfight_v0", n_blue=1, n_red=1, red_policy="hard")
    w = build(core, {0: (5.0, 0.0, 0.0), 1: (0.0, 0.0, 0.0)})
    a = core.scripted_policy(w, 1)
    assert a[0, 2] == 1.0 and abs(a[0, 1]) < 1e-6  # target dead ahead in range: fire, hold the heading
    hidden = w.replace(active=np.array([[False] + [True] * (core.n_entities - 1)]))
    b = core.scripted_policy(hidden, 1)
    assert b[0, 2] == -1.0  # blue_0 not in the view: nothing to shoot at
    assert np.all(core.scripted_policy(w, 3) == 0.0)  # a missile slot has no controller


def test_dead_fighter_is_zeros_in_the_state_and_the_snapshot_knows():
    core = _duel()
    w = build(core, {0: (0.0, 0.0, 0.0)})
    s = core.global_state(w, 0)
    assert np.all(s[0, 9:18] == 0.0) and s[0, 8] == 1.0
    assert core.snapshot(w)["alive"].tolist()[:2] == [True, False]
    assert core.render_info(w, 0)["arena"].tolist() == [-20.0, -20.0, 20.0, 20.0]
