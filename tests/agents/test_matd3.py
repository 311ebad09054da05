"""MATD3 / MADDPG: the clipped double-Q target, and that the two differ only where they should."""

import math

import numpy as np
import pytest
import torch
from fedmarl.agents.learners import Transition, make_learner

from tests.agents.conftest import BOX1, random_transition, small_learner


def tiny(algo: str, **kw):
    """obs 1, act 1, state 1, 2 agents, one hidden unit: outputs computable by hand."""
    return make_learner(
        algo,
        obs_dim=1,
        action_space=BOX1,
        state_dim=1,
        n_agents=2,
        seed=0,
        actor_hidden=(1,),
        critic_hidden=(1,),
        gamma=0.95,
        **kw,
    )


def set_tiny_targets(learner):
    p = {
        # target actor: a = tanh(1 * relu(1 * o))
        "target_actor.0.weight": [[1.0]],
        "target_actor.0.bias": [0.0],
        "target_actor.2.weight": [[1.0]],
        "target_actor.2.bias": [0.0],
        # target critic 1: Q1' = 2 * relu(s' + a0 + a1)
        "target_critic1.0.weight": [[1.0, 1.0, 1.0]],
        "target_critic1.0.bias": [0.0],
        "target_critic1.2.weight": [[2.0]],
        "target_critic1.2.bias": [0.0],
    }
    if "target_critic2.0.weight" in learner.get_params():
        # target critic 2: Q2' = relu(s') + 0.5
        p.update(
            {
                "target_critic2.0.weight": [[1.0, 0.0, 0.0]],
                "target_critic2.0.bias": [0.0],
                "target_critic2.2.weight": [[1.0]],
                "target_critic2.2.bias": [0.5],
            }
        )
    learner.set_params({k: np.asarray(v, np.float32) for k, v in p.items()})


def test_clipped_double_q_target_by_hand():
    learner = tiny("matd3", target_noise=0.0)
    set_tiny_targets(learner)
    r = torch.tensor([[1.0], [0.0], [1.0]])
    term = torch.tensor([[0.0], [0.0], [1.0]])
    s_next = torch.tensor([[0.3], [0.1], [0.3]])
    o_next = torch.tensor([[[0.5], [-1.0]], [[0.0], [0.0]], [[0.5], [-1.0]]])
    y = learner.td_target(r, term, s_next, o_next)
    # row 0: a' = (tanh .5, tanh 0); Q1' = 2 (0.3 + 0.46212) = 1.52423, Q2' = 0.8 -> min 0.8 -> y = 1 + 0.95 * 0.8
    # row 1: a' = (0, 0); Q1' = 0.2, Q2' = 0.6 -> min 0.2 -> y = 0 + 0.95 * 0.2
    # row 2: terminated -> y = r
    assert y[:, 0].tolist() == pytest.approx([1.76, 0.19, 1.0], abs=1e-6)


def test_weighted_double_q_target_mixes_the_min_and_the_max_by_hand():
    q1, q2 = 2.0 * (0.3 + math.tanh(0.5)), 0.8  # row 0 of the test above: max and min
    for beta in (0.0, 0.25, 1.0):
        learner = tiny("matd3", target_noise=0.0, twin_min_weight=beta)
        set_tiny_targets(learner)
        y = learner.td_target(
            torch.tensor([[1.0]]), torch.tensor([[0.0]]), torch.tensor([[0.3]]), torch.tensor([[[0.5], [-1.0]]])
        )
        assert y.item() == pytest.approx(1.0 + 0.95 * (beta * q2 + (1 - beta) * q1), abs=1e-6)


@pytest.mark.parametrize("kw", [{"twin_min_weight": 1.5}, {"twin_min_weight": 0.5, "twin_critics": False}])
def test_a_twin_min_weight_without_twins_or_out_of_range_is_refused(kw):
    with pytest.raises(ValueError, match="twin_min_weight"):
        tiny("matd3", **kw)


