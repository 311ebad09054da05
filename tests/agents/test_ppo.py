"""PPO / IPPO / MAPPO: GAE, log-probabilities, rollout schedule, centralized value, LR decay."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from fedmarl.agents.learners import Transition, learner_config_cls, make_learner
from fedmarl.agents.learners.ppo import clipped_surrogate, gae
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.agents.conftest import random_transition, small_learner


def test_gae_by_hand():
    gamma, lam = 0.9, 0.8
    r = np.array([[1.0, 1.0], [1.0, 0.0], [1.0, 2.0]])
    v = np.array([[0.5, 1.0], [0.5, 1.0], [0.5, 1.0]])
    nv = np.array([[0.5, 2.0], [0.5, 3.0], [0.5, 1.0]])
    term = np.array([[0, 0], [0, 0], [1, 0]])
    cut = np.array([[0, 0], [0, 1], [1, 1]])  # stream 0 terminates at t=2; stream 1 is truncated at t=1
    adv, ret = gae(r, v, nv, term, cut, gamma, lam)
    # stream 0: d = [0.95, 0.95, 0.5]; A2 = 0.5, A1 = 0.95 + 0.72*0.5 = 1.31, A0 = 0.95 + 0.72*1.31 = 1.8932
    # stream 1: d = [1.8, 1.7, 1.9];   A2 = 1.9, A1 = 1.7 (chain cut),     A0 = 1.8 + 0.72*1.7 = 3.024
    assert adv[:, 0].tolist() == pytest.approx([1.8932, 1.31, 0.5])
    assert adv[:, 1].tolist() == pytest.approx([3.024, 1.7, 1.9])
    assert np.allclose(ret, adv + v)


@settings(max_examples=40, deadline=None)
@given(
    t=st.integers(1, 12), b=st.integers(1, 3), gamma=st.floats(0, 1), lam=st.floats(0, 1), seed=st.integers(0, 10_000)
)
def test_gae_equals_the_sum_of_discounted_deltas(t, b, gamma, lam, seed):
    rng = np.random.default_rng(seed)
    r, v, nv = rng.normal(size=(3, t, b))
    term = rng.random((t, b)) < 0.2
    cut = term | (rng.random((t, b)) < 0.2)
    cut[-1] = True
    adv, _ = gae(r, v, nv, term, cut, gamma, lam)
    delta = r + gamma * (1 - term) * nv - v
    for j in range(b):
        for i in range(t):
            total, k = 0.0, i
            while True:
                total += (gamma * lam) ** (k - i) * delta[k, j]
                if cut[k, j]:
                    break
                k += 1
            assert adv[i, j] == pytest.approx(total, abs=1e-4)


def test_clipped_surrogate_by_hand():
    ratio = torch.tensor([1.5, 0.5, 0.5, 1.1], requires_grad=True)
    adv = torch.tensor([1.0, 1.0, -1.0, 2.0])
    loss = clipped_surrogate(ratio, adv, 0.2)
    # per row: min(1.5, 1.2) = 1.2; min(0.5, 0.8) = 0.5; min(-0.5, -0.8) = -0.8; min(2.2, 2.2) = 2.2
    assert loss.item() == pytest.approx(-(1.2 + 0.5 - 0.8 + 2.2) / 4)
    loss.backward()
    # clipped rows (0 and 2) give no gradient; the others give -adv / 4
    assert ratio.grad.tolist() == pytest.approx([0.0, -0.25, 0.0, -0.5])


def test_categorical_log_prob_and_entropy_match_torch():
    learner = small_learner("mappo")  # MultiDiscrete [3, 4]
    obs = torch.randn(10, 6)
    act = torch.stack([torch.randint(0, 3, (10,)), torch.randint(0, 4, (10,))], dim=1).float()
    logp, ent = learner.log_prob_entropy(obs, act)
    logits = learner.actor(obs)
    d1, d2 = (
        torch.distributions.Categorical(logits=logits[:, :3]),
        torch.distributions.Categorical(logits=logits[:, 3:]),
    )
    assert torch.allclose(logp, d1.log_prob(act[:, 0].long()) + d2.log_prob(act[:, 1].long()), atol=1e-5)
    assert torch.allclose(ent, d1.entropy() + d2.entropy(), atol=1e-5)


def test_gaussian_log_prob_is_pre_squash_density():
    learner = small_learner("ppo", init_log_std=-0.5)
    obs = torch.randn(10, 6)
    act = torch.rand(10, 2) * 1.8 - 0.9
    logp, ent = learner.log_prob_entropy(obs, act)
    d = torch.distributions.Normal(learner.actor(obs), math.exp(-0.5))
    assert torch.allclose(logp, d.log_prob(torch.atanh(act)).sum(-1), atol=1e-5)
    assert torch.allclose(ent, d.entropy().sum(-1), atol=1e-5)


def test_exploring_actions_are_sampled_from_the_policy(rng):
    learner = small_learner("ippo")  # Discrete(5)
    obs = np.repeat(rng.normal(size=(1, 6)).astype(np.float32), 20_000, axis=0)
    a = learner.act(obs, explore=True)
    freq = np.bincount(a[:, 0].astype(int), minlength=5) / len(a)
    probs = torch.softmax(learner.actor(torch.from_numpy(obs[:1])), -1)[0].detach().numpy()
    assert np.allclose(freq, probs, atol=0.015)
    greedy = learner.act(obs[:3], explore=False)
    assert greedy[:, 0].tolist() == [float(np.argmax(probs))] * 3
    cont = small_learner("ppo")
    c = cont.act(rng.normal(size=(1000, 6)).astype(np.float32), explore=True)
    assert c.dtype == np.float32 and np.all(np.abs(c) < 1) and c.std() > 0.3


def test_update_waits_for_a_full_rollout_and_clears_it(rng):
    learner = small_learner("ppo", buffer_size=40)  # 8 streams -> 5 ticks
    for _i in range(4):
        learner.observe(random_transition(rng, learner))
        assert learner.update() == {}
    before = learner.get_params()
    learner.observe(random_transition(rng, learner))
    stats = learner.update()
    assert {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "lr"} <= set(stats)
    assert stats["gradient_steps"] == 2 * 3  # 2 epochs x ceil(40 / 16)
    assert not np.array_equal(before["actor.mean.0.weight"], learner.get_params()["actor.mean.0.weight"])
    assert learner.rollout.t == 0 and learner.update() == {}
    with pytest.raises(ValueError, match="streams"):
        learner.observe(random_transition(rng, learner, b=3))


def test_last_step_and_time_horizon_cut_the_chain(rng):
    learner = small_learner("ppo", buffer_size=8 * 6, time_horizon=4)
    for _ in range(6):
        tr = random_transition(rng, learner)
        learner.observe(Transition(**{**tr.__dict__, "terminated": np.zeros(8, bool), "truncated": np.zeros(8, bool)}))
    cut = learner.rollout.field("cut")[..., 0]
    assert cut.all(axis=1).tolist() == [False, False, False, True, False, True]


def test_mappo_value_is_on_the_state():
    mappo, ippo = small_learner("mappo"), small_learner("ippo")
    assert mappo.get_params()["critic.0.weight"].shape[1] == 9  # state_dim
    assert ippo.get_params()["critic.0.weight"].shape[1] == 6  # obs_dim
    rng = np.random.default_rng(0)
    tr = random_transition(rng, mappo)
    with pytest.raises(ValueError, match="Transition.state is required"):
        mappo.observe(Transition(**{**tr.__dict__, "state": None}))
    assert learner_config_cls("mappo")().centralized_value and not learner_config_cls("ippo")().centralized_value


def test_learning_rate_decays_linearly(rng):
    learner = small_learner("ppo", buffer_size=16, lr=1e-3, lr_decay_steps=64)
    lrs = []
    for _ in range(8):
        learner.observe(random_transition(rng, learner))
        if s := learner.update():
            lrs.append(s["lr"])
    assert lrs == pytest.approx([1e-3 * (1 - 16 / 64), 1e-3 * (1 - 32 / 64), 1e-3 * (1 - 48 / 64), 0.0])


def test_paper_defaults():
    c = learner_config_cls("ppo")()
    assert (
        c.minibatch_size,
        c.buffer_size,
        c.lr,
        c.entropy_coef,
        c.clip,
        c.gae_lambda,
        c.epochs,
        c.hidden,
        c.gamma,
        c.time_horizon,
    ) == (4096, 40_960, 2.5e-4, 3e-3, 0.18, 0.96, 4, (512, 512, 512), 0.995, 512)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        make_learner("ppo", obs_dim=3, action_space=gym.spaces.Box(-2, 2, (1,)), seed=0)


def _with(tr: Transition, **fields) -> Transition:
    return Transition(**{**tr.__dict__, **fields})


def test_a_shared_learner_stacks_its_members_batches_into_one_step(rng):
    """Fed by streams 4 and 1 (in any call order), the rollout step is stream 1's rows, then 4's:
    the same learning as one learner given the stacked batch directly."""
    shared, direct = small_learner("ppo", buffer_size=48), small_learner("ppo", buffer_size=48)
    source = small_learner("ppo", seed=1)  # acts for the transitions (sampling draws from its generator)
    shared.feed_streams([1, 4])
    for _ in range(3):
        a, b = random_transition(rng, source, b=8), random_transition(rng, source, b=8)
        shared.observe(_with(b, stream=4))
        assert shared.rollout is None or shared.rollout.t == len(direct.rollout.field("obs"))  # held, not stored
        shared.observe(_with(a, stream=1))
        from fedmarl.agents.learners.ppo import stack_transitions

        direct.observe(stack_transitions([a, b]))
    assert shared.rollout.streams == 16 and shared.rollout.t == 3
    np.testing.assert_array_equal(shared.rollout.data, direct.rollout.data)
    s1, s2 = shared.update(), direct.update()
    assert s1 == s2 and s1["gradient_steps"] > 0
    for k, v in shared.get_params().items():
        np.testing.assert_array_equal(v, direct.get_params()[k], err_msg=k)
    with pytest.raises(ValueError, match="stream 2 does not feed"):
        shared.observe(_with(a, stream=2))
    shared.observe(_with(a, stream=1))
    with pytest.raises(RuntimeError, match=r"stream 1 fed twice before streams \[4\]"):
        shared.observe(_with(a, stream=1))


def test_rows_nobody_decided_take_no_part_in_the_update(rng):
    """Rows with ``valid`` False (a downed fighter's) may hold anything: the update is the same."""
    a, b = small_learner("ppo", buffer_size=32), small_learner("ppo", buffer_size=32)
    source = small_learner("ppo", seed=1)
    valid = np.array([True, False] * 4)
    for _ in range(4):
        tr = random_transition(rng, source)
        junk = {
            "obs": np.where(valid[:, None], tr.obs, 50.0).astype(np.float32),
            "reward": np.where(valid, tr.reward, 1e4).astype(np.float32),
        }
        a.observe(_with(tr, valid=valid))
        b.observe(_with(tr, valid=valid, **junk))
    adv_rows = a.rollout.field("valid")[..., 0]
    assert adv_rows[:, 1].sum() == 0 and adv_rows[:, 0].all()
    assert (a.rollout.field("cut")[:, 1] == 1).all()  # no chain through a place-holder
    sa, sb = a.update(), b.update()
    assert sa == sb
    assert sa["gradient_steps"] == 2 * 1  # 16 decided rows: one minibatch of 16 per epoch
    for k, v in a.get_params().items():
        np.testing.assert_array_equal(v, b.get_params()[k], err_msg=k)
    nobody = small_learner("ppo", buffer_size=8)
    nobody.observe(_with(random_transition(rng, nobody), valid=np.zeros(8, bool)))
    assert nobody.update()["gradient_steps"] == 0 and nobody.rollout.t == 0


def test_curiosity_pays_for_what_its_forward_model_cannot_predict_yet(rng):
    """Table 1's curiosity: the bonus of transitions whose outcome follows from (o, a) falls as
    the module learns them, while transitions it never saw keep a larger bonus."""
    from fedmarl.agents.learners.curiosity import Curiosity

    g = torch.Generator().manual_seed(0)
    icm = Curiosity(obs_dim=6, act_dim=2, nvec=[], encoding=32, gen=g)
    opt = torch.optim.Adam(icm.parameters(), lr=3e-3)
    obs = torch.from_numpy(rng.normal(size=(256, 6)).astype(np.float32))
    act = torch.from_numpy(rng.uniform(-1, 1, size=(256, 2)).astype(np.float32))
    nxt = obs.clone()
    nxt[:, :2] += act  # a world where the action moves the first two coordinates
    before = icm.bonus(obs, act, nxt).mean().item()
    for _ in range(300):
        opt.zero_grad()
        icm.loss(obs, act, nxt).backward()
        opt.step()
    after = icm.bonus(obs, act, nxt).mean().item()
    unseen = icm.bonus(obs, act, torch.from_numpy(rng.normal(size=(256, 6)).astype(np.float32))).mean().item()
    assert after < 0.5 * before and unseen > 2 * after
    # Categorical actions: one-hot inputs, cross-entropy for the inverse model.
    cat = Curiosity(obs_dim=6, act_dim=2, nvec=[3, 2], encoding=16, gen=g)
    a = torch.tensor([[0.0, 1.0], [2.0, 0.0]])
    assert cat.bonus(obs[:2], a, nxt[:2]).shape == (2,) and torch.isfinite(cat.loss(obs[:2], a, nxt[:2]))


def test_ppo_adds_the_curiosity_bonus_and_trains_the_module_with_the_critic(rng):
    off = small_learner("ppo", buffer_size=16, curiosity_strength=0.0)
    on = small_learner("ppo", buffer_size=16, curiosity_strength=0.5, curiosity_encoding=16)
    assert "curiosity" not in off.nets and on.get_params("actor").keys() == off.get_params("actor").keys()
    for k, v in off.get_params().items():  # built last: actor and critic start from the same draws
        np.testing.assert_array_equal(v, on.get_params()[k], err_msg=k)
    assert any(k.startswith("curiosity.") for k in on.get_params("critic"))  # federated with the critic
    before = {k: v.copy() for k, v in on.get_params("critic").items() if k.startswith("curiosity.")}
    source = small_learner("ppo", seed=1)
    for _ in range(2):
        on.observe(random_transition(rng, source))
    stats = on.update()
    assert stats["curiosity_bonus"] > 0 and stats["curiosity_loss"] > 0
    assert any(not np.array_equal(v, on.get_params("critic")[k]) for k, v in before.items())
    # The bonus joins the rewards the value learns: other targets than without it.
    off2 = small_learner("ppo", buffer_size=16, curiosity_strength=0.0)
    rng2 = np.random.default_rng(1234)
    src2 = small_learner("ppo", seed=1)
    on2 = small_learner("ppo", buffer_size=16, curiosity_strength=0.5, curiosity_encoding=16)
    for _ in range(2):
        tr = random_transition(rng2, src2)
        off2.observe(tr)
        on2.observe(tr)
    assert off2.update()["value_loss"] != on2.update()["value_loss"]


@pytest.mark.parametrize(
    "space",
    [gym.spaces.Box(-1, 1, (2,)), gym.spaces.MultiDiscrete([3, 4])],
    ids=["gaussian", "categorical"],
)
def test_a_sampled_policy_draws_as_ppo_acts_in_training(space):
    """`fedmarl eval --sample` (agents.policy.SampledPolicy) flies the learner's own exploring
    draw: the same generator seed gives the bits of `PPOLearner.act(explore=True)`, and the
    draws differ from the greedy mode."""
    from fedmarl.agents.policy import SampledPolicy

    learner = make_learner("ppo", obs_dim=5, action_space=space, seed=3, hidden=[16, 16])
    with torch.no_grad():  # away from the initial near-zero outputs, so draws and modes differ
        for p in learner.actor.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(1)) * 0.5)
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 5)).astype(np.float32)
    sampled = SampledPolicy(learner.policy, seed=11)
    learner.torch_gen = torch.Generator().manual_seed(11)
    for _ in range(3):
        assert sampled(obs).tobytes() == learner.act(obs, explore=True).tobytes()
    assert not np.array_equal(sampled(obs), learner.policy.act(obs))
    again = SampledPolicy(learner.policy, seed=11)
    assert again(obs).tobytes() == SampledPolicy(learner.policy, seed=11)(obs).tobytes()


def test_a_deterministic_policy_has_nothing_to_sample():
    from fedmarl.agents.policy import SampledPolicy

    q = make_learner("mad3qn", obs_dim=4, action_space=gym.spaces.Discrete(3), seed=0)
    with pytest.raises(ValueError, match="'q_argmax' policy is deterministic"):
        SampledPolicy(q.policy, seed=0)
