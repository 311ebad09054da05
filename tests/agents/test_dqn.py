"""The DQN family: double-DQN split, plain max target, ε schedule, target updates, variants."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from fedmarl.agents.learners import Transition, learner_config_cls, make_learner

from tests.agents.conftest import random_transition, small_learner


def hand_net(algo: str):
    """obs 2, trunk = identity + ReLU (2 units), 3 actions, plain head: Q(s) = W[:, 0] for s = [1, 0]."""
    learner = make_learner(
        algo, obs_dim=2, action_space=gym.spaces.Discrete(3), seed=0, hidden=(2,), dueling=False, gamma=0.9
    )
    eye, zero2, zero3 = np.eye(2, dtype=np.float32), np.zeros(2, np.float32), np.zeros(3, np.float32)

    def head(col):
        return np.stack([np.asarray(col, np.float32), np.zeros(3, np.float32)], axis=1)

    learner.set_params(
        {
            "q.trunk.0.weight": eye,
            "q.trunk.0.bias": zero2,
            "q.head.weight": head([1, 3, 2]),
            "q.head.bias": zero3,
            "target_q.trunk.0.weight": eye,
            "target_q.trunk.0.bias": zero2,
            "target_q.head.weight": head([5, 0, 4]),
            "target_q.head.bias": zero3,
        }
    )
    return learner


def test_double_dqn_takes_argmax_from_online_and_value_from_target():
    learner = hand_net("d3qn")
    assert learner.config.double
    r, term, s_next = torch.tensor([[1.0], [1.0]]), torch.tensor([[0.0], [1.0]]), torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    # online Q(s') = [1, 3, 2] -> argmax 1; target Q(s')[1] = 0 -> y = 1 + 0.9 * 0; terminated -> y = r
    assert learner.td_target(r, term, s_next)[:, 0].tolist() == pytest.approx([1.0, 1.0])


def test_plain_dqn_takes_the_max_of_the_target():
    learner = hand_net("idqn")
    assert not learner.config.double
    # max target Q(s') = 5 -> y = 1 + 0.9 * 5 = 5.5
    y = learner.td_target(torch.tensor([[1.0]]), torch.tensor([[0.0]]), torch.tensor([[1.0, 0.0]]))
    assert y.item() == pytest.approx(5.5)


def test_variants_are_settings_of_one_learner():
    cfg = {a: learner_config_cls(a)() for a in ("mad3qn", "d3qn", "madqn", "idqn")}
    flags = {a: (c.dueling, c.double) for a, c in cfg.items()}
    assert flags == {
        "mad3qn": (True, True),
        "d3qn": (True, True),
        "madqn": (False, False),
        "idqn": (False, False),
    }
    rest = [{k: v for k, v in c.to_dict().items() if k not in ("dueling", "double")} for c in cfg.values()]
    assert all(r == rest[0] for r in rest)
    # the paper's Table 1
    c = cfg["mad3qn"]
    assert (c.lr, c.gamma, c.batch_size, c.buffer_size, c.target_update_every, c.eps_start, c.eps_end, c.hidden) == (
        1e-3,
        0.995,
        256,
        100_000,
        50,
        1.0,
        0.05,
        (128, 64),
    )
    assert "q.advantage.weight" in small_learner("mad3qn").get_params()
    assert "q.head.weight" in small_learner("madqn").get_params()


def test_epsilon_schedule_and_greedy_exploration(rng):
    learner = small_learner("mad3qn", eps_start=1.0, eps_end=0.1, eps_decay_steps=10)
    assert learner.epsilon == 1.0
    obs = rng.normal(size=(2000, 6)).astype(np.float32)
    greedy = learner.act(obs, explore=False)
    assert greedy.shape == (2000, 1) and greedy.dtype == np.float32
    assert np.mean(learner.act(obs, explore=True) == greedy) < 0.4  # ε = 1: uniform over 5 actions
    for _ in range(5):
        learner.observe(random_transition(rng, learner))
    assert learner.epsilon == pytest.approx(0.55)
    for _ in range(10):
        learner.observe(random_transition(rng, learner))
    assert learner.epsilon == pytest.approx(0.1)
    explored = learner.act(obs, explore=True)
    assert 0.8 < np.mean(explored == greedy) < 0.98  # 0.9 + 0.1/5


def test_target_network_is_copied_every_n_gradient_steps(rng):
    learner = small_learner("mad3qn", target_update_every=3, learning_starts=8)
    for _ in range(2):
        learner.observe(random_transition(rng, learner))
    t0 = learner.get_params(("target",))["target_q.trunk.0.weight"]
    learner.update(), learner.observe(random_transition(rng, learner)), learner.update()
    assert np.array_equal(learner.get_params(("target",))["target_q.trunk.0.weight"], t0)
    learner.observe(random_transition(rng, learner))
    learner.update()  # third gradient step: hard copy
    p = learner.get_params()
    assert learner.grad_steps == 3
    assert np.array_equal(p["target_q.trunk.0.weight"], p["q.trunk.0.weight"])


def test_update_schedule_warmup_and_train_every(rng):
    learner = small_learner("idqn", learning_starts=20, train_every=2, gradient_steps=3)
    learner.observe(random_transition(rng, learner))  # 8 transitions
    assert learner.update() == {}
    learner.observe(random_transition(rng, learner))
    learner.observe(random_transition(rng, learner))  # 24 >= 20
    stats = learner.update()
    assert set(stats) == {"loss", "q", "epsilon"} and learner.grad_steps == 3
    assert learner.update() == {}  # nothing new observed
    learner.observe(random_transition(rng, learner))
    assert learner.update() == {}  # only one tick since the last training call
    learner.observe(random_transition(rng, learner))
    assert learner.update() and learner.grad_steps == 6


def test_huber_and_mse_losses_differ_on_large_errors(rng):
    out = {}
    for loss in ("huber", "mse"):
        learner = small_learner("madqn", seed=3, loss=loss, learning_starts=8)
        tr = random_transition(np.random.default_rng(0), learner)
        learner.observe(Transition(**{**tr.__dict__, "reward": np.full(8, 100.0, np.float32)}))
        out[loss] = learner.update()["loss"]
    assert out["mse"] > 10 * out["huber"]


def test_bad_actions_and_spaces_are_refused(rng):
    learner = small_learner("mad3qn")
    tr = random_transition(rng, learner)
    with pytest.raises(ValueError, match=r"indices in \[0, 5\)"):
        learner.observe(Transition(**{**tr.__dict__, "action": tr.action + 0.5}))
    with pytest.raises(ValueError, match="Discrete"):
        make_learner("idqn", obs_dim=2, action_space=gym.spaces.Box(-1, 1, (2,)), seed=0)


def _ends(learner, b, ended_rows, valid=None, stream=0):
    """B transitions whose rows ``ended_rows`` end their agent's episode (terminated)."""
    obs = np.arange(b * 6, dtype=np.float32).reshape(b, 6)
    term = np.zeros(b, dtype=bool)
    term[list(ended_rows)] = True
    return Transition(
        obs=obs,
        action=np.zeros((b, 1), np.float32),
        reward=np.arange(b, dtype=np.float32),
        next_obs=obs + 1,
        terminated=term,
        truncated=np.zeros(b, dtype=bool),
        valid=None if valid is None else np.asarray(valid, dtype=bool),
        stream=stream,
    )


