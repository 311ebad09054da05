"""MATD3 (000 §2.2) and MADDPG, its baseline, as two settings of one code path.

One agent's learner: a deterministic actor ``μ(o_i)`` on the local observation and critics
``Q(s, a)`` on the ego-first global state and joint action (this agent's action first).

Per gradient step, on a uniform minibatch of the replay buffer:

1. target joint action ``ã'_j = μ'(o'_j) [+ clip(N(0, σ̃²), −c, c)]`` clamped to [−1, 1];
2. ``y = r + γ (1 − terminated) · min(Q1'(s', ã'), Q2'(s', ã'))`` (one critic: ``Q1'`` only);
   with ``n_step`` > 1 the stored ``r`` is the discounted sum of up to n rewards and each row
   carries its own ``γ^m`` (``fedmarl.agents.buffers.NStepWindow``);
3. critics minimise ``(Q_k(s, a) − y)²``;
4. every ``policy_delay`` critic updates: the actor ascends ``Q1(s, [μ(o_i), a_−i])`` (the others'
   actions from the buffer), then every target network is Polyak-averaged with ``τ``.

MADDPG is ``twin_critics=False, policy_delay=1, target_noise=0`` of the same code: the
comparison differs in nothing else (same networks, initialisation order, sampling, updates).

Homogeneous-team approximation: in the distributed runtime an agent cannot evaluate the
other agents' target actors, so step 1 applies THIS agent's target actor to every agent's
next observation. For a homogeneous team whose actors are federated (FedAvg over the
``actor``/``target`` groups) the actors coincide and the approximation becomes exact.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from fedmarl.agents.buffers import NStepWindow, ReplayBuffer
from fedmarl.agents.learners.base import Learner, MATD3Config, Transition, adam, check_transition
from fedmarl.agents.networks import mlp, soft_update
from fedmarl.agents.noise import make_noise
from fedmarl.agents.policy import Policy, build_actor


class MATD3Learner(Learner):
    """MATD3 / MADDPG learner of one agent (see the module docstring)."""

    config: MATD3Config
    counts_episodes = True

    def __init__(self, config: MATD3Config, **kw: Any) -> None:
        super().__init__(config, **kw)
        space = self.action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"{self.algo} needs a 1-D Box action space, got {space!r}")
        if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
            raise ValueError(f"{self.algo}: action space bounds must be [-1, 1] (the scenario rescales), got {space!r}")
        if self.state_dim < 1:
            raise ValueError(f"{self.algo}: the centralized critic needs state_dim >= 1, got {self.state_dim}")
        c, g = config, self.torch_gen
        self.act_dim = int(space.shape[0])
        spec = {
            "kind": "deterministic",
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(c.actor_hidden),
            "prefix": "actor.",
        }
        # Creation order fixes the draws from `g`: actor, critic1, critic2. MADDPG skips only
        # the last, so both algorithms start from the same actor and first critic.
        self.actor = build_actor(spec, g)
        critic_in = self.state_dim + self.n_agents * self.act_dim
        self.critics = [mlp(critic_in, c.critic_hidden, 1, g) for _ in range(2 if c.twin_critics else 1)]
        self.target_actor = copy.deepcopy(self.actor)
        self.target_critics = [copy.deepcopy(q) for q in self.critics]
        for net in (self.target_actor, *self.target_critics):
            net.requires_grad_(False)
        self.nets = {"actor": self.actor}
        self.nets.update({f"critic{k + 1}": q for k, q in enumerate(self.critics)})
        self.nets["target_actor"] = self.target_actor
        self.nets.update({f"target_critic{k + 1}": q for k, q in enumerate(self.target_critics)})
        self.groups = {
            "actor": ("actor",),
            "critic": tuple(f"critic{k + 1}" for k in range(len(self.critics))),
            "target": ("target_actor", *(f"target_critic{k + 1}" for k in range(len(self.critics)))),
        }
        self.policy = Policy(spec, self.actor)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = [p for q in self.critics for p in q.parameters()]
        self.optimizers = {
            "actor": adam(self.actor_params, c.actor_lr, c.adam_impl),
            "critic": adam(self.critic_params, c.critic_lr, c.adam_impl),
        }
        self._target_pairs = (
            [p for n in (self.target_actor, *self.target_critics) for p in n.parameters()],
            [p for n in (self.actor, *self.critics) for p in n.parameters()],
        )
        n, a, o, s = self.n_agents, self.act_dim, self.obs_dim, self.state_dim
        # state and joint_action are adjacent, so the critic input (s, a) is a view of the sampled rows.
        fields = {
            "obs": o,
            "state": s,
            "joint_action": n * a,
            "reward": 1,
            "terminated": 1,
            "next_state": s,
            "next_joint_obs": n * o,
        }
        # n-step: each stored row carries its own discount γ^m (m < n where the episode ended);
        # one window per stream of ticks (Transition.stream), made at its first batch, or, for
        # batches that mark rows valid (the decisions of learner.decision_interval: each world
        # decides at its own ticks), one per (stream, row), fed that row's decisions only.
        self.windows: dict[int | tuple[int, int], NStepWindow] | None = None
        if c.n_step > 1:
            fields["discount"] = 1
            self.windows = {}
        self.buffer = ReplayBuffer(c.buffer_size, fields)
        cols = self.buffer.cols
        self._sa = slice(cols["state"].start, cols["joint_action"].stop)
        # Exploration noise per stream (see `act`); a learner fed by one agent holds one.
        self.noises: dict[int, Any] = {}
        self._unclaimed_noise: dict[str, np.ndarray] | None = None  # a checkpoint's from before streams
        self.ticks = 0
        self.last_train_tick = 0
        self.critic_updates = 0
        self.actor_updates = 0

    # -- acting --------------------------------------------------------------------------

    def act(self, obs: np.ndarray, explore: bool, stream: int = 0, decide: np.ndarray | None = None) -> np.ndarray:
        """Actor actions in [-1, 1]; with ``explore``, plus the stream's OU/Gaussian noise, clipped
        (an OU row advances only where ``decide``, see ``Learner.act``)."""
        x = self._obs(obs)
        a = self.policy.act_tensor(torch.from_numpy(x)).numpy()
        if explore:
            process = self._noise(stream)
            process.sigma = self.noise_sigma
            noise = process.sample(len(a), self.np_rng, rows=decide)
            a = np.clip(a + noise, -1.0, 1.0, dtype=np.float32)
        return a

    def _noise(self, stream: int):
        n = self.noises.get(stream)
        if n is None:
            c = self.config
            n = self.noises[stream] = make_noise(c.exploration, self.act_dim, sigma=c.noise_sigma, theta=c.noise_theta)
            if self._unclaimed_noise is not None:  # that learner had one agent: this is its stream
                n.load_state_arrays(self._unclaimed_noise)
                self._unclaimed_noise = None
        return n

    @property
    def noise_sigma(self) -> float:
        """σ of the exploration noise now: ``noise_sigma``, or on its linear way to
        ``noise_sigma_end`` over ``noise_decay_episodes`` episodes."""
        c = self.config
        if c.noise_decay_episodes <= 0:
            return c.noise_sigma
        frac = self.episodes / c.noise_decay_episodes
        return c.noise_sigma_end if frac >= 1.0 else c.noise_sigma + frac * (c.noise_sigma_end - c.noise_sigma)

    @property
    def noise(self):
        """The exploration noise of stream 0 (the only one of a learner fed by one agent)."""
        return self._noise(0)

    def observe(self, batch: Transition) -> None:
        """Store B transitions; needs the centralized fields; resets noise rows whose episode ended.

        Rows marked ``valid`` False (no decision of this agent: a world between two decisions of
        ``learner.decision_interval``, an agent out of the game) are not stored and reset no
        noise; the call still counts as a tick of the schedule (``train_every``)."""
        n = check_transition(
            batch,
            obs_dim=self.obs_dim,
            act_dim=self.act_dim,
            state_dim=self.state_dim,
            n_agents=self.n_agents,
            need=("state", "joint_action", "next_state", "next_joint_obs"),
        )
        keep = None  # row indices to store; None: every row
        if batch.valid is not None:
            valid = np.asarray(batch.valid, dtype=bool)
            if valid.shape != (n,):
                raise ValueError(f"Transition.valid: expected shape [{n}], got {list(valid.shape)}")
            if not valid.all():
                keep = np.nonzero(valid)[0]

        def pick(x, dtype=None):
            x = np.asarray(x, dtype=dtype)
            return x if keep is None else x[keep]

        ja, m = pick(batch.joint_action, np.float32), n if keep is None else len(keep)
        if not np.array_equal(ja[:, 0], pick(batch.action, np.float32)):
            raise ValueError("Transition.joint_action[:, 0] must be this agent's action (ego first)")
        rows = dict(
            obs=pick(batch.obs),
            state=pick(batch.state),
            joint_action=ja.reshape(m, self.n_agents * self.act_dim),
            next_state=pick(batch.next_state),
            next_joint_obs=pick(batch.next_joint_obs, np.float32).reshape(m, self.n_agents * self.obs_dim),
        )
        ended = np.logical_or(batch.terminated, batch.truncated)
        if self.windows is None:
            if m:
                self.buffer.add(reward=pick(batch.reward), terminated=pick(batch.terminated, np.float32), **rows)
        elif batch.valid is None:
            ready = self._window(int(batch.stream)).push(batch.reward, batch.terminated, batch.truncated, **rows)
            if ready is not None:
                self.buffer.add(**ready)
        else:
            self._push_rows(int(batch.stream), np.arange(n) if keep is None else keep, batch, rows)
        ends = ended if keep is None else ended & valid
        self._noise(int(batch.stream)).reset(ends)
        self._count_episode_ends(batch.stream, np.count_nonzero(ends))
        self.ticks += 1

    def _push_rows(self, stream: int, keep: np.ndarray, batch: Transition, rows: dict[str, np.ndarray]) -> None:
        """n-step over decisions: each valid row goes to its own window, and the rows whose
        window is full are stored together, in row order (with every row valid at every tick
        that is what the stream's window stores)."""
        reward, terminated, truncated = (
            np.asarray(x).reshape(-1) for x in (batch.reward, batch.terminated, batch.truncated)
        )
        ready = []
        for i, row in enumerate(keep.tolist()):
            one = {k: v[i : i + 1] for k, v in rows.items()}
            out = self._window((stream, row)).push(
                reward[row : row + 1], terminated[row : row + 1], truncated[row : row + 1], **one
            )
            if out is not None:
                ready.append(out)
        if ready:
            self.buffer.add(**{k: np.concatenate([r[k] for r in ready]) for k in ready[0]})

    def _window(self, stream: int | tuple[int, int]) -> NStepWindow:
        if stream not in self.windows:
            self.windows[stream] = NStepWindow(
                self.config.n_step,
                self.config.gamma,
                head=("obs", "state", "joint_action"),
                tail=("next_state", "next_joint_obs"),
            )
        return self.windows[stream]

    # -- learning ------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        """``gradient_steps`` steps once per ``train_every`` ticks after warm-up; else ``{}``."""
        return self._replay_schedule()

    def target_actions(self, next_joint_obs: torch.Tensor) -> torch.Tensor:
        """``[B, n·act]`` target joint action: this agent's target actor on every agent's next
        observation (homogeneous-team approximation), plus clipped smoothing noise (MATD3)."""
        c = self.config
        b = next_joint_obs.shape[0]
        with torch.no_grad():
            na = self.target_actor(next_joint_obs.reshape(b * self.n_agents, self.obs_dim)).reshape(b, -1)
            if c.target_noise > 0:
                eps = torch.randn(na.shape, generator=self.torch_gen).mul_(c.target_noise)
                na = na.add_(eps.clamp_(-c.target_noise_clip, c.target_noise_clip)).clamp_(-1.0, 1.0)
            return na

    def td_target(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        next_state: torch.Tensor,
        next_joint_obs: torch.Tensor,
        discount: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``y = r + γ(1 − term)·min_k Q_k'(s', ã')`` for ``[B, 1]`` reward/terminated (no grad),
        ``β·min + (1 − β)·max`` of the twins with ``twin_min_weight`` β < 1; with n-step rows,
        ``discount`` ``[B, 1]`` (γ^m per row) replaces γ."""
        c = self.config
        with torch.no_grad():
            x = torch.cat((next_state, self.target_actions(next_joint_obs)), dim=1)
            q = self.target_critics[0](x)
            if len(self.target_critics) > 1:
                q2 = self.target_critics[1](x)
                lo = torch.minimum(q, q2)
                q = lo if c.twin_min_weight == 1.0 else torch.lerp(torch.maximum(q, q2), lo, c.twin_min_weight)
            if discount is None:
                return reward + c.gamma * (1.0 - terminated) * q
            return reward + discount * (1.0 - terminated) * q

    def _step(self) -> dict[str, float]:
        c = self.config
        rows = torch.from_numpy(self.buffer.sample_rows(c.batch_size, self.np_rng))
        f = self.buffer.split(rows)
        y = self.td_target(f["reward"], f["terminated"], f["next_state"], f["next_joint_obs"], f.get("discount"))

        sa = rows[:, self._sa]
        qs = [q(sa) for q in self.critics]
        critic_loss = sum(F.mse_loss(q, y) for q in qs)
        opt = self.optimizers["critic"]
        opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        if c.max_grad_norm > 0:
            for q in self.critics:
                torch.nn.utils.clip_grad_norm_(q.parameters(), c.max_grad_norm, foreach=True)
        opt.step()
        self.critic_updates += 1
        stats = {"critic_loss": critic_loss.item(), "q1": qs[0].detach().mean().item()}

        if self.critic_updates % c.policy_delay == 0:
            a = self.actor(f["obs"])
            x = torch.cat((f["state"], a, f["joint_action"][:, self.act_dim :]), dim=1)
            actor_loss = -self.critics[0](x).mean()
            opt = self.optimizers["actor"]
            opt.zero_grad(set_to_none=True)
            actor_loss.backward(inputs=self.actor_params)  # no gradients into the critic
            if c.max_grad_norm > 0:
                torch.nn.utils.clip_grad_norm_(self.actor_params, c.max_grad_norm, foreach=True)
            opt.step()
            soft_update(*self._target_pairs, c.tau)
            self.actor_updates += 1
            stats["actor_loss"] = actor_loss.item()
        return stats

    def _acting_target(self):
        return self.target_actor

    # -- checkpoint hooks ------------------------------------------------------------------

    def _counters(self) -> dict[str, Any]:
        return {
            "ticks": self.ticks,
            "last_train_tick": self.last_train_tick,
            "critic_updates": self.critic_updates,
            "actor_updates": self.actor_updates,
        }

    def _load_counters(self, counters: Mapping[str, Any]) -> None:
        for k in ("ticks", "last_train_tick", "critic_updates", "actor_updates"):
            setattr(self, k, int(counters[k]))

    def _extra_arrays(self, include_buffer: bool) -> dict[str, np.ndarray]:
        out = {f"noise.{s}.{k}": v for s, n in sorted(self.noises.items()) for k, v in n.state_arrays().items()}
        if include_buffer:
            out.update({f"buffer.{k}": v for k, v in self.buffer.state_arrays().items()})
            for key, win in (self.windows or {}).items():
                name = key if isinstance(key, int) else f"{key[0]}:{key[1]}"  # a (stream, row) window
                out.update({f"window.{name}.{k}": v for k, v in win.state_arrays().items()})
        return out

    def _load_extra_arrays(self, arrays: Mapping[str, np.ndarray], has_buffer: bool) -> None:
        held: dict[int, dict[str, np.ndarray]] = {}
        legacy: dict[str, np.ndarray] = {}
        for k, v in arrays.items():
            if k.startswith("noise."):
                stream, _, field = k[6:].rpartition(".")
                if stream:
                    held.setdefault(int(stream), {})[field] = v
                else:  # "noise.x": one noise, saved before there were streams
                    legacy[field] = v
        self.noises, self._unclaimed_noise = {}, legacy or None
        for stream, fields in held.items():
            self._noise(stream).load_state_arrays(fields)
        if has_buffer:
            self.buffer.load_state_arrays({k[7:]: v for k, v in arrays.items() if k.startswith("buffer.")})
            if self.windows is not None:
                held: dict[int | tuple[int, int], dict[str, np.ndarray]] = {}
                for k, v in arrays.items():
                    if k.startswith("window."):
                        name, field = k[7:].split(".", 1)
                        stream, _, row = name.partition(":")
                        held.setdefault((int(stream), int(row)) if row else int(stream), {})[field] = v
                for key, fields in held.items():
                    self._window(key).load_state_arrays(fields)
