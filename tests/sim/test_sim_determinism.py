"""Bit-identity: one entity at a time vs all, one world vs W, ParallelEnv vs make_vec vs sharded."""

from __future__ import annotations

import numpy as np
import pytest
from fedmarl.sim.core import World

from fedmarl import sim

SEED = 11


def _agent_actions(rng, w, n):
    return rng.uniform(-1.2, 1.2, (w, n, 2)).astype(np.float32)


def _equal(a, b):
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


@pytest.mark.parametrize("worlds", [1, 5])
def test_each_entity_alone_equals_all_at_once(worlds):
    core = sim.make_core("encircle_v0")
    world = core.reset(SEED, np.arange(worlds), np.zeros(worlds, dtype=np.int64))
    rng = np.random.default_rng(0)
    for _ in range(120):
        acts = core.joint_actions(world, core.learning, _agent_actions(rng, worlds, len(core.learning)))
        together = core.step_entities(world.ent, core._all_idx, acts, world)
        alone = np.concatenate(
            [core.step_entities(world.ent[:, [e]], np.array([e]), acts[:, [e]], world) for e in range(core.n_entities)],
            axis=1,
        )
        assert _equal(together, alone)
        world = world.advanced(together)


def _sharded_rollout(name, seed, actions, kw):
    """The runtime's loop by hand: one 'process' per entity stepping only its own row."""
    core = sim.make_core(name, **kw)
    world = core.reset(seed, [0], [0])
    episode, out = 0, []
    for a in actions:
        # Each process observes from its own view: a copy of the truth it holds.
        views = {
            e: World(world.ent.copy(), world.t.copy(), dict(world.static), world.active.copy())
            for e in range(core.n_entities)
        }
        joint = np.zeros((1, core.n_entities, core.act_dim), dtype=np.float32)
        joint[:, core.learning] = a
        for e in core.scripted:
            joint[:, e] = core.scripted_policy(views[e], e, None)
        rows = [
            core.step_entities(world.ent[:, [e]], np.array([e]), joint[:, [e]], views[e])
            for e in range(core.n_entities)
        ]
        now = world.advanced(np.concatenate(rows, axis=1))
        j = core.judge(world, now, joint)
        obs = np.stack(
            [
                core.observe(World(now.ent.copy(), now.t.copy(), dict(now.static), now.active.copy()), e)
                for e in core.learning
            ],
            axis=1,
        )
        out.append((obs[0], j.rewards[0, core.learning], bool(j.terminated[0]), bool(j.truncated[0])))
        world = j.world
        if j.terminated[0] or j.truncated[0]:
            episode += 1
            world = core.reset(seed, [0], [episode])
    return out


@pytest.mark.parametrize(
    "kw",
    [
        {"max_steps": 120},
        {"intruder_policy": "random", "max_steps": 120},
        {"n_defenders": 2, "n_intruders": 2, "max_steps": 120},
    ],
)
def test_parallel_env_make_vec_and_sharded_loop_agree(kw):
    rng = np.random.default_rng(1)
    env = sim.make("encircle_v0", **kw)
    venv = sim.make_vec("encircle_v0", num_worlds=3, **kw)
    n = len(env.possible_agents)
    actions = [_agent_actions(rng, 1, n) for _ in range(260)]
    sharded = _sharded_rollout("encircle_v0", SEED, actions, kw)

    env.reset(seed=SEED)
    venv.reset(seed=SEED)
    vacts = np.zeros((3, n, 2), dtype=np.float32)
    ends = 0
    for t, a in enumerate(actions):
        obs, rew, term, trunc, _ = env.step(dict(zip(env.possible_agents, a[0])))
        vacts[0] = a[0]
        vobs, vrew, vterm, vtrunc, info = venv.step(vacts)
        s_obs, s_rew, s_term, s_trunc = sharded[t]
        p_obs = np.stack([obs[k] for k in env.possible_agents])
        assert _equal(p_obs, s_obs) and _equal(info["final_obs"][0], s_obs), t
        assert _equal([rew[k] for k in env.possible_agents], s_rew) and _equal(vrew[0], s_rew), t
        assert all(term.values()) == s_term == bool(vterm[0]) and all(trunc.values()) == s_trunc == bool(vtrunc[0]), t
        if not env.agents:
            ends += 1
            env.reset()
    assert ends >= 1  # the comparison crossed an episode boundary