def test_maddpg_target_uses_the_single_critic_by_hand():
    learner = tiny("maddpg")
    set_tiny_targets(learner)
    y = learner.td_target(
        torch.tensor([[1.0]]), torch.tensor([[0.0]]), torch.tensor([[0.3]]), torch.tensor([[[0.5], [-1.0]]])
    )
    assert y.item() == pytest.approx(1.0 + 0.95 * 2.0 * (0.3 + math.tanh(0.5)), abs=1e-6)


def test_target_policy_smoothing_is_clipped_noise():
    learner = tiny("matd3", target_noise=10.0, target_noise_clip=0.1)
    set_tiny_targets(learner)
    o_next = torch.full((4000, 2, 1), 0.2)
    clean = math.tanh(0.2)
    na = learner.target_actions(o_next)
    d = na - clean
    assert d.abs().max() <= 0.1 + 1e-6
    assert (d.abs() > 0.0999).float().mean() > 0.98  # sigma >> clip: nearly every draw is clipped
    assert 0.4 < (d > 0).float().mean() < 0.6
    off = tiny("matd3", target_noise=0.0)
    set_tiny_targets(off)
    assert torch.allclose(off.target_actions(o_next), torch.full((4000, 2), clean))


def test_homogeneous_target_uses_own_target_actor_on_every_agent():
    learner = small_learner("matd3", target_noise=0.0)
    o = torch.randn(5, 3, 6)
    na = learner.target_actions(o)
    with torch.no_grad():
        expected = torch.cat([learner.target_actor(o[:, j]) for j in range(3)], dim=1)
    assert torch.allclose(na, expected)


def feed(learners, n_ticks, seed=7):
    rng = np.random.default_rng(seed)
    probe = learners[0]
    batches = [random_transition(rng, probe, b=16, explore=False) for _ in range(n_ticks)]
    for tr in batches:
        for lrn in learners:
            lrn.observe(tr)


def test_maddpg_and_matd3_share_the_start_and_differ_only_in_the_switches():
    td3, ddpg = small_learner("matd3", seed=5), small_learner("maddpg", seed=5)
    pt, pd = td3.get_params(), ddpg.get_params()
    assert set(pd) == {k for k in pt if "critic2" not in k}
    for k in pd:
        assert np.array_equal(pt[k], pd[k]), k
    cfg_t, cfg_d = td3.config.to_dict(), ddpg.config.to_dict()
    assert {k for k in cfg_t if cfg_t[k] != cfg_d[k]} == {"twin_critics", "policy_delay", "target_noise"}


def test_matd3_with_switches_off_equals_maddpg_bit_for_bit():
    # twin critics kept but made identical (critic2 := critic1), no delay, no smoothing:
    # min(Q, Q) = Q, so every remaining difference would be a bug in the shared code path.
    td3 = small_learner("matd3", seed=5, policy_delay=1, target_noise=0.0)
    ddpg = small_learner("maddpg", seed=5)
    p = td3.get_params()
    td3.set_params({k.replace("critic1", "critic2"): v for k, v in p.items() if "critic1" in k})
    feed([td3, ddpg], 4)
    for _ in range(6):
        assert td3.update() and ddpg.update()
        feed([td3, ddpg], 1, seed=_)
    pt, pd = td3.get_params(), ddpg.get_params()
    for k in pd:
        assert np.array_equal(pt[k], pd[k]), k


def test_policy_delay_and_target_updates():
    td3 = small_learner("matd3", seed=1)
    ddpg = small_learner("maddpg", seed=1)
    feed([td3, ddpg], 4)
    a0, t0 = td3.get_params(("actor", "target")), ddpg.get_params(("actor", "target"))
    td3.update(), ddpg.update()
    a1, t1 = td3.get_params(("actor", "target")), ddpg.get_params(("actor", "target"))
    # MATD3 (d = 2): the first update touches critics only; MADDPG moves actor and targets at once
    assert all(np.array_equal(a0[k], a1[k]) for k in a0)
    assert not np.array_equal(t0["actor.0.weight"], t1["actor.0.weight"])
    assert not np.array_equal(t0["target_actor.0.weight"], t1["target_actor.0.weight"])
    feed([td3], 1)
    td3.update()
    a2 = td3.get_params(("actor", "target"))
    assert not np.array_equal(a1["actor.0.weight"], a2["actor.0.weight"])
    # soft update: target moved by tau toward the (updated) online net
    tau = td3.config.tau
    expected = (1 - tau) * a1["target_actor.0.weight"] + tau * a2["actor.0.weight"]
    assert np.allclose(a2["target_actor.0.weight"], expected, atol=1e-6)
    assert td3.critic_updates == 2 and td3.actor_updates == 1


