"""Networks, replay/rollout buffers and exploration noise."""

import numpy as np
import pytest
import torch
from fedmarl.agents.buffers import ReplayBuffer, RolloutBuffer
from fedmarl.agents.networks import QNetwork, dueling_combine, mlp, soft_update
from fedmarl.agents.noise import GaussianNoise, OUNoise, make_noise
from hypothesis import given, settings
from hypothesis import strategies as st


def test_dueling_aggregation_hand_example():
    # V = 2, A = [1, 2, 6] -> mean(A) = 3 -> Q = 2 + A - 3 = [0, 1, 5]
    q = dueling_combine(torch.tensor([[2.0]]), torch.tensor([[1.0, 2.0, 6.0]]))
    assert q.tolist() == [[0.0, 1.0, 5.0]]


def test_dueling_network_uses_the_aggregation():
    net = QNetwork(2, (2,), 3, torch.Generator().manual_seed(0), dueling=True)
    with torch.no_grad():
        net.trunk[0].weight.copy_(torch.eye(2))
        net.trunk[0].bias.zero_()
        net.value.weight.copy_(torch.tensor([[2.0, 0.0]]))
        net.value.bias.zero_()
        net.advantage.weight.copy_(torch.tensor([[1.0, 0.0], [2.0, 0.0], [6.0, 0.0]]))
        net.advantage.bias.zero_()
    assert net(torch.tensor([[1.0, 0.0]])).tolist() == [[0.0, 1.0, 5.0]]


@settings(max_examples=30, deadline=None)
@given(shift=st.floats(-100, 100, allow_nan=False), seed=st.integers(0, 2**31 - 1))
def test_dueling_q_invariant_to_advantage_shift(shift, seed):
    net = QNetwork(4, (8, 8), 5, torch.Generator().manual_seed(seed), dueling=True)
    x = torch.randn(3, 4, generator=torch.Generator().manual_seed(seed + 1))
    before = net(x)
    with torch.no_grad():
        net.advantage.bias.add_(shift)
    assert torch.allclose(net(x), before, atol=1e-3)


def test_networks_do_not_touch_the_global_rng_and_follow_their_generator():
    torch_state, np_state = torch.get_rng_state(), np.random.get_state()
    a = mlp(5, (7, 7), 2, torch.Generator().manual_seed(3), out_activation="tanh")
    b = mlp(5, (7, 7), 2, torch.Generator().manual_seed(3), out_activation="tanh")
    c = mlp(5, (7, 7), 2, torch.Generator().manual_seed(4), out_activation="tanh")
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert np.random.get_state()[1].tolist() == np_state[1].tolist()
    for (na, pa), (_, pb), (_, pc) in zip(a.named_parameters(), b.named_parameters(), c.named_parameters()):
        assert torch.equal(pa, pb), na
        assert not torch.equal(pa, pc), na
    assert [n for n, _ in a.named_parameters()] == ["0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias"]


def test_mlp_rejects_unknown_activation():
    with pytest.raises(ValueError, match="swish"):
        mlp(2, (3,), 1, torch.Generator(), activation="swish")


def test_soft_update_is_polyak():
    t, s = [torch.zeros(3), torch.ones(2)], [torch.full((3,), 10.0), torch.full((2,), 3.0)]
    soft_update(t, s, 0.1)
    assert torch.allclose(t[0], torch.full((3,), 1.0)) and torch.allclose(t[1], torch.full((2,), 1.2))
    soft_update(t, s, 1.0)
    assert torch.equal(t[0], s[0]) and torch.equal(t[1], s[1])


# ----------------------------------------------------------------------------- replay buffer


@settings(max_examples=40, deadline=None)
@given(capacity=st.integers(1, 12), sizes=st.lists(st.integers(1, 20), min_size=1, max_size=8))
def test_replay_ring_matches_a_list_model(capacity, sizes):
    buf = ReplayBuffer(capacity, {"x": 2, "r": 1})
    model: list[list[float]] = []
    counter = 0
    for n in sizes:
        x = np.arange(counter, counter + 2 * n, dtype=np.float32).reshape(n, 2)
        r = -np.arange(counter, counter + n, dtype=np.float32)
        buf.add(x=x, r=r)
        model = (model + [[*x[i].tolist(), float(r[i])] for i in range(n)])[-capacity:]
        counter += 2 * n
        # oldest to newest, the ring holds exactly the newest `capacity` transitions
        order = [(buf.pos - buf.size + i) % capacity for i in range(buf.size)]
        assert buf.data[order].tolist() == model


