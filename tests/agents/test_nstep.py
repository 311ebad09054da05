"""n-step returns: the window against a hand example and a per-stream reference, and MATD3's use of it."""

import numpy as np
import pytest
import torch
from fedmarl.agents.buffers import NStepWindow
from fedmarl.agents.learners import Transition, load_learner
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.agents.conftest import random_transition, small_learner


def push(win, r, term, trunc, nxt, obs):
    return win.push(
        np.asarray(r, np.float32),
        np.asarray(term),
        np.asarray(trunc),
        obs=np.asarray(obs, np.float32)[:, None],
        next_obs=np.asarray(nxt, np.float32)[:, None],
    )


def test_window_by_hand_stops_at_the_episode_end():
    win = NStepWindow(3, 0.5, head=("obs",), tail=("next_obs",))
    # two streams; stream 1 terminates on its second tick, then a new episode starts
    assert push(win, [1, 1], [0, 0], [0, 0], [10, 20], [0, 100]) is None
    assert push(win, [2, 4], [0, 1], [0, 0], [11, 21], [1, 101]) is None
    out = push(win, [4, 8], [0, 0], [0, 0], [12, 22], [2, 102])
    # stream 0: 1 + .5*2 + .25*4 = 3, bootstrap γ^3 from the third next_obs
    # stream 1: 1 + .5*4 = 3, terminated on the 2nd tick: discount γ^2, its next_obs, no sum across the reset
    assert out["reward"].tolist() == [3.0, 3.0]
    assert out["discount"].tolist() == [0.125, 0.25]
    assert out["terminated"].tolist() == [0.0, 1.0]
    assert out["next_obs"][:, 0].tolist() == [12.0, 21.0]
    assert out["obs"][:, 0].tolist() == [0.0, 100.0]
    # the next push emits the tick after: stream 1's is its terminal tick (one step, terminated)
    out = push(win, [0, 0], [0, 0], [1, 0], [13, 23], [3, 103])
    assert out["reward"].tolist() == [2 + 0.5 * 4 + 0, 4.0]
    assert out["terminated"].tolist() == [0.0, 1.0] and out["discount"].tolist() == [0.125, 0.5]


def reference(rewards, terms, truncs, n, gamma):
    """Per stream, per start tick, the plain-loop n-step target pieces."""
    T, B = rewards.shape
    out = []
    for t in range(T - n + 1):
        row = []
        for b in range(B):
            ret, g, k = 0.0, 1.0, t
            while True:
                ret += g * rewards[k, b]
                g *= gamma
                if terms[k, b] or truncs[k, b] or k == t + n - 1:
                    break
                k += 1
            row.append((ret, g, float(terms[k, b]), k))
        out.append(row)
    return out


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 6),
    b=st.integers(1, 4),
    t=st.integers(1, 20),
    seed=st.integers(0, 2**31 - 1),
    gamma=st.floats(0.5, 1.0),
)
def test_window_matches_a_per_stream_loop(n, b, t, seed, gamma):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(t, b)).astype(np.float32)
    term, trunc = rng.random((t, b)) < 0.2, rng.random((t, b)) < 0.1
    win = NStepWindow(n, gamma, head=("obs",), tail=("next_obs",))
    got = []
    for k in range(t):
        out = push(win, r[k], term[k], trunc[k], np.full(b, k), np.full(b, k))
        assert (out is None) == (k < n - 1)
        if out is not None:
            got.append(out)
    want = reference(r, term, trunc, n, gamma)
    assert len(got) == len(want)
    for out, row in zip(got, want):
        for j, (ret, disc, te, last) in enumerate(row):
            assert out["reward"][j] == pytest.approx(ret, rel=1e-5, abs=1e-5)
            assert out["discount"][j] == pytest.approx(disc, rel=1e-6)
            assert out["terminated"][j] == te and out["next_obs"][j, 0] == last