def test_critic_regresses_on_the_reward_and_actor_ascends_q():
    # gamma = 0: the target is the reward itself, a fixed regression problem for the critics.
    td3 = small_learner("matd3", seed=2, gamma=0.0, critic_lr=3e-3, actor_lr=3e-3)
    rng = np.random.default_rng(0)
    for _ in range(8):
        tr = random_transition(rng, td3, b=32, explore=False)
        # reward depends on the joint action: the actor should learn to push a_0 towards +1
        td3.observe(Transition(**{**tr.__dict__, "reward": tr.joint_action[:, 0, 0].astype(np.float32)}))
    first = td3.update()["critic_loss"]
    for _ in range(300):
        td3._step()
    last = td3._step()["critic_loss"]
    assert last < 0.2 * first
    obs = rng.normal(size=(256, 6)).astype(np.float32)
    assert td3.act(obs, explore=False)[:, 0].mean() > 0.5


def test_observe_checks_ego_first_and_required_fields(rng):
    learner = small_learner("matd3")
    tr = random_transition(rng, learner)
    bad = Transition(**{**tr.__dict__, "joint_action": tr.joint_action[:, ::-1].copy()})
    with pytest.raises(ValueError, match="ego first"):
        learner.observe(bad)
    with pytest.raises(ValueError, match="Transition.state is required"):
        learner.observe(Transition(**{**tr.__dict__, "state": None}))
    with pytest.raises(ValueError, match=r"Transition.next_joint_obs: expected shape \[8, 3, 6\]"):
        learner.observe(Transition(**{**tr.__dict__, "next_joint_obs": tr.next_joint_obs[:, :2]}))


def test_exploration_noise_is_bounded_and_reset_on_episode_end(rng):
    learner = small_learner("matd3", noise_sigma=0.5)
    obs = rng.normal(size=(4, 6)).astype(np.float32)
    greedy = learner.act(obs, explore=False)
    noisy = learner.act(obs, explore=True)
    assert noisy.dtype == np.float32 and noisy.shape == (4, 2)
    assert np.all(np.abs(noisy) <= 1.0) and not np.array_equal(noisy, greedy)
    tr = random_transition(rng, learner, b=4)
    tr = Transition(
        **{**tr.__dict__, "terminated": np.array([True, False, False, False]), "truncated": np.zeros(4, bool)}
    )
    learner.observe(tr)
    assert np.all(learner.noise.x[0] == 0) and np.any(learner.noise.x[1] != 0)


def test_bad_action_space_is_refused():
    import gymnasium as gym

    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        make_learner("matd3", obs_dim=3, action_space=gym.spaces.Box(-2, 2, (1,)), state_dim=3, n_agents=1, seed=0)
    with pytest.raises(ValueError, match="Box"):
        make_learner("maddpg", obs_dim=3, action_space=gym.spaces.Discrete(3), state_dim=3, n_agents=1, seed=0)
    with pytest.raises(ValueError, match="state_dim"):
        make_learner("matd3", obs_dim=3, action_space=BOX1, state_dim=0, n_agents=1, seed=0)


