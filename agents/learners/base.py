"""One interface for every learner, their configs, and the factory.

A ``Learner`` is the learner of ONE agent process of the distributed runtime (each UAV
process owns one). A parameter-shared learner in one process (MAD3QN's shared network, IPPO's
team sharing) is simply one instance fed the stacked batch of all its agents.

    learner = make_learner("matd3", obs_dim=16, action_space=box, state_dim=20, n_agents=3, seed=1)
    a = learner.act(obs, explore=True)            # [B, obs_dim] -> [B, act_dim] float32
    learner.observe(Transition(...))              # B transitions
    stats = learner.update()                      # {} until warm-up is over
    p = learner.get_params(("actor",)); learner.set_params(p)
    learner.save(d); again = load_learner(d); Policy.load(d).act(obs)

Actions: continuous spaces (Box, bounds exactly [-1, 1]; the scenario maps them to physical
ranges) give ``[B, act_dim]`` float32 in [-1, 1]; ``Discrete`` gives one column holding the
index as float32; ``MultiDiscrete`` (PPO) one column per branch.

Parameter names are ``<network>.<torch name>``: ``actor.0.weight``, ``critic1.2.bias``,
``target_actor.4.weight``, ``q.trunk.0.weight``, ``target_q.advantage.bias`` ... Groups say
a network's role, and every learner accepts all three (a group it lacks is empty, so one
federation setting fits every algorithm): ``actor`` (what acts: MATD3/PPO actor, the DQN
online Q-network), ``critic`` (training-only value estimators: MATD3 ``critic1/2``, PPO
``critic``; none for DQN), ``target`` (target copies; none for PPO).

Randomness: every learner owns a ``numpy.random.Generator`` (sampling, exploration) and a
``torch.Generator`` (initialisation, in-graph noise), both derived from its seed; it never
draws from numpy's or torch's global RNG. With ``torch.set_num_threads(1)`` on CPU, the same
seed and the same observe/update calls give bit-identical parameters, whether the learner
has a process to itself or shares one with other learners.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
import os
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from agents.checkpoint import CheckpointError, read_arrays, read_meta, space_from_json, space_to_json, write_checkpoint
from agents.policy import Policy
from fedmarl.config import ConfigError

__all__ = [
    "ALGOS",
    "D3QNConfig",
    "DQNConfig",
    "IDQNConfig",
    "IPPOConfig",
    "Learner",
    "LearnerConfig",
    "LearnerConfigError",
    "MADDPGConfig",
    "MADQNConfig",
    "MAD3QNConfig",
    "MAPPOConfig",
    "MATD3Config",
    "PPOConfig",
    "Transition",
    "learner_config_cls",
    "load_learner",
    "make_learner",
]


class LearnerConfigError(ConfigError):
    """A ``[learner]`` key or value is invalid. ``path`` is ``learner.<key>`` when raised by
    ``make_learner``, the bare field name when raised by a config class (the run-config builder
    ``fedmarl.config.build_dataclass`` prefixes ``learner.``)."""


# --------------------------------------------------------------------------- transitions


@dataclass(frozen=True, kw_only=True)
class Transition:
    """B transitions of one learner, as numpy arrays (row b of every field is one transition).

    ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated`` and ``truncated`` are always
    required; the centralized fields are needed by the learners that use them (MATD3 / MADDPG:
    ``state``, ``joint_action``, ``next_state``, ``next_joint_obs``; MAPPO: ``state``,
    ``next_state``). Multi-agent fields put this agent first (ego-first), then the others in
    entity order.

    Bootstrapping: ``terminated`` cuts the bootstrap (the value after it is 0); ``truncated``
    does not (the learner bootstraps from ``next_obs`` / ``next_state``), so ``next_*`` must
    be the observation at the end of the episode, not the one after the reset.
    """

    obs: np.ndarray
    """``[B, obs_dim]`` this agent's observation."""
    action: np.ndarray
    """``[B, act_dim]`` this agent's action, as returned by ``act``."""
    reward: np.ndarray
    """``[B]`` this agent's reward."""
    next_obs: np.ndarray
    """``[B, obs_dim]`` this agent's next observation."""
    terminated: np.ndarray
    """``[B]`` bool: the episode ended in a terminal state (no bootstrap)."""
    truncated: np.ndarray
    """``[B]`` bool: the episode was cut by a time limit (bootstrap)."""
    state: np.ndarray | None = None
    """``[B, state_dim]`` global state, ego-first."""
    joint_action: np.ndarray | None = None
    """``[B, n_agents, act_dim]`` every agent's action, ego first (row 0 equals ``action``)."""
    next_state: np.ndarray | None = None
    """``[B, state_dim]`` next global state, ego-first."""
    next_joint_obs: np.ndarray | None = None
    """``[B, n_agents, obs_dim]`` every agent's next observation, ego first."""
    valid: np.ndarray | None = None
    """``[B]`` bool, or None for all: the agent was in the game when it acted. An agent that
    has left its episode (an arrived UAV, a downed fighter) still gets rows while the others
    fly on; they carry no decision of its own, so replay learners do not store them."""
    stream: int = 0
    """Which sequence of ticks this batch continues. A learner fed by several agents
    (``learner.shared``) gets one batch per agent per tick; n-step returns follow each stream."""