def test_rows_of_an_agent_out_of_its_episode_are_not_stored():
    learner = small_learner("mad3qn")
    learner.observe(_ends(learner, 4, [], valid=[True, False, True, False]))
    assert len(learner.buffer) == 2
    np.testing.assert_array_equal(learner.buffer.data[:2, learner.buffer.cols["reward"]].ravel(), [0.0, 2.0])
    learner.observe(_ends(learner, 4, [], valid=[False] * 4))
    learner.observe(_ends(learner, 4, []))  # valid=None: every row
    assert len(learner.buffer) == 6 and learner.ticks == 3
    with pytest.raises(ValueError, match=r"Transition.valid: expected shape \[4\]"):
        learner.observe(_ends(learner, 4, [], valid=[True, True]))


def test_epsilon_by_episodes_counts_per_feeding_agent_and_survives_a_checkpoint(tmp_path):
    with pytest.raises(Exception, match="eps_decay_steps"):
        small_learner("mad3qn", eps_decay_episodes=10)  # two schedules at once
    learner = small_learner("mad3qn", eps_start=1.0, eps_end=0.1, eps_decay_steps=0, eps_decay_episodes=10)
    assert learner.epsilon == 1.0
    for stream in (0, 1):  # two agents feed it; each ends 2 episodes, one row of which sits out
        learner.observe(_ends(learner, 4, [0, 1, 2], valid=[True, True, False, True], stream=stream))
    assert learner.episode_ends == 4 and learner.episodes == 2.0
    assert learner.epsilon == pytest.approx(1.0 - 0.9 * 2 / 10)
    for _ in range(50):  # many ticks, no episode end: a schedule in episodes does not move
        learner.observe(_ends(learner, 4, []))
    assert learner.epsilon == pytest.approx(0.82)
    learner.save(tmp_path / "c")
    back = type(learner).load(tmp_path / "c")
    assert back.episodes == 2.0 and back.streams == {0, 1} and back.epsilon == pytest.approx(0.82)


def test_learning_rate_decays_over_episodes_and_reaches_the_optimizer():
    with pytest.raises(Exception, match="lr_end"):
        small_learner("mad3qn", lr_end=0.0)
    constant = small_learner("mad3qn", eps_decay_steps=0, eps_decay_episodes=10)
    learner = small_learner(
        "mad3qn",
        lr=1e-3,
        lr_end=1e-4,
        lr_decay_episodes=4,
        eps_decay_steps=0,
        eps_decay_episodes=10,
        learning_starts=1,
        batch_size=4,
    )
    assert learner.learning_rate == pytest.approx(1e-3)
    for _ in range(2):
        for lrn in (learner, constant):
            lrn.observe(_ends(lrn, 4, [0]))
            lrn.update()
    assert learner.episodes == 2.0 and learner.learning_rate == pytest.approx(1e-3 - 0.9e-3 * 2 / 4)
    assert learner.optimizers["q"].param_groups[0]["lr"] == pytest.approx(learner.learning_rate)
    assert constant.learning_rate == constant.optimizers["q"].param_groups[0]["lr"] == constant.config.lr
    for _ in range(4):
        learner.observe(_ends(learner, 4, [0]))
        learner.update()
    assert learner.learning_rate == pytest.approx(1e-4)  # held at the end
