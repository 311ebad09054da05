"""Milliseconds per learner update and per policy inference, one CPU thread, papers' sizes.

    .venv/bin/python benchmarks/bench_learners.py [--quick]

Sizes (the papers' networks and batches; observation/state widths are this project's
scenarios or, where those are not fixed yet, stated guesses):
- MATD3 / MADDPG (000 Table 4): 3 defenders, obs 16, state 20, act 2, batch 512,
  actor FC64-FC64, critics FC128-FC128. One update = one gradient step (critics, plus actor
  and targets every ``policy_delay`` steps), i.e. what the runtime does on every tick.
- DQN family (001 Table 1): obs 52 (6K + 4, K = 8), 9 actions, batch 256, FC128-FC64 (+ streams).
- PPO family (002 Table 1): obs 41, state 60 (MAPPO), 3 × 512 tanh, minibatch 4096; one
  gradient step on a minibatch, and one full update (buffer 40960 × 4 epochs = 40 steps).
Inference: ``act(obs[16], explore=False)`` through the learner and through ``Policy.load``.
Each figure is the median over repeats of the mean time of a block of calls.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
from fedmarl.agents.learners import Transition, make_learner
from fedmarl.agents.policy import Policy

torch.set_num_threads(1)


def timed(fn, *, block: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean ms of ``block`` calls (after one warm-up block)."""
    for _ in range(max(1, block // 4)):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(block):
            fn()
        out.append((time.perf_counter() - t) / block * 1e3)
    return statistics.median(out)


def transitions(rng, n, obs_dim, act, state_dim, n_agents):
    ja = (
        np.concatenate([act[:, None], rng.uniform(-1, 1, (n, n_agents - 1, act.shape[1])).astype(np.float32)], 1)
        if n_agents > 1
        else act[:, None]
    )
    return Transition(
        obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        action=act,
        reward=rng.normal(size=n).astype(np.float32),
        next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminated=rng.random(n) < 0.01,
        truncated=np.zeros(n, bool),
        state=rng.normal(size=(n, state_dim)).astype(np.float32),
        joint_action=ja,
        next_state=rng.normal(size=(n, state_dim)).astype(np.float32),
        next_joint_obs=rng.normal(size=(n, n_agents, obs_dim)).astype(np.float32),
    )


def bench_off_policy(algo, obs_dim, space, state_dim, n_agents, quick, **kw):
    rng = np.random.default_rng(0)
    learner = make_learner(
        algo,
        obs_dim=obs_dim,
        action_space=space,
        state_dim=state_dim,
        n_agents=n_agents,
        seed=0,
        learning_starts=1,
        **kw,
    )
    fill = 20_000
    obs = rng.normal(size=(fill, obs_dim)).astype(np.float32)
    learner.observe(transitions(rng, fill, obs_dim, learner.act(obs, explore=True), state_dim, n_agents))
    small = transitions(rng, 16, obs_dim, learner.act(obs[:16], explore=True), state_dim, n_agents)
    step = timed(learner._step, block=50 if quick else 200, repeats=3 if quick else 7)
    observe = timed(lambda: learner.observe(small), block=200, repeats=3)
    return learner, step, observe


def bench_inference(learner, obs_dim, quick):
    obs = np.random.default_rng(1).normal(size=(16, obs_dim)).astype(np.float32)
    with tempfile.TemporaryDirectory() as d:
        learner.save(d)
        policy = Policy.load(d)
    assert np.array_equal(policy.act(obs), learner.act(obs, explore=False))
    block, rep = (200, 3) if quick else (1000, 5)
    return (
        timed(lambda: learner.act(obs, explore=False), block=block, repeats=rep),
        timed(lambda: learner.act(obs, explore=True), block=block, repeats=rep),
        timed(lambda: policy.act(obs), block=block, repeats=rep),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    ap.add_argument("--no-ppo-full", action="store_true", help="skip the full 40960 × 4-epoch PPO update")
    args = ap.parse_args()
    q = args.quick
    box2, box3 = gym.spaces.Box(-1, 1, (2,), np.float32), gym.spaces.Box(-1, 1, (3,), np.float32)
    rows = []

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread, CPU capability {torch.backends.cpu.get_cpu_capability()}"
    )
    print(
        f"{'learner':<28}{'update ms':>10}{'observe16 ms':>14}{'act16 ms':>10}{'act16+explore':>15}{'Policy16 ms':>13}"
    )
    for algo in ("matd3", "maddpg"):
        for impl in ("foreach", "fused", "single"):
            learner, step, obs_ms = bench_off_policy(algo, 16, box2, 20, 3, q, adam_impl=impl)
            inf = bench_inference(learner, 16, q) if impl == "fused" else (float("nan"),) * 3
            rows.append((f"{algo} adam={impl}", step, obs_ms, *inf))
            print(
                f"{rows[-1][0]:<28}{step:>10.2f}{obs_ms:>14.3f}{inf[0]:>10.3f}{inf[1]:>15.3f}{inf[2]:>13.3f}",
                flush=True,
            )
    for algo in ("mad3qn", "d3qn", "madqn", "idqn"):
        learner, step, obs_ms = bench_off_policy(algo, 52, gym.spaces.Discrete(9), 0, 1, q, adam_impl="fused")
        inf = bench_inference(learner, 52, q)
        print(
            f"{algo + ' adam=fused':<28}{step:>10.2f}{obs_ms:>14.3f}{inf[0]:>10.3f}{inf[1]:>15.3f}{inf[2]:>13.3f}",
            flush=True,
        )

    for algo, space in (("ppo", box3), ("ippo", gym.spaces.MultiDiscrete([3, 3, 2])), ("mappo", box3)):
        rng = np.random.default_rng(0)
        learner = make_learner(
            algo, obs_dim=41, action_space=space, state_dim=60, n_agents=5, seed=0, adam_impl="fused"
        )
        ro_obs = rng.normal(size=(4096, 41)).astype(np.float32)
        act = learner.act(ro_obs, explore=True)
        batch = transitions(rng, 4096, 41, act, 60, 5)
        obs_t, act_t = torch.from_numpy(batch.obs), torch.from_numpy(act)
        x_t = torch.from_numpy(batch.state if learner.config.centralized_value else batch.obs)
        ret = torch.from_numpy(rng.normal(size=4096).astype(np.float32))
        opt = learner.optimizers["ppo"]

        def grad_step():
            logp, ent = learner.log_prob_entropy(obs_t, act_t)
            v = learner.value(x_t)
            loss = -(logp.exp()).mean() + 0.5 * (v - ret).pow(2).mean() - 3e-3 * ent.mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(learner.params, 0.5)
            opt.step()

        step = timed(grad_step, block=3 if q else 10, repeats=3 if q else 5)
        small = transitions(rng, 16, 41, learner.act(ro_obs[:16], explore=True), 60, 5)
        obs_ms = timed(lambda: learner.observe(small), block=50, repeats=3)
        learner.rollout.clear()
        inf = bench_inference(learner, 41, q)
        print(
            f"{algo + ' (minibatch 4096)':<28}{step:>10.2f}{obs_ms:>14.3f}{inf[0]:>10.3f}{inf[1]:>15.3f}{inf[2]:>13.3f}",
            flush=True,
        )
        if algo == "ppo" and not args.no_ppo_full and not q:
            big = transitions(rng, 4096, 41, act, 60, 5)
            learner.rollout = None
            for _ in range(10):  # 10 ticks of 4096 streams = 40960 transitions
                learner.observe(big)
            t = time.perf_counter()
            stats = learner.update()
            print(
                f"{'ppo full update (40960x4)':<28}{(time.perf_counter() - t) * 1e3:>10.0f}  ({int(stats['gradient_steps'])} gradient steps)"
            )


if __name__ == "__main__":
    main()