# --------------------------------------------------------------------------- configs


@dataclass(frozen=True, kw_only=True)
class LearnerConfig:
    """Base of the learner configs: validates types (and ranges, in subclasses) at construction."""

    adam_impl: Literal["fused", "foreach", "single"] = "fused"
    """torch Adam implementation: ``fused`` (one kernel; fastest here, see
    benchmarks/bench_learners.py), ``foreach`` (multi-tensor) or ``single`` (per-tensor loop).
    The same math; results differ only in float rounding, so keep one choice per experiment."""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, _coerce(f.name, value, hints[f.name]))
        self._check_ranges()

    def _check_ranges(self) -> None:
        """Subclasses raise ``LearnerConfigError`` for out-of-range values."""

    def _need(self, name: str, ok: bool, expected: str) -> None:
        if not ok:
            raise LearnerConfigError(name, f"expected {expected}, got {getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self)}


def _coerce(name: str, value: Any, hint: Any) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    bad = LearnerConfigError(name, f"expected {getattr(hint, '__name__', hint)}, got {value!r}")
    if origin is Literal:
        if value not in args:
            raise LearnerConfigError(name, f"expected one of {list(args)}, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise bad
        return bool(value)
    if hint is int:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise bad
        return int(value)
    if hint is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise bad
        return float(value)
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise bad
        items = list(value)
        if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) for v in items):
            raise LearnerConfigError(name, f"expected a list of integers, got {value!r}")
        return tuple(int(v) for v in items)
    return value


