"""PPO of 002 (Table 1): PPO, IPPO (team parameter sharing) and MAPPO (centralized value).

On-policy. Each ``observe`` call is ONE time step of B parallel streams, in the same stream
order every call (a stream is a world, or a (world, agent) pair when one parameter-shared
learner gets the stacked batch of its team). At observe time the learner evaluates, with its
current parameters, the log-probability of the stored action and the values ``V(x)``,
``V(x')`` (``x`` = observation, or the global state for MAPPO). When the rollout holds
``buffer_size`` transitions, ``update`` runs ``epochs`` passes of minibatches of

    loss = −E[min(ρ·Â, clip(ρ, 1 − ε, 1 + ε)·Â)] + c_v · ½(V − R)² − β · entropy,

with ``ρ = π(a|o)/π_old(a|o)`` and Â from GAE(λ) (``gae`` below), then discards the rollout.
The learning rate decays linearly to 0 over ``lr_decay_steps`` transitions.

Heads: Box (bounds [-1, 1]) → a Gaussian with state-independent σ squashed by tanh (the
log-density is that of the pre-squash value ``atanh(a)``: the tanh Jacobian depends only on
the action, so it cancels in ρ; the entropy bonus is the pre-squash Gaussian's); Discrete /
MultiDiscrete → one categorical per branch (actions: one float32 column per branch).

If ``set_params`` (FedAvg) changes the policy between ``act`` and the ``observe`` of the same
transitions, ρ is measured against the new parameters: adopt global models after observe.

Rows an agent did not decide (``Transition.valid`` False: a downed fighter while its team flies
on) are kept in the rollout only as place-holders: no advantage, no chain through them, and no
part in any loss.

Parameter sharing in one process (``learner.shared``, :meth:`PPOLearner.feed_streams`): the
team's members each hand their batch of a tick to ``observe`` (``Transition.stream`` = the
member); once every member's is in, they are stacked in member order into one time step of
``members × W`` streams, so the rollout stays one step per tick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from fedmarl.agents.buffers import RolloutBuffer
from fedmarl.agents.learners.base import Learner, PPOConfig, Transition, adam, check_transition
from fedmarl.agents.learners.curiosity import Curiosity
from fedmarl.agents.networks import mlp
from fedmarl.agents.policy import Policy, build_actor, canonical

_LOG_2PI_E = math.log(2.0 * math.pi * math.e)
_SQUASH_EPS = 1e-6


def gae(
    reward: np.ndarray,
    value: np.ndarray,
    next_value: np.ndarray,
    terminated: np.ndarray,
    cut: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimation along time (axis 0) of ``[T, B]`` arrays.

    ``δ_t = r_t + γ(1 − terminated_t)·V(x'_t) − V(x_t)`` and ``Â_t = δ_t + γλ(1 − cut_t)·Â_{t+1}``,
    where ``cut_t`` marks the last step of a chain (episode end, truncation, time-horizon
    cut, end of the rollout). Returns ``(advantages, returns = advantages + values)``.
    """
    reward, value, next_value = (np.asarray(x, dtype=np.float64) for x in (reward, value, next_value))
    keep_boot = 1.0 - np.asarray(terminated, dtype=np.float64)
    keep_chain = 1.0 - np.asarray(cut, dtype=np.float64)
    delta = reward + gamma * keep_boot * next_value - value
    adv = np.zeros_like(delta)
    last = np.zeros(delta.shape[1:])
    for t in range(delta.shape[0] - 1, -1, -1):
        last = delta[t] + gamma * lam * keep_chain[t] * last
        adv[t] = last
    return adv.astype(np.float32), (adv + value).astype(np.float32)


def clipped_surrogate(ratio: torch.Tensor, advantage: torch.Tensor, clip: float) -> torch.Tensor:
    """PPO's policy loss ``−mean(min(ρ·Â, clip(ρ, 1 − ε, 1 + ε)·Â))`` (no gradient once ρ leaves
    the trust region in the direction the advantage favours)."""
    return -torch.min(ratio * advantage, ratio.clamp(1.0 - clip, 1.0 + clip) * advantage).mean()


