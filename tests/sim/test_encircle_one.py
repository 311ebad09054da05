"""encircle_v0's one-world fast path (`fedmarl.sim.scenarios.encircle_one`) equals the general path bit for bit.

Three references: the same ParallelEnv with the fast path switched off (the lane-generic pure
functions on Python scalars), and the W-world array path (`core.tick` on two copies of the
world, ArrayLanes). Random actions (out of range, ±0, ±inf included), several team sizes,
entities leaving and rejoining (the env then falls back and comes back), across resets.
"""

from __future__ import annotations

import numpy as np
import pytest
from fedmarl.sim.scenarios.encircle_one import EncircleOneWorld
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import sim

# inf + -inf in the env's one-reduction NaN check warns; the check then looks closer (no NaN).
pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered in reduce:RuntimeWarning")


def _bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def _same_obs(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes() for k in a)


def _same_floats(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(type(a[k]) is type(b[k]) and _bits(a[k]) == _bits(b[k]) for k in a)


def _same_infos(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(_same_floats(a[k], b[k]) for k in a)


def _pair(**kw):
    fast, ref = sim.make("encircle_v0", **kw), sim.make("encircle_v0", **kw)
    assert isinstance(fast._fast, EncircleOneWorld)
    ref._fast = None  # the general path
    return fast, ref


def _actions(rng, agents, special: bool):
    acts = {}
    for a in agents:
        u = rng.uniform(-1.3, 1.3, 2)
        if special and rng.random() < 0.2:
            u[rng.integers(2)] = rng.choice([np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0])
        acts[a] = u.astype(np.float32)
    return acts


def _array_tick(core, world, full):
    """The W-world array path (ArrayLanes) on two copies of `world`: its Judgement."""
    w2 = world.take([0, 0])
    full2 = np.repeat(full, 2, axis=0)
    for e in core.scripted:
        full2[:, e] = core.scripted_policy(w2, e, None)
    j = core.tick(w2, full2)
    return j


def _run(fast, ref, seed, steps, rng, toggles=(), special=True, array_check=False):
    """Step both envs side by side; `toggles` is {step: (entity name, flag)}; returns fast-path steps."""
    o1, i1 = fast.reset(seed=seed)
    o2, i2 = ref.reset(seed=seed)
    assert _same_obs(o1, o2) and _same_infos(i1, i2)
    core, used = fast.core, 0
    toggles = dict(toggles)
    for t in range(steps):
        if t in toggles:
            name, flag = toggles[t]
            fast.set_active(name, flag)
            ref.set_active(name, flag)
        if not fast.agents:
            assert not ref.agents
            o1, i1 = fast.reset()
            o2, i2 = ref.reset()
            assert _same_obs(o1, o2) and _same_infos(i1, i2)
            continue
        acts = _actions(rng, fast.agents, special)
        before = fast.world
        used += fast.world.all_active and len(fast.agents) == len(fast.possible_agents)
        r1, r2 = fast.step(acts), ref.step(acts)
        for a, b in zip(r1[:3], r2[:3]):
            assert _same_obs(a, b) if a is r1[0] else _same_floats(a, b)
        assert r1[3] == r2[3] and r1[4] == r2[4]
        assert all(type(v) is bool for v in (*r1[2].values(), *r1[3].values()))
        assert _same_infos(r1[4], r2[4])
        assert fast.agents == ref.agents
        assert fast.world.ent.tobytes() == ref.world.ent.tobytes() and (fast.world.t == ref.world.t).all()
        if array_check:
            full = np.zeros((1, core.n_entities, core.act_dim), dtype=np.float32)
            for a, u in acts.items():
                full[0, core.entity_index(a)] = u
            j = _array_tick(core, before, full)
            assert fast.world.ent.tobytes() == j.world.ent[:1].tobytes()
            idx = [core.entity_index(a) for a in r1[1]]
            assert _bits(list(r1[1].values())) == _bits(j.rewards[0, idx])
            for a, e in zip(r1[1], idx):
                assert _bits(list(r1[4][a].values())) == _bits(j.info_array[:, 0, e])
            for g in {id(fast.observation_space(a)): a for a in r1[0]}.values():
                es = [e for a, e in zip(r1[0], idx) if fast.observation_space(a) is fast.observation_space(g)]
                want = core.observe_many(j.world, es)[0]
                got = np.stack([r1[0][core.entities[e]] for e in es])
                assert got.tobytes() == want.tobytes()
    return used


@pytest.mark.parametrize(
    "n,m,frame,more",
    [
        (2, 1, "world", {}),
        (3, 1, "world", {}),
        (4, 2, "world", {}),
        (3, 1, "asset", {}),
        (3, 1, "world", {"collision_ends": False}),
        (3, 1, "world", {"obs_range": 10.0}),
        (2, 1, "asset", {"obs_range": 10.0}),
    ],
)
def test_long_rollout_equals_general_and_array_paths(n, m, frame, more):
    fast, ref = _pair(n_defenders=n, n_intruders=m, own_frame=frame, **more)
    rng = np.random.default_rng(n * 10 + m)
    # A defender leaves mid-episode and rejoins; later the intruder leaves for a while.
    toggles = {
        200: ("defender_1", False),
        260: ("defender_1", True),
        700: (f"intruder_{m - 1}", False),
        760: (f"intruder_{m - 1}", True),
    }
    used = _run(fast, ref, seed=n + m, steps=1200, rng=rng, toggles=toggles, array_check=True)
    assert used > 900  # the fast path really ran (and the fallback too, while someone was away)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 4),
    m=st.integers(1, 2),
    seed=st.integers(0, 2**31),
    as_agents=st.booleans(),
    policy=st.sampled_from(["apf", "random"]),
    leave=st.one_of(st.none(), st.tuples(st.integers(0, 5), st.integers(0, 60), st.integers(1, 40))),
)
def test_fast_path_equals_general_path(n, m, seed, as_agents, policy, leave):
    fast, ref = _pair(n_defenders=n, n_intruders=m, intruders_as_agents=as_agents, intruder_policy=policy)
    toggles = {}
    if leave is not None:
        e, start, length = leave
        name = fast.core.entities[e % (n + m)]
        toggles = {start: (name, False), start + length: (name, True)}
    _run(fast, ref, seed=seed, steps=120, rng=np.random.default_rng(seed), toggles=toggles)


def test_stepper_is_off_with_observation_slots():
    env = sim.make("encircle_v0", n_defenders=3, obs_teammates=3)
    assert env._fast is None
    env.reset(seed=0)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})  # the general path still works


def test_set_active_on_the_fast_path_world_is_seen():
    """An entity leaving between fast steps switches the next step to the general path."""
    fast, ref = _pair()
    _run(fast, ref, seed=3, steps=5, rng=np.random.default_rng(0), special=False)
    for env in (fast, ref):
        env.set_active("intruder_0", False)
    acts = {a: np.full(2, 0.5, np.float32) for a in fast.agents}
    a, b = fast.step(acts), ref.step(acts)
    assert _same_obs(a[0], b[0]) and _same_floats(a[1], b[1]) and _same_infos(a[4], b[4])
    assert not fast.world.active[0, fast.core.entity_index("intruder_0")]