@dataclass(frozen=True, kw_only=True)
class MATD3Config(LearnerConfig):
    """MATD3 (000 §2.2, Table 4). Defaults are the paper's; "choose" marks values it omits."""

    actor_hidden: tuple[int, ...] = (64, 64)
    """Actor hidden widths: FC64-ReLU-FC64-ReLU-FC(act)-tanh (Table 4)."""
    critic_hidden: tuple[int, ...] = (128, 128)
    """Critic hidden widths: FC128-ReLU-FC128-ReLU-FC1 (Table 4)."""
    actor_lr: float = 1e-4
    """Actor Adam learning rate (Table 4)."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate (Table 4)."""
    gamma: float = 0.95
    """Discount factor (Table 4)."""
    tau: float = 0.01
    """Soft target update rate τ (Table 4)."""
    batch_size: int = 512
    """Minibatch size in transitions (Table 4)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (Table 4); ~448 MB for the encircle agent (see ReplayBuffer)."""
    learning_starts: int = 10_000
    """Transitions in the buffer before the first update (choose: 20 batches of warm-up)."""
    train_every: int = 1
    """Train once every this many ``observe`` calls (ticks)."""
    gradient_steps: int = 1
    """Gradient steps per training call."""
    twin_critics: bool = True
    """Two critics and the clipped double-Q target ``min(Q1', Q2')``; False = one critic."""
    policy_delay: int = 2
    """Actor and target updates every this many critic updates (d, Table 4)."""
    target_noise: float = 0.2
    """Std of the Gaussian target-policy smoothing noise (choose: TD3's 0.2); 0 = off."""
    target_noise_clip: float = 0.5
    """The smoothing noise is clipped to ±this (choose: TD3's 0.5)."""
    exploration: Literal["ou", "gaussian"] = "ou"
    """Exploration noise added to the actor's action when ``explore=True`` (Table 4: OU)."""
    noise_sigma: float = 0.2
    """σ of the exploration noise (Table 4)."""
    noise_theta: float = 0.15
    """θ of the OU process (Table 4); unused for Gaussian."""
    max_grad_norm: float = 0.0
    """Clip each network's gradient norm to this; 0 = no clipping (the paper states none)."""
    n_step: int = 1
    """TD target over this many ticks: ``Σ_{k<n} γ^k r_k + γ^n Q'`` (never across an episode's
    end). 1 is the paper's one-step target; more carries delayed outcomes back faster when one
    tick changes little (encircle's Δt = 0.05 s)."""

    def _check_ranges(self) -> None:
        for k in ("actor_hidden", "critic_hidden"):
            self._need(k, len(getattr(self, k)) > 0 and min(getattr(self, k)) > 0, "non-empty positive widths")
        for k in ("actor_lr", "critic_lr"):
            self._need(k, getattr(self, k) > 0, "> 0")
        self._need("gamma", 0.0 <= self.gamma <= 1.0, "0 <= gamma <= 1")
        self._need("tau", 0.0 < self.tau <= 1.0, "0 < tau <= 1")
        for k in ("batch_size", "buffer_size", "train_every", "gradient_steps", "policy_delay", "n_step"):
            self._need(k, getattr(self, k) >= 1, ">= 1")
        self._need("learning_starts", self.learning_starts >= 0, ">= 0")
        for k in ("target_noise", "target_noise_clip", "noise_sigma", "noise_theta", "max_grad_norm"):
            self._need(k, getattr(self, k) >= 0, ">= 0")


@dataclass(frozen=True, kw_only=True)
class MADDPGConfig(MATD3Config):
    """MADDPG, the paper's baseline: MATD3 with its three additions switched off."""

    twin_critics: bool = False
    """One critic, target ``Q1'(s', a')``."""
    policy_delay: int = 1
    """Actor and targets updated at every critic update."""
    target_noise: float = 0.0
    """No target-policy smoothing."""


