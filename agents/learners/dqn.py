"""The DQN family of 001: MAD3QN, D3QN, MADQN and IDQN as settings of one learner.

A Q-network on the local observation (``dueling``: ``Q = V + A − mean(A)``), ε-greedy
exploration with ε decaying linearly per tick, a replay buffer, and a target network copied
(or Polyak-averaged) every ``target_update_every`` gradient steps. The TD target is

- ``double``: ``y = r + γ(1 − terminated) · Q_target(s', argmax_a Q_online(s', a))``
  (the online net picks the action, the target net values it);
- otherwise:  ``y = r + γ(1 − terminated) · max_a Q_target(s', a)``.

| algo   | dueling | double | the papers share it |
|--------|---------|--------|---------------------|
| mad3qn | yes     | yes    | yes (one network for all UAVs) |
| d3qn   | yes     | yes    | no |
| madqn  | no      | no     | yes |
| idqn   | no      | no     | no |

Sharing is not the learner's business: a shared network is one learner fed the stacked
batch of every UAV, which the runtime builds when the config says ``learner.shared = true``
(the avoid configs of MAD3QN and MADQN do; in ``run`` federation stands in for it).
Actions are one column holding the index as float32.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from fedmarl.agents.buffers import ReplayBuffer
from fedmarl.agents.learners.base import DQNConfig, Learner, Transition, adam, check_transition
from fedmarl.agents.networks import soft_update
from fedmarl.agents.policy import Policy, build_actor


class DQNLearner(Learner):
    """Dueling / double / plain DQN of one agent or of a parameter-shared team."""

    config: DQNConfig
    counts_episodes = True

    def __init__(self, config: DQNConfig, **kw: Any) -> None:
        super().__init__(config, **kw)
        space = self.action_space
        if not isinstance(space, gym.spaces.Discrete) or int(space.start) != 0:
            raise ValueError(f"{self.algo} needs a Discrete action space starting at 0, got {space!r}")
        c = config
        self.n_actions = int(space.n)
        self.act_dim = 1
        spec = {
            "kind": "q_argmax",
            "obs_dim": self.obs_dim,
            "act_dim": 1,
            "hidden": list(c.hidden),
            "n_actions": self.n_actions,
            "dueling": c.dueling,
            "prefix": "q.",
        }
        self.q = build_actor(spec, self.torch_gen)
        self.target_q = copy.deepcopy(self.q).requires_grad_(False)
        self.nets = {"q": self.q, "target_q": self.target_q}
        self.groups = {"actor": ("q",), "critic": (), "target": ("target_q",)}  # the Q-net acts: it is the "actor"
        self.policy = Policy(spec, self.q)
        self.optimizers = {"q": adam(self.q.parameters(), c.lr, c.adam_impl)}
        self._target_pairs = (list(self.target_q.parameters()), list(self.q.parameters()))
        self.buffer = ReplayBuffer(
            c.buffer_size, {"obs": self.obs_dim, "action": 1, "reward": 1, "terminated": 1, "next_obs": self.obs_dim}
        )
        self.ticks = 0
        self.last_train_tick = 0
        self.grad_steps = 0

    @property
    def epsilon(self) -> float:
        """ε now: linear from ``eps_start`` to ``eps_end`` over ``eps_decay_episodes`` episodes
        when that is set, else over ``eps_decay_steps`` ticks."""
        c = self.config
        if c.eps_decay_episodes > 0:
            frac = min(1.0, self.episodes / c.eps_decay_episodes)
        elif c.eps_decay_steps == 0:
            return c.eps_end
        else:
            frac = min(1.0, self.ticks / c.eps_decay_steps)
        return c.eps_start + frac * (c.eps_end - c.eps_start)

    @property
    def learning_rate(self) -> float:
        """The step size now: ``lr``, or linear to ``lr_end`` over ``lr_decay_episodes`` episodes."""
        c = self.config
        if c.lr_decay_episodes <= 0:
            return c.lr
        frac = min(1.0, self.episodes / c.lr_decay_episodes)
        return c.lr + frac * (c.lr_end - c.lr)

    def act(self, obs: np.ndarray, explore: bool, stream: int = 0, decide: np.ndarray | None = None) -> np.ndarray:
        """Greedy indices ``[B, 1]`` float32; with ``explore``, each row is random with probability ε
        (ε-greedy has no state to advance: ``decide`` changes nothing)."""
        x = self._obs(obs)
        a = self.policy.act_tensor(torch.from_numpy(x)).numpy()
        if explore:
            b = len(a)
            # Always draw both, so the RNG stream does not depend on ε.
            coin = self.np_rng.random(b)
            rand = self.np_rng.integers(0, self.n_actions, size=b)
            a = np.where((coin < self.epsilon)[:, None], rand[:, None].astype(np.float32), a)
        return a

    def observe(self, batch: Transition) -> None:
        """Store B transitions (obs, action index, reward, next_obs, terminated); rows whose
        agent had already left its episode (``batch.valid`` False) are not stored."""
        n = check_transition(
            batch, obs_dim=self.obs_dim, act_dim=1, state_dim=self.state_dim, n_agents=self.n_agents, need=()
        )
        a = np.asarray(batch.action, dtype=np.float32)
        if np.any(a != np.round(a)) or np.any(a < 0) or np.any(a >= self.n_actions):
            raise ValueError(f"Transition.action: expected indices in [0, {self.n_actions}), got {a.ravel()[:8]}")
        term = np.asarray(batch.terminated, dtype=bool)
        ended = term | np.asarray(batch.truncated, dtype=bool)
        if batch.valid is None:
            rows = None
        else:
            valid = np.asarray(batch.valid, dtype=bool)
            if valid.shape != (n,):
                raise ValueError(f"Transition.valid: expected shape [{n}], got {list(valid.shape)}")
            rows = None if valid.all() else np.nonzero(valid)[0]
        if rows is None:
            self.buffer.add(
                obs=batch.obs,
                action=a,
                reward=batch.reward,
                terminated=term.astype(np.float32),
                next_obs=batch.next_obs,
            )
        elif len(rows):
            self.buffer.add(
                obs=np.asarray(batch.obs)[rows],
                action=a[rows],
                reward=np.asarray(batch.reward)[rows],
                terminated=term[rows].astype(np.float32),
                next_obs=np.asarray(batch.next_obs)[rows],
            )
        self._count_episode_ends(batch.stream, ended.sum() if rows is None else ended[rows].sum())
        self.ticks += 1

    def update(self) -> dict[str, float]:
        """``gradient_steps`` steps once per ``train_every`` ticks after warm-up; else ``{}``."""
        stats = self._replay_schedule()
        if stats:
            stats["epsilon"] = self.epsilon
        return stats

    def td_target(self, reward: torch.Tensor, terminated: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """``[B, 1]`` targets (double or plain, per config) for ``[B, 1]`` reward/terminated."""
        with torch.no_grad():
            q_next = self.target_q(next_obs)
            if self.config.double:
                best = self.q(next_obs).argmax(dim=1, keepdim=True)
                v = q_next.gather(1, best)
            else:
                v = q_next.max(dim=1, keepdim=True).values
            return reward + self.config.gamma * (1.0 - terminated) * v

    def _step(self) -> dict[str, float]:
        c = self.config
        f = self.buffer.split(torch.from_numpy(self.buffer.sample_rows(c.batch_size, self.np_rng)))
        y = self.td_target(f["reward"], f["terminated"], f["next_obs"])
        q = self.q(f["obs"]).gather(1, f["action"].long())
        loss = F.smooth_l1_loss(q, y) if c.loss == "huber" else F.mse_loss(q, y)
        opt = self.optimizers["q"]
        if c.lr_decay_episodes > 0:
            for group in opt.param_groups:
                group["lr"] = self.learning_rate
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if c.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self._target_pairs[1], c.max_grad_norm, foreach=True)
        opt.step()
        self.grad_steps += 1
        if self.grad_steps % c.target_update_every == 0:
            soft_update(*self._target_pairs, c.tau)
        return {"loss": loss.item(), "q": q.detach().mean().item()}

    def _acting_target(self):
        return self.target_q

    # -- checkpoint hooks ------------------------------------------------------------------

    def _counters(self) -> dict[str, Any]:
        return {
            "ticks": self.ticks,
            "last_train_tick": self.last_train_tick,
            "grad_steps": self.grad_steps,
        }

    def _load_counters(self, counters: Mapping[str, Any]) -> None:
        for k in ("ticks", "last_train_tick", "grad_steps"):
            setattr(self, k, int(counters[k]))

    def _extra_arrays(self, include_buffer: bool) -> dict[str, np.ndarray]:
        return {f"buffer.{k}": v for k, v in self.buffer.state_arrays().items()} if include_buffer else {}

    def _load_extra_arrays(self, arrays: Mapping[str, np.ndarray], has_buffer: bool) -> None:
        if has_buffer:
            self.buffer.load_state_arrays({k[7:]: v for k, v in arrays.items() if k.startswith("buffer.")})