def test_each_stream_explores_with_its_own_noise_process(rng, tmp_path):
    """One learner fed by three agents (learner.shared): agent k's OU state moves only when
    agent k acts and resets only when agent k's episode ends, as if it had the learner alone."""
    from fedmarl.agents.learners import load_learner

    learner = small_learner("matd3", noise_sigma=0.5)
    obs = rng.normal(size=(2, 6)).astype(np.float32)
    for _ in range(5):
        learner.act(obs, explore=True, stream=0)
    x0 = learner.noises[0].x.copy()
    learner.act(obs, explore=True, stream=2)  # a new stream starts at mu, and stream 0 stays
    np.testing.assert_array_equal(learner.noises[0].x, x0)
    assert set(learner.noises) == {0, 2}
    # OU from mu after one step is sigma * eps: the same size as stream 0's first step, not its state.
    assert np.abs(learner.noises[2].x).max() < 4 * 0.5
    tr = random_transition(rng, learner, b=2, explore=False)  # greedy: draws no noise
    ended = Transition(
        **{**tr.__dict__, "terminated": np.array([True, True]), "truncated": np.zeros(2, bool), "stream": 2}
    )
    learner.observe(ended)
    assert np.all(learner.noises[2].x == 0) and np.array_equal(learner.noises[0].x, x0)
    learner.save(tmp_path / "s")
    again = load_learner(tmp_path / "s")
    assert set(again.noises) == {0, 2} and np.array_equal(again.noises[0].x, x0)


def test_a_checkpoint_from_before_streams_gives_its_noise_to_the_agent_that_acts(rng, tmp_path):
    from fedmarl.agents.checkpoint import read_arrays, read_meta, write_checkpoint
    from fedmarl.agents.learners import load_learner

    learner = small_learner("matd3", noise_sigma=0.5)
    obs = rng.normal(size=(2, 6)).astype(np.float32)
    for _ in range(3):
        learner.act(obs, explore=True, stream=1)
    x1 = learner.noises[1].x.copy()
    learner.save(tmp_path / "new")
    arrays = {k.replace("extra.noise.1.", "extra.noise."): v for k, v in read_arrays(tmp_path / "new").items()}
    meta = {k: v for k, v in read_meta(tmp_path / "new").items() if k not in ("format", "version")}
    write_checkpoint(tmp_path / "old", arrays, meta)  # the layout of the previous version
    old = load_learner(tmp_path / "old")
    old.act(obs, explore=False, stream=1)  # no noise drawn: nothing claimed yet
    assert old.noises == {}
    old.act(obs, explore=True, stream=1)
    fresh = load_learner(tmp_path / "new")
    fresh.act(obs, explore=True, stream=1)
    np.testing.assert_array_equal(old.noises[1].x, fresh.noises[1].x)
    assert not np.array_equal(old.noises[1].x, x1)  # it moved on from the saved state


def _subset(tr: Transition, rows) -> Transition:
    """The transitions ``rows`` of ``tr`` alone (every field cut, valid dropped)."""
    cut = {k: (v[rows] if isinstance(v, np.ndarray) else v) for k, v in tr.__dict__.items()}
    return Transition(**{**cut, "valid": None})


def test_rows_marked_invalid_never_reach_the_replay_or_the_critic(rng):
    """A batch whose invalid rows carry absurd rewards, observations and ends learns exactly what
    the valid rows alone learn: same replay bytes, same parameters after the updates."""
    a, b = small_learner("matd3"), small_learner("matd3")
    for tick in range(20):
        tr = random_transition(rng, a, b=6, explore=False)
        valid = np.array([True, False, True, False, tick % 2 == 0, False])
        absurd = ~valid
        tr = Transition(
            **{
                **tr.__dict__,
                "reward": np.where(absurd, 1e9, tr.reward).astype(np.float32),
                "obs": np.where(absurd[:, None], 1e6, tr.obs).astype(np.float32),
                "terminated": absurd,  # the invalid rows' ends reset no noise
                "joint_action": np.where(absurd[:, None, None], 7.0, tr.joint_action).astype(np.float32),
                "valid": valid,
            }
        )
        a.act(tr.obs, explore=True, decide=valid)  # the noise moves alike in both
        b.act(tr.obs, explore=True, decide=valid)
        a.observe(tr)
        b.observe(_subset(tr, np.nonzero(valid)[0]))
        a.update(), b.update()
    assert len(a.buffer) == len(b.buffer) == 20 * 2 + 10
    assert a.buffer.data.tobytes() == b.buffer.data.tobytes() and a.buffer.data.max() < 1e5
    assert a.critic_updates > 0 and a.ticks == b.ticks == 20
    pa, pb = a.get_params(), b.get_params()
    assert all(pa[k].tobytes() == pb[k].tobytes() for k in pa)
    assert np.all(a.noise.x[4] != 0)  # row 4 decides at even ticks; its invalid "ends" did not reset it