@dataclass(frozen=True, kw_only=True)
class DQNConfig(LearnerConfig):
    """The DQN family of 001 (Table 1). This class is MAD3QN's; the others change 2–3 switches."""

    hidden: tuple[int, ...] = (128, 64)
    """Trunk widths FC128-ReLU-FC64-ReLU, then the value/advantage streams (001 §network)."""
    dueling: bool = True
    """Dueling head ``Q = V + A − mean(A)``; False = one linear Q head."""
    double: bool = True
    """Double-DQN target (argmax from the online net, value from the target net); False = max of the target net."""
    lr: float = 1e-3
    """Adam learning rate (Table 1); the start of the decay when ``lr_decay_episodes`` > 0."""
    lr_end: float = 1e-4
    """Learning rate at the end of the decay."""
    lr_decay_episodes: int = 0
    """When > 0, the learning rate falls linearly from ``lr`` to ``lr_end`` over this many
    episodes (counted as ``eps_decay_episodes`` counts them); 0 = constant ``lr``."""
    gamma: float = 0.995
    """Discount factor (Table 1)."""
    batch_size: int = 256
    """Minibatch size (Table 1)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions (Table 1)."""
    learning_starts: int = 1_000
    """Transitions in the buffer before the first update (choose)."""
    train_every: int = 1
    """Train once every this many ``observe`` calls (ticks)."""
    gradient_steps: int = 1
    """Gradient steps per training call."""
    target_update_every: int = 50
    """Copy (or Polyak-average, see tau) the online net into the target every this many gradient steps (Table 1: 50)."""
    tau: float = 1.0
    """1 = hard copy at each target update; < 1 = Polyak rate."""
    eps_start: float = 1.0
    """ε of ε-greedy at the start (Table 1: 1)."""
    eps_end: float = 0.05
    """ε after the decay (Table 1: 0.05)."""
    eps_decay_steps: int = 100_000
    """``observe`` calls (ticks) over which ε decays linearly (choose: the paper says "over time");
    must be 0 when ``eps_decay_episodes`` is set."""
    eps_decay_episodes: int = 0
    """When > 0, ε decays linearly over this many episodes instead: episodes this learner's
    agents have finished (an agent's episode ends when it terminates or the world ends), per
    agent feeding it, so a shared learner and a federated member count alike."""
    loss: Literal["huber", "mse"] = "huber"
    """TD loss: Huber (smooth L1, δ = 1) or mean squared error."""
    max_grad_norm: float = 10.0
    """Clip the gradient norm to this; 0 = off (choose)."""

    def _check_ranges(self) -> None:
        self._need("hidden", len(self.hidden) > 0 and min(self.hidden) > 0, "non-empty positive widths")
        self._need("lr", self.lr > 0, "> 0")
        self._need("gamma", 0.0 <= self.gamma <= 1.0, "0 <= gamma <= 1")
        self._need("tau", 0.0 < self.tau <= 1.0, "0 < tau <= 1")
        for k in ("batch_size", "buffer_size", "train_every", "gradient_steps", "target_update_every"):
            self._need(k, getattr(self, k) >= 1, ">= 1")
        for k in ("learning_starts", "eps_decay_steps", "eps_decay_episodes", "lr_decay_episodes"):
            self._need(k, getattr(self, k) >= 0, ">= 0")
        self._need("lr_end", self.lr_end > 0, "> 0")
        if self.eps_decay_episodes > 0:
            self._need("eps_decay_steps", self.eps_decay_steps == 0,
                       "0 when eps_decay_episodes is set (one schedule at a time)")
        for k in ("eps_start", "eps_end"):
            self._need(k, 0.0 <= getattr(self, k) <= 1.0, "0 <= eps <= 1")
        self._need("max_grad_norm", self.max_grad_norm >= 0, ">= 0")


MAD3QNConfig = DQNConfig


@dataclass(frozen=True, kw_only=True)
class D3QNConfig(DQNConfig):
    """D3QN baseline: the same dueling double DQN, one network per UAV (not shared)."""


@dataclass(frozen=True, kw_only=True)
class MADQNConfig(DQNConfig):
    """MADQN baseline: one shared network, plain DQN (no dueling head, no double target)."""

    dueling: bool = False
    """Plain linear Q head."""
    double: bool = False
    """Target ``max_a Q_target(s', a)``."""


@dataclass(frozen=True, kw_only=True)
class IDQNConfig(MADQNConfig):
    """IDQN baseline: independent plain DQN per UAV."""


