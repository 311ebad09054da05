"""The view a UAV builds of the others through the fault models (agents.view.ViewTracker)."""

import numpy as np
from fedmarl.agents.view import ViewTracker
from hypothesis import given, settings
from hypothesis import strategies as st

from fedmarl.faults import FaultModel, FaultsConfig, LinkFaults

DT = 0.05
ENTS = ["a", "b", "c"]


def truth(tick, W=2):
    """A distinct joint state per tick: value = tick*100 + entity*10 + world."""
    ent = np.zeros((W, 3, 1))
    for w in range(W):
        for e in range(3):
            ent[w, e, 0] = tick * 100 + e * 10 + w
    return ent


def tracker(team=None, sense=None, ego=0):
    cfg = FaultsConfig(team=team or LinkFaults(), sense=sense or LinkFaults())
    cls = [None if j == ego else ("team" if j == 1 else "sense") for j in range(3)]
    return ViewTracker(ENTS, ego, cls, FaultModel(5, cfg), DT)


def run(tr, ticks, start=0, W=2):
    out = []
    for t in range(start, start + ticks):
        ent = truth(t, W)
        tr.record(t, ent, [1, 2], [100, 100], started=np.full(W, t == start))
        out.append(tr.view(t, ent, np.full(W, start)))
    return out


def test_perfect_links_view_equals_truth():
    tr = tracker()
    for t, (view, age) in enumerate(run(tr, 5)):
        assert np.array_equal(view, truth(t))
        assert (age == 0).all()


def test_latency_shows_the_state_of_lag_ticks_ago():
    tr = tracker(team=LinkFaults(latency_ms=100.0))  # 2 ticks
    views = run(tr, 6)
    for t, (view, age) in enumerate(views):
        seen = max(t - 2, 0)
        assert view[0, 1, 0] == truth(seen)[0, 1, 0]
        assert age[0, 1] == t - seen
        assert view[0, 2, 0] == truth(t)[0, 2, 0]  # the sense link is perfect
        assert view[0, 0, 0] == truth(t)[0, 0, 0]  # own row is always the truth


def test_total_loss_keeps_the_spawn_state():
    tr = tracker(team=LinkFaults(loss_p=1.0))
    views = run(tr, 5)
    for t, (view, age) in enumerate(views):
        assert view[1, 1, 0] == truth(0)[1, 1, 0]
        assert age[1, 1] == t
    row = tr.comm_rows()[0]
    assert row["src"] == "b" and row["sent"] == 5 and row["delivered"] == 0 and row["dropped_loss"] == 5


def test_blackout_window_is_exact_to_the_tick():
    # Blackout during [0.1 s, 0.2 s): ticks 2 and 3 are lost, tick 4 arrives again.
    tr = tracker(team=LinkFaults(blackout_windows=((0.1, 0.2),)))
    ages = [age[0, 1] for _, age in run(tr, 6)]
    assert ages == [0, 0, 1, 2, 0, 0]


def test_a_new_episode_never_shows_the_previous_one():
    tr = tracker(team=LinkFaults(loss_p=1.0))
    W = 2
    for t in range(3):
        ent = truth(t, W)
        tr.record(t, ent, [1, 2], [1, 1], started=np.full(W, t == 0))
        tr.view(t, ent, np.zeros(W, dtype=np.int64))
    # World 1 restarts at tick 3 with a fresh spawn state.
    ent = truth(3, W)
    tr.record(3, ent, [1, 2], [1, 1], started=np.array([False, True]))
    view, age = tr.view(3, ent, np.array([0, 3]))
    assert view[1, 1, 0] == ent[1, 1, 0] and age[1, 1] == 0
    assert view[0, 1, 0] == truth(0)[0, 1, 0] and age[0, 1] == 3


@settings(max_examples=30, deadline=None)
@given(p=st.floats(0.0, 1.0), latency=st.floats(0.0, 300.0), seed=st.integers(0, 2**31))
def test_view_never_shows_the_future_and_is_reproducible(p, latency, seed):
    def make():
        cfg = FaultsConfig(team=LinkFaults(loss_p=p, latency_ms=latency, jitter_ms=20.0))
        return ViewTracker(ENTS, 0, [None, "team", "team"], FaultModel(seed, cfg), DT)

    a, b = run(make(), 30), run(make(), 30)
    for t, ((va, aa), (vb, ab)) in enumerate(zip(a, b)):
        assert np.array_equal(va, vb) and np.array_equal(aa, ab)
        seen_tick = (va[0, 1:, 0] - np.array([10, 20])) // 100
        assert (seen_tick <= t).all()
        assert (aa[0, 1:] == t - seen_tick).all()


def test_sense_noise_moves_the_sensed_position_only_and_holds_until_the_next_message():
    W = 3

    def truth5(tick):
        ent = np.zeros((W, 3, 5))
        ent[..., 0], ent[..., 1], ent[..., 2] = tick, -tick, 7.0
        return ent

    std = 0.5
    tr = tracker(sense=LinkFaults(noise_std=std, latency_ms=100.0))  # c's messages: 2 ticks late
    fm = tr.links[2].model
    for t in range(6):
        ent = truth5(t)
        tr.record(t, ent, [1, 2], [100, 100], started=np.full(W, t == 0))
        view, age = tr.view(t, ent, np.zeros(W, dtype=np.int64))
        assert np.array_equal(view[:, :2], ent[:, :2])  # own row and the (perfect) team link: truth
        if t < 3:  # nothing of c after the episode's start has arrived: the spawn, exact
            assert np.array_equal(view[:, 2], truth5(0)[:, 2])
            continue
        k = t - 2  # the message visible now, with its own draw
        z = fm.position_noise("c", "a", "sense", k, (W, 1, 2))[:, 0]
        np.testing.assert_array_equal(view[:, 2, :2], truth5(k)[:, 2, :2] + z)
        assert np.array_equal(view[:, 2, 2:], truth5(k)[:, 2, 2:])  # speed, heading: untouched
        assert (np.abs(z) > 0).all() and age[0, 2] == 2