def stack_transitions(batches: list[Transition]) -> Transition:
    """One batch of the rows of ``batches``, in order (a shared learner's team step); ``valid``
    is all-True for a batch that left it None."""

    def cat(name):
        vals = [getattr(b, name) for b in batches]
        return None if any(v is None for v in vals) else np.concatenate([np.asarray(v) for v in vals])

    fields = {
        k: cat(k)
        for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated")
        + ("state", "joint_action", "next_state", "next_joint_obs")
    }
    if any(b.valid is not None for b in batches):
        fields["valid"] = np.concatenate(
            [np.ones(len(b.obs), dtype=bool) if b.valid is None else np.asarray(b.valid, dtype=bool) for b in batches]
        )
    return Transition(**fields, stream=0)


class PPOLearner(Learner):
    """PPO / IPPO / MAPPO learner (see the module docstring)."""

    config: PPOConfig

    def __init__(self, config: PPOConfig, **kw: Any) -> None:
        super().__init__(config, **kw)
        c, g, space = config, self.torch_gen, self.action_space
        spec: dict[str, Any] = {
            "obs_dim": self.obs_dim,
            "hidden": list(c.hidden),
            "activation": c.activation,
            "prefix": "actor.",
        }
        if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
            if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
                raise ValueError(f"{self.algo}: Box bounds must be [-1, 1] (the scenario rescales), got {space!r}")
            spec.update(kind="gaussian_tanh", act_dim=int(space.shape[0]), init_log_std=c.init_log_std)
        elif isinstance(space, gym.spaces.Discrete) and int(space.start) == 0:
            spec.update(kind="categorical", act_dim=1, nvec=[int(space.n)])
        elif isinstance(space, gym.spaces.MultiDiscrete) and space.nvec.ndim == 1:
            spec.update(kind="categorical", act_dim=len(space.nvec), nvec=[int(n) for n in space.nvec])
        else:
            raise ValueError(
                f"{self.algo} needs a 1-D Box, a Discrete (start 0) or a 1-D MultiDiscrete space, got {space!r}"
            )
        if c.centralized_value and self.state_dim < 1:
            raise ValueError(f"{self.algo}: a centralized value function needs state_dim >= 1")
        self.act_dim = int(spec["act_dim"])
        self.continuous = spec["kind"] == "gaussian_tanh"
        self.nvec = spec.get("nvec", [])
        self.actor = build_actor(spec, g)
        self.value_dim = self.state_dim if c.centralized_value else self.obs_dim
        self.critic = mlp(self.value_dim, c.hidden, 1, g, activation=c.activation, init="orthogonal", out_gain=1.0)
        self.nets = {"actor": self.actor, "critic": self.critic}
        self.groups = {"actor": ("actor",), "critic": ("critic",), "target": ()}  # on-policy: no targets
        self.policy = Policy(spec, self.actor)
        self.params = [*self.actor.parameters(), *self.critic.parameters()]
        self.optimizers = {"ppo": adam(self.params, c.lr, c.adam_impl)}
        # Built last, so actor and critic start from the same draws with or without it.
        self.curiosity: Curiosity | None = None
        if c.curiosity_strength > 0:
            self.curiosity = Curiosity(self.obs_dim, self.act_dim, self.nvec, c.curiosity_encoding, g)
            self.nets["curiosity"] = self.curiosity
            self.groups["critic"] = ("critic", "curiosity")  # training-side models, federated together
            self.optimizers["curiosity"] = adam(self.curiosity.parameters(), c.curiosity_lr, c.adam_impl)
        self.rollout: RolloutBuffer | None = None
        self._feeders: list[int] | None = None  # streams stacked into one time step (feed_streams)
        self._held: dict[int, Transition] = {}
        self.ticks = 0
        self.transitions = 0
        self.updates = 0

    # -- the policy distribution -----------------------------------------------------------

    def log_prob_entropy(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B]`` log π(a|o) and entropy (see the module docstring for the squashed Gaussian)."""
        out = self.actor(obs)
        if self.continuous:
            log_std = self.actor.log_std
            u = torch.atanh(action.clamp(-1.0 + _SQUASH_EPS, 1.0 - _SQUASH_EPS))
            z = (u - out) * torch.exp(-log_std)
            logp = (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)).sum(-1)
            ent = (log_std + 0.5 * _LOG_2PI_E).sum().expand(obs.shape[0])
            return logp, ent
        logp = torch.zeros(obs.shape[0])
        ent = torch.zeros(obs.shape[0])
        for k, logits in enumerate(out.split(self.nvec, dim=-1)):
            lp = torch.log_softmax(logits, dim=-1)
            logp = logp + lp.gather(1, action[:, k : k + 1].long()).squeeze(1)
            ent = ent - (lp.exp() * lp).sum(-1)
        return logp, ent

    def act(self, obs: np.ndarray, explore: bool, stream: int = 0, decide: np.ndarray | None = None) -> np.ndarray:
        """Greedy (``tanh(μ)`` / argmax) or, with ``explore``, sampled actions from the learner's
        generator (no exploration state: ``decide`` changes nothing)."""
        x = self._obs(obs)
        if not explore:
            return self.policy.act(x)
        # Through the policy (its network is our actor), so that debug's batched pass serves it too.
        return self.policy.sample_tensor(torch.from_numpy(x), self.torch_gen).numpy()

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """``[B]`` V(x), x the observation (or the global state for MAPPO)."""
        return self.critic(x).squeeze(-1)

    # -- experience ------------------------------------------------------------------------

    def _new_rollout(self, streams: int) -> RolloutBuffer:
        """``ceil(buffer_size / streams)`` steps of ``streams`` transitions."""
        fields = {"obs": self.obs_dim, "action": self.act_dim, "reward": 1, "terminated": 1, "cut": 1}
        fields.update(logp=1, value=1, next_value=1, valid=1)
        if self.config.centralized_value:
            fields["state"] = self.state_dim
        if self.curiosity is not None:
            fields["next_obs"] = self.obs_dim
        return RolloutBuffer(-(-self.config.buffer_size // streams), streams, fields)

    def feed_streams(self, streams: list[int]) -> None:
        """This learner is shared by the agents of ``streams`` (their ``Transition.stream``):
        each tick's batches are stacked in this order into one time step (module docstring)."""
        if len(set(streams)) != len(streams) or not streams:
            raise ValueError(f"{self.algo}: feed_streams needs distinct streams, got {streams}")
        self._feeders, self._held = [int(s) for s in streams], {}

    def observe(self, batch: Transition) -> None:
        """Append one time step of B streams, or hold a member's batch until the team's step is
        complete (see the module docstring)."""
        if self._feeders is None:
            return self._observe_step(batch)
        s = int(batch.stream)
        if s not in self._feeders:
            raise ValueError(f"{self.algo}: stream {s} does not feed this learner (streams {self._feeders})")
        if s in self._held:
            raise RuntimeError(f"{self.algo}: stream {s} fed twice before streams {self._missing()} of the same tick")
        self._held[s] = batch
        if len(self._held) == len(self._feeders):
            batches = [self._held.pop(k) for k in self._feeders]
            self._observe_step(stack_transitions(batches))

    def _missing(self) -> list[int]:
        return [k for k in self._feeders or () if k not in self._held]

    def _observe_step(self, batch: Transition) -> None:
        c = self.config
        need = ("state", "next_state") if c.centralized_value else ()
        n = check_transition(
            batch,
            obs_dim=self.obs_dim,
            act_dim=self.act_dim,
            state_dim=self.state_dim,
            n_agents=self.n_agents,
            need=need,
        )
        if self.rollout is None:
            self.rollout = self._new_rollout(n)
        elif n != self.rollout.streams:
            raise ValueError(
                f"{self.algo}: observe got {n} transitions, but this rollout has {self.rollout.streams} streams"
            )
        if self.rollout.full:
            raise RuntimeError(f"{self.algo}: rollout is full; call update() before observing more")
        obs = canonical(torch.from_numpy(np.asarray(batch.obs, dtype=np.float32)))
        act = torch.from_numpy(np.asarray(batch.action, dtype=np.float32))
        x, x_next = (batch.state, batch.next_state) if c.centralized_value else (batch.obs, batch.next_obs)
        with torch.no_grad():
            logp, _ = self.log_prob_entropy(obs, act)
            v = self.value(canonical(torch.from_numpy(np.concatenate([x, x_next]).astype(np.float32, copy=False))))
        cut = np.logical_or(batch.terminated, batch.truncated)
        if (self.ticks + 1) % c.time_horizon == 0 or self.rollout.t == self.rollout.steps - 1:
            cut = np.ones(n, dtype=bool)  # bootstrap from V(x') here
        extra = {"state": batch.state} if c.centralized_value else {}
        if self.curiosity is not None:
            extra["next_obs"] = np.asarray(batch.next_obs, dtype=np.float32)
        reward, terminated = np.asarray(batch.reward, dtype=np.float32), np.asarray(batch.terminated, dtype=np.float32)
        value, next_value = v[:n].numpy(), v[n:].numpy()
        valid = np.ones(n, dtype=bool) if batch.valid is None else np.asarray(batch.valid, dtype=bool)
        if valid.shape != (n,):
            raise ValueError(f"Transition.valid: expected shape [{n}], got {list(valid.shape)}")
        if not valid.all():  # place-holders: δ = 0 and a cut chain, so Â = 0 and nothing leaks past them
            out = ~valid
            reward, terminated, value, next_value = (
                np.where(out, 0.0, x).astype(np.float32) for x in (reward, terminated, value, next_value)
            )
            terminated[out], cut = 1.0, cut | out
        self.rollout.add(
            obs=obs.numpy(),
            action=act.numpy(),
            reward=reward,
            terminated=terminated,
            cut=cut.astype(np.float32),
            logp=logp.numpy(),
            value=value,
            next_value=next_value,
            valid=valid.astype(np.float32),
            **extra,
        )
        self.ticks += 1
        self.transitions += n

    # -- learning --------------------------------------------------------------------------

    def current_lr(self) -> float:
        c = self.config
        if c.lr_decay_steps == 0:
            return c.lr
        return c.lr * max(0.0, 1.0 - self.transitions / c.lr_decay_steps)

    def update(self) -> dict[str, float]:
        """When the rollout is full: ``epochs`` × minibatch PPO steps, then clear it; else ``{}``."""
        ro = self.rollout
        if ro is None or not ro.full:
            return {}
        c = self.config
        col = {k: ro.field(k) for k in ro.fields}
        bonus = None
        if self.curiosity is not None:  # what the module could not predict, before it learns from it
            flat_obs = torch.from_numpy(col["obs"].reshape(-1, self.obs_dim))
            bonus = self.curiosity.bonus(
                flat_obs,
                torch.from_numpy(col["action"].reshape(-1, self.act_dim)),
                torch.from_numpy(col["next_obs"].reshape(-1, self.obs_dim)),
            ).numpy().reshape(col["reward"].shape) * np.float32(c.curiosity_strength)
            bonus *= col["valid"]  # place-holder rows get none
            col["reward"] = col["reward"] + bonus
        adv, ret = gae(
            col["reward"][..., 0],
            col["value"][..., 0],
            col["next_value"][..., 0],
            col["terminated"][..., 0],
            col["cut"][..., 0],
            c.gamma,
            c.gae_lambda,
        )
        n = ro.steps * ro.streams
        flat = {k: torch.from_numpy(v.reshape(n, -1)) for k, v in col.items()}
        adv_t, ret_t = torch.from_numpy(adv.reshape(n)), torch.from_numpy(ret.reshape(n))
        rows = torch.nonzero(flat["valid"][:, 0] > 0).squeeze(1)  # the decided rows only
        if len(rows) == 0:
            ro.clear()
            self.updates += 1
            return {"gradient_steps": 0.0, "lr": self.current_lr()}
        whole = len(rows) == n
        x_all = flat["state"] if c.centralized_value else flat["obs"]
        lr = self.current_lr()
        opt = self.optimizers["ppo"]
        for group in opt.param_groups:
            group["lr"] = lr
        m = len(rows)
        mb = min(c.minibatch_size, m)
        sums = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_frac": 0.0}
        if self.curiosity is not None:
            sums["curiosity_loss"] = 0.0
        steps = 0
        for _ in range(c.epochs):
            perm = torch.randperm(m, generator=self.torch_gen)
            if not whole:
                perm = rows[perm]
            for start in range(0, m, mb):
                idx = perm[start : start + mb]
                logp, ent = self.log_prob_entropy(flat["obs"][idx], flat["action"][idx])
                old = flat["logp"][idx, 0]
                a = adv_t[idx]
                if c.normalize_advantages and len(idx) > 1:
                    a = (a - a.mean()) / (a.std() + 1e-8)
                log_ratio = logp - old
                ratio = log_ratio.exp()
                pg = clipped_surrogate(ratio, a, c.clip)
                v = self.value(x_all[idx])
                r = ret_t[idx]
                if c.value_clip > 0:
                    v_old = flat["value"][idx, 0]
                    v_clip = v_old + (v - v_old).clamp(-c.value_clip, c.value_clip)
                    v_loss = 0.5 * torch.max((v - r).pow(2), (v_clip - r).pow(2)).mean()
                else:
                    v_loss = 0.5 * (v - r).pow(2).mean()
                entropy = ent.mean()
                loss = pg + c.value_coef * v_loss - c.entropy_coef * entropy
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if c.max_grad_norm > 0:
                    torch.nn.utils.clip_grad_norm_(self.params, c.max_grad_norm, foreach=True)
                opt.step()
                if self.curiosity is not None:
                    icm = self.curiosity.loss(flat["obs"][idx], flat["action"][idx], flat["next_obs"][idx])
                    copt = self.optimizers["curiosity"]
                    copt.zero_grad(set_to_none=True)
                    icm.backward()
                    copt.step()
                    sums["curiosity_loss"] += icm.item()
                with torch.no_grad():
                    sums["policy_loss"] += pg.item()
                    sums["value_loss"] += v_loss.item()
                    sums["entropy"] += entropy.item()
                    sums["approx_kl"] += ((ratio - 1.0) - log_ratio).mean().item()
                    sums["clip_frac"] += ((ratio - 1.0).abs() > c.clip).float().mean().item()
                steps += 1
        ro.clear()
        self.updates += 1
        stats = {k: v / steps for k, v in sums.items()}
        stats.update(lr=lr, gradient_steps=float(steps))
        if bonus is not None:
            stats["curiosity_bonus"] = float(bonus.sum() / max(float(col["valid"].sum()), 1.0))
        return stats

    # -- checkpoint hooks ------------------------------------------------------------------

    def _counters(self) -> dict[str, Any]:
        return {
            "ticks": self.ticks,
            "transitions": self.transitions,
            "updates": self.updates,
            "streams": None if self.rollout is None else self.rollout.streams,
        }

    def _load_counters(self, counters: Mapping[str, Any]) -> None:
        for k in ("ticks", "transitions", "updates"):
            setattr(self, k, int(counters[k]))
        self._streams = counters.get("streams")

    def _extra_arrays(self, include_buffer: bool) -> dict[str, np.ndarray]:
        if include_buffer and self.rollout is not None:
            return {f"rollout.{k}": v for k, v in self.rollout.state_arrays().items()}
        return {}

    def _load_extra_arrays(self, arrays: Mapping[str, np.ndarray], has_buffer: bool) -> None:
        data = arrays.get("rollout.data")
        if has_buffer and data is not None and self._streams is not None:
            self.rollout = self._new_rollout(int(self._streams))
            self.rollout.load_state_arrays({"data": data})