@dataclass(frozen=True, kw_only=True)
class PPOConfig(LearnerConfig):
    """PPO of 002 (Table 1); "ppo" is plain PPO with a value function on the local observation."""

    hidden: tuple[int, ...] = (512, 512, 512)
    """Hidden widths of the policy and of the value network (Table 1: 3 × 512)."""
    activation: Literal["tanh", "relu"] = "tanh"
    """Hidden activation (choose: tanh, the usual PPO choice)."""
    lr: float = 2.5e-4
    """Initial Adam learning rate (Table 1), decayed linearly to 0 over ``lr_decay_steps``."""
    lr_decay_steps: int = 10_000_000
    """Transitions over which the LR decays linearly to 0 (Table 1 max steps 1e7); 0 = constant."""
    gamma: float = 0.995
    """Discount factor (Table 1)."""
    gae_lambda: float = 0.96
    """GAE λ (Table 1)."""
    clip: float = 0.18
    """PPO ratio clipping ε (Table 1)."""
    entropy_coef: float = 3e-3
    """Entropy bonus β (Table 1)."""
    value_coef: float = 0.5
    """Weight of the value loss (choose: 0.5)."""
    value_clip: float = 0.0
    """Clip the value update to ±this around the old value (0 = off)."""
    epochs: int = 4
    """Passes over each rollout (Table 1)."""
    minibatch_size: int = 4096
    """Transitions per gradient step (Table 1 "batch size")."""
    buffer_size: int = 40_960
    """Transitions collected per update (Table 1); the rollout is ceil(buffer_size / B) ticks of B streams."""
    time_horizon: int = 512
    """Steps of a stream after which GAE is cut and bootstrapped from V (Table 1)."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this; 0 = off (choose)."""
    normalize_advantages: bool = True
    """Standardise advantages within each minibatch."""
    centralized_value: bool = False
    """Value function on the global state (MAPPO) instead of the local observation."""
    init_log_std: float = 0.0
    """Initial log σ of the Gaussian head (continuous actions)."""

    def _check_ranges(self) -> None:
        self._need("hidden", len(self.hidden) > 0 and min(self.hidden) > 0, "non-empty positive widths")
        self._need("lr", self.lr > 0, "> 0")
        self._need("gamma", 0.0 <= self.gamma <= 1.0, "0 <= gamma <= 1")
        self._need("gae_lambda", 0.0 <= self.gae_lambda <= 1.0, "0 <= gae_lambda <= 1")
        self._need("clip", self.clip > 0, "> 0")
        for k in ("epochs", "minibatch_size", "buffer_size", "time_horizon"):
            self._need(k, getattr(self, k) >= 1, ">= 1")
        for k in ("lr_decay_steps",):
            self._need(k, getattr(self, k) >= 0, ">= 0")
        for k in ("entropy_coef", "value_coef", "value_clip", "max_grad_norm"):
            self._need(k, getattr(self, k) >= 0, ">= 0")


@dataclass(frozen=True, kw_only=True)
class IPPOConfig(PPOConfig):
    """IPPO: PPO with parameter sharing within a team and a local value function (002)."""


@dataclass(frozen=True, kw_only=True)
class MAPPOConfig(IPPOConfig):
    """MAPPO: IPPO with a centralized value function on the global state."""

    centralized_value: bool = True
    """V(state) instead of V(obs)."""


# algo name -> (config class, "module:LearnerClass")
ALGOS: dict[str, tuple[type[LearnerConfig], str]] = {
    "matd3": (MATD3Config, "agents.learners.matd3:MATD3Learner"),
    "maddpg": (MADDPGConfig, "agents.learners.matd3:MATD3Learner"),
    "mad3qn": (MAD3QNConfig, "agents.learners.dqn:DQNLearner"),
    "d3qn": (D3QNConfig, "agents.learners.dqn:DQNLearner"),
    "madqn": (MADQNConfig, "agents.learners.dqn:DQNLearner"),
    "idqn": (IDQNConfig, "agents.learners.dqn:DQNLearner"),
    "ppo": (PPOConfig, "agents.learners.ppo:PPOLearner"),
    "ippo": (IPPOConfig, "agents.learners.ppo:PPOLearner"),
    "mappo": (MAPPOConfig, "agents.learners.ppo:PPOLearner"),
}


def learner_config_cls(algo: str) -> type[LearnerConfig]:
    """The frozen config dataclass whose fields are the valid ``[learner]`` keys of ``algo``."""
    try:
        return ALGOS[algo][0]
    except KeyError:
        raise LearnerConfigError("learner.algo", f"unknown algorithm {algo!r}; expected one of {sorted(ALGOS)}") from None


def build_config(algo: str, params: Mapping[str, Any]) -> LearnerConfig:
    """``algo``'s config from ``[learner]`` keys; an unknown key or bad value raises naming it."""
    cls = learner_config_cls(algo)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise LearnerConfigError(f"learner.{unknown[0]}", f"unknown key for algo {algo!r}; valid keys: {sorted(names)}")
    try:
        return cls(**params)
    except ConfigError as e:
        raise LearnerConfigError(f"learner.{e.path}", e.message) from None


