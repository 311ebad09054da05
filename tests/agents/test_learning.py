"""Learning tests (slow): each learner solves a small task within a stated budget.

Run with ``pytest tests/agents/test_learning.py -m slow``. Budgets are environment steps
(transitions); a learner passes at the first evaluation that reaches the threshold. Every
run is seeded, so a pass or a failure is reproducible on the same torch build.

- DQN family (mad3qn, madqn; d3qn / idqn are the same math): CartPole-v1, mean greedy return
  >= 195 over 20 episodes, within 60k steps.
- PPO: CartPole-v1 (same threshold) within 200k steps; ``point_v0`` (below, continuous) mean
  greedy return >= -6 over 20 episodes (uniform random actions ~ -24, moving straight to
  the origin ~ -2.4) within 250k steps.
- MATD3 and MADDPG: ``meet_v0`` (below, two agents, cooperative, continuous) mean final
  distance <= 0.15 over 20 episodes (uniform random actions ~ 1.15) within 60k steps per agent.

Each test first checks that the untrained learner is far from the threshold (on CartPole its
exploring policy: an untrained greedy net can already balance ~130 steps by chance), so a
pass means something was learned.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from fedmarl.agents.learners import Transition, make_learner

pytestmark = pytest.mark.slow
torch.set_num_threads(1)


# ----------------------------------------------------------------------------- tiny envs


class PointEnv:
    """``point_v0``: W worlds of a point in the plane that must reach the origin and stay.

    obs = position (2); action = velocity in [-1, 1]^2, ``p += 0.1 a``; reward ``-|p|``;
    start uniform in [-1, 1]^2; truncated after 30 steps.
    """

    obs_dim, horizon = 2, 30
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, worlds: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.w = worlds
        self.p = self.rng.uniform(-1, 1, (worlds, 2))
        self.t = np.zeros(worlds, int)

    def step(self, a: np.ndarray):
        self.p = np.clip(self.p + 0.1 * a, -2, 2)
        self.t += 1
        r = -np.linalg.norm(self.p, axis=1)
        trunc = self.t >= self.horizon
        final = self.p.astype(np.float32)
        self.p[trunc] = self.rng.uniform(-1, 1, (int(trunc.sum()), 2))
        self.t[trunc] = 0
        return final, r, np.zeros(self.w, bool), trunc


class MeetEnv:
    """``meet_v0``: W worlds of two points that must meet (a cooperative, shared reward).

    obs_i = (p_i, p_j − p_i); state_i = (p_i, p_j) (ego first); action_i = velocity in
    [-1, 1]^2, ``p_i += 0.1 a_i``; both get ``-|p_0 − p_1|``; truncated after 25 steps.
    """

    obs_dim = state_dim = 4
    horizon = 25

    def __init__(self, worlds: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.w = worlds
        self.p = self.rng.uniform(-1, 1, (worlds, 2, 2))
        self.t = np.zeros(worlds, int)

    def obs(self, i: int) -> np.ndarray:
        j = 1 - i
        return np.concatenate([self.p[:, i], self.p[:, j] - self.p[:, i]], 1).astype(np.float32)

    def state(self, i: int) -> np.ndarray:
        return np.concatenate([self.p[:, i], self.p[:, 1 - i]], 1).astype(np.float32)

    def step(self, a0: np.ndarray, a1: np.ndarray):
        self.p = np.clip(self.p + 0.1 * np.stack([a0, a1], 1), -1.5, 1.5)
        self.t += 1
        dist = np.linalg.norm(self.p[:, 0] - self.p[:, 1], axis=1)
        return -dist, dist, self.t >= self.horizon

    def reset_done(self, done: np.ndarray) -> None:
        self.p[done] = self.rng.uniform(-1, 1, (int(done.sum()), 2, 2))
        self.t[done] = 0


# ----------------------------------------------------------------------------- loops


def evaluate_gym(learner, env_id: str, episodes: int = 20, explore: bool = False) -> float:
    env = gym.make(env_id)
    total = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=10_000 + k)
        done = False
        while not done:
            a = learner.act(obs[None].astype(np.float32), explore=explore)[0]
            obs, r, term, trunc, _ = env.step(int(a[0]))
            total += r
            done = term or trunc
    return total / episodes


def train_gym(
    learner, env_id: str, worlds: int, budget: int, eval_every: int, threshold: float, seed: int
) -> tuple[int, float]:
    """Train on ``worlds`` copies of a discrete gymnasium env; returns (steps used, best eval)."""
    envs = [gym.make(env_id) for _ in range(worlds)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]).astype(np.float32)
    best, steps, next_eval = -np.inf, 0, eval_every
    while steps < budget:
        act = learner.act(obs, explore=True)
        nxt, rew = np.empty_like(obs), np.empty(worlds, np.float32)
        term, trunc = np.zeros(worlds, bool), np.zeros(worlds, bool)
        after = np.empty_like(obs)
        for i, e in enumerate(envs):
            o, r, te, tr, _ = e.step(int(act[i, 0]))
            nxt[i], rew[i], term[i], trunc[i] = o, r, te, tr
            after[i] = e.reset()[0] if (te or tr) else o
        learner.observe(Transition(obs=obs, action=act, reward=rew, next_obs=nxt, terminated=term, truncated=trunc))
        learner.update()
        obs = after
        steps += worlds
        if steps >= next_eval:
            next_eval += eval_every
            best = max(best, evaluate_gym(learner, env_id))
            if best >= threshold:
                break
    return steps, best


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("algo", ["mad3qn", "madqn"])
def test_dqn_family_solves_cartpole(algo):
    learner = make_learner(
        algo,
        obs_dim=4,
        action_space=gym.spaces.Discrete(2),
        seed=0,
        lr=5e-4,
        gamma=0.99,
        batch_size=64,
        buffer_size=50_000,
        learning_starts=1_000,
        target_update_every=250,
        eps_decay_steps=10_000,
    )
    assert evaluate_gym(learner, "CartPole-v1", explore=True) < 100
    steps, best = train_gym(learner, "CartPole-v1", worlds=1, budget=60_000, eval_every=2_500, threshold=195, seed=0)
    print(f"{algo}: CartPole-v1 mean return {best:.1f} after {steps} steps")
    assert best >= 195


def test_ppo_solves_cartpole():
    learner = make_learner(
        "ppo",
        obs_dim=4,
        action_space=gym.spaces.Discrete(2),
        seed=0,
        hidden=(64, 64),
        lr=2.5e-4,
        lr_decay_steps=200_000,
        gamma=0.99,
        gae_lambda=0.95,
        clip=0.2,
        entropy_coef=0.01,
        buffer_size=1_024,
        minibatch_size=256,
        epochs=4,
        time_horizon=1_000_000,
    )
    assert evaluate_gym(learner, "CartPole-v1", explore=True) < 100
    steps, best = train_gym(learner, "CartPole-v1", worlds=8, budget=200_000, eval_every=8_192, threshold=195, seed=0)
    print(f"ppo: CartPole-v1 mean return {best:.1f} after {steps} steps")
    assert best >= 195


def evaluate_point(learner, episodes: int = 20) -> float:
    env = PointEnv(episodes, seed=999)
    total = np.zeros(episodes)
    for _ in range(env.horizon):
        _, r, _, _ = env.step(learner.act(env.p.astype(np.float32), explore=False))
        total += r
    return float(total.mean())


def test_ppo_solves_a_continuous_point_task():
    learner = make_learner(
        "ppo",
        obs_dim=2,
        action_space=PointEnv.space,
        seed=0,
        hidden=(64, 64),
        lr=1e-3,
        lr_decay_steps=0,
        gamma=0.95,
        gae_lambda=0.95,
        clip=0.2,
        entropy_coef=0.0,
        buffer_size=2_048,
        minibatch_size=256,
        epochs=10,
        init_log_std=-0.5,
    )
    assert evaluate_point(learner) < -12
    env = PointEnv(16, seed=0)
    best, steps = -np.inf, 0
    while steps < 250_000 and best < -6:
        obs = env.p.astype(np.float32)
        a = learner.act(obs, explore=True)
        nxt, r, term, trunc = env.step(a)
        learner.observe(Transition(obs=obs, action=a, reward=r, next_obs=nxt, terminated=term, truncated=trunc))
        if learner.update():
            best = max(best, evaluate_point(learner))
        steps += env.w
    print(f"ppo: point_v0 mean return {best:.2f} after {steps} steps")
    assert best >= -6


def evaluate_meet(learners, episodes: int = 20) -> float:
    env = MeetEnv(episodes, seed=999)
    for _ in range(env.horizon):
        _, dist, _ = env.step(*(lrn.act(env.obs(i), explore=False) for i, lrn in enumerate(learners)))
    return float(dist.mean())


@pytest.mark.parametrize("algo", ["matd3", "maddpg"])
def test_matd3_and_maddpg_learn_to_meet(algo):
    kw = dict(obs_dim=4, action_space=gym.spaces.Box(-1, 1, (2,), np.float32), state_dim=4, n_agents=2)
    cfg = dict(batch_size=256, learning_starts=2_000, buffer_size=100_000, actor_lr=1e-3, gamma=0.9)
    learners = [make_learner(algo, seed=s, **kw, **cfg) for s in (0, 1)]
    assert evaluate_meet(learners) > 0.5
    env = MeetEnv(8, seed=0)
    best, steps = np.inf, 0
    while steps < 60_000 and best > 0.15:
        obs = [env.obs(i) for i in range(2)]
        state = [env.state(i) for i in range(2)]
        acts = [lrn.act(obs[i], explore=True) for i, lrn in enumerate(learners)]
        r, _, trunc = env.step(*acts)
        nobs = [env.obs(i) for i in range(2)]
        nstate = [env.state(i) for i in range(2)]
        term = np.zeros(env.w, bool)
        for i, lrn in enumerate(learners):
            j = 1 - i
            lrn.observe(
                Transition(
                    obs=obs[i],
                    action=acts[i],
                    reward=r,
                    next_obs=nobs[i],
                    terminated=term,
                    truncated=trunc,
                    state=state[i],
                    joint_action=np.stack([acts[i], acts[j]], 1),
                    next_state=nstate[i],
                    next_joint_obs=np.stack([nobs[i], nobs[j]], 1),
                )
            )
            lrn.update()
        env.reset_done(trunc)
        steps += env.w
        if steps % 4_000 == 0:
            best = min(best, evaluate_meet(learners))
    print(f"{algo}: meet_v0 mean final distance {best:.3f} after {steps} steps per agent")
    assert best <= 0.15