def test_window_refuses_a_change_of_streams_and_bad_fields():
    win = NStepWindow(2, 0.9, head=("obs",), tail=("next_obs",))
    push(win, [1, 1], [0, 0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="same streams"):
        push(win, [1], [0], [0], [0], [0])
    with pytest.raises(ValueError, match="expected fields"):
        win.push([1, 1], [0, 0], [0, 0], obs=np.zeros((2, 1)))
    with pytest.raises(ValueError, match="n >= 2"):
        NStepWindow(1, 0.9, head=(), tail=())


def test_matd3_n_step_one_is_the_one_step_learner_bit_for_bit(rng):
    a, b = small_learner("matd3"), small_learner("matd3", n_step=1)
    assert a.windows is None and "discount" not in a.buffer.fields
    for _ in range(40):
        tr = random_transition(rng, a, explore=False)  # greedy: no draw from a's generator only
        a.observe(tr), b.observe(tr)
        sa, sb = a.update(), b.update()
        assert sa == sb
    assert all(np.array_equal(x, a.get_params()[k]) for k, x in b.get_params().items())


def test_matd3_n_step_stores_summed_rewards_and_trains(rng):
    learner = small_learner("matd3", n_step=3, gamma=0.5)
    trs = [random_transition(rng, learner) for _ in range(40)]
    for tr in trs:
        tr.terminated[:], tr.truncated[:] = False, False
        learner.observe(tr)
        learner.update()
    assert len(learner.buffer) == 8 * (40 - 2)  # the last two ticks wait in the window
    first = learner.buffer.data[:8]
    cols = learner.buffer.cols
    want = trs[0].reward + 0.5 * trs[1].reward + 0.25 * trs[2].reward
    assert np.allclose(first[:, cols["reward"]][:, 0], want, atol=1e-6)
    assert np.all(first[:, cols["discount"]] == np.float32(0.125))
    assert np.array_equal(first[:, cols["next_state"]], trs[2].next_state)
    assert np.array_equal(first[:, cols["obs"]], trs[0].obs)
    assert learner.critic_updates > 0


def test_n_step_td_target_uses_the_row_discount():
    learner = small_learner("matd3", n_step=4, target_noise=0.0)
    r, term = torch.tensor([[1.0], [1.0]]), torch.tensor([[0.0], [0.0]])
    s = torch.zeros(2, learner.state_dim)
    o = torch.zeros(2, learner.n_agents, learner.obs_dim)
    q = learner.td_target(torch.zeros(2, 1), term, s, o, torch.ones(2, 1))  # the target Q' itself
    y = learner.td_target(r, term, s, o, torch.tensor([[0.5], [0.0]]))
    assert torch.allclose(y, r + torch.tensor([[0.5], [0.0]]) * q)


def test_n_step_window_survives_a_checkpoint_with_the_buffer(rng, tmp_path):
    learner = small_learner("matd3", n_step=3)
    for _ in range(5):
        learner.observe(random_transition(rng, learner))
    learner.save(tmp_path / "ck", include_buffer=True)
    back = load_learner(tmp_path / "ck")
    assert len(back.windows[0].ticks) == 2 and len(back.buffer) == len(learner.buffer)
    tr = random_transition(rng, learner)
    learner.observe(tr), back.observe(tr)
    assert np.array_equal(back.buffer.data, learner.buffer.data)
    with pytest.raises(Exception, match="n_step"):
        small_learner("matd3", n_step=0)
    assert isinstance(tr, Transition)


def test_each_stream_has_its_own_window(rng):
    """A learner fed by two agents per tick (learner.shared) sums each agent's own rewards."""
    import dataclasses

    learner = small_learner("matd3", n_step=2, gamma=0.5)
    ticks = [[random_transition(rng, learner, b=2) for _ in range(2)] for _ in range(3)]
    for tick in ticks:
        for s, tr in enumerate(tick):
            tr.terminated[:], tr.truncated[:] = False, False
            learner.observe(dataclasses.replace(tr, stream=s))
    rows = learner.buffer.data[: len(learner.buffer)]
    r = rows[:, learner.buffer.cols["reward"]][:, 0]
    want = [
        ticks[0][0].reward + 0.5 * ticks[1][0].reward,
        ticks[0][1].reward + 0.5 * ticks[1][1].reward,
        ticks[1][0].reward + 0.5 * ticks[2][0].reward,
        ticks[1][1].reward + 0.5 * ticks[2][1].reward,
    ]
    assert np.allclose(r, np.concatenate(want), atol=1e-6)


def _decide(tr: Transition, valid) -> Transition:
    import dataclasses

    return dataclasses.replace(tr, valid=np.asarray(valid, dtype=bool))


def test_rows_all_valid_store_what_the_stream_window_stores(rng):
    """A batch that marks every row valid takes the per-row windows; with every row valid at
    every tick they store the stream window's rows, in its order."""
    a, b = small_learner("matd3", n_step=3, gamma=0.7), small_learner("matd3", n_step=3, gamma=0.7)
    for _ in range(12):
        tr = random_transition(rng, a, explore=False)
        a.observe(tr), b.observe(_decide(tr, np.ones(8)))
    assert set(a.windows) == {0} and set(b.windows) == {(0, r) for r in range(8)}
    assert len(a.buffer) == len(b.buffer) == 8 * 10
    assert np.array_equal(a.buffer.data[: len(a.buffer)], b.buffer.data[: len(b.buffer)])


def test_n_step_over_decisions_sums_each_worlds_own_decisions(rng):
    """learner.decision_interval with learner.n_step: each world decides at its own ticks, and a
    stored row sums the rewards of that world's next n decisions, bootstrapping from the n-th."""
    learner = small_learner("matd3", n_step=2, gamma=0.5)
    valid = [[1, 0], [0, 1], [1, 0], [0, 0], [1, 1], [0, 1]]  # world 0 decides at ticks 0, 2, 4; world 1 at 1, 4, 5
    trs = []
    for v in valid:
        tr = random_transition(rng, learner, b=2)
        tr.terminated[:], tr.truncated[:] = False, False
        trs.append(tr)
        learner.observe(_decide(tr, v))
    rows, cols = learner.buffer.data[: len(learner.buffer)], learner.buffer.cols
    # stored in the order the windows fill: world 0's tick 0 (at tick 2), world 0's tick 2 and
    # world 1's tick 1 (both at tick 4), world 1's tick 4 (at tick 5)
    order = [(0, 0, 2), (0, 2, 4), (1, 1, 4), (1, 4, 5)]
    assert len(rows) == len(order)
    for row, (w, t0, t1) in zip(rows, order):
        assert np.isclose(row[cols["reward"]][0], trs[t0].reward[w] + 0.5 * trs[t1].reward[w], atol=1e-6)
        assert np.array_equal(row[cols["obs"]], trs[t0].obs[w])
        assert np.array_equal(row[cols["next_state"]], trs[t1].next_state[w])
        assert row[cols["discount"]][0] == np.float32(0.25)


def test_decision_windows_survive_a_checkpoint_with_the_buffer(rng, tmp_path):
    learner = small_learner("matd3", n_step=3)
    for v in ([1, 0, 1], [0, 1, 1], [1, 1, 0]):
        learner.observe(_decide(random_transition(rng, learner, b=3), v))
    learner.save(tmp_path / "ck", include_buffer=True)
    back = load_learner(tmp_path / "ck")
    assert {k: len(w.ticks) for k, w in back.windows.items()} == {(0, 0): 2, (0, 1): 2, (0, 2): 2}
    tr = _decide(random_transition(rng, learner, b=3), [1, 1, 1])
    learner.observe(tr), back.observe(tr)
    assert len(back.buffer) == len(learner.buffer) == 3
    assert np.array_equal(back.buffer.data[:3], learner.buffer.data[:3])