def make_learner(
    algo: str,
    *,
    obs_dim: int,
    action_space: gym.Space,
    state_dim: int = 0,
    n_agents: int = 1,
    seed: int,
    **params: Any,
) -> Learner:
    """Build the learner ``algo`` for one agent.

    Args:
        algo: one of ``ALGOS`` ("matd3", "maddpg", "mad3qn", "d3qn", "madqn", "idqn", "ppo", "ippo", "mappo").
        obs_dim: width of this agent's observation.
        action_space: this agent's action space (Box in [-1, 1], Discrete, or MultiDiscrete for PPO).
        state_dim: width of the ego-first global state (centralized critics / MAPPO value).
        n_agents: agents in the joint action (the critic's input), this one included.
        seed: the learner's seed; all its randomness derives from it.
        **params: ``[learner]`` keys, validated against ``learner_config_cls(algo)``.
    """
    config = build_config(algo, params)
    module, cls_name = ALGOS[algo][1].split(":")
    cls = getattr(importlib.import_module(module), cls_name)
    return cls(
        config, algo=algo, obs_dim=obs_dim, action_space=action_space, state_dim=state_dim, n_agents=n_agents, seed=seed
    )


RETIRED_KEYS = frozenset({"share_parameters"})
"""Config keys of earlier checkpoints that no learner reads any more; ignored when loading.
(``share_parameters`` was a cue nothing read: sharing is the runtime's ``learner.shared``.)"""


def load_learner(directory: str | os.PathLike) -> Learner:
    """Rebuild a learner from ``Learner.save(directory)``, in exactly the saved state."""
    meta = read_meta(directory)
    try:
        learner = make_learner(
            meta["algo"],
            obs_dim=int(meta["obs_dim"]),
            action_space=space_from_json(meta["action_space"]),
            state_dim=int(meta["state_dim"]),
            n_agents=int(meta["n_agents"]),
            seed=int(meta["seed"]),
            **{k: v for k, v in meta["config"].items() if k not in RETIRED_KEYS},
        )
    except KeyError as e:
        raise CheckpointError(f"{directory}: checkpoint meta lacks {e}") from e
    except (ValueError, TypeError) as e:  # a config or a space this code cannot build
        raise CheckpointError(f"{directory}: cannot rebuild its learner: {e}") from e
    learner._restore(meta, read_arrays(directory))
    return learner


# --------------------------------------------------------------------------- learner


def _seeds(seed: int) -> tuple[np.random.Generator, torch.Generator]:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    np_ss, torch_ss = np.random.SeedSequence(int(seed)).spawn(2)
    gen = torch.Generator().manual_seed(int(torch_ss.generate_state(1, np.uint64)[0] >> np.uint64(1)))
    return np.random.Generator(np.random.PCG64(np_ss)), gen


def adam(params: Iterable[torch.Tensor], lr: float, impl: str) -> torch.optim.Adam:
    """Adam with the configured implementation (see ``LearnerConfig.adam_impl``)."""
    kw = {"foreach": dict(foreach=True), "fused": dict(fused=True), "single": dict(foreach=False)}[impl]
    try:
        return torch.optim.Adam(list(params), lr=lr, **kw)
    except RuntimeError as e:  # torch < 2.4 has no fused Adam on CPU
        raise LearnerConfigError("learner.adam_impl", f"{impl!r} is not available in torch {torch.__version__} ({e})") from e