def test_ou_noise_advances_only_the_rows_that_decide(rng):
    """An OU row moves once per decision of its world (``act(..., decide=)``): a row that does not
    decide keeps its state, and the one that does moves as it would at every tick."""
    from fedmarl.agents.noise import OUNoise

    ref, held = OUNoise(2, theta=0.15, sigma=0.2), OUNoise(2, theta=0.15, sigma=0.2)
    g_ref, g_held = np.random.default_rng(3), np.random.default_rng(3)
    for step in range(8):
        decide = np.array([True, step % 4 == 0, False])
        x0 = held.x.copy() if held.x.shape[0] else np.zeros((3, 2))
        out = held.sample(3, g_held, rows=decide)
        full = ref.sample(3, g_ref)
        np.testing.assert_array_equal(out[0], full[0])  # the same draws as every-tick stepping
        np.testing.assert_array_equal(held.x[~decide], x0[~decide])
    assert np.all(held.x[2] == 0) and np.any(held.x[1] != 0) and not np.array_equal(held.x[1], ref.x[1])
    learner = small_learner("matd3", noise_sigma=0.5)
    obs = rng.normal(size=(3, 6)).astype(np.float32)
    learner.act(obs, explore=True)
    before = learner.noise.x.copy()
    learner.act(obs, explore=True, decide=np.array([False, True, False]))
    after = learner.noise.x
    assert np.array_equal(after[[0, 2]], before[[0, 2]]) and not np.array_equal(after[1], before[1])


def test_exploration_sigma_decays_over_episodes_per_agent_and_survives_a_checkpoint(rng, tmp_path):
    """noise_decay_episodes: σ from noise_sigma to noise_sigma_end, linear in the episodes each
    feeding agent has finished (two streams ending 2 episodes each = 2 episodes), and the noise
    drawn is that σ's; a checkpoint keeps where the schedule is."""
    from fedmarl.agents.learners import load_learner

    learner = small_learner("matd3", noise_sigma=0.5, noise_sigma_end=0.1, noise_decay_episodes=4)
    assert learner.noise_sigma == 0.5
    tr = random_transition(rng, learner, b=4, explore=False)
    two_end = np.array([True, True, False, False])
    for stream in (0, 1):
        learner.observe(Transition(**{**tr.__dict__, "terminated": two_end, "stream": stream}))
    assert learner.episodes == 2.0 and math.isclose(learner.noise_sigma, 0.3)
    # Rows that decided nothing end nothing: their ends do not count.
    valid = np.array([False, False, True, True])
    learner.observe(Transition(**{**tr.__dict__, "terminated": two_end, "stream": 0, "valid": valid}))
    assert learner.episodes == 2.0
    # The OU process from μ after one step is σ·ε: the draw scales with the scheduled σ.
    obs = rng.normal(size=(4096, 6)).astype(np.float32)
    noisy, greedy = learner.act(obs, explore=True, stream=5), learner.act(obs, explore=False)
    inside = np.abs(greedy) < 0.1  # far from the clip at ±1
    assert math.isclose(float((noisy - greedy)[inside].std()), 0.3, rel_tol=0.05)
    learner.save(tmp_path / "s")
    assert math.isclose(load_learner(tmp_path / "s").noise_sigma, 0.3)
    for stream in (0, 1):
        for _ in range(3):
            learner.observe(Transition(**{**tr.__dict__, "terminated": two_end, "stream": stream}))
    assert learner.noise_sigma == 0.1  # past the schedule: its end


def test_a_constant_sigma_is_the_default_and_a_bad_schedule_is_refused():
    from fedmarl.agents.learners.configs import LearnerConfigError

    assert small_learner("matd3", noise_sigma=0.5).noise_sigma == 0.5
    for kw, name in (
        ({"noise_decay_episodes": -1}, "noise_decay_episodes"),
        ({"noise_sigma_end": -0.1}, "noise_sigma_end"),
    ):
        with pytest.raises(LearnerConfigError, match=name):
            small_learner("matd3", **kw)