def test_replay_sample_is_uniform_views_and_follows_the_generator():
    buf = ReplayBuffer(100, {"obs": 3, "reward": 1, "terminated": 1})
    obs = np.arange(300, dtype=np.float32).reshape(100, 3)
    buf.add(obs=obs, reward=np.arange(100), terminated=np.zeros(100, bool))
    s1 = buf.sample(50, np.random.default_rng(5))
    s2 = buf.sample(50, np.random.default_rng(5))
    for k in s1:
        assert np.array_equal(s1[k], s2[k])
    # each sampled row is internally consistent: obs row i and reward i come from one transition
    assert np.array_equal(s1["obs"][:, 0] / 3, s1["reward"][:, 0])
    counts = np.bincount(buf.sample_rows(100_000, np.random.default_rng(0))[:, 3].astype(int), minlength=100)
    assert counts.min() > 800 and counts.max() < 1200  # ~1000 each


def test_replay_rejects_bad_fields_and_shapes():
    buf = ReplayBuffer(10, {"obs": 3, "reward": 1})
    with pytest.raises(ValueError, match="missing fields"):
        buf.add(obs=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="'obs'"):
        buf.add(obs=np.zeros((2, 4)), reward=np.zeros(2))
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4, np.random.default_rng(0))


def test_replay_batch_larger_than_capacity_keeps_the_newest():
    buf = ReplayBuffer(4, {"x": 1})
    buf.add(x=np.arange(10, dtype=np.float32))
    assert len(buf) == 4 and sorted(buf.data[:, 0].tolist()) == [6.0, 7.0, 8.0, 9.0]


def test_replay_state_round_trip():
    buf = ReplayBuffer(5, {"x": 2})
    buf.add(x=np.arange(14, dtype=np.float32).reshape(7, 2))
    other = ReplayBuffer(5, {"x": 2})
    other.load_state_arrays(buf.state_arrays())
    assert np.array_equal(other.data, buf.data) and (other.pos, other.size) == (buf.pos, buf.size)
    with pytest.raises(ValueError, match="does not fit"):
        ReplayBuffer(3, {"x": 2}).load_state_arrays(buf.state_arrays())


def test_rollout_buffer_time_major():
    ro = RolloutBuffer(3, 2, {"obs": 2, "r": 1})
    for t in range(3):
        ro.add(obs=np.full((2, 2), t, np.float32), r=np.array([t, -t], np.float32))
    assert ro.full and ro.field("r")[..., 0].tolist() == [[0, 0], [1, -1], [2, -2]]
    with pytest.raises(RuntimeError, match="full"):
        ro.add(obs=np.zeros((2, 2)), r=np.zeros(2))
    with pytest.raises(ValueError, match="expected fields"):
        RolloutBuffer(3, 2, {"obs": 2}).add(obs=np.zeros((2, 2)), r=np.zeros(2))


# ----------------------------------------------------------------------------- noise


def test_ou_follows_its_recurrence_and_resets_rows():
    ou = OUNoise(2, theta=0.15, sigma=0.2)
    x1 = ou.sample(3, np.random.default_rng(0))
    eps = np.random.default_rng(0).standard_normal((3, 2))
    assert np.allclose(x1, 0.2 * eps, atol=1e-6)  # x0 = mu = 0
    x2 = ou.sample(3, np.random.default_rng(1))
    eps2 = np.random.default_rng(1).standard_normal((3, 2))
    assert np.allclose(x2, x1 + 0.15 * (0 - x1) + 0.2 * eps2, atol=1e-6)
    ou.reset(np.array([False, True, False]))
    assert np.all(ou.x[1] == 0) and np.all(ou.x[0] != 0)


def test_ou_stationary_std_and_gaussian():
    ou = make_noise("ou", 1, sigma=0.2, theta=0.15)
    rng = np.random.default_rng(0)
    xs = np.concatenate([ou.sample(200, rng) for _ in range(400)][100:])
    assert abs(xs.std() - 0.2 / np.sqrt(2 * 0.15 - 0.15**2)) < 0.03
    g = make_noise("gaussian", 3, sigma=0.5, theta=0.0)
    assert isinstance(g, GaussianNoise) and abs(g.sample(10_000, rng).std() - 0.5) < 0.02
    with pytest.raises(ValueError, match="pink"):
        make_noise("pink", 1, sigma=1, theta=1)