class Learner(abc.ABC):
    """The learner of one agent. Subclasses fill ``nets``, ``groups``, ``optimizers`` and the four hooks."""

    def __init__(
        self,
        config: LearnerConfig,
        *,
        algo: str,
        obs_dim: int,
        action_space: gym.Space,
        state_dim: int,
        n_agents: int,
        seed: int,
    ) -> None:
        for name, v, lo in (("obs_dim", obs_dim, 1), ("state_dim", state_dim, 0), ("n_agents", n_agents, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        self.algo, self.config = algo, config
        self.obs_dim, self.state_dim, self.n_agents, self.seed = int(obs_dim), int(state_dim), int(n_agents), int(seed)
        self.action_space = action_space
        self.np_rng, self.torch_gen = _seeds(seed)
        self.nets: dict[str, nn.Module] = {}
        self.groups: dict[str, tuple[str, ...]] = {}
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self.policy: Policy  # set by subclasses: the greedy policy around the live actor

    # -- the interface -------------------------------------------------------------

    @abc.abstractmethod
    def act(self, obs: np.ndarray, explore: bool, stream: int = 0) -> np.ndarray:
        """Actions ``[B, act_dim]`` float32 for observations ``[B, obs_dim]``; ``explore`` adds exploration.

        ``stream`` says whose actions these are, as ``Transition.stream`` does for what is
        stored: a learner fed by several agents (``learner.shared``) keeps a stateful
        exploration process (OU noise) per stream, so each agent explores as it would alone.
        """

    @abc.abstractmethod
    def observe(self, batch: Transition) -> None:
        """Store B transitions (see ``Transition``)."""

    @abc.abstractmethod
    def update(self) -> dict[str, float]:
        """Train per the learner's own schedule; scalar stats, or ``{}`` when nothing was due."""

    def _replay_schedule(self) -> dict[str, float]:
        """The off-policy learners' schedule: after ``learning_starts`` transitions, once every
        ``train_every`` ticks, ``gradient_steps`` calls of ``self._step()``; ``{}`` when not due."""
        c = self.config
        if len(self.buffer) < max(c.learning_starts, 1) or self.ticks - self.last_train_tick < c.train_every:
            return {}
        self.last_train_tick = self.ticks
        stats: dict[str, float] = {}
        for _ in range(c.gradient_steps):
            stats = self._step()
        return stats

    # -- parameters ------------------------------------------------------------------

    def _named_params(self) -> dict[str, torch.Tensor]:
        if not hasattr(self, "_params_cache"):
            self._params_cache = {
                f"{net}.{p}": t for net, module in self.nets.items() for p, t in module.named_parameters()
            }
        return self._params_cache

    def param_names(self, groups: Iterable[str] | None = None) -> list[str]:
        """Parameter names in ``groups`` (all when None), in a stable order."""
        if groups is None:
            nets = list(self.nets)
        else:
            if isinstance(groups, str):
                groups = (groups,)
            nets = []
            for g in groups:
                if g not in self.groups:
                    raise ValueError(f"unknown parameter group {g!r} for {self.algo}; expected some of {sorted(self.groups)}")
                nets += [n for n in self.groups[g] if n not in nets]
        return [k for k in self._named_params() if k.split(".", 1)[0] in nets]

    def get_params(self, groups: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Copies of the parameters in ``groups`` (``actor``, ``critic``, ``target``; all if None)."""
        named = self._named_params()
        return {k: named[k].detach().numpy().copy() for k in self.param_names(groups)}

    def set_params(self, params: Mapping[str, np.ndarray]) -> None:
        """Overwrite the named parameters (a partial dict is fine); names and shapes must match."""
        named = self._named_params()
        for k, v in params.items():
            if k not in named:
                raise KeyError(f"unknown parameter {k!r} for {self.algo}; known: {sorted(named)}")
            arr = np.asarray(v)
            if arr.shape != tuple(named[k].shape):
                raise ValueError(f"parameter {k!r}: expected shape {tuple(named[k].shape)}, got {arr.shape}")
            if not np.issubdtype(arr.dtype, np.floating):
                raise ValueError(f"parameter {k!r}: expected a float array, got dtype {arr.dtype}")
        with torch.no_grad():
            for k, v in params.items():
                arr = np.asarray(v, dtype=np.float32)
                if not arr.flags.writeable:  # e.g. decoded from the wire; torch wants writable memory
                    arr = arr.copy()
                named[k].copy_(torch.from_numpy(arr))

    # -- checkpoints -------------------------------------------------------------------

    def save(self, directory: str | os.PathLike, *, include_buffer: bool = False) -> None:
        """Write the full state (see ``agents.checkpoint``); ``include_buffer`` adds the experience buffer."""
        arrays: dict[str, np.ndarray] = {k: v.detach().numpy() for k, v in self._named_params().items()}
        optim_meta: dict[str, Any] = {}
        for name, opt in self.optimizers.items():
            sd = opt.state_dict()
            for idx, st in sd["state"].items():
                for key, val in st.items():
                    arrays[f"optim.{name}.{idx}.{key}"] = torch.as_tensor(val).detach().numpy()
            optim_meta[name] = sd["param_groups"]
        arrays["rng.torch"] = self.torch_gen.get_state().numpy()
        for k, v in self._extra_arrays(include_buffer).items():
            arrays[f"extra.{k}"] = v
        meta = {
            "algo": self.algo,
            "config": self.config.to_dict(),
            "obs_dim": self.obs_dim,
            "state_dim": self.state_dim,
            "n_agents": self.n_agents,
            "seed": self.seed,
            "action_space": space_to_json(self.action_space),
            "policy": self.policy.spec,
            "optimizers": optim_meta,
            "rng_numpy": self.np_rng.bit_generator.state,
            "counters": self._counters(),
            "has_buffer": bool(include_buffer),
        }
        write_checkpoint(directory, arrays, meta)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Learner:
        """Same as ``load_learner``."""
        return load_learner(directory)

    def _restore(self, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
        self.set_params({k: arrays[k] for k in self._named_params() if k in arrays})
        missing = [k for k in self._named_params() if k not in arrays]
        if missing:
            raise CheckpointError(f"checkpoint lacks parameters {missing[:5]}")
        for name, opt in self.optimizers.items():
            prefix = f"optim.{name}."
            state: dict[int, dict[str, torch.Tensor]] = {}
            for k, v in arrays.items():
                if k.startswith(prefix):
                    idx, key = k[len(prefix) :].split(".", 1)
                    state.setdefault(int(idx), {})[key] = torch.from_numpy(np.array(v))
            opt.load_state_dict({"state": state, "param_groups": meta["optimizers"][name]})
        self.torch_gen.set_state(torch.from_numpy(np.array(arrays["rng.torch"])))
        self.np_rng.bit_generator.state = meta["rng_numpy"]
        self._load_counters(meta["counters"])
        self._load_extra_arrays({k[6:]: v for k, v in arrays.items() if k.startswith("extra.")}, bool(meta["has_buffer"]))

    @abc.abstractmethod
    def _counters(self) -> dict[str, Any]:
        """JSON-able step counters and schedules."""

    @abc.abstractmethod
    def _load_counters(self, counters: Mapping[str, Any]) -> None: ...

    @abc.abstractmethod
    def _extra_arrays(self, include_buffer: bool) -> dict[str, np.ndarray]:
        """Noise states, and the experience buffer when asked."""

    @abc.abstractmethod
    def _load_extra_arrays(self, arrays: Mapping[str, np.ndarray], has_buffer: bool) -> None: ...

    # -- input checks shared by the learners ------------------------------------------

    def _obs(self, obs: np.ndarray, name: str = "obs") -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"{name}: expected shape [B, {self.obs_dim}], got {np.shape(obs)}")
        return x


def check_transition(
    batch: Transition, *, obs_dim: int, act_dim: int, state_dim: int, n_agents: int, need: Iterable[str]
) -> int:
    """Validate the fields a learner uses; returns B. Errors name the field and the expected shape."""
    if not isinstance(batch, Transition):
        raise TypeError(f"observe expects a Transition, got {type(batch).__name__}")
    n = np.shape(batch.obs)[0] if np.ndim(batch.obs) >= 1 else -1
    shapes = {
        "obs": (n, obs_dim),
        "action": (n, act_dim),
        "reward": (n,),
        "next_obs": (n, obs_dim),
        "terminated": (n,),
        "truncated": (n,),
        "state": (n, state_dim),
        "joint_action": (n, n_agents, act_dim),
        "next_state": (n, state_dim),
        "next_joint_obs": (n, n_agents, obs_dim),
    }
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated", *need):
        v = getattr(batch, name)
        if v is None:
            raise ValueError(f"Transition.{name} is required by this learner")
        if np.shape(v) != shapes[name]:
            raise ValueError(f"Transition.{name}: expected shape {list(shapes[name])}, got {list(np.shape(v))}")
    return n