def test_w_worlds_equal_w_single_envs_across_episodes():
    W = 6
    venv = sim.make_vec("encircle_v0", num_worlds=W, n_defenders=2)
    envs = [sim.make("encircle_v0", n_defenders=2, world_index=w) for w in range(W)]
    obs = venv.reset(seed=SEED)
    singles = [e.reset(seed=SEED)[0] for e in envs]
    rng = np.random.default_rng(2)
    for _ in range(350):
        for w, e in enumerate(envs):
            assert _equal(np.stack([singles[w][a] for a in e.possible_agents]), obs[w])
        acts = _agent_actions(rng, W, 2)
        obs, rew, term, trunc, info = venv.step(acts)
        for w, e in enumerate(envs):
            o, r, *_ = e.step(dict(zip(e.possible_agents, acts[w])))
            assert _equal([r[a] for a in e.possible_agents], rew[w])
            singles[w] = e.reset()[0] if not e.agents else o
    assert venv.episodes.min() >= 1
    np.testing.assert_array_equal(venv.episodes, [e._episode for e in envs])


def test_same_seed_same_rollout_other_seed_other_rollout():
    def rollout(seed):
        env = sim.make("encircle_v0")
        env.reset(seed=seed)
        rng = np.random.default_rng(3)
        trace = []
        for _ in range(150):
            if not env.agents:
                env.reset()
            env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
            trace.append(env.world.ent.copy())
        return np.stack(trace)

    a, b, c = rollout(4), rollout(4), rollout(5)
    assert _equal(a, b)
    assert not np.array_equal(a, c)


def test_reset_of_one_world_equals_its_row_in_a_batch():
    core = sim.make_core("encircle_v0")
    batch = core.reset(SEED, np.arange(8), np.arange(8) % 3)
    for w in range(8):
        alone = core.reset(SEED, [w], [w % 3])
        assert _equal(alone.ent[0], batch.ent[w]) and _equal(alone.static["key"], batch.static["key"][w : w + 1])


@pytest.mark.parametrize("worlds", [1, 4])
def test_masked_path_with_everyone_active_gives_the_same_bits(worlds):
    """judge/observe skip the masks when all are active; the masked code must agree."""
    core = sim.make_core("encircle_v0", intruders_as_agents=True, n_intruders=2)
    world = core.reset(SEED, np.arange(worlds), np.zeros(worlds, dtype=np.int64))
    rng = np.random.default_rng(5)
    for _ in range(80):
        acts = rng.uniform(-1, 1, (worlds, core.n_entities, 2)).astype(np.float32)
        fast = core.tick(world, acts)
        forced = World(world.ent, world.t, world.static, world.active)
        forced.__dict__["all_active"] = False  # take the masked branches with an all-True mask
        slow = core.judge(forced, forced.advanced(fast.world.ent), acts)
        now_forced = slow.world
        assert _equal(fast.rewards, slow.rewards) and _equal(fast.info_array, slow.info_array)
        for es in ([0, 1, 2], [3, 4]):
            assert _equal(core.observe_many(fast.world, es), core.observe_many(now_forced, es))
        assert _equal(core.global_state(fast.world, 1), core.global_state(now_forced, 1))
        world = fast.world


def test_observe_many_rows_equal_observe():
    core = sim.make_core("encircle_v0", n_defenders=4)
    world = core.reset(SEED, np.arange(3), np.zeros(3, dtype=np.int64))
    many = core.observe_many(world, [0, 1, 2, 3])
    for e in range(4):
        assert _equal(many[:, e], core.observe(world, e))
    assert _equal(core.observe_many(world, [2, 0]), many[:, [2, 0]])
