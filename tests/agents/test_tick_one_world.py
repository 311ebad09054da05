"""The W = 1 fast paths of one runtime tick equal the general code bit for bit.

* `fedmarl.sim.scenarios.encircle_one.EncircleOneProcess` (what a UAV process runs at W = 1) against
  encircle_v0's pure functions: referee, observation from a lagged view, the APF intruder's
  action and the step of the own row, over random rollouts of several team sizes;
* `fedmarl.agents.view.ViewTracker`'s all-fresh shortcut against its general selections;
* `fedmarl.faults.Link`'s perfect-link shortcut against the general bookkeeping.

`tests/coordinator/test_tick_one_world_runtime.py` holds whole runs with and without them together.
"""

from __future__ import annotations

import numpy as np
from fedmarl.agents.view import ViewTracker
from fedmarl.sim.core import World
from fedmarl.sim.scenarios.encircle_one import EncircleOneProcess
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl import sim
from fedmarl.faults import FaultModel, FaultsConfig, LinkFaults

CONFIGS = [
    {},
    {"n_defenders": 2, "n_intruders": 2},
    {"n_defenders": 1},
    {"intruders_as_agents": True},
    {"intruder_policy": "random"},
    {"max_steps": 30},
]


def _bits(a) -> bytes:
    return np.asarray(a).tobytes()


def _fresh(world: World, ent=None) -> World:
    """The same World without its cache (each path computes its own geometry)."""
    return World((world.ent if ent is None else ent).copy(), world.t.copy(), world.static, world.active)


def _actions(rng, E: int) -> np.ndarray:
    u = rng.uniform(-1.3, 1.3, (1, E, 2))
    special = rng.random((1, E, 2)) < 0.05
    u[special] = rng.choice([np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0], size=int(special.sum()))
    return u.astype(np.float32)


@settings(max_examples=20, deadline=None)
@given(
    cfg=st.sampled_from(range(len(CONFIGS))),
    seed=st.integers(0, 2**31 - 1),
    episode=st.integers(0, 40),
    lag=st.integers(0, 6),
)
def test_process_path_equals_the_pure_functions(cfg, seed, episode, lag):
    core = sim.make_core("encircle_v0", **CONFIGS[cfg])
    E = core.n_entities
    procs = [EncircleOneProcess(core, e) for e in range(E)]
    rng = np.random.default_rng(seed)
    world = core.reset(seed, [0], [episode])
    history = [world]
    for _ in range(60):
        full = _actions(rng, E)
        for e in core.scripted:
            full[:, e] = core.scripted_policy(world, e, rng)
        j = core.tick(world, full)
        now = j.world
        # The referee on the joint truth, as each process judges it (a World of its own).
        for p in procs:
            rew, term, trunc, out = p.judge(_fresh(now))
            assert _bits(np.array([rew], dtype=np.float64)) == _bits(j.rewards)
            assert term == bool(j.terminated[0]) and trunc == bool(j.truncated[0])
            assert type(term) is bool and type(trunc) is bool
            assert _bits(np.array(out, dtype=np.float64)) == _bits([j.outcome[k][0] for k in core.outcome_keys])
        # Observation and scripted action from a view whose other rows are `lag` ticks old.
        old = history[max(len(history) - 1 - lag, 0)]
        for e, p in enumerate(procs):
            vent = old.ent.copy()
            vent[0, e] = now.ent[0, e]
            age = np.full((1, E), lag, dtype=np.int64)
            age[0, e] = 0
            ref = core.observe(_fresh(now, vent), e, age)
            got = p.observe(_fresh(now, vent))
            assert got.dtype == ref.dtype == np.float32 and got.shape == ref.shape and _bits(got) == _bits(ref)
            u = p.scripted(_fresh(now, vent))
            if e in core.scripted and core.config.intruder_policy == "apf":
                ref_u = core.scripted_policy(_fresh(now, vent), e, None)
                assert u.dtype == np.float32 and u.shape == ref_u.shape and _bits(u) == _bits(ref_u)
            else:
                assert u is None
            # The step of the own row, from the judged World (its geometry cached) and from a fresh one.
            a = _actions(rng, 1)[:, 0]
            rows = np.array([e], dtype=np.intp)
            ref_row = core.step_entities(now.ent[:, rows], rows, a[:, None, :], now)
            judged = _fresh(now)
            p.judge(judged)
            for w in (judged, _fresh(now)):
                assert _bits(np.array([[p.step_own(w, a.tolist()[0])]], dtype=np.float64)) == _bits(ref_row)
        history.append(now)
        if j.terminated[0] or j.truncated[0]:
            episode += 1
            now = core.reset(seed, [0], [episode])
            history = [now]
        world = now


def _tracker(cfg, seed, shortcut=True, W=2):
    tr = ViewTracker(["a", "b", "c"], 0, [None, "team", "sense"], FaultModel(seed, cfg), 0.05)
    tr._shortcut = shortcut
    return tr


@settings(max_examples=30, deadline=None)
@given(
    p=st.sampled_from([0.0, 0.0, 0.3, 1.0]),
    latency=st.sampled_from([0.0, 0.0, 60.0, 200.0]),
    jitter=st.sampled_from([0.0, 40.0]),
    seed=st.integers(0, 2**31 - 1),
    W=st.integers(1, 3),
    ends=st.lists(st.integers(1, 40), max_size=6),
)
def test_view_shortcut_equals_the_general_selections(p, latency, jitter, seed, W, ends):
    """Views and ages with the all-fresh shortcut equal those of the general code, over resets
    of random worlds at random ticks (the second record of a tick, as the agent does)."""
    cfg = FaultsConfig(team=LinkFaults(loss_p=p, latency_ms=latency, jitter_ms=jitter))
    fast, ref = _tracker(cfg, seed), _tracker(cfg, seed, shortcut=False)
    rng = np.random.default_rng(seed)
    start = np.zeros(W, dtype=np.int64)
    for t in range(45):
        ent = rng.standard_normal((W, 3, 2))
        outs = []
        for tr in (fast, ref):
            tr.record(t, ent, [1, 2], [100, 100], started=np.full(W, t == 0))
            outs.append(tr.view(t, ent, start))
        if t in ends:
            ended = rng.random(W) < 0.6
            start = np.where(ended, t, start)
            ent = ent.copy()
            ent[ended] = rng.standard_normal((int(ended.sum()), 3, 2))
            for tr in (fast, ref):
                tr.record(t, ent, [], [], started=ended)
                outs.append(tr.view(t, ent, start))
        for (va, aa), (vb, ab) in zip(outs[::2], outs[1::2]):
            assert _bits(va) == _bits(vb) and aa.dtype == ab.dtype and _bits(aa) == _bits(ab)
    assert fast.comm_rows() == ref.comm_rows()


@settings(max_examples=20, deadline=None)
@given(n=st.integers(1, 50), seed=st.integers(0, 2**31 - 1), faulty=st.booleans())
def test_perfect_link_shortcut_counts_as_the_general_path(n, seed, faulty):
    cfg = FaultsConfig(team=LinkFaults(latency_ms=20.0, loss_p=0.2) if faulty else LinkFaults())
    a, b = FaultModel(seed, cfg).link("x", "y", "team"), FaultModel(seed, cfg).link("x", "y", "team")
    a.send(0, 0.0, 10)
    b._perfect = False  # the general path
    b.send(0, 0.0, 10)
    assert a._perfect is (not faulty)
    for i in range(1, n):
        assert a.send(i, i * 0.05, 100) == b.send(i, i * 0.05, 100)
    assert a.counters.row() == b.counters.row()
